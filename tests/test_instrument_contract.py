"""Contract tests over every registered survey instrument (dm_control suite style).

Every instrument: a well-formed definition, a lossless ``instruments.json`` round trip, scoring of a
synthetic full response that yields every item and composite in range, labels and a table section
for each of its metrics, and a survey page that asks every item. A new instrument in
``server/protocols/instruments.py`` is covered here without a new test.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest
from markupsafe import escape

from analysis.labels import metric_label, metric_sort_key, section_of
from analysis.scoring import REGISTERED, score_surveys, survey_catalogue
from server.protocols.instruments import (
    INSTRUMENTS,
    Instrument,
    instruments_document,
    instruments_from_document,
    pair_item_name,
)
from server.web.rendering import render

NAMES = INSTRUMENTS.names()


def full_response(instrument: Instrument, seed: int) -> dict[str, float]:
    """Every answer a submission needs: rated items on the scale's grid, pairs 0 or 1."""
    rng = np.random.default_rng(seed)
    grid = np.arange(instrument.minimum, instrument.maximum + 1, instrument.step)
    answers = {item.name: float(rng.choice(grid)) for item in instrument.items}
    answers |= {pair_item_name(a, b): float(rng.integers(0, 2)) for a, b in instrument.pairs}
    return answers


@pytest.mark.parametrize("name", NAMES)
def test_definition_is_well_formed(name):
    instrument = INSTRUMENTS.get(name)
    assert instrument.name == name and instrument.export_name and instrument.title and instrument.section
    names = [item.name for item in instrument.items]
    assert names and len(set(names)) == len(names)
    assert all(re.fullmatch(r"[a-z][a-z0-9_]*", n) for n in names), "item names are metric name parts"
    for item in instrument.items:
        assert item.text and item.low and item.high and item.label and item.metric_label and item.choice_label
    assert instrument.minimum < instrument.maximum and instrument.step >= 1
    assert (instrument.maximum - instrument.minimum) % instrument.step == 0
    assert instrument.page in ("likert", "tlx")
    assert all(a in names and b in names and a != b for a, b in instrument.pairs)
    composites = [c.name for c in instrument.composites]
    assert len(set(composites)) == len(composites) and not set(composites) & set(names)
    assert all(c.rule in ("mean", "pair_weighted_mean") and c.label for c in instrument.composites)
    if any(c.rule == "pair_weighted_mean" for c in instrument.composites):
        assert instrument.pairs, "a pair-weighted composite needs pairs to weigh by"
    assert instrument.validate_answers(full_response(instrument, 0))  # a full response is accepted


def test_instruments_sharing_an_export_name_agree_on_items_and_scale():
    by_export: dict[str, list[Instrument]] = {}
    for name in NAMES:
        by_export.setdefault(INSTRUMENTS.get(name).export_name, []).append(INSTRUMENTS.get(name))
    for members in by_export.values():
        first = members[0]
        for other in members[1:]:
            assert (other.items, other.minimum, other.maximum, other.step) == (first.items, first.minimum, first.maximum, first.step)
            assert (other.section, other.page, other.item_noun) == (first.section, first.page, first.item_noun)


@pytest.mark.parametrize("name", NAMES)
def test_the_export_carries_it_losslessly(name):
    document = json.loads(json.dumps(instruments_document([name])))
    assert document["format"] == 1
    (restored,) = instruments_from_document(document)
    assert restored == INSTRUMENTS.get(name)


@pytest.mark.parametrize("name", NAMES)
def test_scoring_a_full_response_yields_every_metric_in_range(name):
    instrument = INSTRUMENTS.get(name)
    catalogue = survey_catalogue(instruments_from_document(json.loads(json.dumps(instruments_document([name])))))
    answers = full_response(instrument, 1)
    base = {"study": "s", "participant": "P0001", "cohort": "main", "task": "t", "condition": "c"}
    rows = pd.DataFrame([{**base, "instrument": instrument.export_name, "item": k, "score": v} for k, v in answers.items()])
    scored = score_surveys(rows, catalogue)
    assert scored.warnings == []
    values = dict(zip(scored.values["metric"], scored.values["value"]))
    expected = [f"{instrument.export_name}.{item.name}" for item in instrument.items]
    expected += [f"{instrument.export_name}.{c.name}" for c in instrument.composites]
    assert sorted(values) == sorted(expected)
    for metric, value in values.items():
        assert instrument.minimum <= value <= instrument.maximum, (metric, value)


@pytest.mark.parametrize("name", NAMES)
def test_labels_and_sections_cover_its_metrics(name):
    instrument = INSTRUMENTS.get(name)
    prefix = f"{instrument.export_name}."
    assert instrument.export_name in REGISTERED
    metrics = [prefix + item.name for item in instrument.items] + [prefix + c.name for c in instrument.composites]
    labels = [item.metric_label for item in instrument.items] + [c.label for c in instrument.composites]
    assert [metric_label(m) for m in metrics] == labels
    assert {section_of(m) for m in metrics} == {instrument.section}
    assert sorted(metrics, key=metric_sort_key) == metrics  # items in display order, then composites


@pytest.mark.parametrize("name", NAMES)
def test_its_survey_page_asks_every_item(name):
    instrument = INSTRUMENTS.get(name)
    page = render(
        "survey.html", instrument=instrument, kind=instrument.page, label="", step_key="s1", idempotency_key="k",
        values={}, errors=[], missing=set(), subscale_titles={i.name: i.choice_label for i in instrument.items},
        title="Study", step_number=1, total=2, base="/p/token",
    ).body.decode()
    assert f'class="survey {instrument.page}"' in page and instrument.title in page
    for item in instrument.items:
        assert str(escape(item.text)) in page and f'name="{item.name}"' in page
    for a, b in instrument.pairs:
        assert page.count(f'name="{pair_item_name(a, b)}"') == 2  # one radio per subscale
