"""Clearing the env's per-episode buffers of the worlds that reset (mask), leaving the others untouched."""

import warp as wp
from warp_biped.kernels.rng import Streams, world_counter

from warp_biped.robot import ROOT_DOFS


@wp.kernel
def clear_env_buffers(
    mask: wp.array[wp.bool],
    streams: Streams,  # the env's random streams (kernels/rng.py)
    disturb: wp.array[float],  # randomization.DISTURBANCE_PARAMS: [1], [2] the kick interval, [10], [11] the force
    # pushes' own interval (policy steps)
    episode_length: wp.array[int],
    episode_sums: wp.array2d[float],
    last_actions: wp.array2d[float],
    last_joint_vel: wp.array2d[float],
    air_time: wp.array2d[float],
    last_contact: wp.array2d[int],
    next_kick: wp.array[int],
    next_force: wp.array[int],
    push_steps_left: wp.array[int],
):
    w = wp.tid()
    if not mask[w]:
        return
    episode_length[w] = 0
    for k in range(episode_sums.shape[1]):
        episode_sums[w, k] = 0.0
    for j in range(last_actions.shape[1]):
        last_actions[w, j] = 0.0
        last_joint_vel[w, j] = 0.0
    for f in range(air_time.shape[1]):
        air_time[w, f] = 0.0
        last_contact[w, f] = 1
    rng = wp.rand_init(streams.seed, world_counter(streams, w) * 8 + 5)
    next_kick[w] = int(disturb[1] + (disturb[2] - disturb[1]) * wp.randf(rng))
    next_force[w] = int(disturb[10] + (disturb[11] - disturb[10]) * wp.randf(rng))  # after next_kick's draw
    push_steps_left[w] = 0


@wp.kernel
def advance(
    step: wp.array[int],
    episode_length: wp.array[int],
):
    """Counts policy steps: the global one (seeds the RNG streams) and each world's episode length."""
    w = wp.tid()
    episode_length[w] = episode_length[w] + 1
    if w == 0:
        step[0] = step[0] + 1


@wp.kernel
def remember_step(
    actions: wp.array2d[float],
    joint_qd: wp.array2d[float],
    reset: wp.array[wp.bool],
    last_actions: wp.array2d[float],
    last_joint_vel: wp.array2d[float],
):
    """After rewards: this step's action and joint velocities become the 'last' ones (zero for reset worlds)."""
    w, j = wp.tid()
    if reset[w]:
        last_actions[w, j] = 0.0
        last_joint_vel[w, j] = 0.0
    else:
        last_actions[w, j] = actions[w, j]
        last_joint_vel[w, j] = joint_qd[w, ROOT_DOFS + j]
