"""Participant links just issued in the dashboard, kept in memory for a short while.

A link exists in clear only when it is issued (the database keeps its hash). The dashboard's
enrolment and reissue forms post, put the new links here and redirect to a page that shows them,
so that reloading that page shows the same links instead of enrolling again. Only the account that
issued a batch can see it, and only for :data:`KEEP_S` seconds.
"""

from __future__ import annotations

import secrets
import threading
import time
from dataclasses import dataclass, field

#: How long a batch of new links can be shown again, in [s].
KEEP_S = 30 * 60
#: Batches kept at most (the oldest is forgotten first).
MAX_BATCHES = 200


@dataclass(frozen=True)
class IssuedLink:
    """One participant's new link: pseudonymous code, cohort and the link itself."""

    participant: str
    cohort: str
    link: str


@dataclass(frozen=True)
class IssuedBatch:
    """Links issued by one request (an enrolment, or one reissue)."""

    username: str
    study_id: int
    links: tuple[IssuedLink, ...]
    reissued: bool
    issued_at: float = field(default_factory=time.monotonic)


class IssuedLinks:
    """The recent batches by an unguessable id."""

    def __init__(self, *, keep_s: float = KEEP_S, max_batches: int = MAX_BATCHES) -> None:
        self.keep_s = float(keep_s)
        self.max_batches = int(max_batches)
        self._batches: dict[str, IssuedBatch] = {}
        self._lock = threading.Lock()

    def put(self, batch: IssuedBatch) -> str:
        """Keep ``batch``; returns its id."""
        batch_id = secrets.token_urlsafe(16)
        with self._lock:
            self._forget_expired()
            while len(self._batches) >= self.max_batches:
                self._batches.pop(next(iter(self._batches)))
            self._batches[batch_id] = batch
        return batch_id

    def get(self, batch_id: str, *, username: str, study_id: int) -> IssuedBatch | None:
        """The batch ``batch_id`` if ``username`` issued it for ``study_id`` and it has not expired."""
        with self._lock:
            self._forget_expired()
            batch = self._batches.get(batch_id)
        if batch is None or batch.username != username or batch.study_id != study_id:
            return None
        return batch

    def _forget_expired(self) -> None:
        now = time.monotonic()
        for batch_id in [k for k, b in self._batches.items() if now - b.issued_at > self.keep_s]:
            del self._batches[batch_id]
