"""Reproduce a thesis study with simulated participants: pilot, export, analyse, hold against the thesis.

:func:`reproduce` runs a protocol's whole study headless (:func:`server.pilot.pilot.run_pilot`) at
the protocol's planned N (the sum of its cohorts' ``target_n``) or a given N, exports it as an
analyst would (:func:`server.services.export.export_study`), analyses the export with the thesis's
conventions (``analyze --conventions thesis``) and evaluates the thesis's findings for the protocol
(:mod:`analysis.reproduction`) against the simulated study's comparisons. Everything lands in one
directory::

    OUT/study.db            the simulated study (SQLite)
    OUT/run.json            what was run: protocol and its SHA-256, N, seed, wall and simulated time
    OUT/export/             the de-identified export
    OUT/analysis/           the analysis (report.md, comparisons.csv, ...)
    OUT/findings.json       each finding: the thesis's claim, the simulated result, agreement

``reuse=True`` keeps a finished pilot whose ``run.json`` matches (same protocol file contents, N and
seed) and redoes only the export, the analysis and the findings.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from server.kernel.errors import ConfigError


@dataclass
class ReproductionRun:
    """One reproduced study."""

    protocol: str
    protocol_file: str
    protocol_sha256: str
    participants: int
    planned_participants: int | None
    seed: int
    pilot_wall_s: float
    simulated_s: float
    trials: int
    out: str
    reused: bool = False
    findings: list[dict] = field(default_factory=list)

    def to_json(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k != "findings"}


def planned_participants(protocol) -> int | None:
    """The N a protocol plans: its cohorts' ``target_n`` summed, or its own ``target_n``; None when
    a cohort sets none."""
    targets = [d.target_n for d in protocol.designs()]
    return None if any(t is None for t in targets) else int(sum(targets))


def reproduce(
    protocol_path: str | Path, *, out: str | Path, checkpoint_dir: Path, participants: int | None = None, seed: int = 0,
    reuse: bool = False, log=None,
) -> ReproductionRun:
    """Run, export, analyse and evaluate one protocol (see the module docstring)."""
    from server.pilot.pilot import run_pilot
    from server.protocols import load_protocol
    from server.services import studies
    from server.services.export import export_study
    from server.storage import make_engine, make_session_factory

    protocol_path = Path(protocol_path)
    protocol, text = load_protocol(protocol_path)
    planned = planned_participants(protocol)
    n = participants if participants is not None else planned
    if n is None:
        raise ConfigError(f"protocol {protocol.name!r} does not set target_n on every cohort; pass --participants")
    if n < 1:
        raise ConfigError(f"--participants must be at least 1, got {n}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sha = hashlib.sha256(text.encode("utf-8")).hexdigest()
    run_file, db_path = out / "run.json", out / "study.db"
    previous = json.loads(run_file.read_text(encoding="utf-8")) if run_file.exists() else None
    reused = bool(reuse and previous and db_path.exists() and previous.get("protocol_sha256") == sha
                  and previous.get("participants") == n and previous.get("seed") == seed)
    db_url = f"sqlite:///{db_path.resolve()}"
    if reused:
        run = ReproductionRun(**{**previous, "reused": True})
        if log:
            log(f"{protocol.name}: reusing the pilot in {db_path} ({n} participants, seed {seed})")
    else:
        db_path.unlink(missing_ok=True)
        started = time.perf_counter()
        report = run_pilot(protocol_path, participants=n, seed=seed, db_url=db_url, checkpoint_dir=checkpoint_dir,
                           study_name=protocol.name, log=log)
        run = ReproductionRun(
            protocol=protocol.name, protocol_file=protocol_path.as_posix(), protocol_sha256=sha, participants=n,
            planned_participants=planned, seed=seed, pilot_wall_s=round(time.perf_counter() - started, 1),
            simulated_s=round(report.simulated_s, 1), trials=report.trials, out=out.as_posix(),
        )
        run_file.write_text(json.dumps(run.to_json(), indent=2) + "\n", encoding="utf-8")
    # Imported here, after the pilot: a long run picks up the analysis code as it is when it ends.
    from analysis.options import make_options
    from analysis.pipeline import run_analysis
    from analysis.reproduction import evaluate_findings, findings_for

    engine = make_engine(db_url)
    try:
        with make_session_factory(engine)() as db:
            study = studies.get_study(db, protocol.name)
            shutil.rmtree(out / "export", ignore_errors=True)
            export_study(db, study, out / "export", actor="cli:reproduce")
    finally:
        engine.dispose()
    result = run_analysis(out / "export", out / "analysis", make_options(conventions="thesis"))
    run.findings = evaluate_findings(findings_for(protocol.name), result.out)
    (out / "findings.json").write_text(json.dumps(run.findings, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    return run
