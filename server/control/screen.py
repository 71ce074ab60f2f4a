"""Screening a map with simulated participants before a study: success and time against
``cartesian_ms`` on the same task, the same scene seeds and the same participant seeds."""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import asdict, replace

import numpy as np

from models import make_action_map
from models.base import ActionMap
from server.control.loop import ControlLoop, LoopConfig
from server.control.simulated_participant import ParticipantSkill, run_simulated_trial
from server.kernel.fanout import executor_or_local, run_all
from server.sim.scene import Scene


def _summarise(outcomes: list) -> dict:
    durations = np.array([o.duration_s for o in outcomes])
    successes = np.array([o.success for o in outcomes], dtype=float)
    succeeded = durations[successes > 0]
    return {
        "trials": len(outcomes),
        "success_rate": round(float(successes.mean()), 4),
        "success_std": round(float(np.sqrt(successes.mean() * (1 - successes.mean()))), 4),
        "mean_time_s": round(float(durations.mean()), 2),
        "mean_success_time_s": round(float(succeeded.mean()), 2) if len(succeeded) else None,
        "mean_mode_switches": round(float(np.mean([o.mode_switches for o in outcomes])), 2),
        "mean_resets": round(float(np.mean([o.resets_voluntary + o.resets_involuntary for o in outcomes])), 2),
        "outcomes": {k: int(sum(o.outcome == k for o in outcomes)) for k in sorted({o.outcome for o in outcomes})},
    }


def _screen_trial(task: str, action_map: ActionMap, time_limit_s: float | None, seed: int, skill: ParticipantSkill | None):
    """One simulated participant's trial with ``action_map`` (scene and participant seed ``seed``),
    without its control loop (the screen needs its figures only, and a loop does not pickle)."""
    loop = ControlLoop(Scene(task, action_map.robot), action_map, config=LoopConfig(time_limit_s=time_limit_s), seed=seed)
    return replace(run_simulated_trial(loop, seed=seed, skill=skill), loop=None)


def screen_map(
    action_map: ActionMap,
    *,
    task: str,
    participants: int,
    seed: int = 0,
    skill: ParticipantSkill | None = None,
    baseline: str = "cartesian_ms",
    time_limit_s: float | None = None,
    with_baseline: bool = True,
    executor: Executor | None = None,
    progress: bool = False,
) -> dict:
    """Run ``participants`` simulated participants with ``action_map`` and with ``baseline``.

    Participant i uses scene seed ``seed + i`` and the same participant seed for both maps, so the
    comparison is paired. ``with_baseline=False`` runs the map alone (``baseline_result`` is None),
    for a caller that screens several maps of one task against one baseline run. Every trial is
    one unit of work on ``executor`` (default: here, one after another); the results do not
    depend on where they ran.
    """
    robot = action_map.robot
    candidates = [("map", action_map)]
    if with_baseline:
        candidates.append(("baseline", make_action_map(baseline, robot)))
    units = [(key, candidate, seed + i) for i in range(participants) for key, candidate in candidates]
    calls = [(_screen_trial, task, candidate, time_limit_s, trial_seed, skill) for _, candidate, trial_seed in units]
    with executor_or_local(executor) as pool:
        outcomes = run_all(pool, calls, f"screen {action_map.name}", progress)
    results: dict[str, list] = {"map": [], "baseline": []}
    for (key, _, _), outcome in zip(units, outcomes):
        results[key].append(outcome)
    report = {
        "task": task,
        "robot": robot,
        "map": action_map.name,
        "baseline": baseline,
        "participants": participants,
        "seed": seed,
        "skill": asdict(skill or ParticipantSkill()),
        "map_result": _summarise(results["map"]),
        "baseline_result": _summarise(results["baseline"]) if with_baseline else None,
    }
    return report
