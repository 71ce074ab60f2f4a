"""Survey scoring: item names, composites and the NASA-TLX weighting.

``surveys.csv`` holds one row per answered item with the columns ``study, participant, cohort, task,
condition, instrument, item, score``. These are the item names the analysis expects for each
instrument (the storage side writes exactly these):

``competence`` (Table B.1, 1-7)
    ``user_confidence``, ``task_completion``, ``robot_navigation``, ``user_autonomy``.
    Composite ``competence.score`` = mean of the four items.

``likert`` (Table B.2, 1-7)
    ``accuracy``, ``predictability``, ``recoverability``, ``adaptability``, ``control``,
    ``intuitiveness``, ``reliability``, ``mapping``, ``precision``, ``naturalness``. Kept per item.

``likert5`` (§4.1.2, 1-7)
    ``intuitive``, ``precise``, ``smoothness``, ``undo``, ``control``. Kept per item.

``nasa_tlx``
    Ratings ``mental``, ``physical``, ``temporal``, ``performance``, ``effort``, ``frustration``, each
    0-100 in steps of 5, stored as given (higher is more workload; ``performance`` is already on the
    TLX scale where 0 is "perfect" and 100 "failure"). Composite ``nasa_tlx.raw`` = mean of the six.

    For the weighted TLX the 15 pairwise comparisons are items named ``pair:<a>|<b>`` with ``a`` and
    ``b`` two different subscales; the score is **0 when the participant chose ``a``** (the first
    name) as the larger contributor to workload and **1 when they chose ``b``**. The canonical
    items (:func:`nasa_tlx_pair_items`) list ``a`` before ``b`` in the subscale order above, e.g.
    ``pair:mental|physical``; the reverse order is read too, but each unordered pair may appear
    once. The weight ``w_i`` of a subscale is the number of pairs in which it was chosen
    (``Σ w_i = 15``), and ``nasa_tlx.weighted = Σ w_i r_i / 15``. It is computed only when all 15
    pairs were answered; otherwise it is missing and the report says why.

Every non-pair item becomes a metric named ``<instrument>.<item>``, with one value per participant per
(task, condition). Items outside the lists above are kept as metrics too, and reported as unexpected.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from analysis.errors import AnalysisError

COMPETENCE_ITEMS: tuple[str, ...] = ("user_confidence", "task_completion", "robot_navigation", "user_autonomy")
LIKERT_ITEMS: tuple[str, ...] = (
    "accuracy",
    "predictability",
    "recoverability",
    "adaptability",
    "control",
    "intuitiveness",
    "reliability",
    "mapping",
    "precision",
    "naturalness",
)
LIKERT5_ITEMS: tuple[str, ...] = ("intuitive", "precise", "smoothness", "undo", "control")
NASA_TLX_SUBSCALES: tuple[str, ...] = ("mental", "physical", "temporal", "performance", "effort", "frustration")
PAIR_PREFIX = "pair:"

#: Expected items and the valid score range of each instrument.
INSTRUMENTS: dict[str, tuple[tuple[str, ...], tuple[float, float]]] = {
    "competence": (COMPETENCE_ITEMS, (1.0, 7.0)),
    "likert": (LIKERT_ITEMS, (1.0, 7.0)),
    "likert5": (LIKERT5_ITEMS, (1.0, 7.0)),
    "nasa_tlx": (NASA_TLX_SUBSCALES, (0.0, 100.0)),
}

SURVEY_COLUMNS: tuple[str, ...] = ("study", "participant", "cohort", "task", "condition", "instrument", "item", "score")
#: Columns that identify one participant's answers to one condition.
RESPONSE_KEYS: tuple[str, ...] = ("study", "participant", "cohort", "task", "condition")


def nasa_tlx_pair_item(a: str, b: str) -> str:
    """The item name of the comparison between subscales ``a`` and ``b`` (score 0 = ``a`` chosen)."""
    for name in (a, b):
        if name not in NASA_TLX_SUBSCALES:
            raise AnalysisError(f"unknown NASA-TLX subscale {name!r}; known: {', '.join(NASA_TLX_SUBSCALES)}")
    if a == b:
        raise AnalysisError(f"a NASA-TLX pair compares two different subscales, got {a!r} twice")
    return f"{PAIR_PREFIX}{a}|{b}"


def nasa_tlx_pair_items() -> list[str]:
    """The 15 canonical pair items, ``pair:mental|physical`` ... ``pair:effort|frustration``."""
    return [nasa_tlx_pair_item(a, b) for a, b in itertools.combinations(NASA_TLX_SUBSCALES, 2)]


def parse_pair_item(item: str) -> tuple[str, str]:
    """``"pair:<a>|<b>"`` -> ``(a, b)``; anything else is an :class:`AnalysisError`."""
    body = item[len(PAIR_PREFIX) :] if item.startswith(PAIR_PREFIX) else None
    parts = body.split("|") if body is not None else []
    if len(parts) != 2:
        raise AnalysisError(
            f"NASA-TLX pair item {item!r} is malformed; expected 'pair:<a>|<b>' with a, b in "
            f"{', '.join(NASA_TLX_SUBSCALES)} (e.g. {nasa_tlx_pair_item('mental', 'physical')!r})"
        )
    nasa_tlx_pair_item(parts[0], parts[1])  # validates the names
    return parts[0], parts[1]


def nasa_tlx_weights(choices: Mapping[str, float]) -> dict[str, int]:
    """Subscale weights from the 15 pair choices.

    Args:
        choices: Pair item name (``pair:<a>|<b>``) -> score, 0 if ``a`` was chosen, 1 if ``b``.

    Returns:
        Subscale -> number of times it was chosen; the weights sum to 15.

    Raises:
        AnalysisError: A pair is missing, repeated, or scored other than 0 or 1.
    """
    weights = dict.fromkeys(NASA_TLX_SUBSCALES, 0)
    seen: set[frozenset[str]] = set()
    for item, score in choices.items():
        a, b = parse_pair_item(item)
        pair = frozenset((a, b))
        if pair in seen:
            raise AnalysisError(f"NASA-TLX pair {a}|{b} is answered twice (as {item!r})")
        seen.add(pair)
        if score not in (0, 1):
            raise AnalysisError(f"NASA-TLX pair item {item!r} has score {score!r}; expected 0 ({a} chosen) or 1 ({b} chosen)")
        weights[b if score == 1 else a] += 1
    missing = [f"{a}|{b}" for a, b in itertools.combinations(NASA_TLX_SUBSCALES, 2) if frozenset((a, b)) not in seen]
    if missing:
        raise AnalysisError(f"NASA-TLX weighting needs all 15 pairs; missing {len(missing)}: {', '.join(missing)}")
    return weights


def nasa_tlx_raw(ratings: Mapping[str, float]) -> float:
    """Raw TLX: the mean of the six subscale ratings (0-100). Missing subscales are an error."""
    missing = [name for name in NASA_TLX_SUBSCALES if name not in ratings or not math.isfinite(ratings[name])]
    if missing:
        raise AnalysisError(f"raw NASA-TLX needs all six subscales; missing {', '.join(missing)}")
    return float(np.mean([ratings[name] for name in NASA_TLX_SUBSCALES]))


def nasa_tlx_weighted(ratings: Mapping[str, float], weights: Mapping[str, int]) -> float:
    """Weighted TLX: ``Σ w_i r_i / 15`` over the six subscales."""
    nasa_tlx_raw(ratings)  # validates that all six are present
    total = sum(weights.get(name, 0) for name in NASA_TLX_SUBSCALES)
    if total != 15:
        raise AnalysisError(f"NASA-TLX weights must sum to 15, got {total}")
    return float(sum(weights[name] * ratings[name] for name in NASA_TLX_SUBSCALES) / 15.0)


@dataclass
class ScoredSurveys:
    """Survey metrics in long format plus what the scorer noticed.

    Attributes:
        values: Columns ``study, participant, cohort, task, condition, metric, value``; one row per
            participant, (task, condition) and metric.
        warnings: Human-readable notes about the data (unexpected items, incomplete instruments...).
    """

    values: pd.DataFrame
    warnings: list[str] = field(default_factory=list)


def _summarise_keys(keys: list[tuple], limit: int = 3) -> str:
    shown = ["/".join(str(part) for part in key[1:]) for key in keys[:limit]]  # drop the study
    more = f" and {len(keys) - limit} more" if len(keys) > limit else ""
    return ", ".join(shown) + more


def score_surveys(surveys: pd.DataFrame) -> ScoredSurveys:
    """Per-item metrics and composites for every participant and (task, condition).

    Args:
        surveys: The rows of ``surveys.csv`` (columns :data:`SURVEY_COLUMNS`); missing ``study``,
            ``cohort`` and ``task`` values are allowed.

    Returns:
        :class:`ScoredSurveys`. Repeated answers to one item are averaged (and reported).

    Raises:
        AnalysisError: A column or instrument is unknown, a score is not a number, or a pair item is
            malformed.
    """
    missing = [column for column in SURVEY_COLUMNS if column not in surveys.columns]
    if missing:
        raise AnalysisError(f"surveys.csv lacks column(s) {', '.join(missing)}; expected {', '.join(SURVEY_COLUMNS)}")
    warnings: list[str] = []
    frame = surveys.loc[:, list(SURVEY_COLUMNS)].copy()
    frame["instrument"] = frame["instrument"].astype(str).str.strip()
    frame["item"] = frame["item"].astype(str).str.strip()
    unknown = sorted(set(frame["instrument"]) - set(INSTRUMENTS))
    if unknown:
        raise AnalysisError(f"unknown survey instrument(s) {', '.join(unknown)}; known: {', '.join(INSTRUMENTS)}")
    scores = pd.to_numeric(frame["score"], errors="coerce")
    bad = frame.loc[scores.isna() & frame["score"].notna(), "score"]
    if not bad.empty:
        raise AnalysisError(f"survey scores must be numbers; got {', '.join(map(repr, bad.unique()[:5]))}")
    frame["score"] = scores
    frame = frame.dropna(subset=["score"])
    for pair_item in frame.loc[frame["item"].str.startswith(PAIR_PREFIX), "item"].unique():
        parse_pair_item(pair_item)
    misplaced = frame[frame["item"].str.startswith(PAIR_PREFIX) & (frame["instrument"] != "nasa_tlx")]
    if not misplaced.empty:
        raise AnalysisError(f"pair items belong to instrument nasa_tlx, found under {', '.join(misplaced['instrument'].unique())}")

    keys = list(RESPONSE_KEYS)
    for column in keys:
        frame[column] = frame[column].astype(object).where(frame[column].notna(), "")
    duplicated = frame.duplicated(keys + ["instrument", "item"], keep=False)
    if duplicated.any():
        n = int(frame[duplicated].groupby(keys + ["instrument", "item"]).ngroups)
        warnings.append(f"{n} survey item(s) were answered more than once for the same participant and condition; their scores were averaged")
    answers = frame.groupby(keys + ["instrument", "item"], sort=False, dropna=False)["score"].mean().reset_index()

    for instrument, (expected, (low, high)) in INSTRUMENTS.items():
        rows = answers[(answers["instrument"] == instrument) & ~answers["item"].str.startswith(PAIR_PREFIX)]
        unexpected = sorted(set(rows["item"]) - set(expected))
        if unexpected:
            warnings.append(f"{instrument}: unexpected item(s) {', '.join(unexpected)} (expected {', '.join(expected)}); kept as metrics")
        out_of_range = rows[(rows["score"] < low) | (rows["score"] > high)]
        if not out_of_range.empty:
            warnings.append(f"{instrument}: {len(out_of_range)} score(s) outside [{low:g}, {high:g}]")

    records: list[dict] = []
    is_pair = answers["item"].str.startswith(PAIR_PREFIX)
    for row in answers[~is_pair].itertuples(index=False):
        records.append({**{k: getattr(row, k) for k in keys}, "metric": f"{row.instrument}.{row.item}", "value": float(row.score)})

    incomplete_competence: list[tuple] = []
    for key, group in answers[answers["instrument"] == "competence"].groupby(keys, sort=False, dropna=False):
        present = dict(zip(group["item"], group["score"]))
        if all(item in present for item in COMPETENCE_ITEMS):
            score = float(np.mean([present[item] for item in COMPETENCE_ITEMS]))
        else:
            incomplete_competence.append(key)
            continue
        records.append({**dict(zip(keys, key)), "metric": "competence.score", "value": score})
    if incomplete_competence:
        warnings.append(
            f"competence.score is missing for {len(incomplete_competence)} response(s) without all four items "
            f"({_summarise_keys(incomplete_competence)})"
        )

    incomplete_raw: list[tuple] = []
    weighted_problems: list[str] = []
    for key, group in answers[answers["instrument"] == "nasa_tlx"].groupby(keys, sort=False, dropna=False):
        pairs = group["item"].str.startswith(PAIR_PREFIX)
        ratings = dict(zip(group.loc[~pairs, "item"], group.loc[~pairs, "score"]))
        try:
            raw = nasa_tlx_raw(ratings)
        except AnalysisError:
            incomplete_raw.append(key)
            continue
        records.append({**dict(zip(keys, key)), "metric": "nasa_tlx.raw", "value": raw})
        if not pairs.any():
            continue
        try:
            weights = nasa_tlx_weights(dict(zip(group.loc[pairs, "item"], group.loc[pairs, "score"])))
        except AnalysisError as exc:
            weighted_problems.append(f"{'/'.join(str(part) for part in key[1:])}: {exc}")
            continue
        records.append({**dict(zip(keys, key)), "metric": "nasa_tlx.weighted", "value": nasa_tlx_weighted(ratings, weights)})
    if incomplete_raw:
        warnings.append(
            f"nasa_tlx.raw is missing for {len(incomplete_raw)} response(s) without all six subscales ({_summarise_keys(incomplete_raw)})"
        )
    if weighted_problems:
        shown = "; ".join(weighted_problems[:3]) + (f"; and {len(weighted_problems) - 3} more" if len(weighted_problems) > 3 else "")
        warnings.append(f"nasa_tlx.weighted is missing for {len(weighted_problems)} response(s): {shown}")

    values = pd.DataFrame(records, columns=[*keys, "metric", "value"])
    return ScoredSurveys(values=values, warnings=warnings)
