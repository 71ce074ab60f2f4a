"""Liveness and database check."""

from __future__ import annotations

from fastapi import APIRouter, Request

from server.api.schemas import Health
from server.storage.migrate import current_revision

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health", response_model=Health)
def health(request: Request) -> Health:
    engine = request.app.state.engine
    return Health(status="ok", database=engine.url.get_backend_name(), revision=current_revision(engine))
