"""The Unitree A1: names, joint order, limits, poses and forward kinematics from the reference table.

Everything here is looked up by name from `assets/a1/a1.xml` or restated from `shared/a1_reference.md`; the FK
below is written from the table, independently of the MJCF, so tests can check one against the other.
Quaternions are (x, y, z, w), Warp's convention, unless a name says otherwise.
"""

from __future__ import annotations

import math

import numpy as np

LEGS = ("FR", "FL", "RR", "RL")
JOINTS_PER_LEG = ("hip", "thigh", "calf")
#: The 12 actuated joints in model order (Newton and MuJoCo both keep the MJCF's depth-first order).
JOINT_NAMES = tuple(f"{leg}_{j}_joint" for leg in LEGS for j in JOINTS_PER_LEG)
FOOT_BODIES = tuple(f"{leg}_foot" for leg in LEGS)
REAR_LEGS = ("RR", "RL")
NUM_REAR_FEET = len(REAR_LEGS)  #: the standing feet the AMP state, air time and clearance follow (RR, RL)
NUM_LEGS = len(LEGS)
NUM_JOINTS = len(JOINT_NAMES)  #: 12
#: Indices into the 12 joints of the rear legs (RR hip/thigh/calf, RL hip/thigh/calf).
REAR_JOINT_IDS = tuple(range(6, 12))
FRONT_JOINTS = REAR_JOINT_IDS[0]  #: the front legs' joints come first: indices 0 .. FRONT_JOINTS - 1 (FR, FL)
#: The floating base: position (3) + quaternion xyzw (4) coordinates, linear (3) + angular (3) velocity DoFs.
ROOT_COORDS = 7
ROOT_DOFS = 6
NUM_JOINT_COORDS = ROOT_COORDS + NUM_JOINTS  #: joint_q entries per A1 (19)
NUM_DOFS = ROOT_DOFS + NUM_JOINTS  #: joint_qd / joint_f entries per A1 (18)

#: The bodies in model order (the MJCF's depth-first order, which Newton and MuJoCo keep): trunk, then per leg hip,
#: thigh, calf, foot. Kernels index bodies by the constants below; tests/test_model.py checks them against the MJCF.
LEG_PARTS = ("hip", "thigh", "calf", "foot")
BODY_NAMES = ("trunk",) + tuple(f"{leg}_{part}" for leg in LEGS for part in LEG_PARTS)
NUM_BODIES = len(BODY_NAMES)
BODIES_PER_LEG = len(LEG_PARTS)
LIMB_PARTS = BODIES_PER_LEG - 1  #: a leg's bodies that must not touch the ground: hip, thigh, calf (not the foot)
FIRST_LEG_BODY = BODY_NAMES.index("FR_hip")  #: leg l's part p is body FIRST_LEG_BODY + BODIES_PER_LEG * l + p
FOOT_BODY_IDS = tuple(BODY_NAMES.index(b) for b in FOOT_BODIES)  #: FR, FL, RR, RL
FR_FOOT = BODY_NAMES.index("FR_foot")
RR_CALF = BODY_NAMES.index("RR_calf")
RL_CALF = BODY_NAMES.index("RL_calf")
RR_FOOT = BODY_NAMES.index("RR_foot")
RL_FOOT = BODY_NAMES.index("RL_foot")

HIP_LIMIT = 0.802851
THIGH_LIMITS = (-1.047198, 4.188790)
CALF_LIMITS = (-2.696534, -0.916298)
JOINT_LOWER = np.array([-HIP_LIMIT, THIGH_LIMITS[0], CALF_LIMITS[0]] * 4, dtype=np.float32)
JOINT_UPPER = np.array([HIP_LIMIT, THIGH_LIMITS[1], CALF_LIMITS[1]] * 4, dtype=np.float32)
EFFORT_LIMIT = np.array([20.0, 55.0, 55.0] * 4, dtype=np.float32)
VELOCITY_LIMIT = np.array([52.4, 28.6, 28.6] * 4, dtype=np.float32)

TOTAL_MASS = 4.713 + 4 * (0.696 + 1.013 + 0.166 + 0.06)

# Kinematics from the reference table (trunk frame: x forward, y left, z up).
HIP_OFFSET_X = 0.183
HIP_OFFSET_Y = 0.047
THIGH_OFFSET_Y = 0.08505
THIGH_LENGTH = 0.2
CALF_LENGTH = 0.2
FOOT_RADIUS = 0.02

#: Biped stance used by the paper's code: rear thighs 3pi/4, front thighs 2.0, calves -pi/2, hips 0.
BIPED_JOINT_POS = np.array([0.0, 2.0, -math.pi / 2] * 2 + [0.0, 3 * math.pi / 4, -math.pi / 2] * 2, dtype=np.float32)
#: A quadruped standing pose (thighs 0.8 front / 1.0 rear, calves -1.5).
QUAD_JOINT_POS = np.array(
    [-0.1, 0.8, -1.5, 0.1, 0.8, -1.5, -0.1, 1.0, -1.5, 0.1, 1.0, -1.5], dtype=np.float32
)
#: Trunk pitched -90 deg about y: its +x (head) points up and the belly faces +x of the world.
BIPED_BASE_QUAT = np.array([0.0, -math.sqrt(0.5), 0.0, math.sqrt(0.5)], dtype=np.float32)
QUAD_BASE_QUAT = np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32)


def _leg_signs(leg: str) -> tuple[float, float]:
    return (1.0 if leg[0] == "F" else -1.0), (1.0 if leg[1] == "L" else -1.0)


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def foot_positions_trunk(joint_pos: np.ndarray) -> np.ndarray:
    """Foot centres (4, 3) in the trunk frame for 12 joint angles, from the reference table's chain."""
    q = np.asarray(joint_pos, dtype=np.float64).reshape(4, 3)
    out = np.zeros((4, 3))
    for i, leg in enumerate(LEGS):
        sx, sy = _leg_signs(leg)
        r_hip = _rot_x(q[i, 0])
        r_thigh = r_hip @ _rot_y(q[i, 1])
        r_calf = r_thigh @ _rot_y(q[i, 2])
        p = np.array([sx * HIP_OFFSET_X, sy * HIP_OFFSET_Y, 0.0])
        p = p + r_hip @ np.array([0.0, sy * THIGH_OFFSET_Y, 0.0])
        p = p + r_thigh @ np.array([0.0, 0.0, -THIGH_LENGTH])
        p = p + r_calf @ np.array([0.0, 0.0, -CALF_LENGTH])
        out[i] = p
    return out


def quat_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    x, y, z, w = (float(v) for v in q_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def foot_positions_world(base_pos: np.ndarray, base_quat_xyzw: np.ndarray, joint_pos: np.ndarray) -> np.ndarray:
    return np.asarray(base_pos) + foot_positions_trunk(joint_pos) @ quat_to_matrix(base_quat_xyzw).T


def standing_base_height(base_quat_xyzw: np.ndarray, joint_pos: np.ndarray, feet: tuple[int, ...]) -> float:
    """Trunk height that puts the lowest of the given feet's spheres on the ground (z = 0)."""
    feet_w = foot_positions_world(np.zeros(3), base_quat_xyzw, joint_pos)
    return float(-feet_w[list(feet), 2].min() + FOOT_RADIUS)


#: Trunk height of the biped stance (rear feet on the ground), from FK: about 0.486 m.
BIPED_BASE_HEIGHT = standing_base_height(BIPED_BASE_QUAT, BIPED_JOINT_POS, feet=(2, 3))
QUAD_BASE_HEIGHT = standing_base_height(QUAD_BASE_QUAT, QUAD_JOINT_POS, feet=(0, 1, 2, 3))


def default_root_pose(mode: str = "biped") -> np.ndarray:
    """(7,) root pose [x, y, z, qx, qy, qz, qw] standing on flat ground at z = 0."""
    if mode == "biped":
        return np.concatenate([[0.0, 0.0, BIPED_BASE_HEIGHT], BIPED_BASE_QUAT]).astype(np.float32)
    if mode == "quadruped":
        return np.concatenate([[0.0, 0.0, QUAD_BASE_HEIGHT], QUAD_BASE_QUAT]).astype(np.float32)
    raise ValueError(f"unknown pose mode {mode!r}: expected 'biped' or 'quadruped'")


def default_joint_pos(mode: str = "biped") -> np.ndarray:
    if mode == "biped":
        return BIPED_JOINT_POS.copy()
    if mode == "quadruped":
        return QUAD_JOINT_POS.copy()
    raise ValueError(f"unknown pose mode {mode!r}: expected 'biped' or 'quadruped'")
