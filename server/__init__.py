"""teleop-study: a web platform for user studies of teleoperation action maps."""

__version__ = "0.1.0"
