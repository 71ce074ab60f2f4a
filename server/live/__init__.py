"""Live teleoperation: per-participant sessions, scene streaming and the input channel."""
