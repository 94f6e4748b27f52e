"""BipedEnv rewards: every term of REWARD_TERMS recomputed in numpy from the state the env exposes (scale x dt),
feet air time on a staged flight and touchdown, the paper's task reward form, per-episode logging."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import warp as wp
from test_env import BIPED_R, CALVES, HIPS, THIGHS, np_state, pose, random_actions, ref_base, stage
from warp_biped.kernels.rewards import REWARD_TERMS

from warp_biped import robot
from warp_biped.config import EnvCfg, NoiseCfg, RandomizationCfg, RewardsCfg
from warp_biped.env import BipedEnv

torch.set_num_threads(1)
wp.config.quiet = True

N = 4
T = {name: k for k, name in enumerate(REWARD_TERMS)}


@pytest.fixture(scope="module")
def env():
    # masses/COMs reach the model every step: with a longer interval a world's COM moves when its pending
    # inertials are handed over, which changes the trunk-origin velocity after the rewards were computed.
    # Restitution 0: a staged touchdown overlaps the ground by 3 mm, and a nearly undamped contact throws it off.
    rnd = RandomizationCfg(inertia_update_interval=1, restitution=(0.0, 0.0))
    cfg = EnvCfg(num_envs=N, seed=7, noise=NoiseCfg(enabled=False), randomization=rnd)
    cfg.rewards.feet_clearance = -50.0  # off by default: on here so the numpy comparison sees it
    cfg.rewards.alive = -0.5  # (likewise)
    return BipedEnv(cfg)


class AirTimeRef:
    """legged_gym's feet-air-time bookkeeping in numpy: contact filtered with the last step's contact, the
    flight time (incl. this step) paid out at the first filtered contact, then reset."""

    def __init__(self, n):
        self.air = np.zeros((n, 2))
        self.last = np.ones((n, 2), bool)

    def update(self, fz, thr, dt):
        contact = fz > thr
        filt = contact | self.last
        first = (self.air > 0) & filt
        self.air += dt
        out = np.where(first, self.air, 0.0)
        self.air[filt] = 0.0
        self.last = contact
        return out

    def reset(self, mask):
        self.air[mask] = 0.0
        self.last[mask] = True


def ref_terms(env, cmd, last_dq, last_a, first_air, terminated) -> np.ndarray:
    """(N, terms) already x scale x dt, from the post-physics state (valid for worlds that did not reset)."""
    rw, dt = env.cfg.rewards, env.step_dt
    st = np_state(env)
    b = ref_base(env, st)
    v, om, g = b["lin_vel_b"], b["ang_vel_b"], b["gravity_b"]
    q, dq = st["q"], st["dq"]
    a = env.actions.numpy().astype(np.float64)
    tau = env.sim.torques.numpy().astype(np.float64)
    lo, hi = robot.JOINT_LOWER.astype(np.float64), robot.JOINT_UPPER.astype(np.float64)
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * rw.soft_joint_limit
    q0 = robot.default_joint_pos("biped").astype(np.float64)
    f = st["F"]
    legs = list(HIPS + THIGHS + CALVES)
    moving = np.linalg.norm(cmd[:, :2], axis=1) > 0.1
    assert env.cfg.terrain == "plane"  # the ground under a foot is z = 0
    rear = [12, 16]
    swing = f[:, rear, 2] <= env.cfg.termination.contact_force
    sole = st["body_pos"][:, rear, 2] - robot.FOOT_RADIUS
    speed = np.linalg.norm(st["body_vel"][:, rear, :2], axis=-1)
    raw = {
        "tracking_lin_vel": np.exp(-np.linalg.norm(cmd[:, :2] - v[:, :2], axis=1)),
        "tracking_ang_vel": np.exp(-np.abs(cmd[:, 2] - om[:, 2])),
        "upright": np.exp(-5.0 * (g[:, 0] ** 2 + g[:, 1] ** 2)),
        "base_height": (st["pos"][:, 2] - rw.base_height_target) ** 2,
        "lin_vel_z": v[:, 2] ** 2,
        "ang_vel_xy": om[:, 0] ** 2 + om[:, 1] ** 2,
        "torques": (tau**2).sum(1),
        "dof_acc": (((dq - last_dq) / dt) ** 2).sum(1),
        "action_rate": ((a - last_a) ** 2).sum(1),
        "joint_limits": (np.maximum(mid - half - q, 0) + np.maximum(q - mid - half, 0)).sum(1),
        "collision": (np.linalg.norm(f[:, legs], axis=-1) > env.cfg.termination.contact_force).sum(1),
        "feet_air_time": np.where(first_air > 0, first_air - rw.air_time_target, 0.0).sum(1) * moving,
        "arm_pose": ((q[:, :6] - q0[:6]) ** 2).sum(1),
        "termination": terminated.astype(np.float64),
        "feet_clearance": (swing * np.maximum(rw.clearance_target - sole, 0.0) ** 2 * speed).sum(1),
        "alive": 1.0 - terminated.astype(np.float64),
    }
    return np.stack([raw[name] * getattr(rw, name) * dt for name in REWARD_TERMS], axis=1)


def test_every_term_matches_numpy_over_a_rollout(env):
    env.reset()
    gen = torch.Generator().manual_seed(0)
    air = AirTimeRef(N)
    last_a = np.zeros((N, 12))
    last_dq = np.zeros((N, 12))
    checked = 0
    seen_nonzero = np.zeros(len(REWARD_TERMS), bool)
    for _ in range(40):
        cmd = env.commands.numpy().astype(np.float64).copy()
        act = random_actions(gen, N, 0.8)
        _, rew, done, extras = env.step(act)
        d = done.numpy()
        f = np_state(env)["F"]
        first = air.update(f[:, [12, 16], 2], env.cfg.termination.contact_force, env.step_dt)
        live = ~d
        if live.any():
            ref = ref_terms(env, cmd, last_dq, last_a, first, env.terminated_buf.numpy())
            got = env.reward_terms.numpy()
            np.testing.assert_allclose(got[live], ref[live], rtol=2e-3, atol=1e-7)
            np.testing.assert_allclose(rew.numpy(), got.sum(1), rtol=1e-5, atol=1e-7)
            seen_nonzero |= np.abs(got[live]).max(0) > 0
            checked += int(live.sum())
        # terminated worlds pay the termination penalty; time-outs don't
        term = env.terminated_buf.numpy().astype(bool)
        np.testing.assert_allclose(
            env.reward_terms.numpy()[:, T["termination"]],
            np.where(term, env.cfg.rewards.termination * env.step_dt, 0.0),
            atol=1e-8,
        )
        # and only they lose the alive term: a time-out (and every reset world that did not fall) keeps it
        np.testing.assert_allclose(
            env.reward_terms.numpy()[:, T["alive"]],
            np.where(term, 0.0, env.cfg.rewards.alive * env.step_dt),
            atol=1e-8,
        )
        assert not (term & extras["time_outs"].numpy().astype(bool)).any()
        last_a = np.where(d[:, None], 0.0, act.numpy())
        last_dq = np.where(d[:, None], 0.0, env.sim.joint_vel.numpy())
        air.reset(d)
    assert checked >= 80
    dense = [
        k
        for k, name in enumerate(REWARD_TERMS)
        if name not in ("collision", "feet_air_time", "termination", "joint_limits", "feet_clearance")
    ]
    assert seen_nonzero[dense].all(), [REWARD_TERMS[k] for k in dense if not seen_nonzero[k]]
    assert seen_nonzero[T["feet_clearance"]], "some swing foot moved low over the ground"


@pytest.mark.parametrize("speed_scale", [0.0, 0.5])
def test_feet_clearance_pays_for_a_low_moving_swing_foot_only(env, speed_scale):
    """In flight (both feet in swing) moving at 0.7 m/s: each rear sole below clearance_target pays
    (target - height)^2 x speed (x tanh(speed / s) with clearance_speed_scale s); high enough, it pays nothing;
    standing feet pay nothing."""
    env.cfg.rewards.clearance_speed_scale = speed_scale
    try:
        _check_feet_clearance(env, speed_scale)
    finally:
        env.cfg.rewards.clearance_speed_scale = 0.0


def _check_feet_clearance(env, speed_scale):
    rw, dt = env.cfg.rewards, env.step_dt
    biped_q = np.tile(robot.default_joint_pos("biped"), (N, 1))
    sole0 = robot.BIPED_BASE_HEIGHT - robot.FOOT_RADIUS  # base height minus the sole height at rest is constant
    v = np.array([[0.7, 0.0, 0.0, 0.0, 0.0, 0.0]] * N)
    for lift, expect_zero in ((0.03, False), (0.2, True)):
        env.reset()
        stage(env, [pose(robot.BIPED_BASE_HEIGHT + lift, BIPED_R)] * N, biped_q, root_vel=v)
        env.step(torch.zeros(N, 12))
        st = np_state(env)
        sole = st["body_pos"][:, [12, 16], 2] - robot.FOOT_RADIUS
        speed = np.linalg.norm(st["body_vel"][:, [12, 16], :2], axis=-1)
        weight = np.tanh(speed / speed_scale) if speed_scale > 0 else speed
        ref = (np.maximum(rw.clearance_target - sole, 0.0) ** 2 * weight).sum(1) * rw.feet_clearance * dt
        got = env.reward_terms.numpy()[:, T["feet_clearance"]]
        np.testing.assert_allclose(got, ref, rtol=1e-3, atol=1e-9)
        assert (got == 0).all() == expect_zero, (lift, got, sole0)
    # on the ground: both feet in stance, nothing to pay however low they are
    env.reset()
    stage(env, [pose(robot.BIPED_BASE_HEIGHT - 0.003, BIPED_R)] * N, biped_q)
    env.step(torch.zeros(N, 12))
    assert (env.sim.contact_forces.numpy()[:, [12, 16], 2] > env.cfg.termination.contact_force).all()
    assert (env.reward_terms.numpy()[:, T["feet_clearance"]] == 0).all()


def _flight_then_touchdown(env, flight_steps: int, command) -> tuple[np.ndarray, np.ndarray]:
    """Stands, holds every robot 1 m up for `flight_steps` steps, then puts it back on its feet: returns the
    feet_air_time term at touchdown and the rear-foot contact history (steps, N, 2)."""
    env.reset()
    env.set_commands(command)
    biped_q = np.tile(robot.default_joint_pos("biped"), (N, 1))
    air = AirTimeRef(N)
    hist = []
    thr, dt = env.cfg.termination.contact_force, env.step_dt

    def step():
        _, _, done, _ = env.step(torch.zeros(N, 12))
        assert not done.any()
        fz = env.sim.contact_forces.numpy()[:, [12, 16], 2]
        hist.append(fz > thr)
        return air.update(fz, thr, dt)

    stage(env, [pose(robot.BIPED_BASE_HEIGHT - 0.003, BIPED_R)] * N, biped_q)
    step()
    for _ in range(flight_steps):
        stage(env, [pose(1.0, BIPED_R)] * N, biped_q)
        step()
    stage(env, [pose(robot.BIPED_BASE_HEIGHT - 0.003, BIPED_R)] * N, biped_q)
    first = step()
    moving = float(np.linalg.norm(command[:2]) > 0.1)
    rw = env.cfg.rewards
    ref = np.where(first > 0, first - rw.air_time_target, 0.0).sum(1) * moving * rw.feet_air_time * dt
    got = env.reward_terms.numpy()[:, T["feet_air_time"]]
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-8)
    return got, np.array(hist)


@pytest.mark.parametrize("flight_steps", [5, 20])
def test_feet_air_time_on_staged_touchdown(env, flight_steps):
    got, hist = _flight_then_touchdown(env, flight_steps, (1.0, 0.0, 0.0))
    assert hist[0].all() and not hist[1:-1].any(), "feet on the ground, then in the air"
    assert hist[-1].all(), "both rear feet touch down"
    # both feet in the air for `flight_steps` steps (the first airborne step still counts as contact, filtered)
    rw, dt = env.cfg.rewards, env.step_dt
    expected = 2 * (flight_steps * dt - rw.air_time_target) * rw.feet_air_time * dt
    np.testing.assert_allclose(got, expected, rtol=1e-4)
    assert (got > 0).all() == (flight_steps * dt > rw.air_time_target)


def test_feet_air_time_zero_without_a_moving_command(env):
    got, hist = _flight_then_touchdown(env, 20, (0.0, 0.0, 0.3))
    assert hist[-1].all() and np.all(got == 0)


def test_task_reward_is_the_papers_exp_of_norms(env):
    """In flight at a known velocity: r = w_v exp(-|v*_xy - v_xy|) + w_w exp(-|w*_z - w_z|), x dt."""
    env.reset()
    biped_q = np.tile(robot.default_joint_pos("biped"), (N, 1))
    v = np.array([[0.7, -0.2, 0.0, 0.0, 0.0, 0.3]] * N)
    stage(env, [pose(1.5, BIPED_R)] * N, biped_q, root_vel=v)  # yaw 0: biped frame = world
    cmd = np.array([1.0, 0.2, -0.1])
    env.set_commands(torch.tensor(cmd, dtype=torch.float32))
    env.step(torch.zeros(N, 12))
    rw, dt = env.cfg.rewards, env.step_dt
    got = env.reward_terms.numpy()
    lin = rw.tracking_lin_vel * dt * math.exp(-math.hypot(0.3, 0.4))  # exp(-0.5), not exp(-0.25)
    ang = rw.tracking_ang_vel * dt * math.exp(-0.4)
    np.testing.assert_allclose(got[:, T["tracking_lin_vel"]], lin, rtol=2e-2)
    np.testing.assert_allclose(got[:, T["tracking_ang_vel"]], ang, rtol=2e-2)
    # exact against the state after the step
    b = ref_base(env)
    np.testing.assert_allclose(
        got[:, T["tracking_lin_vel"]],
        rw.tracking_lin_vel * dt * np.exp(-np.linalg.norm(cmd[:2] - b["lin_vel_b"][:, :2], axis=1)),
        rtol=1e-4,
    )


def test_episode_log_is_the_mean_of_finished_episodes(env):
    env.reset()
    sums = np.zeros((N, len(REWARD_TERMS)))
    for k in range(6):
        if k == 5:
            env.episode_length_buf = torch.tensor(
                [1, env.max_episode_length - 1, env.max_episode_length - 1, 1], dtype=torch.int32
            )
        _, _, done, extras = env.step(torch.zeros(N, 12))
        sums += env.reward_terms.numpy()
        d = done.numpy()
        if k < 5:
            sums[d] = 0.0  # an early fall: that world starts a new episode
    assert d[1] and d[2]
    log = extras["episode"]
    assert set(log) == set(REWARD_TERMS)
    expected = sums[d].mean(0) / env.cfg.episode_length_s
    np.testing.assert_allclose([float(log[n]) for n in REWARD_TERMS], expected, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(env.episode_sums.numpy()[d], 0.0)  # restarted
    np.testing.assert_allclose(env.episode_sums.numpy()[~d], sums[~d], rtol=1e-4, atol=1e-9)
    # a step where nothing ends keeps the last finished episodes' values
    _, _, done, extras = env.step(torch.zeros(N, 12))
    if not done.any():
        np.testing.assert_allclose([float(extras["episode"][n]) for n in REWARD_TERMS], expected, rtol=1e-4, atol=1e-9)


def test_clearance_speed_scale_must_not_be_negative():
    with pytest.raises(ValueError, match="clearance_speed_scale"):
        EnvCfg(rewards=RewardsCfg(clearance_speed_scale=-0.5)).validate()


@pytest.mark.parametrize("name", ["alive", "upright", "clearance_target"])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_reward_fields_must_be_finite(name, value):
    with pytest.raises(ValueError, match=f"rewards.{name} must be a finite number"):
        EnvCfg(rewards=RewardsCfg(**{name: value})).validate()
