"""Termination kernel: forbidden contacts, base too low or tilted, timeout (flagged as a time-out, not a failure)."""

import warp as wp

from warp_biped.robot import BODY_NAMES, NUM_BODIES, RL_CALF, RL_FOOT, RR_CALF, RR_FOOT

RL_HIP = BODY_NAMES.index("RL_hip")  # a plain int: loop bounds must be constants for Warp to unroll them

#: Bits of `termination_cause` (several can fire in one step); eval reports falls by cause.
CAUSE_CONTACT = wp.constant(1)  #: trunk, hip, thigh, calf or front foot touched something
CAUSE_LOW = wp.constant(2)  #: base below min_base_height above the terrain
CAUSE_TILT = wp.constant(4)  #: trunk's head axis more than max_tilt from world up
CAUSE_NAMES = {CAUSE_CONTACT: "contact", CAUSE_LOW: "base_low", CAUSE_TILT: "tilt"}


@wp.kernel
def terminations(
    contact_forces: wp.array[wp.vec3],
    base_height: wp.array[float],
    gravity_b: wp.array[wp.vec3],
    episode_length: wp.array[int],
    max_episode_length: int,
    contact_threshold: float,
    rear_calf_threshold: wp.array[float],
    min_base_height: float,
    max_tilt: float,
    terminated: wp.array[int],
    time_out: wp.array[int],
    done: wp.array[wp.bool],
    cause: wp.array[int],
):
    """Only the rear feet may touch the ground: a contact of the trunk, a hip, thigh or calf (any leg) or a front
    foot ends the episode; the rear calves' threshold is per world, `rear_calf_threshold[w]`
    (TerminationCfg.rear_calf_force, or inf on the curriculum levels below TerminationCfg.rear_calf_free_levels).
    Tilt = angle between the trunk's head axis and world up (gravity in the biped frame is (0, 0, -1) when upright).
    `cause` gets the CAUSE_* bits that fired (0 when none)."""
    w = wp.tid()
    c = 0
    base = w * NUM_BODIES
    calf_limit = rear_calf_threshold[w]
    for b in range(RR_FOOT):  # trunk, FR hip..foot, FL hip..foot, RR hip..calf
        limit = wp.where(b == RR_CALF, calf_limit, contact_threshold)
        if wp.length(contact_forces[base + b]) > limit:
            c = c | CAUSE_CONTACT
    for b in range(RL_HIP, RL_FOOT):  # RL hip, thigh, calf
        limit = wp.where(b == RL_CALF, calf_limit, contact_threshold)
        if wp.length(contact_forces[base + b]) > limit:
            c = c | CAUSE_CONTACT
    if base_height[w] < min_base_height:
        c = c | CAUSE_LOW
    cos_tilt = wp.clamp(-gravity_b[w][2], -1.0, 1.0)
    if wp.acos(cos_tilt) > max_tilt:
        c = c | CAUSE_TILT
    bad = wp.where(c != 0, 1, 0)
    to = wp.where(episode_length[w] >= max_episode_length, 1, 0)
    cause[w] = c
    terminated[w] = bad
    time_out[w] = wp.where(bad == 1, 0, to)
    done[w] = bad == 1 or to == 1
