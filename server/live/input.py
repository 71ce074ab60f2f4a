"""The participant's input channel: the wire message, its validation, rate limiting and the watchdog.

The browser sends one :class:`InputMessage` per animation frame (at most ~60 per second). The web
server validates it (:func:`parse_input`), rate-limits it (:class:`RateLimiter`) and hands it to
the session's :class:`InputChannel`, which the simulation thread reads once per tick.

The channel is where the safety rules live:

* **Watchdog.** When no valid message arrived for ``watchdog_s`` (100 ms by default) the channel
  returns a neutral command (zero axes, no buttons) with the gripper held at its last value, so the
  arm stops within two ticks of the watchdog firing.
* **Button presses are latched.** A press that starts and ends between two ticks is still seen by
  the loop as exactly one rising edge, and a held button is one press however many messages repeat
  it.

The start button is not the loop's: the web's input pump (:mod:`server.web.input_pump`) acts on
its rising edge, so the channel only reports whether it is held.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from server.control.loop import Command
from server.kernel.errors import TeleopStudyError

#: Largest accepted input message, in bytes of UTF-8 JSON. A real message is about 120 bytes.
MAX_MESSAGE_BYTES = 512


class InputRejected(TeleopStudyError, ValueError):
    """An input message was malformed, non-finite, out of range or too large."""


Axis = Annotated[float, Field(ge=-1.0, le=1.0)]


class Buttons(BaseModel):
    """The three buttons, true while held."""

    model_config = ConfigDict(extra="forbid", strict=True)

    mode: bool = False
    reset: bool = False
    start: bool = False


class InputMessage(BaseModel):
    """One sample of the browser's controller state.

    Attributes:
        seq: The sender's message counter (monotonic per connection).
        axes: Stick axes (right +, forward +), each in [-1, 1]. The browser flips the Gamepad API's
            "up is -1" vertical axis before sending.
        trigger: Gripper trigger in [0, 1] (0 open, 1 closed).
        buttons: Mode, reset and start buttons.
        sent_ms: The sender's clock when sending, in [ms] (for latency figures only).
    """

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    seq: int = Field(ge=0, le=2**53)
    axes: tuple[Axis, Axis]
    trigger: float = Field(default=0.0, ge=0.0, le=1.0)
    buttons: Buttons = Buttons()
    sent_ms: float | None = Field(default=None, ge=0.0)

    def command(self) -> Command:
        """The loop command this message asks for (``start`` included; the input pump acts on it)."""
        return Command(
            axes=self.axes,
            gripper=self.trigger,
            mode=self.buttons.mode,
            reset=self.buttons.reset,
            start=self.buttons.start,
        )


def parse_input(raw: str | bytes) -> InputMessage:
    """Validate one raw websocket message; raises :class:`InputRejected` with the reason."""
    size = len(raw.encode("utf-8") if isinstance(raw, str) else raw)
    if size > MAX_MESSAGE_BYTES:
        raise InputRejected(f"input message is {size} bytes; the limit is {MAX_MESSAGE_BYTES}")
    try:
        message = InputMessage.model_validate_json(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "message"
        raise InputRejected(f"invalid input message: {where}: {first['msg']}") from None
    return message


def encode_input(
    seq: int,
    axes: tuple[float, float],
    trigger: float = 0.0,
    *,
    mode: bool = False,
    reset: bool = False,
    start: bool = False,
    sent_ms: float | None = None,
) -> str:
    """The JSON text of an input message (what the browser sends); for scripts and benchmarks."""
    message = {
        "seq": seq,
        "axes": list(axes),
        "trigger": trigger,
        "buttons": {"mode": mode, "reset": reset, "start": start},
    }
    if sent_ms is not None:
        message["sent_ms"] = sent_ms
    return json.dumps(message)


class RateLimiter:
    """Token bucket: ``rate_hz`` messages per second sustained, bursts up to ``burst``.

    Args:
        rate_hz: Sustained rate allowed, in [1/s].
        burst: Bucket size, in messages.
        clock: Monotonic clock in [s].
    """

    def __init__(self, rate_hz: float = 100.0, burst: float = 30.0, clock: Callable[[], float] = time.monotonic):
        self.rate_hz = rate_hz
        self.burst = burst
        self._clock = clock
        self._tokens = burst
        self._last = clock()
        self.dropped = 0

    def allow(self) -> bool:
        now = self._clock()
        self._tokens = min(self.burst, self._tokens + (now - self._last) * self.rate_hz)
        self._last = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        self.dropped += 1
        return False


@dataclass(frozen=True)
class InputSample:
    """The latest input as the experimenter's view shows it."""

    axes: tuple[float, float]
    trigger: float
    mode: bool
    reset: bool
    start: bool
    age_s: float | None
    watchdog: bool


class InputChannel:
    """Latest validated input plus the watchdog and latched button presses. Thread-safe.

    Args:
        watchdog_s: With no valid input for this long, in [s], the command goes neutral.
        clock: Monotonic clock in [s].
    """

    def __init__(self, *, watchdog_s: float = 0.1, clock: Callable[[], float] = time.monotonic) -> None:
        self.watchdog_s = watchdog_s
        self._clock = clock
        self._lock = threading.Lock()
        self._latest = Command()
        self._neutral = Command()  # the stale tick's command, kept while the gripper stays
        self._received_at: float | None = None
        self._held = {"mode": False, "reset": False, "start": False}
        #: Presses of the loop's buttons not yet handed to a tick.
        self._pending = {"mode": 0, "reset": 0}
        self._emitted = {"mode": False, "reset": False}
        self.watchdog_trips = 0
        self._tripped = False
        self.messages = 0
        #: Receive time [s] of the last message whose axes changed from rest; for latency figures.
        self.first_move_at: float | None = None

    def submit(self, command: Command, *, received_at: float | None = None) -> None:
        """Record a validated command (called from the web server's thread)."""
        now = self._clock() if received_at is None else received_at
        with self._lock:
            previous = self._latest
            for name in ("mode", "reset", "start"):
                held = bool(getattr(command, name))
                if held and not self._held[name] and name in self._pending:
                    self._pending[name] += 1
                self._held[name] = held
            if previous.axes == (0.0, 0.0) and command.axes != (0.0, 0.0):
                self.first_move_at = now
            self._latest = command
            self._received_at = now
            self.messages += 1

    def clear(self) -> None:
        """Forget the input (a new connection starts neutral, with nothing pending)."""
        with self._lock:
            self._latest = Command(gripper=self._latest.gripper)
            self._received_at = None
            self._held = dict.fromkeys(self._held, False)
            self._pending = dict.fromkeys(self._pending, 0)

    def next_command(self, now: float | None = None) -> Command:
        """The command for this tick: the latest input, or neutral once the watchdog fired.

        Each pending mode or reset press becomes one tick with the button down, followed by at
        least one tick with it up, so the loop sees exactly one rising edge per press.
        """
        now = self._clock() if now is None else now
        with self._lock:
            latest = self._latest
            stale = self._received_at is None or now - self._received_at > self.watchdog_s
            if stale and not self._tripped and self._received_at is not None:
                self.watchdog_trips += 1
            self._tripped = stale
            buttons = {}
            for name in self._pending:
                if self._emitted[name]:
                    buttons[name] = False
                elif self._pending[name] > 0:
                    self._pending[name] -= 1
                    buttons[name] = True
                else:
                    buttons[name] = False
                self._emitted[name] = buttons[name]
        if not (buttons["mode"] or buttons["reset"]):
            # The common tick: no press to hand on. The latest command, validated when it came,
            # is this tick's as it stands once its buttons are up (the loop's buttons act only
            # through the presses above).
            if stale:
                if self._neutral.gripper != latest.gripper:
                    self._neutral = Command(gripper=latest.gripper)
                return self._neutral
            if latest.mode or latest.reset or latest.start:
                return Command(axes=latest.axes, gripper=latest.gripper)
            return latest
        if stale:
            return Command(axes=(0.0, 0.0), gripper=latest.gripper, **buttons)
        return Command(axes=latest.axes, gripper=latest.gripper, **buttons)

    def age_s(self, now: float | None = None) -> float | None:
        """Time since the latest valid input in [s], None before the first."""
        received = self._received_at
        if received is None:
            return None
        return (self._clock() if now is None else now) - received

    def sample(self, now: float | None = None) -> InputSample:
        now = self._clock() if now is None else now
        with self._lock:
            latest, received = self._latest, self._received_at
            held = dict(self._held)
        age = None if received is None else now - received
        return InputSample(
            axes=latest.axes,
            trigger=latest.gripper,
            mode=held["mode"],
            reset=held["reset"],
            start=held["start"],
            age_s=age,
            watchdog=age is None or age > self.watchdog_s,
        )
