"""Optional visual meshes from a local copy of mujoco_menagerie.

The built-in robots are made of primitives, so nothing is downloaded; they are the default and they
are what the tests use. When the environment variable ``MENAGERIE_ROOT`` names a directory that
holds a checkout of `mujoco_menagerie <https://github.com/google-deepmind/mujoco_menagerie>`_, a
scene may call :func:`use_menagerie_visuals` right after ``RobotDefinition.attach``. It copies the
menagerie model's *visual* mesh geoms onto the matching bodies of the built-in robot and makes the
primitives of those bodies invisible. Nothing else changes: bodies, joints, actuators, inertias and
collision geoms stay those of the built-in model, so kinematics, dynamics and contacts are identical
with or without meshes. Nothing here ever downloads a file.

Body correspondences (the menagerie frames coincide with the built-in ones, both being taken from
the makers' descriptions):

- ``panda`` <- ``franka_emika_panda/panda.xml``: ``link0`` .. ``link7``, ``hand`` and both fingers.
  The menagerie's right finger is turned half a turn about z; the built-in one slides along -y.
- ``gen3_lite`` <- ``kinova_gen3_lite/gen3_lite.xml``: base, the six links and the gripper base. The
  real fingers are revolute linkages while the built-in fingers slide, so the fingers keep their
  primitives.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from server.sim.robots.base import RobotInfo

MENAGERIE_ENV = "MENAGERIE_ROOT"


@dataclass(frozen=True)
class _BodyMap:
    """One menagerie body whose visual geoms go onto one built-in body.

    Attributes:
        source: Body name in the menagerie model.
        target: Body name in the built-in model.
        quat: Orientation (w, x, y, z) of the source body frame in the target body frame.
        pos: Origin of the source body frame in the target body frame [m], shape (3,).
    """

    source: str
    target: str
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class _MenagerieModel:
    path: str  # relative to MENAGERIE_ROOT
    bodies: tuple[_BodyMap, ...]


_MODELS: dict[str, _MenagerieModel] = {
    "panda": _MenagerieModel(
        "franka_emika_panda/panda.xml",
        (
            _BodyMap("link0", "robot_base"),
            *(_BodyMap(f"link{i}", f"link{i}") for i in range(1, 8)),
            _BodyMap("hand", "hand"),
            # The menagerie fingers sit 0.0584 m from the palm, the built-in ones 0.058 m.
            _BodyMap("left_finger", "finger_left", pos=(0.0, 0.0, 0.0004)),
            _BodyMap("right_finger", "finger_right", quat=(0.0, 0.0, 0.0, 1.0), pos=(0.0, 0.0, 0.0004)),
        ),
    ),
    "gen3_lite": _MenagerieModel(
        "kinova_gen3_lite/gen3_lite.xml",
        (
            _BodyMap("base_link", "robot_base"),
            _BodyMap("shoulder_link", "link1"),
            _BodyMap("arm_link", "link2"),
            _BodyMap("forearm_link", "link3"),
            _BodyMap("lower_wrist_link", "link4"),
            _BodyMap("upper_wrist_link", "link5"),
            _BodyMap("end_effector_link", "link6"),
            _BodyMap("gripper_base_link", "hand"),
        ),
    ),
}


def menagerie_root() -> Path | None:
    """The directory named by ``MENAGERIE_ROOT``, or None when it is unset or not a directory."""
    value = os.environ.get(MENAGERIE_ENV, "").strip()
    if not value:
        return None
    root = Path(value).expanduser()
    return root if root.is_dir() else None


def menagerie_path(robot: str, *, root: Path | None = None) -> Path | None:
    """The menagerie MJCF file of a robot, if it is on disk.

    Args:
        robot: Registered robot name.
        root: Menagerie checkout; defaults to ``MENAGERIE_ROOT``.

    Returns:
        The path of the model file, or None when there is no root, no menagerie model for this
        robot, or the file is missing.
    """
    root = root if root is not None else menagerie_root()
    entry = _MODELS.get(robot)
    if root is None or entry is None:
        return None
    path = Path(root) / entry.path
    return path if path.is_file() else None


def use_menagerie_visuals(spec: mujoco.MjSpec, info: RobotInfo, *, root: Path | None = None) -> bool:
    """Dress an attached built-in robot in menagerie meshes, when they are on disk.

    Call it after ``attach`` and before compiling. Copied geoms are visual only (no contacts, zero
    density); the primitives of the dressed bodies stay as invisible collision geoms.

    Args:
        spec: The spec the robot was attached to.
        info: What ``attach`` returned.
        root: Menagerie checkout; defaults to ``MENAGERIE_ROOT``.

    Returns:
        Whether meshes were added (False leaves the spec untouched).
    """
    path = menagerie_path(info.name, root=root)
    if path is None:
        return False
    source = mujoco.MjSpec.from_file(str(path))
    mesh_dir = path.parent / (source.meshdir or "")
    prefix = f"menagerie_{info.name}_"
    copied_meshes: set[str] = set()
    for mapping in _MODELS[info.name].bodies:
        src_body = source.body(mapping.source)
        dst_body = spec.body(mapping.target)
        if src_body is None or dst_body is None:
            continue
        visuals = [g for g in src_body.geoms if _is_visual_mesh(g)]
        if not visuals:
            continue
        for geom in dst_body.geoms:  # the primitives become collision-only
            geom.rgba = [geom.rgba[0], geom.rgba[1], geom.rgba[2], 0.0]
            geom.group = 3
        for geom in visuals:
            mesh_name = prefix + geom.meshname
            if mesh_name not in copied_meshes:
                src_mesh = source.mesh(geom.meshname)
                spec.add_mesh(
                    name=mesh_name,
                    file=str((mesh_dir / src_mesh.file).resolve()),
                    scale=list(src_mesh.scale),
                )
                copied_meshes.add(mesh_name)
            pos, quat = _compose(mapping, np.asarray(geom.pos), np.asarray(geom.quat))
            copy = dst_body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=mesh_name,
                pos=pos,
                quat=quat,
                rgba=_rgba(source, geom),
                group=2,
                density=0.0,
            )
            copy.contype = copy.conaffinity = 0
    return True


def _is_visual_mesh(geom: mujoco.MjsGeom) -> bool:
    return geom.type == mujoco.mjtGeom.mjGEOM_MESH and geom.contype == 0 and geom.conaffinity == 0


def _rgba(source: mujoco.MjSpec, geom: mujoco.MjsGeom) -> list[float]:
    if geom.material:
        material = source.material(geom.material)
        if material is not None:
            return list(material.rgba)
    return list(geom.rgba)


def _compose(mapping: _BodyMap, pos: np.ndarray, quat: np.ndarray) -> tuple[list[float], list[float]]:
    """A geom pose given in the source body frame, expressed in the target body frame."""
    offset_quat = np.asarray(mapping.quat, dtype=float)
    rotated = np.zeros(3)
    mujoco.mju_rotVecQuat(rotated, pos.astype(float), offset_quat)
    out_quat = np.zeros(4)
    mujoco.mju_mulQuat(out_quat, offset_quat, quat.astype(float))
    return (rotated + np.asarray(mapping.pos)).tolist(), out_quat.tolist()
