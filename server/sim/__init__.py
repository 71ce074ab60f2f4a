"""Simulation: robots, tasks and scenes, all built in code with ``mujoco.MjSpec``."""
