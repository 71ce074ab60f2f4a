"""The input channel: message validation at the boundary, rate limiting, the watchdog, latched buttons."""

from __future__ import annotations

import json

import pytest

from server.control.loop import Command
from server.live.input import (
    MAX_MESSAGE_BYTES,
    InputChannel,
    InputRejected,
    RateLimiter,
    encode_input,
    parse_input,
)


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_a_browser_message_becomes_a_command():
    message = parse_input(encode_input(7, (0.25, -1.0), 0.5, mode=True, sent_ms=12.0))
    assert message.seq == 7
    command = message.command()
    assert command.axes == (0.25, -1.0)
    assert command.gripper == 0.5
    assert (command.mode, command.reset, command.start) == (True, False, False)


@pytest.mark.parametrize(
    ("raw", "reason"),
    [
        ('{"seq": 1, "axes": [NaN, 0], "trigger": 0}', "axes.0: Input should be a finite number"),
        ('{"seq": 1, "axes": [Infinity, 0], "trigger": 0}', "axes.0: Input should be a finite number"),
        ('{"seq": 1, "axes": [1e999, 0], "trigger": 0}', "axes.0: Input should be a finite number"),
        ('{"seq": 1, "axes": [1.5, 0], "trigger": 0}', "axes.0: Input should be less than or equal to 1"),
        ('{"seq": 1, "axes": [0, 0, 0], "trigger": 0}', "axes: Tuple should have at most 2 items"),
        ('{"seq": 1, "axes": [0], "trigger": 0}', "axes.1: Field required"),
        ('{"seq": 1, "axes": ["0.5", 0], "trigger": 0}', "axes.0: Input should be a valid number"),
        ('{"seq": 1, "axes": [0, 0], "trigger": 2}', "trigger: Input should be less than or equal to 1"),
        ('{"seq": -1, "axes": [0, 0], "trigger": 0}', "seq: Input should be greater than or equal to 0"),
        ('{"seq": "1", "axes": [0, 0], "trigger": 0}', "seq: Input should be a valid integer"),
        ('{"seq": 1, "axes": [0, 0], "trigger": 0, "turbo": true}', "turbo: Extra inputs are not permitted"),
        ('{"seq": 1, "axes": [0, 0], "trigger": 0, "buttons": {"mode": 1}}', "buttons.mode: Input should be a valid boolean"),
        ('{"seq": 1, "axes": [0, 0], "trigger": 0, "buttons": {"fire": true}}', "buttons.fire: Extra inputs are not permitted"),
        ("[0, 0]", "message: Input should be an object"),
        ("not json", "message: Invalid JSON"),
    ],
)
def test_malformed_or_non_finite_messages_are_rejected_with_the_reason(raw, reason):
    with pytest.raises(InputRejected, match="invalid input message: " + reason.replace("[", r"\[")):
        parse_input(raw)


def test_oversized_messages_are_rejected_before_parsing():
    raw = json.dumps({"seq": 1, "axes": [0, 0], "trigger": 0, "pad": "x" * MAX_MESSAGE_BYTES})
    with pytest.raises(InputRejected, match=rf"input message is {len(raw)} bytes; the limit is {MAX_MESSAGE_BYTES}"):
        parse_input(raw)


def test_the_rate_limiter_allows_the_burst_then_the_sustained_rate():
    clock = FakeClock()
    limiter = RateLimiter(rate_hz=100.0, burst=10.0, clock=clock)
    assert sum(limiter.allow() for _ in range(50)) == 10  # the burst, then nothing
    assert limiter.dropped == 40
    clock.now += 0.5  # half a second refills 50 tokens, capped at the burst
    assert sum(limiter.allow() for _ in range(50)) == 10
    clock.now += 0.0625  # 6.25 tokens (a binary-exact interval)
    assert sum(limiter.allow() for _ in range(50)) == 6


def test_the_watchdog_stops_the_axes_but_holds_the_gripper():
    clock = FakeClock()
    channel = InputChannel(watchdog_s=0.1, clock=clock)
    channel.submit(Command(axes=(0.5, 1.0), gripper=0.8))
    clock.now += 0.05
    assert channel.next_command().axes == (0.5, 1.0)
    clock.now += 0.051  # 101 ms since the last message
    command = channel.next_command()
    assert command.axes == (0.0, 0.0)
    assert command.gripper == 0.8
    assert channel.watchdog_trips == 1
    assert channel.sample().watchdog
    channel.submit(Command(axes=(0.1, 0.0), gripper=0.8))
    assert channel.next_command().axes == (0.1, 0.0)
    assert not channel.sample().watchdog


def test_a_stale_command_keeps_the_gripper_of_the_latest_message_and_the_age_counts_from_it():
    clock = FakeClock()
    channel = InputChannel(watchdog_s=0.1, clock=clock)
    assert channel.age_s() is None
    for gripper in (0.8, 0.2):
        channel.submit(Command(axes=(0.5, 0.5), gripper=gripper))
        clock.now += 0.25
        assert channel.age_s() == 0.25
        assert channel.next_command() == Command(gripper=gripper)  # neutral axes, this message's grip
    held = Command(axes=(0.3, -0.2), gripper=0.4, mode=True)
    channel.submit(held)
    channel.next_command()  # the press
    assert channel.next_command() == Command(axes=(0.3, -0.2), gripper=0.4)  # held, not pressed again


def test_without_any_input_the_command_is_neutral():
    channel = InputChannel(clock=FakeClock())
    assert channel.next_command() == Command()
    assert channel.watchdog_trips == 0  # never had input, so nothing tripped


def test_a_press_shorter_than_a_tick_is_one_rising_edge():
    channel = InputChannel(clock=FakeClock())
    channel.submit(Command(mode=True))
    channel.submit(Command(mode=False))  # released before the loop ticked
    ticks = [channel.next_command().mode for _ in range(4)]
    assert ticks == [True, False, False, False]


def test_a_held_button_is_one_press_however_often_it_repeats():
    channel = InputChannel(clock=FakeClock())
    for _ in range(5):
        channel.submit(Command(reset=True))
    ticks = [channel.next_command().reset for _ in range(4)]
    assert ticks == [True, False, False, False]


def test_two_quick_presses_are_two_edges_separated_by_a_release():
    channel = InputChannel(clock=FakeClock())
    for held in (True, False, True, False):
        channel.submit(Command(mode=held))
    ticks = [channel.next_command().mode for _ in range(5)]
    assert ticks == [True, False, True, False, False]


def test_the_start_button_is_reported_but_never_reaches_the_loop():
    channel = InputChannel(clock=FakeClock())
    channel.submit(Command(start=True))
    assert channel.next_command().start is False
    assert channel.sample().start is True  # the dashboard sees it held; the input pump acts on it
