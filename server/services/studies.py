"""Studies: creation from a protocol, protocol versions, enrolment state, the blinding key."""

from __future__ import annotations

import hashlib
import secrets
from collections import defaultdict
from dataclasses import dataclass
from typing import Literal

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.protocols import Protocol, from_snapshot, snapshot
from server.protocols.plan import design_factors
from server.services import audit
from server.services._tx import committing
from server.services.errors import ConflictError, NotFoundError
from server.storage.tables import MAX_ROW_ID, Participant, ProtocolVersion, Study, StudyMember, User

EnrolmentState = Literal["open", "paused", "closed"]


def create_study(
    db: Session,
    protocol: Protocol,
    source: str,
    *,
    actor: str,
    seed: int | None = None,
    name: str | None = None,
    owner: User | None = None,
) -> Study:
    """Create a study from a validated protocol; its first protocol version stores ``source``.

    Args:
        protocol: The validated protocol.
        source: The protocol's text as written (YAML), kept verbatim with the snapshot.
        actor: Who asks, for the audit log.
        seed: Counterbalancing seed; defaults to the protocol's ``seed``, else a random one.
        name: Study name; defaults to the protocol's ``name``.
        owner: The account that becomes the study's owner (:mod:`server.services.membership`);
            without one only admins reach the study until an owner is added.
    """
    name = name or protocol.name
    if seed is None:
        seed = protocol.seed if protocol.seed is not None else secrets.randbelow(2**63)
    if not 0 <= seed < 2**63:
        raise ConflictError(f"seed must be in [0, 2**63), got {seed}")
    with committing(db):
        if db.scalar(select(Study).where(Study.name == name)) is not None:
            raise ConflictError(f"a study named {name!r} already exists")
        study = Study(name=name, title=protocol.title, seed=seed, enrolment="open", created_by=actor)
        db.add(study)
        db.flush()
        version = _add_version(db, study, protocol, source, actor, 1)
        if owner is not None:
            if owner.role == "analyst":
                raise ConflictError(f"{owner.username!r} has an analyst account and cannot own a study")
            db.add(StudyMember(study_id=study.id, user_id=owner.id, role="owner"))
        audit.record(
            db, actor=actor, action="study.create", study_id=study.id,
            name=name, seed=seed, protocol_version=1, protocol_sha256=version.sha256,
            owner=owner.username if owner is not None else None,
        )
    return study


def _add_version(db: Session, study: Study, protocol: Protocol, source: str, actor: str, number: int) -> ProtocolVersion:
    version = ProtocolVersion(
        study_id=study.id,
        version=number,
        sha256=hashlib.sha256(source.encode("utf-8")).hexdigest(),
        source=source,
        protocol=snapshot(protocol),
        created_by=actor,
    )
    db.add(version)
    db.flush()
    return version


def update_protocol(db: Session, study: Study, protocol: Protocol, source: str, *, actor: str) -> ProtocolVersion:
    """Store a new protocol version; new enrolments use it, enrolled participants keep theirs.

    Raises:
        ConflictError: The study is closed, or the version would break participants already enrolled
            (:func:`enrolled_conflicts`, each named).
    """
    with committing(db):
        study = _lock(db, study.id)
        if study.enrolment == "closed":
            raise ConflictError(f"study {study.name!r} is closed; its protocol can no longer change")
        conflicts = enrolled_conflicts(db, study, protocol)
        if conflicts:
            raise ConflictError(
                "this protocol version would break participants already enrolled: " + "; ".join(conflicts)
                + ". Keep the design of cohorts that have participants (texts, trial counts, time limits and "
                "surveys may change), or put the new design in a new cohort"
            )
        number = (db.scalar(select(func.max(ProtocolVersion.version)).where(ProtocolVersion.study_id == study.id)) or 0) + 1
        version = _add_version(db, study, protocol, source, actor, number)
        study.title = protocol.title
        audit.record(
            db, actor=actor, action="study.protocol_update", study_id=study.id,
            protocol_version=number, protocol_sha256=version.sha256,
        )
    return version


def enrolled_conflicts(db: Session, study: Study, protocol: Protocol) -> list[str]:
    """What ``protocol`` would change under the participants already enrolled (withdrawn ones aside).

    Enrolled participants keep their own plan, but their data and the allocation stay with their
    cohort: a new version must not remove a cohort that has participants, move it to another site,
    change its blocks or its conditions (a condition name would then stand for two maps in one
    export), or change its counterbalancing (new participants continue the cohort's slot count, so
    the sequences would no longer be balanced across the cohort). Returns one sentence per cohort.
    """
    current = version_protocol(latest_version(db, study))
    codes: dict[str, list[str]] = defaultdict(list)
    rows = db.execute(
        select(Participant.cohort, Participant.code)
        .where(Participant.study_id == study.id, Participant.status != "withdrawn")
        .order_by(Participant.code)
    )
    for cohort, code in rows:
        codes[cohort].append(code)
    old = {design.name for design in current.designs()}
    new = {design.name for design in protocol.designs()}
    conflicts = []
    for cohort, members in sorted(codes.items()):
        shown = ", ".join(members[:5]) + (", ..." if len(members) > 5 else "")
        who = f"cohort {cohort!r} has {len(members)} enrolled participant(s) ({shown})"
        if cohort not in new:
            conflicts.append(f"{who} and this version removes it")
        elif cohort in old:
            change = _design_change(current, protocol, cohort, study.seed)
            if change:
                conflicts.append(f"{who} and this version changes {change}")
    return conflicts


def _design_change(old: Protocol, new: Protocol, cohort: str, seed: int) -> str | None:
    """The first difference that matters to a cohort's enrolled participants, in words, or None."""
    before, after = old.design(cohort), new.design(cohort)
    if before.site != after.site:
        return f"its site from {before.site!r} to {after.site!r}"
    blocks_old = [(b.id, b.task, old.robot_of(b.robot)) for b in before.blocks]
    blocks_new = [(b.id, b.task, new.robot_of(b.robot)) for b in after.blocks]
    if blocks_old != blocks_new:
        return f"its blocks (id, task, robot) from {blocks_old} to {blocks_new}"
    for block_old, block_new in zip(before.blocks, after.blocks):
        conditions_old = [_condition_identity(c) for c in block_old.conditions]
        conditions_new = [_condition_identity(c) for c in block_new.conditions]
        if conditions_old != conditions_new:
            return (f"block {block_old.id!r}'s conditions (name, map, checkpoint, config, n_modes) from "
                    f"{conditions_old} to {conditions_new}")
    if design_factors(before, seed) != design_factors(after, seed):
        return "its counterbalancing (block_order or condition_order): its sequences would differ"
    return None


def _condition_identity(condition) -> tuple:
    return (condition.name, condition.map, condition.checkpoint, sorted(condition.config.items()), condition.n_modes)


_TRANSITIONS: dict[str, set[str]] = {"open": {"paused", "closed"}, "paused": {"open", "closed"}, "closed": set()}


def set_enrolment(db: Session, study: Study, state: EnrolmentState, *, actor: str) -> Study:
    """Open, pause or close enrolment. Closing is final; participants already enrolled may finish."""
    with committing(db):
        study = _lock(db, study.id)
        if state == study.enrolment:
            return study
        if state not in _TRANSITIONS[study.enrolment]:
            raise ConflictError(f"enrolment of study {study.name!r} is {study.enrolment}; it cannot become {state}")
        previous = study.enrolment
        study.enrolment = state
        audit.record(db, actor=actor, action="study.enrolment", study_id=study.id, previous=previous, state=state)
    return study


def _lock(db: Session, study_id: int) -> Study:
    study = db.execute(select(Study).where(Study.id == study_id).with_for_update().execution_options(populate_existing=True)).scalar_one_or_none()
    if study is None:
        raise NotFoundError(f"no study with id {study_id}")
    return study


def lock_study(db: Session, study_id: int) -> Study:
    """Load a study holding its row lock until the transaction ends (PostgreSQL ``FOR UPDATE``;
    SQLite transactions already hold the database write lock from ``BEGIN IMMEDIATE``)."""
    return _lock(db, study_id)


def get_study(db: Session, ref: int | str) -> Study:
    """A study by id or by name; an unknown one lists the known names."""
    if isinstance(ref, str) and ref.isascii() and ref.isdigit():
        ref = int(ref)
    if isinstance(ref, int):
        study = db.get(Study, ref) if 0 < ref <= MAX_ROW_ID else None
    else:
        study = db.scalar(select(Study).where(Study.name == ref))
    if study is None:
        known = ", ".join(db.scalars(select(Study.name).order_by(Study.name))) or "(none)"
        raise NotFoundError(f"no study {ref!r}; known studies: {known}")
    return study


def list_studies(db: Session) -> list[Study]:
    return list(db.scalars(select(Study).order_by(Study.id)))


def latest_version(db: Session, study: Study) -> ProtocolVersion:
    version = db.scalar(
        select(ProtocolVersion).where(ProtocolVersion.study_id == study.id).order_by(ProtocolVersion.version.desc()).limit(1)
    )
    if version is None:  # pragma: no cover - create_study always writes version 1
        raise NotFoundError(f"study {study.name!r} has no protocol version")
    return version


def version_protocol(version: ProtocolVersion) -> Protocol:
    """The validated protocol of a stored version."""
    return from_snapshot(version.protocol)


@dataclass(frozen=True)
class BlindingEntry:
    """One row of the label-to-map key.

    Attributes:
        cohort: Cohort name.
        block: Block id (``practice`` for the practice).
        task: Task name.
        label: What participants see.
        condition: The real condition name (the export's ``condition``).
        map: Action map name.
        checkpoint: Trained weights, if any.
        n_modes: Declared modes, if any.
    """

    cohort: str
    block: str
    task: str
    label: str
    condition: str
    map: str
    checkpoint: str | None
    n_modes: int | None


def blinding_key(protocol: Protocol) -> list[BlindingEntry]:
    """The label-to-map key of every cohort and block: for the experimenter, never for participants."""
    rows = []
    for design in protocol.designs():
        if design.practice is not None:
            p = design.practice
            rows.append(BlindingEntry(design.name, "practice", p.task, p.label, p.map, p.map, p.checkpoint, p.n_modes))
        for block in design.blocks:
            for c in block.conditions:
                rows.append(
                    BlindingEntry(design.name, block.id, block.task, c.label or "", c.name or c.map, c.map, c.checkpoint, c.n_modes)
                )
    return rows


def participant_count(db: Session, study: Study) -> int:
    """The study's enrolled participants (experimenters' test runs are not participants)."""
    query = select(func.count(Participant.id)).where(Participant.study_id == study.id, Participant.test_run.is_(False))
    return db.scalar(query) or 0
