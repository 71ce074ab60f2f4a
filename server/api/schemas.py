"""Request and response schemas of the REST API: ``*Create`` / ``*Update`` bodies in, ``*Public``
out. Participant-facing schemas never carry a condition name, map, checkpoint or config."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints

Role = Literal["admin", "experimenter", "analyst"]
MemberRole = Literal["owner", "experimenter", "analyst"]
EnrolmentState = Literal["open", "paused", "closed"]
IdempotencyKey = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_.:-]{8,56}$")]


class Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Public(BaseModel):
    model_config = ConfigDict(from_attributes=True)


# --- accounts ---------------------------------------------------------------------------------


class LoginCreate(Body):
    username: Annotated[str, StringConstraints(min_length=1, max_length=64)]
    password: Annotated[str, StringConstraints(min_length=1, max_length=1024)]


class TokenPublic(Public):
    access_token: str
    token_type: Literal["bearer"] = "bearer"
    expires_at: dt.datetime
    role: Role


class UserCreate(Body):
    username: Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_.@-]{3,64}$")]
    role: Role
    password: Annotated[str, StringConstraints(min_length=10, max_length=1024)]


class PasswordUpdate(Body):
    password: Annotated[str, StringConstraints(min_length=10, max_length=1024)]


class TokensRevoked(Public):
    revoked: int


class UserPublic(Public):
    id: int
    username: str
    role: Role
    is_active: bool
    created_at: dt.datetime


# --- studies ----------------------------------------------------------------------------------


class StudyCreate(Body):
    """Create a study from protocol YAML."""

    protocol_yaml: Annotated[str, StringConstraints(min_length=1, max_length=500_000)]
    seed: int | None = Field(default=None, ge=0, lt=2**63)
    name: Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]{0,62}$")] | None = None
    check_files: bool = Field(default=True, description="refuse checkpoints that do not exist on this server")


class StudyUpdate(Body):
    enrolment: EnrolmentState


class ProtocolUpdate(Body):
    protocol_yaml: Annotated[str, StringConstraints(min_length=1, max_length=500_000)]
    check_files: bool = True


class MemberSet(Body):
    """Add an account to a study, or change its role there."""

    role: MemberRole


class MemberPublic(Public):
    username: str
    role: MemberRole
    added_at: dt.datetime


class CohortPublic(Public):
    name: str
    site: str | None
    target_n: int | None
    allocated: int
    completed: int
    sequences: int


class StudyPublic(Public):
    id: int
    name: str
    title: str
    seed: int
    enrolment: EnrolmentState
    protocol_version: int
    participants: int
    created_at: dt.datetime
    created_by: str


class StudyDetail(StudyPublic):
    cohorts: list[CohortPublic]


class ProtocolVersionPublic(Public):
    version: int
    sha256: str
    source: str
    created_at: dt.datetime
    created_by: str


class BlindingEntryPublic(Public):
    cohort: str
    block: str
    task: str
    label: str
    condition: str
    map: str
    checkpoint: str | None
    n_modes: int | None


class EnrolmentCreate(Body):
    n: int = Field(ge=1, le=1000)
    site: Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]{0,62}$")] | None = None


class EnrolmentPublic(Public):
    """A new participant: the link is shown only here, once."""

    participant: str
    link: str
    cohort: str
    sequence: int


class ParticipantPublic(Public):
    participant: str
    cohort: str
    site: str | None
    sequence: int
    status: Literal["enrolled", "active", "completed", "withdrawn"]
    steps_done: int
    steps_total: int
    next_step: str | None
    created_at: dt.datetime
    last_seen_at: dt.datetime | None
    #: An experimenter's test run (``T001``, ...), not a participant of the study's data.
    test_run: bool = False
    system_check: dict[str, Any] | None = Field(
        default=None,
        description="The latest system check before consent (protocols with an online: block): passed, "
                    "reasons (why not), webgl, frame_rate_fps [1/s], window_width_px, window_height_px [px], "
                    "controller, at; null before any.")


class LinkPublic(Public):
    participant: str
    link: str


class AuditEntryPublic(Public):
    id: int
    at: dt.datetime
    actor: str
    action: str
    study_id: int | None
    detail: dict[str, Any]


# --- participant pages ------------------------------------------------------------------------


class StepPublic(Public):
    """A step as the participant sees it: neutral label only."""

    key: str
    kind: Literal["consent", "instructions", "trial", "survey"]
    block_position: int | None
    task: str | None
    label: str | None
    phase: Literal["practice", "training", "test"] | None
    trial_index: int | None
    time_limit_s: float | None
    allow_reset: bool | None
    instrument: str | None
    done: bool


class BlockPublic(Public):
    position: int
    title: str
    task: str
    instructions: str
    labels: list[str]


class ParticipantProgress(Public):
    study_title: str
    status: Literal["enrolled", "active", "completed", "withdrawn"]
    consent: str
    instructions: str
    blocks: list[BlockPublic]
    steps: list[StepPublic]
    next_step: str | None
    steps_done: int
    steps_total: int
    completion_url: str | None = Field(description="set once every step is done")


class StepComplete(Body):
    idempotency_key: IdempotencyKey


class StepReceipt(Public):
    step_key: str
    completed_at: dt.datetime
    next_step: str | None


class SurveyItemPublic(Public):
    name: str
    text: str
    low: str
    high: str


class SurveyForm(Public):
    step_key: str
    instrument: str
    title: str
    label: str | None
    minimum: int
    maximum: int
    step: int
    items: list[SurveyItemPublic]
    pairs: list[tuple[str, str]]
    pair_items: list[str]


class SurveySubmit(Body):
    idempotency_key: IdempotencyKey
    answers: dict[Annotated[str, StringConstraints(max_length=64)], float] = Field(max_length=64)


class SurveyReceipt(Public):
    step_key: str
    submission_id: int
    duplicate: bool
    next_step: str | None


class Health(Public):
    status: Literal["ok"]
    database: str
    revision: str | None
