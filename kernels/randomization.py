"""Per-world sampling at reset: domain randomization (the paper's Table I), commands, initial states, kicks, pushes.

Each kernel is one thread per world and acts only where `mask[w]` is set, so resetting some worlds leaves the
others untouched. Random numbers come from Warp's counter-based RNG, seeded per (seed, step, world, purpose),
so runs are reproducible.

Restitution: SolverMuJoCo ignores it. Here it sets the damping of the robot's contacts: a MuJoCo contact is a
spring-damper (in acceleration units), and one with damping ratio z returns e = exp(-pi z / sqrt(1 - z^2)) of the
impact speed, so z = -ln(e) / sqrt(pi^2 + ln(e)^2): e = 0 -> z = 1 (critically damped, no bounce), e -> 1 ->
z -> 0 (undamped, full bounce). It is written as MuJoCo's direct solref (-stiffness, -damping) with the stiffness
of a timeconst-0.01 s contact (twice the sim dt; MuJoCo's default 0.02 s let a nearly undamped foot sink 28 mm into
the ground on landing) and damping 2 z sqrt(stiffness). (The standard form
(timeconst, dampratio) would not do: there the damping ratio divides the *stiffness*, and small ratios blow up.)
"""

import warp as wp
from warp_biped.kernels.rng import Streams, world_counter

from warp_biped.robot import NUM_BODIES, NUM_JOINTS, ROOT_DOFS

# timeconst 0.01 s (twice the sim dt, the stiffest MuJoCo keeps stable), dmax 0.95
CONTACT_STIFFNESS = 1.0 / (0.01 * 0.01 * 0.95 * 0.95)

# RNG purposes (distinct streams)
_RNG_PROPS = 1
_RNG_STATE = 2
_RNG_CMD = 3
_RNG_KICK = 4
_RNG_FORCE = 6  # (5: resets.clear_env_buffers)


@wp.func
def restitution_to_dampratio(e: float) -> float:
    e = wp.clamp(e, 1.0e-4, 0.9999)
    le = wp.log(e)
    return -le / wp.sqrt(wp.pi * wp.pi + le * le)


@wp.struct
class Properties:
    """The randomized properties of each world (N,), as sampled: the privileged observation reports them."""

    friction: wp.array[float]
    restitution: wp.array[float]
    payload: wp.array[float]  #: point mass on the trunk [kg]
    payload_offset: wp.array[wp.vec3]  #: its position, trunk frame [m]
    mass_factors: wp.array2d[float]  #: (N, NUM_BODIES) factor on each link's mass and inertia
    gain_factors: wp.array2d[float]  #: (N, 2) kp, kd factors (the Simulator's write_gains applies them)


@wp.struct
class Inertials:
    """Per-body inertial arrays of all worlds (N * NUM_BODIES,), as Newton's model holds them."""

    mass: wp.array[float]
    inv_mass: wp.array[float]
    com: wp.array[wp.vec3]
    inertia: wp.array[wp.mat33]
    inv_inertia: wp.array[wp.mat33]


@wp.kernel
def sample_properties(
    mask: wp.array[wp.bool],
    streams: Streams,  # the env's random streams (kernels/rng.py)
    enabled: int,
    # mass lo,hi, payload lo,hi, payload_offset, friction lo,hi, rest lo,hi, kp lo,hi, kd lo,hi
    ranges: wp.array[float],
    nominal_mass: wp.array[float],  # (NUM_BODIES,)
    nominal_com: wp.array[wp.vec3],  # (NUM_BODIES,)
    nominal_inertia: wp.array[wp.mat33],  # (NUM_BODIES,)
    shapes_per_world: int,
    props: Properties,
    inertials: Inertials,
    shape_mu: wp.array[float],
    shape_solref: wp.array[wp.vec2],
):
    w = wp.tid()
    if not mask[w]:
        return
    rng = wp.rand_init(streams.seed, world_counter(streams, w) * 8 + _RNG_PROPS)
    mu = 1.0
    e = 0.0
    pm = 0.0
    po = wp.vec3(0.0, 0.0, 0.0)
    fkp = 1.0
    fkd = 1.0
    if enabled != 0:
        mu = wp.randf(rng, ranges[5], ranges[6])
        e = wp.randf(rng, ranges[7], ranges[8])
        pm = wp.randf(rng, ranges[2], ranges[3])
        r = ranges[4]
        po = wp.vec3(wp.randf(rng, -r, r), wp.randf(rng, -r, r), wp.randf(rng, -r, r))
        fkp = wp.randf(rng, ranges[9], ranges[10])
        fkd = wp.randf(rng, ranges[11], ranges[12])
    props.friction[w] = mu
    props.restitution[w] = e
    props.payload[w] = pm
    props.payload_offset[w] = po
    props.gain_factors[w, 0] = fkp
    props.gain_factors[w, 1] = fkd
    for b in range(NUM_BODIES):
        f = 1.0
        if enabled != 0:
            f = wp.randf(rng, ranges[0], ranges[1])
        props.mass_factors[w, b] = f
        i = w * NUM_BODIES + b
        m = nominal_mass[b] * f
        c = nominal_com[b]
        inertia = nominal_inertia[b] * f
        if b == 0 and pm > 0.0:
            # a point payload on the trunk: new COM and the parallel-axis terms about it
            mt = m + pm
            cn = (c * m + po * pm) / mt
            d1 = c - cn
            d2 = po - cn
            eye = wp.identity(n=3, dtype=float)
            inertia = (
                inertia + m * (wp.dot(d1, d1) * eye - wp.outer(d1, d1)) + pm * (wp.dot(d2, d2) * eye - wp.outer(d2, d2))
            )
            m = mt
            c = cn
        inertials.mass[i] = m
        inertials.inv_mass[i] = 1.0 / m
        inertials.com[i] = c
        inertials.inertia[i] = inertia
        inertials.inv_inertia[i] = wp.inverse(inertia)
    damping = 2.0 * restitution_to_dampratio(e) * wp.sqrt(CONTACT_STIFFNESS)
    for s in range(shapes_per_world):
        shape_mu[w * shapes_per_world + s] = mu
        shape_solref[w * shapes_per_world + s] = wp.vec2(-CONTACT_STIFFNESS, -damping)


@wp.kernel
def sample_commands(
    mask: wp.array[wp.bool],
    episode_length: wp.array[int],
    resample_steps: int,
    streams: Streams,  # the env's random streams (kernels/rng.py)
    ranges: wp.array[float],  # vx lo,hi, vy lo,hi, yaw lo,hi, zero_below
    fixed: int,
    fixed_cmd: wp.vec3,
    commands: wp.array2d[float],
):
    """New commands for worlds that reset (mask) or whose resampling time came."""
    w = wp.tid()
    if not (mask[w] or (episode_length[w] > 0 and episode_length[w] % resample_steps == 0)):
        return
    if fixed != 0:
        commands[w, 0] = fixed_cmd[0]
        commands[w, 1] = fixed_cmd[1]
        commands[w, 2] = fixed_cmd[2]
        return
    rng = wp.rand_init(streams.seed, world_counter(streams, w) * 8 + _RNG_CMD)
    vx = wp.randf(rng, ranges[0], ranges[1])
    vy = wp.randf(rng, ranges[2], ranges[3])
    yaw = wp.randf(rng, ranges[4], ranges[5])
    if wp.sqrt(vx * vx + vy * vy) < ranges[6]:
        vx = 0.0
        vy = 0.0
    commands[w, 0] = vx
    commands[w, 1] = vy
    commands[w, 2] = yaw


@wp.kernel
def sample_initial_states(
    mask: wp.array[wp.bool],
    streams: Streams,  # the env's random streams (kernels/rng.py)
    origins: wp.array[wp.vec3],
    default_root: wp.array[float],  # (7,) pose on flat ground at z = 0
    default_q: wp.array[float],
    joint_noise: float,
    vel_noise: float,
    random_yaw: int,
    lower: wp.array[float],
    upper: wp.array[float],
    # reference-state initialisation from clips (num_frames may be 0)
    rsi_share: float,
    clip_root: wp.array2d[float],  # (F, 7) trunk pose, clip frame (x, y relative to the clip start)
    clip_vel: wp.array2d[float],  # (F, 6) world
    clip_q: wp.array2d[float],  # (F, 12)
    clip_qd: wp.array2d[float],  # (F, 12)
    root_pose: wp.array2d[float],
    root_vel: wp.array2d[float],
    joint_pos: wp.array2d[float],
    joint_vel: wp.array2d[float],
):
    w = wp.tid()
    if not mask[w]:
        return
    rng = wp.rand_init(streams.seed, world_counter(streams, w) * 8 + _RNG_STATE)
    yaw = 0.0
    if random_yaw != 0:
        yaw = wp.randf(rng, -wp.pi, wp.pi)
    qyaw = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)
    o = origins[w]
    nf = clip_root.shape[0]
    if nf > 0 and wp.randf(rng) < rsi_share:
        f = wp.min(int(wp.randf(rng) * float(nf)), nf - 1)
        # the clip's heading is +x; turn it by the sampled yaw about the frame's own start position
        p = wp.vec3(clip_root[f, 0], clip_root[f, 1], clip_root[f, 2])
        p = wp.quat_rotate(qyaw, wp.vec3(0.0, 0.0, p[2])) + o
        q = wp.mul(qyaw, wp.quat(clip_root[f, 3], clip_root[f, 4], clip_root[f, 5], clip_root[f, 6]))
        v = wp.quat_rotate(qyaw, wp.vec3(clip_vel[f, 0], clip_vel[f, 1], clip_vel[f, 2]))
        om = wp.quat_rotate(qyaw, wp.vec3(clip_vel[f, 3], clip_vel[f, 4], clip_vel[f, 5]))
        for k in range(3):
            root_pose[w, k] = p[k]
            root_vel[w, k] = v[k]
            root_vel[w, 3 + k] = om[k]
        for k in range(4):
            root_pose[w, 3 + k] = q[k]
        for j in range(NUM_JOINTS):
            joint_pos[w, j] = clip_q[f, j]
            joint_vel[w, j] = clip_qd[f, j]
        return
    q0 = wp.quat(default_root[3], default_root[4], default_root[5], default_root[6])
    q = wp.mul(qyaw, q0)
    root_pose[w, 0] = o[0]
    root_pose[w, 1] = o[1]
    root_pose[w, 2] = o[2] + default_root[2] + 0.01  # start 1 cm up so feet never begin inside the ground
    for k in range(4):
        root_pose[w, 3 + k] = q[k]
    for k in range(ROOT_DOFS):
        root_vel[w, k] = wp.randf(rng, -vel_noise, vel_noise)
    for j in range(NUM_JOINTS):
        joint_pos[w, j] = wp.clamp(default_q[j] + wp.randf(rng, -joint_noise, joint_noise), lower[j], upper[j])
        joint_vel[w, j] = 0.0


#: the `disturb` array of kicks_and_pushes and resets.clear_env_buffers, in order (intervals and durations in policy
#: steps): on (1/0), kick interval lo/hi, kick velocity, force lo/hi [N], force fraction, force duration lo/hi,
#: force point radius [m], force-push interval lo/hi (0, 0: force pushes share the kick events)
DISTURBANCE_PARAMS = ("on", "interval_lo", "interval_hi", "kick_vel", "force_lo", "force_hi", "force_fraction",
                      "duration_lo", "duration_hi", "point", "force_interval_lo", "force_interval_hi")


@wp.func
def _start_force_push(
    rng: wp.uint32,
    w: int,
    disturb: wp.array[float],
    push_force: wp.array[wp.vec3],
    push_point: wp.array[wp.vec3],
    push_steps_left: wp.array[int],
) -> wp.uint32:
    """A horizontal force push of random size, heading, point and duration; returns the advanced RNG state."""
    mag = wp.randf(rng, disturb[4], disturb[5])
    heading = wp.randf(rng, 0.0, 2.0 * wp.pi)
    push_force[w] = wp.vec3(mag * wp.cos(heading), mag * wp.sin(heading), 0.0)
    r = disturb[9]
    push_point[w] = wp.vec3(wp.randf(rng, -r, r), wp.randf(rng, -r, r), wp.randf(rng, -r, r))
    push_steps_left[w] = wp.max(1, int(wp.round(wp.randf(rng, disturb[7], disturb[8]))))
    return rng


@wp.kernel
def kicks_and_pushes(
    streams: Streams,  # the env's random streams (kernels/rng.py)
    episode_length: wp.array[int],
    disturb: wp.array[float],  # DISTURBANCE_PARAMS, from the config (a device array: captured graphs follow edits)
    next_kick: wp.array[int],
    next_force: wp.array[int],
    push_force: wp.array[wp.vec3],
    push_point: wp.array[wp.vec3],  # trunk frame
    push_steps_left: wp.array[int],
    joint_q: wp.array2d[float],
    joint_qd: wp.array2d[float],
    ext_wrench: wp.array2d[float],
    ext_point: wp.array[wp.vec3],
):
    """Random disturbances (training) and scheduled force pushes (evaluation API), before physics.
    At each kick event a world gets either a base-velocity kick or, with probability force_fraction, a horizontal
    force push of random size, heading, point and duration, through the same state as the evaluation API, so the
    privileged observation's external force and point are seen in training too. With a force-push interval
    (disturb[10] > 0) force pushes have a timer of their own (next_force) and kick events are velocity kicks only,
    so pushes can be frequent without frequent kicks. A push running (an API push) is never replaced.
    A push applies force F at point r of the trunk as the COM wrench (F, (R r - R c) x F);
    here r is measured from the trunk origin and the small COM offset is neglected in the torque."""
    w = wp.tid()
    own_timer = disturb[10] > 0.0
    if disturb[0] != 0.0 and episode_length[w] >= next_kick[w]:
        rng = wp.rand_init(streams.seed, world_counter(streams, w) * 8 + _RNG_KICK)
        kick_vel = disturb[3]
        force = False
        if disturb[5] > 0.0 and not own_timer:  # no extra draw without force pushes: the kick stream stays
            force = wp.randf(rng) < disturb[6] and push_steps_left[w] == 0
        if force:
            rng = _start_force_push(rng, w, disturb, push_force, push_point, push_steps_left)
        else:
            joint_qd[w, 0] = joint_qd[w, 0] + wp.randf(rng, -kick_vel, kick_vel)
            joint_qd[w, 1] = joint_qd[w, 1] + wp.randf(rng, -kick_vel, kick_vel)
        next_kick[w] = episode_length[w] + int(wp.randf(rng, disturb[1], disturb[2]))
    if disturb[0] != 0.0 and own_timer and disturb[5] > 0.0 and episode_length[w] >= next_force[w]:
        rng = wp.rand_init(streams.seed, world_counter(streams, w) * 8 + _RNG_FORCE)
        if push_steps_left[w] == 0:
            rng = _start_force_push(rng, w, disturb, push_force, push_point, push_steps_left)
        next_force[w] = episode_length[w] + int(wp.randf(rng, disturb[10], disturb[11]))
    if push_steps_left[w] > 0:
        f = push_force[w]
        rot = wp.quat(joint_q[w, 3], joint_q[w, 4], joint_q[w, 5], joint_q[w, 6])
        tq = wp.cross(wp.quat_rotate(rot, push_point[w]), f)
        for k in range(3):
            ext_wrench[w, k] = f[k]
            ext_wrench[w, 3 + k] = tq[k]
        ext_point[w] = push_point[w]
        push_steps_left[w] = push_steps_left[w] - 1
    else:
        for k in range(6):
            ext_wrench[w, k] = 0.0
        ext_point[w] = wp.vec3(0.0, 0.0, 0.0)
