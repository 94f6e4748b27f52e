"""BipedEnv domain randomization: sampled values stay in their ranges, the model arrays agree with the factors,
and the values reach the physics (payload -> contact force sum and stance, friction -> sliding, restitution ->
bounce). Properties are set by the env's own reset path: the sampling ranges are narrowed for a group of worlds
and those worlds are made to time out."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
import warp as wp
from test_env import BIPED_R, pose, rot_x, stage

from warp_biped import robot
from warp_biped.config import EnvCfg, NoiseCfg, RandomizationCfg
from warp_biped.env import BipedEnv

torch.set_num_threads(1)
wp.config.quiet = True

N = 8
G0, G1 = [0, 1, 2, 3], [4, 5, 6, 7]
RANGE_KEYS = (
    "mass_lo",
    "mass_hi",
    "pay_lo",
    "pay_hi",
    "offset",
    "fr_lo",
    "fr_hi",
    "re_lo",
    "re_hi",
    "kp_lo",
    "kp_hi",
    "kd_lo",
    "kd_hi",
)
NEUTRAL = dict(
    mass_lo=1,
    mass_hi=1,
    pay_lo=0,
    pay_hi=0,
    offset=0,
    fr_lo=1,
    fr_hi=1,
    re_lo=0,
    re_hi=0,
    kp_lo=1,
    kp_hi=1,
    kd_lo=1,
    kd_hi=1,
)


@pytest.fixture(scope="module")
def env():
    # robots dropped on their backs must rest on the trunk here: every shape collides (not the default "feet")
    cfg = EnvCfg(
        num_envs=N, seed=11, noise=NoiseCfg(enabled=False), randomization=RandomizationCfg(inertia_update_interval=1),
        terrain_contacts="all",
    )
    e = BipedEnv(cfg)
    e._ranges_default = wp.to_torch(e.rand_ranges_wp).clone()
    yield e


@pytest.fixture
def renv(env):
    yield env
    wp.to_torch(env.rand_ranges_wp).copy_(env._ranges_default)
    env.reset()


def reset_group(env, ids, **ranges):
    """Resets worlds `ids` through the env's step (a time-out) with the sampling ranges `ranges` (others neutral)."""
    vals = dict(NEUTRAL, **ranges)
    wp.to_torch(env.rand_ranges_wp).copy_(torch.tensor([float(vals[k]) for k in RANGE_KEYS]))
    el = env.episode_length_buf.clone()
    el[ids] = env.max_episode_length - 1
    env.episode_length_buf = el
    _, _, done, _ = env.step(torch.zeros(N, 12))
    assert done[ids].all()


def hold_physics(env, poses, q, steps, root_vel=None):
    """Stages `poses`, holds joint targets q under the sim's (randomized) gains, steps the sim only; returns
    the per-step trunk positions, root velocities and contact-force sums (steps, N, ...)."""
    stage(env, poses, q, root_vel=root_vel)
    env.sim.set_targets(np.asarray(q, np.float32))
    env.sim.ext_wrench.zero_()
    pos, vel, fsum = [], [], []
    for _ in range(steps):
        env.sim.step()
        pos.append(env.sim.root_pose[:, :3].numpy().copy())
        vel.append(env.sim.root_vel.numpy().copy())
        fsum.append(env.sim.contact_forces.numpy().sum(1))
    return np.array(pos), np.array(vel), np.array(fsum)


def dampratio(e):
    e = np.clip(e, 1e-4, 0.9999)
    return -np.log(e) / np.sqrt(np.pi**2 + np.log(e) ** 2)


def test_sampled_values_in_ranges_and_consistent_with_the_model(env):
    r = env.cfg.randomization
    nb, sh = env.sim.bodies_per_world, env.sim.shapes_per_world
    m0 = env.nominal_mass_wp.numpy().astype(np.float64)
    c0 = env.nominal_com_wp.numpy().astype(np.float64)
    i0 = env.nominal_inertia_wp.numpy().astype(np.float64)
    assert abs(m0.sum() - robot.TOTAL_MASS) < 1e-3
    seen = {k: [] for k in ("friction", "restitution", "payload", "mass", "kp")}
    for _ in range(3):
        env.reset()
        env.step(torch.zeros(N, 12))  # hands the new masses to MuJoCo (inertia_update_interval = 1)
        mu, e = env.friction.numpy(), env.restitution.numpy()
        pm, po = env.payload.numpy(), wp.to_torch(env.payload_offset_wp).numpy()
        mf, gf = env.mass_factors.numpy().astype(np.float64), env.gain_factors.numpy()
        assert np.all((mu >= r.friction[0]) & (mu <= r.friction[1]))
        assert np.all((e >= r.restitution[0]) & (e <= r.restitution[1]))
        assert np.all((pm >= r.payload[0]) & (pm <= r.payload[1]))
        assert np.all(np.abs(po) <= r.payload_offset)
        assert np.all((mf >= r.link_mass[0]) & (mf <= r.link_mass[1]))
        assert np.all((gf[:, 0] >= r.kp_factor[0]) & (gf[:, 0] <= r.kp_factor[1]))
        assert np.all((gf[:, 1] >= r.kd_factor[0]) & (gf[:, 1] <= r.kd_factor[1]))
        for k, v in (("friction", mu), ("restitution", e), ("payload", pm), ("mass", mf), ("kp", gf[:, 0])):
            seen[k].append(v)
        # PD gains, friction and contact damping of every shape of the world
        np.testing.assert_allclose(env.sim.kp.numpy(), env.cfg.kp * gf[:, :1].repeat(12, 1), rtol=1e-6)
        np.testing.assert_allclose(env.sim.kd.numpy(), env.cfg.kd * gf[:, 1:].repeat(12, 1), rtol=1e-6)
        np.testing.assert_allclose(env.sim.shape_friction.numpy(), mu[:, None].repeat(sh, 1), rtol=1e-6)
        solref = wp.to_torch(env.sim.model.mujoco.solref)[: N * sh].view(N, sh, 2).numpy().astype(np.float64)
        assert np.all(solref < 0), "direct form (-stiffness, -damping)"
        z = -solref[..., 1] / (2 * np.sqrt(-solref[..., 0]))  # damping ratio of the contact spring
        np.testing.assert_allclose(z, dampratio(e)[:, None].repeat(sh, 1), rtol=1e-3, atol=1e-5)
        geom_solref = env.sim.solver.mjw_model.geom_solref.numpy()  # what MuJoCo uses
        for w in range(N):
            assert any(np.allclose(g, solref[w, 0], rtol=1e-5) for g in geom_solref[w]), "solref reached MuJoCo"
        # body masses, COM and inertia from the factors and the payload (parallel-axis theorem)
        mass = env.sim.body_mass.numpy().astype(np.float64)
        com = env.sim.body_com.numpy().astype(np.float64)
        inertia = env.sim.body_inertia.numpy().astype(np.float64)
        np.testing.assert_allclose(mass[:, 1:], m0[None, 1:] * mf[:, 1:], rtol=1e-5)
        np.testing.assert_allclose(inertia[:, 1:], i0[None, 1:] * mf[:, 1:, None, None], rtol=1e-5, atol=1e-9)
        mt = m0[0] * mf[:, 0]
        np.testing.assert_allclose(mass[:, 0], mt + pm, rtol=1e-5)
        cn = (c0[0] * mt[:, None] + po * pm[:, None]) / (mt + pm)[:, None]
        np.testing.assert_allclose(com[:, 0], cn, atol=1e-6)
        np.testing.assert_allclose(com[:, 1:], np.broadcast_to(c0[1:], (N, nb - 1, 3)), atol=1e-7)
        eye = np.eye(3)
        for w in range(N):
            d1, d2 = c0[0] - cn[w], po[w] - cn[w]
            ref = (
                i0[0] * mf[w, 0]
                + mt[w] * (d1 @ d1 * eye - np.outer(d1, d1))
                + pm[w] * (d2 @ d2 * eye - np.outer(d2, d2))
            )
            np.testing.assert_allclose(inertia[w, 0], ref, rtol=1e-4, atol=1e-7)
        mj_mass = env.sim.solver.mjw_model.body_mass.numpy()[:, 1 : nb + 1]
        np.testing.assert_allclose(mj_mass, mass, rtol=1e-5)
    for k, v in seen.items():
        assert np.std(np.concatenate([np.ravel(x) for x in v])) > 0.02, f"{k} is not randomized"


def test_payload_adds_mg_to_the_contact_forces_and_lowers_the_stance(renv):
    env = renv
    reset_group(env, G0, pay_lo=0.0, pay_hi=0.0)
    reset_group(env, G1, pay_lo=3.0, pay_hi=3.0)
    env.step(torch.zeros(N, 12))  # MuJoCo gets the masses
    assert np.allclose(env.payload.numpy(), [0] * 4 + [3] * 4)
    env.sim.kp.fill_(60.0)
    env.sim.kd.fill_(1.5)
    q = np.tile(robot.default_joint_pos("quadruped"), (N, 1))
    pos, _, fsum = hold_physics(env, [pose(robot.QUAD_BASE_HEIGHT, np.eye(3))] * N, q, 40)
    fz = fsum[-10:, :, 2].mean(0)  # settled: the ground carries the weight
    total = env.sim.body_mass.numpy().sum(1)
    np.testing.assert_allclose(fz, total * 9.81, rtol=0.03)
    np.testing.assert_allclose(fz[G1].mean() - fz[G0].mean(), 3.0 * 9.81, rtol=0.1)
    z = pos[-10:, :, 2].mean(0)
    assert z[G1].max() < z[G0].min(), f"heavier robots stand lower: {z}"


def test_friction_changes_sliding(renv):
    env = renv
    reset_group(env, G0, fr_lo=0.05, fr_hi=0.05)
    reset_group(env, G1, fr_lo=2.0, fr_hi=2.0)
    assert np.allclose(env.friction.numpy(), [0.05] * 4 + [2.0] * 4)
    q = np.tile(robot.default_joint_pos("quadruped"), (N, 1))
    v0 = np.tile([0.0, 0.6, 0.0, 0.0, 0.0, 0.0], (N, 1))  # sideways
    env.sim.kp.fill_(60.0)
    pos, _, _ = hold_physics(env, [pose(robot.QUAD_BASE_HEIGHT, np.eye(3))] * N, q, 25, root_vel=v0)
    dy = np.abs(pos[-1, :, 1] - pos[0, :, 1])
    assert dy[G0].min() > 3 * dy[G1].max(), f"low friction slides farther: {dy}"
    assert dy[G0].min() > 0.15


@pytest.fixture(scope="module")
def mesh_env():
    """The same robots on one flat tile of the terrain mesh (triangles instead of a plane)."""
    cfg = EnvCfg(num_envs=N, seed=11, noise=NoiseCfg(enabled=False), terrain="flat", terrain_rows=1, terrain_cols=1,
                 randomization=RandomizationCfg(inertia_update_interval=1), terrain_contacts="all")
    yield BipedEnv(cfg)


@pytest.mark.parametrize("ground", ["plane", "mesh"])
def test_restitution_changes_bounce(request, ground):
    """Dropped on its back from 0.4 m: the rebound speed grows with the restitution, on the MuJoCo plane and on
    the terrain mesh alike (the restitution -> contact damping mapping must reach both contact paths)."""
    env = request.getfixturevalue("renv" if ground == "plane" else "mesh_env")
    reset_group(env, G0, re_lo=0.0, re_hi=0.0)
    reset_group(env, G1, re_lo=1.0, re_hi=1.0)
    assert np.allclose(env.restitution.numpy(), [0] * 4 + [1] * 4)
    q = np.tile(robot.default_joint_pos("quadruped"), (N, 1))
    pos, vel, _ = hold_physics(env, [pose(0.4, rot_x(math.pi))] * N, q, 30)
    impact = math.sqrt(2 * 9.81 * (0.4 - 0.06))
    rebound = vel[4:, :, 2].max(0)  # upward speed after the impact
    assert rebound[G1].min() > 0.5 * impact, rebound
    assert rebound[G0].max() < 0.25 * impact, rebound
    apex = pos[15:, :, 2].max(0)  # bounce height after the impact
    assert apex[G1].min() > apex[G0].max() + 0.1
    assert np.isfinite(pos).all() and np.abs(vel).max() < 20.0


def test_high_friction_does_not_soften_the_ground(renv):
    """Standing on its rear feet at the top of the friction range, the feet rest on the ground as they do at a
    moderate friction (sphere radius 0.02 m, a few mm of contact softness). With MuJoCo's pyramidal cone the normal
    softens with friction^2: at 2.75 the feet sank 30 mm and the calves touched the ground (hence elliptic cones)."""
    env = renv
    reset_group(env, G0, fr_lo=0.5, fr_hi=0.5, re_lo=0.0, re_hi=0.0)
    reset_group(env, G1, fr_lo=2.75, fr_hi=2.75, re_lo=0.0, re_hi=0.0)
    q = np.tile(robot.default_joint_pos("biped"), (N, 1))
    stage(env, [pose(robot.BIPED_BASE_HEIGHT, BIPED_R)] * N, q)
    env.sim.set_targets(np.asarray(q, np.float32))
    env.sim.ext_wrench.zero_()
    env.sim.kp.fill_(80.0)
    foot_z = []
    for _ in range(40):
        env.sim.step()
        foot_z.append(env.sim.body_q[:, [12, 16], 2].numpy().copy())
    foot_z = np.array(foot_z)
    assert foot_z.min() > 0.014, f"feet sank: lowest foot centre {foot_z.min():.4f} m"
    settled = foot_z[-10:].mean((0, 2))
    assert abs(settled[G1].mean() - settled[G0].mean()) < 0.002, settled


def _force_push_run(fraction, steps=100, edit_after_construction=False, **overrides):
    """External force (N) and point (trunk frame, m) the privileged observation reports per step, (steps, N, 3)
    each, under random force pushes every 0.1-0.3 s (no velocity kicks), zero actions on the plane. With
    edit_after_construction the env is built without disturbances and the config edited before the first reset."""
    r = RandomizationCfg(push_interval=(0.1, 0.3), push_vel_xy=0.0, push_force=(40.0, 80.0),
                         push_force_fraction=fraction, push_force_duration=(0.04, 0.1), push_force_point=0.05)
    r = dataclasses.replace(r, **overrides)
    built = dataclasses.replace(r, push_force=(0.0, 0.0), push_interval=(8.0, 15.0)) if edit_after_construction else r
    # zero actions: the robots fall, and resets cut pushes short; the push-rate bounds below were set with every
    # shape colliding (feet-only contacts end the falls at other steps: 14 % of world-steps pushed, not >= 15 %)
    env = BipedEnv(EnvCfg(num_envs=N, seed=5, noise=NoiseCfg(enabled=False), randomization=built,
                          terrain_contacts="all"))
    env.cfg.randomization = r  # a no-op unless edit_after_construction: the kernels read the values from the device
    env.reset()
    from warp_biped.kernels.randomization import DISTURBANCE_PARAMS

    assert env.disturb_wp.shape[0] == len(DISTURBANCE_PARAMS)
    force, point = [], []
    for _ in range(steps):
        obs, _, _, _ = env.step(torch.zeros(N, 12))
        priv = obs["privileged"]
        force.append(100.0 * priv[:, 14:17].numpy().copy())  # the layout scales it by 0.01
        point.append(priv[:, 17:20].numpy().copy())
    return np.array(force), np.array(point)


def test_random_force_pushes_reach_the_privileged_observation():
    """Training's force pushes: horizontal, their size in push_force, their point in the box, seen by the
    privileged observation (before, its external-force entries were zero all through training); none when
    push_force_fraction is 0 (velocity kicks only)."""
    force, point = _force_push_run(1.0, edit_after_construction=True)
    mag = np.linalg.norm(force, axis=-1)
    on = mag > 0
    # events every 5-15 steps lasting 2-5 steps: a fifth to a half of the world-steps carry a push
    assert 0.15 < on.mean() < 0.6, on.mean()
    assert np.all((mag[on] > 40.0 - 1e-3) & (mag[on] < 80.0 + 1e-3)), (mag[on].min(), mag[on].max())
    np.testing.assert_allclose(force[..., 2], 0.0, atol=1e-6)
    assert np.abs(point).max() <= 0.05 + 1e-6 and np.abs(point[on]).max() > 0.01
    np.testing.assert_allclose(point[~on], 0.0, atol=1e-7)
    heading = np.arctan2(force[on][:, 1], force[on][:, 0])
    assert np.histogram(heading, bins=4, range=(-np.pi, np.pi))[0].min() > 0  # every quadrant of directions
    force, _ = _force_push_run(0.0, steps=40)
    assert np.all(force == 0.0)


def test_force_pushes_on_their_own_timer():
    """push_force_interval gives force pushes a timer of their own: they come at that rate although no kick event
    would make one (fraction 0), and kick events stay velocity kicks (fraction 1 with a far force timer: none)."""
    force, point = _force_push_run(0.0, push_interval=(50.0, 60.0), push_force_interval=(0.1, 0.3))
    on = np.linalg.norm(force, axis=-1) > 0
    assert 0.15 < on.mean() < 0.6, on.mean()
    assert np.abs(point[on]).max() > 0.01
    force, _ = _force_push_run(1.0, steps=60, push_force_interval=(50.0, 60.0))
    assert np.all(force == 0.0)
    with pytest.raises(ValueError, match="push_force_interval"):
        EnvCfg(randomization=RandomizationCfg(push_force_interval=(0.0, 3.0))).validate()
