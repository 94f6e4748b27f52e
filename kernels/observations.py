"""Observation kernels: base state in the biped frame, the `policy` (48), `privileged` (45) and `history` groups.

The *biped frame* is the trunk frame turned +90 deg about its y axis: in the biped stance (trunk pitched -90 deg,
head up) it is aligned with the world, x forward (the belly's side), y left, z up (the trunk's head axis).
Velocities, gravity and commands are expressed in it, so "forward" means what it means for a biped.

Kernels read their inputs and write separate outputs (no input is overwritten), so `wp.Tape` can
differentiate them; noise comes from Warp's counter-based RNG seeded per (seed, step, world).

`policy` (48, each noisy when NoiseCfg.enabled, then scaled):
| slice   | content                                                 | scale       |
|---------|---------------------------------------------------------|-------------|
| 0:3     | base linear velocity, biped frame                       | lin_vel 2.0 |
| 3:6     | base angular velocity, biped frame                      | ang_vel 0.25|
| 6:9     | projected gravity (unit), biped frame                   | 1           |
| 9:12    | commands v_x, v_y, yaw rate                             | 2, 2, 0.25  |
| 12:24   | joint positions - default (biped) pose                  | 1           |
| 24:36   | joint velocities                                        | 0.05        |
| 36:48   | previous action                                         | 1           |

`privileged` (45, noise-free): see PRIVILEGED_LAYOUT.
"""

import warp as wp
from warp_biped.kernels.randomization import Properties
from warp_biped.kernels.rng import Streams, world_counter

# counts and body indices within a world (model order) are robot.py's
from warp_biped.robot import (
    BODIES_PER_LEG,
    FIRST_LEG_BODY,
    FR_FOOT,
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

POLICY_DIM = 48
PRIVILEGED_DIM = 45
HISTORY_LEN = 45

#: The privileged state s^p: the paper's list plus the randomized parameters. (name, first index, size)
PRIVILEGED_LAYOUT = (
    ("ground_friction", 0, 1),
    ("ground_restitution", 1, 1),
    ("foot_contact_forces", 2, 12),  # FR, FL, RR, RL xyz, world frame, x 0.01 [1/N]
    ("external_force", 14, 3),  # push force on the trunk, world frame, x 0.01 [1/N]
    ("external_force_point", 17, 3),  # its application point, trunk frame [m]
    ("collision_states", 20, 13),  # 1 if touching: trunk, hips x4, thighs x4, calves x4
    ("payload_mass", 33, 1),  # [kg]
    ("payload_offset", 34, 3),  # trunk frame [m]
    ("trunk_mass_factor", 37, 1),
    ("leg_mass_factor", 38, 1),  # mean over the 16 leg links
    ("kp_factor", 39, 1),
    ("kd_factor", 40, 1),
    ("base_lin_vel_true", 41, 3),  # biped frame, noise-free, x 2.0
    ("base_height", 44, 1),  # trunk origin above the terrain [m]
)

# trunk -> biped frame: +90 deg about the trunk's y axis
BIPED_OFFSET = wp.constant(wp.quat(0.0, 0.7071067811865476, 0.0, 0.7071067811865476))


@wp.func
def biped_frame(trunk_quat: wp.quat) -> wp.quat:
    return wp.mul(trunk_quat, BIPED_OFFSET)


@wp.kernel
def base_state(
    joint_q: wp.array2d[float],
    root_vel: wp.array2d[float],
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    base_pos: wp.array[wp.vec3],
    base_quat: wp.array[wp.quat],
    lin_vel_b: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    gravity_b: wp.array[wp.vec3],
    foot_pos: wp.array2d[float],
    foot_vel: wp.array2d[float],
):
    """Per world: trunk pose, velocities and gravity in the biped frame, rear-foot positions/velocities (world)."""
    w = wp.tid()
    p = wp.vec3(joint_q[w, 0], joint_q[w, 1], joint_q[w, 2])
    q = wp.normalize(wp.quat(joint_q[w, 3], joint_q[w, 4], joint_q[w, 5], joint_q[w, 6]))
    base_pos[w] = p
    base_quat[w] = q
    qb = biped_frame(q)
    lin_vel_b[w] = wp.quat_rotate_inv(qb, wp.vec3(root_vel[w, 0], root_vel[w, 1], root_vel[w, 2]))
    ang_vel_b[w] = wp.quat_rotate_inv(qb, wp.vec3(root_vel[w, 3], root_vel[w, 4], root_vel[w, 5]))
    gravity_b[w] = wp.quat_rotate_inv(qb, wp.vec3(0.0, 0.0, -1.0))
    for f in range(NUM_REAR_FEET):
        b = w * NUM_BODIES + RR_FOOT + (RL_FOOT - RR_FOOT) * f
        fp = wp.transform_get_translation(body_q[b])
        fv = wp.spatial_top(body_qd[b])  # foot COM = foot origin
        for k in range(3):
            foot_pos[w, 3 * f + k] = fp[k]
            foot_vel[w, 3 * f + k] = fv[k]


@wp.func
def noisy(seed: int, counter: int, x: float, level: float, enabled: int) -> float:
    """x + U(-level, level); one RNG stream per (seed, counter), so every entry of every step differs."""
    if enabled == 0:
        return x
    rng = wp.rand_init(seed, counter)
    return x + level * (2.0 * wp.randf(rng) - 1.0)


@wp.kernel
def policy_obs(
    lin_vel_b: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    gravity_b: wp.array[wp.vec3],
    commands: wp.array2d[float],
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    default_q: wp.array[float],
    last_actions: wp.array2d[float],
    scales: wp.array[float],  # lin_vel, ang_vel, joint_pos, joint_vel, clip
    noise: wp.array[float],  # lin_vel, ang_vel, gravity, joint_pos, joint_vel
    noise_enabled: wp.array[int],  # [0]: 1 = on (an array, so a captured graph follows runtime changes)
    streams: Streams,  # the env's random streams (kernels/rng.py)
    obs: wp.array2d[float],
):
    w = wp.tid()
    noise_on = noise_enabled[0]
    seed = streams.seed
    base = world_counter(streams, w) * POLICY_DIM
    s_lin = scales[0]
    c = scales[4]
    s_ang = scales[1]
    for k in range(3):
        obs[w, k] = wp.clamp(noisy(seed, base + k, lin_vel_b[w][k], noise[0], noise_on) * s_lin, -c, c)
        obs[w, 3 + k] = wp.clamp(noisy(seed, base + 3 + k, ang_vel_b[w][k], noise[1], noise_on) * s_ang, -c, c)
        obs[w, 6 + k] = wp.clamp(noisy(seed, base + 6 + k, gravity_b[w][k], noise[2], noise_on), -c, c)
    obs[w, 9] = wp.clamp(commands[w, 0] * s_lin, -c, c)
    obs[w, 10] = wp.clamp(commands[w, 1] * s_lin, -c, c)
    obs[w, 11] = wp.clamp(commands[w, 2] * s_ang, -c, c)
    for j in range(NUM_JOINTS):
        q = joint_q[w, ROOT_COORDS + j] - default_q[j]
        dq = joint_qd[w, ROOT_DOFS + j]
        obs[w, 12 + j] = wp.clamp(noisy(seed, base + 12 + j, q, noise[3], noise_on) * scales[2], -c, c)
        obs[w, 24 + j] = wp.clamp(noisy(seed, base + 24 + j, dq, noise[4], noise_on) * scales[3], -c, c)
        obs[w, 36 + j] = wp.clamp(last_actions[w, j], -c, c)


@wp.kernel
def privileged_obs(
    props: Properties,  # the randomized properties (kernels/randomization.py)
    contact_forces: wp.array[wp.vec3],
    ext_wrench: wp.array2d[float],
    ext_point: wp.array[wp.vec3],
    lin_vel_b: wp.array[wp.vec3],
    base_height: wp.array[float],
    contact_threshold: float,
    lin_vel_scale: float,
    reset: wp.array[wp.bool],
    obs: wp.array2d[float],
):
    """A world that was just reset has had no physics step in its new state: its contact forces and external
    force are those of the previous episode's last state, so they read as zero (no contact, no push)."""
    w = wp.tid()
    live = wp.where(reset[w], 0.0, 1.0)
    obs[w, 0] = props.friction[w]
    obs[w, 1] = props.restitution[w]
    for f in range(NUM_LEGS):
        fc = contact_forces[w * NUM_BODIES + FR_FOOT + BODIES_PER_LEG * f]  # FR, FL, RR, RL feet
        for k in range(3):
            obs[w, 2 + 3 * f + k] = 0.01 * fc[k] * live
    pt = ext_point[w]
    for k in range(3):
        obs[w, 14 + k] = 0.01 * ext_wrench[w, k] * live
        obs[w, 17 + k] = pt[k] * live
    # collision states as PRIVILEGED_LAYOUT says: trunk, hips FR FL RR RL, thighs x4, calves x4
    obs[w, 20] = wp.where(wp.length(contact_forces[w * NUM_BODIES]) > contact_threshold, live, 0.0)
    for leg in range(NUM_LEGS):
        for part in range(LIMB_PARTS):
            fc = contact_forces[w * NUM_BODIES + FIRST_LEG_BODY + BODIES_PER_LEG * leg + part]
            obs[w, 21 + 4 * part + leg] = wp.where(wp.length(fc) > contact_threshold, live, 0.0)
    obs[w, 33] = props.payload[w]
    po = props.payload_offset[w]
    for k in range(3):
        obs[w, 34 + k] = po[k]
    obs[w, 37] = props.mass_factors[w, 0]
    s = 0.0
    for b in range(1, NUM_BODIES):
        s += props.mass_factors[w, b]
    obs[w, 38] = s / float(NUM_BODIES - 1)
    obs[w, 39] = props.gain_factors[w, 0]
    obs[w, 40] = props.gain_factors[w, 1]
    v = lin_vel_b[w]
    for k in range(3):
        obs[w, 41 + k] = v[k] * lin_vel_scale
    obs[w, 44] = base_height[w]


@wp.kernel
def push_history(
    obs: wp.array2d[float],
    reset: wp.array[wp.bool],
    history: wp.array3d[float],
):
    """history[w] holds the last HISTORY_LEN policy observations, oldest first, the newest = obs[w].
    A world that was reset starts over from zeros (the authors' code never cleared it).
    One thread per (world, observation entry); the shift is in place, which is fine: it is a buffer update,
    not part of a differentiated path."""
    w, j = wp.tid()
    n = history.shape[1]
    if reset[w]:
        for k in range(n - 1):
            history[w, k, j] = 0.0
    else:
        for k in range(n - 1):
            history[w, k, j] = history[w, k + 1, j]
    history[w, n - 1, j] = obs[w, j]


@wp.kernel
def scan_noise_and_scale(
    streams: Streams,  # the env's random streams (kernels/rng.py)
    level: float,  # U(-level, level) [m], before scaling
    enabled: wp.array[int],  # [0]: 1 = noise on
    scale: float,  # ObsScalesCfg.height_scan
    scan: wp.array2d[float],  # (N, 187), in place
):
    """The height scan's observation noise and scale, after `kernels.heights.height_scan` wrote it."""
    w, k = wp.tid()
    v = scan[w, k]
    if enabled[0] != 0 and level > 0.0:
        rng = wp.rand_init(streams.seed, world_counter(streams, w) * 256 + k + 7)
        v = v + level * (2.0 * wp.randf(rng) - 1.0)
    scan[w, k] = v * scale
