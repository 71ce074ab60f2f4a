"""Contract tests over every registered robot: model, published kinematics, servos and grasping."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from server.sim.builders import add_free_box
from server.sim.kinematics import RobotKinematics, new_spec
from server.sim.robots import RobotInfo, get_robot, robot_names
from server.sim.robots.base import WORLD_CONAFFINITY, WORLD_CONTYPE
from server.sim.robots.menagerie import MENAGERIE_ENV, menagerie_path, use_menagerie_visuals

ROBOTS = robot_names()
EXPECTED_JOINTS = {"panda": 7, "gen3_lite": 6}


# --------------------------------------------------------------------------------------------------
# Independent forward kinematics from the makers' published numbers (not imported from the models).


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _trans(x: float, y: float, z: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def panda_reference(q: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Franka's Craig DH table (a, d, alpha), flange d = 0.107, hand -45 deg, TCP 0.1034 m."""
    dh = [
        (0, 0.333, 0),
        (0, 0, -np.pi / 2),
        (0, 0.316, np.pi / 2),
        (0.0825, 0, np.pi / 2),
        (-0.0825, 0.384, -np.pi / 2),
        (0, 0, np.pi / 2),
        (0.088, 0, np.pi / 2),
    ]
    t, links = np.eye(4), []
    for (a, d, alpha), qi in zip(dh, q, strict=True):
        t = t @ _rx(alpha) @ _trans(a, 0, 0) @ _rz(qi) @ _trans(0, 0, d)
        links.append(t)
    tcp = t @ _trans(0, 0, 0.107) @ _rz(-np.pi / 4) @ _trans(0, 0, 0.1034)
    return links, tcp


def gen3_lite_reference(q: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Kinova's URDF joint origins (ros2_kortex gen3_lite_macro.xacro), tool frame 0.130 m."""
    origins = [
        ((0, 0, 0.12825), (0, 0, 0)),
        ((0, -0.03, 0.115), (1.5708, 0, 0)),
        ((0, 0.28, 0), (-3.1416, 0, 0)),
        ((0, -0.14, 0.02), (1.5708, 0, 0)),
        ((0.0285, 0, 0.105), (0, 1.5708, 0)),
        ((-0.105, 0, 0.0285), (0, -1.5708, 0)),
    ]
    t, links = np.eye(4), []
    for (xyz, (roll, pitch, yaw)), qi in zip(origins, q, strict=True):
        # URDF: origin = translation, then fixed-axis roll-pitch-yaw (Rz Ry Rx); the joint turns about z.
        t = t @ _trans(*xyz) @ _rz(yaw) @ _ry(pitch) @ _rx(roll) @ _rz(qi)
        links.append(t)
    return links, t @ _trans(0, 0, 0.130)


REFERENCE_FK = {"panda": panda_reference, "gen3_lite": gen3_lite_reference}


# --------------------------------------------------------------------------------------------------
# Helpers.


def build(robot: str) -> tuple[mujoco.MjModel, mujoco.MjData, RobotInfo]:
    spec = new_spec()
    info = get_robot(robot).attach(spec, spec.worldbody)
    model = spec.compile()
    return model, mujoco.MjData(model), info


def qadr(model: mujoco.MjModel, info: RobotInfo) -> np.ndarray:
    return np.array([model.joint(j).qposadr[0] for j in info.joint_names])


def go_home(model: mujoco.MjModel, data: mujoco.MjData, info: RobotInfo) -> np.ndarray:
    """Put the arm at home with the gripper open; returns the arm actuator ids."""
    arm_act = np.array([model.actuator(a).id for a in info.arm_actuators])
    data.qpos[qadr(model, info)] = info.q_home
    data.ctrl[arm_act] = info.q_home
    data.ctrl[model.actuator(info.gripper_actuator).id] = info.gripper_open_ctrl
    for name in ("finger_left_joint", "finger_right_joint"):
        data.qpos[model.joint(name).qposadr[0]] = info.gripper_open_ctrl
    mujoco.mj_forward(model, data)
    return arm_act


def random_configurations(info: RobotInfo, count: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(info.q_lower, info.q_upper, size=(count, info.n_joints))


def orientation_error(r: np.ndarray, r_target: np.ndarray) -> np.ndarray:
    """Rotation vector (world frame, small-angle) taking ``r`` towards ``r_target``, shape (3,)."""
    return 0.5 * sum(np.cross(r[:, i], r_target[:, i]) for i in range(3))


def solve_ik(
    kin: RobotKinematics, q: np.ndarray, position: np.ndarray, rotation: np.ndarray
) -> np.ndarray:
    """Damped least squares on the world-frame Jacobian, clipped to the joint limits."""
    for _ in range(300):
        p, r = kin.ee_pose(q)
        error = np.concatenate([position - p, orientation_error(r, rotation)])  # (6,)
        if np.linalg.norm(error) < 1e-7:
            break
        jac = kin.ee_jacobian(q)  # (6, n)
        step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), error)
        q = np.clip(q + step, kin.info.q_lower, kin.info.q_upper)
    p, r = kin.ee_pose(q)
    assert np.linalg.norm(p - position) < 1e-4, "IK did not converge"
    assert np.linalg.norm(orientation_error(r, rotation)) < 1e-3, "IK did not converge"
    return q


# --------------------------------------------------------------------------------------------------
# Model contract.


@pytest.mark.parametrize("robot", ROBOTS)
def test_model_contract(robot: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(MENAGERIE_ENV, raising=False)
    model, _, info = build(robot)
    assert robot in EXPECTED_JOINTS, f"add {robot!r} to EXPECTED_JOINTS and REFERENCE_FK"
    assert info.name == robot
    assert info.n_joints == EXPECTED_JOINTS[robot]
    assert info.joint_names == tuple(f"joint{i + 1}" for i in range(info.n_joints))
    assert info.arm_actuators == info.joint_names
    for i, name in enumerate(info.joint_names):
        joint = model.joint(name)
        assert joint.type[0] == mujoco.mjtJoint.mjJNT_HINGE
        assert model.jnt_limited[joint.id]
        # Radians in the compiled model, equal to the published limits in RobotInfo.
        np.testing.assert_allclose(model.jnt_range[joint.id], [info.q_lower[i], info.q_upper[i]])
        np.testing.assert_allclose(
            model.actuator_ctrlrange[model.actuator(name).id], [info.q_lower[i], info.q_upper[i]]
        )
    assert np.all(info.q_lower < info.q_home) and np.all(info.q_home < info.q_upper)
    assert np.min(np.minimum(info.q_home - info.q_lower, info.q_upper - info.q_home)) > 0.2
    assert info.velocity_limit.shape == (info.n_joints,)
    assert np.all(info.velocity_limit > 0)
    assert model.actuator(info.gripper_actuator).id >= 0
    assert model.site(info.ee_site).id >= 0
    for name in (*info.finger_geoms, "finger_left_pad", "finger_right_pad"):
        assert model.geom(name).id >= 0
    for name in ("finger_left_joint", "finger_right_joint"):
        assert model.joint(name).type[0] == mujoco.mjtJoint.mjJNT_SLIDE
    assert model.body("robot_base").id >= 0
    assert set(info.arm_bodies) >= {"robot_base", *(f"link{i + 1}" for i in range(info.n_joints))}
    assert model.nmesh == 0, "the built-in models are primitives only"
    assert 0.0 <= info.gripper_closed_ctrl < info.gripper_open_ctrl
    assert info.gripper_ctrl(0.0) == info.gripper_open_ctrl
    assert info.gripper_ctrl(1.0) == info.gripper_closed_ctrl


@pytest.mark.parametrize("robot", ROBOTS)
def test_home_points_the_gripper_down_in_front(robot: str) -> None:
    kin = RobotKinematics(robot)
    p, r = kin.ee_pose(kin.info.q_home)
    np.testing.assert_allclose(r[:, 2], [0, 0, -1], atol=1e-3)
    assert 0.25 < p[0] < 0.55 and abs(p[1]) < 0.05 and 0.15 < p[2] < 0.45, p
    assert np.linalg.norm(p) < get_robot(robot).reach_m


def test_gen3_lite_home_and_reach() -> None:
    kin = RobotKinematics("gen3_lite")
    p, _ = kin.ee_pose(kin.info.q_home)
    assert 0.30 <= p[0] <= 0.40 and 0.20 <= p[2] <= 0.30
    assert get_robot("gen3_lite").reach_m == pytest.approx(0.76)
    # Straight up, the tool centre point is the sum of the vertical offsets above the base, and its
    # height above the shoulder (joint 2, 0.24325 m up) is Kinova's published 760 mm reach.
    p_up, _ = kin.ee_pose(np.zeros(6))
    assert p_up[2] == pytest.approx(0.12825 + 0.115 + 0.28 + 0.14 + 0.105 + 0.105 + 0.13, abs=1e-6)
    assert p_up[2] - (0.12825 + 0.115) == pytest.approx(0.76, abs=1e-3)


# --------------------------------------------------------------------------------------------------
# Kinematics against the published transforms, and the Jacobian against finite differences.


@pytest.mark.parametrize("robot", ROBOTS)
def test_forward_kinematics_matches_published_transforms(robot: str) -> None:
    assert robot in REFERENCE_FK, f"add a published-kinematics reference for {robot!r}"
    model, data, info = build(robot)
    adr = qadr(model, info)
    site = model.site(info.ee_site).id
    for q in random_configurations(info, 25, seed=1):
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        links, tcp = REFERENCE_FK[robot](q)
        for i, t in enumerate(links):
            body = model.body(f"link{i + 1}").id
            np.testing.assert_allclose(data.xpos[body], t[:3, 3], atol=1e-6)
            np.testing.assert_allclose(data.xmat[body].reshape(3, 3), t[:3, :3], atol=1e-6)
        np.testing.assert_allclose(data.site_xpos[site], tcp[:3, 3], atol=1e-6)
        np.testing.assert_allclose(data.site_xmat[site].reshape(3, 3), tcp[:3, :3], atol=1e-6)


@pytest.mark.parametrize("robot", ROBOTS)
def test_jacobian_matches_finite_differences(robot: str) -> None:
    kin = RobotKinematics(robot)
    h = 1e-6
    for q in random_configurations(kin.info, 5, seed=2):
        jac = kin.ee_jacobian(q)
        assert jac.shape == (6, kin.n)
        numeric = np.zeros_like(jac)
        for i in range(kin.n):
            dq = np.zeros(kin.n)
            dq[i] = h
            p_plus, r_plus = kin.ee_pose(q + dq)
            p_minus, r_minus = kin.ee_pose(q - dq)
            numeric[:3, i] = (p_plus - p_minus) / (2 * h)
            # World-frame angular velocity: R(q+h) = exp([w] 2h) R(q-h).
            skew = (r_plus @ r_minus.T - r_minus @ r_plus.T) / 2
            numeric[3:, i] = np.array([skew[2, 1], skew[0, 2], skew[1, 0]]) / (2 * h)
        np.testing.assert_allclose(jac, numeric, atol=1e-6)


# --------------------------------------------------------------------------------------------------
# Servos and gripper, with gravity on.


@pytest.mark.parametrize("robot", ROBOTS)
def test_servos_hold_home_under_gravity(robot: str) -> None:
    model, data, info = build(robot)
    assert model.opt.gravity[2] == pytest.approx(-9.81)
    go_home(model, data, info)
    adr = qadr(model, info)
    worst = 0.0
    for _ in range(int(1.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
        worst = max(worst, float(np.abs(data.qpos[adr] - info.q_home).max()))
    assert worst < 1e-3


# Largest lag [rad] behind a 1 rad/s target ramp; both robots' servos are tuned to 0.03 rad.
RAMP_LAG = {"gen3_lite": 0.03, "panda": 0.03}


@pytest.mark.parametrize("robot", ROBOTS)
def test_servos_track_a_ramp(robot: str) -> None:
    model, data, info = build(robot)
    adr = qadr(model, info)
    bound = RAMP_LAG.get(robot, 0.05)
    for j in range(info.n_joints):
        mujoco.mj_resetData(model, data)
        arm_act = go_home(model, data, info)
        direction = 1.0 if info.q_upper[j] - info.q_home[j] > info.q_home[j] - info.q_lower[j] else -1.0
        target = info.q_home.copy()
        lag = 0.0
        for _ in range(int(0.5 / model.opt.timestep)):  # 0.5 rad of travel
            target[j] += direction * model.opt.timestep
            data.ctrl[arm_act] = target
            mujoco.mj_step(model, data)
            lag = max(lag, float(np.abs(data.qpos[adr] - target).max()))
        assert lag < bound, f"joint{j + 1} lags {lag:.4f} rad"
        assert abs(data.qpos[adr[j]] - info.q_home[j]) > 0.45, "the joint did not follow the ramp"


@pytest.mark.parametrize("robot", ROBOTS)
def test_gripper_opens_and_closes(robot: str) -> None:
    model, data, info = build(robot)
    go_home(model, data, info)
    grip = model.actuator(info.gripper_actuator).id
    fingers = [model.joint(n).qposadr[0] for n in ("finger_left_joint", "finger_right_joint")]
    for command in (1.0, 0.0, 1.0):
        data.ctrl[grip] = info.gripper_ctrl(command)
        for _ in range(250):
            mujoco.mj_step(model, data)
        np.testing.assert_allclose(data.qpos[fingers], info.gripper_ctrl(command), atol=1e-3)
    # Open, the pads are at least a 4 cm cube plus a margin apart.
    assert 2 * info.gripper_open_ctrl >= 0.06


# --------------------------------------------------------------------------------------------------
# Grasping: pinch a 4 cm, 0.1 kg cube off a table, lift it 10 cm and carry it.


def grasp_and_lift(robot: str, lateral_offset: float) -> dict[str, float]:
    """Run the pinch-and-lift scenario; the cube sits ``lateral_offset`` [m] off centre between the
    fingers (along their closing axis). Returns measurements after the lift and after the carry."""
    kin = RobotKinematics(robot)
    p_home, r_home = kin.ee_pose(kin.info.q_home)
    closing_axis = r_home[:, 1]  # the fingers slide along the hand's y axis
    cube_xy = p_home[:2] + lateral_offset * closing_axis[:2]

    spec = new_spec()
    table = spec.worldbody.add_geom(
        name="table", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0.4, 0, -0.025], size=[0.6, 0.6, 0.025]
    )
    table.contype, table.conaffinity = WORLD_CONTYPE, WORLD_CONAFFINITY
    info = get_robot(robot).attach(spec, spec.worldbody)
    half = 0.02
    add_free_box(
        spec, "cube", pos=[*cube_xy, half], half_size=[half] * 3, rgba=[0.8, 0.2, 0.2, 1], mass=0.1
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    arm_act = go_home(model, data, info)
    grip = model.actuator(info.gripper_actuator).id
    cube = model.body("cube").id
    fingers = [model.joint(n).qposadr[0] for n in ("finger_left_joint", "finger_right_joint")]

    def move(q_goal: np.ndarray, gripper_command: float, seconds: float) -> None:
        steps = int(seconds / model.opt.timestep)
        q_start = data.ctrl[arm_act].copy()
        for k in range(steps):
            s = min(1.0, (k + 1) / (0.7 * steps))  # reach the goal at 70 % of the time, then settle
            data.ctrl[arm_act] = q_start + s * (q_goal - q_start)
            data.ctrl[grip] = info.gripper_ctrl(gripper_command)
            mujoco.mj_step(model, data)

    grasp_z = 0.015  # TCP just below the cube centre, so the pads cover most of its side
    centre = p_home[:2]
    q_above = solve_ik(kin, info.q_home.copy(), np.array([*centre, 0.12]), r_home)
    q_grasp = solve_ik(kin, q_above, np.array([*centre, grasp_z]), r_home)
    q_lift = solve_ik(kin, q_grasp, np.array([*centre, grasp_z + 0.10]), r_home)
    move(q_above, 0.0, 0.6)
    move(q_grasp, 0.0, 0.6)
    z_before = float(data.xpos[cube][2])
    move(q_grasp, 1.0, 0.5)
    move(q_lift, 1.0, 1.0)
    move(q_lift, 1.0, 0.5)
    ee = data.site_xpos[model.site(info.ee_site).id]  # a view: it follows the simulation
    rise = float(data.xpos[cube][2]) - z_before
    offset_after_lift = float(np.linalg.norm(data.xpos[cube][:2] - ee[:2]))
    # Carry it 15 cm sideways in 0.4 s (about 0.4 m/s), then hold.
    q_carry = solve_ik(kin, q_lift, np.array([centre[0], centre[1] + 0.15, grasp_z + 0.10]), r_home)
    move(q_carry, 1.0, 0.4)
    move(q_carry, 1.0, 0.3)
    pads = {model.geom(g).id for g in info.finger_geoms}
    touching = set()
    for c in data.contact[: data.ncon]:
        if cube in (model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]):
            touching |= {int(c.geom1), int(c.geom2)} & pads
    return {
        "rise": rise,
        "carried_rise": float(data.xpos[cube][2]) - z_before,
        "pads_touching": len(touching),
        "opening": float(data.qpos[fingers].sum()),
        "asymmetry": float(abs(data.qpos[fingers[0]] - data.qpos[fingers[1]])),
        "offset_after_lift": offset_after_lift,
        "offset_after_carry": float(np.linalg.norm(data.xpos[cube][:2] - ee[:2])),
    }


@pytest.mark.parametrize("lateral_offset", [0.0, 0.006])
@pytest.mark.parametrize("robot", ROBOTS)
def test_gripper_pinches_and_lifts_a_cube(robot: str, lateral_offset: float) -> None:
    result = grasp_and_lift(robot, lateral_offset)
    assert 0.09 < result["rise"] < 0.105, result
    assert 0.09 < result["carried_rise"] < 0.105, result
    assert result["pads_touching"] == 2, result
    # The fingers stay symmetric and stop at the cube's width (at most 2 mm of pad penetration).
    assert result["asymmetry"] < 1e-3, result
    assert 0.036 < result["opening"] < 0.0405, result
    # Closing centres the cube between the fingers, and it barely slips while carried.
    assert result["offset_after_lift"] < 0.002, result
    assert result["offset_after_carry"] < 0.005, result


# --------------------------------------------------------------------------------------------------
# Optional menagerie meshes.

_TETRA_OBJ = "v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.05\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
_FAKE_PANDA = """<mujoco model="panda">
  <compiler angle="radian" meshdir="assets"/>
  <default>
    <default class="visual"><geom type="mesh" contype="0" conaffinity="0" group="2"/></default>
  </default>
  <asset>
    <material name="white" rgba="1 1 1 1"/>
    <mesh file="tetra.obj"/>
  </asset>
  <worldbody>
    <body name="link0">
      <geom mesh="tetra" material="white" class="visual"/>
      <geom type="box" size="0.1 0.1 0.1"/>
      <body name="link3" pos="0 0 0.5"><geom mesh="tetra" class="visual" rgba="0 0 1 1"/></body>
      <body name="right_finger" pos="0 0 1"><geom mesh="tetra" class="visual" pos="0.01 0 0"/></body>
    </body>
  </worldbody>
</mujoco>
"""


def test_menagerie_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(MENAGERIE_ENV, raising=False)
    assert menagerie_path("panda") is None
    monkeypatch.setenv(MENAGERIE_ENV, str(tmp_path))
    assert menagerie_path("panda") is None  # the root exists but holds no model
    model_file = tmp_path / "franka_emika_panda" / "panda.xml"
    model_file.parent.mkdir()
    model_file.write_text(_FAKE_PANDA)
    assert menagerie_path("panda") == model_file
    assert menagerie_path("gen3_lite") is None
    assert menagerie_path("no_such_robot") is None


def test_menagerie_visuals_leave_kinematics_and_contacts_alone(tmp_path: Path) -> None:
    folder = tmp_path / "franka_emika_panda"
    (folder / "assets").mkdir(parents=True)
    (folder / "assets" / "tetra.obj").write_text(_TETRA_OBJ)
    (folder / "panda.xml").write_text(_FAKE_PANDA)

    plain_model, plain_data, info = build("panda")
    spec = new_spec()
    dressed_info = get_robot("panda").attach(spec, spec.worldbody)
    assert use_menagerie_visuals(spec, dressed_info, root=tmp_path)
    # The menagerie right finger is turned half a turn about z relative to the built-in one, and its
    # frame sits 0.4 mm further from the palm.
    (finger_mesh,) = [
        g for g in spec.body("finger_right").geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH
    ]
    np.testing.assert_allclose(finger_mesh.pos, [-0.01, 0, 0.0004], atol=1e-12)
    np.testing.assert_allclose(np.abs(finger_mesh.quat), [0, 0, 0, 1], atol=1e-12)
    model = spec.compile()
    data = mujoco.MjData(model)

    meshes = [g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
    assert len(meshes) == 3  # the box geom of the source is not visual and is not copied
    assert all(model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0 for g in meshes)
    assert {model.body(model.geom_bodyid[g]).name for g in meshes} == {
        "robot_base",
        "link3",
        "finger_right",
    }
    # Dressed bodies keep their primitives as invisible collision geoms; other bodies are untouched.
    for g in range(model.ngeom):
        body = model.body(model.geom_bodyid[g]).name
        if g in meshes:
            continue
        if body in ("robot_base", "link3", "finger_right"):
            assert model.geom_rgba[g][3] == 0.0 and model.geom_contype[g] == 2
        elif body == "link2":
            assert model.geom_rgba[g][3] == 1.0
    np.testing.assert_allclose(model.body_mass, plain_model.body_mass)
    for q in random_configurations(info, 5, seed=3):
        for m, d in ((plain_model, plain_data), (model, data)):
            d.qpos[qadr(m, info)] = q
            mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(
            data.site_xpos[model.site("ee_site").id],
            plain_data.site_xpos[plain_model.site("ee_site").id],
        )


def test_menagerie_visuals_without_a_root_change_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(MENAGERIE_ENV, raising=False)
    spec = new_spec()
    info = get_robot("gen3_lite").attach(spec, spec.worldbody)
    assert not use_menagerie_visuals(spec, info)
    assert spec.compile().nmesh == 0


@pytest.mark.skipif(
    not any(menagerie_path(r) for r in ROBOTS), reason=f"no mujoco_menagerie under ${MENAGERIE_ENV}"
)
@pytest.mark.parametrize("robot", ROBOTS)
def test_real_menagerie_meshes_compile(robot: str) -> None:
    spec = new_spec()
    info = get_robot(robot).attach(spec, spec.worldbody)
    if use_menagerie_visuals(spec, info):
        assert spec.compile().nmesh > 0
