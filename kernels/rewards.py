"""Reward kernels: the paper's task reward and the regularization terms of docs/design.md, per environment.

`reward_terms` writes every term (already multiplied by its scale x dt) into terms[w, k] in REWARD_TERMS order
and their sum into total[w]; it overwrites none of its inputs, so `wp.Tape` can differentiate it. Feet air time
needs state across steps: `feet_air_time` updates that state first (a separate kernel, not differentiated).

Task (the paper): r^g = w_v exp(-|v*_xy - v_xy|) + w_w exp(-|w*_z - w_z|), velocities in the biped frame.
"""

import warp as wp

from warp_biped.robot import (
    BODIES_PER_LEG,
    FIRST_LEG_BODY,
    FRONT_JOINTS,
    LIMB_PARTS,
    NUM_BODIES,
    NUM_JOINTS,
    NUM_LEGS,
    NUM_REAR_FEET,
    RL_FOOT,
    ROOT_COORDS,
    ROOT_DOFS,
    RR_FOOT,
)

#: Term order of `reward_terms` (and of RewardsCfg scales gathered by the env).
REWARD_TERMS = (
    "tracking_lin_vel",
    "tracking_ang_vel",
    "upright",
    "base_height",
    "lin_vel_z",
    "ang_vel_xy",
    "torques",
    "dof_acc",
    "action_rate",
    "joint_limits",
    "collision",
    "feet_air_time",
    "arm_pose",
    "termination",
    "feet_clearance",
    "alive",
)
NUM_TERMS = len(REWARD_TERMS)


@wp.kernel
def feet_air_time(
    contact_forces: wp.array[wp.vec3],
    threshold: float,
    dt: float,
    air_time: wp.array2d[float],
    last_contact: wp.array2d[int],
    first_contact_air: wp.array2d[float],
):
    """Rear feet: air time so far; at touchdown first_contact_air = the flight's duration, else 0.
    A foot counts as touching if it touches now or touched last step (contacts flicker on the plane)."""
    w, f = wp.tid()
    fz = contact_forces[w * NUM_BODIES + RR_FOOT + (RL_FOOT - RR_FOOT) * f][2]
    contact = fz > threshold
    filt = contact or last_contact[w, f] == 1
    at = air_time[w, f] + dt
    if filt and at > dt * 1.5:
        first_contact_air[w, f] = at
    else:
        first_contact_air[w, f] = 0.0
    if filt:
        air_time[w, f] = 0.0
    else:
        air_time[w, f] = at
    last_contact[w, f] = wp.where(contact, 1, 0)


@wp.func
def _joint_terms(
    w: int,
    torques: wp.array2d[float],
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    last_joint_vel: wp.array2d[float],
    actions: wp.array2d[float],
    last_actions: wp.array2d[float],
    soft_lower: wp.array[float],
    soft_upper: wp.array[float],
    dt: float,
) -> wp.vec4:
    """(sum tau^2, sum joint acceleration^2, sum action rate^2, excursion beyond the soft limits) of world w."""
    tau2 = 0.0
    acc2 = 0.0
    rate2 = 0.0
    lim = 0.0
    for j in range(NUM_JOINTS):
        tau2 += torques[w, j] * torques[w, j]
        dq = joint_qd[w, ROOT_DOFS + j]
        a = (dq - last_joint_vel[w, j]) / dt
        acc2 += a * a
        da = actions[w, j] - last_actions[w, j]
        rate2 += da * da
        q = joint_q[w, ROOT_COORDS + j]
        lim += wp.max(soft_lower[j] - q, 0.0) + wp.max(q - soft_upper[j], 0.0)
    return wp.vec4(tau2, acc2, rate2, lim)


@wp.func
def _limb_collisions(w: int, contact_forces: wp.array[wp.vec3], thr: float) -> float:
    """Hips, thighs and calves in contact (trunk contact terminates, and is penalised by `termination`)."""
    ncol = 0.0
    for leg in range(NUM_LEGS):
        for part in range(LIMB_PARTS):  # hip, thigh, calf
            if wp.length(contact_forces[w * NUM_BODIES + FIRST_LEG_BODY + BODIES_PER_LEG * leg + part]) > thr:
                ncol += 1.0
    return ncol


@wp.func
def _feet_clearance(
    w: int,
    contact_forces: wp.array[wp.vec3],
    thr: float,
    feet_height: wp.array2d[float],
    foot_vel: wp.array2d[float],
    target: float,
    speed_scale: float,
) -> float:
    """Sum over the rear feet in swing of max(target - sole height, 0)^2 x their speed in xy."""
    low = 0.0
    for f in range(NUM_REAR_FEET):
        if contact_forces[w * NUM_BODIES + RR_FOOT + (RL_FOOT - RR_FOOT) * f][2] <= thr:  # in swing
            gap = wp.max(target - feet_height[w, f], 0.0)
            vx = foot_vel[w, 3 * f]
            vy = foot_vel[w, 3 * f + 1]
            speed = wp.sqrt(vx * vx + vy * vy + 1.0e-12)  # (epsilon: a finite gradient at rest)
            if speed_scale > 0.0:  # saturating: a faster swing pays no more than a brisk one
                speed = wp.tanh(speed / speed_scale)
            low += gap * gap * speed
    return low


@wp.kernel
def reward_terms(
    commands: wp.array2d[float],
    lin_vel_b: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    gravity_b: wp.array[wp.vec3],
    base_height: wp.array[float],
    torques: wp.array2d[float],
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    last_joint_vel: wp.array2d[float],
    actions: wp.array2d[float],
    last_actions: wp.array2d[float],
    default_q: wp.array[float],
    soft_lower: wp.array[float],
    soft_upper: wp.array[float],
    contact_forces: wp.array[wp.vec3],
    first_contact_air: wp.array2d[float],
    terminated: wp.array[int],
    feet_height: wp.array2d[float],  # (N, 2) rear soles above the ground under them
    foot_vel: wp.array2d[float],  # (N, 6) rear foot centre velocities, world
    scales: wp.array[float],  # NUM_TERMS, each already x dt
    params: wp.array[float],  # base_height_target, air_time_target, contact_threshold, dt, only_positive,
    # clearance_target, clearance_speed_scale
    terms: wp.array2d[float],
    total: wp.array[float],
):
    w = wp.tid()
    h_target = params[0]
    air_target = params[1]
    thr = params[2]
    dt = params[3]
    v = lin_vel_b[w]
    om = ang_vel_b[w]
    g = gravity_b[w]
    dvx = commands[w, 0] - v[0]
    dvy = commands[w, 1] - v[1]
    r = wp.vector(dtype=float, length=NUM_TERMS)
    r[0] = wp.exp(-wp.sqrt(dvx * dvx + dvy * dvy))
    r[1] = wp.exp(-wp.abs(commands[w, 2] - om[2]))
    r[2] = wp.exp(-5.0 * (g[0] * g[0] + g[1] * g[1]))
    dh = base_height[w] - h_target
    r[3] = dh * dh
    r[4] = v[2] * v[2]
    r[5] = om[0] * om[0] + om[1] * om[1]
    joint = _joint_terms(w, torques, joint_q, joint_qd, last_joint_vel, actions, last_actions, soft_lower, soft_upper,
                         dt)
    r[6] = joint[0]
    r[7] = joint[1]
    r[8] = joint[2]
    r[9] = joint[3]
    r[10] = _limb_collisions(w, contact_forces, thr)
    moving = wp.where(commands[w, 0] * commands[w, 0] + commands[w, 1] * commands[w, 1] > 0.01, 1.0, 0.0)
    air = 0.0
    for f in range(NUM_REAR_FEET):
        t = first_contact_air[w, f]
        if t > 0.0:
            air += t - air_target
    r[11] = air * moving
    arm = 0.0
    for j in range(FRONT_JOINTS):  # front legs FR, FL
        d = joint_q[w, ROOT_COORDS + j] - default_q[j]
        arm += d * d
    r[12] = arm
    r[13] = float(terminated[w])
    r[14] = _feet_clearance(w, contact_forces, thr, feet_height, foot_vel, params[5], params[6])
    # 1 on every step that does not end in a termination (a time-out counts as alive): a scale of -upright
    # cancels the upright term's survival bonus, leaving its tilt shaping
    r[15] = 1.0 - float(terminated[w])
    s = 0.0
    for k in range(NUM_TERMS):
        x = r[k] * scales[k]
        terms[w, k] = x
        s += x
    if params[4] > 0.0:
        s = wp.max(s, 0.0)
    total[w] = s


@wp.kernel
def accumulate_episode(terms: wp.array2d[float], sums: wp.array2d[float]):
    """Per-episode sums of every term (the env zeroes a world's row when it resets)."""
    w, k = wp.tid()
    sums[w, k] = sums[w, k] + terms[w, k]
