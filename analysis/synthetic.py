"""A synthetic export directory, for demonstrations and tests of the analysis.

:func:`write_synthetic_export` writes ``trials.csv``, ``surveys.csv``, ``instruments.json`` and
``ticks.parquet`` in the export format, for a made-up within-subject study: every participant uses every condition on every
task. The values are random but seeded, with built-in differences between conditions (the first
condition is fastest and most successful, the last slowest with the most mode switches), so a run of
``teleop-study analyze`` on it has something to find. The tick-derived columns of ``trials.csv`` are
computed from the generated ticks with :func:`analysis.metrics.trial_metrics_from_ticks`, as the
exporter does. Nothing here is study data.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.dataset import OUTCOMES, TRIAL_COLUMNS
from analysis.metrics import trial_metrics_from_ticks
from analysis.scoring import COMPETENCE_ITEMS, LIKERT_ITEMS, NASA_TLX_SUBSCALES, nasa_tlx_pair_item
from server.protocols.instruments import instruments_document

DEFAULT_CONDITIONS: tuple[str, ...] = ("dpc", "cartesian_ms", "pca")
DEFAULT_TASKS: tuple[str, ...] = ("shelf", "pour")


def _ticks(rng: np.random.Generator, duration_s: float, fs: float, n_modes: int, n_switches: int, jerkiness: float) -> pd.DataFrame:
    """Tick records of one trial: joystick submovements, mode changes, integrated TCP motion."""
    n = max(int(round(duration_s * fs)), 4)
    t = np.arange(n) / fs  # [s]
    axes = np.zeros((n, 2))
    n_moves = max(2, int(duration_s / 4 * (1 + jerkiness)))
    for _ in range(n_moves):
        centre, width = rng.uniform(0, duration_s), rng.uniform(0.6, 2.5) / (1 + jerkiness)
        direction = rng.normal(size=2)
        direction /= np.linalg.norm(direction)
        axes += np.exp(-0.5 * ((t - centre) / width) ** 2)[:, None] * direction * rng.uniform(0.4, 1.0)
    axes += jerkiness * 0.05 * rng.normal(size=axes.shape)
    norm = np.linalg.norm(axes, axis=1, keepdims=True)
    axes = np.where(norm > 1, axes / np.maximum(norm, 1e-12), axes)  # ‖a‖ ≤ 1
    mode = np.zeros(n, dtype=int)
    if n_modes > 1 and n_switches > 0:
        for switch_time in np.sort(rng.uniform(0, duration_s, n_switches)):
            index = int(switch_time * fs)
            mode[index:] = (mode[index] + rng.integers(1, n_modes)) % n_modes
    # each mode routes the two axes to a different pair of Cartesian directions
    routes = np.array([[[1, 0, 0], [0, 1, 0]], [[0, 0, 1], [1, 0, 0]], [[0, 1, 0], [0, 0, 1]]], dtype=float)
    velocity = 0.08 * np.einsum("ni,nij->nj", axes, routes[mode % 3])  # (n, 3) [m/s]
    ee = np.array([0.45, 0.0, 0.25]) + np.cumsum(velocity, axis=0) / fs
    return pd.DataFrame(
        {
            "t": t,
            "axis_0": axes[:, 0],
            "axis_1": axes[:, 1],
            "gripper_cmd": (t > duration_s / 2).astype(float),
            "button_mode": np.r_[0, np.diff(mode) != 0].astype(int),
            "button_reset": 0,
            "button_start": 0,
            "mode": mode,
            "ee_x": ee[:, 0],
            "ee_y": ee[:, 1],
            "ee_z": ee[:, 2],
        }
    )


def write_synthetic_export(
    out_dir: str | Path,
    *,
    seed: int = 0,
    n_participants: int = 6,
    tasks: Sequence[str] = DEFAULT_TASKS,
    conditions: Sequence[str] = DEFAULT_CONDITIONS,
    trials_per_condition: int = 3,
    tick_rate: float = 100.0,
    mean_duration_s: float = 30.0,
    with_ticks: bool = True,
) -> Path:
    """Write a synthetic export directory and return its path.

    Args:
        out_dir: Directory to write (created if needed).
        seed: Seed of every random draw.
        n_participants: Participants ``P01`` ...; each does every task with every condition.
        tasks: Task names; a task named ``pour`` gets subtask outcomes (complete, just missed
            pour, partial, failed), the others leave ``outcome`` empty.
        conditions: Condition (action map) names; their position sets the built-in effect.
        trials_per_condition: Test trials per participant, task and condition (plus one practice
            trial per participant on task ``practice``).
        tick_rate: Tick rate of the generated tick logs in [Hz].
        mean_duration_s: Mean trial duration of the first condition in [s].
        with_ticks: Whether to write ``ticks.parquet``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    participants = [f"P{i + 1:02d}" for i in range(n_participants)]
    n_conditions = len(conditions)
    trial_rows, survey_rows, tick_frames = [], [], []
    study = "synthetic"

    def add_trial(participant: str, task: str, condition: str, trial: int, practice: bool, level: float) -> None:
        duration = float(np.clip(rng.normal(mean_duration_s * (1 + 0.6 * level), 0.15 * mean_duration_s), 5, 4 * mean_duration_s))
        n_modes = 1 if condition.endswith("1mode") else 3
        ticks = _ticks(rng, duration, tick_rate, n_modes, int(rng.poisson(4 + 10 * level)), jerkiness=level)
        metrics = trial_metrics_from_ticks(ticks, tick_rate, n_modes=n_modes)
        success = bool(rng.random() < 0.9 - 0.45 * level)
        if task == "pour":
            outcome = "complete" if success else str(rng.choice(OUTCOMES[1:], p=[0.5, 0.3, 0.2]))
        else:
            outcome = None
        trial_rows.append(
            {
                "study": study, "participant": participant, "cohort": "main", "task": task, "condition": condition,
                "trial": trial, "practice": practice, "success": success, "outcome": outcome,
                "duration_s": len(ticks) / tick_rate,
                "resets_voluntary": int(rng.poisson(0.2 + 0.5 * level)),
                "resets_involuntary": int(rng.poisson(0.1 + 0.4 * level)),
                **{key: metrics[key] for key in ("mode_switches", "mode_1_time_s", "mode_2_time_s", "mode_3_time_s")},
                **{key: metrics[key] for key in ("joystick_smoothness", "robot_smoothness", "joystick_sparc", "joystick_ldlj", "robot_sparc", "robot_ldlj")},
            }
        )
        if with_ticks:
            keys = {"study": study, "participant": participant, "cohort": "main", "task": task, "condition": condition, "trial": trial, "practice": practice}
            tick_frames.append(ticks.assign(**keys))

    for participant in participants:
        add_trial(participant, "practice", "joint_ms", 1, True, 0.5)
        for task in tasks:
            for c, condition in enumerate(conditions):
                level = c / max(n_conditions - 1, 1)  # 0 for the first condition, 1 for the last
                for trial in range(1, trials_per_condition + 1):
                    add_trial(participant, task, condition, trial, False, level)
                base = {"study": study, "participant": participant, "cohort": "main", "task": task, "condition": condition}
                for item in COMPETENCE_ITEMS:
                    survey_rows.append({**base, "instrument": "competence", "item": item, "score": int(np.clip(round(rng.normal(6 - 3 * level, 1)), 1, 7))})
                for item in LIKERT_ITEMS:
                    survey_rows.append({**base, "instrument": "likert", "item": item, "score": int(np.clip(round(rng.normal(5.5 - 2.5 * level, 1.2)), 1, 7))})
                for subscale in NASA_TLX_SUBSCALES:
                    survey_rows.append({**base, "instrument": "nasa_tlx", "item": subscale, "score": int(np.clip(5 * round(rng.normal(35 + 30 * level, 12) / 5), 0, 100))})
                preference = rng.permutation(len(NASA_TLX_SUBSCALES))  # lower rank wins a comparison
                for a, b in itertools.combinations(NASA_TLX_SUBSCALES, 2):
                    chose_b = preference[NASA_TLX_SUBSCALES.index(b)] < preference[NASA_TLX_SUBSCALES.index(a)]
                    survey_rows.append({**base, "instrument": "nasa_tlx", "item": nasa_tlx_pair_item(a, b), "score": int(chose_b)})

    trials = pd.DataFrame(trial_rows)
    extra = [c for c in trials.columns if c not in TRIAL_COLUMNS]
    trials.loc[:, [*TRIAL_COLUMNS, *extra]].to_csv(out / "trials.csv", index=False)
    pd.DataFrame(survey_rows).to_csv(out / "surveys.csv", index=False)
    document = instruments_document(["competence", "likert", "nasa_tlx_weighted"])  # what the rows above answer
    (out / "instruments.json").write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    if with_ticks:
        pd.concat(tick_frames, ignore_index=True).to_parquet(out / "ticks.parquet", index=False)
    return out


def write_protocol_export(protocol, out_dir: str | Path, *, seed: int = 0, participants: int | dict[str, int] | None = None) -> Path:
    """A synthetic export shaped by a protocol: its cohorts, blocks, conditions, trial counts and surveys.

    Every participant of a cohort does the cohort's blocks with every condition, the block's test
    trials each, and answers the block's surveys once per condition; conditions listed later in a
    block do worse, as in :func:`write_synthetic_export`. No tick logs. ``analysis.json`` carries the
    protocol's ``analysis:`` block, as a real export does.

    Args:
        protocol: A :class:`server.protocols.Protocol`.
        participants: Per cohort: one number for every cohort, a cohort -> number mapping, or None
            for each cohort's ``target_n`` (3 where it has none).
    """
    import json

    from server.protocols.instruments import INSTRUMENTS

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    trial_rows, survey_rows = [], []
    number = itertools.count(1)
    for design in protocol.designs():
        if isinstance(participants, dict):
            n = participants.get(design.name, 0)
        else:
            n = participants if participants is not None else (design.target_n or 3)
        for _ in range(n):
            participant = f"P{next(number):04d}"
            for block in design.blocks:
                names = [c.name for c in block.conditions]
                for c, condition in enumerate(names):
                    level = c / max(len(names) - 1, 1)
                    base = {"study": protocol.name, "participant": participant, "cohort": design.name, "task": block.task, "condition": condition}
                    for trial in range(1, block.test.trials + 1):
                        success = bool(rng.random() < 0.9 - 0.45 * level)
                        trial_rows.append({
                            **base, "trial": trial, "practice": False, "success": success,
                            "outcome": ("complete" if success else "failed") if block.task.startswith("pick_pour") else None,
                            "duration_s": float(np.clip(rng.normal(60 * (1 + 0.6 * level), 10), 5, 300)),
                            "resets_voluntary": int(rng.poisson(0.3)), "resets_involuntary": int(rng.poisson(0.2)),
                            "mode_switches": int(rng.poisson(4 + 10 * level)),
                        })
                    for name in block.surveys.instruments if block.surveys is not None else ():
                        instrument = INSTRUMENTS.get(name)
                        span = instrument.maximum - instrument.minimum
                        for item in instrument.items:
                            raw = rng.normal(instrument.minimum + span * (0.7 - 0.4 * level), span / 6)
                            score = instrument.minimum + instrument.step * round((np.clip(raw, instrument.minimum, instrument.maximum) - instrument.minimum) / instrument.step)
                            survey_rows.append({**base, "instrument": instrument.export_name, "item": item.name, "score": int(score)})
                        for a, b in instrument.pairs:
                            survey_rows.append({**base, "instrument": instrument.export_name, "item": nasa_tlx_pair_item(a, b), "score": int(rng.random() < 0.5)})
    trials = pd.DataFrame(trial_rows).reindex(columns=list(TRIAL_COLUMNS))
    trials.to_csv(out / "trials.csv", index=False)
    pd.DataFrame(survey_rows, columns=["study", "participant", "cohort", "task", "condition", "instrument", "item", "score"]).to_csv(out / "surveys.csv", index=False)
    if protocol.analysis is not None:
        (out / "analysis.json").write_text(json.dumps(protocol.analysis.model_dump(mode="json", exclude_none=True), indent=2) + "\n", encoding="utf-8")
    return out
