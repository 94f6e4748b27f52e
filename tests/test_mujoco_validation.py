"""The Simulator (Newton + mujoco_warp, Warp CPU) against MuJoCo C on the same MJCF, initial state and PD targets.

MuJoCo C runs scene.xml (a1.xml + floor); the Simulator builds a1.xml and adds its own ground plane. Both apply
explicit PD torques tau = clip(kp (q* - q) - kd dq, +-effort) each 0.005 s step (MuJoCo C through the motors'
ctrl, whose ctrlrange is the effort limit), with Kp 20, Kd 0.5. Measured on this CPU, the two agree to ~1e-6
(float32 vs float64) over 2 s standing and over the biped's first 0.5 s of falling. The tolerances below are far
looser than that but tighter than what a wrong model gives: `test_tolerances_catch_wrong_models` runs the MuJoCo C
side with a flipped PD sign, wrong gains and no armature and checks each of them fails.
"""

import mujoco
import numpy as np
import pytest
import torch

from warp_biped import robot
from warp_biped.paths import A1_SCENE_XML

DT = 0.005
DECIMATION = 4  # the Simulator exposes its state every 4 physics steps; compare there
#: (seconds, base height [m], orientation [rad], joint angle [rad]) tolerances per pose
TOLERANCES = {"quadruped": (2.0, 1e-3, 5e-3, 5e-3), "biped": (0.5, 1e-3, 5e-3, 5e-3)}


def mujoco_c_rollout(mode, seconds, kp=20.0, kd=0.5, armature=None, sign=1.0):
    """qpos every DECIMATION steps as (T, 19) [pos, quat xyzw, joints], with explicit PD on the motors."""
    m = mujoco.MjModel.from_xml_path(str(A1_SCENE_XML))
    assert m.opt.timestep == DT and m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if armature is not None:
        m.dof_armature[6:] = armature
    d = mujoco.MjData(m)
    pose = robot.default_root_pose(mode).astype(np.float64)
    target = robot.default_joint_pos(mode).astype(np.float64)
    d.qpos[:3] = pose[:3]
    d.qpos[3:7] = pose[[6, 3, 4, 5]]  # MuJoCo's quaternion is wxyz
    d.qpos[7:] = target
    mujoco.mj_forward(m, d)
    out = []
    for i in range(int(round(seconds / DT))):
        tau = sign * kp * (target - d.qpos[7:]) - kd * d.qvel[6:]
        d.ctrl[:] = np.clip(tau, -robot.EFFORT_LIMIT, robot.EFFORT_LIMIT)
        mujoco.mj_step(m, d)
        if (i + 1) % DECIMATION == 0:
            out.append(np.concatenate([d.qpos[:3], d.qpos[[4, 5, 6, 3]], d.qpos[7:]]))
    return np.array(out)


def simulator_rollout(sim, mode, seconds):
    """The shared Simulator, every world started in `mode` at rest with its PD targets; returns world 0's joint_q."""
    assert sim.cfg.sim_dt == DT and sim.cfg.decimation == DECIMATION and (sim.cfg.kp, sim.cfg.kd) == (20.0, 0.5)
    n = sim.num_worlds
    sim.set_targets(np.tile(robot.default_joint_pos(mode), (n, 1)))
    sim.reset(
        torch.ones(n, dtype=torch.bool),
        root_pose=np.tile(robot.default_root_pose(mode), (n, 1)),
        joint_pos=np.tile(robot.default_joint_pos(mode), (n, 1)),
    )
    out = []
    for _ in range(int(round(seconds / sim.dt))):
        sim.step()
        q = sim.joint_q
        assert torch.equal(q, q[:1].expand_as(q))  # identical worlds stay identical
        out.append(q[0].numpy().astype(np.float64))
    return np.array(out)


def errors(a, b):
    """Max over time of |base height diff|, orientation angle diff, max |joint angle diff|."""
    dz = np.abs(a[:, 2] - b[:, 2]).max()
    qa = a[:, 3:7] / np.linalg.norm(a[:, 3:7], axis=1, keepdims=True)
    qb = b[:, 3:7] / np.linalg.norm(b[:, 3:7], axis=1, keepdims=True)
    dot = np.abs(np.sum(qa * qb, 1))
    dang = (2 * np.arccos(np.clip(dot, 0, 1))).max()
    dq = np.abs(a[:, 7:] - b[:, 7:]).max()
    return dz, dang, dq


@pytest.fixture(scope="module")
def warp_rollouts():
    """A 2-world Simulator whose plane contacts come from MuJoCo's own collision, as in MuJoCo C: this compares the
    dynamics, the PD and the model conversion. (The default, Newton's contacts, damps friction rows critically
    whatever the contact's solref, SimCfg.plane_contacts, and sits 3.5 mm apart from MuJoCo C over the 2 s stance.)"""
    from warp_biped.sim import SimCfg, Simulator

    sim = Simulator(SimCfg(num_worlds=2, device="cpu", pose="quadruped", plane_contacts="mujoco"))
    return {mode: simulator_rollout(sim, mode, TOLERANCES[mode][0]) for mode in TOLERANCES}


@pytest.mark.parametrize("mode", ["quadruped", "biped"])
def test_simulator_matches_mujoco_c(warp_rollouts, mode):
    seconds, tol_z, tol_ang, tol_q = TOLERANCES[mode]
    ref = mujoco_c_rollout(mode, seconds)
    ours = warp_rollouts[mode]
    assert ref.shape == ours.shape
    dz, dang, dq = errors(ref, ours)
    print(f"{mode}: max |dz| {dz:.2e} m, orientation {dang:.2e} rad, joints {dq:.2e} rad")
    assert dz < tol_z and dang < tol_ang and dq < tol_q, (dz, dang, dq)
    # the runs are not trivially equal because nothing moves: the stance sags / the biped falls
    assert np.abs(ref[-1, 2] - ref[0, 2]) > 0.02


@pytest.mark.parametrize(
    "mode, wrong",
    [
        (mode, wrong)
        for mode in ("quadruped", "biped")
        for wrong in (dict(sign=-1.0), dict(kp=16.0), dict(kp=25.0), dict(kd=0.0), dict(kd=1.0), dict(armature=0.0))
    ],
    ids=lambda v: v if isinstance(v, str) else ",".join(f"{k}={x}" for k, x in v.items()),
)
def test_tolerances_catch_wrong_models(warp_rollouts, mode, wrong):
    """A MuJoCo C run with a wrong PD sign, +-20 % gains or missing armature must fall outside the tolerances."""
    seconds, tol_z, tol_ang, tol_q = TOLERANCES[mode]
    dz, dang, dq = errors(mujoco_c_rollout(mode, seconds, **wrong), warp_rollouts[mode])
    print(f"{mode} {wrong}: max |dz| {dz:.2e} m, orientation {dang:.2e} rad, joints {dq:.2e} rad")
    assert dz > tol_z or dang > tol_ang or dq > tol_q


def test_compiled_models_agree(_shared_sim):
    """What the Simulator hands mujoco_warp (Newton's conversion of a1.xml) against MuJoCo C's scene.xml: the
    physics that matter for the comparison above. Known, harmless differences: Newton's solver runs 20/10
    (ls) iterations against MuJoCo's default 100/50 (both converge here), its geoms carry gap 0.005 (SimCfg
    contact_gap; with margin 0 no contact is inactive-only), its ground has friction 1e-3 (the robot's geoms have
    priority 1, so contacts use the robot's 1.0 either way) and self-collision is filtered by contype/conaffinity
    in MuJoCo C and by Newton's collision filter in the Simulator."""
    ours = _shared_sim.solver.mj_model
    ref = mujoco.MjModel.from_xml_path(str(A1_SCENE_XML))
    assert ours.opt.integrator == ref.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert ours.opt.cone == ref.opt.cone and ours.opt.solver == ref.opt.solver
    assert ours.opt.impratio == ref.opt.impratio
    np.testing.assert_allclose(ours.opt.gravity, ref.opt.gravity)
    assert ours.nbody == ref.nbody and ours.nv == ref.nv and ours.ngeom == ref.ngeom
    for name in ("body_mass", "body_pos", "body_inertia", "dof_armature", "dof_damping", "jnt_range",
                 "jnt_actfrcrange", "body_ipos", "jnt_solref", "jnt_solimp"):
        np.testing.assert_allclose(getattr(ours, name), getattr(ref, name), atol=1e-5, err_msg=name)
    robot_geoms = slice(1, None)  # geom 0 is the ground in both
    for name in ("geom_type", "geom_priority", "geom_condim", "geom_pos", "geom_solref", "geom_solimp",
                 "geom_margin"):
        np.testing.assert_allclose(getattr(ours, name)[robot_geoms], getattr(ref, name)[robot_geoms], atol=1e-6,
                                   err_msg=name)
    np.testing.assert_allclose(ours.geom_friction[robot_geoms, 0], ref.geom_friction[robot_geoms, 0])
    nsize = {mujoco.mjtGeom.mjGEOM_BOX: 3, mujoco.mjtGeom.mjGEOM_CYLINDER: 2, mujoco.mjtGeom.mjGEOM_SPHERE: 1}
    for g in range(1, ref.ngeom):
        k = nsize[int(ref.geom_type[g])]
        np.testing.assert_allclose(ours.geom_size[g, :k], ref.geom_size[g, :k], atol=1e-6)
    assert ours.geom_type[0] == ref.geom_type[0] == mujoco.mjtGeom.mjGEOM_PLANE
