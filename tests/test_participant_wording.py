"""Participants read no jargon (issue 16, item 5): no survey item speaks of a "mapping function"
or of "teleoperation"; the interface is "this interface (the way the controls move the robot)"."""

from __future__ import annotations

from server.protocols import INSTRUMENTS, get_instrument

JARGON = ("mapping function", "teleoperation")


def test_no_survey_item_uses_jargon():
    texts = [item.text for name in INSTRUMENTS.names() for item in get_instrument(name).items]
    assert texts and not [t for t in texts if any(word in t.lower() for word in JARGON)]
