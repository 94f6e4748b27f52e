"""PD actuation, external wrenches and state writes: the kernels the Simulator launches every substep or reset.

One thread per (world, joint) or per world. All arrays are the Simulator's own, allocated once; nothing here
allocates, so the substep loop can be captured as a graph.
"""

import warp as wp

from warp_biped.robot import NUM_JOINTS, ROOT_COORDS, ROOT_DOFS


@wp.kernel
def pd_torques(
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    target: wp.array2d[float],
    kp: wp.array2d[float],
    kd: wp.array2d[float],
    effort_limit: wp.array2d[float],
    torque: wp.array2d[float],
    joint_f: wp.array2d[float],
):
    """tau = clip(kp (q* - q) - kd dq, -effort, effort), computed explicitly as legged_gym does, so the torque
    the policy's reward sees is exactly the one applied. joint_q is indexed by coordinates (19 per A1), joint_qd
    and joint_f by DoFs (18 per A1)."""
    w, j = wp.tid()
    q = joint_q[w, ROOT_COORDS + j]
    dq = joint_qd[w, ROOT_DOFS + j]
    lim = effort_limit[w, j]
    tau = wp.clamp(kp[w, j] * (target[w, j] - q) - kd[w, j] * dq, -lim, lim)
    torque[w, j] = tau
    joint_f[w, ROOT_DOFS + j] = tau


@wp.kernel
def pd_gains(
    mask: wp.array[wp.bool],
    factors: wp.array2d[float],
    kp: float,
    kd: float,
    joint_kp: wp.array2d[float],
    joint_kd: wp.array2d[float],
):
    """Per-world gains of the masked worlds: the nominal kp, kd times the world's factors (N, 2) [kp, kd]."""
    w, j = wp.tid()
    if not mask[w]:
        return
    joint_kp[w, j] = kp * factors[w, 0]
    joint_kd[w, j] = kd * factors[w, 1]


@wp.kernel
def apply_body_wrench(
    wrench: wp.array2d[float],
    bodies_per_world: int,
    body: int,
    body_f: wp.array[wp.spatial_vector],
):
    """Adds a world-frame wrench (force 3, torque 3; at the body's COM) on one body of each world."""
    w = wp.tid()
    i = w * bodies_per_world + body
    f = wp.spatial_vector(wrench[w, 0], wrench[w, 1], wrench[w, 2], wrench[w, 3], wrench[w, 4], wrench[w, 5])
    body_f[i] = body_f[i] + f


@wp.kernel
def root_origin_velocity(
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    body_com: wp.array[wp.vec3],
    bodies_per_world: int,
    root_vel: wp.array2d[float],
):
    """Newton's free-joint velocity is the trunk COM's; observations use the trunk frame's origin:
    v_origin = v_com + w x (p_origin - p_com)."""
    w = wp.tid()
    rot = wp.quat(joint_q[w, 3], joint_q[w, 4], joint_q[w, 5], joint_q[w, 6])
    v = wp.vec3(joint_qd[w, 0], joint_qd[w, 1], joint_qd[w, 2])
    om = wp.vec3(joint_qd[w, 3], joint_qd[w, 4], joint_qd[w, 5])
    r = wp.quat_rotate(rot, body_com[w * bodies_per_world])
    vo = v - wp.cross(om, r)
    for k in range(3):
        root_vel[w, k] = vo[k]
        root_vel[w, 3 + k] = om[k]


@wp.kernel
def write_states(
    mask: wp.array[wp.bool],
    root_pose: wp.array2d[float],
    root_vel: wp.array2d[float],
    joint_pos: wp.array2d[float],
    joint_vel: wp.array2d[float],
    body_com: wp.array[wp.vec3],
    bodies_per_world: int,
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
):
    """Writes root pose/velocity (trunk origin, world frame) and joint states into the masked worlds only.
    The root velocity is converted to Newton's COM reference."""
    w = wp.tid()
    if not mask[w]:
        return
    for k in range(ROOT_COORDS):
        joint_q[w, k] = root_pose[w, k]
    rot = wp.normalize(wp.quat(root_pose[w, 3], root_pose[w, 4], root_pose[w, 5], root_pose[w, 6]))
    joint_q[w, 3] = rot[0]
    joint_q[w, 4] = rot[1]
    joint_q[w, 5] = rot[2]
    joint_q[w, 6] = rot[3]
    vo = wp.vec3(root_vel[w, 0], root_vel[w, 1], root_vel[w, 2])
    om = wp.vec3(root_vel[w, 3], root_vel[w, 4], root_vel[w, 5])
    v = vo + wp.cross(om, wp.quat_rotate(rot, body_com[w * bodies_per_world]))
    for k in range(3):
        joint_qd[w, k] = v[k]
        joint_qd[w, 3 + k] = om[k]
    for j in range(NUM_JOINTS):
        joint_q[w, ROOT_COORDS + j] = joint_pos[w, j]
        joint_qd[w, ROOT_DOFS + j] = joint_vel[w, j]


@wp.kernel
def actions_to_targets(
    actions: wp.array2d[float],
    default_q: wp.array[float],
    scale: float,
    clip: float,
    lower: wp.array[float],
    upper: wp.array[float],
    clipped: wp.array2d[float],
    target: wp.array2d[float],
):
    """target = q_default + scale * clip(a); targets beyond the joint range are clamped to it (the PD would
    only push into the limit)."""
    w, j = wp.tid()
    a = wp.clamp(actions[w, j], -clip, clip)
    clipped[w, j] = a
    target[w, j] = wp.clamp(default_q[j] + scale * a, lower[j], upper[j])
