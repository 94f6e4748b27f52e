"""Closed-form inverse kinematics of the A1 rear legs (hip roll, thigh pitch, calf pitch), and the leg Jacobian.

Chain (trunk frame, from warp_biped.robot): p = hip + Rx(q0) u, u = (ux, sy*l1, uz) with
ux = -l2 sin q1 - l3 sin(q1+q2), uz = -l2 cos q1 - l3 cos(q1+q2), sy = -1 right / +1 left.
  - knee: |p - hip|^2 = l1^2 + l2^2 + l3^2 + 2 l2 l3 cos q2, calf bent backwards (q2 < 0);
  - hip roll: (dy + i dz) = e^{i q0} (sy l1 + i uz), uz = +-sqrt(dy^2 + dz^2 - l1^2); both branches are
    solved and the one that fits (thigh within its range) kept, on a tie the one closest to a reference roll
    (default 0) or, along a trajectory, to the previous frame's (in biped mode uz crosses 0 during every
    stance: the foot touches the circle |(dy, dz)| = l1 where the branches meet and the Jacobian is singular);
  - thigh: (-uz) + i(-ux) = (A + iB) e^{i q1}, A = l2 + l3 cos q2, B = l3 sin q2.
Angles are wrapped into the joint ranges. Targets outside the reachable set are clipped to the joint limits
(clip=True) or raise ValueError (clip=False); the authors' scripts clipped such that the calf left its limit,
here the calf is clipped to its limit before the thigh is solved, so every returned angle is within limits.
"""

from __future__ import annotations

import math

import numpy as np

from warp_biped import robot

L1 = robot.THIGH_OFFSET_Y
L2 = robot.THIGH_LENGTH
L3 = robot.CALF_LENGTH
LOWER = robot.JOINT_LOWER[:3].astype(np.float64)
UPPER = robot.JOINT_UPPER[:3].astype(np.float64)
#: The knee can neither fully straighten nor fold (calf limits), so the hip-to-foot distance is bounded.
REACH_MAX = math.sqrt(L1**2 + L2**2 + L3**2 + 2 * L2 * L3 * math.cos(UPPER[2]))
REACH_MIN = math.sqrt(L1**2 + L2**2 + L3**2 + 2 * L2 * L3 * math.cos(LOWER[2]))


def hip_position(leg: str) -> np.ndarray:
    sx = 1.0 if leg[0] == "F" else -1.0
    sy = 1.0 if leg[1] == "L" else -1.0
    return np.array([sx * robot.HIP_OFFSET_X, sy * robot.HIP_OFFSET_Y, 0.0])


def _wrap(a, lo):
    """Wraps angles into [lo, lo + 2 pi)."""
    return lo + np.mod(a - lo, 2 * math.pi)


def leg_fk(q: np.ndarray, leg: str) -> np.ndarray:
    """(N, 3) joint angles of one leg -> (N, 3) foot centres in the trunk frame (vectorised, same chain as
    warp_biped.robot.foot_positions_trunk, against which the tests check it)."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    sy = 1.0 if leg[1] == "L" else -1.0
    q0, q1, q2 = q[:, 0], q[:, 1], q[:, 2]
    ux = -L2 * np.sin(q1) - L3 * np.sin(q1 + q2)
    uz = -L2 * np.cos(q1) - L3 * np.cos(q1 + q2)
    uy = sy * L1
    c, s = np.cos(q0), np.sin(q0)
    return hip_position(leg) + np.stack([ux, c * uy - s * uz, s * uy + c * uz], axis=-1)


def leg_jacobian(q: np.ndarray, leg: str) -> np.ndarray:
    """(N, 3, 3) d foot / d q in the trunk frame, analytic."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    q0, q1, q2 = q[:, 0], q[:, 1], q[:, 2]
    d = leg_fk(q, leg) - hip_position(leg)
    c, s = np.cos(q0), np.sin(q0)

    def rx(v):  # Rx(q0) v for (N, 3) v
        return np.stack([v[:, 0], c * v[:, 1] - s * v[:, 2], s * v[:, 1] + c * v[:, 2]], axis=-1)

    ux = -L2 * np.sin(q1) - L3 * np.sin(q1 + q2)
    uz = -L2 * np.cos(q1) - L3 * np.cos(q1 + q2)
    zero = np.zeros_like(q0)
    j0 = np.stack([zero, -d[:, 2], d[:, 1]], axis=-1)  # e_x x d
    j1 = rx(np.stack([uz, zero, -ux], axis=-1))
    j2 = rx(np.stack([-L3 * np.cos(q1 + q2), zero, L3 * np.sin(q1 + q2)], axis=-1))
    return np.stack([j0, j1, j2], axis=-1)


def leg_ik(foot: np.ndarray, leg: str, clip: bool = True, tol: float = 1e-4, ref: np.ndarray | None = None,
           track: bool = False) -> np.ndarray:
    """(N, 3) foot centres in the trunk frame -> (N, 3) [hip, thigh, calf] within the joint limits.

    clip=False raises ValueError when a target is unreachable within limits by more than tol (metres).
    Of two exact hip-roll branches the one with the roll closest to ref (N, 3) is kept (default: the smaller
    |roll|); track=True treats the targets as a trajectory and follows the branch from frame to frame (the
    first frame against ref or 0), so the roll stays continuous where the foot passes the singular circle."""
    p = np.atleast_2d(np.asarray(foot, dtype=np.float64))
    sy = 1.0 if leg[1] == "L" else -1.0
    d = p - hip_position(leg)
    r2 = np.sum(d * d, axis=-1)
    c2 = (r2 - L1**2 - L2**2 - L3**2) / (2 * L2 * L3)
    q2 = -np.arccos(np.clip(c2, -1.0, 1.0))
    q2c = np.clip(q2, LOWER[2], UPPER[2])
    ryz2 = d[:, 1] ** 2 + d[:, 2] ** 2
    s = np.sqrt(np.maximum(ryz2 - L1**2, 0.0))
    theta = np.arctan2(d[:, 2], d[:, 1])
    a = L2 + L3 * np.cos(q2c)
    b = L3 * np.sin(q2c)
    sols, errs = [], []
    for sg in (1.0, -1.0):  # both hip-roll branches; the thigh range (5.24 rad) does not cover every circle
        q0 = np.angle(np.exp(1j * (theta - np.arctan2(sg * s, sy * L1))))
        q0c = np.clip(q0, LOWER[0], UPPER[0])
        # the sagittal components seen after the (possibly clipped) roll: u = Rx(-q0) d
        uz = -np.sin(q0c) * d[:, 1] + np.cos(q0c) * d[:, 2]
        q1 = _wrap(np.arctan2(-d[:, 0], -uz) - np.arctan2(b, a), LOWER[1])
        q1c = np.clip(q1, LOWER[1], UPPER[1])
        sol = np.stack([q0c, q1c, q2c], axis=-1)
        sols.append(sol)
        errs.append(np.linalg.norm(leg_fk(sol, leg) - p, axis=-1))
    # the better fit; on a tie (both within 0.1 mm) the roll closest to the reference
    tie = np.abs(errs[0] - errs[1]) < 1e-4
    if track:
        q = np.empty_like(sols[0])
        prev = 0.0 if ref is None else float(np.atleast_2d(ref)[0, 0])
        for i in range(len(p)):
            if tie[i]:
                k = 0 if abs(sols[0][i, 0] - prev) <= abs(sols[1][i, 0] - prev) else 1
            else:
                k = 0 if errs[0][i] < errs[1][i] else 1
            q[i] = sols[k][i]
            prev = q[i, 0]
        first = None
    else:
        r0 = np.zeros(len(p)) if ref is None else np.atleast_2d(ref)[:, 0]
        first = np.where(tie, np.abs(sols[0][:, 0] - r0) <= np.abs(sols[1][:, 0] - r0), errs[0] < errs[1])
        q = np.where(first[:, None], sols[0], sols[1])
    if not clip:
        err = np.linalg.norm(leg_fk(q, leg) - p, axis=-1)
        if np.any(err > tol):
            i = int(np.argmax(err))
            raise ValueError(
                f"{leg} foot target {p[i].tolist()} unreachable within joint limits (error {err[i]:.4f} m)"
            )
    return q


def rear_legs_ik(feet_trunk: np.ndarray, feet_vel_trunk: np.ndarray | None = None, clip: bool = True,
                 ref: np.ndarray | None = None, track: bool = False):
    """(T, 2, 3) RR, RL foot centres (and optionally their velocities relative to the trunk, trunk frame) ->
    (T, 6) joint angles [RR hip, thigh, calf, RL hip, thigh, calf] and (T, 6) joint velocities from the leg
    Jacobian (qd = J^-1 p_dot), or None when no velocities were given."""
    feet_trunk = np.asarray(feet_trunk, dtype=np.float64)
    q = np.concatenate([
        leg_ik(feet_trunk[:, k], leg, clip=clip, ref=None if ref is None else np.asarray(ref)[:, 3 * k : 3 * k + 3],
               track=track)
        for k, leg in enumerate(robot.REAR_LEGS)
    ], axis=-1)  # fmt: skip
    if feet_vel_trunk is None:
        return q, None
    qd = []
    for k, leg in enumerate(robot.REAR_LEGS):
        jac = leg_jacobian(q[:, 3 * k : 3 * k + 3], leg)
        qd.append(np.linalg.solve(jac, np.asarray(feet_vel_trunk, dtype=np.float64)[:, k][..., None])[..., 0])
    return q, np.concatenate(qd, axis=-1)


def leg_ik_roll(foot: np.ndarray, leg: str, roll_ref: np.ndarray, tau: float = 5e-4) -> np.ndarray:
    """(N, 3) foot centres (trunk frame) and (N,) reference hip rolls -> (N, 3) joint angles within limits,
    the roll as close to roll_ref as a foot error of at most tau (metres) allows.

    The foot off the leg plane at roll q0 is f(q0) = sy (dy cos q0 + dz sin q0) - l1 = r cos(q0 - phi) - l1;
    |f| <= tau holds on one interval around each exact branch, and the two merge into one near the singular
    circle (r <= l1 + tau), where the exact roll is most sensitive to the foot. Clipping a smooth reference roll
    (the optimisation's roll variables) into that set gives a continuous roll through the circle instead of a
    flip between branches; thigh and calf then solve the remaining in-plane target exactly (calf clipped to
    its limits where out of reach)."""
    p = np.atleast_2d(np.asarray(foot, dtype=np.float64))
    ref = np.asarray(roll_ref, dtype=np.float64).reshape(-1)
    sy = 1.0 if leg[1] == "L" else -1.0
    d = p - hip_position(leg)
    A, Bz = sy * d[:, 1], sy * d[:, 2]
    r = np.hypot(A, Bz)
    phi = np.arctan2(Bz, A)
    rs = np.maximum(r, 1e-12)
    a_lo = np.arccos(np.clip((L1 + tau) / rs, -1.0, 1.0))
    a_hi = np.arccos(np.clip((L1 - tau) / rs, -1.0, 1.0))
    rel = np.angle(np.exp(1j * (ref - phi)))  # ref - phi in (-pi, pi]
    # nearest point of [a_lo, a_hi] u [-a_hi, -a_lo] (merged into [-a_hi, a_hi] when a_lo = 0)
    up = np.clip(rel, a_lo, a_hi)
    dn = np.clip(rel, -a_hi, -a_lo)
    q0 = phi + np.where(np.abs(up - rel) <= np.abs(dn - rel), up, dn)
    q0 = np.clip(q0, LOWER[0], UPPER[0])
    c, s = np.cos(q0), np.sin(q0)
    ux = d[:, 0]
    uz = -s * d[:, 1] + c * d[:, 2]  # u = Rx(-q0) d
    c2 = (ux**2 + uz**2 - L2**2 - L3**2) / (2 * L2 * L3)
    q2 = np.clip(-np.arccos(np.clip(c2, -1.0, 1.0)), LOWER[2], UPPER[2])
    q1 = _wrap(np.arctan2(-ux, -uz) - np.arctan2(L3 * np.sin(q2), L2 + L3 * np.cos(q2)), LOWER[1])
    q1 = np.clip(q1, LOWER[1], UPPER[1])
    return np.stack([q0, q1, q2], axis=-1)
