"""The project's one root exception and its families.

Every error a user can cause derives from :class:`TeleopStudyError`, so the CLI and the web server
can turn any of them into a clear message (and a non-zero exit or a 4xx response) without catching
programming errors by accident. Messages say what was wrong and what would be right.
"""

from __future__ import annotations

from collections.abc import Iterable


def validation_problems(exc) -> str:
    """A pydantic ``ValidationError`` as one line: ``<field path>: <message>`` per problem, joined
    by ``; `` (pydantic's "Value error, " prefix dropped; ``(top level)`` for the whole input)."""
    return "; ".join(
        f"{'.'.join(str(part) for part in error['loc']) or '(top level)'}: {error['msg'].removeprefix('Value error, ')}"
        for error in exc.errors(include_url=False)
    )


class TeleopStudyError(Exception):
    """Root of every error raised on purpose by teleop-study."""


class UnknownNameError(TeleopStudyError, KeyError):
    """A registry lookup named something that is not registered."""

    def __init__(self, kind: str, name: object, known: Iterable[str]) -> None:
        self.kind = kind
        self.name = name
        self.known = sorted(known)
        super().__init__(f"unknown {kind} {name!r}; known {kind}s: {', '.join(self.known) or '(none)'}")

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return self.args[0]


class DuplicateNameError(TeleopStudyError):
    """A second plug-in tried to register under a name already taken."""


class InvalidInputError(TeleopStudyError, ValueError):
    """A teleoperation command (axes, buttons, gripper) failed validation at the boundary."""


class ConfigError(TeleopStudyError, ValueError):
    """A configuration value (map config, loop rate, CLI option) is invalid."""


class DemonstrationError(TeleopStudyError):
    """A demonstration file or directory is missing, malformed or inconsistent."""
