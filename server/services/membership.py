"""Study membership: which accounts reach a study, and what each may do there.

Roles in a study (``study_members.role``):

* ``owner``: everything an experimenter may, and manage the study's members (add, change a role,
  remove). A study keeps at least one owner once it has one.
* ``experimenter``: run the study: open, pause or close enrolment, publish protocol versions, enrol,
  withdraw, reissue links, start test runs, watch, abort and reset live sessions, read the audit
  log, export.
* ``analyst``: read the study, its protocol, blinding key and progress, and export.

An account's global role still bounds what it does (an analyst account is only ever an analyst
member); a global ``admin`` passes every check without being a member. To anyone else a study they
are not a member of does not exist (404, the same answer as for no study), so its name is not
revealed; a member whose role does not allow an action gets 403.
"""

from __future__ import annotations

from typing import Literal

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.services import audit
from server.services._tx import committing
from server.services.accounts import get_user
from server.services.errors import ConflictError, NotFoundError, PermissionDeniedError
from server.storage.tables import MEMBER_ROLES, Study, StudyMember, User

MemberRole = Literal["owner", "experimenter", "analyst"]

#: Who may read a study, run it, and manage its members.
READ_ROLES: tuple[MemberRole, ...] = ("owner", "experimenter", "analyst")
RUN_ROLES: tuple[MemberRole, ...] = ("owner", "experimenter")
MANAGE_ROLES: tuple[MemberRole, ...] = ("owner",)


def role_in(db: Session, study: Study, user: User) -> str | None:
    """``user``'s role in ``study``, or None when they are not a member."""
    return db.scalar(select(StudyMember.role).where(StudyMember.study_id == study.id, StudyMember.user_id == user.id))


def may(db: Session, user: User, study: Study, roles: tuple[str, ...]) -> bool:
    """Whether ``user`` is an admin or a member of ``study`` with one of ``roles`` (for showing or
    hiding controls; routes go through :func:`check`)."""
    return user.role == "admin" or role_in(db, study, user) in roles


def check(db: Session, user: User, study: Study | None, roles: tuple[str, ...], *, ref: object) -> Study:
    """``study`` when ``user`` may act on it with one of ``roles``.

    Raises:
        NotFoundError: There is no such study, or ``user`` is not a member (the same message, so a
            non-member learns nothing about the study ``ref`` names).
        PermissionDeniedError: ``user`` is a member whose role is not among ``roles``.
    """
    if study is None or user.role == "admin":
        if study is None:
            raise NotFoundError(f"no study {ref!r}")
        return study
    role = role_in(db, study, user)
    if role is None:
        raise NotFoundError(f"no study {ref!r}")
    if role not in roles:
        raise PermissionDeniedError(
            f"your role in study {study.name!r} is {role}; this needs one of: {', '.join(roles)}"
        )
    return study


def visible_studies(db: Session, user: User) -> list[Study]:
    """The studies ``user`` is a member of (every study for an admin), by id."""
    statement = select(Study).order_by(Study.id)
    if user.role != "admin":
        statement = statement.join(StudyMember, StudyMember.study_id == Study.id).where(StudyMember.user_id == user.id)
    return list(db.scalars(statement))


def members(db: Session, study: Study) -> list[StudyMember]:
    """The study's members, owners first, then by username."""
    order = {role: rank for rank, role in enumerate(MEMBER_ROLES)}
    rows = db.scalars(select(StudyMember).where(StudyMember.study_id == study.id))
    return sorted(rows, key=lambda m: (order[m.role], m.user.username))


def set_member(db: Session, study: Study, *, username: str, role: str, actor: str) -> StudyMember:
    """Add ``username`` to ``study`` with ``role``, or change their role (audited: ``study.member_add``
    or ``study.member_role``).

    Raises:
        ConflictError: An unknown role, an analyst account given more than ``analyst``, or the last
            owner demoted.
        NotFoundError: No such account.
    """
    if role not in MEMBER_ROLES:
        raise ConflictError(f"unknown study role {role!r}; roles: {', '.join(MEMBER_ROLES)}")
    with committing(db):
        _lock(db, study)
        user = get_user(db, username)
        if user.role == "analyst" and role != "analyst":
            raise ConflictError(f"{username!r} has an analyst account; in a study it can only be an analyst")
        member = _member(db, study, user)
        if member is None:
            member = StudyMember(study_id=study.id, user_id=user.id, role=role)
            db.add(member)
            audit.record(db, actor=actor, action="study.member_add", study_id=study.id, username=username, role=role)
        elif member.role != role:
            _keep_an_owner(db, study, member)
            audit.record(db, actor=actor, action="study.member_role", study_id=study.id, username=username,
                         previous=member.role, role=role)
            member.role = role
        db.flush()
    return member


def remove_member(db: Session, study: Study, *, username: str, actor: str) -> None:
    """Remove ``username`` from ``study`` (audited: ``study.member_remove``); the last owner stays."""
    with committing(db):
        _lock(db, study)
        member = _member(db, study, get_user(db, username))
        if member is None:
            raise NotFoundError(f"{username!r} is not a member of study {study.name!r}")
        _keep_an_owner(db, study, member)
        db.delete(member)
        audit.record(db, actor=actor, action="study.member_remove", study_id=study.id, username=username,
                     role=member.role)


def _lock(db: Session, study: Study) -> None:
    """Hold the study's row lock (PostgreSQL), so that two changes cannot both remove "another" owner."""
    db.execute(select(Study.id).where(Study.id == study.id).with_for_update())


def _member(db: Session, study: Study, user: User) -> StudyMember | None:
    return db.scalar(select(StudyMember).where(StudyMember.study_id == study.id, StudyMember.user_id == user.id))


def _keep_an_owner(db: Session, study: Study, leaving: StudyMember) -> None:
    """Refuse to take the owner role from ``leaving`` when they are the study's last owner."""
    if leaving.role != "owner":
        return
    owners = db.scalar(select(func.count(StudyMember.id)).where(StudyMember.study_id == study.id,
                                                               StudyMember.role == "owner"))
    if owners <= 1:
        raise ConflictError(
            f"{leaving.user.username!r} is the last owner of study {study.name!r}; make another member owner first"
        )
