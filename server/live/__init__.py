"""Live teleoperation: per-participant sessions, scene streaming and the input channel.

Sessions tick on :class:`server.control.pacing.TickScheduler`; ``measure.py`` has the percentile and
load helpers that the realtime pilot and the benchmarks (:mod:`server.bench`) share.
"""
