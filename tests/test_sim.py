"""The Simulator on Warp's CPU device: standing, contact forces, masked resets, per-world parameters, wrenches,
argument errors, graph vs eager. Most tests use the shared 8-world simulator from conftest (quadruped pose)."""

import math

import numpy as np
import pytest
import torch
import warp as wp

from warp_biped import robot
from warp_biped.sim import SimCfg, Simulator

G = 9.81


def run(sim, seconds):
    for _ in range(int(round(seconds / sim.dt))):
        sim.step()
    wp.synchronize()


def tilt(root_pose):
    """Angle between trunk z and world z, from xyzw quaternions (N, 7) poses."""
    x, y = root_pose[:, 3], root_pose[:, 4]
    return torch.arccos(torch.clamp(1 - 2 * (x * x + y * y), -1, 1))


def randn(shape, seed):
    return torch.randn(shape, generator=torch.Generator().manual_seed(seed))


def snapshot(sim):
    return {
        "joint_q": sim.joint_q.clone(),
        "joint_qd": sim.joint_qd.clone(),
        "body_q": sim.body_q.clone(),
        "body_qd": sim.body_qd.clone(),
    }


def random_states(n, seed, mode="quadruped"):
    g = torch.Generator().manual_seed(seed)
    pose = torch.as_tensor(robot.default_root_pose(mode)).repeat(n, 1)
    pose[:, :2] += torch.rand(n, 2, generator=g) - 0.5
    pose[:, 2] += 0.05 * torch.rand(n, generator=g)
    yaw = torch.rand(n, generator=g) * 2 * math.pi
    pose[:, 3:7] = torch.stack([0 * yaw, 0 * yaw, torch.sin(yaw / 2), torch.cos(yaw / 2)], 1)
    jp = torch.as_tensor(robot.default_joint_pos(mode)) + 0.1 * (torch.rand(n, 12, generator=g) - 0.5)
    jv = torch.rand(n, 12, generator=g) - 0.5
    rv = 0.2 * (torch.rand(n, 6, generator=g) - 0.5)
    return pose, rv, jp, jv


def test_quadruped_pose_holds(sim):
    z0 = sim.root_pose[:, 2].clone()
    heights = []
    for _ in range(int(3.0 / sim.dt)):
        sim.step()
        heights.append(sim.root_pose[:, 2].clone())
    h = torch.stack(heights)
    assert torch.allclose(z0, torch.full_like(z0, robot.QUAD_BASE_HEIGHT), atol=1e-5)
    # Kp 20 sags ~5 cm below the FK height and settles; no collapse, no jump, upright, in place
    assert h.min() > 0.20 and h.max() < robot.QUAD_BASE_HEIGHT + 0.01
    assert (h[-50:].max(0).values - h[-50:].min(0).values).max() < 0.01
    assert tilt(sim.root_pose).max() < math.radians(5)
    assert sim.root_pose[:, :2].abs().max() < 0.1
    assert sim.joint_qd.abs().max() < 0.1
    assert (sim.joint_pos - torch.as_tensor(robot.QUAD_JOINT_POS)).abs().max() < 0.35


def test_contact_forces_carry_the_weight(sim):
    run(sim, 2.0)
    f = sim.contact_forces  # (N, 17, 3): force from the ground on each body
    feet = [sim.body_index(b) for b in robot.FOOT_BODIES]
    others = [i for i in range(sim.bodies_per_world) if i not in feet]
    mg = robot.TOTAL_MASS * G
    fz = f[:, :, 2].sum(1)
    assert torch.all((fz - mg).abs() < 0.05 * mg), (fz, mg)
    assert torch.all(f[:, feet, 2] > 0.1 * mg / 4)  # every foot carries load
    assert f[:, others].abs().max() == 0  # nothing else touches
    assert f[:, :, :2].sum(1).abs().max() < 0.05 * mg  # standing still: no net friction


def test_masked_reset_touches_only_masked_worlds(sim):
    n = sim.num_worlds
    # make worlds differ from each other first
    sim.set_targets(torch.as_tensor(robot.QUAD_JOINT_POS) + 0.3 * randn((n, 12), 1))
    run(sim, 0.2)
    before = snapshot(sim)
    mask = torch.tensor([i % 3 == 1 for i in range(n)])
    pose, rv, jp, jv = random_states(n, seed=2)
    sim.reset(mask, root_pose=pose, root_vel=rv, joint_pos=jp, joint_vel=jv)
    after = snapshot(sim)
    keep = ~mask
    for k in before:
        assert torch.equal(after[k][keep], before[k][keep]), f"{k} changed in an unmasked world"
    m = mask
    torch.testing.assert_close(sim.root_pose[m], pose[m], atol=1e-6, rtol=0)
    torch.testing.assert_close(sim.joint_pos[m], jp[m], atol=0, rtol=0)
    torch.testing.assert_close(sim.joint_vel[m], jv[m], atol=0, rtol=0)
    torch.testing.assert_close(sim.root_vel[m], rv[m], atol=1e-6, rtol=1e-5)  # given at the trunk origin
    # bodies were recomputed: feet where the reference FK puts them
    feet = [sim.body_index(b) for b in robot.FOOT_BODIES]
    for w in torch.nonzero(m).flatten().tolist():
        expect = robot.foot_positions_world(pose[w, :3].numpy(), pose[w, 3:].numpy(), jp[w].numpy())
        np.testing.assert_allclose(sim.body_q[w, feet, :3].numpy(), expect, atol=1e-5)
    # defaults: omitted parts are the configured pose at rest
    sim.reset(mask)
    np.testing.assert_allclose(sim.joint_q[m].numpy(), np.tile(np.r_[robot.default_root_pose("quadruped"),
                               robot.QUAD_JOINT_POS], (int(m.sum()), 1)), atol=1e-6)
    assert sim.joint_qd[m].abs().max() == 0
    assert torch.equal(sim.joint_q[keep], before["joint_q"][keep])


def test_reset_world_follows_fresh_trajectory(sim):
    n = sim.num_worlds
    pose, rv, jp, jv = random_states(n, seed=3)
    state = [x[:1].repeat(n, 1) for x in (pose, rv, jp, jv)]  # the same start state everywhere
    steps = 10

    def trajectory(worlds):
        out = []
        for _ in range(steps):
            sim.step()
            out.append(sim.joint_q[worlds].clone())
        return torch.stack(out)

    sim.reset(torch.ones(n, dtype=torch.bool), *state)
    fresh = trajectory(slice(None))
    # all worlds from the same state stay identical to each other
    assert torch.equal(fresh, fresh[:, :1].expand_as(fresh))
    # give the worlds a different history (other poses, contacts, solver warm starts), then reset half of them
    sim.reset(torch.ones(n, dtype=torch.bool), *random_states(n, seed=4))
    sim.set_targets(torch.as_tensor(robot.QUAD_JOINT_POS) + 0.4 * randn((n, 12), 5))
    run(sim, 0.3)
    mask = torch.arange(n) % 2 == 0
    sim.set_targets(np.tile(robot.QUAD_JOINT_POS, (n, 1)))
    sim.reset(mask, *state)
    again = trajectory(mask)
    err = (again - fresh[:, mask]).abs().max().item()
    # bit-identical on the CPU today; the tolerance leaves room for atomics on the GPU
    assert err < 1e-5, err


def test_per_world_kp_changes_only_that_world(sim):
    n, w = sim.num_worlds, 2
    sim.set_targets(np.tile(robot.QUAD_JOINT_POS + 0.2, (n, 1)))
    sim.kp[w] = 40.0
    sim.kd[5] = 0.0
    sim.kp[5] = 0.0
    sim.step()
    tau = sim.torques.clone()
    others = [i for i in range(n) if i not in (w, 5)]
    assert torch.equal(tau[others], tau[others[:1]].expand(len(others), 12))
    assert (tau[w] - tau[0]).abs().max() > 0.5
    assert tau[5].abs().max() == 0  # no gains, no torque
    # stiffer: the same target offset pulls harder overall (per joint it need not: these are the last substep's
    # torques, and the stiffer world has moved further toward its targets by then)
    assert tau[w].abs().sum() > 1.3 * tau[0].abs().sum()
    assert (tau[w].abs() <= torch.as_tensor(robot.EFFORT_LIMIT) + 1e-5).all()


def test_per_world_mass_lowers_stance(sim):
    n = sim.num_worlds
    trunk = sim.body_index("trunk")
    heavy, light = 3, 6
    sim.body_mass[heavy, trunk] += 3.0  # a payload
    sim.body_mass[light, trunk] -= 2.0
    sim.notify_model_changed("body")
    run(sim, 2.0)
    z = sim.root_pose[:, 2]
    others = [i for i in range(n) if i not in (heavy, light)]
    assert torch.equal(z[others], z[others[:1]].expand(len(others)))
    # Kp 20 is soft: +3 kg sinks the trunk ~18 mm, -2 kg lifts it ~11 mm
    assert z[heavy] < z[0] - 0.01, (z[heavy], z[0])
    assert z[light] > z[0] + 0.005, (z[light], z[0])
    fz = sim.contact_forces[:, :, 2].sum(1)
    assert abs(fz[heavy] - (robot.TOTAL_MASS + 3.0) * G) < 0.05 * (robot.TOTAL_MASS + 3.0) * G
    assert abs(fz[light] - (robot.TOTAL_MASS - 2.0) * G) < 0.05 * (robot.TOTAL_MASS - 2.0) * G


def test_external_wrench_impulse(sim):
    n, w = sim.num_worlds, 4
    pose = torch.as_tensor(robot.default_root_pose("quadruped")).repeat(n, 1)
    pose[:, 2] = 2.0  # in the air: no ground friction eats the impulse
    sim.reset(torch.ones(n, dtype=torch.bool), root_pose=pose)

    def momentum():
        return (sim.body_mass[..., None] * sim.body_qd[..., :3]).sum(1)  # body_qd linear part is the COM velocity

    p0 = momentum()
    sim.ext_wrench[w, 0] = 100.0
    steps = int(round(0.1 / sim.dt))
    run(sim, steps * sim.dt)
    sim.ext_wrench.zero_()
    dp = momentum() - p0
    t = steps * sim.dt
    m = float(sim.body_mass[0].sum())
    assert dp[w, 0].item() == pytest.approx(100.0 * t, rel=0.02)  # 10 N s
    # float32 and the implicit integrator conserve momentum only to ~1e-3 N s while the legs move
    assert dp[[i for i in range(n) if i != w], 0].abs().max() < 0.02
    assert dp[:, 2].numpy() == pytest.approx(np.full(n, -m * G * t), rel=0.02)  # gravity only
    assert dp[:, 1].abs().max() < 0.02


@pytest.mark.parametrize(
    "overrides, exc, match",
    [
        ({"num_worlds": 0}, ValueError, "num_worlds"),
        ({"num_worlds": -3}, ValueError, "num_worlds"),
        ({"device": "tpu"}, ValueError, "tpu"),
        ({"model_file": "/nonexistent/a1.xml"}, FileNotFoundError, "does not exist"),
        ({"collide_interval": 0}, ValueError, "collide_interval"),
        ({"kd": float("nan")}, ValueError, "SimCfg.kd must be a finite number >= 0, got nan"),
        ({"sim_dt": float("inf")}, ValueError, "SimCfg.sim_dt"),
        ({"ground_friction": -1.0}, ValueError, "SimCfg.ground_friction"),
        ({"mesh_contact_cluster_deg": 95.0}, ValueError, r"mesh_contact_cluster_deg must be .* in \(0, 90\]"),
    ],
)
def test_bad_config_raises(overrides, exc, match):
    with pytest.raises(exc, match=match):
        Simulator(SimCfg(**{"num_worlds": 2, **overrides}))


def test_unparsable_model_file_raises(tmp_path):
    bad = tmp_path / "broken.xml"
    bad.write_text("<mujoco><worldbody><body name='trunk'>")  # truncated XML
    with pytest.raises(ValueError, match="could not parse"):
        Simulator(SimCfg(num_worlds=2, model_file=str(bad)))


def test_bad_targets_raise(sim):
    n = sim.num_worlds
    before = sim.joint_targets.clone()
    with pytest.raises(ValueError, match="shape"):
        sim.set_targets(torch.zeros(n, 11))
    with pytest.raises(ValueError, match="shape"):
        sim.set_targets(np.zeros((n + 1, 12), np.float32))
    with pytest.raises(TypeError, match="floating"):
        sim.set_targets(torch.zeros(n, 12, dtype=torch.int64))
    with pytest.raises(TypeError):
        sim.set_targets([[0.0] * 12] * n)
    with pytest.raises(TypeError, match="bool"):
        sim.reset(torch.ones(n))
    assert torch.equal(sim.joint_targets, before)  # nothing was written


def test_graph_and_eager_agree(sim):
    eager = Simulator(SimCfg(num_worlds=2, device="cpu", pose="quadruped", use_graph=False))
    pose, rv, jp, jv = random_states(2, seed=7)
    targets = torch.as_tensor(robot.QUAD_JOINT_POS) + 0.2 * randn((2, 12), 8)
    mask = torch.zeros(sim.num_worlds, dtype=torch.bool)
    mask[:2] = True
    full = lambda x: torch.cat([x, x[:1].repeat(sim.num_worlds - 2, 1)])  # noqa: E731
    sim.reset(mask, full(pose), full(rv), full(jp), full(jv))
    sim.set_targets(full(targets))
    eager.reset(torch.ones(2, dtype=torch.bool), pose, rv, jp, jv)
    eager.set_targets(targets)
    for _ in range(10):
        sim.step()
        eager.step()
    wp.synchronize()
    assert sim.cfg.use_graph and sim._graph is not None and eager._graph is None
    torch.testing.assert_close(sim.joint_q[:2], eager.joint_q, atol=1e-5, rtol=0)
    torch.testing.assert_close(sim.joint_qd[:2], eager.joint_qd, atol=1e-3, rtol=0)
    torch.testing.assert_close(sim.body_q[:2], eager.body_q, atol=1e-5, rtol=0)


def test_collide_interval_sets_collision_passes():
    """SimCfg.collide_interval k: Newton's collision runs every k-th of the 4 substeps; the standing robot settles
    where it does with a pass every substep (the solver moves the reused contacts with the bodies)."""
    z = {}
    for interval, passes in ((1, 4), (2, 2), (4, 1)):
        s = Simulator(SimCfg(num_worlds=2, device="cpu", pose="quadruped", use_graph=False, collide_interval=interval))
        calls = []
        collide = s._pipeline.collide
        s._pipeline.collide = lambda *a, c=collide, n=calls, **k: (n.append(1), c(*a, **k))
        for _ in range(25):
            s.step()
        assert len(calls) == 25 * passes, interval
        z[interval] = s.root_pose[:, 2].numpy().copy()
    assert z[1].min() > 0.2, z
    for interval in (2, 4):
        np.testing.assert_allclose(z[interval], z[1], atol=2e-3, err_msg=f"collide_interval {interval}")


def test_mujoco_model_has_no_idle_parts(sim):
    """MuJoCo gets no part that would only run kernels: no inactive root weld (nothing here switches the root to
    kinematic), no motors (the PD torques arrive as generalized forces; a1.xml keeps its motors for MuJoCo C), no
    sites (no sensor)."""
    m = sim.solver.mjw_model
    assert m.neq == 0, f"neq {m.neq}, eq_type {m.eq_type.numpy()}"
    assert m.nu == 0, f"nu {m.nu}: the model file's motors reached MuJoCo"
    assert m.nsite == 0, f"nsite {m.nsite}: no MuJoCo sensor reads the sites"
    assert m.nv == 18 and m.nbody == 18, (m.nv, m.nbody)
    # no joint has damping, springs or friction loss, so a1.xml switches those passive kernels off
    import mujoco_warp as mjw

    off = mjw.DisableBit.FRICTIONLOSS | mjw.DisableBit.SPRING | mjw.DisableBit.DAMPER
    assert m.opt.disableflags & off == off, m.opt.disableflags
    assert not m.dof_damping.numpy().any() and not m.dof_frictionloss.numpy().any()


def _missing_cuda_device() -> str:
    """A CUDA device name this machine does not have (cuda:0 on a CPU-only machine)."""
    return f"cuda:{torch.cuda.device_count() if torch.cuda.is_available() else 0}"


@pytest.mark.parametrize("device, match", [
    (_missing_cuda_device(), "is not available|torch does not"),
    ("gpu", "is not a device"),
    ("cuda:x", "is not a device"),
    (0, "must be a string"),
])
def test_a_bad_device_is_one_error_naming_the_value(device, match):
    """A device this machine lacks (the README's cuda:0 on a CPU box) or a misspelt one: a ValueError naming the
    field and the value, raised before the model is built."""
    with pytest.raises(ValueError, match=f"SimCfg.device.*({match})") as e:
        Simulator(SimCfg(num_worlds=1, device=device))
    assert repr(device) in str(e.value) and "\n" not in str(e.value)


def test_gains_are_the_nominal_gains_times_the_factors_written(sim):
    """write_gains, the one writer of kp/kd: SimCfg.kp, kd times each masked world's factors; other worlds keep
    theirs."""
    n = sim.num_worlds
    try:
        mask = torch.zeros(n, dtype=torch.bool)
        mask[[1, 3]] = True
        factors = torch.tensor([[0.8, 1.2]], dtype=torch.float32).repeat(n, 1)
        before = sim.kp.clone()
        sim.write_gains(wp.from_torch(mask), wp.from_torch(factors))
        np.testing.assert_allclose(sim.kp[mask].numpy(), np.float32(sim.cfg.kp) * np.float32(0.8), rtol=0)
        np.testing.assert_allclose(sim.kd[mask].numpy(), np.float32(sim.cfg.kd) * np.float32(1.2), rtol=0)
        assert torch.equal(sim.kp[~mask], before[~mask])
    finally:
        sim.kp.fill_(sim.cfg.kp)
        sim.kd.fill_(sim.cfg.kd)


def test_state_views_are_the_state_kernels_read(sim):
    """The public Warp views the env's kernels read are state_0's own memory, shaped per world, and the solver
    state lists the MuJoCo fields a checkpoint needs."""
    n = sim.num_worlds
    assert sim.joint_q_wp.shape == (n, robot.NUM_JOINT_COORDS) and sim.joint_qd_wp.shape == (n, robot.NUM_DOFS)
    assert sim.joint_q_wp.ptr == sim.state_0.joint_q.ptr and sim.joint_qd_wp.ptr == sim.state_0.joint_qd.ptr
    assert np.array_equal(sim.joint_q_wp.numpy(), sim.joint_q.numpy())
    state = sim.solver_state()
    assert {"qpos", "qvel", "qacc_warmstart"} <= set(state) <= set(sim.SOLVER_STATE_FIELDS)
    assert all(v is getattr(sim.solver.mjw_data, k) for k, v in state.items())
