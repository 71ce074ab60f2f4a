"""Pilots: a whole protocol with simulated participants (:mod:`server.control.simulated_participant`),
headless or against a running server, and the thesis's studies reproduced with them.

The pilots go through the same use cases as real participants (:mod:`server.services.participation`,
:mod:`server.services.runs`), never through the web layer's modules.
"""
