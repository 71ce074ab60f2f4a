"""The HTTP API: the app factory (:func:`server.api.app.create_app`, which also mounts the pages of
:mod:`server.web`), dependencies (``deps``: settings, database sessions and the login cookie that the
dashboard shares), schemas and routes.

The package imports nothing itself, so the web pages can use ``server.api.deps`` without pulling in
the app factory that mounts them.
"""
