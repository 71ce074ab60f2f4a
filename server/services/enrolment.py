"""Enrolment: allocating participants to cohorts and sequences, and issuing their links.

Allocation is concurrency-safe: each call holds the study's lock (PostgreSQL ``SELECT ... FOR
UPDATE`` on the study row; SQLite ``BEGIN IMMEDIATE``) while it reads the cohort counts and writes
the new participants, and the database's unique constraints on ``(study, cohort, slot)`` and
``(study, code)`` make a double allocation impossible even if the lock were bypassed. Within a
cohort, slot ``k`` follows sequence ``k mod K`` of the cohort's design (see
:mod:`server.protocols.counterbalance`), so after any number of enrolments the sequences' counts
differ by at most one, and every participant's plan can be recomputed from the study seed.

Enrolling N participants is one transaction: either all N links are issued or none.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.protocols import CohortCount, ParticipantPlan, build_plan, choose_cohort
from server.security import new_participant_token, token_digest
from server.services import audit
from server.services._tx import committing
from server.services.errors import ConflictError, EnrolmentClosedError, NotFoundError
from server.services.studies import latest_version, lock_study, version_protocol
from server.storage.tables import Block, Participant, ParticipantIdentity, Study, utcnow

MAX_ENROL_AT_ONCE = 1000


@dataclass(frozen=True)
class Enrolment:
    """One new participant, as handed to the experimenter.

    Attributes:
        participant: Pseudonymous code (``P0001``).
        token: The link token; shown once, only its hash is stored.
        link: Full participant link.
        cohort: Cohort name.
        sequence: Which of the cohort's sequences the participant follows.
        slot: The participant's position in the cohort's allocation.
    """

    participant: str
    token: str
    link: str
    cohort: str
    sequence: int
    slot: int


def participant_link(base_url: str, token: str) -> str:
    """The link a participant opens: ``<base_url>/p/<token>``."""
    return f"{base_url.rstrip('/')}/p/{token}"


def enroll(
    db: Session,
    study: Study,
    n: int,
    *,
    actor: str,
    base_url: str,
    site: str | None = None,
    simulated: bool = False,
) -> list[Enrolment]:
    """Enrol ``n`` participants and return their links (see the module docstring).

    Args:
        study: An open study.
        n: How many participants, 1..1000.
        actor: Who asks, for the audit log.
        base_url: Origin of the links.
        site: Only cohorts of this site are eligible (None: any cohort).
        simulated: The participants are simulated (a pilot); exports mark their data.
    """
    if not 1 <= n <= MAX_ENROL_AT_ONCE:
        raise ConflictError(f"enrol between 1 and {MAX_ENROL_AT_ONCE} participants at once, got {n}")
    created: list[Enrolment] = []
    with committing(db):
        study = lock_study(db, study.id)
        if study.enrolment != "open":
            raise EnrolmentClosedError(f"enrolment of study {study.name!r} is {study.enrolment}")
        version = latest_version(db, study)
        protocol = version_protocol(version)
        counts = cohort_counts(db, study)
        next_slot = _next_slots(db, study)
        for _ in range(n):
            cohort = choose_cohort(protocol, counts, site=site)
            slot = next_slot.get(cohort, 0)
            plan = build_plan(protocol, cohort, slot, study.seed)
            token = new_participant_token()
            study.participant_count += 1
            code = f"P{study.participant_count:04d}"
            participant = Participant(
                study_id=study.id,
                protocol_version_id=version.id,
                code=code,
                token_hash=token_digest(token),
                cohort=cohort,
                site=site,
                slot=slot,
                sequence=plan.sequence,
                plan=plan.model_dump(mode="json"),
                status="enrolled",
                simulated=simulated,
            )
            db.add(participant)
            db.flush()
            _add_blocks(db, participant, plan)
            next_slot[cohort] = slot + 1
            previous = counts.get(cohort, CohortCount())
            counts[cohort] = CohortCount(previous.completed, previous.allocated + 1)
            created.append(
                Enrolment(code, token, participant_link(base_url, token), cohort, plan.sequence, slot)
            )
        db.flush()
        audit.record(
            db, actor=actor, action="study.enroll", study_id=study.id, n=n, site=site, simulated=simulated,
            protocol_version=version.version,
            participants=[{"participant": e.participant, "cohort": e.cohort, "sequence": e.sequence} for e in created],
        )
    return created


def enroll_test_run(db: Session, study: Study, *, actor: str, base_url: str) -> Enrolment:
    """A test run for an experimenter: a participant on the plan the next real participant would
    get, who takes no allocation slot and no participant code (``T001``, ``T002``, ... apart from
    ``P0001``, ...), so the study's counterbalancing goes on as if it never happened, and whom
    exports leave out by default. Allowed whatever the study's enrolment state, to try a protocol
    before opening it."""
    with committing(db):
        study = lock_study(db, study.id)
        version = latest_version(db, study)
        protocol = version_protocol(version)
        cohort = choose_cohort(protocol, cohort_counts(db, study))
        plan = build_plan(protocol, cohort, _next_slots(db, study).get(cohort, 0), study.seed)
        earlier = db.scalar(
            select(func.count(Participant.id)).where(Participant.study_id == study.id, Participant.test_run.is_(True))
        )
        token = new_participant_token()
        participant = Participant(
            study_id=study.id, protocol_version_id=version.id, code=f"T{earlier + 1:03d}",
            token_hash=token_digest(token), cohort=cohort, slot=-(earlier + 1),  # below every real slot
            sequence=plan.sequence, plan=plan.model_dump(mode="json"), status="enrolled", test_run=True,
        )
        db.add(participant)
        db.flush()
        _add_blocks(db, participant, plan)
        audit.record(db, actor=actor, action="study.test_run", study_id=study.id, participant=participant.code,
                     cohort=cohort, sequence=plan.sequence, protocol_version=version.version)
    return Enrolment(participant.code, token, participant_link(base_url, token), cohort, plan.sequence, participant.slot)


def _add_blocks(db: Session, participant: Participant, plan: ParticipantPlan) -> None:
    for block in plan.blocks:
        db.add(
            Block(
                participant_id=participant.id, position=block.position, block_key=block.block_id,
                task=block.task, robot=block.robot, condition_order=list(block.conditions),
            )
        )


def cohort_counts(db: Session, study: Study) -> dict[str, CohortCount]:
    """Each cohort's allocated and completed participants (cohorts without any are absent; test runs
    never count)."""
    rows = db.execute(
        select(
            Participant.cohort,
            func.count(Participant.id),
            func.count(Participant.id).filter(Participant.status == "completed"),
        )
        .where(Participant.study_id == study.id, Participant.test_run.is_(False))
        .group_by(Participant.cohort)
    ).all()
    return {cohort: CohortCount(completed=int(done), allocated=int(total)) for cohort, total, done in rows}


def _next_slots(db: Session, study: Study) -> dict[str, int]:
    rows = db.execute(
        select(Participant.cohort, func.max(Participant.slot))
        .where(Participant.study_id == study.id, Participant.test_run.is_(False))
        .group_by(Participant.cohort)
    ).all()
    return {cohort: int(top) + 1 for cohort, top in rows}


def participant_by_token(db: Session, token: str) -> Participant:
    """The participant a link token belongs to; anything else is :class:`NotFoundError`."""
    if not isinstance(token, str) or not 16 <= len(token) <= 128:
        raise NotFoundError("unknown participant link")
    participant = db.scalar(select(Participant).where(Participant.token_hash == token_digest(token)))
    if participant is None:
        raise NotFoundError("unknown participant link")
    return participant


def get_participant(db: Session, study: Study, code: str) -> Participant:
    participant = db.scalar(select(Participant).where(Participant.study_id == study.id, Participant.code == code))
    if participant is None:
        raise NotFoundError(f"no participant {code!r} in study {study.name!r}")
    return participant


def plan_of(participant: Participant) -> ParticipantPlan:
    """The participant's stored plan."""
    return ParticipantPlan.model_validate(participant.plan)


def reissue_link(db: Session, participant: Participant, *, actor: str, base_url: str) -> str:
    """Replace a participant's link token (the old link stops working) and return the new link."""
    token = new_participant_token()
    with committing(db):
        participant = db.execute(
            select(Participant).where(Participant.id == participant.id).with_for_update().execution_options(populate_existing=True)
        ).scalar_one()
        participant.token_hash = token_digest(token)
        audit.record(db, actor=actor, action="participant.reissue_link", study_id=participant.study_id,
                     participant=participant.code)
    return participant_link(base_url, token)


def withdraw(db: Session, participant: Participant, *, actor: str) -> Participant:
    """Mark a participant withdrawn: their link stops accepting results and exports leave them out."""
    with committing(db):
        participant = db.execute(
            select(Participant).where(Participant.id == participant.id).with_for_update().execution_options(populate_existing=True)
        ).scalar_one()
        if participant.status != "withdrawn":
            previous = participant.status
            participant.status = "withdrawn"
            audit.record(db, actor=actor, action="participant.withdraw", study_id=participant.study_id,
                         participant=participant.code, previous=previous)
    return participant


def store_identity(db: Session, participant: Participant, *, kind: str, value: str) -> None:
    """Keep an identifying value (an email, a panel id) apart from the study data; never exported."""
    if not kind or len(kind) > 32 or not value or len(value) > 320:
        raise ConflictError("identity kind must be 1-32 characters and value 1-320 characters")
    with committing(db):
        row = db.scalar(
            select(ParticipantIdentity).where(
                ParticipantIdentity.participant_id == participant.id, ParticipantIdentity.kind == kind
            )
        )
        if row is None:
            db.add(ParticipantIdentity(participant_id=participant.id, kind=kind, value=value))
        else:
            row.value = value
            row.created_at = utcnow()
