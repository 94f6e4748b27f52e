"""The MJCF against Unitree's URDF numbers (docs/design.md) and robot.py, through MuJoCo C (fast, no Warp)."""

import math

import mujoco
import numpy as np
import pytest

from warp_biped import robot
from warp_biped.paths import A1_SCENE_XML, A1_XML

REF_MASS = 12.453  # Unitree's URDF: 4.713 + 4 x (0.696 + 1.013 + 0.166 + 0.06)
BODY_MASS = {"trunk": 4.713, "hip": 0.696, "thigh": 1.013, "calf": 0.166, "foot": 0.06}


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(A1_XML))


@pytest.fixture(scope="module")
def scene():
    return mujoco.MjModel.from_xml_path(str(A1_SCENE_XML))


def _id(m, obj, name):
    i = mujoco.mj_name2id(m, obj, name)
    assert i >= 0, f"{name!r} not found in the model"
    return i


def set_root(d, pos, quat_xyzw):
    d.qpos[:3] = pos
    d.qpos[3:7] = np.asarray(quat_xyzw)[[3, 0, 1, 2]]  # MuJoCo stores wxyz, robot.py xyzw


def test_total_mass(model):
    total = model.body_mass.sum()
    assert abs(total - REF_MASS) / REF_MASS < 0.005
    assert abs(robot.TOTAL_MASS - REF_MASS) < 1e-9


def test_body_masses_and_mirrored_coms(model):
    for leg in robot.LEGS:
        sx = 1.0 if leg[0] == "F" else -1.0
        sy = 1.0 if leg[1] == "L" else -1.0
        for part, mass in BODY_MASS.items():
            name = "trunk" if part == "trunk" else f"{leg}_{part}"
            assert model.body_mass[_id(model, mujoco.mjtObj.mjOBJ_BODY, name)] == pytest.approx(mass, abs=1e-9)
        # COM in the body frame, mirrored as the table says (FR hip/right thigh are the listed ones)
        hip = model.body_ipos[_id(model, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_hip")]
        np.testing.assert_allclose(hip, [-0.003311 * sx, -0.000635 * -sy, 3.1e-05], atol=1e-7)
        thigh = model.body_ipos[_id(model, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_thigh")]
        np.testing.assert_allclose(thigh, [-0.003237, 0.022327 * -sy, -0.027326], atol=1e-7)


def test_names_and_order(model):
    # robot.JOINT_NAMES is the model's actuated order: qpos addresses increase along it, one motor per joint
    adr = [model.jnt_qposadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in robot.JOINT_NAMES]
    assert adr == list(range(7, 19))
    assert model.nq == 19 and model.nv == 18 and model.nu == 12
    for k, jname in enumerate(robot.JOINT_NAMES):
        act = _id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, jname.removesuffix("_joint"))
        assert act == k
        assert model.actuator_trnid[act, 0] == _id(model, mujoco.mjtObj.mjOBJ_JOINT, jname)
    for b in robot.FOOT_BODIES:
        _id(model, mujoco.mjtObj.mjOBJ_BODY, b)


def test_body_indices_and_counts_resolved_from_the_model(model):
    """robot.py's body order, indices and counts (what kernels and eval index by) against the MJCF: MuJoCo's body
    ids less its world body (0) are a world's body indices in Newton too (both keep the depth-first order)."""
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(1, model.nbody)]
    assert tuple(names) == robot.BODY_NAMES and len(names) == robot.NUM_BODIES == 17

    def body(name):
        return _id(model, mujoco.mjtObj.mjOBJ_BODY, name) - 1

    assert (robot.RR_CALF, robot.RL_CALF, robot.RR_FOOT, robot.RL_FOOT) == tuple(
        body(n) for n in ("RR_calf", "RL_calf", "RR_foot", "RL_foot")) == (11, 15, 12, 16)
    assert robot.FOOT_BODY_IDS == tuple(body(n) for n in robot.FOOT_BODIES)
    for leg_i, leg in enumerate(robot.LEGS):
        for part_i, part in enumerate(robot.LEG_PARTS):
            assert body(f"{leg}_{part}") == robot.FIRST_LEG_BODY + len(robot.LEG_PARTS) * leg_i + part_i
    assert (model.nq, model.nv, model.nu) == (robot.NUM_JOINT_COORDS, robot.NUM_DOFS, robot.NUM_JOINTS) == (19, 18, 12)

def test_joint_limits_effort_armature(model):
    for k, jname in enumerate(robot.JOINT_NAMES):
        j = _id(model, mujoco.mjtObj.mjOBJ_JOINT, jname)
        kind = jname.split("_")[1]
        lo, hi = {"hip": (-0.802851, 0.802851), "thigh": (-1.047198, 4.188790), "calf": (-2.696534, -0.916298)}[kind]
        effort = {"hip": 20.0, "thigh": 55.0, "calf": 55.0}[kind]
        assert model.jnt_limited[j]
        np.testing.assert_allclose(model.jnt_range[j], [lo, hi], atol=1e-6)
        np.testing.assert_allclose([robot.JOINT_LOWER[k], robot.JOINT_UPPER[k]], [lo, hi], atol=1e-6)
        assert robot.EFFORT_LIMIT[k] == effort
        np.testing.assert_allclose(model.jnt_actfrcrange[j], [-effort, effort])
        np.testing.assert_allclose(model.actuator_ctrlrange[k], [-effort, effort])
        # 0.01 kg m^2 reflected rotor inertia, as documented in a1.xml (the URDF has none)
        assert model.dof_armature[model.jnt_dofadr[j]] == pytest.approx(0.01)
    assert np.all(model.dof_armature[:6] == 0)  # none on the free joint


def test_foot_positions_match_reference_fk(model):
    d = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    feet = [_id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in robot.FOOT_BODIES]
    for _ in range(20):
        q = rng.uniform(robot.JOINT_LOWER, robot.JOINT_UPPER)
        pos = rng.uniform(-1, 1, 3)
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        set_root(d, pos, quat)
        d.qpos[7:] = q
        mujoco.mj_kinematics(model, d)
        expect = robot.foot_positions_world(pos, quat, q)
        np.testing.assert_allclose(d.xpos[feet], expect, atol=1e-3)  # < 1 mm
        assert np.abs(d.xpos[feet] - expect).max() < 1e-6  # in fact they agree to float precision


def test_standing_heights_put_feet_on_ground(model):
    d = mujoco.MjData(model)
    feet = [_id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in robot.FOOT_BODIES]
    for mode, on_ground in (("quadruped", [0, 1, 2, 3]), ("biped", [2, 3])):
        pose = robot.default_root_pose(mode)
        set_root(d, pose[:3], pose[3:])
        d.qpos[7:] = robot.default_joint_pos(mode)
        mujoco.mj_kinematics(model, d)
        z = d.xpos[feet, 2] - robot.FOOT_RADIUS
        assert abs(z[on_ground].min()) < 1e-5
        assert np.all(z > -1e-5)


def run_pd_hold(m, mode, seconds, kp=20.0, kd=0.5):
    """Explicit PD on the motors, the way kernels/actuation.pd_torques does it. Returns (T, nq) qpos every step."""
    d = mujoco.MjData(m)
    pose = robot.default_root_pose(mode)
    target = robot.default_joint_pos(mode).astype(np.float64)
    set_root(d, pose[:3], pose[3:])
    d.qpos[7:] = target
    mujoco.mj_forward(m, d)
    out = []
    for _ in range(int(round(seconds / m.opt.timestep))):
        d.ctrl[:] = np.clip(kp * (target - d.qpos[7:]) - kd * d.qvel[6:], -robot.EFFORT_LIMIT, robot.EFFORT_LIMIT)
        mujoco.mj_step(m, d)
        out.append(d.qpos.copy())
    return np.array(out), d


def upright_tilt(quat_wxyz):
    """Angle [rad] between the trunk's z axis and the world's z axis."""
    w, x, y, z = quat_wxyz.T
    return np.arccos(np.clip(1 - 2 * (x * x + y * y), -1, 1))


def test_quadruped_holds_under_pd_for_5s(scene):
    assert scene.opt.timestep == pytest.approx(0.005)
    traj, d = run_pd_hold(scene, "quadruped", 5.0)
    z = traj[:, 2]
    # Kp 20 sags the stance from the FK height (~0.30 m) to ~0.25 m; it must not collapse or jump
    assert np.all(z > 0.20) and np.all(z < robot.QUAD_BASE_HEIGHT + 0.01)
    settled = z[-200:]  # last second: at rest
    assert settled.max() - settled.min() < 0.01
    assert np.all(upright_tilt(traj[:, 3:7]) < math.radians(5))
    assert np.abs(traj[-1, :2]).max() < 0.1  # stays where it was put
    assert np.abs(d.qvel).max() < 0.05
    # only the feet touch the floor
    floor = _id(scene, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    foot_geoms = {_id(scene, mujoco.mjtObj.mjOBJ_GEOM, b) for b in robot.FOOT_BODIES}
    touching = {int(g) for c in d.contact[: d.ncon] for g in (c.geom1, c.geom2) if g != floor}
    assert touching == foot_geoms
