"""Simulation: robots, tasks and scenes, all built in code with ``mujoco.MjSpec``.

The lowest floor: it imports no other layer (only the base files ``server/kernel/errors.py`` and
``server/kernel/registry.py``). Beside the scenes it holds what both the tasks and the layers above need
to move an arm: ``kinematics.py`` (pose and Jacobian), ``ik.py`` (differential IK) and ``servo.py``
(the scripted expert's servo law, with which the tasks rehearse their plans). A new task is a
module in ``tasks/`` registered with ``@register_task``.
"""
