"""The env's random streams: one struct for the four values every sampling kernel seeds Warp's RNG from.

A stream is per (seed, policy step, world of the whole env, purpose): `BipedEnv(worlds=(a, b))` draws for its
worlds exactly what the whole env draws for them (`world0` = a, `worlds` = the whole env's count).
"""

import warp as wp


@wp.struct
class Streams:
    seed: int
    step: wp.array[int]  #: [0]: policy steps so far (kernels.resets.advance counts it)
    worlds: int  #: worlds of the whole env: the stream width
    world0: int  #: this env's first world in the whole env


@wp.func
def world_counter(s: Streams, w: int) -> int:
    """The counter of world `w` (of this env) at this step; kernels spread it over their purposes."""
    return s.step[0] * s.worlds + s.world0 + w


def make_streams(seed: int, step: wp.array, worlds: int, world0: int) -> Streams:
    s = Streams()
    s.seed = int(seed)
    s.step = step
    s.worlds = int(worlds)
    s.world0 = int(world0)
    return s
