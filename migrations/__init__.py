"""Alembic migrations of the teleop-study database (run through :mod:`server.storage.migrate`)."""
