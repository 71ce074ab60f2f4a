"""The database schema, as SQLAlchemy 2 declarative models. Alembic (``migrations/``) owns the schema;
these models must agree with the migrations (a test compares them on SQLite and PostgreSQL).

Tables:

* ``users``, ``auth_tokens``: experimenter, analyst and admin accounts and their login tokens (hashed).
* ``studies``, ``protocol_versions``: a study and every protocol snapshot it has had.
* ``study_members``: who may reach a study and with which role there (owner, experimenter,
  analyst; see :mod:`server.services.membership`). Global admins reach every study.
* ``participants``: one per enrolment: pseudonymous code, hashed link token, cohort, slot, sequence and
  the stored plan. ``participant_identities`` keeps identifying data (an email, a panel id) apart,
  and is never exported.
* ``sessions``: a participant's visits (one per connected browser; :class:`Visit`, the table keeps
  its first name so that existing databases need no migration).
* ``blocks``: the participant's practice and blocks in their order, with the condition order.
* ``trials``: one per attempt at a trial step; an interrupted attempt is kept and flagged.
* ``events``: mode switches, resets, subtasks, start and end, per trial.
* ``tick_batches``: the per-tick log of a trial in compressed batches (see :mod:`server.storage.ticks`).
* ``survey_submissions``, ``survey_responses``: one submission per survey step, one row per item.
* ``step_completions``: which steps of a participant's plan are done.
* ``audit_log``: append-only record of every study change and export (database triggers refuse
  UPDATE and DELETE).

Rows that clients submit carry an idempotency key (trials, survey submissions, step completions) or
a natural key (events and tick batches: ``(trial_id, seq)``), so a retried request leaves one row.
Times are UTC.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    CheckConstraint,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

ROLES = ("admin", "experimenter", "analyst")
MEMBER_ROLES = ("owner", "experimenter", "analyst")
ENROLMENT_STATES = ("open", "paused", "closed")
PARTICIPANT_STATES = ("enrolled", "active", "completed", "withdrawn")
TRIAL_STATES = ("running", "completed", "interrupted")
TRIAL_PHASES = ("practice", "training", "test")
END_REASONS = ("success", "timeout", "participant", "aborted")
EVENT_KINDS = (
    "trial_start",
    "trial_end",
    "mode_switch",
    "reset_voluntary",
    "reset_involuntary",
    "subtask",
)


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


def _in(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


#: The largest row id (ids are 32-bit INTEGER columns on PostgreSQL); a larger number names no row.
MAX_ROW_ID = 2**31 - 1


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


Timestamp = DateTime(timezone=True)


class User(Base):
    __tablename__ = "users"
    __table_args__ = (CheckConstraint(_in("role", ROLES), name="role"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    password_hash: Mapped[str] = mapped_column(String(255))
    role: Mapped[str] = mapped_column(String(16))
    is_active: Mapped[bool] = mapped_column(Boolean, default=True, server_default=text("true"))
    created_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)


class AuthToken(Base):
    __tablename__ = "auth_tokens"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)
    expires_at: Mapped[dt.datetime] = mapped_column(Timestamp)
    revoked_at: Mapped[dt.datetime | None] = mapped_column(Timestamp)

    user: Mapped[User] = relationship()


class Study(Base):
    __tablename__ = "studies"
    __table_args__ = (CheckConstraint(_in("enrolment", ENROLMENT_STATES), name="enrolment"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    title: Mapped[str] = mapped_column(String(200))
    seed: Mapped[int] = mapped_column(BigInteger)
    enrolment: Mapped[str] = mapped_column(String(16), default="open")
    #: Number of participants ever enrolled; the next code is ``P<n+1>``. Updated under the study lock.
    participant_count: Mapped[int] = mapped_column(Integer, default=0, server_default=text("0"))
    created_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)
    created_by: Mapped[str] = mapped_column(String(100))

    versions: Mapped[list[ProtocolVersion]] = relationship(
        back_populates="study", order_by="ProtocolVersion.version"
    )


class StudyMember(Base):
    """An account's role in one study (owner, experimenter or analyst)."""

    __tablename__ = "study_members"
    __table_args__ = (
        UniqueConstraint("study_id", "user_id"),
        CheckConstraint(_in("role", MEMBER_ROLES), name="role"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), index=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    role: Mapped[str] = mapped_column(String(16))
    added_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)

    user: Mapped[User] = relationship()


class ProtocolVersion(Base):
    __tablename__ = "protocol_versions"
    __table_args__ = (UniqueConstraint("study_id", "version"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), index=True)
    version: Mapped[int] = mapped_column(Integer)
    sha256: Mapped[str] = mapped_column(String(64))
    source: Mapped[str] = mapped_column(Text)
    protocol: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)
    created_by: Mapped[str] = mapped_column(String(100))

    study: Mapped[Study] = relationship(back_populates="versions")


class Participant(Base):
    __tablename__ = "participants"
    __table_args__ = (
        UniqueConstraint("study_id", "code"),
        UniqueConstraint("study_id", "cohort", "slot"),
        CheckConstraint(_in("status", PARTICIPANT_STATES), name="status"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), index=True)
    protocol_version_id: Mapped[int] = mapped_column(ForeignKey("protocol_versions.id"))
    code: Mapped[str] = mapped_column(String(16))
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    cohort: Mapped[str] = mapped_column(String(64))
    site: Mapped[str | None] = mapped_column(String(64))
    slot: Mapped[int] = mapped_column(Integer)
    sequence: Mapped[int] = mapped_column(Integer)
    plan: Mapped[dict[str, Any]] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16), default="enrolled")
    # A simulated participant (``teleop-study pilot``); everything it produced is marked in exports.
    simulated: Mapped[bool] = mapped_column(Boolean, default=False, server_default=text("false"))
    # An experimenter's test run of the protocol: it takes no allocation slot and no participant
    # code, and exports leave it out unless asked to include it.
    test_run: Mapped[bool] = mapped_column(Boolean, default=False, server_default=text("false"))
    # The latest system check before consent (protocols with an ``online:`` block): what the browser
    # measured, whether it passed and why not; None before any.
    system_check: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)
    started_at: Mapped[dt.datetime | None] = mapped_column(Timestamp)
    completed_at: Mapped[dt.datetime | None] = mapped_column(Timestamp)
    last_seen_at: Mapped[dt.datetime | None] = mapped_column(Timestamp)

    study: Mapped[Study] = relationship()
    protocol_version: Mapped[ProtocolVersion] = relationship()
    blocks: Mapped[list[Block]] = relationship(back_populates="participant", order_by="Block.position")


class ParticipantIdentity(Base):
    """Identifying data (email, panel id). Kept out of every export and every participant page."""

    __tablename__ = "participant_identities"
    __table_args__ = (UniqueConstraint("participant_id", "kind"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(32))
    value: Mapped[str] = mapped_column(String(320))
    created_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)


class Visit(Base):
    """A participant's visit: one connected browser, from the link's opening to its disconnect."""

    __tablename__ = "sessions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    started_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)
    ended_at: Mapped[dt.datetime | None] = mapped_column(Timestamp)
    end_reason: Mapped[str | None] = mapped_column(String(32))


class Block(Base):
    __tablename__ = "blocks"
    __table_args__ = (UniqueConstraint("participant_id", "position"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    position: Mapped[int] = mapped_column(Integer)
    block_key: Mapped[str] = mapped_column(String(64))
    task: Mapped[str] = mapped_column(String(64))
    robot: Mapped[str] = mapped_column(String(64))
    condition_order: Mapped[list[Any]] = mapped_column(JSON)

    participant: Mapped[Participant] = relationship(back_populates="blocks")


class Trial(Base):
    __tablename__ = "trials"
    __table_args__ = (
        UniqueConstraint("participant_id", "step_key", "attempt"),
        CheckConstraint(_in("status", TRIAL_STATES), name="status"),
        CheckConstraint(_in("phase", TRIAL_PHASES), name="phase"),
        Index(
            "ix_trials_one_completed_per_step",
            "participant_id",
            "step_key",
            unique=True,
            sqlite_where=text("status = 'completed'"),
            postgresql_where=text("status = 'completed'"),
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    block_id: Mapped[int] = mapped_column(ForeignKey("blocks.id"), index=True)
    #: The visit the attempt ran in (column ``session_id``).
    visit_id: Mapped[int | None] = mapped_column("session_id", ForeignKey("sessions.id"))
    step_key: Mapped[str] = mapped_column(String(64))
    attempt: Mapped[int] = mapped_column(Integer)
    idempotency_key: Mapped[str] = mapped_column(String(64), unique=True)
    task: Mapped[str] = mapped_column(String(64))
    robot: Mapped[str] = mapped_column(String(64))
    condition: Mapped[str] = mapped_column(String(64))
    map: Mapped[str] = mapped_column(String(64))
    label: Mapped[str] = mapped_column(String(64))
    phase: Mapped[str] = mapped_column(String(16))
    trial_number: Mapped[int] = mapped_column(Integer)
    time_limit_s: Mapped[float] = mapped_column(Float)
    n_modes: Mapped[int | None] = mapped_column(Integer)
    control_rate_hz: Mapped[float] = mapped_column(Float, default=100.0)
    status: Mapped[str] = mapped_column(String(16), default="running")
    end_reason: Mapped[str | None] = mapped_column(String(16))
    success: Mapped[bool | None] = mapped_column(Boolean)
    outcome: Mapped[str | None] = mapped_column(String(32))
    duration_s: Mapped[float | None] = mapped_column(Float)
    metrics: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    #: A live trial's pacing record (see ``server.live.session.TrialResult.timing``); None for
    #: trials run headless.
    timing: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    started_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)
    ended_at: Mapped[dt.datetime | None] = mapped_column(Timestamp)

    participant: Mapped[Participant] = relationship()
    block: Mapped[Block] = relationship()


class Event(Base):
    __tablename__ = "events"
    __table_args__ = (
        UniqueConstraint("trial_id", "seq"),
        CheckConstraint(_in("kind", EVENT_KINDS), name="kind"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id"), index=True)
    seq: Mapped[int] = mapped_column(Integer)
    t: Mapped[float] = mapped_column(Float)
    kind: Mapped[str] = mapped_column(String(32))
    detail: Mapped[str | None] = mapped_column(String(200))
    created_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)


class TickBatch(Base):
    __tablename__ = "tick_batches"
    __table_args__ = (UniqueConstraint("trial_id", "seq"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id"), index=True)
    seq: Mapped[int] = mapped_column(Integer)
    t_start: Mapped[float] = mapped_column(Float)
    t_end: Mapped[float] = mapped_column(Float)
    n_ticks: Mapped[int] = mapped_column(Integer)
    columns: Mapped[list[Any]] = mapped_column(JSON)
    encoding: Mapped[str] = mapped_column(String(16))
    data: Mapped[bytes] = mapped_column(LargeBinary)
    created_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)


class SurveySubmission(Base):
    __tablename__ = "survey_submissions"
    __table_args__ = (UniqueConstraint("participant_id", "step_key"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    block_id: Mapped[int | None] = mapped_column(ForeignKey("blocks.id"))
    step_key: Mapped[str] = mapped_column(String(64))
    idempotency_key: Mapped[str] = mapped_column(String(64), unique=True)
    instrument: Mapped[str] = mapped_column(String(32))
    task: Mapped[str | None] = mapped_column(String(64))
    condition: Mapped[str | None] = mapped_column(String(64))
    submitted_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)

    responses: Mapped[list[SurveyResponse]] = relationship(order_by="SurveyResponse.id")


class SurveyResponse(Base):
    __tablename__ = "survey_responses"
    __table_args__ = (UniqueConstraint("submission_id", "item"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    submission_id: Mapped[int] = mapped_column(ForeignKey("survey_submissions.id"), index=True)
    item: Mapped[str] = mapped_column(String(64))
    score: Mapped[float] = mapped_column(Float)


class StepCompletion(Base):
    __tablename__ = "step_completions"
    __table_args__ = (UniqueConstraint("participant_id", "step_key"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    step_key: Mapped[str] = mapped_column(String(64))
    idempotency_key: Mapped[str] = mapped_column(String(64), unique=True)
    completed_at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)


class AuditEntry(Base):
    """Append-only: the migrations install triggers that refuse UPDATE and DELETE on this table."""

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[dt.datetime] = mapped_column(Timestamp, default=utcnow)
    actor: Mapped[str] = mapped_column(String(100))
    action: Mapped[str] = mapped_column(String(64))
    study_id: Mapped[int | None] = mapped_column(ForeignKey("studies.id"), index=True)
    detail: Mapped[dict[str, Any]] = mapped_column(JSON)
