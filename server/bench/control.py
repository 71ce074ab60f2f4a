"""Benchmark of the control loop against the same physics substeps alone, in one run
(``teleop-study bench``).

Each tick is timed as the loop runs it; next to it, the same number of ``mj_step`` calls runs on
a second ``MjData`` copied from the scene's (``mj_copyData``), and is timed too. Interleaving the
two makes their ratio robust to a busy, shared machine. The paced phase keeps the schedule of a
live session: the same :class:`~server.control.pacing.TickScheduler`, which catches up on late
ticks and skips ahead when too far behind.
"""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np

from models import make_action_map
from server.control.loop import Command, ControlLoop, LoopConfig
from server.control.pacing import TickScheduler
from server.sim.scene import Scene


#: Ticks behind the schedule from which the paced phase skips ahead (a live session's default).
MAX_CATCH_UP = 5


def synthetic_joystick(loop: ControlLoop) -> Command:
    """A smooth figure-of-eight deflection with a mode switch every 2 s (deterministic)."""
    t = loop.status.trial_time_s
    axes = (0.8 * math.sin(1.3 * t), 0.8 * math.sin(0.7 * t) * math.cos(0.4 * t))
    return Command(axes=axes, gripper=0.5 + 0.5 * math.sin(0.5 * t), mode=(int(t * 50) % 100) == 0)


def _measure(loop: ControlLoop, *, seconds: float, paced: bool) -> dict:
    """Run ``loop`` for ``seconds`` and time every tick and, alternately, the shadow physics."""
    model = loop.model
    shadow = mujoco.MjData(model)
    substeps = loop.config.substeps
    tick_times: list[float] = []
    physics_times: list[float] = []
    clock = time.perf_counter

    def step_shadow(loop: ControlLoop) -> None:
        # Mirror the whole state (warm starts and sleeping bodies included) so the shadow steps
        # exactly what the loop steps, then time raw physics.
        mujoco.mj_copyData(shadow, model, loop.data)
        started = clock()
        for _ in range(substeps):
            mujoco.mj_step(model, shadow)
        physics_times.append(clock() - started)

    # The physics runs on alternate sides of the tick: after a pacing sleep the first of the two
    # meets cold caches, and alternating shares that cost fairly between them.
    n_ticks = int(round(seconds * loop.config.rate_hz))
    misses = skipped = 0
    wall_start = clock()
    schedule = TickScheduler(loop.tick_s, max_catch_up=MAX_CATCH_UP, clock=clock)
    schedule.restart(wall_start)
    for _ in range(n_ticks):
        if len(tick_times) % 2 == 0:
            step_shadow(loop)
        command = synthetic_joystick(loop)  # the latest input, as a server would hold it
        started = clock()
        loop.tick(command)
        finished = clock()
        tick_times.append(finished - started)
        if len(tick_times) % 2 == 0:
            step_shadow(loop)
        if paced:
            pace = schedule.finish(finished)
            misses += pace.missed
            skipped += pace.skipped
    wall = clock() - wall_start
    ticks = np.asarray(tick_times) * 1e6
    physics = np.asarray(physics_times) * 1e6
    return {
        "ticks": int(len(ticks)),
        "tick_p50_us": round(float(np.percentile(ticks, 50)), 1),
        "tick_p99_us": round(float(np.percentile(ticks, 99)), 1),
        "physics_p50_us": round(float(np.percentile(physics, 50)), 1),
        "real_time_factor": round(len(ticks) * loop.tick_s / wall, 4),
        "deadline_misses": int(misses),
        "skipped_ticks": int(skipped),
    }


def run_bench(
    *,
    task: str,
    robot: str | None,
    map_name: str,
    seconds: float,
    rate_hz: float = 100.0,
    paced: bool = True,
    seed: int = 0,
) -> dict:
    """Benchmark the loop; figures in microseconds, ratios and counts.

    Two phases of ``seconds`` each on one scene. The flat-out phase gives ``tick_p50_us``,
    ``tick_p99_us``, ``physics_p50_us`` and their ratio: both warm, the cost of the loop itself. The
    paced phase (skipped with ``paced=False``) runs at ``rate_hz`` on the wall clock under a live
    session's scheduler (:class:`~server.control.pacing.TickScheduler`) and gives
    ``real_time_factor``, ``deadline_misses``, ``skipped_ticks`` and the ``paced_*`` tick figures,
    which include waking from the pacing sleep.
    """
    scene = Scene(task, robot)
    action_map = make_action_map(map_name, scene.robot_name)
    loop = ControlLoop(scene, action_map, config=LoopConfig(rate_hz=rate_hz, time_limit_s=1e9), seed=seed)
    loop.start_trial()
    for _ in range(20):  # warm up caches and the allocator outside the measurement
        loop.tick(synthetic_joystick(loop))
    flat = _measure(loop, seconds=seconds, paced=False)
    result = {
        "task": task,
        "robot": scene.robot_name,
        "map": map_name,
        "rate_hz": rate_hz,
        "ticks": flat["ticks"],
        "tick_p50_us": flat["tick_p50_us"],
        "tick_p99_us": flat["tick_p99_us"],
        "physics_p50_us": flat["physics_p50_us"],
        "tick_over_physics_p50": round(flat["tick_p50_us"] / flat["physics_p50_us"], 3),
        "real_time_factor": None,
        "deadline_misses": None,
        "skipped_ticks": None,
    }
    if paced:
        timed = _measure(loop, seconds=seconds, paced=True)
        result.update(
            real_time_factor=timed["real_time_factor"],
            deadline_misses=timed["deadline_misses"],
            skipped_ticks=timed["skipped_ticks"],
            paced_tick_p50_us=timed["tick_p50_us"],
            paced_tick_p99_us=timed["tick_p99_us"],
            paced_physics_p50_us=timed["physics_p50_us"],
        )
    else:
        result["unpaced_real_time_factor"] = flat["real_time_factor"]
    return result
