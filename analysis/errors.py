"""Errors raised by the analysis package."""

from __future__ import annotations

from server.kernel.errors import TeleopStudyError


class AnalysisError(TeleopStudyError, ValueError):
    """An export directory, a survey item or an analysis option is malformed.

    The message names what was wrong and what the analysis expects instead.
    """
