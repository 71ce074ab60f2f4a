"""Open containers and beans shared by the pouring tasks.

* The **cup** is one free body: a thin bottom plate and ``n_walls`` thin box walls standing on a
  regular polygon, so the gripper can pinch it by two opposite walls and beans can pour over the rim.
  Its body frame sits at the centre of its bottom face, z along the cup's axis (mouth at +z).
* **Beans** are small light spheres, each its own body, free in translation (three slide joints,
  no spin; see :func:`add_beans`). Their contacts with each other and with the cup are
  frictionless (one constraint row instead of three), so they pour like a dry granular material
  and a cup of them stays cheap to simulate; against the table and the bowl they have friction.
* A **round container** (the bowl) and a **square bin** are static walls on the world body.

Membership queries (:func:`points_in_cup`, :meth:`RoundContainer.contains`, :meth:`SquareBin.contains`)
take bean centres, shape (n, 3), and return boolean masks, shape (n,).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import mujoco
import numpy as np

from server.sim.builders import geoms_of_bodies, is_grasped, set_free_pose, touching
from server.sim.ik import DifferentialIK
from server.sim.kinematics import RobotKinematics
from server.sim.robots.base import WORLD_CONAFFINITY, WORLD_CONTYPE
from server.sim.servo import JOINT_LIMIT_MARGIN_RAD, ExpertConfig, rotation_angle, waypoint_twist
from server.sim.tasks.base import SceneHandles, Waypoint


@dataclass(frozen=True)
class CupGeometry:
    """Shape of a cup made of primitive walls; all lengths in [m].

    Attributes:
        outer_radius: Inscribed radius of the outer wall faces (half the width across two flats).
        wall_thickness: Thickness of each wall box.
        height: Height of the walls above the bottom face.
        bottom_thickness: Thickness of the bottom plate.
        n_walls: Number of wall boxes around the polygon. Wall k faces the direction at
            ``360° k / n_walls`` from the cup's x axis; a gripper pinches a pair of opposite flats
            when it closes along one of those directions.
        mass: Mass of the empty cup in [kg].
    """

    outer_radius: float = 0.025
    wall_thickness: float = 0.003
    height: float = 0.09
    bottom_thickness: float = 0.004
    n_walls: int = 12
    mass: float = 0.06

    @property
    def inner_radius(self) -> float:
        return self.outer_radius - self.wall_thickness


@dataclass(frozen=True)
class BeanSpec:
    """The beans: ``count`` spheres of ``radius`` [m] and ``mass`` [kg] each."""

    count: int = 20
    radius: float = 0.006
    mass: float = 0.002


def configure_physics(spec: mujoco.MjSpec) -> None:
    """Solver options for a scene with a cup of beans; call it from the task's ``build``.

    * No no-slip iterations: the no-slip pass costs time in proportion to the number of contacts,
      which a heap of beans multiplies, and with the stiff cup contacts (see :func:`add_cup`) it
      even made the Panda drop a hanging cup.
    * Frictional impedance ten times the normal one (``impratio``): MuJoCo's soft friction lets a
      held object creep, here about 0.15 mm/s for a hanging cup, which would add up to centimetres
      over a two-minute trial; at 10 it is about 0.02 mm/s.
    * Sleeping islands: bodies that have come to rest (a full cup on the table, beans in the bowl)
      drop out of the simulation until something touches them, so the scene costs little more
      than the bare robot except while the cup is handled. The robot, being actuated, never sleeps;
      moving a sleeping body by setting its joint positions wakes it.
    """
    spec.option.noslip_iterations = 0
    spec.option.impratio = 10.0
    spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)


def _polygon_walls(
    body: mujoco.MjsBody,
    name: str,
    *,
    radius: float,
    thickness: float,
    height: float,
    z0: float,
    n_walls: int,
    rgba: tuple[float, ...],
    mass: float | None = None,
) -> list[mujoco.MjsGeom]:
    """``n_walls`` boxes whose outer faces are tangent to a circle of ``radius`` [m], from z0 up."""
    # Each wall is as long as the polygon's outer side, so neighbouring walls close the corners.
    half_length = radius * np.tan(np.pi / n_walls)
    geoms = []
    for k in range(n_walls):
        angle = 2 * np.pi * k / n_walls
        centre = (radius - thickness / 2) * np.array([np.cos(angle), np.sin(angle)])
        quat = np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])
        geom = body.add_geom(
            name=f"{name}_wall{k}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[centre[0], centre[1], z0 + height / 2],
            quat=quat.tolist(),
            size=[thickness / 2, half_length, height / 2],
            rgba=list(rgba),
        )
        if mass is not None:
            geom.mass = mass
        geom.contype, geom.conaffinity = WORLD_CONTYPE, WORLD_CONAFFINITY
        geoms.append(geom)
    return geoms


_WALL_LIFT = 0.001  # [m] gap between the table and the walls of a standing cup
_BEAN_FRICTION = 0.5  # against the table and the bowl (frictionless against beans and the cup)
#: Solver parameters of every contact a cup takes part in: a 4 ms time constant (twice the time
#: step) and a high impedance (see :func:`_stiff_contact`).
_STIFF_SOLREF = (0.004, 1.0)
_STIFF_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)


def add_cup(
    spec: mujoco.MjSpec,
    name: str,
    *,
    geometry: CupGeometry,
    grip_geoms: Iterable[str] = (),
    rgba: tuple[float, ...] = (0.85, 0.85, 0.95, 0.55),
) -> mujoco.MjsBody:
    """A free cup body ``name`` with geoms ``name_bottom`` and ``name_wall<k>``.

    ``grip_geoms`` are the gripper's finger pads (already in ``spec``): each pad and each cup geom
    get an explicit contact pair with the pad's friction and the cup's stiff solver parameters (see
    :func:`_stiff_contact`).
    """
    g = geometry
    body = spec.worldbody.add_body(name=name)
    body.add_freejoint(name=f"{name}_free")
    n_geoms = g.n_walls + 1
    # A square plate whose corners hide inside the walls; the 4 mm slots it leaves along the flats are
    # far narrower than a bean. Only the plate touches the table (the walls start just above its
    # lower face), which keeps a standing cup to a few contacts.
    bottom_half = 0.99 * g.outer_radius / np.sqrt(2)
    bottom = body.add_geom(
        name=f"{name}_bottom",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[0, 0, g.bottom_thickness / 2],
        size=[bottom_half, bottom_half, g.bottom_thickness / 2],
        rgba=list(rgba),
        mass=g.mass / n_geoms,
    )
    bottom.contype, bottom.conaffinity = WORLD_CONTYPE, WORLD_CONAFFINITY
    walls = _polygon_walls(
        body,
        name,
        radius=g.outer_radius,
        thickness=g.wall_thickness,
        height=g.height - _WALL_LIFT,
        z0=_WALL_LIFT,
        n_walls=g.n_walls,
        rgba=rgba,
        mass=g.mass / n_geoms,
    )
    for geom in (bottom, *walls):
        _stiff_contact(geom)
    for pad_name in grip_geoms:
        pad = spec.geom(pad_name)
        if pad is None:
            raise ValueError(f"add_cup: no geom {pad_name!r} to grip the cup with")
        for geom in (bottom, *walls):
            _stiff_pair(spec, geom, pad)
    return body



def _stiff_contact(geom: mujoco.MjsGeom) -> None:
    """Stiffen ``geom``'s contacts (a cup's); the cup's partners are made to agree with it.

    MuJoCo's soft contacts yield in proportion to the force over the effective mass, so a light cup
    squeezed by a 40 N gripper would let the finger pads sink through its 3 mm walls (onto the beans
    inside) with the default time constant. A 4 ms time constant (twice the time step) and a high
    impedance keep the penetration around a millimetre.

    Two geoms of equal priority in contact average their solver parameters (MuJoCo 4.1 has no
    per-geom mixing weight), and a higher ``priority`` would hand over the cup's condim and friction
    too: frictionless pads would drop the cup. So the cup's parameters reach its contacts in two
    ways instead: the finger pads touch it through explicit contact pairs (:func:`_stiff_pair`),
    and the beans carry the same parameters (:func:`add_beans`), so their average is the cup's.
    Against the table, the box and the bins (a cup's own weight, no squeeze) the average of the
    two geoms' parameters applies.
    """
    geom.solref = list(_STIFF_SOLREF)
    geom.solimp = list(_STIFF_SOLIMP)
    geom.friction = [0.5, 0.005, 0.0001]
    # Frictionless for the beans; the finger pads (condim 4) and the table (3) raise the dimension
    # of their own contacts with the cup.
    geom.condim = 1


def _stiff_pair(spec: mujoco.MjSpec, cup_geom: mujoco.MjsGeom, pad: mujoco.MjsGeom) -> None:
    """An explicit contact pair of a cup geom and a finger pad: the larger condim, friction, margin
    and gap of the two (as MuJoCo's dynamic pairs take them), with the cup's solver parameters."""
    pair = spec.add_pair(geomname1=cup_geom.name, geomname2=pad.name)
    pair.condim = max(cup_geom.condim, pad.condim)
    slide, spin, roll = np.maximum(cup_geom.friction, pad.friction)
    pair.friction = [slide, slide, spin, roll, roll]
    pair.solref = list(_STIFF_SOLREF)
    pair.solimp = list(_STIFF_SOLIMP)
    pair.margin = max(cup_geom.margin, pad.margin)
    pair.gap = max(cup_geom.gap, pad.gap)


def add_beans(
    spec: mujoco.MjSpec,
    prefix: str,
    beans: BeanSpec,
    *,
    rgba: tuple[float, ...] = (0.45, 0.25, 0.1, 1.0),
) -> list[str]:
    """``beans.count`` sphere bodies ``<prefix>0 ..`` that move freely in translation; returns
    their body names.

    Each bean has three slide joints (world x, y, z) and no rotational freedom: a uniform sphere's
    spin is invisible, and dropping it halves each bean's degrees of freedom, which is what keeps
    the contact solver of a cup full of touching beans within the control loop's budget. A bean
    therefore slides instead of rolling, which is closer to a real bean than a rolling ball. Each
    joint's ``ref`` is the bean's parking coordinate, so joint positions are world coordinates.
    """
    names = []
    for k in range(beans.count):
        name = f"{prefix}{k}"
        # Parked apart, off the table, until a reset places them.
        park = (2.0 + 0.05 * k, 2.0, -0.5)
        body = spec.worldbody.add_body(name=name, pos=list(park))
        for axis, ref, label in zip(np.eye(3), park, "xyz"):
            body.add_joint(
                name=f"{name}_{label}",
                type=mujoco.mjtJoint.mjJNT_SLIDE,
                axis=axis.tolist(),
                ref=ref,
            )
        geom = body.add_geom(
            name=f"{name}_geom",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[beans.radius, 0, 0],
            rgba=list(rgba),
            mass=beans.mass,
            friction=[_BEAN_FRICTION, 0.005, 0.0001],
            # The cup's solver parameters, so that a bean-cup contact (which averages the two) is
            # as stiff as the cup's (see _stiff_contact).
            solref=list(_STIFF_SOLREF),
            solimp=list(_STIFF_SOLIMP),
        )
        geom.contype, geom.conaffinity = WORLD_CONTYPE, WORLD_CONAFFINITY
        # Frictionless against each other and the cup (see the module docstring); a contact's
        # dimension is the larger of its two geoms', so beans still grip the table and the bowl.
        geom.condim = 1
        names.append(name)
    return names


@dataclass(frozen=True)
class RoundContainer:
    """A static open round container (a bowl) standing on the table; lengths in [m].

    Attributes:
        centre: (x, y) of its axis.
        outer_radius: Inscribed radius of its outer wall faces.
        wall_height: Height of its rim above the table (z = 0).
        wall_thickness: Thickness of the walls.
        n_walls: Number of wall boxes.
    """

    centre: tuple[float, float]
    outer_radius: float = 0.075
    wall_height: float = 0.035
    wall_thickness: float = 0.006
    n_walls: int = 12

    @property
    def inner_radius(self) -> float:
        return self.outer_radius - self.wall_thickness

    def build(self, spec: mujoco.MjSpec, name: str, rgba: tuple[float, ...]) -> list[mujoco.MjsGeom]:
        """Walls ``name_wall<k>`` on the world body (the table is the container's floor)."""
        body = spec.worldbody.add_body(name=name, pos=[self.centre[0], self.centre[1], 0.0])
        return _polygon_walls(
            body,
            name,
            radius=self.outer_radius,
            thickness=self.wall_thickness,
            height=self.wall_height,
            z0=0.0,
            n_walls=self.n_walls,
            rgba=rgba,
        )

    def contains(self, points: np.ndarray, *, margin_z: float = 0.01) -> np.ndarray:
        """Points inside the container's volume (up to ``margin_z`` above the rim), shape (n,)."""
        radial = np.hypot(points[:, 0] - self.centre[0], points[:, 1] - self.centre[1])
        return (
            (radial < self.inner_radius)
            & (points[:, 2] > -0.005)
            & (points[:, 2] < self.wall_height + margin_z)
        )


@dataclass(frozen=True)
class SquareBin:
    """A static open box of four walls standing on the table (its floor); lengths in [m].

    Attributes:
        centre: (x, y) of the bin.
        inner_half: Half the inner width along x and y.
        wall_height: Height of the rim above the table (z = 0).
        wall_thickness: Thickness of the walls.
    """

    centre: tuple[float, float]
    inner_half: float = 0.07
    wall_height: float = 0.07
    wall_thickness: float = 0.008

    def build(self, spec: mujoco.MjSpec, name: str, rgba: tuple[float, ...]) -> list[mujoco.MjsGeom]:
        """Walls ``name_wall0..3`` on a static body ``name``."""
        body = spec.worldbody.add_body(name=name, pos=[self.centre[0], self.centre[1], 0.0])
        t, h, a = self.wall_thickness, self.wall_height, self.inner_half
        geoms = []
        for k, (dx, dy) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1))):
            offset = a + t / 2
            size = [t / 2, a + t, h / 2] if dx else [a + t, t / 2, h / 2]
            geom = body.add_geom(
                name=f"{name}_wall{k}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[dx * offset, dy * offset, h / 2],
                size=size,
                rgba=list(rgba),
            )
            geom.contype, geom.conaffinity = WORLD_CONTYPE, WORLD_CONAFFINITY
            geoms.append(geom)
        return geoms

    def contains(self, points: np.ndarray, *, margin_z: float = 0.01) -> np.ndarray:
        """Points inside the bin's volume (up to ``margin_z`` above the rim), shape (n,)."""
        inside_xy = (np.abs(points[:, 0] - self.centre[0]) < self.inner_half) & (
            np.abs(points[:, 1] - self.centre[1]) < self.inner_half
        )
        return inside_xy & (points[:, 2] > -0.005) & (points[:, 2] < self.wall_height + margin_z)


def points_in_cup(
    points: np.ndarray, cup_pos: np.ndarray, cup_mat: np.ndarray, geometry: CupGeometry
) -> np.ndarray:
    """Which points lie inside the cup's cavity, shape (n,).

    Args:
        points: World positions in [m], shape (n, 3).
        cup_pos: Cup body origin (centre of its bottom face) in [m], shape (3,).
        cup_mat: Cup body rotation matrix, shape (3, 3).
        geometry: The cup's shape.
    """
    local = (points - cup_pos) @ cup_mat  # (n, 3): rows are R^T (p - c)
    radial = np.hypot(local[:, 0], local[:, 1])
    return (radial < geometry.inner_radius) & (local[:, 2] > 0.0) & (local[:, 2] < geometry.height)


def bean_start_positions(
    cup_pos: np.ndarray, geometry: CupGeometry, beans: BeanSpec, rng: np.random.Generator
) -> np.ndarray:
    """Non-overlapping bean centres, close-packed in layers inside an upright cup, shape (count, 3).

    Layers of a hexagonal lattice trimmed to the cavity are stacked in the A-B-C order of a close
    packing, each bean 0.5 mm clear of its neighbours and the walls and moved by a seeded jitter of
    up to 0.25 mm, so the heap only has to drop into place (a fraction of a millimetre) on settling.
    """
    r = beans.radius
    spacing = 2 * r + 0.0005  # [m] centre to centre
    jitter = 0.00025  # [m]
    usable = geometry.inner_radius - r - 0.0005  # [m] largest distance of a centre from the axis
    layer_height = spacing * np.sqrt(2.0 / 3.0)
    shift = np.array([spacing / 2, spacing / (2 * np.sqrt(3.0))])  # from an A site to a B site
    span = int(np.ceil(usable / spacing)) + 2
    i, j = np.meshgrid(np.arange(-span, span + 1), np.arange(-span, span + 1))
    i, j = i.ravel(), j.ravel()
    lattice = np.column_stack([(i + j / 2) * spacing, j * spacing * np.sqrt(3) / 2])  # (sites, 2)
    positions: list[np.ndarray] = []
    level = 0
    while len(positions) < beans.count:
        sites = lattice + (level % 3) * shift
        sites = sites[np.hypot(sites[:, 0], sites[:, 1]) <= usable]
        if len(sites) == 0:
            raise ValueError(
                f"beans of radius {r} m do not fit in a cup of inner radius {geometry.inner_radius} m"
            )
        sites = sites[np.argsort(np.hypot(sites[:, 0], sites[:, 1]), kind="stable")]
        z = geometry.bottom_thickness + r + 0.0005 + level * layer_height
        positions += [np.array([x, y, z]) for x, y in sites[: beans.count - len(positions)]]
        level += 1
    result = np.array(positions)
    if result[:, 2].max() + r > geometry.height:
        raise ValueError(f"{beans.count} beans do not fit in the cup")
    result[:, :2] += rng.uniform(-jitter, jitter, size=(beans.count, 2))
    return result + np.asarray(cup_pos)


class BeanTracker:
    """Reads and sets the bean positions of a compiled scene.

    Args:
        model: The compiled model.
        names: Bean body names, as returned by :func:`add_beans`.
    """

    def __init__(self, model: mujoco.MjModel, names: list[str]) -> None:
        self.body_ids = np.array([model.body(n).id for n in names])
        joints = [model.body(n).jntadr[0] for n in names]
        # Each bean's three slide joints are consecutive, and their positions are world coordinates.
        self._qpos = np.array([model.jnt_qposadr[j] for j in joints])[:, None] + np.arange(3)  # (n, 3)
        self._dof = np.array([model.jnt_dofadr[j] for j in joints])[:, None] + np.arange(3)  # (n, 3)
        self.count = len(names)

    def positions(self, data: mujoco.MjData) -> np.ndarray:
        """Bean centres in [m], shape (count, 3), read from qpos (valid without a forward pass)."""
        return data.qpos[self._qpos].copy()

    def set_positions(self, data: mujoco.MjData, positions: np.ndarray) -> None:
        """Teleport the beans to ``positions`` (count, 3) [m] at rest."""
        data.qpos[self._qpos] = np.asarray(positions, dtype=float).reshape(self.count, 3)
        data.qvel[self._dof] = 0.0

    def speeds(self, data: mujoco.MjData) -> np.ndarray:
        """Bean speeds in [m/s], shape (count,)."""
        return np.linalg.norm(data.qvel[self._dof], axis=1)


class CupWithBeans:
    """Run-time view of a cup and its beans in a compiled scene.

    Args:
        handles: The scene's handles.
        cup: Cup body name (built by :func:`add_cup`).
        bean_names: Bean body names (built by :func:`add_beans`).
        geometry: The cup's shape.
        beans: The beans' shape.
    """

    def __init__(
        self,
        handles: SceneHandles,
        *,
        cup: str,
        bean_names: list[str],
        geometry: CupGeometry,
        beans: BeanSpec,
    ) -> None:
        m = handles.model
        self.h = handles
        self.geometry = geometry
        self.bean_spec = beans
        self.cup_name = cup
        self.cup_id = m.body(cup).id
        self.cup_qadr = int(m.jnt_qposadr[m.body(cup).jntadr[0]])
        self.cup_geoms = geoms_of_bodies(m, [self.cup_id])
        self.beans = BeanTracker(m, bean_names)

    @property
    def count(self) -> int:
        return self.beans.count

    @property
    def body_ids(self) -> list[int]:
        """The cup's and every bean's body id."""
        return [self.cup_id, *self.beans.body_ids.tolist()]

    def cup_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Cup origin (centre of its bottom face) in [m], shape (3,), and rotation, shape (3, 3).

        Read from qpos, so it is exact right after a step or a teleport without a forward pass.
        """
        pos = data.qpos[self.cup_qadr : self.cup_qadr + 3].copy()
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, data.qpos[self.cup_qadr + 3 : self.cup_qadr + 7])
        return pos, mat.reshape(3, 3)

    def beans_in_cup(self, data: mujoco.MjData) -> np.ndarray:
        """Mask of the beans inside the cup's cavity, shape (count,)."""
        pos, mat = self.cup_pose(data)
        return points_in_cup(self.beans.positions(data), pos, mat, self.geometry)

    def upright_cos(self, data: mujoco.MjData) -> float:
        """Cosine of the angle between the cup's axis and world z (1 upright, < 0 upside down)."""
        return float(self.cup_pose(data)[1][2, 2])

    def grasped(self) -> bool:
        """Both finger pads touch the cup (uses the contacts of the last step)."""
        return is_grasped(self.h, self.cup_geoms)

    def touched_by_fingers(self) -> bool:
        """Either finger pad touches the cup (it has not been let go)."""
        return touching(self.h.data, self.h.finger_geom_ids, self.cup_geoms)

    def fill(self, data: mujoco.MjData, cup_pos: Iterable[float], rng: np.random.Generator) -> None:
        """Stand the cup upright at ``cup_pos`` [m] and put every bean inside it (seeded jitter)."""
        cup_pos = np.asarray(list(cup_pos), dtype=float)
        set_free_pose(self.h.model, data, self.cup_name, cup_pos)
        self.beans.set_positions(data, bean_start_positions(cup_pos, self.geometry, self.bean_spec, rng))


_FINGER_JOINTS = ("finger_left_joint", "finger_right_joint")


def settle(
    handles: SceneHandles, data: mujoco.MjData, *, max_seconds: float, bodies: Iterable[int]
) -> None:
    """Step the physics until ``bodies`` are at rest (asleep), at most ``max_seconds``, then put the
    robot back.

    With sleeping enabled (:func:`configure_physics`) a heap of beans poured into a cup stops the
    moment it is at rest, usually within 0.3-0.6 s. The arm and finger joints are restored to their
    state before settling and the clock to zero, so the episode starts exactly where the scene reset
    put the robot, with the objects at rest. Deterministic: the same state in gives the same state
    out.
    """
    m = handles.model
    n_steps = int(round(max_seconds / m.opt.timestep))
    trees = np.unique(m.body_treeid[list(bodies)])
    robot_qadr = np.concatenate(
        [handles.arm_qpos_adr, [m.joint(j).qposadr[0] for j in _FINGER_JOINTS]]
    ).astype(int)
    robot_dadr = np.concatenate(
        [handles.arm_dof_adr, [m.joint(j).dofadr[0] for j in _FINGER_JOINTS]]
    ).astype(int)
    robot_q = data.qpos[robot_qadr].copy()
    data.qvel[:] = 0.0
    data.qacc_warmstart[:] = 0.0
    for _ in range(n_steps):
        mujoco.mj_step(m, data)
        if (data.tree_asleep[trees] >= 0).all():  # a negative value counts down to sleep
            break
    data.qpos[robot_qadr] = robot_q
    data.qvel[robot_dadr] = 0.0
    data.qacc_warmstart[:] = 0.0
    data.time = 0.0
    mujoco.mj_forward(m, data)


# --------------------------------------------------------------------------------------------------
# Scripted-expert helpers: a horizontal side grasp of a cup and a pour by rolling the wrist.

#: Tool centre above the cup's bottom face in a side grasp, in [m].
GRASP_HEIGHT = 0.065
#: Tool centre beyond the cup's axis along the approach in a side grasp, in [m].
GRASP_DEPTH = 0.004
#: Start of the straight approach, behind the cup's axis, in [m].
APPROACH_BACKOFF = 0.10
#: Angular speed the expert allows, in [rad/s] (its default ``max_angular_speed``).
_EXPERT_TURN_RATE = ExpertConfig.max_angular_speed
#: Largest orientation change handed to the expert in one waypoint, in [rad].
_MAX_TURN_STEP = np.radians(60.0)


def axis_angle_matrix(axis: Iterable[float], angle: float) -> np.ndarray:
    """Rotation by ``angle`` [rad] about ``axis`` (3,), shape (3, 3) (Rodrigues' formula)."""
    axis = np.asarray(list(axis), dtype=float)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def side_grasp_rotation(heading: float) -> np.ndarray:
    """Tool rotation, shape (3, 3), for a horizontal side grasp along ``heading`` [rad].

    The tool z axis (out of the gripper) is horizontal at ``heading`` from world +x, its x axis
    points down and its y axis (the fingers' closing direction) is horizontal, so the fingers pinch
    two opposite walls of a standing cup and its rim stays free above them. Rolling this tool about
    its own z axis (the last joint of both built-in arms) tips the cup.
    """
    c, s = np.cos(heading), np.sin(heading)
    return np.column_stack([[0.0, 0.0, -1.0], [-s, c, 0.0], [c, s, 0.0]])


def geodesic_steps(start: np.ndarray, end: np.ndarray, max_step: float) -> list[np.ndarray]:
    """Rotations (3, 3) from ``start`` (exclusive) to ``end`` (inclusive), each within ``max_step`` [rad].

    The expert's orientation error is a small-angle cross product that vanishes at a half turn and
    weakens beyond a quarter turn, so large turns are handed to it in steps.
    """
    relative = end @ start.T
    angle = rotation_angle(start, end)
    if angle < 1e-6:
        return []
    axis = np.array(
        [relative[2, 1] - relative[1, 2], relative[0, 2] - relative[2, 0], relative[1, 0] - relative[0, 1]]
    )
    if np.linalg.norm(axis) < 1e-6:  # a half turn: the axis is the eigenvector of eigenvalue 1
        eigvals, eigvecs = np.linalg.eigh(relative + relative.T)
        axis = eigvecs[:, np.argmax(eigvals)]
    n = int(np.ceil(angle / max_step))
    return [axis_angle_matrix(axis, angle * k / n) @ start for k in range(1, n + 1)]


def _turn_hold(angle: float) -> float:
    """Hold [s] that lets the expert finish turning by ``angle`` [rad] at a reached position."""
    return abs(angle) / _EXPERT_TURN_RATE + 0.25


def grasp_cup_plan(
    cup_pos: np.ndarray,
    *,
    heading: float,
    current_position: np.ndarray,
    current_rotation: np.ndarray,
    lift_to: float,
) -> list[Waypoint]:
    """Turn the tool to a side grasp on the way from ``current_position`` to above the approach,
    approach the cup standing at ``cup_pos`` (its bottom centre, [m]) along ``heading`` [rad], close
    the fingers on it and lift it to tool height ``lift_to``."""
    rot = side_grasp_rotation(heading)
    u = np.array([np.cos(heading), np.sin(heading), 0.0])
    z = cup_pos[2] + GRASP_HEIGHT
    behind = np.array([cup_pos[0], cup_pos[1], z]) - APPROACH_BACKOFF * u
    at = np.array([cup_pos[0], cup_pos[1], z]) + GRASP_DEPTH * u
    above = behind + np.array([0.0, 0.0, 0.10])
    start = np.asarray(current_position, dtype=float)
    steps = geodesic_steps(current_rotation, rot, _MAX_TURN_STEP)
    turn = rotation_angle(current_rotation, rot) / max(len(steps), 1)
    # Turn on the way, so that the arm never has to reach far with the tool still pointing down.
    plan = [
        Waypoint(
            start + (above - start) * (k / len(steps)),
            step,
            tolerance_m=0.02,
            hold_s=_turn_hold(turn),
            max_speed=0.3,
        )
        for k, step in enumerate(steps, start=1)
    ]
    plan += [
        Waypoint(behind, rot, tolerance_m=0.005, hold_s=0.2, max_speed=0.2),
        Waypoint(at, rot, tolerance_m=0.004, max_speed=0.1),
        Waypoint(at, rot, gripper=1.0, hold_s=0.6, tolerance_m=0.01, max_speed=0.05),
        Waypoint(np.array([at[0], at[1], lift_to]), rot, gripper=1.0, tolerance_m=0.015, max_speed=0.2),
    ]
    return plan


def pour_plan(
    target: np.ndarray,
    *,
    heading: float,
    angle: float,
    geometry: CupGeometry,
    carry_height: float,
    lead: float = 0.0,
    hold_s: float = 1.5,
    steps: int = 3,
) -> list[Waypoint]:
    """Pour a side-grasped cup by rolling it ``angle`` [rad] about the tool axis.

    The cup is carried so that, once rolled, its rim's centre is ``lead`` [m] short of ``target``
    (3,) [m] along the direction the beans pour: they slide out of the tilted cup with some speed
    and land beyond the rim. It is rolled in ``steps``, held ``hold_s`` [s] while the beans run
    out, and rolled back upright.
    """
    rot = side_grasp_rotation(heading)
    u = np.array([np.cos(heading), np.sin(heading), 0.0])
    cup_axis = axis_angle_matrix(u, angle) @ np.array([0.0, 0.0, 1.0])
    spout = np.array([cup_axis[0], cup_axis[1], 0.0])
    spout /= max(np.linalg.norm(spout), 1e-9)
    rim = np.asarray(target, dtype=float) - lead * spout
    tcp = rim - (geometry.height - GRASP_HEIGHT) * cup_axis
    high = np.array([tcp[0], tcp[1], carry_height])
    plan = [
        Waypoint(high, rot, gripper=1.0, tolerance_m=0.015, max_speed=0.25),
        Waypoint(tcp, rot, gripper=1.0, tolerance_m=0.008, max_speed=0.15),
    ]
    turn = _turn_hold(angle / steps)
    for k in range(1, steps + 1):
        tilt = axis_angle_matrix(u, angle * k / steps) @ rot
        hold = turn + (hold_s if k == steps else 0.0)
        plan.append(Waypoint(tcp, tilt, gripper=1.0, hold_s=hold, tolerance_m=0.02))
    for k in range(steps - 1, -1, -1):
        tilt = axis_angle_matrix(u, angle * k / steps) @ rot
        plan.append(Waypoint(tcp, tilt, gripper=1.0, hold_s=turn, tolerance_m=0.02))
    return plan


def grasp_and_pour_plan(
    cup_pos: np.ndarray,
    here: np.ndarray,
    current: np.ndarray,
    *,
    heading: float,
    angle: float,
    geometry: CupGeometry,
    pour_target: np.ndarray,
    carry_height: float,
    lead: float,
) -> list[Waypoint]:
    """:func:`grasp_cup_plan` from the tool's pose (``here`` (3,) [m], ``current`` (3, 3)), lifting to
    ``carry_height``, then :func:`pour_plan` towards ``pour_target`` (the tilted rim's centre, [m])."""
    return grasp_cup_plan(
        cup_pos, heading=heading, current_position=here, current_rotation=current, lift_to=carry_height
    ) + pour_plan(pour_target, heading=heading, angle=angle, geometry=geometry, carry_height=carry_height, lead=lead)


def tool_pose(handles: SceneHandles, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    """A copy of the tool centre point (3,) [m] and of its orientation (3, 3) in ``data``."""
    return data.site_xpos[handles.ee_site_id].copy(), data.site_xmat[handles.ee_site_id].reshape(3, 3).copy()


def pour_start(
    cup: CupWithBeans, handles: SceneHandles, data: mujoco.MjData, rng: np.random.Generator, pour_angle: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Where a pouring expert starts: the cup's position (3,) [m], the tool's position (3,) [m] and
    orientation (3, 3), and ``pour_angle`` [rad] varied by up to ±0.05 rad with ``rng``."""
    cup_pos, _ = cup.cup_pose(data)
    here, current = tool_pose(handles, data)
    return cup_pos, here, current, pour_angle + rng.uniform(-0.05, 0.05)


def place_cup_plan(place_pos: np.ndarray, *, heading: float, carry_height: float) -> list[Waypoint]:
    """Carry a side-grasped upright cup over ``place_pos`` (where its bottom centre goes, [m]), set
    it down, open the fingers, back out along the approach and rise."""
    rot = side_grasp_rotation(heading)
    u = np.array([np.cos(heading), np.sin(heading), 0.0])
    z = place_pos[2] + GRASP_HEIGHT + 0.004  # let the cup drop the last few millimetres
    at = np.array([place_pos[0], place_pos[1], z]) + GRASP_DEPTH * u
    behind = at - (APPROACH_BACKOFF + GRASP_DEPTH) * u
    return [
        Waypoint(np.array([at[0], at[1], carry_height]), rot, gripper=1.0, tolerance_m=0.01, max_speed=0.25),
        Waypoint(at, rot, gripper=1.0, tolerance_m=0.005, max_speed=0.1),
        Waypoint(at, rot, gripper=0.0, hold_s=0.5, tolerance_m=0.01, max_speed=0.05),
        Waypoint(behind, rot, gripper=0.0, tolerance_m=0.01, max_speed=0.15),
        Waypoint(
            np.array([behind[0], behind[1], carry_height]), rot, gripper=0.0, tolerance_m=0.02, max_speed=0.25
        ),
    ]


# --------------------------------------------------------------------------------------------------
# Choosing a grasp heading that the robot at hand can follow.

#: Side-grasp headings tried in order, in [rad]. Each closes the fingers (at heading + 90°) onto a
#: pair of flats of the 12-wall cup.
CANDIDATE_HEADINGS = tuple(np.radians(d) for d in (-60.0, -30.0, -90.0, 0.0, 30.0))


def rehearse(
    handles: SceneHandles,
    plan: list[Waypoint],
    *,
    avoid_geoms: frozenset[int],
    tick_s: float = 0.02,
    timeout_s: float = 6.0,
    max_turn_error: float = np.radians(5.0),
) -> bool:
    """Whether the scripted expert, following ``plan`` kinematically from the robot's home pose,
    reaches every waypoint without a robot geom other than the finger pads touching ``avoid_geoms``.

    The rehearsal follows the expert's servo law (:func:`server.sim.servo.waypoint_twist`: the same
    gains and speed caps, through the same differential IK, within the loop's joint-limit margin)
    without physics, so it says which of several plans a robot can carry out before any is run. A
    waypoint fails if its position is not reached within ``timeout_s`` [s] or the orientation is
    more than ``max_turn_error`` [rad] off after its hold.
    """
    config = ExpertConfig()
    robot = handles.robot
    ik = DifferentialIK(robot.name)
    lo, hi = robot.q_lower + JOINT_LIMIT_MARGIN_RAD, robot.q_upper - JOINT_LIMIT_MARGIN_RAD
    m = handles.model
    scratch = mujoco.MjData(m)
    robot_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in handles.arm_body_ids]
    robot_geoms = frozenset(g for g in robot_geoms if g not in handles.finger_geom_ids)

    def collides(q: np.ndarray) -> bool:
        scratch.qpos[handles.arm_qpos_adr] = q
        mujoco.mj_kinematics(m, scratch)
        mujoco.mj_collision(m, scratch)
        for g1, g2 in scratch.contact.geom[: scratch.ncon]:
            if (g1 in robot_geoms and g2 in avoid_geoms) or (g2 in robot_geoms and g1 in avoid_geoms):
                return True
        return False

    q = robot.q_home.copy()
    position, rotation = ik.ee_pose(q)
    for waypoint in plan:
        target_rot = rotation if waypoint.rotation is None else np.asarray(waypoint.rotation)
        hold_ticks = int(round(waypoint.hold_s / tick_s))
        held = 0
        for tick in range(int(timeout_s / tick_s) + hold_ticks):
            position, rotation = ik.ee_pose(q)
            twist = waypoint_twist(
                position, rotation, waypoint.position, target_rot, max_speed=waypoint.max_speed, config=config
            )
            velocity = ik.solve(q, twist)
            velocity = np.clip(velocity, -robot.velocity_limit, robot.velocity_limit)
            q = np.clip(q + tick_s * velocity, lo, hi)
            if tick % 5 == 0 and collides(q):
                return False
            if np.linalg.norm(waypoint.position - position) <= waypoint.tolerance_m:
                held += 1
                if held > hold_ticks:
                    break
        else:
            return False
        if rotation_angle(rotation, target_rot) > max_turn_error:
            return False
    return True


def choose_heading(
    handles: SceneHandles,
    make_plan: Callable[[float, np.ndarray, np.ndarray], list[Waypoint]],
    *,
    avoid_geoms: frozenset[int],
    candidates: tuple[float, ...] = CANDIDATE_HEADINGS,
) -> float:
    """The first of ``candidates`` [rad] whose plan the robot can follow (see :func:`rehearse`).

    Args:
        handles: The scene's handles.
        make_plan: ``make_plan(heading, start_position (3,), start_rotation (3, 3))`` returns the
            expert's waypoints for a grasp along ``heading`` from the robot's home pose.
        avoid_geoms: Geoms the robot must not touch (the table and the task's fixtures).
        candidates: Headings to try, in order; the first is returned if none can be followed.
    """
    home_position, home_rotation = RobotKinematics(handles.robot.name).ee_pose(handles.robot.q_home)
    for heading in candidates:
        if rehearse(handles, make_plan(heading, home_position, home_rotation), avoid_geoms=avoid_geoms):
            return heading
    return candidates[0]


def robot_heading(
    cache: dict[str, float],
    handles: SceneHandles,
    make_plan: Callable[[float, np.ndarray, np.ndarray], list[Waypoint]],
    *,
    avoid_geoms: frozenset[int],
) -> float:
    """:func:`choose_heading` once per robot name, kept in ``cache``: a task's layout is fixed, so
    the choice depends on the robot alone and is rehearsed once per process."""
    robot = handles.robot.name
    if robot not in cache:
        cache[robot] = choose_heading(handles, make_plan, avoid_geoms=avoid_geoms)
    return cache[robot]
