"""The AMP state S^AMP (31 values per frame): one definition shared by the reference clips and the env.

The env calls :func:`amp_frame` from its own kernel (or launches :func:`amp_frame_kernel`); the refgen clips
are written through :func:`compute_amp_frames`, which launches the same kernel on the CPU, so the
discriminator sees reference and policy frames computed by the same code.

All quantities are in the trunk ("base") frame: the frame of the trunk body, whatever its orientation (in
biped mode the trunk is pitched -90 deg, its +x points up; the frame is still the trunk's).

| slice   | dims | content                                                                                  |
|---------|------|------------------------------------------------------------------------------------------|
| [0:6]   | 6    | rear joint positions: RR hip, thigh, calf, RL hip, thigh, calf (joints 6..11 of          |
|         |      | warp_biped.robot.JOINT_NAMES)                                                            |
| [6:12]  | 6    | the same joints' velocities                                                              |
| [12:18] | 6    | rear foot positions relative to the trunk origin, trunk frame: RR xyz, RL xyz           |
|         |      | p_b = R^T (p_foot - p_base)                                                              |
| [18:24] | 6    | their time derivatives: R^T (v_foot - v_base) - omega_b x p_b, RR xyz, RL xyz            |
| [24:27] | 3    | trunk-origin linear velocity, trunk frame: R^T v_base                                    |
| [27:30] | 3    | trunk angular velocity, trunk frame: omega_b = R^T omega                                 |
| [30]    | 1    | trunk height above the terrain: z_base - terrain height below the trunk                  |

Kernel inputs (N frames or N worlds; float32):

| array        | shape   | content                                                                   |
|--------------|---------|---------------------------------------------------------------------------|
| root_pose    | (N, 7)  | trunk origin [x, y, z, qx, qy, qz, qw], world                             |
| root_vel     | (N, 6)  | trunk-origin linear velocity (3) and angular velocity (3), world          |
| joint_q      | (N, 12) | joint positions in warp_biped.robot.JOINT_NAMES order                     |
| joint_qd     | (N, 12) | joint velocities                                                          |
| foot_pos     | (N, 6)  | RR xyz, RL xyz foot centres, world                                        |
| foot_vel     | (N, 6)  | RR xyz, RL xyz foot-centre velocities, world                              |
| ground_height| (N,)    | terrain height below the trunk                                            |
| out          | (N, 31) | the AMP state                                                             |
"""

from __future__ import annotations

import numpy as np
import warp as wp

AMP_DIM = 31
REAR_JOINT_OFFSET = 6  # RR hip is joint 6 in the model's joint order
AMP_SLICES = {
    "joint_pos": slice(0, 6),
    "joint_vel": slice(6, 12),
    "foot_pos": slice(12, 18),
    "foot_vel": slice(18, 24),
    "base_lin_vel": slice(24, 27),
    "base_ang_vel": slice(27, 30),
    "base_height": slice(30, 31),
}


@wp.func
def _write_vec3(out: wp.array2d[float], row: int, col: int, v: wp.vec3):
    out[row, col + 0] = v[0]
    out[row, col + 1] = v[1]
    out[row, col + 2] = v[2]


@wp.func
def amp_frame(
    base_pos: wp.vec3,
    base_quat: wp.quat,
    base_lin_vel_w: wp.vec3,
    base_ang_vel_w: wp.vec3,
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    joint_row: int,
    joint_col: int,
    foot_rr_w: wp.vec3,
    foot_rl_w: wp.vec3,
    foot_rr_vel_w: wp.vec3,
    foot_rl_vel_w: wp.vec3,
    ground_height: float,
    out: wp.array2d[float],
    out_row: int,
):
    """Writes the 31 AMP values of one frame into out[out_row, :].

    joint_q / joint_qd are read at [joint_row, joint_col + 6 .. joint_col + 11], so the env can pass its own
    coordinate arrays (e.g. joint_col = 7 for a free-joint coordinate layout) without copying."""
    for k in range(6):
        out[out_row, k] = joint_q[joint_row, joint_col + REAR_JOINT_OFFSET + k]
        out[out_row, 6 + k] = joint_qd[joint_row, joint_col + REAR_JOINT_OFFSET + k]
    v_b = wp.quat_rotate_inv(base_quat, base_lin_vel_w)
    w_b = wp.quat_rotate_inv(base_quat, base_ang_vel_w)
    p_rr = wp.quat_rotate_inv(base_quat, foot_rr_w - base_pos)
    p_rl = wp.quat_rotate_inv(base_quat, foot_rl_w - base_pos)
    # d/dt (R^T d) = R^T d' - omega_b x (R^T d): the rate seen by an observer riding the trunk
    pv_rr = wp.quat_rotate_inv(base_quat, foot_rr_vel_w - base_lin_vel_w) - wp.cross(w_b, p_rr)
    pv_rl = wp.quat_rotate_inv(base_quat, foot_rl_vel_w - base_lin_vel_w) - wp.cross(w_b, p_rl)
    _write_vec3(out, out_row, 12, p_rr)
    _write_vec3(out, out_row, 15, p_rl)
    _write_vec3(out, out_row, 18, pv_rr)
    _write_vec3(out, out_row, 21, pv_rl)
    _write_vec3(out, out_row, 24, v_b)
    _write_vec3(out, out_row, 27, w_b)
    out[out_row, 30] = base_pos[2] - ground_height


@wp.kernel
def amp_frame_kernel(
    root_pose: wp.array2d[float],
    root_vel: wp.array2d[float],
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    foot_pos: wp.array2d[float],
    foot_vel: wp.array2d[float],
    ground_height: wp.array[float],
    out: wp.array2d[float],
):
    """One thread per frame (or world): the AMP state from the typed arrays described in the module table."""
    i = wp.tid()
    p = wp.vec3(root_pose[i, 0], root_pose[i, 1], root_pose[i, 2])
    # normalise: clip poses are interpolated, env quaternions drift by float error
    q = wp.normalize(wp.quat(root_pose[i, 3], root_pose[i, 4], root_pose[i, 5], root_pose[i, 6]))
    v = wp.vec3(root_vel[i, 0], root_vel[i, 1], root_vel[i, 2])
    w = wp.vec3(root_vel[i, 3], root_vel[i, 4], root_vel[i, 5])
    f_rr = wp.vec3(foot_pos[i, 0], foot_pos[i, 1], foot_pos[i, 2])
    f_rl = wp.vec3(foot_pos[i, 3], foot_pos[i, 4], foot_pos[i, 5])
    fv_rr = wp.vec3(foot_vel[i, 0], foot_vel[i, 1], foot_vel[i, 2])
    fv_rl = wp.vec3(foot_vel[i, 3], foot_vel[i, 4], foot_vel[i, 5])
    amp_frame(p, q, v, w, joint_q, joint_qd, i, 0, f_rr, f_rl, fv_rr, fv_rl, ground_height[i], out, i)


def compute_amp_frames(
    root_pose: np.ndarray,
    root_vel: np.ndarray,
    joint_q: np.ndarray,
    joint_qd: np.ndarray,
    foot_pos: np.ndarray,
    foot_vel: np.ndarray,
    ground_height: np.ndarray | float = 0.0,
    device: str = "cpu",
) -> np.ndarray:
    """numpy in, numpy out: launches :func:`amp_frame_kernel` (CPU by default). foot_pos / foot_vel may be
    (N, 2, 3) or (N, 6). Returns (N, 31) float32."""
    root_pose = np.asarray(root_pose, dtype=np.float32).reshape(-1, 7)
    n = root_pose.shape[0]
    arrays = {
        "root_vel": (root_vel, 6),
        "joint_q": (joint_q, 12),
        "joint_qd": (joint_qd, 12),
        "foot_pos": (foot_pos, 6),
        "foot_vel": (foot_vel, 6),
    }
    host = {}
    for name, (a, cols) in arrays.items():
        a = np.asarray(a, dtype=np.float32)
        if a.size != n * cols:
            raise ValueError(f"{name}: expected {n} x {cols} values, got shape {a.shape}")
        host[name] = a.reshape(n, cols)
    gh = np.broadcast_to(np.asarray(ground_height, dtype=np.float32), (n,)).copy()
    out = wp.zeros((n, AMP_DIM), dtype=float, device=device)
    wp.launch(
        amp_frame_kernel,
        dim=n,
        inputs=[
            wp.array(root_pose, dtype=float, device=device),
            wp.array(host["root_vel"], dtype=float, device=device),
            wp.array(host["joint_q"], dtype=float, device=device),
            wp.array(host["joint_qd"], dtype=float, device=device),
            wp.array(host["foot_pos"], dtype=float, device=device),
            wp.array(host["foot_vel"], dtype=float, device=device),
            wp.array(gh, dtype=float, device=device),
        ],
        outputs=[out],
        device=device,
    )
    return out.numpy()
