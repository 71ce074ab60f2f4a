"""A trial loaded into a live session: its scene, action map and loop, and the attempt's bookkeeping."""

from __future__ import annotations

from models import load_action_map, make_action_map
from models.base import ActionMap
from server.control.loop import ControlLoop, LoopConfig
from server.live.recording import DemoTrace
from server.live.snapshot import TrialEnd
from server.live.trial import LiveSessionError, TrialResult, TrialSpec
from server.sim.scene import Scene


def build_action_map(spec: TrialSpec, robot: str) -> ActionMap:
    """The spec's action map for ``robot``: a registered map built from its config, or a learned
    map loaded from its checkpoint (the config's fields then override what the checkpoint allows,
    such as the number of modes). The numpy backend runs the learned maps: no torch on the tick."""
    if spec.checkpoint is None:
        return make_action_map(spec.map, robot, spec.config)
    action_map = load_action_map(spec.checkpoint, robot=robot, overrides=dict(spec.config or {}) or None)
    if action_map.name != spec.map:
        raise LiveSessionError(
            f"checkpoint {spec.checkpoint!r} holds a {action_map.name!r} map, but the trial asks for {spec.map!r}"
        )
    return action_map


class LoadedTrial:
    """A loaded trial: its scene, map, loop and per-attempt bookkeeping.

    Args:
        spec: What the trial runs.
        rate_hz: The session's tick rate in [Hz].
    """

    def __init__(self, spec: TrialSpec, rate_hz: float) -> None:
        self.spec = spec
        self.scene = Scene(spec.task, spec.robot)
        self.action_map = build_action_map(spec, self.scene.robot_name)
        config = LoopConfig(rate_hz=rate_hz, time_limit_s=spec.time_limit_s)
        self.loop = ControlLoop(self.scene, self.action_map, config=config, seed=spec.seed)
        # A learned map's own mode names ("PC 1-2") would tell a participant which map they use;
        # they see neutral numbers instead. The engineered maps' names ("x-y") say what the stick does.
        if spec.checkpoint is None:
            self.mode_labels = list(self.action_map.mode_labels())
        else:
            self.mode_labels = [f"mode {i + 1}" for i in range(self.action_map.n_modes)]
        self.started_at: float | None = None
        self.started_monotonic: float | None = None
        #: How the last attempt on this load ended (for the HUD), or None.
        self.last_end: TrialEnd | None = None
        self.result: TrialResult | None = None
        self.demo = DemoTrace()
        #: The session's (ticks, missed, skipped, perf_counter) when the running attempt started.
        self.timing_start: tuple[int, int, int, float] | None = None
        #: Input-to-pose latencies of the running attempt, in [s].
        self.latencies: list[float] = []
        #: Trial times [s] of the running attempt's ticks that missed their deadline (the first 500).
        self.missed_at: list[float] = []
        #: Ticks of the running attempt handed on as chunks so far, and how many chunks.
        self.flushed_ticks = 0
        self.flushed_batches = 0
