"""Reference motion clips (npz) from solved gaits, and their loader.

Fields of a clip file (T frames at fps, float32 unless said):
  fps () float, time (T,) seconds from 0 with step 1/fps, joint_names (12,) str (warp_biped.robot order),
  base_pose (T, 7) trunk origin [x y z qx qy qz qw] world, base_twist (T, 6) trunk-origin linear and angular
  velocity world, joint_pos (T, 12), joint_vel (T, 12), foot_pos (T, 2, 3) and foot_vel (T, 2, 3) rear foot
  centres (RR, RL) world, amp_frames (T, 31) from kernels/amp_frames.py, gait () str, speed () float,
  mu () float and solution (n,) float64, the solved decision vector: with build_problem(gait, speed, mu) it
  gives back every spline (forces included), so the clip's dynamics can be checked at any rate.
The trunk pose comes from the SRBD COM pose with the COM offset; rear joints from the closed-form IK, front
legs held at the biped "arm" pose of warp_biped.robot.BIPED_JOINT_POS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from warp_biped.kernels.amp_frames import AMP_DIM, compute_amp_frames

from warp_biped import robot

from . import ik
from .formulation import DT_COL, N_COL, Q_C, Q_CD, Q_P, Q_PD, Q_TH, Q_THD, T_TOTAL, GaitProblem, hermite

FPS = 50.0
_SHAPES = {  # field -> trailing shape (after T)
    "base_pose": (7,),
    "base_twist": (6,),
    "joint_pos": (12,),
    "joint_vel": (12,),
    "foot_pos": (2, 3),
    "foot_vel": (2, 3),
    "amp_frames": (AMP_DIM,),
}


@dataclass
class MotionClip:
    path: str
    fps: float
    time: np.ndarray
    joint_names: tuple
    base_pose: np.ndarray
    base_twist: np.ndarray
    joint_pos: np.ndarray
    joint_vel: np.ndarray
    foot_pos: np.ndarray
    foot_vel: np.ndarray
    amp_frames: np.ndarray
    gait: str = ""
    speed: float = float("nan")

    @property
    def num_frames(self) -> int:
        return int(self.time.shape[0])

    @property
    def duration(self) -> float:
        return (self.num_frames - 1) / self.fps


def euler_zyx_matrix(th: np.ndarray) -> np.ndarray:
    """(T, 3) roll, pitch, yaw -> (T, 3, 3) Rz Ry Rx (the kernel's convention)."""
    cr, sr = np.cos(th[:, 0]), np.sin(th[:, 0])
    cp, sp = np.cos(th[:, 1]), np.sin(th[:, 1])
    cy, sy = np.cos(th[:, 2]), np.sin(th[:, 2])
    return np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
        np.stack([-sp, cp * sr, cp * cr], -1),
    ], axis=1)  # fmt: skip


def euler_zyx_rates_to_omega(th: np.ndarray, thd: np.ndarray) -> np.ndarray:
    cp, sp = np.cos(th[:, 1]), np.sin(th[:, 1])
    cy, sy = np.cos(th[:, 2]), np.sin(th[:, 2])
    return (thd[:, 0:1] * np.stack([cy * cp, sy * cp, -sp], -1)
            + thd[:, 1:2] * np.stack([-sy, cy, np.zeros_like(cy)], -1)
            + thd[:, 2:3] * np.array([0.0, 0.0, 1.0]))  # fmt: skip


def matrix_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """(T, 3, 3) -> (T, 4) unit quaternions, sign kept continuous along T."""
    out = np.zeros((R.shape[0], 4))
    for i, m in enumerate(R):
        tr = np.trace(m)
        if tr > 0:
            s = 2 * math.sqrt(tr + 1)
            q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
        else:
            a = int(np.argmax(np.diag(m)))
            b, c = (a + 1) % 3, (a + 2) % 3
            s = 2 * math.sqrt(1 + m[a, a] - m[b, b] - m[c, c])
            q = [0.0] * 4
            q[a], q[b], q[c] = s / 4, (m[b, a] + m[a, b]) / s, (m[c, a] + m[a, c]) / s
            q[3] = (m[c, b] - m[b, c]) / s
        q = np.array(q) / np.linalg.norm(q)
        if i and q @ out[i - 1] < 0:
            q = -q
        out[i] = q
    return out


EPS_T = 1e-4  # s, for the joint-velocity differences
#: m, largest foot error the hip roll may trade for continuity (ik.leg_ik_roll): the reach equality holds at the
#: kinematic points, between them the foot drifts off the roll's tangent by up to ~0.9 mm in a fast swing (the
#: clips' FK is checked to 1 mm)
ROLL_TAU = 9.5e-4


def _kinematics(problem: GaitProblem, x: np.ndarray, t: np.ndarray):
    """Trunk pose and twist, rear foot centres (world and trunk frame) at times t."""
    model = problem.model
    n = len(t)
    qv = problem.evaluate(x, t)
    c, cd, th, thd = qv[:, Q_C : Q_C + 3], qv[:, Q_CD : Q_CD + 3], qv[:, Q_TH : Q_TH + 3], qv[:, Q_THD : Q_THD + 3]
    rs = euler_zyx_matrix(th)
    omega = euler_zyx_rates_to_omega(th, thd)
    r_trunk = rs @ robot.quat_to_matrix(model.trunk_quat_nominal)
    lever = rs @ model.trunk_offset
    base_pos = c + lever
    base_vel = cd + np.cross(omega, lever)
    feet = qv[:, Q_P : Q_P + 6].reshape(n, 2, 3) + np.array([0.0, 0.0, model.foot_radius])
    feet_v = qv[:, Q_PD : Q_PD + 6].reshape(n, 2, 3)
    feet_b = np.einsum("tji,tkj->tki", r_trunk, feet - base_pos[:, None])  # R^T (p - base)
    return base_pos, base_vel, omega, r_trunk, feet, feet_v, feet_b


def roll_reference(problem: GaitProblem, x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(len(t), 2) hip rolls RR, RL: C1 cubic (Catmull-Rom) through the solution's roll nodes (the solver's
    own interpolation is piecewise linear, whose rate jumps at every node)."""
    out = np.zeros((len(t), 2))
    tc = np.clip(t, 0.0, T_TOTAL)
    j = np.minimum((tc / DT_COL).astype(int), N_COL - 2)
    s = tc / DT_COL - j
    w0, _, _ = hermite(s, DT_COL)  # (4, len(t))
    for i, off in enumerate(problem.roll):
        nodes = x[off : off + N_COL]
        vel = np.gradient(nodes, DT_COL)
        out[:, i] = w0[0] * nodes[j] + w0[1] * vel[j] + w0[2] * nodes[j + 1] + w0[3] * vel[j + 1]
    return out


def _rear_ik(problem: GaitProblem, x: np.ndarray, t: np.ndarray) -> np.ndarray:
    feet_b = _kinematics(problem, x, t)[-1]
    roll = roll_reference(problem, x, t)
    return np.concatenate(
        [ik.leg_ik_roll(feet_b[:, k], leg, roll[:, k], tau=ROLL_TAU) for k, leg in enumerate(robot.REAR_LEGS)], axis=-1
    )


def clip_from_solution(problem: GaitProblem, x: np.ndarray, fps: float = FPS) -> dict:
    """The npz fields of a clip for a solved problem."""
    n = int(round(T_TOTAL * fps)) + 1
    t = np.arange(n) / fps
    base_pos, base_vel, omega, r_trunk, feet, feet_v, feet_b = _kinematics(problem, x, t)
    # Joint velocities: central differences of the IK'd trajectory over +-EPS_T. In biped mode the rear leg
    # points along the hip-roll axis, so the leg Jacobian is singular in the nominal stance and J^-1 v fails.
    # The hip roll follows the solution's roll variables (the optimisation keeps the foot on the tangent of the
    # roll circle at that angle), clipped to the rolls that reach the foot within ROLL_TAU (ik.leg_ik_roll):
    # continuous through the singular circle, where the exact branches meet and a per-sample IK flips.
    q_rear = _rear_ik(problem, x, t)
    q_m = _rear_ik(problem, x, np.clip(t - EPS_T, 0, T_TOTAL))
    q_p = _rear_ik(problem, x, np.clip(t + EPS_T, 0, T_TOTAL))
    span = np.clip(t + EPS_T, 0, T_TOTAL) - np.clip(t - EPS_T, 0, T_TOTAL)
    qd_rear = np.angle(np.exp(1j * (q_p - q_m))) / span[:, None]
    joint_pos = np.tile(robot.BIPED_JOINT_POS.astype(np.float64), (n, 1))
    joint_vel = np.zeros((n, 12))
    joint_pos[:, 6:12], joint_vel[:, 6:12] = q_rear, qd_rear
    base_pose = np.concatenate([base_pos, matrix_to_quat_xyzw(r_trunk)], axis=1)
    base_twist = np.concatenate([base_vel, omega], axis=1)
    amp = compute_amp_frames(base_pose, base_twist, joint_pos, joint_vel, feet, feet_v, 0.0)
    f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    return {
        "fps": np.float64(fps),
        "time": t.astype(np.float64),
        "joint_names": np.array(robot.JOINT_NAMES),
        "base_pose": f32(base_pose),
        "base_twist": f32(base_twist),
        "joint_pos": f32(joint_pos),
        "joint_vel": f32(joint_vel),
        "foot_pos": f32(feet),
        "foot_vel": f32(feet_v),
        "amp_frames": f32(amp),
        "gait": np.array(problem.gait),
        "speed": np.float64(problem.speed),
        "mu": np.float64(problem.mu),
        "solution": np.asarray(x, dtype=np.float64),
    }


def save_clip(path: str | Path, fields: dict) -> None:
    np.savez_compressed(path, **fields)


def load_clip(path: str | Path) -> MotionClip:
    """Loads and validates a clip; ValueError naming the file and the problem if it is malformed."""
    path = str(path)
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as e:  # unreadable or not an npz
        raise ValueError(f"{path}: cannot read motion clip ({e})") from e
    with data:
        missing = [k for k in ("fps", "time", "joint_names", *_SHAPES) if k not in data.files]
        if missing:
            raise ValueError(f"{path}: missing field(s) {missing}")
        fps = float(np.asarray(data["fps"]).reshape(()))
        if not math.isfinite(fps) or fps <= 0:
            raise ValueError(f"{path}: fps must be a positive number, got {fps}")
        time_ = np.asarray(data["time"], dtype=np.float64)
        if time_.ndim != 1 or time_.shape[0] < 2:
            raise ValueError(f"{path}: time must be (T,) with T >= 2, got shape {time_.shape}")
        n = time_.shape[0]
        fields = {}
        for k, tail in _SHAPES.items():
            a = np.asarray(data[k])
            if a.shape != (n, *tail):
                raise ValueError(f"{path}: field {k!r} has shape {a.shape}, expected {(n, *tail)}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{path}: field {k!r} contains NaN or Inf")
            fields[k] = a.astype(np.float32)
        if not np.all(np.isfinite(time_)):
            raise ValueError(f"{path}: field 'time' contains NaN or Inf")
        if np.max(np.abs(np.diff(time_) - 1.0 / fps)) > 1e-6 * max(1.0, 1.0 / fps):
            raise ValueError(f"{path}: fps {fps} does not match the time stamps (step {np.diff(time_)[:3]} ...)")
        names = tuple(str(s) for s in np.asarray(data["joint_names"]).tolist())
        if names != robot.JOINT_NAMES:
            raise ValueError(f"{path}: joint_names {names} differ from warp_biped.robot.JOINT_NAMES")
        gait = str(data["gait"]) if "gait" in data.files else ""
        speed = float(data["speed"]) if "speed" in data.files else float("nan")
    return MotionClip(path=path, fps=fps, time=time_, joint_names=names, gait=gait, speed=speed, **fields)
