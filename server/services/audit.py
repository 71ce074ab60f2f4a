"""The append-only audit log: every change to a study, every enrolment and every export.

:func:`record` adds an entry to the caller's transaction, so the entry commits together with the
change it describes (or not at all). The database refuses UPDATE and DELETE on ``audit_log``.
"""

from __future__ import annotations

import getpass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.storage.tables import AuditEntry


def cli_actor() -> str:
    """The actor name of a command-line invocation: ``cli:<os user>``."""
    try:
        return f"cli:{getpass.getuser()}"
    except (KeyError, OSError):  # no passwd entry (containers)
        return "cli:unknown"


def record(db: Session, *, actor: str, action: str, study_id: int | None = None, **detail: Any) -> AuditEntry:
    """Add one audit entry to the current transaction (the caller commits)."""
    entry = AuditEntry(actor=actor[:100], action=action, study_id=study_id, detail=detail)
    db.add(entry)
    return entry


def entries(db: Session, *, study_id: int | None = None, limit: int = 1000) -> list[AuditEntry]:
    """Audit entries, oldest first; only those of one study when ``study_id`` is given."""
    statement = select(AuditEntry).order_by(AuditEntry.id).limit(limit)
    if study_id is not None:
        statement = statement.where(AuditEntry.study_id == study_id)
    return list(db.scalars(statement))
