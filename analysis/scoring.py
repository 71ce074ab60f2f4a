"""Survey scoring: composites and the NASA-TLX weighting, from the instruments' definitions.

``surveys.csv`` holds one row per answered item with the columns ``study, participant, cohort, task,
condition, instrument, item, score``. What each instrument's items are, their score range and
which composites they yield comes from the instrument definitions
(:mod:`server.protocols.instruments`): an export carries the ones its study used in
``instruments.json`` and :func:`analysis.dataset.load_export` passes them here; an export written
before that file existed is scored with the registered instruments. Instruments that share an
export name (``nasa_tlx_raw`` and ``nasa_tlx_weighted`` as ``nasa_tlx``) are scored as one
:class:`SurveyInstrument`. The registered ones are:

``competence`` (Table B.1, 1-7)
    ``user_confidence``, ``task_completion``, ``robot_navigation``, ``user_autonomy``.
    Composite ``competence.score`` = mean of the four items (rule ``mean``).

``likert`` (Table B.2, 1-7) and ``likert5`` (§4.1.2, 1-7)
    Kept per item.

``nasa_tlx``
    Ratings ``mental``, ``physical``, ``temporal``, ``performance``, ``effort``, ``frustration``, each
    0-100 in steps of 5, stored as given (higher is more workload; ``performance`` is already on the
    TLX scale where 0 is "perfect" and 100 "failure"). Composite ``nasa_tlx.raw`` = mean of the six.

    For the weighted TLX (rule ``pair_weighted_mean``) the 15 pairwise comparisons are items named
    ``pair:<a>|<b>`` with ``a`` and ``b`` two different subscales; the score is **0 when the
    participant chose ``a``** (the first name) as the larger contributor to workload and **1 when
    they chose ``b``**. The canonical items (:func:`nasa_tlx_pair_items`) list ``a`` before ``b`` in
    the subscale order above, e.g. ``pair:mental|physical``; the reverse order is read too, but each
    unordered pair may appear once. The weight ``w_i`` of a subscale is the number of pairs in which
    it was chosen (``Σ w_i = 15``), and ``nasa_tlx.weighted = Σ w_i r_i / 15``. It is computed only
    when all 15 pairs were answered; otherwise it is missing and the report says why.

Every non-pair item becomes a metric named ``<instrument>.<item>``, with one value per participant per
(task, condition). Items outside an instrument's list are kept as metrics too, and reported as
unexpected.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from analysis.errors import AnalysisError
from server.protocols.instruments import INSTRUMENTS as REGISTERED_INSTRUMENTS
from server.protocols.instruments import Composite, Instrument

PAIR_PREFIX = "pair:"


@dataclass(frozen=True)
class SurveyInstrument:
    """One instrument as ``surveys.csv`` names it, merged from the definitions that export under it.

    Attributes:
        name: The export name (``surveys.csv``'s ``instrument`` column).
        items: Rated item names, in display order.
        minimum: Lowest valid score of a rated item.
        maximum: Highest valid score of a rated item.
        composites: Composite scores, in table order (rules: ``mean``, ``pair_weighted_mean``).
        item_noun: What the items are called in notes ("items", "subscales").
        section: Heading of the instrument's section in the summary tables.
        labels: Item and composite name -> label for tables and figures.
        has_pairs: Whether pair items ``pair:<a>|<b>`` belong to it (weighted NASA-TLX).
    """

    name: str
    items: tuple[str, ...]
    minimum: float
    maximum: float
    composites: tuple[Composite, ...]
    item_noun: str
    section: str
    labels: dict[str, str]
    has_pairs: bool


def survey_catalogue(instruments: Iterable[Instrument]) -> dict[str, SurveyInstrument]:
    """Export name -> :class:`SurveyInstrument`, merging the definitions that share an export name
    (their items and composites in first-seen order), in the order the names first appear."""
    grouped: dict[str, list[Instrument]] = {}
    for instrument in instruments:
        grouped.setdefault(instrument.export_name, []).append(instrument)
    catalogue: dict[str, SurveyInstrument] = {}
    for name, members in grouped.items():
        first = members[0]
        items = {item.name: item for member in members for item in member.items}
        composites = {c.name: c for member in members for c in member.composites}
        labels = {**{n: item.metric_label for n, item in items.items()}, **{n: c.label for n, c in composites.items()}}
        catalogue[name] = SurveyInstrument(
            name=name,
            items=tuple(items),
            minimum=float(first.minimum),
            maximum=float(first.maximum),
            composites=tuple(composites.values()),
            item_noun=first.item_noun,
            section=first.section,
            labels=labels,
            has_pairs=any(member.pairs for member in members),
        )
    return catalogue


#: The registered instruments, by export name: what exports without ``instruments.json`` are scored with.
REGISTERED: dict[str, SurveyInstrument] = survey_catalogue(REGISTERED_INSTRUMENTS.get(n) for n in REGISTERED_INSTRUMENTS)

COMPETENCE_ITEMS: tuple[str, ...] = REGISTERED["competence"].items
LIKERT_ITEMS: tuple[str, ...] = REGISTERED["likert"].items
LIKERT5_ITEMS: tuple[str, ...] = REGISTERED["likert5"].items
NASA_TLX_SUBSCALES: tuple[str, ...] = REGISTERED["nasa_tlx"].items

SURVEY_COLUMNS: tuple[str, ...] = ("study", "participant", "cohort", "task", "condition", "instrument", "item", "score")
#: Columns that identify one participant's answers to one condition.
RESPONSE_KEYS: tuple[str, ...] = ("study", "participant", "cohort", "task", "condition")


_COUNT_WORDS = ("no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten", "eleven", "twelve")


def _count(n: int) -> str:
    return _COUNT_WORDS[n] if n < len(_COUNT_WORDS) else str(n)


def _subscales(subscales: Sequence[str] | None) -> tuple[str, ...]:
    return tuple(subscales) if subscales is not None else NASA_TLX_SUBSCALES


def nasa_tlx_pair_item(a: str, b: str, *, subscales: Sequence[str] | None = None) -> str:
    """The item name of the comparison between subscales ``a`` and ``b`` (score 0 = ``a`` chosen).

    ``subscales`` defaults to the registered NASA-TLX's; the scorer passes the exported ones."""
    known = _subscales(subscales)
    for name in (a, b):
        if name not in known:
            raise AnalysisError(f"unknown NASA-TLX subscale {name!r}; known: {', '.join(known)}")
    if a == b:
        raise AnalysisError(f"a NASA-TLX pair compares two different subscales, got {a!r} twice")
    return f"{PAIR_PREFIX}{a}|{b}"


def nasa_tlx_pair_items(*, subscales: Sequence[str] | None = None) -> list[str]:
    """The 15 canonical pair items, ``pair:mental|physical`` ... ``pair:effort|frustration``."""
    known = _subscales(subscales)
    return [nasa_tlx_pair_item(a, b, subscales=known) for a, b in itertools.combinations(known, 2)]


def parse_pair_item(item: str, *, subscales: Sequence[str] | None = None) -> tuple[str, str]:
    """``"pair:<a>|<b>"`` -> ``(a, b)``; anything else is an :class:`AnalysisError`."""
    known = _subscales(subscales)
    body = item[len(PAIR_PREFIX) :] if item.startswith(PAIR_PREFIX) else None
    parts = body.split("|") if body is not None else []
    if len(parts) != 2:
        raise AnalysisError(
            f"NASA-TLX pair item {item!r} is malformed; expected 'pair:<a>|<b>' with a, b in "
            f"{', '.join(known)} (e.g. {nasa_tlx_pair_item(known[0], known[1], subscales=known)!r})"
        )
    nasa_tlx_pair_item(parts[0], parts[1], subscales=known)  # validates the names
    return parts[0], parts[1]


def nasa_tlx_weights(choices: Mapping[str, float], *, subscales: Sequence[str] | None = None) -> dict[str, int]:
    """Subscale weights from the 15 pair choices.

    Args:
        choices: Pair item name (``pair:<a>|<b>``) -> score, 0 if ``a`` was chosen, 1 if ``b``.
        subscales: The subscales; defaults to the registered NASA-TLX's.

    Returns:
        Subscale -> number of times it was chosen; the weights sum to 15.

    Raises:
        AnalysisError: A pair is missing, repeated, or scored other than 0 or 1.
    """
    known = _subscales(subscales)
    n_pairs = len(known) * (len(known) - 1) // 2
    weights = dict.fromkeys(known, 0)
    seen: set[frozenset[str]] = set()
    for item, score in choices.items():
        a, b = parse_pair_item(item, subscales=known)
        pair = frozenset((a, b))
        if pair in seen:
            raise AnalysisError(f"NASA-TLX pair {a}|{b} is answered twice (as {item!r})")
        seen.add(pair)
        if score not in (0, 1):
            raise AnalysisError(f"NASA-TLX pair item {item!r} has score {score!r}; expected 0 ({a} chosen) or 1 ({b} chosen)")
        weights[b if score == 1 else a] += 1
    missing = [f"{a}|{b}" for a, b in itertools.combinations(known, 2) if frozenset((a, b)) not in seen]
    if missing:
        raise AnalysisError(f"NASA-TLX weighting needs all {n_pairs} pairs; missing {len(missing)}: {', '.join(missing)}")
    return weights


def nasa_tlx_raw(ratings: Mapping[str, float], *, subscales: Sequence[str] | None = None) -> float:
    """Raw TLX: the mean of the six subscale ratings (0-100). Missing subscales are an error."""
    known = _subscales(subscales)
    missing = [name for name in known if name not in ratings or not math.isfinite(ratings[name])]
    if missing:
        raise AnalysisError(f"raw NASA-TLX needs all {_count(len(known))} subscales; missing {', '.join(missing)}")
    return float(np.mean([ratings[name] for name in known]))


def nasa_tlx_weighted(ratings: Mapping[str, float], weights: Mapping[str, int], *, subscales: Sequence[str] | None = None) -> float:
    """Weighted TLX: ``Σ w_i r_i / 15`` over the six subscales."""
    known = _subscales(subscales)
    n_pairs = len(known) * (len(known) - 1) // 2
    nasa_tlx_raw(ratings, subscales=known)  # validates that all six are present
    total = sum(weights.get(name, 0) for name in known)
    if total != n_pairs:
        raise AnalysisError(f"NASA-TLX weights must sum to {n_pairs}, got {total}")
    return float(sum(weights[name] * ratings[name] for name in known) / float(n_pairs))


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


def score_surveys(surveys: pd.DataFrame, instruments: Mapping[str, SurveyInstrument] | None = None) -> ScoredSurveys:
    """Per-item metrics and composites for every participant and (task, condition).

    Args:
        surveys: The rows of ``surveys.csv`` (columns :data:`SURVEY_COLUMNS`); missing ``study``,
            ``cohort`` and ``task`` values are allowed.
        instruments: The instruments to score with, by export name (:func:`survey_catalogue` of an
            export's ``instruments.json``); defaults to the registered ones (:data:`REGISTERED`).

    Returns:
        :class:`ScoredSurveys`. Repeated answers to one item are averaged (and reported).

    Raises:
        AnalysisError: A column or instrument is unknown, a score is not a number, or a pair item is
            malformed.
    """
    catalogue = REGISTERED if instruments is None else instruments
    missing = [column for column in SURVEY_COLUMNS if column not in surveys.columns]
    if missing:
        raise AnalysisError(f"surveys.csv lacks column(s) {', '.join(missing)}; expected {', '.join(SURVEY_COLUMNS)}")
    warnings: list[str] = []
    frame = surveys.loc[:, list(SURVEY_COLUMNS)].copy()
    frame["instrument"] = frame["instrument"].astype(str).str.strip()
    frame["item"] = frame["item"].astype(str).str.strip()
    unknown = sorted(set(frame["instrument"]) - set(catalogue))
    if unknown:
        raise AnalysisError(f"unknown survey instrument(s) {', '.join(unknown)}; known: {', '.join(catalogue)}")
    scores = pd.to_numeric(frame["score"], errors="coerce")
    bad = frame.loc[scores.isna() & frame["score"].notna(), "score"]
    if not bad.empty:
        raise AnalysisError(f"survey scores must be numbers; got {', '.join(map(repr, bad.unique()[:5]))}")
    frame["score"] = scores
    frame = frame.dropna(subset=["score"])
    with_pairs = [name for name, instrument in catalogue.items() if instrument.has_pairs]
    is_pair_row = frame["item"].str.startswith(PAIR_PREFIX)
    misplaced = frame[is_pair_row & ~frame["instrument"].isin(with_pairs)]
    for pair_item, owner in frame.loc[is_pair_row, ["item", "instrument"]].drop_duplicates("item").itertuples(index=False):
        parse_pair_item(pair_item, subscales=catalogue[owner].items if owner in with_pairs else None)
    if not misplaced.empty:
        owners = ", ".join(with_pairs) or "(none of the export's instruments)"
        raise AnalysisError(f"pair items belong to instrument {owners}, found under {', '.join(misplaced['instrument'].unique())}")

    keys = list(RESPONSE_KEYS)
    for column in keys:
        frame[column] = frame[column].astype(object).where(frame[column].notna(), "")
    duplicated = frame.duplicated(keys + ["instrument", "item"], keep=False)
    if duplicated.any():
        n = int(frame[duplicated].groupby(keys + ["instrument", "item"]).ngroups)
        warnings.append(f"{n} survey item(s) were answered more than once for the same participant and condition; their scores were averaged")
    answers = frame.groupby(keys + ["instrument", "item"], sort=False, dropna=False)["score"].mean().reset_index()

    for name, instrument in catalogue.items():
        expected, low, high = instrument.items, instrument.minimum, instrument.maximum
        rows = answers[(answers["instrument"] == name) & ~answers["item"].str.startswith(PAIR_PREFIX)]
        unexpected = sorted(set(rows["item"]) - set(expected))
        if unexpected:
            warnings.append(f"{name}: unexpected item(s) {', '.join(unexpected)} (expected {', '.join(expected)}); kept as metrics")
        out_of_range = rows[(rows["score"] < low) | (rows["score"] > high)]
        if not out_of_range.empty:
            warnings.append(f"{name}: {len(out_of_range)} score(s) outside [{low:g}, {high:g}]")

    records: list[dict] = []
    is_pair = answers["item"].str.startswith(PAIR_PREFIX)
    for row in answers[~is_pair].itertuples(index=False):
        records.append({**{k: getattr(row, k) for k in keys}, "metric": f"{row.instrument}.{row.item}", "value": float(row.score)})
    for name, instrument in catalogue.items():
        if instrument.composites:
            records += _composites(answers[answers["instrument"] == name], instrument, keys, warnings)

    values = pd.DataFrame(records, columns=[*keys, "metric", "value"])
    return ScoredSurveys(values=values, warnings=warnings)


def _composites(answers: pd.DataFrame, instrument: SurveyInstrument, keys: list[str], warnings: list[str]) -> list[dict]:
    """The composite records of one instrument's responses, by each composite's rule; what could not
    be scored goes to ``warnings``, one line per composite."""
    records: list[dict] = []
    incomplete: dict[str, list[tuple]] = {c.name: [] for c in instrument.composites}
    problems: dict[str, list[str]] = {c.name: [] for c in instrument.composites}
    for key, group in answers.groupby(keys, sort=False, dropna=False):
        pairs = group["item"].str.startswith(PAIR_PREFIX)
        ratings = dict(zip(group.loc[~pairs, "item"], group.loc[~pairs, "score"]))
        complete = all(item in ratings for item in instrument.items)
        for composite in instrument.composites:
            if composite.rule == "mean":
                if not complete:
                    incomplete[composite.name].append(key)
                    continue
                value = float(np.mean([ratings[item] for item in instrument.items]))
            elif composite.rule == "pair_weighted_mean":
                if not complete or not pairs.any():
                    continue  # an incomplete response is reported by the mean; no pairs, no weighting
                try:
                    choices = dict(zip(group.loc[pairs, "item"], group.loc[pairs, "score"]))
                    weights = nasa_tlx_weights(choices, subscales=instrument.items)
                except AnalysisError as exc:
                    problems[composite.name].append(f"{'/'.join(str(part) for part in key[1:])}: {exc}")
                    continue
                value = nasa_tlx_weighted(ratings, weights, subscales=instrument.items)
            else:
                raise AnalysisError(
                    f"instrument {instrument.name!r} asks for composite rule {composite.rule!r}; known: mean, pair_weighted_mean"
                )
            records.append({**dict(zip(keys, key)), "metric": f"{instrument.name}.{composite.name}", "value": value})
    for composite in instrument.composites:
        metric = f"{instrument.name}.{composite.name}"
        if missed := incomplete[composite.name]:
            warnings.append(
                f"{metric} is missing for {len(missed)} response(s) without all {_count(len(instrument.items))} "
                f"{instrument.item_noun} ({_summarise_keys(missed)})"
            )
        if found := problems[composite.name]:
            shown = "; ".join(found[:3]) + (f"; and {len(found) - 3} more" if len(found) > 3 else "")
            warnings.append(f"{metric} is missing for {len(found)} response(s): {shown}")
    return records
