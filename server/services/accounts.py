"""Accounts with roles, and login tokens.

Roles: ``admin`` (everything, including accounts), ``experimenter`` (create and change studies,
enrol, export), ``analyst`` (read studies and progress, export). The first admin comes from
``teleop-study user create --role admin`` (or, in development mode on an empty database, from
``serve``).
"""

from __future__ import annotations

import datetime as dt
import functools
import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Literal

import anyio
import anyio.to_thread
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.security import (
    dummy_verify,
    hash_password,
    new_login_token,
    new_password,
    token_digest,
    verify_password,
)
from server.services import audit
from server.services._tx import committing
from server.services.errors import AuthenticationError, ConflictError, NotFoundError, TooManyAttemptsError
from server.storage.tables import AuthToken, User, utcnow

Role = Literal["admin", "experimenter", "analyst"]
USERNAME_PATTERN = re.compile(r"^[A-Za-z0-9_.@-]{3,64}$")


def create_user(db: Session, *, username: str, role: Role, password: str, actor: str) -> User:
    """Create an account; a taken username or a weak password is refused."""
    if not USERNAME_PATTERN.match(username):
        raise ConflictError(
            f"invalid username {username!r}: use 3-64 letters, digits or . _ @ -"
        )
    if role not in ("admin", "experimenter", "analyst"):
        raise ConflictError(f"unknown role {role!r}; roles: admin, experimenter, analyst")
    password_hash = hash_password(password)
    with committing(db):
        if db.scalar(select(User).where(User.username == username)) is not None:
            raise ConflictError(f"user {username!r} already exists")
        user = User(username=username, role=role, password_hash=password_hash, is_active=True)
        db.add(user)
        db.flush()
        audit.record(db, actor=actor, action="user.create", username=username, role=role)
    return user


def set_password(db: Session, *, username: str, password: str, actor: str) -> User:
    """Replace an account's password and revoke its login tokens (audited)."""
    password_hash = hash_password(password)
    with committing(db):
        user = get_user(db, username)
        user.password_hash = password_hash
        revoked = _revoke_all(db, user)
        audit.record(db, actor=actor, action="user.password", username=username, tokens_revoked=revoked)
    return user


def set_active(db: Session, *, username: str, active: bool, actor: str) -> User:
    """Disable an account (its login tokens are revoked and it can no longer log in) or enable it
    again (audited either way)."""
    with committing(db):
        user = get_user(db, username)
        user.is_active = active
        revoked = 0 if active else _revoke_all(db, user)
        audit.record(
            db, actor=actor, action="user.enable" if active else "user.disable", username=username,
            tokens_revoked=revoked,
        )
    return user


def revoke_tokens(db: Session, *, username: str, actor: str) -> int:
    """Log an account out everywhere: every login token it holds stops working (audited). Returns
    how many were revoked."""
    with committing(db):
        revoked = _revoke_all(db, get_user(db, username))
        audit.record(db, actor=actor, action="user.revoke_tokens", username=username, tokens_revoked=revoked)
    return revoked


def get_user(db: Session, username: str) -> User:
    """An account by username; NotFoundError names it when there is none."""
    user = db.scalar(select(User).where(User.username == username))
    if user is None:
        raise NotFoundError(f"no user {username!r}")
    return user


def _revoke_all(db: Session, user: User) -> int:
    tokens = list(db.scalars(select(AuthToken).where(AuthToken.user_id == user.id, AuthToken.revoked_at.is_(None))))
    for token in tokens:
        token.revoked_at = utcnow()
    return len(tokens)


def create_development_admin(db: Session, *, username: str = "admin") -> str | None:
    """Create the account ``username`` (role admin) with a random password, which is returned, on a
    database that has no account yet; None (and nothing changed) when any account exists.

    Only for development mode: ``serve`` prints the password once. An existing account's password
    is never replaced."""
    with committing(db):
        has_accounts = db.scalar(select(User.id).limit(1)) is not None
    if has_accounts:
        return None
    password = new_password()
    create_user(db, username=username, role="admin", password=password, actor="serve:development")
    return password


#: Password checks (scrypt: 32 MiB and about 0.15 s each) that run at once; further logins wait for
#: a slot without holding a worker thread, so a login flood cannot starve the participant pages.
CONCURRENT_PASSWORD_CHECKS = 2


def find_account(db: Session, *, username: str) -> User | None:
    """The account named ``username`` (None if there is none), read in a transaction that has ended
    when this returns: on SQLite every transaction holds the write lock, and the password check
    that follows is slow, so it must run outside any transaction."""
    with committing(db):
        return db.scalar(select(User).where(User.username == username))


def password_matches(user: User | None, password: str) -> bool:
    """Whether ``user`` is an active account with this password. Without an account the check costs
    the same time, so unknown usernames are not revealed by timing. Runs no database statement."""
    if user is None:
        dummy_verify(password)
        return False
    return verify_password(password, user.password_hash) and user.is_active


def authenticate(db: Session, *, username: str, password: str) -> User:
    """The active account with these credentials; otherwise :class:`AuthenticationError`.

    No transaction is open while the password is checked (see :func:`find_account`)."""
    user = find_account(db, username=username)
    if not password_matches(user, password):
        raise AuthenticationError("wrong username or password")
    return user


def record_login(db: Session, user: User, *, client: str, succeeded: bool) -> None:
    """Audit a login attempt on an existing account (``auth.login`` or ``auth.login_failed``, with
    the client address). Attempts on unknown usernames are not recorded: they name no account,
    may hold a mistyped password, and would let anyone grow the append-only log."""
    with committing(db):
        audit.record(
            db, actor=f"user:{user.username}" if succeeded else f"client:{client[:64]}",
            action="auth.login" if succeeded else "auth.login_failed",
            username=user.username, client=client[:64],
        )


class LoginThrottle:
    """Pauses logins for an account from one address after repeated failures. Thread-safe.

    After ``max_failures`` failed attempts for the same (username, client address) within
    ``window_s``, further attempts are refused, without checking the password, until the oldest of
    those failures leaves the window. A success clears the record. The record lives in the server
    process (one per app), so a restart forgets it.

    Args:
        max_failures: Failed attempts allowed within the window.
        window_s: The window, in [s].
        clock: Monotonic clock in [s].
        max_keys: Most (username, address) records kept; the quietest go first.
        concurrent_checks: Password checks that run at once (see :meth:`authenticate`).
    """

    def __init__(
        self,
        max_failures: int = 5,
        window_s: float = 900.0,
        clock: Callable[[], float] = time.monotonic,
        max_keys: int = 10_000,
        concurrent_checks: int = CONCURRENT_PASSWORD_CHECKS,
    ):
        self.max_failures = max_failures
        self.window_s = window_s
        self.max_keys = max_keys
        self._clock = clock
        self._lock = threading.Lock()
        self._failures: dict[tuple[str, str], deque[float]] = {}
        self.concurrent_checks = concurrent_checks
        self._limiter: anyio.CapacityLimiter | None = None

    def _recent(self, key: tuple[str, str], now: float) -> deque[float]:
        failures = self._failures.get(key, deque())
        while failures and now - failures[0] >= self.window_s:
            failures.popleft()
        return failures

    def _make_room(self, now: float) -> None:
        """Keep at most ``max_keys`` records: drop the expired ones, then the longest quiet ones."""
        for key in [k for k, failures in self._failures.items() if not self._recent(k, now)]:
            del self._failures[key]
        while len(self._failures) >= self.max_keys:
            del self._failures[min(self._failures, key=lambda k: self._failures[k][-1])]

    def check(self, username: str, client: str) -> None:
        """Raise :class:`TooManyAttemptsError` while logins for this key are paused."""
        key, now = (username.lower(), client), self._clock()
        with self._lock:
            failures = self._recent(key, now)
            if len(failures) >= self.max_failures:
                wait = failures[0] + self.window_s - now
                raise TooManyAttemptsError(
                    f"too many failed logins; try again in {math.ceil(wait / 60)} minute(s)", retry_after_s=wait
                )

    def failed(self, username: str, client: str) -> None:
        key, now = (username.lower(), client), self._clock()
        with self._lock:
            failures = self._recent(key, now)
            if key not in self._failures:
                if len(self._failures) >= self.max_keys:
                    self._make_room(now)
                self._failures[key] = failures
            failures.append(now)

    def succeeded(self, username: str, client: str) -> None:
        with self._lock:
            self._failures.pop((username.lower(), client), None)

    async def authenticate(self, db: Session, *, username: str, password: str, client: str) -> User:
        """:func:`authenticate` for an async route, refused while paused, with the outcome recorded.

        The account is read on a worker thread and the transaction ended; then the password is
        checked on a worker thread too, at most :data:`CONCURRENT_PASSWORD_CHECKS` at once. Logins
        beyond those wait here, on the event loop, not on a worker thread."""
        self.check(username, client)
        user = await anyio.to_thread.run_sync(functools.partial(find_account, db, username=username))
        matches = await anyio.to_thread.run_sync(password_matches, user, password, limiter=self._password_slots())
        if user is not None:
            await anyio.to_thread.run_sync(functools.partial(record_login, db, user, client=client, succeeded=matches))
        if not matches:
            self.failed(username, client)
            raise AuthenticationError("wrong username or password")
        self.succeeded(username, client)
        return user

    def _password_slots(self) -> anyio.CapacityLimiter:
        # Made on first use, inside the event loop that serves the logins.
        if self._limiter is None:
            self._limiter = anyio.CapacityLimiter(self.concurrent_checks)
        return self._limiter


def issue_token(db: Session, user: User, *, ttl_s: float) -> tuple[str, AuthToken]:
    """A new login token for ``user``, valid for ``ttl_s`` seconds; only its hash is stored."""
    token = new_login_token()
    with committing(db):
        row = AuthToken(
            user_id=user.id,
            token_hash=token_digest(token),
            expires_at=utcnow() + dt.timedelta(seconds=ttl_s),
        )
        db.add(row)
    return token, row


def user_for_token(db: Session, token: str) -> User:
    """The account a login token belongs to; unknown, revoked or expired tokens are refused."""
    row = db.scalar(select(AuthToken).where(AuthToken.token_hash == token_digest(token)))
    if row is None or row.revoked_at is not None or _aware(row.expires_at) <= utcnow():
        raise AuthenticationError("invalid or expired token; log in again")
    user = db.get(User, row.user_id)
    if user is None or not user.is_active:
        raise AuthenticationError("invalid or expired token; log in again")
    return user


def revoke_token(db: Session, token: str) -> None:
    """Log out: the token stops working."""
    with committing(db):
        row = db.scalar(select(AuthToken).where(AuthToken.token_hash == token_digest(token)))
        if row is not None and row.revoked_at is None:
            row.revoked_at = utcnow()


def list_users(db: Session) -> list[User]:
    return list(db.scalars(select(User).order_by(User.username)))


def _aware(moment: dt.datetime) -> dt.datetime:
    """SQLite returns naive datetimes; they are UTC."""
    return moment if moment.tzinfo is not None else moment.replace(tzinfo=dt.timezone.utc)
