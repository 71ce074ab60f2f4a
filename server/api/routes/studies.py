"""Studies, their participants, enrolment, the blinding key, the audit log and exports."""

from __future__ import annotations

import shutil

from fastapi import APIRouter, BackgroundTasks, status
from fastapi.responses import FileResponse
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.api.deps import ExperimenterUser, ReaderUser, SessionDep, SettingsDep, actor_of
from server.api.schemas import (
    AuditEntryPublic,
    BlindingEntryPublic,
    CohortPublic,
    EnrolmentCreate,
    EnrolmentPublic,
    LinkPublic,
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
from server.services import audit, enrolment, runs, studies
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
    return [StudyPublic(**_public(db, s)) for s in studies.list_studies(db)]


@router.post("", response_model=StudyPublic, status_code=status.HTTP_201_CREATED)
def create_study(body: StudyCreate, user: ExperimenterUser, db: SessionDep, settings: SettingsDep) -> StudyPublic:
    """Create a study from protocol YAML (validated as ``teleop-study protocol validate`` does)."""
    protocol = _parse(settings, body.protocol_yaml, body.check_files)
    study = studies.create_study(db, protocol, body.protocol_yaml, actor=actor_of(user), seed=body.seed, name=body.name)
    return StudyPublic(**_public(db, study))


@router.get("/{study_ref}", response_model=StudyDetail)
def get_study(study_ref: str, user: ReaderUser, db: SessionDep) -> StudyDetail:
    """A study by id or name, with its cohorts' allocation counts."""
    study = studies.get_study(db, study_ref)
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
def update_study(study_ref: str, body: StudyUpdate, user: ExperimenterUser, db: SessionDep) -> StudyPublic:
    """Open, pause or close enrolment (closing is final)."""
    study = studies.set_enrolment(db, studies.get_study(db, study_ref), body.enrolment, actor=actor_of(user))
    return StudyPublic(**_public(db, study))


@router.get("/{study_ref}/protocol", response_model=ProtocolVersionPublic)
def get_protocol(study_ref: str, user: ReaderUser, db: SessionDep) -> ProtocolVersionPublic:
    return ProtocolVersionPublic.model_validate(studies.latest_version(db, studies.get_study(db, study_ref)))


@router.put("/{study_ref}/protocol", response_model=ProtocolVersionPublic)
def put_protocol(
    study_ref: str, body: ProtocolUpdate, user: ExperimenterUser, db: SessionDep, settings: SettingsDep
) -> ProtocolVersionPublic:
    """Store a new protocol version; participants enrolled earlier keep their plan."""
    study = studies.get_study(db, study_ref)
    protocol = _parse(settings, body.protocol_yaml, body.check_files)
    version = studies.update_protocol(db, study, protocol, body.protocol_yaml, actor=actor_of(user))
    return ProtocolVersionPublic.model_validate(version)


@router.get("/{study_ref}/blinding", response_model=list[BlindingEntryPublic])
def get_blinding(study_ref: str, user: ReaderUser, db: SessionDep) -> list[BlindingEntryPublic]:
    """The label-to-map key (for experimenters and analysts; participants see labels only)."""
    protocol = studies.version_protocol(studies.latest_version(db, studies.get_study(db, study_ref)))
    return [BlindingEntryPublic.model_validate(entry) for entry in studies.blinding_key(protocol)]


@router.post("/{study_ref}/participants", response_model=list[EnrolmentPublic], status_code=status.HTTP_201_CREATED)
def enroll(
    study_ref: str, body: EnrolmentCreate, user: ExperimenterUser, db: SessionDep, settings: SettingsDep
) -> list[EnrolmentPublic]:
    """Enrol N participants; the response is the only place their links appear."""
    study = studies.get_study(db, study_ref)
    created = enrolment.enroll(db, study, body.n, actor=actor_of(user), base_url=settings.base_url, site=body.site)
    return [EnrolmentPublic(participant=e.participant, link=e.link, cohort=e.cohort, sequence=e.sequence) for e in created]


@router.get("/{study_ref}/participants", response_model=list[ParticipantPublic])
def list_participants(study_ref: str, user: ReaderUser, db: SessionDep) -> list[ParticipantPublic]:
    """Every participant with their progress through the plan."""
    study = studies.get_study(db, study_ref)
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
def withdraw(study_ref: str, code: str, user: ExperimenterUser, db: SessionDep) -> ParticipantPublic:
    """Withdraw a participant: their link stops accepting results and exports leave them out."""
    study = studies.get_study(db, study_ref)
    participant = enrolment.withdraw(db, enrolment.get_participant(db, study, code), actor=actor_of(user))
    return _participant_public(db, participant)


@router.post("/{study_ref}/participants/{code}/link", response_model=LinkPublic)
def reissue_link(study_ref: str, code: str, user: ExperimenterUser, db: SessionDep, settings: SettingsDep) -> LinkPublic:
    """Issue a new link for a participant; the old one stops working."""
    study = studies.get_study(db, study_ref)
    participant = enrolment.get_participant(db, study, code)
    link = enrolment.reissue_link(db, participant, actor=actor_of(user), base_url=settings.base_url)
    return LinkPublic(participant=participant.code, link=link)


@router.get("/{study_ref}/audit", response_model=list[AuditEntryPublic])
def get_audit(study_ref: str, user: ExperimenterUser, db: SessionDep) -> list[AuditEntryPublic]:
    study = studies.get_study(db, study_ref)
    return [AuditEntryPublic.model_validate(e) for e in audit.entries(db, study_id=study.id)]


@router.post(
    "/{study_ref}/export",
    response_class=FileResponse,
    responses={200: {"content": {"application/zip": {}}, "description": "the export directory, zipped"}},
)
def export(
    study_ref: str, user: ReaderUser, db: SessionDep, background: BackgroundTasks, include_test_runs: bool = False
) -> FileResponse:
    """The de-identified export (trials.csv, surveys.csv, ticks.parquet, README, ...) as a zip;
    the experimenters' test runs only with ``include_test_runs=true``."""
    study = studies.get_study(db, study_ref)
    archive = export_zip(db, study, actor=actor_of(user), include_test_runs=include_test_runs)
    background.add_task(shutil.rmtree, archive.parent, ignore_errors=True)
    return FileResponse(archive, media_type="application/zip", filename=archive.name)
