"""The system check's verdict (issue 16, item 4): the server judges the browser's measurements
against the protocol's ``online:`` thresholds and names what failed."""

from __future__ import annotations

import pytest

from server.protocols.schema import OnlineRequirements
from server.services.system_check import SystemCheckError, failures, parse_report

GOOD = {"webgl": "1", "frame_rate_fps": "30", "window_width_px": "1280", "window_height_px": "800",
        "controller": "gamepad"}


def test_a_good_computer_passes():
    assert failures(OnlineRequirements(), parse_report(GOOD)) == []


def test_each_threshold_names_itself():
    report = parse_report({**GOOD, "webgl": "0", "frame_rate_fps": "4.2", "window_width_px": "800",
                           "controller": "none"})
    assert failures(OnlineRequirements(min_frame_rate_fps=10), report) == [
        "Your browser cannot show 3D graphics (WebGL is off or missing).",
        "Your computer drew 4 frames a second; the study needs at least 10.",
        "Your browser window is 800×800 pixels; the study needs at least 900×600.",
        "No gamepad or keyboard answered.",
    ]
    relaxed = OnlineRequirements(require_webgl=False, min_frame_rate_fps=0, min_window_width_px=0,
                                 require_controller=False)
    assert failures(relaxed, report) == []


def test_a_malformed_report_names_the_field():
    with pytest.raises(SystemCheckError, match="system check field 'frame_rate_fps'"):
        parse_report({**GOOD, "frame_rate_fps": "fast"})
    with pytest.raises(SystemCheckError, match="system check field 'controller'"):
        parse_report({**GOOD, "controller": "joystick"})


def test_every_online_field_is_described_with_its_unit():
    schema = OnlineRequirements.model_json_schema()["properties"]
    assert all(field.get("description") for field in schema.values())
    assert "[min]" in schema["estimated_duration_min"]["description"]
    assert "[1/s]" in schema["min_frame_rate_fps"]["description"]
    assert "[px]" in schema["min_window_width_px"]["description"]
