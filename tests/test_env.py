"""BipedEnv: observations against numpy references from the sim state, history, noise, terminations, resets,
config validation and an rsl-rl OnPolicyRunner smoke run.

One small plane env (4 worlds, noise off) is shared by the module; tests that stage states put the robot where
they need it (sim.reset) and every test starts from env.reset() where it matters. The numpy helpers at the top
are imported by the other test_env_* modules.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import re

import numpy as np
import pytest
import torch
import warp as wp
from warp_biped.kernels.observations import PRIVILEGED_DIM, PRIVILEGED_LAYOUT
from warp_biped.kernels.rewards import REWARD_TERMS
from warp_biped.kernels.terminations import CAUSE_CONTACT, CAUSE_LOW, CAUSE_TILT

from warp_biped import robot
from warp_biped.config import EnvCfg, NoiseCfg, RandomizationCfg
from warp_biped.env import BipedEnv

torch.set_num_threads(1)
wp.config.quiet = True

N = 4
FEET = (4, 8, 12, 16)  # FR, FL, RR, RL foot bodies
HIPS, THIGHS, CALVES = (1, 5, 9, 13), (2, 6, 10, 14), (3, 7, 11, 15)


# ---------------------------------------------------------------------- numpy references (shared)
def quat_to_mat(q) -> np.ndarray:
    """(..., 4) xyzw -> (..., 3, 3), float64."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - z * w)
    r[..., 0, 2] = 2 * (x * z + y * w)
    r[..., 1, 0] = 2 * (x * y + z * w)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - x * w)
    r[..., 2, 0] = 2 * (x * z - y * w)
    r[..., 2, 1] = 2 * (y * z + x * w)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    """3x3 rotation -> xyzw (for staging poses)."""
    w = math.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    if w > 1e-6:
        x = (r[2, 1] - r[1, 2]) / (4 * w)
        y = (r[0, 2] - r[2, 0]) / (4 * w)
        z = (r[1, 0] - r[0, 1]) / (4 * w)
    else:  # 180 deg turns: axis from the diagonal
        x = math.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2
        y = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 1] + r[1, 0])
        z = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[0, 2] + r[2, 0])
    q = np.array([x, y, z, w])
    return (q / np.linalg.norm(q)).astype(np.float32)


def inv_rotate(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R^T v for batches: r (N, 3, 3), v (N, 3)."""
    return np.einsum("nji,nj->ni", r, v)


def np_state(env) -> dict:
    """The sim state as float64 numpy, plus derived frames."""
    s = env.sim
    pose = s.root_pose.numpy().astype(np.float64)
    r = quat_to_mat(pose[:, 3:7])
    rb = r @ rot_y(math.pi / 2)  # biped frame: trunk turned +90 deg about its own y
    return {
        "pos": pose[:, :3],
        "quat": pose[:, 3:7],
        "R": r,
        "Rb": rb,
        "v": s.root_vel.numpy()[:, :3].astype(np.float64),
        "w": s.root_vel.numpy()[:, 3:].astype(np.float64),
        "q": s.joint_pos.numpy().astype(np.float64),
        "dq": s.joint_vel.numpy().astype(np.float64),
        "body_pos": s.body_q.numpy()[..., :3].astype(np.float64),
        "body_vel": s.body_qd.numpy()[..., :3].astype(np.float64),  # COM linear velocity first
        "F": s.contact_forces.numpy().astype(np.float64),
    }


def ref_base(env, st=None) -> dict:
    st = st or np_state(env)
    n = st["pos"].shape[0]
    return {
        "lin_vel_b": inv_rotate(st["Rb"], st["v"]),
        "ang_vel_b": inv_rotate(st["Rb"], st["w"]),
        "gravity_b": inv_rotate(st["Rb"], np.tile([0.0, 0.0, -1.0], (n, 1))),
    }


def ref_policy(env, last_actions: np.ndarray) -> np.ndarray:
    st = np_state(env)
    b = ref_base(env, st)
    sc = env.cfg.obs_scales
    cmd = env.commands.numpy().astype(np.float64)
    q0 = robot.default_joint_pos("biped").astype(np.float64)
    out = np.concatenate(
        [
            b["lin_vel_b"] * sc.lin_vel,
            b["ang_vel_b"] * sc.ang_vel,
            b["gravity_b"],
            cmd * np.array([sc.lin_vel, sc.lin_vel, sc.ang_vel]),
            (st["q"] - q0) * sc.joint_pos,
            st["dq"] * sc.joint_vel,
            last_actions,
        ],
        axis=1,
    )
    return np.clip(out, -sc.clip, sc.clip)


def ref_privileged(env, ext_force: np.ndarray, ext_point: np.ndarray, reset: np.ndarray) -> np.ndarray:
    """From the table PRIVILEGED_LAYOUT; ext_force / ext_point (N, 3) what was pushed, reset (N,) bool."""
    st = np_state(env)
    n = st["pos"].shape[0]
    f = st["F"]
    live = (~reset).astype(np.float64)[:, None]
    thr = env.cfg.termination.contact_force
    touching = lambda bodies: (np.linalg.norm(f[:, list(bodies)], axis=-1) > thr).astype(np.float64)  # noqa: E731
    mf = env.mass_factors.numpy().astype(np.float64)
    gains = env.gain_factors.numpy().astype(np.float64)
    parts = {
        "ground_friction": env.friction.numpy()[:, None],
        "ground_restitution": env.restitution.numpy()[:, None],
        "foot_contact_forces": 0.01 * f[:, list(FEET)].reshape(n, 12) * live,
        "external_force": 0.01 * ext_force * live,
        "external_force_point": ext_point * live,
        "collision_states": np.concatenate([touching((0,)), touching(HIPS), touching(THIGHS), touching(CALVES)], axis=1)
        * live,
        "payload_mass": env.payload.numpy()[:, None],
        "payload_offset": wp.to_torch(env.payload_offset_wp).numpy(),
        "trunk_mass_factor": mf[:, :1],
        "leg_mass_factor": mf[:, 1:].mean(axis=1, keepdims=True),
        "kp_factor": gains[:, :1],
        "kd_factor": gains[:, 1:],
        "base_lin_vel_true": ref_base(env, st)["lin_vel_b"] * env.cfg.obs_scales.lin_vel,
        "base_height": st["pos"][:, 2:3],  # plane at z = 0
    }
    out = np.full((n, PRIVILEGED_DIM), np.nan)
    for name, start, size in PRIVILEGED_LAYOUT:
        out[:, start : start + size] = parts[name]
    return out


def ref_amp(env, ground: np.ndarray | float = 0.0) -> np.ndarray:
    """The 31-dim AMP state, from kernels/amp_frames' documented layout, in numpy."""
    st = np_state(env)
    r, p, v = st["R"], st["pos"], st["v"]
    w_b = inv_rotate(r, st["w"])
    cols = [st["q"][:, 6:12], st["dq"][:, 6:12]]
    pf = [inv_rotate(r, st["body_pos"][:, b] - p) for b in (12, 16)]
    vf = [inv_rotate(r, st["body_vel"][:, b] - v) - np.cross(w_b, pb) for b, pb in zip((12, 16), pf, strict=True)]
    cols += pf + vf + [inv_rotate(r, v), w_b, (p[:, 2] - ground)[:, None]]
    return np.concatenate(cols, axis=1)


def stage(env, root_pose, joint_pos, root_vel=None, joint_vel=None) -> None:
    """Writes states into every world (the env's episode buffers are left as they are)."""
    n = env.num_envs
    env.sim.reset(
        torch.ones(n, dtype=torch.bool),
        root_pose=torch.as_tensor(np.asarray(root_pose, np.float32)),
        root_vel=None if root_vel is None else torch.as_tensor(np.asarray(root_vel, np.float32)),
        joint_pos=torch.as_tensor(np.asarray(joint_pos, np.float32)),
        joint_vel=None if joint_vel is None else torch.as_tensor(np.asarray(joint_vel, np.float32)),
    )


def pose(z: float, rot: np.ndarray, x: float = 0.0, y: float = 0.0) -> np.ndarray:
    return np.concatenate([[x, y, z], mat_to_quat(rot)]).astype(np.float32)


BIPED_R = quat_to_mat(robot.BIPED_BASE_QUAT)


def random_actions(gen: torch.Generator, n: int, scale: float = 0.5) -> torch.Tensor:
    return (torch.rand(n, 12, generator=gen) * 2 - 1) * scale


# ---------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def env():
    e = BipedEnv(EnvCfg(num_envs=N, seed=3, noise=NoiseCfg(enabled=False)))
    yield e


@pytest.fixture(scope="module")
def env_all():
    """The same env with every robot shape colliding (EnvCfg.terrain_contacts "all"; the default, "feet", finds
    the limbs' ground contacts geometrically)."""
    yield BipedEnv(EnvCfg(num_envs=N, seed=3, noise=NoiseCfg(enabled=False), terrain_contacts="all"))


@pytest.fixture(params=["feet", "all"])
def either_env(request):
    return request.getfixturevalue("env" if request.param == "feet" else "env_all")


def close(a, b, atol=2e-5, rtol=1e-4):
    a = a.numpy() if isinstance(a, torch.Tensor) else np.asarray(a)
    np.testing.assert_allclose(a, b, atol=atol, rtol=rtol)


# ---------------------------------------------------------------------- observations
def test_initial_state_biped_frame_upright_and_commands_sampled(env):
    env.reset()
    # the biped stance: trunk pitched -90 deg, so the biped frame is world-aligned up to yaw
    close(env.projected_gravity, np.tile([0.0, 0.0, -1.0], (N, 1)), atol=1e-5)
    close(env.obs_buf["policy"][:, 6:9], np.tile([0.0, 0.0, -1.0], (N, 1)), atol=1e-5)
    c = env.cfg.commands
    cmd = env.commands.numpy()
    assert np.all((cmd[:, 2] >= c.ang_vel_yaw[0]) & (cmd[:, 2] <= c.ang_vel_yaw[1]))
    assert np.abs(cmd[:, 2]).max() > 0  # commands are sampled at reset, not left at zero
    planar = np.linalg.norm(cmd[:, :2], axis=1)
    assert np.all((planar == 0) | (planar >= c.zero_below))


def test_policy_obs_matches_numpy(env):
    env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):
        a = random_actions(gen, N)
        obs, _, done, _ = env.step(a)
        last = np.where(done.numpy()[:, None], 0.0, a.numpy())
        close(obs["policy"], ref_policy(env, last))
        close(env.base_lin_vel, ref_base(env)["lin_vel_b"])


def test_height_scan_on_plane(env):
    env.reset()
    env.step(torch.zeros(N, 12))
    z = env.sim.root_pose[:, 2].numpy()
    expected = np.clip(z - env.cfg.height_scan_offset, -1.0, 1.0)[:, None] * np.ones((1, 187))
    assert env.obs_buf["height_scan"].shape == (N, 187)
    close(env.obs_buf["height_scan"], expected, atol=1e-5)
    saved = env.cfg.obs_scales.height_scan
    try:  # ObsScalesCfg.height_scan scales the clipped scan (it was once a field the kernels never read)
        env.cfg.obs_scales.height_scan = 2.5
        env.step(torch.zeros(N, 12))
        z = env.sim.root_pose[:, 2].numpy()
        scaled = 2.5 * np.clip(z - env.cfg.height_scan_offset, -1.0, 1.0)[:, None] * np.ones((1, 187))
        close(env.obs_buf["height_scan"], scaled, atol=1e-5)
    finally:
        env.cfg.obs_scales.height_scan = saved


def test_privileged_obs_matches_numpy_with_push(env):
    env.reset()
    force, point = (30.0, -20.0, 10.0), (0.05, 0.0, 0.1)
    env.push([1], force=force, duration=0.1, point=point)
    obs, _, done, _ = env.step(torch.zeros(N, 12))
    ext_f = np.zeros((N, 3))
    ext_p = np.zeros((N, 3))
    ext_f[1], ext_p[1] = force, point
    priv = obs["privileged"].numpy()
    close(priv, ref_privileged(env, ext_f, ext_p, done.numpy()), atol=1e-5)
    assert not done[1]
    close(priv[1, 14:20], np.r_[0.01 * np.array(force), point], atol=1e-6)
    # the randomized values are the ones the physics has
    close(priv[:, 0], env.sim.shape_friction[:, 0].numpy())
    close(priv[:, 39], env.sim.kp[:, 0].numpy() / env.cfg.kp, atol=1e-6)


def test_privileged_collision_states_on_staged_contacts(either_env):
    """Quadruped standing (4 feet), upside down on the trunk, biped standing: rows follow PRIVILEGED_LAYOUT."""
    env = either_env  # the feet alone colliding (the default), and all shapes
    env.reset()
    quad_q = robot.default_joint_pos("quadruped")
    biped_q = robot.default_joint_pos("biped")
    upside = rot_x(math.pi)
    poses = [
        pose(robot.QUAD_BASE_HEIGHT - 0.002, np.eye(3)),
        pose(0.055, upside),
        pose(robot.BIPED_BASE_HEIGHT - 0.002, BIPED_R),
        pose(1.0, BIPED_R),
    ]
    stage(env, poses, [quad_q, quad_q, biped_q, biped_q])
    env.sim.set_targets(np.stack([quad_q, quad_q, biped_q, biped_q]))  # hold the staged poses
    env.sim.ext_wrench.zero_()  # stepping the sim directly: no pre-physics pass clears an old push
    wp.to_torch(env.ext_point_wp).zero_()
    for _ in range(3):  # let the rear feet settle onto the ground
        env.sim.step()
    env._compute_observations()  # observations of this state (no world is in the reset mask)
    priv = env.obs_buf["privileged"].numpy()
    close(priv, ref_privileged(env, np.zeros((N, 3)), np.zeros((N, 3)), np.zeros(N, bool)), atol=1e-5)
    f = env.sim.contact_forces.numpy()
    assert np.all(f[0, list(FEET), 2] > 1.0), "quadruped stance: all four feet carry load"
    assert priv[1, 20] == 1.0, "upside-down trunk on the ground: trunk collision state"
    assert np.all(priv[3, 2:14] == 0) and np.all(priv[3, 20:33] == 0), "robot in the air touches nothing"
    assert np.all(priv[2, 20:33] == 0) and np.all(np.abs(priv[2, 2:8]) < 1e-9) and priv[2, 8:14].any()


def test_amp_obs_and_next_state_before_reset(env):
    env.reset()
    gen = torch.Generator().manual_seed(1)
    env.step(random_actions(gen, N))
    z_before = env.sim.root_pose[:, 2].clone()
    env.episode_length_buf = torch.tensor([env.max_episode_length - 1, 0, 0, 0], dtype=torch.int32)
    obs, _, done, extras = env.step(random_actions(gen, N))
    assert done[0] and extras["time_outs"][0] == 1
    close(obs["amp"], ref_amp(env), atol=3e-5)
    live = ~done
    assert torch.equal(extras["amp_obs_next"][live], obs["amp"][live])
    # the reset world's s_{t+1} is its terminal state, not the new episode's first state
    assert not torch.allclose(extras["amp_obs_next"][0], obs["amp"][0])
    assert abs(float(extras["amp_obs_next"][0, 30]) - float(z_before[0])) < 0.05


def test_history_newest_last_cleared_per_env(env):
    env.reset()
    h = env.obs_buf["history"]
    assert h.shape == (N, 45, 48)
    assert torch.all(h[:, :-1] == 0) and torch.equal(h[:, -1], env.obs_buf["policy"])
    gen = torch.Generator().manual_seed(2)
    seen = [env.obs_buf["policy"].clone()]
    for _ in range(3):
        env.step(random_actions(gen, N))
        seen.append(env.obs_buf["policy"].clone())
    assert torch.equal(h[:, -4:], torch.stack(seen, dim=1))
    before = h.clone()
    env.episode_length_buf = torch.tensor([0, env.max_episode_length - 1, 0, 0], dtype=torch.int32)
    _, _, done, _ = env.step(random_actions(gen, N))
    assert done.tolist() == [False, True, False, False]
    assert torch.all(h[1, :-1] == 0) and torch.equal(h[1, -1], env.obs_buf["policy"][1])
    keep = torch.tensor([0, 2, 3])
    assert torch.equal(h[keep, :-1], before[keep, 1:])
    assert torch.equal(h[keep, -1], env.obs_buf["policy"][keep])


def test_noise_bounded_by_level_times_scale_and_fresh_each_step(env):
    env.reset()
    nz, sc = env.cfg.noise, env.cfg.obs_scales
    bound = np.concatenate(
        [
            np.full(3, nz.lin_vel * sc.lin_vel),
            np.full(3, nz.ang_vel * sc.ang_vel),
            np.full(3, nz.gravity),
            np.zeros(3),
            np.full(12, nz.joint_pos * sc.joint_pos),
            np.full(12, nz.joint_vel * sc.joint_vel),
            np.zeros(12),
        ]
    )
    gen = torch.Generator().manual_seed(3)
    diffs = []
    env.cfg.noise.enabled = True
    try:
        for _ in range(2):
            a = random_actions(gen, N)
            obs, _, done, _ = env.step(a)
            assert not done.any()
            d = obs["policy"].numpy() - ref_policy(env, a.numpy())
            assert np.all(np.abs(d) <= bound + 1e-5)
            noisy = bound > 0
            assert np.all(np.abs(d[:, noisy]) > 0), "every noisy entry gets noise"
            diffs.append(d)
            z = env.sim.root_pose[:, 2].numpy()[:, None]
            ds = obs["height_scan"].numpy() - np.clip(z - env.cfg.height_scan_offset, -1, 1)
            assert np.all(np.abs(ds) <= nz.height_scan + 1e-5) and np.abs(ds).max() > 0.5 * nz.height_scan
        assert not np.allclose(diffs[0][:, noisy], diffs[1][:, noisy])
        # noise levels spread over their range (uniform): some sample above half the bound
        assert np.mean(np.abs(diffs[0][:, noisy]) > 0.5 * bound[noisy]) > 0.2
    finally:
        env.cfg.noise.enabled = False


# ---------------------------------------------------------------------- terminations
def test_normal_start_does_not_terminate(env):
    env.reset()
    _, _, done, extras = env.step(torch.zeros(N, 12))
    assert not done.any() and not env.terminated_buf.any() and not extras["time_outs"].any()


def test_contact_terminations_on_staged_poses(either_env):
    """Only forbidden contacts may fire here (tilt and height checks switched off). Restitution 0: a staged
    overlap on a bouncy contact (e near 1) throws the trunk off the ground before the sensed substep."""
    env = either_env  # the feet alone colliding (the default), and all shapes
    saved_rand = dataclasses.replace(env.cfg.randomization)
    env.cfg.randomization.restitution = (0.0, 0.0)
    env.reset()
    t = env.cfg.termination
    saved = dataclasses.replace(t)
    t.max_tilt, t.min_base_height = 4.0, -10.0
    try:
        quad_q = robot.default_joint_pos("quadruped")
        biped_q = robot.default_joint_pos("biped")
        poses = [
            pose(robot.QUAD_BASE_HEIGHT - 0.002, np.eye(3)),  # quadruped stance: front feet touch
            pose(0.055, rot_x(math.pi)),  # on its back: trunk touches
            pose(robot.BIPED_BASE_HEIGHT - 0.002, BIPED_R),  # biped stance: rear feet only
            pose(1.0, BIPED_R),  # in the air
        ]
        q = np.stack([quad_q, quad_q, biped_q, biped_q])
        stage(env, poses, q)
        hold = torch.as_tensor((q - biped_q) / env.cfg.action_scale)  # actions whose PD targets are the poses
        _, rew, done, extras = env.step(hold)
        assert env.terminated_buf.tolist() == [1, 1, 0, 0]
        assert env.termination_cause.tolist() == [CAUSE_CONTACT, CAUSE_CONTACT, 0, 0]
        assert done.tolist() == [True, True, False, False]
        assert not extras["time_outs"].any()
        k = REWARD_TERMS.index("termination")
        close(env.reward_terms[:, k], np.array([1, 1, 0, 0]) * env.cfg.rewards.termination * env.step_dt, atol=1e-7)
    finally:
        env.cfg.termination = saved
        env.cfg.randomization = saved_rand
        env.reset()


def test_tilt_and_height_terminations(env):
    env.reset()
    biped_q = np.tile(robot.default_joint_pos("biped"), (N, 1))
    max_tilt = env.cfg.termination.max_tilt
    tilts = [0.0, max_tilt - 0.2, max_tilt + 0.2, -(max_tilt + 0.2)]
    poses = [pose(2.0, rot_x(a) @ BIPED_R) for a in tilts]  # in the air: no contacts
    stage(env, poses, biped_q)
    env.step(torch.zeros(N, 12))
    assert env.terminated_buf.tolist() == [0, 0, 1, 1]
    assert env.termination_cause.tolist() == [0, 0, CAUSE_TILT, CAUSE_TILT]
    env.reset()
    t = env.cfg.termination
    old = t.min_base_height
    t.min_base_height = 1.5
    try:
        stage(env, [pose(z, BIPED_R) for z in (1.0, 1.45, 1.6, 2.5)], biped_q)
        env.step(torch.zeros(N, 12))
        assert env.terminated_buf.tolist() == [1, 1, 0, 0]
        assert env.termination_cause.tolist() == [CAUSE_LOW, CAUSE_LOW, 0, 0]
    finally:
        t.min_base_height = old


def test_termination_cause_is_not_checkpoint_state(env):
    """Every step rewrites termination_cause before anything reads it: checkpoints leave it out, so checkpoints
    written before it existed still resume (load_state_dict refuses a state that lacks a state array)."""
    env.reset()
    env.step(torch.zeros(N, 12))
    state = env.state_dict()
    assert "env.termination_cause_wp" not in state and "env.terminated_wp" in state
    env.load_state_dict(state)


def test_state_saved_before_the_force_push_timer_resumes(env):
    """A resume state from before env.next_force_wp loads (the timer keeps its value); other arrays stay required."""
    env.reset()
    env.step(torch.zeros(N, 12))
    state = env.state_dict()
    assert "env.next_force_wp" in state
    kept = env.next_force_wp.numpy().copy()
    old = {k: v for k, v in state.items() if k != "env.next_force_wp"}
    env.load_state_dict(old)
    np.testing.assert_array_equal(env.next_force_wp.numpy(), kept)
    with pytest.raises(ValueError, match="next_kick"):
        env.load_state_dict({k: v for k, v in old.items() if k != "env.next_kick_wp"})


def test_state_saved_with_fewer_reward_terms_resumes(env):
    """A resume state from before the last reward term (alive) loads its episode sums, the new column at 0; a
    state with other column counts is refused."""
    env.reset()
    for _ in range(3):
        env.step(torch.zeros(N, 12))
    state = env.state_dict()
    sums = state["env.episode_sums_wp"].copy()
    assert sums.shape == (N, len(REWARD_TERMS)) and np.abs(sums[:, :-1]).max() > 0
    old = dict(state, **{k: state[k][:, :-1].copy() for k in ("env.terms_wp", "env.episode_sums_wp")})
    env.load_state_dict(old)
    np.testing.assert_array_equal(env.episode_sums.numpy()[:, :-1], sums[:, :-1])
    np.testing.assert_array_equal(env.episode_sums.numpy()[:, -1], 0.0)
    wider = dict(state, **{"env.episode_sums_wp": np.zeros((N, len(REWARD_TERMS) + 1), np.float32)})
    with pytest.raises(ValueError, match="episode_sums"):
        env.load_state_dict(wider)


def test_timeout_is_time_out_not_terminated(env):
    env.reset()
    env.step(torch.zeros(N, 12))
    env.episode_length_buf = torch.tensor([env.max_episode_length - 1, 5, 0, 0], dtype=torch.int32)
    _, _, done, extras = env.step(torch.zeros(N, 12))
    assert done.tolist() == [True, False, False, False]
    assert extras["time_outs"].tolist() == [1, 0, 0, 0]
    assert env.terminated_buf.tolist() == [0, 0, 0, 0]
    assert env.episode_length_buf.tolist() == [0, 6, 1, 1]


# ---------------------------------------------------------------------- resets
def _snapshot(e: BipedEnv, ids) -> dict:
    s = e.sim
    nb = s.bodies_per_world
    sh = s.shapes_per_world
    out = {
        "joint_q": s.joint_q,
        "joint_qd": s.joint_qd,
        "body_q": s.body_q,
        "body_qd": s.body_qd,
        "root_vel": s.root_vel,
        "contact": s.contact_forces,
        "torques": s.torques,
        "kp": s.kp,
        "kd": s.kd,
        "body_mass": s.body_mass,
        "body_com": s.body_com,
        "body_inertia": s.body_inertia,
        "friction": s.shape_friction,
        "solref": wp.to_torch(s.model.mujoco.solref)[: e.num_envs * sh].view(e.num_envs, sh, 2),
        "commands": e.commands,
        "reward": e.rew_buf,
        "terms": e.reward_terms,
        "sums": e.episode_sums,
        "ep_len": e.episode_length_buf,
        "amp_next": e.amp_obs_next,
        "mjw_mass": wp.to_torch(s.solver.mjw_model.body_mass)[:, 1 : nb + 1],
    }
    out.update({f"obs/{k}": v for k, v in e.obs_buf.items()})
    return {k: v[ids].clone() for k, v in out.items()}


def test_reset_of_some_envs_leaves_others_bit_identical():
    cfg = EnvCfg(num_envs=N, seed=5)  # full randomization and noise
    a, b = BipedEnv(cfg), BipedEnv(dataclasses.replace(cfg))
    gen = torch.Generator().manual_seed(4)
    others = torch.tensor([1, 2, 3])
    for k in range(30):
        act = random_actions(gen, N, 1.0)
        if k == 5:  # world 0 of `a` times out now (a reset inside step); `b` runs on
            a.episode_length_buf[0] = a.max_episode_length - 1
        a.step(act)
        b.step(act)
        if k == 5:
            assert a.reset_buf[0] and not b.reset_buf[0]
        sa, sb = _snapshot(a, others), _snapshot(b, others)
        for name in sa:
            assert torch.equal(sa[name], sb[name]), f"step {k}: {name} of untouched worlds changed"
    # and the reset world did change
    assert not torch.equal(a.sim.joint_q[0], b.sim.joint_q[0])
    # a reset() call with a mask through the env's reset buffer: worlds outside it keep their state
    before = _snapshot(a, others)
    a.reset_buf[0] = True
    a._reset_worlds()
    a.reset_buf[0] = False
    after = _snapshot(a, others)
    for name in before:
        assert torch.equal(before[name], after[name]), f"masked reset changed {name} of other worlds"


# ---------------------------------------------------------------------- API and config
def test_step_rejects_wrong_action_shapes(env):
    for bad in (torch.zeros(N, 11), torch.zeros(N + 1, 12), torch.zeros(12)):
        with pytest.raises(ValueError, match=rf"must be a torch.Tensor .*torch.Tensor of shape \({bad.shape[0]}"):
            env.step(bad)
    # a numpy array of the right shape: the message names its type, not only a shape that looks right
    with pytest.raises(ValueError, match=r"got a numpy.ndarray of shape"):
        env.step(np.zeros((N, 12), np.float32))


def test_push_and_set_commands_reject_bad_values_naming_them(env):
    """Host-side API calls check what they are given (a NaN duration used to fail inside round() with no name)."""
    for kwargs, match in (({"env_ids": [N]}, "env ids"), ({"duration": float("nan")}, "duration"),
                          ({"duration": 0.0}, "duration"), ({"force": (100.0, 0.0)}, "force must be 3 finite"),
                          ({"point": (0.0, float("inf"), 0.0)}, "point must be 3 finite")):
        with pytest.raises(ValueError, match=f"push: {match}"):
            env.push(**{"env_ids": [0], **kwargs})
    for bad in (torch.zeros(N, 2), torch.zeros(N + 1, 3), torch.zeros(4)):
        with pytest.raises(ValueError, match="set_commands: expected"):
            env.set_commands(bad)
    before = env.commands.clone()
    env.set_commands((0.5, 0.0, 0.0))  # one command for every env is fine
    close(env.commands, np.tile([0.5, 0.0, 0.0], (N, 1)))
    env.commands.copy_(before)


def test_yaml_round_trip(tmp_path):
    cfg = EnvCfg(num_envs=7, terrain="stairs", seed=11)
    cfg.commands.fixed = (0.5, 0.0, 0.1)
    cfg.randomization.friction = (0.2, 1.5)
    cfg.rewards.torques = -1e-3
    cfg.noise.enabled = False
    cfg.motion_files = ("a.npz", "b.npz")
    cfg.terrain_proportions = {"stairs": 3.0, "uniform": 0.5}
    p = tmp_path / "env.yaml"
    cfg.to_yaml(p)
    back = EnvCfg.from_yaml(p)
    assert back == cfg
    assert EnvCfg.from_yaml(_write(tmp_path, EnvCfg().to_dict())) == EnvCfg()


def _write(tmp_path, d, name="c.yaml"):
    import yaml

    p = tmp_path / name
    p.write_text(yaml.safe_dump(d))
    return p


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d.update(num_envs=0), "num_envs"),
        (lambda d: d.update(num_envs=-3), "num_envs"),
        (lambda d: d.update(bogus=1), "bogus"),
        (lambda d: d["rewards"].update(tracking_speed=1.0), "tracking_speed"),
        (lambda d: d["randomization"].update(friction=[2.0, 0.5]), "friction"),
        (lambda d: d["commands"].update(lin_vel_x=[1.0, -1.0]), "lin_vel_x"),
        (lambda d: d.update(num_envs="many"), "num_envs"),
        (lambda d: d.update(sim_dt="fast"), "sim_dt"),
        (lambda d: d["noise"].update(enabled="yes"), "enabled"),
        (lambda d: d["randomization"].update(payload=[0.0, 1.0, 2.0]), "payload"),
        (lambda d: d.update(decimation=2.5), "decimation"),
        (lambda d: d.update(cone="round"), "cone"),
        (lambda d: d.update(solver_iterations=0), "solver_iterations"),
        (lambda d: d.update(plane_contacts="bullet"), "plane_contacts"),
        (lambda d: d.update(merge_mesh_contacts="sometimes"), "merge_mesh_contacts"),
        (lambda d: d.update(height_walls="yes"), "height_walls"),
        (lambda d: d.update(collide_interval=0), "collide_interval"),
        (lambda d: d.update(contact_gap=-0.01), "contact_gap"),
        (lambda d: d["randomization"].update(push_force=[-10.0, 50.0]), "push_force"),
        (lambda d: d["randomization"].update(push_force=[80.0, 40.0]), "push_force"),
        (lambda d: d["randomization"].update(push_force_fraction=1.5), "push_force_fraction"),
        (lambda d: d["randomization"].update(push_force_duration=[0.0, 0.1]), "push_force_duration"),
        (lambda d: d["randomization"].update(push_force_point=-0.1), "push_force_point"),
        (lambda d: d.update(terrain_proportions={"lava": 1.0}), "terrain_proportions: unknown terrain type 'lava'"),
        (lambda d: d.update(terrain_proportions={"stairs": -1.0}), r"terrain_proportions\['stairs'\]"),
        (lambda d: d.update(terrain_proportions={"stairs": 0.0}), "terrain_proportions: weights must sum"),
        (lambda d: d.update(terrain_proportions={}), "terrain_proportions must be a non-empty mapping"),
        (lambda d: d.update(terrain_proportions=[1.0, 2.0]), "terrain_proportions: expected a mapping"),
        (lambda d: d.update(terrain_proportions={"stairs": "many"}), r"terrain_proportions\['stairs'\]"),
        # NaN, inf and out-of-bounds numbers the kernels would have consumed silently (accepted before 2026-12-18)
        (lambda d: d["noise"].update(lin_vel=float("nan")), "noise.lin_vel must be a finite number"),
        (lambda d: d["noise"].update(joint_vel=-1.5), "noise.joint_vel must be a finite number >= 0, got -1.5"),
        (lambda d: d["obs_scales"].update(clip=0.0), "obs_scales.clip must be a finite number > 0"),
        (lambda d: d["commands"].update(lin_vel_x=[float("nan"), 1.0]), "commands.lin_vel_x"),
        (lambda d: d["commands"].update(resampling_time=float("inf")), "commands.resampling_time"),
        (lambda d: d["commands"].update(fixed=[1.0, 0.0]), "commands.fixed"),
        (lambda d: d["termination"].update(max_tilt=0.0), "termination.max_tilt must be a finite number > 0"),
        (lambda d: d["termination"].update(contact_force=-1.0), "termination.contact_force"),
        (lambda d: d.update(kd=-0.1), "EnvCfg.kd must be a finite number >= 0"),
        (lambda d: d.update(clip_actions=0.0), "EnvCfg.clip_actions"),
        (lambda d: d.update(seed=-1), "EnvCfg.seed"),
        (lambda d: d.update(height_scan_offset=float("nan")), "EnvCfg.height_scan_offset"),
        (lambda d: d["randomization"].update(restitution=[0.0, 1.5]), r"randomization.restitution bounds .*\[0, 1\]"),
        (lambda d: d["randomization"].update(link_mass=[0.0, 1.2]), "randomization.link_mass bounds must be .* > 0"),
        (lambda d: d["randomization"].update(kp_factor=[0.8, float("inf")]), "randomization.kp_factor"),
        (lambda d: d["randomization"].update(push_interval=[float("nan"), 15.0]), "randomization.push_interval"),
        (lambda d: d["randomization"].update(payload_offset=-0.1), "randomization.payload_offset"),
        (lambda d: d["randomization"].update(inertia_update_interval=0), "randomization.inertia_update_interval"),
        (lambda d: d["rewards"].update(base_height_target=0.0), "rewards.base_height_target"),
        (lambda d: d["rewards"].update(soft_joint_limit=1.2), "rewards.soft_joint_limit"),
        (lambda d: d["init"].update(base_vel_noise=-0.2), "init.base_vel_noise"),
        (lambda d: d["init"].update(reference_state_init=1.5), "init.reference_state_init"),
        (lambda d: d.update(terrain="stair"), "EnvCfg.terrain must be one of plane, rough, .*, got 'stair'"),
    ],
)
def test_bad_config_values_raise_naming_the_field(tmp_path, mutate, field):
    d = EnvCfg().to_dict()
    mutate(d)
    with pytest.raises(ValueError, match=field):
        EnvCfg.from_yaml(_write(tmp_path, d))


def test_terrain_proportions_share_out_the_rough_grid_columns():
    """EnvCfg.terrain_proportions reaches the env's grid (the env once built every rough grid with the default
    proportions): types get columns in proportion, a type left out gets none."""
    from warp_biped.terrains.grid import DEFAULT_PROPORTIONS
    from warp_biped.terrains.scene import TerrainScene

    cfg = EnvCfg(terrain="rough", terrain_rows=2, terrain_cols=6, terrain_tile_size=4.0,
                 terrain_proportions={"stairs": 2.0, "stepping_stones": 1.0})
    cols = TerrainScene(cfg).grid.col_types
    assert sorted(cols) == ["stairs"] * 4 + ["stepping_stones"] * 2
    default = TerrainScene(EnvCfg(terrain="rough", terrain_rows=2, terrain_cols=8, terrain_tile_size=4.0))
    assert default.grid.col_types.count("stairs") == 2 and set(default.grid.col_types) == set(DEFAULT_PROPORTIONS)


def test_saved_configs_keep_the_behaviour_of_fields_added_later():
    """Training applies force pushes by default now; a config saved before the field existed loads without them, so
    a resumed or evaluated old run behaves as it did. A config that has the field keeps it."""
    assert EnvCfg().randomization.push_force == (0.0, 120.0)
    old = EnvCfg().to_dict()
    del old["randomization"]["push_force"]
    said = []
    assert EnvCfg.from_saved(old, log=said.append).randomization.push_force == (0.0, 0.0)
    assert len(said) == 1 and "env.randomization.push_force: [0.0, 0.0]" in said[0] and "[0.0, 120.0]" in said[0]
    assert EnvCfg.from_dict(old).randomization.push_force == (0.0, 120.0)  # a hand-written partial config: defaults
    new = EnvCfg().to_dict()
    new["randomization"]["push_force"] = [10.0, 50.0]
    assert EnvCfg.from_saved(new).randomization.push_force == (10.0, 50.0)
    # a field of EnvCfg itself: the height lookup with walls is the default; saved runs looked up without them
    assert EnvCfg().height_walls
    del old["height_walls"]
    said = []
    assert EnvCfg.from_saved(old, log=said.append).height_walls is False
    assert any("env.height_walls: False" in m for m in said)
    # feet-only limb contacts over every substep: new runs; saved runs judged the last substep only
    assert EnvCfg().limb_contacts_every_substep
    del old["limb_contacts_every_substep"]
    assert EnvCfg.from_saved(old).limb_contacts_every_substep is False


def test_physics_fields_reach_the_simulator():
    """EnvCfg's contact settings arrive in the Simulator and in Newton's model (the shapes' detection gap)."""
    env = BipedEnv(EnvCfg(num_envs=1, contact_gap=0.012, collide_interval=2, use_graph=False))
    assert env.sim.cfg.contact_gap == 0.012 and env.sim.cfg.collide_interval == 2
    np.testing.assert_allclose(env.sim.model.shape_gap.numpy(), 0.012)
    # use_graph=False is eager all the way down: the substeps too (a tool reads the solver between them)
    env.step(torch.zeros(1, 12))
    env.step(torch.zeros(1, 12))
    assert env.sim.cfg.use_graph is False and env.sim._graph is None and env._graphs is None


def test_height_walls_chooses_the_terrain_lookup():
    """EnvCfg.height_walls reaches the height sampler: the mesh's walls (cells flagged for the walled search) or
    the grid's own triangles (none flagged)."""
    for walls in (True, False):
        env = BipedEnv(EnvCfg(num_envs=1, terrain="stairs", terrain_rows=1, terrain_cols=1, terrain_tile_size=4.0,
                              height_walls=walls, use_graph=False))
        assert env.heights.ground.walled.numpy().any() == walls


def test_stone_pit_ramp_reaches_the_terrain():
    """EnvCfg.stone_pit_ramp shapes the env's stepping-stone tiles: shallow pits below the ramp's difficulty,
    the full 0.5 m at and above it."""
    from warp_biped.terrains import heightfields as hf
    from warp_biped.terrains.scene import TerrainScene

    for d, ramp in ((0.2, 0.45), (0.2, 0.0), (0.5, 0.45)):
        grid = TerrainScene(EnvCfg(terrain="stepping_stones_gaps", terrain_difficulty=d, terrain_rows=1, terrain_cols=1,
                                   terrain_tile_size=4.0, stone_pit_ramp=ramp)).grid
        assert -grid.heights.min() == pytest.approx(hf.pit_depth(d, ramp), rel=1e-6)
    assert hf.pit_depth(0.2, 0.45) < 0.1 < hf.pit_depth(0.2, 0.0) == hf.pit_depth(0.5, 0.45) == hf.PIT_DEPTH


def test_the_shared_sim_fields_reach_the_simulator_under_their_names(env):
    """EnvCfg.SIM_FIELDS are fields of EnvCfg and SimCfg alike, of one type, and the env's Simulator runs with the
    env's values (the constraint budget and device too)."""
    import typing

    from warp_biped.config import SIM_FIELDS
    from warp_biped.sim import SimCfg

    env_types, sim_types = typing.get_type_hints(EnvCfg), typing.get_type_hints(SimCfg)
    for name in SIM_FIELDS:
        assert env_types[name] == sim_types[name], name
        assert getattr(env.sim.cfg, name) == getattr(env.cfg, name), name
    assert (env.sim.cfg.njmax, env.sim.cfg.nconmax) == env.cfg.constraint_budget()
    assert env.sim.cfg.device == env.cfg.device and env.sim.cfg.num_worlds == env.num_envs


def test_a_bad_device_is_one_error_naming_the_field_before_any_build():
    """EnvCfg.device that this machine lacks (the README's cuda:0 on a CPU box): one ValueError naming the field
    and the value, also on a terrain, which is built before the Simulator."""
    bad = f"cuda:{torch.cuda.device_count() if torch.cuda.is_available() else 0}"
    for terrain in ("plane", "rough"):
        with pytest.raises(ValueError, match=re.escape(f"EnvCfg.device {bad!r}")) as e:
            BipedEnv(EnvCfg(num_envs=1, device=bad, terrain=terrain, terrain_rows=1, terrain_cols=1))
        assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="EnvCfg.device 'tpu' is not a device"):
        BipedEnv(EnvCfg(num_envs=1, device="tpu"))


def test_bad_config_in_constructor_raises():
    with pytest.raises(ValueError, match="num_envs"):
        BipedEnv(EnvCfg(num_envs=0))
    cfg = EnvCfg()
    cfg.noise.enabled = "no"  # set in code, not through YAML (whose loader checks types)
    with pytest.raises(ValueError, match="EnvCfg.noise.enabled must be true or false, got 'no'"):
        cfg.validate()
    with pytest.raises(ValueError, match="stone_pit_ramp.*1.5"):
        EnvCfg(stone_pit_ramp=1.5).validate()
    with pytest.raises(ValueError, match="friction"):
        EnvCfg(randomization=RandomizationCfg(friction=(1.0, 0.1))).validate()


# ---------------------------------------------------------------------- rsl-rl
def test_rsl_rl_on_policy_runner_two_iterations(env):
    from rsl_rl.runners import OnPolicyRunner

    torch.manual_seed(0)
    env.reset()
    cfg = {
        "num_steps_per_env": 4,
        "save_interval": 100,
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "algorithm": {"class_name": "PPO", "num_learning_epochs": 1, "num_mini_batches": 2},
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": [32, 32],
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.5},
        },
        "critic": {"class_name": "MLPModel", "hidden_dims": [32, 32]},
    }
    runner = OnPolicyRunner(env, cfg, log_dir=None, device="cpu")
    before = [p.detach().clone() for p in runner.alg.actor.parameters()]
    runner.learn(num_learning_iterations=2)
    assert runner.current_learning_iteration == 1
    after = list(runner.alg.actor.parameters())
    assert any(not torch.equal(x, y) for x, y in zip(before, after, strict=True)), "PPO updated the actor"
    assert all(torch.isfinite(p).all() for p in after)


def test_config_edits_after_construction_reach_the_kernels(env):
    """Ranges and scales live in device arrays read by captured graphs: editing `env.cfg` must change what the
    kernels sample (they were once filled only at construction, so edits were silently ignored)."""
    saved = copy.deepcopy(env.cfg)
    try:
        env.cfg.commands.lin_vel_x = (1.25, 1.25)
        env.cfg.commands.lin_vel_y = (0.0, 0.0)
        env.cfg.randomization.restitution = (0.3, 0.3)
        env.reset()
        close(env.commands[:, 0], np.full(N, 1.25), atol=1e-6)
        close(env.restitution, np.full(N, 0.3), atol=1e-6)
        env.cfg.commands.lin_vel_x = (3.0, 1.0)  # a bad edit is refused by name at the next reset or step
        with pytest.raises(ValueError, match="lin_vel_x"):
            env.reset()
    finally:
        env.cfg = saved
        env.reset()


def test_reference_state_init_starts_from_clip_frames():
    """init.reference_state_init = 1: every reset world takes the pose, joint angles and velocities of a frame of
    the shipped clips (heading +x without random yaw, x/y moved to the env origin), and walks off it without an
    immediate termination (the clips' feet are on the ground, not in it)."""
    from warp_biped.refgen.clips import load_clip

    from warp_biped.paths import default_motion_files

    cfg = EnvCfg(num_envs=8, seed=5, noise=NoiseCfg(enabled=False))
    cfg.randomization.enabled = False
    cfg.init.reference_state_init = 1.0
    cfg.init.random_yaw = False
    e = BipedEnv(cfg)
    e.reset()
    clips = [load_clip(f) for f in default_motion_files()]
    assert clips and all(c.joint_names == robot.JOINT_NAMES for c in clips)
    q_all = np.concatenate([c.joint_pos for c in clips])
    root_all = np.concatenate([c.base_pose for c in clips])
    vel_all = np.concatenate([c.base_twist for c in clips])
    q = e.sim.joint_q.numpy()[:, 7:]
    root = e.sim.root_pose.numpy()
    vel = e.sim.root_vel.numpy()
    frames = set()
    for w in range(8):
        f = int(np.argmin(np.abs(q_all - q[w]).max(1)))
        frames.add(f)
        np.testing.assert_allclose(q[w], q_all[f], atol=1e-5)
        np.testing.assert_allclose(root[w, 2], root_all[f, 2], atol=1e-5)
        np.testing.assert_allclose(np.abs(root[w, 3:] @ root_all[f, 3:]), 1.0, atol=1e-5)  # same orientation
        np.testing.assert_allclose(vel[w], vel_all[f], atol=1e-4)
    assert len(frames) > 4, "frames are sampled, not one fixed frame"
    done_any = torch.zeros(8, dtype=torch.bool)
    for _ in range(3):
        _, _, done, _ = e.step(torch.zeros(8, 12))
        done_any |= done
    assert not done_any.any(), "a clip start is a valid state"


def _numeric_fields(obj, prefix=""):
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            yield from _numeric_fields(v, f"{prefix}{f.name}.")
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            yield f"{prefix}{f.name}", None
        elif isinstance(v, tuple) and v and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            yield f"{prefix}{f.name}", len(v)


@pytest.mark.parametrize("make", ["env", "train"])
def test_nan_in_any_numeric_config_field_is_refused_by_name(make):
    """Every number of EnvCfg and TrainCfg, present and future: NaN in it (or in one entry of a tuple) fails
    validate with the field's path in the message."""
    from warp_biped.learning.config import TrainCfg

    cls, prefix = (EnvCfg, "EnvCfg") if make == "env" else (TrainCfg, "TrainCfg")
    names = list(_numeric_fields(cls()))
    assert len(names) > (60 if make == "env" else 30)
    for path, length in names:
        cfg = cls()
        *groups, name = path.split(".")
        owner = functools.reduce(getattr, groups, cfg)
        setattr(owner, name, float("nan") if length is None else (float("nan"),) + getattr(owner, name)[1:])
        with pytest.raises(ValueError, match=re.escape(f"{prefix}.{path} ")):
            cfg.validate()
