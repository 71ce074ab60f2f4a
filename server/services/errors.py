"""Errors the service layer raises on purpose; the API maps each family to an HTTP status."""

from __future__ import annotations

from server.kernel.errors import TeleopStudyError


class NotFoundError(TeleopStudyError, LookupError):
    """A study, participant, trial or step does not exist (HTTP 404)."""


class ConflictError(TeleopStudyError):
    """The request is valid but the current state forbids it (HTTP 409)."""


class EnrolmentClosedError(ConflictError):
    """A study's enrolment is paused or closed."""


class StepOrderError(ConflictError):
    """A participant tried a step that is not their next one, or redo a finished one."""


class AuthenticationError(TeleopStudyError):
    """Wrong username or password, or an unknown or expired token (HTTP 401)."""


class TooManyAttemptsError(AuthenticationError):
    """Logins for this account from this address are paused after repeated failures (HTTP 429).

    Attributes:
        retry_after_s: Seconds until the next attempt is accepted.
    """

    def __init__(self, message: str, retry_after_s: float) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class PermissionDeniedError(TeleopStudyError):
    """The account's role does not allow the action (HTTP 403)."""
