"""Transaction helper: every service call commits before it returns, or rolls back."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy.orm import Session


@contextmanager
def committing(db: Session) -> Iterator[Session]:
    """Run a block in ``db``'s transaction and commit it; roll back on any exception.

    A service returns only after the commit, so whatever it acknowledges is durable.
    """
    try:
        yield db
        db.commit()
    except BaseException:
        db.rollback()
        raise
