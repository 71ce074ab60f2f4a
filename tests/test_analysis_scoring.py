"""Survey scoring and its item conventions (analysis.scoring)."""

from __future__ import annotations

import itertools

import pandas as pd
import pytest

from analysis.errors import AnalysisError
from analysis.scoring import (
    COMPETENCE_ITEMS,
    NASA_TLX_SUBSCALES,
    nasa_tlx_pair_item,
    nasa_tlx_pair_items,
    nasa_tlx_raw,
    nasa_tlx_weighted,
    nasa_tlx_weights,
    score_surveys,
)

RATINGS = {"mental": 80, "physical": 20, "temporal": 50, "performance": 30, "effort": 60, "frustration": 40}
PREFERENCE = ["mental", "effort", "temporal", "frustration", "performance", "physical"]  # most important first


def _choices(preference=PREFERENCE, *, reverse_names: bool = False) -> dict[str, int]:
    """Pair items answered by a participant who always picks the subscale earlier in ``preference``."""
    choices = {}
    for a, b in itertools.combinations(NASA_TLX_SUBSCALES, 2):
        winner = a if preference.index(a) < preference.index(b) else b
        first, second = (b, a) if reverse_names else (a, b)
        choices[nasa_tlx_pair_item(first, second)] = 0 if winner == first else 1
    return choices


def test_the_fifteen_canonical_pair_items():
    items = nasa_tlx_pair_items()
    assert len(items) == 15 == len(set(items))
    assert items[0] == "pair:mental|physical"
    assert items[-1] == "pair:effort|frustration"


def test_weights_count_how_often_each_subscale_was_chosen():
    weights = nasa_tlx_weights(_choices())
    assert weights == {"mental": 5, "effort": 4, "temporal": 3, "frustration": 2, "performance": 1, "physical": 0}
    assert nasa_tlx_weights(_choices(reverse_names=True)) == weights  # either order of the names


def test_raw_and_weighted_tlx_by_hand():
    assert nasa_tlx_raw(RATINGS) == pytest.approx(280 / 6)
    # (5*80 + 4*60 + 3*50 + 2*40 + 1*30 + 0*20) / 15 = 900 / 15
    assert nasa_tlx_weighted(RATINGS, nasa_tlx_weights(_choices())) == pytest.approx(60.0)


def test_pair_problems_are_reported_precisely():
    choices = _choices()
    del choices["pair:mental|physical"]
    with pytest.raises(AnalysisError, match="needs all 15 pairs; missing 1: mental\\|physical"):
        nasa_tlx_weights(choices)
    with pytest.raises(AnalysisError, match="has score 2; expected 0 \\(mental chosen\\) or 1 \\(physical chosen\\)"):
        nasa_tlx_weights({**_choices(), "pair:mental|physical": 2})
    with pytest.raises(AnalysisError, match="pair physical\\|mental is answered twice"):
        nasa_tlx_weights({**_choices(), "pair:physical|mental": 1})
    with pytest.raises(AnalysisError, match="unknown NASA-TLX subscale 'mentl'"):
        nasa_tlx_weights({"pair:mentl|physical": 0})
    with pytest.raises(AnalysisError, match="malformed; expected 'pair:<a>\\|<b>'"):
        nasa_tlx_weights({"pair:mental-physical": 0})


def _survey_rows(participant: str, condition: str, *, pairs: dict | None = None, competence=(6, 5, 7, 6)) -> list[dict]:
    base = {"study": "s", "participant": participant, "cohort": "main", "task": "pour", "condition": condition}
    rows = [{**base, "instrument": "competence", "item": item, "score": score} for item, score in zip(COMPETENCE_ITEMS, competence)]
    rows += [{**base, "instrument": "likert", "item": "accuracy", "score": 5}]
    rows += [{**base, "instrument": "nasa_tlx", "item": name, "score": value} for name, value in RATINGS.items()]
    rows += [{**base, "instrument": "nasa_tlx", "item": item, "score": score} for item, score in (pairs if pairs is not None else _choices()).items()]
    return rows


def _metric(values: pd.DataFrame, participant: str, metric: str) -> float:
    row = values[(values["participant"] == participant) & (values["metric"] == metric)]
    assert len(row) == 1, (participant, metric, row)
    return float(row["value"].iloc[0])


def test_score_surveys_names_items_and_composites():
    incomplete = _choices()
    incomplete.pop("pair:temporal|effort")
    rows = _survey_rows("P01", "dpc") + _survey_rows("P02", "dpc", pairs=incomplete, competence=(1, 2, 3))
    scored = score_surveys(pd.DataFrame(rows))
    values = scored.values
    assert _metric(values, "P01", "competence.score") == pytest.approx(6.0)
    assert _metric(values, "P01", "competence.user_confidence") == 6
    assert _metric(values, "P01", "likert.accuracy") == 5
    assert _metric(values, "P01", "nasa_tlx.mental") == 80
    assert _metric(values, "P01", "nasa_tlx.raw") == pytest.approx(280 / 6)
    assert _metric(values, "P01", "nasa_tlx.weighted") == pytest.approx(60.0)
    assert not values["metric"].str.contains("pair").any()
    # P02 lacks one competence item and one pair: those composites are missing, and said so
    p02 = set(values.loc[values["participant"] == "P02", "metric"])
    assert "competence.score" not in p02 and "nasa_tlx.weighted" not in p02 and "nasa_tlx.raw" in p02
    assert any("competence.score is missing for 1 response(s)" in w for w in scored.warnings)
    assert any("nasa_tlx.weighted is missing for 1 response(s)" in w and "temporal|effort" in w for w in scored.warnings)


def test_score_surveys_rejects_unknown_instruments_and_columns():
    rows = _survey_rows("P01", "dpc")
    rows[0]["instrument"] = "sus"
    with pytest.raises(AnalysisError, match="unknown survey instrument\\(s\\) sus; known: competence, likert, likert5, nasa_tlx"):
        score_surveys(pd.DataFrame(rows))
    with pytest.raises(AnalysisError, match="surveys.csv lacks column\\(s\\) score"):
        score_surveys(pd.DataFrame(_survey_rows("P01", "dpc")).drop(columns="score"))


def test_unexpected_items_are_kept_and_reported_and_duplicates_averaged():
    rows = _survey_rows("P01", "dpc")
    rows.append({**rows[0], "instrument": "likert", "item": "fun", "score": 7})
    rows.append({**rows[0], "score": 4})  # user_confidence answered twice: 6 and 4
    scored = score_surveys(pd.DataFrame(rows))
    assert _metric(scored.values, "P01", "likert.fun") == 7
    assert _metric(scored.values, "P01", "competence.user_confidence") == 5
    assert any("likert: unexpected item(s) fun" in w for w in scored.warnings)
    assert any("answered more than once" in w for w in scored.warnings)


def test_scoring_follows_the_definitions_it_is_given():
    """What an export's instruments.json defines is all the scorer needs: here an instrument the
    registry does not know, with a mean composite."""
    from analysis.scoring import survey_catalogue
    from server.protocols.instruments import Composite, Instrument, Item

    sus = Instrument(
        name="sus", export_name="sus", title="Usability", minimum=1, maximum=5, step=1, page="likert",
        section="SUS", composites=(Composite("score", "mean", "SUS"),),
        items=tuple(Item(f"q{k}", f"Question {k}", "No", "Yes", f"Q{k}") for k in (1, 2, 3)),
    )
    base = {"study": "s", "participant": "P1", "cohort": "main", "task": "pour", "condition": "a"}
    rows = pd.DataFrame([{**base, "instrument": "sus", "item": f"q{k}", "score": k} for k in (1, 2, 3)])
    scored = score_surveys(rows, survey_catalogue([sus]))
    assert dict(zip(scored.values["metric"], scored.values["value"])) == {"sus.q1": 1.0, "sus.q2": 2.0, "sus.q3": 3.0, "sus.score": 2.0}
    scored = score_surveys(rows.iloc[:2], survey_catalogue([sus]))
    assert scored.warnings == ["sus.score is missing for 1 response(s) without all three items (P1/main/pour/a)"]
    with pytest.raises(AnalysisError, match="unknown survey instrument\\(s\\) sus; known: competence, likert, likert5, nasa_tlx"):
        score_surveys(rows)  # the registered instruments do not include it
