"""The env's observation and reward kernels are differentiable: wp.Tape gradients of a scalar against central
finite differences (float32, eps 1e-3), on smooth states (away from clamps, thresholds and limits).

Chain under test, as the env launches it: base_state (root pose/velocity -> biped-frame velocities, gravity)
-> policy_obs and reward_terms; loss = sum(W * policy_obs) + sum(reward total). Separately the AMP frame kernel."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import warp as wp
from warp_biped.kernels import observations, rewards
from warp_biped.kernels.amp_frames import AMP_DIM, amp_frame_kernel
from warp_biped.kernels.rng import make_streams

from warp_biped import robot

torch.set_num_threads(1)
wp.config.quiet = True

N = 3
NB = observations.NUM_BODIES
NT = rewards.NUM_TERMS
DT = 0.02
EPS = 1e-3


def _state(seed=0) -> dict:
    rng = np.random.default_rng(seed)
    q0 = robot.default_joint_pos("biped").astype(np.float64)
    jq = np.zeros((N, 19))
    jq[:, :3] = [0.0, 0.0, 0.48] + rng.normal(0, 0.01, (N, 3))
    quat = robot.BIPED_BASE_QUAT + rng.normal(0, 0.1, (N, 4))  # tilted a little, not normalized on purpose
    jq[:, 3:7] = quat
    jq[:, 7:] = q0 + rng.uniform(-0.2, 0.2, (N, 12))  # inside the soft limits: the limit term stays 0
    jqd = rng.normal(0, 1.0, (N, 18))
    root_vel = rng.normal(0, 0.5, (N, 6))
    f = np.zeros((N * NB, 3))
    f[[12, 16, NB + 12]] = [0.0, 0.0, 60.0]  # rear feet loaded; no collision contacts
    first_air = np.zeros((N, 2))
    first_air[0, 1] = 0.42  # a touchdown this step
    cmd = np.array([[1.0, 0.1, 0.3], [0.5, -0.2, -0.4], [1.5, 0.0, 0.2]])
    return {
        "joint_q": jq,
        "joint_qd": jqd,
        "root_vel": root_vel,
        "commands": cmd,
        "torques": rng.normal(0, 5.0, (N, 12)),
        "last_joint_vel": jqd[:, 6:] + rng.normal(0, 0.05, (N, 12)),
        "actions": rng.normal(0, 0.5, (N, 12)),
        "last_actions": rng.normal(0, 0.5, (N, 12)),
        "first_air": first_air,
        "contact": f,
        "base_height": jq[:, 2] - 0.01,  # the heights sampler's output in the env
        # rear soles below the clearance target (0.08 m); world 1's RL foot and world 2's feet are in swing
        "feet_height": rng.uniform(0.01, 0.06, (N, 2)),
        "rear_foot_vel": rng.normal(0, 0.8, (N, 6)),
        "W": rng.normal(0, 1.0, (N, observations.POLICY_DIM)),
    }


DIFF_INPUTS = (
    "joint_q",
    "joint_qd",
    "root_vel",
    "commands",
    "torques",
    "last_joint_vel",
    "actions",
    "last_actions",
    "first_air",
    "base_height",
    "feet_height",
    "rear_foot_vel",
)


def _run(s: dict, grad: bool):
    """Forward (and, with grad, backward) of the chain; returns loss, {input: grad}."""
    dev = "cpu"
    arr = {k: wp.array(s[k].astype(np.float32), dtype=float, device=dev, requires_grad=grad) for k in DIFF_INPUTS}
    contact = wp.array(s["contact"].astype(np.float32), dtype=wp.vec3, device=dev)
    body_q = wp.zeros(N * NB, dtype=wp.transform, device=dev)
    body_qd = wp.zeros(N * NB, dtype=wp.spatial_vector, device=dev)
    v3 = lambda: wp.zeros(N, dtype=wp.vec3, device=dev, requires_grad=grad)  # noqa: E731
    base_pos, lin, ang, grav = v3(), v3(), v3(), v3()
    base_quat = wp.zeros(N, dtype=wp.quat, device=dev, requires_grad=grad)
    foot_pos = wp.zeros((N, 6), dtype=float, device=dev, requires_grad=grad)
    foot_vel = wp.zeros((N, 6), dtype=float, device=dev, requires_grad=grad)
    obs = wp.zeros((N, observations.POLICY_DIM), dtype=float, device=dev, requires_grad=grad)
    terms = wp.zeros((N, NT), dtype=float, device=dev, requires_grad=grad)
    total = wp.zeros(N, dtype=float, device=dev, requires_grad=grad)
    q0 = wp.array(robot.default_joint_pos("biped"), dtype=float, device=dev)
    lo, hi = robot.JOINT_LOWER, robot.JOINT_UPPER
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * 0.9
    soft_lo = wp.array(mid - half, dtype=float, device=dev)
    soft_hi = wp.array(mid + half, dtype=float, device=dev)
    scales = np.ones(NT)
    scales[rewards.REWARD_TERMS.index("dof_acc")] = 1e-4  # terms of order one
    scales[rewards.REWARD_TERMS.index("torques")] = 1e-2
    scales_wp = wp.array(scales.astype(np.float32), dtype=float, device=dev)
    params = wp.array([0.47, 0.3, 1.0, DT, 0.0, 0.08, 0.0], dtype=float, device=dev)
    obs_scales = wp.array([2.0, 0.25, 1.0, 0.05, 100.0], dtype=float, device=dev)
    noise = wp.zeros(5, dtype=float, device=dev)
    step = wp.zeros(1, dtype=int, device=dev)
    terminated = wp.zeros(N, dtype=int, device=dev)
    tape = wp.Tape() if grad else None
    if tape is not None:
        tape.__enter__()
    try:
        wp.launch(
            observations.base_state,
            N,
            inputs=[arr["joint_q"], arr["root_vel"], body_q, body_qd],
            outputs=[base_pos, base_quat, lin, ang, grav, foot_pos, foot_vel],
            device=dev,
        )
        wp.launch(
            observations.policy_obs,
            N,
            inputs=[
                lin,
                ang,
                grav,
                arr["commands"],
                arr["joint_q"],
                arr["joint_qd"],
                q0,
                arr["last_actions"],
                obs_scales,
                noise,
                wp.zeros(1, dtype=int, device=dev),  # noise off
                make_streams(0, step, N, 0),  # seed, step, stream width, first world (noise is off here anyway)
            ],
            outputs=[obs],
            device=dev,
        )
        wp.launch(
            rewards.reward_terms,
            N,
            inputs=[
                arr["commands"],
                lin,
                ang,
                grav,
                arr["base_height"],
                arr["torques"],
                arr["joint_q"],
                arr["joint_qd"],
                arr["last_joint_vel"],
                arr["actions"],
                arr["last_actions"],
                q0,
                soft_lo,
                soft_hi,
                contact,
                arr["first_air"],
                terminated,
                arr["feet_height"],
                arr["rear_foot_vel"],
                scales_wp,
                params,
            ],
            outputs=[terms, total],
            device=dev,
        )
    finally:
        if tape is not None:
            tape.__exit__(None, None, None)
    o, t = obs.numpy().astype(np.float64), total.numpy().astype(np.float64)
    loss = float((s["W"] * o).sum() + t.sum())
    grads = {}
    if grad:
        tape.backward(
            grads={
                obs: wp.array(s["W"].astype(np.float32), dtype=float, device=dev),
                total: wp.ones(N, dtype=float, device=dev),
            }
        )
        grads = {k: arr[k].grad.numpy().astype(np.float64) for k in DIFF_INPUTS}
        tape.zero()
    return loss, grads, terms.numpy()


def _fd(fn, s: dict, name: str, idx) -> float:
    hi, lo = {**s, name: s[name].copy()}, {**s, name: s[name].copy()}
    hi[name][idx] += EPS
    lo[name][idx] -= EPS
    return (fn(hi) - fn(lo)) / (2 * EPS)


# (input, entries): root position/quaternion, joints (arm and leg), velocities, commands, torques, actions
CASES = [
    ("joint_q", [(0, 3), (1, 4), (2, 6), (0, 5), (1, 8), (2, 15)]),
    ("joint_qd", [(0, 7), (1, 12), (2, 17)]),
    ("root_vel", [(0, 0), (1, 1), (2, 2), (0, 3), (1, 5)]),
    ("commands", [(0, 0), (1, 1), (2, 2)]),
    ("torques", [(0, 0), (2, 11)]),
    ("last_joint_vel", [(1, 3)]),
    ("actions", [(0, 4), (2, 9)]),
    ("last_actions", [(1, 0)]),
    ("first_air", [(0, 1)]),
    ("base_height", [(0,), (2,)]),
    ("feet_height", [(1, 1), (2, 0)]),
    ("rear_foot_vel", [(2, 0), (1, 4), (2, 4)]),
]


@pytest.fixture(scope="module")
def autodiff():
    s = _state()
    loss, grads, terms = _run(s, grad=True)
    return s, grads, terms


def test_state_is_smooth_and_grads_nonzero(autodiff):
    s, grads, terms = autodiff
    names = rewards.REWARD_TERMS
    assert np.all(terms[:, names.index("joint_limits")] == 0) and np.all(terms[:, names.index("collision")] == 0)
    assert terms[0, names.index("feet_air_time")] != 0
    k = names.index("feet_clearance")
    assert terms[0, k] == 0 and terms[1, k] != 0 and terms[2, k] != 0, "stance feet pay nothing, swing feet do"
    for name, _ in CASES:
        assert np.abs(grads[name]).max() > 1e-3, f"no gradient reaches {name}"


@pytest.mark.parametrize("name, entries", CASES, ids=[c[0] for c in CASES])
def test_tape_gradients_match_central_differences(autodiff, name, entries):
    s, grads, _ = autodiff
    f = lambda st: _run(st, grad=False)[0]  # noqa: E731
    for idx in entries:
        fd = _fd(f, s, name, idx)
        ad = grads[name][idx]
        assert abs(ad - fd) <= 1e-2 * abs(fd) + 2e-3, f"{name}{idx}: tape {ad:.6g} vs finite difference {fd:.6g}"


def test_amp_frame_kernel_gradients():
    """The AMP state's gradient w.r.t. root pose, velocities and foot positions against finite differences."""
    rng = np.random.default_rng(1)
    root = np.concatenate([rng.normal(0, 0.1, (N, 3)), robot.BIPED_BASE_QUAT + rng.normal(0, 0.1, (N, 4))], axis=1)
    inputs = {
        "root_pose": root,
        "root_vel": rng.normal(0, 1, (N, 6)),
        "joint_q": rng.normal(0, 1, (N, 12)),
        "joint_qd": rng.normal(0, 1, (N, 12)),
        "foot_pos": rng.normal(0, 0.3, (N, 6)),
        "foot_vel": rng.normal(0, 1, (N, 6)),
        "ground": rng.normal(0, 0.1, N),
    }
    W = rng.normal(0, 1, (N, AMP_DIM))

    def run(st, grad):
        arr = {k: wp.array(v.astype(np.float32), dtype=float, requires_grad=grad) for k, v in st.items()}
        out = wp.zeros((N, AMP_DIM), dtype=float, requires_grad=grad)
        tape = wp.Tape()
        with tape:
            wp.launch(
                amp_frame_kernel,
                N,
                inputs=[
                    arr[k] for k in ("root_pose", "root_vel", "joint_q", "joint_qd", "foot_pos", "foot_vel", "ground")
                ],
                outputs=[out],
            )
        loss = float((W * out.numpy()).sum())
        if not grad:
            return loss, None
        tape.backward(grads={out: wp.array(W.astype(np.float32), dtype=float)})
        return loss, {k: a.grad.numpy().astype(np.float64) for k, a in arr.items()}

    _, g = run(inputs, True)
    f = lambda st: run(st, False)[0]  # noqa: E731
    for name, idx in [
        ("root_pose", (0, 0)),
        ("root_pose", (1, 4)),
        ("root_pose", (2, 6)),
        ("root_vel", (0, 1)),
        ("root_vel", (1, 4)),
        ("joint_q", (2, 7)),
        ("foot_pos", (0, 2)),
        ("foot_vel", (1, 3)),
        ("ground", (2,)),
    ]:
        fd = _fd(f, inputs, name, idx)
        assert abs(g[name][idx] - fd) <= 1e-2 * abs(fd) + 2e-3, f"{name}{idx}: tape {g[name][idx]:.6g} vs fd {fd:.6g}"
    assert math.isfinite(float(np.abs(g["root_pose"]).sum()))
