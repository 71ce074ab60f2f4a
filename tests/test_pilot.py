"""A pilot of the demo protocol with simulated participants, end to end: allocation, practice,
trials, surveys, completion, export and analysis."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from server.cli import main
from server.pilot.surveys import TrialSummary, performance, synthesize_answers
from server.protocols import get_instrument

DEMO = Path(__file__).resolve().parents[1] / "study_protocols" / "demo.yaml"


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def test_three_participant_pilot_of_the_demo_to_analysis(tmp_path, capsys):
    db = f"sqlite:///{tmp_path / 'pilot.db'}"
    assert main(["pilot", str(DEMO), "--participants", "3", "--seed", "5", "--db", db, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["participants"] == 3 and isinstance(summary["study_id"], int)
    assert set(summary["success_by_condition"]) == {"cartesian_ms", "joint_ms", "scl"}
    assert summary["success_by_condition"]["cartesian_ms"] > 0

    out = tmp_path / "export"
    assert main(["export", "demo-pilot-5", "--db", db, "--out", str(out)]) == 0
    trials = read_csv(out / "trials.csv")
    # Each participant: one practice trial and one test trial per condition, all stored.
    assert len(trials) == 12
    assert {t["participant"] for t in trials} == {"P0001", "P0002", "P0003"}
    assert all(t["simulated"] == "True" for t in trials)
    assert sum(t["practice"] == "True" for t in trials) == 3
    # The Williams design gives participants 1-3 different orders of the three conditions.
    orders = {}
    for t in trials:
        if t["practice"] == "False":
            orders.setdefault(t["participant"], []).append(t["condition"])
    assert len({tuple(orders[p]) for p in ("P0001", "P0002", "P0003")}) == 3
    surveys = read_csv(out / "surveys.csv")
    assert surveys and all(s["simulated"] == "True" for s in surveys)
    # competence (4 items) and raw NASA-TLX (6) after each of 3 conditions, for 3 participants.
    assert len(surveys) == 3 * 3 * (4 + 6)

    analysed = tmp_path / "analysis"
    assert main(["analyze", str(out), "--out", str(analysed)]) == 0
    summary_rows = read_csv(analysed / "summary.csv")
    success = {
        r["group"]: float(r["mean"]) for r in summary_rows if r["metric"] == "success" and r["task"] == "pick_place"
    }
    assert success["cartesian_ms"] > 0
    assert (analysed / "report.md").is_file()


def test_survey_answers_follow_the_documented_rule():
    rng = np.random.default_rng(0)
    good = [TrialSummary("a", True, 10.0, 60.0)] * 3
    bad = [TrialSummary("b", False, 60.0, 60.0)] * 3
    assert performance(good) == pytest.approx(0.6 + 0.4 * (50 / 60))
    assert performance(bad) == 0.0
    competence = get_instrument("competence")
    tlx = get_instrument("nasa_tlx_weighted")
    good_competence = np.mean(list(synthesize_answers(competence, good, rng).values()))
    bad_competence = np.mean(list(synthesize_answers(competence, bad, rng).values()))
    assert good_competence > bad_competence + 3
    good_tlx = synthesize_answers(tlx, good, rng)
    bad_tlx = synthesize_answers(tlx, bad, rng)
    rated = [item.name for item in tlx.items]
    assert np.mean([bad_tlx[i] for i in rated]) > np.mean([good_tlx[i] for i in rated]) + 40
    # Every answer passes the instrument's own validation (range, step, all 15 pairs).
    assert tlx.validate_answers(good_tlx) == good_tlx
    for a, b in tlx.pairs:
        assert good_tlx[f"pair:{a}|{b}"] == (1.0 if good_tlx[b] > good_tlx[a] else 0.0)

