"""Studies, their participants, enrolment, the blinding key, the audit log and exports."""

from __future__ import annotations

import shutil

from typing import Annotated

from fastapi import APIRouter, BackgroundTasks, Path, Response, status
from fastapi.responses import FileResponse
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.api.deps import (
    ExperimenterUser,
    ReaderUser,
    SessionDep,
    SettingsDep,
    StudyOwner,
    StudyReader,
    StudyRunner,
    actor_of,
)
from server.api.schemas import (
    AuditEntryPublic,
    BlindingEntryPublic,
    CohortPublic,
    EnrolmentCreate,
    EnrolmentPublic,
    LinkPublic,
    MemberPublic,
    MemberSet,
    ParticipantPublic,
    ProtocolUpdate,
    ProtocolVersionPublic,
    StudyCreate,
    StudyDetail,
    StudyPublic,
    StudyUpdate,
)
from server.core.config import Settings
from server.protocols import CohortCount, cohort_sequence_count, parse_protocol
from server.services import audit, enrolment, membership, runs, studies
from server.services.export import export_zip
from server.storage.tables import Participant, Study

router = APIRouter(prefix="/api/studies", tags=["studies"])


def _public(db: Session, study: Study) -> dict:
    return {
        "id": study.id,
        "name": study.name,
        "title": study.title,
        "seed": study.seed,
        "enrolment": study.enrolment,
        "protocol_version": studies.latest_version(db, study).version,
        "participants": studies.participant_count(db, study),
        "created_at": study.created_at,
        "created_by": study.created_by,
    }


def _parse(settings: Settings, text: str, check_files: bool):
    return parse_protocol(
        text, source="protocol", checkpoint_dir=settings.checkpoint_dir if check_files else None
    )


@router.get("", response_model=list[StudyPublic])
def list_studies(user: ReaderUser, db: SessionDep) -> list[StudyPublic]:
    """The studies the account is a member of (every study for an admin)."""
    return [StudyPublic(**_public(db, s)) for s in membership.visible_studies(db, user)]


@router.post("", response_model=StudyPublic, status_code=status.HTTP_201_CREATED)
def create_study(body: StudyCreate, user: ExperimenterUser, db: SessionDep, settings: SettingsDep) -> StudyPublic:
    """Create a study from protocol YAML (validated as ``teleop-study protocol validate`` does);
    the account that creates it becomes its owner."""
    protocol = _parse(settings, body.protocol_yaml, body.check_files)
    study = studies.create_study(
        db, protocol, body.protocol_yaml, actor=actor_of(user), seed=body.seed, name=body.name, owner=user
    )
    return StudyPublic(**_public(db, study))


@router.get("/{study_ref}", response_model=StudyDetail)
def get_study(access: StudyReader, db: SessionDep) -> StudyDetail:
    """A study by id or name, with its cohorts' allocation counts."""
    study = access.study
    protocol = studies.version_protocol(studies.latest_version(db, study))
    counts = enrolment.cohort_counts(db, study)
    none = CohortCount()
    cohorts = [
        CohortPublic(
            name=d.name, site=d.site, target_n=d.target_n,
            allocated=counts.get(d.name, none).allocated, completed=counts.get(d.name, none).completed,
            sequences=cohort_sequence_count(protocol, d.name, study.seed),
        )
        for d in protocol.designs()
    ]
    return StudyDetail(**_public(db, study), cohorts=cohorts)


@router.patch("/{study_ref}", response_model=StudyPublic)
def update_study(body: StudyUpdate, access: StudyRunner, db: SessionDep) -> StudyPublic:
    """Open, pause or close enrolment (closing is final)."""
    study = studies.set_enrolment(db, access.study, body.enrolment, actor=actor_of(access.user))
    return StudyPublic(**_public(db, study))


@router.get("/{study_ref}/protocol", response_model=ProtocolVersionPublic)
def get_protocol(access: StudyReader, db: SessionDep) -> ProtocolVersionPublic:
    return ProtocolVersionPublic.model_validate(studies.latest_version(db, access.study))


@router.put("/{study_ref}/protocol", response_model=ProtocolVersionPublic)
def put_protocol(
    body: ProtocolUpdate, access: StudyRunner, db: SessionDep, settings: SettingsDep
) -> ProtocolVersionPublic:
    """Store a new protocol version; participants enrolled earlier keep their plan."""
    study = access.study
    protocol = _parse(settings, body.protocol_yaml, body.check_files)
    version = studies.update_protocol(db, study, protocol, body.protocol_yaml, actor=actor_of(access.user))
    return ProtocolVersionPublic.model_validate(version)


@router.get("/{study_ref}/blinding", response_model=list[BlindingEntryPublic])
def get_blinding(access: StudyReader, db: SessionDep) -> list[BlindingEntryPublic]:
    """The label-to-map key (for experimenters and analysts; participants see labels only)."""
    protocol = studies.version_protocol(studies.latest_version(db, access.study))
    return [BlindingEntryPublic.model_validate(entry) for entry in studies.blinding_key(protocol)]


@router.post("/{study_ref}/participants", response_model=list[EnrolmentPublic], status_code=status.HTTP_201_CREATED)
def enroll(
    body: EnrolmentCreate, access: StudyRunner, db: SessionDep, settings: SettingsDep
) -> list[EnrolmentPublic]:
    """Enrol N participants; the response is the only place their links appear."""
    study = access.study
    created = enrolment.enroll(db, study, body.n, actor=actor_of(access.user), base_url=settings.base_url, site=body.site)
    return [EnrolmentPublic(participant=e.participant, link=e.link, cohort=e.cohort, sequence=e.sequence) for e in created]


@router.get("/{study_ref}/participants", response_model=list[ParticipantPublic])
def list_participants(access: StudyReader, db: SessionDep) -> list[ParticipantPublic]:
    """Every participant with their progress through the plan."""
    study = access.study
    rows = db.scalars(select(Participant).where(Participant.study_id == study.id).order_by(Participant.code))
    return [_participant_public(db, p) for p in rows]


def _participant_public(db: Session, participant: Participant) -> ParticipantPublic:
    state = runs.progress(db, participant)
    return ParticipantPublic(
        participant=participant.code, cohort=participant.cohort, site=participant.site,
        sequence=participant.sequence, status=participant.status, steps_done=len(state.done),
        steps_total=state.total, next_step=state.next_step.key if state.next_step else None,
        created_at=participant.created_at, last_seen_at=participant.last_seen_at, test_run=participant.test_run,
        system_check=participant.system_check,
    )


@router.post("/{study_ref}/participants/{code}/withdraw", response_model=ParticipantPublic)
def withdraw(code: str, access: StudyRunner, db: SessionDep) -> ParticipantPublic:
    """Withdraw a participant: their link stops accepting results and exports leave them out."""
    study = access.study
    participant = enrolment.withdraw(db, enrolment.get_participant(db, study, code), actor=actor_of(access.user))
    return _participant_public(db, participant)


@router.post("/{study_ref}/participants/{code}/link", response_model=LinkPublic)
def reissue_link(code: str, access: StudyRunner, db: SessionDep, settings: SettingsDep) -> LinkPublic:
    """Issue a new link for a participant; the old one stops working."""
    study = access.study
    participant = enrolment.get_participant(db, study, code)
    link = enrolment.reissue_link(db, participant, actor=actor_of(access.user), base_url=settings.base_url)
    return LinkPublic(participant=participant.code, link=link)


@router.get("/{study_ref}/audit", response_model=list[AuditEntryPublic])
def get_audit(access: StudyRunner, db: SessionDep) -> list[AuditEntryPublic]:
    study = access.study
    return [AuditEntryPublic.model_validate(e) for e in audit.entries(db, study_id=study.id)]


@router.post(
    "/{study_ref}/export",
    response_class=FileResponse,
    responses={200: {"content": {"application/zip": {}}, "description": "the export directory, zipped"}},
)
def export(
    access: StudyReader, db: SessionDep, background: BackgroundTasks, include_test_runs: bool = False
) -> FileResponse:
    """The de-identified export (trials.csv, surveys.csv, ticks.parquet, README, ...) as a zip;
    the experimenters' test runs only with ``include_test_runs=true``."""
    study = access.study
    archive = export_zip(db, study, actor=actor_of(access.user), include_test_runs=include_test_runs)
    background.add_task(shutil.rmtree, archive.parent, ignore_errors=True)
    return FileResponse(archive, media_type="application/zip", filename=archive.name)


@router.get("/{study_ref}/members", response_model=list[MemberPublic])
def list_members(access: StudyReader, db: SessionDep) -> list[MemberPublic]:
    """Who may reach the study, and their role in it (owners first)."""
    return [_member_public(m) for m in membership.members(db, access.study)]


Username = Annotated[str, Path(max_length=64)]


@router.put("/{study_ref}/members/{username}", response_model=MemberPublic)
def set_member(username: Username, body: MemberSet, access: StudyOwner, db: SessionDep) -> MemberPublic:
    """Add an account to the study or change its role there (owners and admins; audited)."""
    member = membership.set_member(db, access.study, username=username, role=body.role, actor=actor_of(access.user))
    return _member_public(member)


@router.delete("/{study_ref}/members/{username}", status_code=status.HTTP_204_NO_CONTENT)
def remove_member(username: Username, access: StudyOwner, db: SessionDep) -> Response:
    """Remove an account from the study; the last owner cannot be removed (audited)."""
    membership.remove_member(db, access.study, username=username, actor=actor_of(access.user))
    return Response(status_code=status.HTTP_204_NO_CONTENT)


def _member_public(member) -> MemberPublic:
    return MemberPublic(username=member.user.username, role=member.role, added_at=member.added_at)
