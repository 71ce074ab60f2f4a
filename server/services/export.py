"""De-identified export of a study for analysis.

``export_study`` writes a directory:

* ``trials.csv``: one row per finished trial (see :data:`TRIAL_COLUMNS`);
* ``surveys.csv``: one row per answered survey item (see :data:`SURVEY_COLUMNS`);
* ``ticks.parquet``: every tick of every finished trial, with the trial's key columns;
* ``events.csv``: every event of every finished trial;
* ``interrupted_trials.csv``: trial attempts cut off by a crash or a closed tab (repeated later);
* ``conditions.csv``: the label-to-condition key (analysts are unblinded);
* ``protocol_v<N>.yaml``: each protocol version as written;
* ``analysis.json``: the comparisons the latest version declares (its ``analysis:`` block);
* ``instruments.json``: the definitions of the survey instruments the study schedules (items,
  scales, composites and labels; :func:`server.protocols.instruments.instruments_document`), which
  the analysis scores ``surveys.csv`` with;
* ``README``: what every column means; ``manifest.json``: counts, hashes and provenance.

Participants appear only under their pseudonymous codes (``P0001``); link tokens, identities
(``participant_identities``), wall-clock times and accounts are never exported. Withdrawn
participants are left out, and so are the experimenters' test runs unless ``include_test_runs``. Per-mode times and smoothness are computed here from the tick logs by
:func:`analysis.metrics.trial_metrics_from_ticks`; resets and mode switches are counted from the
events.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import shutil
import tempfile
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.kernel.errors import TeleopStudyError
from server.protocols.instruments import get_instrument, instruments_document
from server.services import audit
from server.services._tx import committing
from server.services.studies import blinding_key, version_protocol
from server.storage.tables import (
    Block,
    Event,
    Participant,
    ProtocolVersion,
    Study,
    SurveyResponse,
    SurveySubmission,
    TickBatch,
    Trial,
    utcnow,
)
from server.storage.engine import begin_read_snapshot
from server.storage.migrate import head_revision
from server.storage.ticks import decode_batch

KEY_COLUMNS = ("study", "participant", "cohort", "task", "condition", "trial", "practice")
BASE_MODE_COLUMNS = ("mode_1_time_s", "mode_2_time_s", "mode_3_time_s")
#: The server's pacing of a live trial (from ``trials.timing``; empty for trials not run live).
TIMING_COLUMNS = ("missed_ticks", "real_time_factor")
TRIAL_COLUMNS = (
    *KEY_COLUMNS,
    "success",
    "outcome",
    "duration_s",
    "resets_voluntary",
    "resets_involuntary",
    "mode_switches",
    *BASE_MODE_COLUMNS,
    "joystick_smoothness",
    "robot_smoothness",
    "joystick_sparc",
    "joystick_ldlj",
    "robot_sparc",
    "robot_ldlj",
    *TIMING_COLUMNS,
)
SURVEY_COLUMNS = ("study", "participant", "cohort", "task", "condition", "instrument", "item", "score")
# Last column of trials.csv and surveys.csv: true for the data of simulated (pilot) participants.
SIMULATED_COLUMN = "simulated"
EVENT_COLUMNS = (*KEY_COLUMNS, "t", "kind", "detail")
INTERRUPTED_COLUMNS = (*KEY_COLUMNS, "attempt", "interruption", "duration_ticks_s")
CONDITION_COLUMNS = ("cohort", "block", "task", "label", "condition", "map", "checkpoint", "n_modes")
#: Tick columns stored as integers; every other tick column is float64.
INTEGER_TICK_COLUMNS = ("mode", "button_mode", "button_reset", "button_start")


class ExportError(TeleopStudyError):
    """The export directory cannot be written."""


@dataclass
class ExportSummary:
    """What an export wrote.

    Attributes:
        out_dir: The directory.
        files: File name -> SHA-256 of its contents.
        trials: Rows of ``trials.csv``.
        survey_items: Rows of ``surveys.csv``.
        ticks: Rows of ``ticks.parquet``.
        participants: Participants exported.
        withdrawn_excluded: Withdrawn participants left out.
        test_runs: Codes of the experimenters' test runs exported (only when asked for).
        test_runs_excluded: Test runs left out.
    """

    out_dir: Path
    files: dict[str, str] = field(default_factory=dict)
    trials: int = 0
    survey_items: int = 0
    ticks: int = 0
    participants: int = 0
    withdrawn_excluded: int = 0
    test_runs: list[str] = field(default_factory=list)
    test_runs_excluded: int = 0


@dataclass(frozen=True)
class _TrialKey:
    participant: Participant
    block: Block
    trial: Trial

    def values(self, study: Study) -> dict[str, Any]:
        return {
            "study": study.name,
            "participant": self.participant.code,
            "cohort": self.participant.cohort,
            "task": self.trial.task,
            "condition": self.trial.condition,
            "trial": self.trial.trial_number,
            "practice": self.trial.phase != "test",
        }


def _plan_order(participant: Participant) -> dict[str, int]:
    return {step["key"]: index for index, step in enumerate(participant.plan.get("steps", []))}


def export_zip(db: Session, study: Study, *, actor: str, include_test_runs: bool = False) -> Path:
    """Export the study (see :func:`export_study`) and zip it as ``<study>-export.zip`` (one folder ``<study>/`` inside) in a
    new temporary directory; returns the zip's path. The caller removes ``path.parent``."""
    workdir = Path(tempfile.mkdtemp(prefix="teleop-export-"))
    try:
        out = workdir / study.name
        export_study(db, study, out, actor=actor, include_test_runs=include_test_runs)
        archive = workdir / f"{study.name}-export.zip"
        with zipfile.ZipFile(archive, "w", compression=zipfile.ZIP_DEFLATED) as zipped:
            for path in sorted(out.iterdir()):
                zipped.write(path, arcname=f"{study.name}/{path.name}")
    except BaseException:
        shutil.rmtree(workdir, ignore_errors=True)
        raise
    return archive


def export_study(
    db: Session, study: Study, out_dir: str | Path, *, actor: str, include_test_runs: bool = False
) -> ExportSummary:
    """Write the study's de-identified export to ``out_dir`` (created; existing export files are
    replaced) and record the export in the audit log.

    Args:
        include_test_runs: Also export the experimenters' test runs (participants ``T001``, ...;
            the manifest lists them under ``test_runs``). By default they are left out.
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ExportError(f"cannot create export directory {str(out)!r}: {exc.strerror or exc}") from None
    with committing(db):
        audit.record(db, actor=actor, action="study.export", study_id=study.id, out_dir=str(out.resolve()),
                     include_test_runs=include_test_runs)
    # Read everything from one snapshot, without holding SQLite's write lock (live sessions go on).
    begin_read_snapshot(db)

    summary = ExportSummary(out_dir=out)
    participants = list(
        db.scalars(select(Participant).where(Participant.study_id == study.id).order_by(Participant.code))
    )
    summary.withdrawn_excluded = sum(p.status == "withdrawn" for p in participants)
    participants = [p for p in participants if p.status != "withdrawn"]
    summary.test_runs = [p.code for p in participants if p.test_run]
    if not include_test_runs:
        summary.test_runs_excluded = len(summary.test_runs)
        summary.test_runs = []
        participants = [p for p in participants if not p.test_run]
    summary.participants = len(participants)

    trials = _finished_trials(db, participants)
    tick_columns = _tick_columns(db, [key.trial.id for key in trials])
    trial_rows: list[dict[str, Any]] = []
    event_rows: list[dict[str, Any]] = []
    schema = _tick_schema(tick_columns)
    with pq.ParquetWriter(out / "ticks.parquet", schema, compression="zstd") as writer:
        for key in trials:
            keys = key.values(study)
            ticks = _trial_ticks(db, key.trial)
            if ticks is not None and len(ticks):
                summary.ticks += len(ticks)
                writer.write_table(_tick_table(ticks, keys, tick_columns, schema))
            events = list(db.scalars(select(Event).where(Event.trial_id == key.trial.id).order_by(Event.seq)))
            for event in events:
                event_rows.append({**keys, "t": event.t, "kind": event.kind, "detail": event.detail})
            trial_rows.append(_trial_row(keys, key.trial, events, ticks))
    summary.trials = len(trial_rows)

    mode_columns = _mode_columns(trial_rows)
    columns = [*TRIAL_COLUMNS, *mode_columns, SIMULATED_COLUMN]
    _write_csv(out / "trials.csv", columns, trial_rows)
    _write_csv(out / "events.csv", EVENT_COLUMNS, event_rows)
    _write_csv(out / "interrupted_trials.csv", INTERRUPTED_COLUMNS, _interrupted_rows(db, study, participants))
    survey_rows = list(_survey_rows(db, study, participants))
    summary.survey_items = len(survey_rows)
    _write_csv(out / "surveys.csv", (*SURVEY_COLUMNS, SIMULATED_COLUMN), survey_rows)

    versions = list(db.scalars(select(ProtocolVersion).where(ProtocolVersion.study_id == study.id).order_by(ProtocolVersion.version)))
    condition_rows = []
    seen = set()
    instruments: set[str] = set()
    for version in versions:
        (out / f"protocol_v{version.version}.yaml").write_text(version.source, encoding="utf-8")
        protocol = version_protocol(version)
        instruments.update(
            name for design in protocol.designs() for block in design.blocks if block.surveys is not None
            for name in block.surveys.instruments
        )
        for entry in blinding_key(protocol):
            row = {name: getattr(entry, name) for name in CONDITION_COLUMNS}
            marker = tuple(row.values())
            if marker not in seen:
                seen.add(marker)
                condition_rows.append(row)
    _write_csv(out / "conditions.csv", CONDITION_COLUMNS, condition_rows)
    latest = version_protocol(versions[-1]) if versions else None
    if latest is not None and latest.analysis is not None:
        plan = latest.analysis.model_dump(mode="json", exclude_none=True)
        (out / "analysis.json").write_text(json.dumps(plan, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    document = instruments_document(instruments)
    (out / "instruments.json").write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    (out / "README").write_text(_readme(study, mode_columns), encoding="utf-8")

    for path in sorted(out.iterdir()):
        if path.is_file() and path.name != "manifest.json":
            summary.files[path.name] = hashlib.sha256(path.read_bytes()).hexdigest()
    manifest = {
        "study": study.name,
        "title": study.title,
        "seed": study.seed,
        "exported_at": utcnow().isoformat(timespec="seconds"),
        "schema_revision": head_revision(),
        "protocol_versions": [v.version for v in versions],
        "participants": summary.participants,
        "withdrawn_excluded": summary.withdrawn_excluded,
        "test_runs": summary.test_runs,
        "test_runs_excluded": summary.test_runs_excluded,
        "trials": summary.trials,
        "survey_items": summary.survey_items,
        "ticks": summary.ticks,
        "smoothness": "joystick_smoothness and robot_smoothness are SPARC (spectral arc length)",
        "files": summary.files,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    db.commit()  # end the read snapshot (nothing was written; commit keeps loaded objects usable)
    return summary


def _finished_trials(db: Session, participants: list[Participant]) -> list[_TrialKey]:
    keys: list[_TrialKey] = []
    for participant in participants:
        order = _plan_order(participant)
        blocks = {b.id: b for b in db.scalars(select(Block).where(Block.participant_id == participant.id))}
        rows = db.scalars(select(Trial).where(Trial.participant_id == participant.id, Trial.status == "completed"))
        for trial in sorted(rows, key=lambda t: (order.get(t.step_key, 1 << 30), t.id)):
            keys.append(_TrialKey(participant, blocks[trial.block_id], trial))
    return keys


def _tick_columns(db: Session, trial_ids: list[int]) -> list[str]:
    """Union of the tick columns of these trials, in order of first appearance."""
    names: dict[str, None] = {}
    for chunk_start in range(0, len(trial_ids), 500):
        chunk = trial_ids[chunk_start : chunk_start + 500]
        for columns in db.scalars(select(TickBatch.columns).where(TickBatch.trial_id.in_(chunk)).order_by(TickBatch.id)):
            for name in columns:
                names.setdefault(name, None)
    return list(names)


def _tick_schema(tick_columns: list[str]) -> pa.Schema:
    fields = [
        pa.field("study", pa.string()),
        pa.field("participant", pa.string()),
        pa.field("cohort", pa.string()),
        pa.field("task", pa.string()),
        pa.field("condition", pa.string()),
        pa.field("trial", pa.int64()),
        pa.field("practice", pa.bool_()),
    ]
    for name in tick_columns:
        if name in KEY_COLUMNS:
            continue
        fields.append(pa.field(name, pa.int64() if name in INTEGER_TICK_COLUMNS else pa.float64()))
    return pa.schema(fields)


def _trial_ticks(db: Session, trial: Trial) -> pd.DataFrame | None:
    frames = []
    for batch in db.scalars(select(TickBatch).where(TickBatch.trial_id == trial.id).order_by(TickBatch.seq)):
        frames.append(pd.DataFrame(decode_batch(batch.data)))
    if not frames:
        return None
    ticks = pd.concat(frames, ignore_index=True)
    return ticks.sort_values("t", kind="stable").reset_index(drop=True)


def _tick_table(ticks: pd.DataFrame, keys: dict[str, Any], tick_columns: list[str], schema: pa.Schema) -> pa.Table:
    n = len(ticks)
    arrays = []
    for schema_field in schema:
        name = schema_field.name
        if name in KEY_COLUMNS:
            arrays.append(pa.array([keys[name]] * n, type=schema_field.type))
        elif name in ticks.columns:
            values = ticks[name].to_numpy()
            if pa.types.is_integer(schema_field.type):
                values = np.rint(values.astype(float)).astype(np.int64)
            arrays.append(pa.array(values, type=schema_field.type))
        else:
            arrays.append(pa.nulls(n, type=schema_field.type))
    return pa.Table.from_arrays(arrays, schema=schema)


def _trial_row(keys: dict[str, Any], trial: Trial, events: list[Event], ticks: pd.DataFrame | None) -> dict[str, Any]:
    from analysis.metrics import trial_metrics_from_ticks

    row: dict[str, Any] = dict(keys)
    row.update(
        simulated=bool(trial.participant.simulated),
        success=bool(trial.success),
        outcome=trial.outcome,
        duration_s=trial.duration_s,
        resets_voluntary=sum(e.kind == "reset_voluntary" for e in events),
        resets_involuntary=sum(e.kind == "reset_involuntary" for e in events),
        mode_switches=sum(e.kind == "mode_switch" for e in events),
    )
    metrics: dict[str, float] = {}
    if ticks is not None and len(ticks):
        metrics = trial_metrics_from_ticks(ticks, float(trial.control_rate_hz), n_modes=trial.n_modes)
    for column in TRIAL_COLUMNS[len(KEY_COLUMNS) + 6 : -len(TIMING_COLUMNS)]:
        row[column] = metrics.get(column, math.nan)
    for column, value in metrics.items():
        if column.startswith("mode_") and column.endswith("_time_s"):
            row[column] = value
    timing = trial.timing or {}
    row.update(missed_ticks=timing.get("missed_ticks"), real_time_factor=timing.get("real_time_factor"))
    return row


def _mode_columns(rows: list[dict[str, Any]]) -> list[str]:
    """Mode-time columns beyond the first three, when some map offers more modes (six in §4.1.3)."""
    extra = {c for row in rows for c in row if c.startswith("mode_") and c.endswith("_time_s")} - set(BASE_MODE_COLUMNS)
    return sorted(extra, key=lambda c: int(c.split("_")[1]))


def _interrupted_rows(db: Session, study: Study, participants: list[Participant]) -> Iterator[dict[str, Any]]:
    for participant in participants:
        blocks = {b.id: b for b in db.scalars(select(Block).where(Block.participant_id == participant.id))}
        for trial in db.scalars(
            select(Trial).where(Trial.participant_id == participant.id, Trial.status == "interrupted").order_by(Trial.id)
        ):
            last = db.scalar(select(TickBatch.t_end).where(TickBatch.trial_id == trial.id).order_by(TickBatch.t_end.desc()).limit(1))
            row = _TrialKey(participant, blocks[trial.block_id], trial).values(study)
            row.update(attempt=trial.attempt, interruption=trial.end_reason, duration_ticks_s=last)
            yield row


def _survey_rows(db: Session, study: Study, participants: list[Participant]) -> Iterator[dict[str, Any]]:
    for participant in participants:
        order = _plan_order(participant)
        submissions = list(db.scalars(select(SurveySubmission).where(SurveySubmission.participant_id == participant.id)))
        for submission in sorted(submissions, key=lambda s: (order.get(s.step_key, 1 << 30), s.id)):
            instrument = get_instrument(submission.instrument)
            for response in db.scalars(
                select(SurveyResponse).where(SurveyResponse.submission_id == submission.id).order_by(SurveyResponse.id)
            ):
                yield {
                    "study": study.name,
                    "participant": participant.code,
                    "cohort": participant.cohort,
                    "task": submission.task,
                    "condition": submission.condition,
                    "instrument": instrument.export_name,
                    "item": response.item,
                    "score": response.score,
                    SIMULATED_COLUMN: bool(participant.simulated),
                }


def _format(value: Any) -> Any:
    if isinstance(value, float) and math.isnan(value):
        return ""
    if value is None:
        return ""
    return value


def _write_csv(path: Path, columns: tuple[str, ...] | list[str], rows: list[dict[str, Any]] | Iterator[dict[str, Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({c: _format(row.get(c)) for c in columns})


def _readme(study: Study, extra_mode_columns: list[str]) -> str:
    extra = (
        f"\n  {', '.join(extra_mode_columns)}: the same for the further modes some maps offer.\n"
        if extra_mode_columns
        else ""
    )
    return f"""Export of study "{study.name}" ({study.title})
{'=' * 60}

De-identified: participants appear only as pseudonymous codes (P0001, ...). No link tokens,
identities, accounts or wall-clock times are included. Withdrawn participants are left out, and so
are the experimenters' test runs (T001, ...) unless the export was asked to include them (then
manifest.json lists them under "test_runs").
Empty cells are missing values (a metric undefined for the trial, or a mode the map does not have).

trials.csv - one row per finished trial
  study: study name.
  participant: pseudonymous participant code.
  cohort: between-subject cohort ("main" for a study without cohorts).
  task: task name (table_cleaning, pick_place, pouring, pick_pour_place, barrier, shelf,
    practice_blocks).
  condition: the real condition name (the action map, or e.g. dpc_1mode); analysts are unblinded.
    conditions.csv maps it to the neutral label participants saw.
  trial: 1-based trial number within the participant's condition, training trials first.
  practice: True for practice and training trials, False for test trials.
  success: True when the task was completed.
  outcome: the task's outcome (complete, partial, failed; "just_missed_pour" where the task has it).
  duration_s: trial duration in seconds.
  resets_voluntary: resets the participant asked for.
  resets_involuntary: resets forced by the task (object dropped, collision).
  mode_switches: mode-switch button presses that changed the mode.
  mode_1_time_s, mode_2_time_s, mode_3_time_s: seconds spent in each mode (from the tick log; empty
    for modes the map does not have).{extra}
  joystick_smoothness, robot_smoothness: SPARC (spectral arc length; dimensionless, negative,
    closer to 0 is smoother) of the joystick deflection speed and of the end-effector speed.
  joystick_sparc, joystick_ldlj, robot_sparc, robot_ldlj: SPARC and the log dimensionless jerk of
    the same two speed profiles (analysis/metrics.py documents both).
  missed_ticks: control ticks of the trial that finished after their deadline on the server
    (empty for trials not run live, such as a headless pilot's).
  real_time_factor: the trial's simulated time over its wall time on the server (1.0 when the
    simulation kept pace; empty for trials not run live).
  simulated: true for a simulated participant of a `teleop-study pilot` run, false for a person.

surveys.csv - one row per answered item
  study, participant, cohort, task, condition: as above (condition is empty for a survey given
    after a whole block).
  instrument: competence (1-7), likert (1-7), likert5 (1-7) or nasa_tlx (0-100 in steps of 5).
  item: competence: user_confidence, task_completion, robot_navigation, user_autonomy.
    likert: accuracy, predictability, recoverability, adaptability, control, intuitiveness,
    reliability, mapping, precision, naturalness. likert5: intuitive, precise, smoothness, undo,
    control. nasa_tlx: mental, physical, temporal, performance, effort, frustration, and for the
    weighted TLX the 15 pair choices pair:<a>|<b>.
  score: the answer. For pair:<a>|<b> items: 0 when the participant chose <a> as the larger
    contributor to workload, 1 when they chose <b>.
  simulated: true when a simulated participant's answers were synthesized from its trial outcomes
    (the rule is in server/pilot/surveys.py), false for a person's answers.

ticks.parquet - one row per control tick (100 Hz by default) of every finished trial
  study, participant, cohort, task, condition, trial, practice: the trial, as in trials.csv.
  t: trial time [s]. axis_0, axis_1: raw joystick axes in [-1, 1]. gripper_cmd: gripper command in
  [0, 1] (0 open). button_mode, button_reset, button_start: 0/1. mode: current mode (0-based; mode
  0 is mode_1_time_s). q_i: measured joint positions [rad]. qdot_i: measured joint velocities
  [rad/s]. qdot_cmd_i: commanded joint velocities [rad/s]. ee_x, ee_y, ee_z: end-effector position
  [m]; ee_qw, ee_qx, ee_qy, ee_qz: its orientation quaternion. gripper_pos: finger opening [m].
  obj_<name>_x/_y/_z [m] and obj_<name>_qw/_qx/_qy/_qz: pose of each task object.
  Columns a robot or task does not have are empty for its trials.

events.csv - one row per trial event
  the trial's key columns, t (trial time [s]), kind (trial_start, trial_end, mode_switch,
  reset_voluntary, reset_involuntary, subtask) and detail (end reason, new mode, reset reason or
  subtask name).

interrupted_trials.csv - trial attempts cut off by a crash or closed tab; each was repeated
  the trial's key columns, attempt (1-based), interruption (why: disconnect - the page closed;
  input_lost - no input for a few seconds; experimenter - another trial was loaded over it;
  server_stop - the server stopped; session_lost / node_lost - the live session's process or
  cluster node died; start_failed - the session could not start it; reconnected - the page
  came back before the attempt's end was stored; empty for attempts stored
  before this column), duration_ticks_s (last tick time logged, if any).

conditions.csv - the blinding key: cohort, block, task, label (what participants saw), condition,
  map, checkpoint and n_modes.

protocol_v<N>.yaml - every protocol version of the study as written.
analysis.json - the comparisons the latest protocol version declares (its analysis: block), which
  `teleop-study analyze` runs beside the per-task tables; absent when the protocol declares none.
instruments.json - the survey instruments the study schedules, as the analysis scores them:
  {{"format": 1, "instruments": [...]}}, each with its name, export_name (the instrument column of
  surveys.csv), items (name, question text, anchors, labels), scale (minimum, maximum, step),
  pairs (weighted NASA-TLX) and composites (name, rule, label).
manifest.json - counts, the study seed, the schema revision and the SHA-256 of every file.
"""
