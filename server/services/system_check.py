"""The system check before consent: what a participant's browser measured, judged against the
protocol's :class:`~server.protocols.schema.OnlineRequirements`, and stored on the participant.

The browser only measures; the server decides, so the stored reasons are the thresholds' own. Only
the latest check is kept (``participants.system_check``); the experimenter reads it in the
participant listing.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError
from sqlalchemy.orm import Session

from server.kernel.errors import TeleopStudyError
from server.protocols.schema import OnlineRequirements
from server.services._tx import committing
from server.storage.tables import Participant, utcnow


class SystemCheckError(TeleopStudyError, ValueError):
    """A system-check report that is not one (a field missing or out of range)."""


class SystemCheckReport(BaseModel):
    """What the check page measured in the participant's browser."""

    model_config = ConfigDict(extra="ignore")

    webgl: bool = Field(description="Whether a WebGL context could be created.")
    frame_rate_fps: float = Field(ge=0, le=1000, allow_inf_nan=False,
                                  description="Frames per second of the test scene, in [1/s].")
    window_width_px: int = Field(ge=0, le=100_000, description="Window width in CSS pixels [px].")
    window_height_px: int = Field(ge=0, le=100_000, description="Window height in CSS pixels [px].")
    controller: Literal["gamepad", "keyboard", "none"] = Field(description="The controller that answered.")


def parse_report(form: dict[str, str]) -> SystemCheckReport:
    """The report a check page posted (form fields of the same names; booleans as ``1``/``0``).

    Raises:
        SystemCheckError: The form lacks a field or holds an invalid value; the message names it.
    """
    data: dict[str, Any] = dict(form)
    if "webgl" in data:
        data["webgl"] = data["webgl"] == "1"
    try:
        return SystemCheckReport.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(part) for part in first["loc"]) or "report"
        raise SystemCheckError(f"system check field {field!r}: {first['msg']}") from None


def failures(requirements: OnlineRequirements, report: SystemCheckReport) -> list[str]:
    """Why ``report`` does not meet ``requirements``, in words a participant understands; [] if it does."""
    reasons = []
    if requirements.require_webgl and not report.webgl:
        reasons.append("Your browser cannot show 3D graphics (WebGL is off or missing).")
    if requirements.min_frame_rate_fps > 0 and report.frame_rate_fps < requirements.min_frame_rate_fps:
        reasons.append(
            f"Your computer drew {report.frame_rate_fps:.0f} frames a second; the study needs at least "
            f"{requirements.min_frame_rate_fps:.0f}.")
    if (report.window_width_px < requirements.min_window_width_px
            or report.window_height_px < requirements.min_window_height_px):
        reasons.append(
            f"Your browser window is {report.window_width_px}×{report.window_height_px} pixels; the study "
            f"needs at least {requirements.min_window_width_px}×{requirements.min_window_height_px}.")
    if requirements.require_controller and report.controller == "none":
        reasons.append("No gamepad or keyboard answered.")
    return reasons


def record(db: Session, participant: Participant, requirements: OnlineRequirements,
           report: SystemCheckReport) -> dict[str, Any]:
    """Judge ``report`` and store the result as the participant's latest check; returns it."""
    reasons = failures(requirements, report)
    result = {"passed": not reasons, "reasons": reasons, "at": utcnow().isoformat(), **report.model_dump()}
    with committing(db):
        row = db.get(Participant, participant.id)
        row.system_check = result
    return result


def passed(participant: Participant) -> bool:
    """Whether the participant's latest system check passed."""
    return bool(participant.system_check and participant.system_check.get("passed"))
