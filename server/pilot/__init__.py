"""Simulated participants: pilot a protocol, screen a map and load the server before recruiting.

The pilots go through the same use cases as real participants (:mod:`server.services.participation`,
:mod:`server.services.runs`), never through the web layer's modules.
"""
