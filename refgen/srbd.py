"""The A1 in biped mode as one rigid body with two rear feet (the model the gait optimisation uses).

Mass and inertia are those of the whole robot (all 17 bodies of assets/a1/a1.xml) in the standing biped
pose, about the whole-robot COM, in a frame with z up: the "SRBD frame", which coincides with the world frame
when the robot stands in its nominal biped pose. (The authors' fork used the trunk alone, 6.055 kg, with an
inertia not rotated for the upright trunk.) The SRBD orientation in the optimisation is the rotation of the
whole robot relative to that nominal pose, so the trunk orientation is R_srbd * R_trunk_nominal.

Feet: the rear foot centres of the nominal pose, expressed relative to the COM in the SRBD frame, projected
to the ground contact point (foot sphere bottom). The kinematic box around each is KIN_BOX_HALF (half sizes
x, y, z in metres): x +-0.12 (fore-aft, along the step), y +-0.05, z +-0.05, chosen so that every corner is
reachable in x and z by the leg within its joint limits at the nominal COM height and orientation (tested).
Lateral reach is not a box: in biped mode the hip-roll axis is vertical, so a foot directly below its hip
cannot move inward at all and only ~3.7 cm outward (hip-roll limit); the solver makes each leg's hip roll a
decision variable tied to the foot (refgen/solver.py, _reach_rows), the y half size here is only a loose
outer bound.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from warp_biped import paths, robot

KIN_BOX_HALF = np.array([0.12, 0.05, 0.05])
GRAVITY = 9.81


@dataclass(frozen=True)
class SRBDModel:
    mass: float
    #: (3, 3) whole-robot inertia about the COM, SRBD frame (z up, x forward), kg m^2.
    inertia: np.ndarray
    #: trunk origin minus COM in the SRBD (= nominal world) frame.
    trunk_offset: np.ndarray
    #: trunk orientation (xyzw) when the SRBD orientation is identity.
    trunk_quat_nominal: np.ndarray
    #: COM height above the ground in the nominal stance.
    com_height: float
    #: (2, 3) nominal contact points (RR, RL) relative to the COM in the SRBD frame (z = -com_height).
    foot_nominal: np.ndarray
    kin_box_half: np.ndarray = field(default_factory=lambda: KIN_BOX_HALF.copy())
    foot_radius: float = robot.FOOT_RADIUS
    gravity: float = GRAVITY

    @property
    def com_offset_trunk(self) -> np.ndarray:
        """COM relative to the trunk origin, trunk frame."""
        return robot.quat_to_matrix(self.trunk_quat_nominal).T @ (-self.trunk_offset)


@lru_cache(maxsize=1)
def a1_biped_model() -> SRBDModel:
    """Computes the model from the MJCF with MuJoCo (cached)."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(paths.A1_XML))
    d = mujoco.MjData(m)
    root = robot.default_root_pose("biped").astype(np.float64)
    qx, qy, qz, qw = root[3:7]
    d.qpos[:3] = root[:3]
    d.qpos[3:7] = [qw, qx, qy, qz]  # MuJoCo quaternions are wxyz
    # qpos after the free joint follows the MJCF joint order, which is robot.JOINT_NAMES
    names = [m.joint(i + 1).name for i in range(12)]
    assert tuple(names) == robot.JOINT_NAMES, names
    d.qpos[7:19] = robot.BIPED_JOINT_POS
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    masses = m.body_mass[1:]
    total = float(masses.sum())
    com = (masses[:, None] * d.xipos[1:]).sum(0) / total
    inertia = np.zeros((3, 3))
    for b in range(1, m.nbody):
        rot = d.ximat[b].reshape(3, 3)  # principal inertia frame of the body, world
        r = d.xipos[b] - com
        inertia += rot @ np.diag(m.body_inertia[b]) @ rot.T + m.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    trunk = m.body("trunk").id
    feet = np.array([d.xpos[m.body(f"{leg}_foot").id] for leg in robot.REAR_LEGS])
    contact = feet - com
    contact[:, 2] = -com[2]  # ground contact point below the foot centre
    return SRBDModel(
        mass=total,
        inertia=0.5 * (inertia + inertia.T),
        trunk_offset=d.xpos[trunk] - com,
        trunk_quat_nominal=root[3:7].copy(),
        com_height=float(com[2]),
        foot_nominal=contact,
    )
