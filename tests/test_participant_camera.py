"""The participant's default view matches the controls (issue 16, item 2): in every task and on
every robot, stick right moves the gripper to screen-right and stick forward moves it away from the
viewer (up the screen, deeper into it), seen through the viewer's default camera.

The gripper's world displacement under the real control loop and ``cartesian_ms`` is projected
through a pinhole camera at the default pose; nothing is rendered.
"""

from __future__ import annotations

import numpy as np
import pytest

from models.base import make_action_map
from server.control.loop import Command, ControlLoop
from server.live.streaming import behind_base_camera
from server.sim.robots.base import robot_names
from server.sim.scene import Scene
from server.sim.tasks.base import task_names

TICKS = 40


def camera_frame(position: np.ndarray, look_at: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, forward) unit vectors of a camera with world +z up."""
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return right, np.cross(right, forward), forward


def project(point: np.ndarray, position: np.ndarray, frame) -> np.ndarray:
    """(x right, y up) on the image plane at unit depth, and the depth in [m]."""
    right, up, forward = frame
    relative = point - position
    depth = relative @ forward
    return np.array([relative @ right / depth, relative @ up / depth, depth])


def displacement_on_screen(task: str, robot: str, axes: tuple[float, float]) -> np.ndarray:
    scene = Scene(task, robot)
    position, look_at = behind_base_camera(scene.model)
    frame = camera_frame(position, look_at)
    loop = ControlLoop(scene, make_action_map("cartesian_ms", robot), seed=0)
    loop.start_trial()
    before = project(scene.ee_position(), position, frame)
    for _ in range(TICKS):
        loop.tick(Command(axes=axes))
    return project(scene.ee_position(), position, frame) - before


def test_the_default_camera_stands_behind_the_base_looking_along_x():
    position, look_at = behind_base_camera(Scene(task_names()[0], robot_names()[0]).model)
    _, _, forward = camera_frame(position, look_at)
    assert position[0] < 0 and position[2] > 0.5  # behind the base (at the origin) and above it
    heading = forward[:2] / np.linalg.norm(forward[:2])
    assert heading[0] == pytest.approx(1.0) and forward[2] < 0  # along +x, looking down


@pytest.mark.parametrize("robot", robot_names())
@pytest.mark.parametrize("task", task_names())
def test_stick_right_is_screen_right_and_forward_is_away(task, robot):
    right = displacement_on_screen(task, robot, (1.0, 0.0))
    assert right[0] > 0.02, right  # to the right on the screen ...
    assert abs(right[1]) < 0.5 * right[0], right  # ... not mostly up or down
    forward = displacement_on_screen(task, robot, (0.0, 1.0))
    assert forward[2] > 0.01, forward  # away from the viewer
    assert forward[1] > 0.0 and abs(forward[0]) < 0.5 * forward[1], forward  # up the screen
