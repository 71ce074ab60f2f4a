"""Reading an export directory and turning it into long-format observations.

An export directory (``teleop-study export``) holds ``trials.csv``, ``surveys.csv`` and the tick
logs (``ticks.parquet``, a file or a directory of Parquet files), and ``instruments.json``: the
definitions of the survey instruments the study used, which the surveys are scored with (an export
written before that file existed is scored with the registered instruments). Only ``trials.csv`` is
required.
When tick logs are present, the tick-derived metrics (mode switches, time per mode, smoothness) are
recomputed from them with :mod:`analysis.metrics`; otherwise they are read from ``trials.csv`` as
they stand.

Observations are a long frame with the columns ``kind, task, cohort, metric, condition, participant,
trial, value``: one row per non-practice trial and trial metric (``kind == "trial"``), and one per
participant, (task, condition) and survey metric (``kind == "survey"``). A missing cohort or task is
labelled ``"all"``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.design import AnalysisPlan, parse_plan
from analysis.errors import AnalysisError
from analysis.metrics import TICK_COLUMNS, TRIAL_KEYS, tick_metrics_by_trial
from analysis.scoring import REGISTERED, ScoredSurveys, SurveyInstrument, score_surveys, survey_catalogue

TRIAL_ID_COLUMNS: tuple[str, ...] = ("study", "participant", "cohort", "task", "condition", "trial", "practice")
#: The columns of ``trials.csv`` that the storage issue defines, then the extra smoothness columns.
TRIAL_COLUMNS: tuple[str, ...] = (
    *TRIAL_ID_COLUMNS,
    "success", "outcome", "duration_s", "resets_voluntary", "resets_involuntary", "mode_switches",
    "mode_1_time_s", "mode_2_time_s", "mode_3_time_s", "joystick_smoothness", "robot_smoothness",
)
SMOOTHNESS_COLUMNS: tuple[str, ...] = ("joystick_sparc", "joystick_ldlj", "robot_sparc", "robot_ldlj")
#: Subtask outcomes of Fig. 4.9, in display order; other values found in the data follow them.
OUTCOMES: tuple[str, ...] = ("complete", "just_missed_pour", "partial", "failed")
#: Placeholder for a missing task or cohort.
ALL = "all"
OBSERVATION_COLUMNS: tuple[str, ...] = ("kind", "task", "cohort", "metric", "condition", "participant", "trial", "value")

_MODE_TIME = re.compile(r"^mode_(\d+)_time_s$")
_TRUE = {"true", "1", "1.0", "yes", "y", "t"}
_FALSE = {"false", "0", "0.0", "no", "n", "f"}


@dataclass
class Export:
    """A loaded export directory.

    Attributes:
        directory: Where it was read from.
        trials: Every trial (practice included), typed: ``practice`` bool, ``success`` 0/1 float,
            metric columns float, keys as strings.
        surveys: Scored surveys (empty when there is no ``surveys.csv``).
        instruments: The survey instruments they were scored with, by export name: those of the
            export's ``instruments.json``, or the registered ones for an export without it.
        tick_trials: Number of trials whose tick-derived metrics were recomputed from tick logs.
        notes: What the loader noticed, for the report.
        plan: The comparisons the study declares (``analysis.json``, or the ``analysis:`` block of
            the latest ``protocol_v<N>.yaml``); None when it declares none.
        plan_source: The file the plan came from.
    """

    directory: Path
    trials: pd.DataFrame
    surveys: ScoredSurveys
    instruments: dict[str, SurveyInstrument] = field(default_factory=lambda: dict(REGISTERED))
    tick_trials: int = 0
    notes: list[str] = field(default_factory=list)
    plan: AnalysisPlan | None = None
    plan_source: str = ""


_PROTOCOL_FILE = re.compile(r"^protocol_v(\d+)\.ya?ml$")


def read_plan(path: Path) -> AnalysisPlan | None:
    """The comparisons of a file: ``analysis.json`` (the plan itself), or a protocol YAML file's
    ``analysis:`` block (None when it has none).

    Raises:
        AnalysisError: The file cannot be read or the plan is invalid.
    """
    import json

    import yaml

    try:
        text = path.read_text(encoding="utf-8")
        data = json.loads(text) if path.suffix == ".json" else (yaml.safe_load(text) or {}).get("analysis")
    except (OSError, ValueError, yaml.YAMLError, AttributeError) as exc:
        raise AnalysisError(f"cannot read the comparisons of {path}: {exc}") from None
    return None if data is None else parse_plan(data, source=str(path))


def find_plan(directory: Path) -> tuple[AnalysisPlan | None, str]:
    """The plan an export carries and the file it came from (see :attr:`Export.plan`)."""
    candidates = [directory / "analysis.json"]
    versions = sorted((int(m.group(1)), p) for p in directory.glob("protocol_v*.y*ml") if (m := _PROTOCOL_FILE.match(p.name)))
    if versions:
        candidates.append(versions[-1][1])
    for path in candidates:
        if path.exists():
            plan = read_plan(path)
            if plan is not None:
                return plan, path.name
    return None, ""


def _label(series: pd.Series) -> pd.Series:
    """Strings for key columns; missing and empty values become ``"all"``. Categorical columns (tick
    logs) are relabelled per category and stay categorical, so a large log is not copied row by row."""
    if isinstance(series.dtype, pd.CategoricalDtype):
        categories = pd.Series(series.cat.categories)
        labels = _label(categories).tolist()
        codes = series.cat.codes.to_numpy()
        lookup = np.array(labels + [ALL], dtype=object)  # code -1 (missing) -> "all"
        return pd.Series(pd.Categorical(lookup[codes]), index=series.index)
    text = series.astype(object).where(series.notna(), "").astype(str).str.strip()
    return text.where(text != "", ALL)


def _trial_number(series: pd.Series, *, categorical: bool = False) -> pd.Series:
    def one(value: object) -> str:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return ""
        if isinstance(value, (int, np.integer)) or (isinstance(value, (float, np.floating)) and float(value).is_integer()):
            return str(int(value))
        text = str(value).strip()
        return str(int(float(text))) if re.fullmatch(r"-?\d+(\.0+)?", text) else text

    codes, uniques = pd.factorize(series.astype(object), use_na_sentinel=True)
    lookup = np.array([one(value) for value in uniques] + [""], dtype=object)  # code -1 (missing) -> ""
    labels = lookup[codes]
    return pd.Series(pd.Categorical(labels) if categorical else labels.astype(str), index=series.index)


def _to_bool(series: pd.Series, column: str) -> pd.Series:
    """0/1 floats (NaN for missing) from booleans, numbers or yes/no strings."""

    def one(value: object) -> float:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return math.nan
        if isinstance(value, (bool, np.bool_)):
            return float(value)
        text = str(value).strip().lower()
        if text == "" or text == "nan":
            return math.nan
        if text in _TRUE:
            return 1.0
        if text in _FALSE:
            return 0.0
        raise AnalysisError(f"trials.csv column {column!r} must be true/false or 1/0, got {value!r}")

    return series.map(one).astype(float)


def _key_frame(frame: pd.DataFrame, *, categorical: bool = False) -> pd.DataFrame:
    keys = frame.loc[:, list(TRIAL_KEYS)].copy()
    for column in TRIAL_KEYS:
        keys[column] = _trial_number(keys[column], categorical=categorical) if column == "trial" else _label(keys[column])
    return keys


def mode_time_columns_in(columns) -> list[str]:
    """The ``mode_<k>_time_s`` columns among ``columns``, by k."""
    found = [(int(m.group(1)), c) for c in columns if (m := _MODE_TIME.match(str(c)))]
    return [c for _, c in sorted(found)]


def read_trials(path: Path) -> pd.DataFrame:
    """Read and type ``trials.csv``; required are the columns :data:`TRIAL_ID_COLUMNS`."""
    try:
        trials = pd.read_csv(path, dtype={c: str for c in ("study", "participant", "cohort", "task", "condition", "outcome")})
    except pd.errors.EmptyDataError:
        raise AnalysisError(f"{path} is empty; expected a header with {', '.join(TRIAL_COLUMNS)}") from None
    missing = [c for c in TRIAL_ID_COLUMNS if c not in trials.columns]
    if missing:
        raise AnalysisError(
            f"{path.name} lacks column(s) {', '.join(missing)}; an export's trials.csv has {', '.join(TRIAL_COLUMNS)}"
        )
    keys = _key_frame(trials)
    for column in TRIAL_KEYS:
        trials[column] = keys[column]
    trials["practice"] = _to_bool(trials["practice"], "practice").fillna(0.0).astype(bool)
    if "success" in trials.columns:
        trials["success"] = _to_bool(trials["success"], "success")
    if "outcome" in trials.columns:
        outcome = trials["outcome"].astype(object).where(trials["outcome"].notna(), "").astype(str).str.strip()
        trials["outcome"] = outcome.where(outcome != "", None)
    for column in trials.columns:
        if column in TRIAL_ID_COLUMNS or column in ("success", "outcome"):
            continue
        converted = pd.to_numeric(trials[column], errors="coerce")
        if converted.isna().sum() > trials[column].isna().sum():
            raise AnalysisError(f"{path.name} column {column!r} must be numeric; got {trials[column][converted.isna() & trials[column].notna()].iloc[0]!r}")
        trials[column] = converted.astype(float)
    duplicated = trials.duplicated(list(TRIAL_KEYS), keep=False)
    if duplicated.any():
        first = trials.loc[duplicated, list(TRIAL_KEYS)].iloc[0].tolist()
        raise AnalysisError(f"{path.name} has {int(duplicated.sum())} rows for the same trial (first: {'/'.join(first)}); each trial appears once")
    return trials


def _read_ticks(directory: Path) -> pd.DataFrame | None:
    """The columns of the tick logs that the metrics need, or None without tick logs.

    ``ticks.parquet`` may be one file or a directory of Parquet files (a dataset); ``ticks/`` is read
    too. Only :data:`~analysis.metrics.TICK_COLUMNS` and the trial keys are loaded, with the key
    columns as categoricals, to keep a study's tick logs in memory.
    """
    import pyarrow.dataset

    path = next((p for p in (directory / "ticks.parquet", directory / "ticks") if p.exists()), None)
    if path is None:
        return None
    try:
        dataset = pyarrow.dataset.dataset(path, format="parquet")
    except Exception as exc:  # pyarrow raises several types for unreadable files
        raise AnalysisError(f"cannot read tick logs {path}: {exc}") from exc
    needed = [*TRIAL_KEYS, *TICK_COLUMNS]
    missing = [column for column in needed if column not in dataset.schema.names]
    if missing:
        raise AnalysisError(f"tick logs {path.name} lack column(s) {', '.join(missing)}; expected {', '.join(needed)}")
    return dataset.to_table(columns=needed).to_pandas(strings_to_categorical=True)


def _apply_tick_metrics(trials: pd.DataFrame, ticks: pd.DataFrame, notes: list[str]) -> int:
    """Replace the tick-derived columns of ``trials`` by values recomputed from ``ticks``."""
    keys = _key_frame(ticks, categorical=True)
    ticks = ticks.drop(columns=[c for c in TRIAL_KEYS if c in ticks.columns]).join(keys)
    derived = tick_metrics_by_trial(ticks)
    if derived.empty:
        notes.append("the tick logs hold no usable trial; tick-derived metrics are read from trials.csv")
        return 0
    merged = trials[list(TRIAL_KEYS)].merge(derived, on=list(TRIAL_KEYS), how="left", indicator=True)
    matched = (merged["_merge"] == "both").to_numpy()
    unmatched = len(derived) - int(matched.sum())
    if unmatched > 0:
        notes.append(f"{unmatched} trial(s) in the tick logs have no row in trials.csv and were ignored")
    changed: dict[str, int] = {}
    for column in derived.columns:
        if column in TRIAL_KEYS:
            continue
        new = merged[column].to_numpy(dtype=float)
        old = trials[column].to_numpy(dtype=float) if column in trials.columns else np.full(len(trials), np.nan)
        if _MODE_TIME.match(column):
            new = np.where(np.isfinite(old) | (new != 0) | (column not in trials.columns), new, old)  # NaN: mode not offered
        use = matched & ~np.isnan(new)
        differs = use & np.isfinite(old) & ~np.isclose(old, new, rtol=1e-6, atol=1e-9)
        if differs.any():
            changed[column] = int(differs.sum())
        result = old.copy()
        result[use] = new[use]
        trials[column] = result
    n = int(matched.sum())
    notes.append(f"tick-derived metrics (mode switches, time per mode, smoothness) recomputed from the tick logs for {n} of {len(trials)} trials")
    if changed:
        notes.append(
            "recomputed values differ from trials.csv for "
            + ", ".join(f"{column} ({count} trials)" for column, count in changed.items())
            + "; the tick-derived values are used"
        )
    return n


#: Trials whose simulation ran slower than this fraction of real time are named in the notes.
SLOW_TRIAL_RTF = 0.99


def _note_timing(trials: pd.DataFrame, notes: list[str]) -> None:
    """Name the live trials that the server did not simulate in real time (``real_time_factor``
    below :data:`SLOW_TRIAL_RTF`): the participant saw a slowed robot and a longer trial."""
    if "real_time_factor" not in trials.columns:
        return
    rtf = trials["real_time_factor"]
    slow = trials[rtf < SLOW_TRIAL_RTF]
    if len(slow):
        names = ", ".join(f"{r.participant}/{r.task}/{r.condition}/{r.trial}" for r in slow.head(5).itertuples())
        more = f" and {len(slow) - 5} more" if len(slow) > 5 else ""
        notes.append(
            f"{len(slow)} of {int(rtf.notna().sum())} live trials ran slower than real time "
            f"(real_time_factor below {SLOW_TRIAL_RTF}, lowest {rtf.min():.3f}): {names}{more}"
        )


def read_instruments(directory: Path) -> dict[str, SurveyInstrument]:
    """The survey instruments an export carries (``instruments.json``), by export name; the
    registered ones for an export written before the file existed."""
    import json

    from server.kernel.errors import TeleopStudyError
    from server.protocols.instruments import instruments_from_document

    path = directory / "instruments.json"
    if not path.exists():
        return dict(REGISTERED)
    try:
        return survey_catalogue(instruments_from_document(json.loads(path.read_text(encoding="utf-8"))))
    except (OSError, ValueError, TeleopStudyError) as exc:
        raise AnalysisError(f"cannot read {path}: {exc}") from None


def load_export(directory: str | Path) -> Export:
    """Read an export directory.

    Raises:
        AnalysisError: ``trials.csv`` is missing or malformed, or a survey item is malformed.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise AnalysisError(f"export directory {directory} does not exist; pass the DIR written by `teleop-study export`")
    trials_path = directory / "trials.csv"
    if not trials_path.exists():
        raise AnalysisError(f"{directory} holds no trials.csv; an export directory holds trials.csv and surveys.csv (teleop-study export)")
    notes: list[str] = []
    trials = read_trials(trials_path)
    studies = sorted(set(trials["study"]) - {ALL})
    if len(studies) > 1:
        notes.append(f"the export holds {len(studies)} studies ({', '.join(studies)}); they are analysed together, per task and cohort")
    _note_timing(trials, notes)
    ticks = _read_ticks(directory)
    tick_trials = _apply_tick_metrics(trials, ticks, notes) if ticks is not None else 0
    if ticks is None:
        notes.append("no tick logs; tick-derived metrics are read from trials.csv as they stand")
    surveys_path = directory / "surveys.csv"
    if surveys_path.exists():
        try:
            raw = pd.read_csv(surveys_path, dtype={c: str for c in ("study", "participant", "cohort", "task", "condition", "instrument", "item")})
        except pd.errors.EmptyDataError:
            raw = pd.DataFrame(columns=["study", "participant", "cohort", "task", "condition", "instrument", "item", "score"])
        instruments = read_instruments(directory)
        scored = score_surveys(raw, instruments)
        for column in ("study", "participant", "cohort", "task", "condition"):
            scored.values[column] = _label(scored.values[column])
    else:
        notes.append("no surveys.csv; survey metrics are absent")
        instruments = dict(REGISTERED)
        scored = ScoredSurveys(values=pd.DataFrame(columns=["study", "participant", "cohort", "task", "condition", "metric", "value"]))
    plan, plan_source = find_plan(directory)
    return Export(directory=directory, trials=trials, surveys=scored, instruments=instruments, tick_trials=tick_trials, notes=notes,
                  plan=plan, plan_source=plan_source)


def outcome_categories(outcomes: pd.Series) -> list[str]:
    """The outcome values in display order: :data:`OUTCOMES`, then any others alphabetically."""
    present = set(outcomes.dropna().astype(str))
    return list(OUTCOMES) + sorted(present - set(OUTCOMES))


def trial_metric_columns(trials: pd.DataFrame, notes: list[str] | None = None) -> list[str]:
    """The per-trial metric columns to analyse, in table order.

    ``joystick_sparc`` / ``robot_sparc`` are left out when they equal ``joystick_smoothness`` /
    ``robot_smoothness`` (which hold SPARC), so each value is tested once.
    """
    columns = [c for c in ("duration_s", "success", "mode_switches", "resets_involuntary", "resets_voluntary") if c in trials.columns]
    columns += mode_time_columns_in(trials.columns)
    for column in ("joystick_smoothness", "robot_smoothness", "joystick_ldlj", "robot_ldlj", "joystick_sparc", "robot_sparc"):
        if column not in trials.columns:
            continue
        if column.endswith("_sparc"):
            twin = column.replace("_sparc", "_smoothness")
            if twin in trials.columns and np.allclose(trials[column], trials[twin], equal_nan=True):
                if notes is not None:
                    notes.append(f"{column} equals {twin} (SPARC) and is reported once, as {twin}")
                continue
        columns.append(column)
    return columns


def trial_observations(trials: pd.DataFrame, notes: list[str] | None = None) -> pd.DataFrame:
    """One row per non-practice trial and metric; adds ``resets_total`` and ``outcome.<category>``."""
    test_trials = trials[~trials["practice"]].copy()
    if {"resets_voluntary", "resets_involuntary"} <= set(test_trials.columns):
        test_trials["resets_total"] = test_trials["resets_voluntary"] + test_trials["resets_involuntary"]
    columns = trial_metric_columns(test_trials, notes)
    if "resets_total" in test_trials.columns:
        columns.insert(columns.index("resets_voluntary") + 1, "resets_total")
    frames = []
    base = ["task", "cohort", "condition", "participant", "trial"]
    for column in columns:
        part = test_trials[base].copy()
        part["metric"] = column
        part["value"] = test_trials[column].to_numpy(dtype=float)
        frames.append(part)
    if "outcome" in test_trials.columns:
        for task, task_trials in test_trials.groupby("task", sort=False):
            if task_trials["outcome"].isna().all():
                continue
            for category in outcome_categories(task_trials["outcome"]):
                part = task_trials[base].copy()
                part["metric"] = f"outcome.{category}"
                part["value"] = np.where(task_trials["outcome"].isna(), np.nan, (task_trials["outcome"] == category).astype(float))
                frames.append(part)
    if not frames:
        return pd.DataFrame(columns=list(OBSERVATION_COLUMNS))
    observations = pd.concat(frames, ignore_index=True)
    observations["kind"] = "trial"
    return observations.loc[:, list(OBSERVATION_COLUMNS)]


def survey_observations(scored: ScoredSurveys) -> pd.DataFrame:
    """One row per participant, (task, condition) and survey metric."""
    values = scored.values
    observations = values.loc[:, ["task", "cohort", "metric", "condition", "participant", "value"]].copy()
    observations["trial"] = ""
    observations["kind"] = "survey"
    observations["value"] = observations["value"].astype(float)
    return observations.loc[:, list(OBSERVATION_COLUMNS)]


def observations(export: Export) -> pd.DataFrame:
    """Trial and survey observations of an export (see the module docstring)."""
    frames = [trial_observations(export.trials, export.notes), survey_observations(export.surveys)]
    frames = [frame for frame in frames if not frame.empty]
    if not frames:
        return pd.DataFrame(columns=list(OBSERVATION_COLUMNS))
    return pd.concat(frames, ignore_index=True)
