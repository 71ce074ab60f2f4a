"""The thesis's findings, evaluated on an analysis of a simulated study, and the reproduction report.

:data:`FINDINGS_FILE` (``analysis/thesis_findings.yaml``) holds the findings of the thesis's chapter
4 as typed-in facts, each with its section, figure or table, the comparison of the protocol's
``analysis:`` block it is read from, and checks (the file's header lists the kinds).
:func:`evaluate_findings` reads an analysis directory's ``comparisons.csv`` and
``comparisons_summary.csv`` (``teleop-study analyze``) and says for every check what the simulated
study shows and whether it agrees with the thesis. :func:`write_report` puts several reproduced
studies side by side in one Markdown file (``benchmarks/REPRODUCTION.md``).
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path
from typing import Literal

import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from analysis.errors import AnalysisError
from server.kernel.errors import validation_problems

FINDINGS_FILE = Path(__file__).with_name("thesis_findings.yaml")
#: Drift above this (max ‖f(x, 0)‖ over the stored states, rad/s) counts as moving at zero input.
DRIFT_TOLERANCE = 1e-6

CheckKind = Literal["at_least", "at_most", "above", "below", "significant", "not_significant", "drift", "value"]


class Check(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: CheckKind
    a: str | None = None
    b: str | None = None
    metric: str | None = None
    test: str | None = None
    p_max: float = Field(default=0.05, gt=0, lt=1)
    checkpoint: str | None = None
    drifts: bool = True


class Finding(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    id: str
    protocol: str
    section: str
    source: str
    claim: str
    thesis: str
    comparison: str | None = None
    metric: str | None = None
    checks: list[Check] = Field(min_length=1)


class _File(BaseModel):
    model_config = ConfigDict(extra="forbid")
    findings: list[Finding]


@cache
def load_findings(path: Path = FINDINGS_FILE) -> tuple[Finding, ...]:
    """Every finding of the file."""
    import yaml

    try:
        return tuple(_File.model_validate(yaml.safe_load(path.read_text(encoding="utf-8"))).findings)
    except ValidationError as exc:
        raise AnalysisError(f"{path} is invalid: {validation_problems(exc)}") from None


def findings_for(protocol: str) -> list[Finding]:
    """The findings held against ``protocol`` (none for a protocol the thesis did not run)."""
    return [f for f in load_findings() if f.protocol == protocol]


def _fmt(value: float) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    return f"{value:.3g}"


def _p(value: float) -> str:
    if not math.isfinite(value):
        return "p n/a"
    return "p < 0.001" if value < 0.001 else f"p = {value:.3f}"


class _Results:
    def __init__(self, analysis_dir: Path) -> None:
        def read(name: str) -> pd.DataFrame:
            path = analysis_dir / name
            if not path.exists():
                return pd.DataFrame()
            try:
                return pd.read_csv(path, dtype={"group": str, "group_a": str, "group_b": str})
            except pd.errors.EmptyDataError:
                return pd.DataFrame()

        self.tests = read("comparisons.csv")
        self.summary = read("comparisons_summary.csv")

    def mean(self, comparison: str, metric: str, group: str) -> tuple[float, int]:
        rows = self.summary[(self.summary["comparison"] == comparison) & (self.summary["metric"] == metric) & (self.summary["group"] == group)] if not self.summary.empty else self.summary
        if rows.empty:
            return math.nan, 0
        return float(rows["mean"].iloc[0]), int(rows["count"].iloc[0])

    def p_value(self, comparison: str, metric: str, test: str, a: str | None, b: str | None) -> tuple[float, str]:
        """The test's p (p_adjusted where there is one) and, when it has none, why."""
        if self.tests.empty:
            return math.nan, "no test was run"
        rows = self.tests[(self.tests["comparison"] == comparison) & (self.tests["metric"] == metric) & (self.tests["test"] == test)]
        if a is not None and b is not None:
            rows = rows[((rows["group_a"] == a) & (rows["group_b"] == b)) | ((rows["group_a"] == b) & (rows["group_b"] == a))]
        if rows.empty:
            return math.nan, f"no {test} row for {metric}"
        p = float(rows["p_adjusted"].where(rows["p_adjusted"].notna(), rows["p_value"]).astype(float).iloc[0])
        note = rows["note"].iloc[0] if "note" in rows.columns else ""
        return p, ("" if math.isfinite(p) else (str(note).split(";")[0] if isinstance(note, str) and note else "no p-value"))


def max_drift(checkpoint: str, checkpoint_dir: Path | None = None) -> float:
    """max ‖f(x, 0)‖ [rad/s] of a shipped checkpoint over its stored verify states, every mode."""
    import numpy as np

    from models.checkpoint import load_action_map
    from server.core.config import SHIPPED_CHECKPOINT_DIR

    directory = checkpoint_dir or SHIPPED_CHECKPOINT_DIR
    path = directory / checkpoint
    states_file = directory / "states" / f"{Path(checkpoint).stem}.npz"
    if not path.exists() or not states_file.exists():
        raise AnalysisError(f"drift check: {path} or its verify states {states_file} do not exist")
    action_map = load_action_map(path)
    states = np.load(states_file)["q"]
    worst = 0.0
    for mode in range(action_map.n_modes):
        for q in states:
            worst = max(worst, float(np.linalg.norm(action_map.velocity(np.asarray(q, dtype=float), np.zeros(2), mode))))
    return worst


def _evaluate_check(check: Check, finding: Finding, results: _Results) -> dict:
    metric = check.metric or finding.metric
    comparison = finding.comparison
    out = {"kind": check.kind, "metric": metric, "agree": None}
    if check.kind == "drift":
        assert check.checkpoint is not None
        drift = max_drift(check.checkpoint)
        moves = drift > DRIFT_TOLERANCE
        out |= {"expected": f"{check.checkpoint} {'moves' if check.drifts else 'stays still'} at zero input",
                "simulated": f"max ‖f(x, 0)‖ = {_fmt(drift)} rad/s", "agree": moves == check.drifts}
        return out
    if comparison is None or metric is None:
        raise AnalysisError(f"finding {finding.id!r}: check {check.kind} needs a comparison and a metric")
    if check.kind == "value":
        mean, n = results.mean(comparison, metric, check.a or "")
        out |= {"expected": f"{check.a}: {finding.thesis}", "simulated": f"{check.a}: mean {_fmt(mean)} (n = {n})"}
        return out
    if check.kind in ("at_least", "at_most", "above", "below"):
        (mean_a, n_a), (mean_b, n_b) = results.mean(comparison, metric, check.a or ""), results.mean(comparison, metric, check.b or "")
        relation = {"at_least": "≥", "at_most": "≤", "above": ">", "below": "<"}[check.kind]
        simulated = f"{check.a} {_fmt(mean_a)} (n = {n_a}) vs {check.b} {_fmt(mean_b)} (n = {n_b})"
        if not (math.isfinite(mean_a) and math.isfinite(mean_b)):
            return out | {"expected": f"{check.a} {relation} {check.b}", "simulated": simulated + "; no data"}
        holds = {"at_least": mean_a >= mean_b, "at_most": mean_a <= mean_b, "above": mean_a > mean_b, "below": mean_a < mean_b}[check.kind]
        expected = f"mean {check.a} {relation} {check.b}"
        if check.test is not None:
            p, why = results.p_value(comparison, metric, check.test, check.a, check.b)
            simulated += f", {check.test} {_p(p)}" + (f" ({why})" if why else "")
            expected += f", {check.test} p < {check.p_max:g}"
            if not math.isfinite(p):
                return out | {"expected": expected, "simulated": simulated}
            holds = holds and p < check.p_max
        return out | {"expected": expected, "simulated": simulated, "agree": bool(holds)}
    pair = f" {check.a} vs {check.b}" if check.a and check.b else ""
    p, why = results.p_value(comparison, metric, check.test or "", check.a, check.b)
    significant = check.kind == "significant"
    expected = f"{check.test}{pair} {'p < ' if significant else 'p ≥ '}{check.p_max:g}"
    simulated = f"{check.test}{pair} {_p(p)}" + (f" ({why})" if why else "")
    if not math.isfinite(p):
        return out | {"expected": expected, "simulated": simulated}
    return out | {"expected": expected, "simulated": simulated, "agree": bool((p < check.p_max) == significant)}


def evaluate_findings(findings: list[Finding], analysis_dir: str | Path) -> list[dict]:
    """Each finding with its checks evaluated on the analysis in ``analysis_dir``.

    A finding agrees when every judged check agrees; ``agree`` is None when a check could not be
    judged (no data) and none disagrees, and for findings with only ``value`` checks.
    """
    results = _Results(Path(analysis_dir))
    evaluated = []
    for finding in findings:
        checks = [_evaluate_check(check, finding, results) for check in finding.checks]
        verdicts = [c["agree"] for c in checks if c["kind"] != "value"]
        if any(v is False for v in verdicts):
            agree = False
        elif verdicts and all(v is True for v in verdicts):
            agree = True
        else:
            agree = None
        evaluated.append({**finding.model_dump(exclude={"checks"}), "checks": checks, "agree": agree})
    return evaluated


_VERDICT = {True: "agrees", False: "**disagrees**", None: "not judged"}


def write_report(runs, path: str | Path, *, command: str) -> Path:
    """The side-by-side report of reproduced studies (:class:`server.pilot.reproduce.ReproductionRun`)."""
    path = Path(path)
    total = sum(len(r.findings) for r in runs)
    agree = sum(f["agree"] is True for r in runs for f in r.findings)
    disagree = sum(f["agree"] is False for r in runs for f in r.findings)
    lines = [
        "# Reproducing the thesis's studies with simulated participants",
        "",
        f"Produced by `{command}` (analysis with `--conventions thesis`: population std, no correction, asymptotic "
        "Brunner-Munzel, two-sided). The thesis's findings are typed in, with their sections, figures and tables, in "
        "[analysis/thesis_findings.yaml](../analysis/thesis_findings.yaml); each protocol's `analysis:` block declares the comparisons they are read from.",
        "",
        f"**{agree} of {total} findings agree, {disagree} disagree, {total - agree - disagree} could not be judged.** "
        "A disagreement is a finding about the simulated participant, not about the maps: it says how far a screen "
        "with simulated participants can be trusted for that question.",
        "",
        "| Protocol | Participants (thesis) | Trials | Simulated time | Pilot wall time |",
        "|:---|---:|---:|---:|---:|",
    ]
    for run in runs:
        lines.append(f"| {run.protocol} | {run.participants} ({run.planned_participants or 'not planned'}) | {run.trials} | "
                     f"{run.simulated_s / 60:.0f} min | {run.pilot_wall_s / 60:.1f} min |")
    lines.append("")
    fewer = [r for r in runs if r.planned_participants and r.participants < r.planned_participants]
    if fewer:
        lines += [
            "Fewer simulated participants than the thesis had in "
            + ", ".join(f"{r.protocol} ({r.participants} of {r.planned_participants})" for r in fewer)
            + ": the tests there have far less power than the thesis's, so a non-significant result says little and the "
            "direction of the means is the main evidence. Rerun with the default N (`--participants` omitted) for the thesis's power.",
            "",
        ]
    for run in runs:
        lines += [f"## {run.protocol}", "",
                  f"{run.participants} simulated participants (the protocol plans {run.planned_participants or 'no N'}), seed {run.seed}; "
                  f"analysis in `{run.out}/analysis/report.md`.", "",
                  "| Section | Source | Finding | Thesis | Simulated | Verdict |", "|:---|:---|:---|:---|:---|:---|"]
        for finding in run.findings:
            simulated = "; ".join(c["simulated"] for c in finding["checks"])
            expected = "; ".join(c.get("expected", "") for c in finding["checks"] if c["kind"] != "value")
            thesis = finding["thesis"] + (f" (checked: {expected})" if expected else "")
            lines.append(f"| {finding['section']} | {finding['source']} | {finding['claim']} | {thesis} | {simulated} | {_VERDICT[finding['agree']]} |")
        lines.append("")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
