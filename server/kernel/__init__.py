"""The kernel every layer stands on: the error root and the registry pattern.

``errors``: :class:`~server.kernel.errors.TeleopStudyError` (every error raised on purpose; the CLI
prints it as one ``error:`` line), the name-lookup errors and the pydantic-error formatter.
``registry``: :class:`~server.kernel.registry.Registry`, the name -> plug-in catalogue of robots,
tasks, action maps, survey instruments and statistical tests. Nothing here imports anything else of the project.
"""
