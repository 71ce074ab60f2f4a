"""Input-to-pose latency: what a participant feels between moving the stick and seeing the arm move.

One sample runs from receiving a message that moves the stick off rest (the input channel's
``first_move_at``) to pushing the first pose frame computed with it.
"""

from __future__ import annotations

import collections
import time

from server.control.loop import Command
from server.live.input import InputChannel


class LatencyProbe:
    """The session's input-to-pose latencies in [s] (the last ``keep`` of them)."""

    def __init__(self, keep: int = 1000) -> None:
        self.latencies: collections.deque[float] = collections.deque(maxlen=keep)
        self._move_received_at: float | None = None

    def on_command(self, command: Command, channel: InputChannel) -> bool:
        """Note a tick's command; True when it is the first to act on a move from rest (push it now)."""
        if command.axes != (0.0, 0.0) and channel.first_move_at is not None:
            self._move_received_at, channel.first_move_at = channel.first_move_at, None
            return True
        return False

    def on_push(self) -> float | None:
        """A pose frame went out: the latency it closes, in [s], or None when none was open."""
        if self._move_received_at is None:
            return None
        latency = time.monotonic() - self._move_received_at
        self.latencies.append(latency)
        self._move_received_at = None
        return latency
