"""The HTTP API: app factory, dependencies, schemas and routes."""

from server.api.app import create_app

__all__ = ["create_app"]
