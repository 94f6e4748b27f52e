"""Procedural heightfield generators for one terrain tile (numpy, metres).

Every generator is a pure function ``gen(difficulty, size, horizontal_scale, rng) -> np.ndarray`` returning a
float32 array of shape ``(n, n)``, ``n = round(size / horizontal_scale)``. Element ``[i, j]`` is the ground height
in metres at tile-local position ``x = i * horizontal_scale``, ``y = j * horizontal_scale`` (axis 0 is x). The
tile centre is vertex ``[n // 2, n // 2]``; around it a flat spawn square of side ``SPAWN_SIZE`` (1 m) is left at
the tile's local ground level (the stone top, the pyramid top or bottom, ...), so a robot can start there.
Tile borders sit at (or near) height 0, so neighbouring tiles of different types meet without big cliffs.

``difficulty`` is in [0, 1]; the quantities below are linear in it (``d``; gapped stepping stones: the gap is 0.1 m
for every d > 0, and the pit depth is quadratic in d below its ramp):

| type              | parameter                          | d = 0        | d = 1        |
|-------------------|------------------------------------|--------------|--------------|
| ``flat``          | -                                  | 0            | 0            |
| ``uniform``       | noise amplitude a, heights in ±a   | 0.01 m       | 0.05 m       |
| ``wave``          | wave amplitude A (peak to mean)    | 0.0 m        | 0.2 m        |
| ``stepping_stones``| stone side / stone heights in ±h  | 1.575 / 0 m  | 0.075 / 0.05 m |
| ``stepping_stones_gaps``| stone side / gap between stones | 1.575 / 0 m | 0.075 / 0.1 m |
|                   | pit depth (``pit_ramp`` r > 0)     | 0.5 (d / r)^2 m below d = r, 0.5 m from it on |
| ``slope_up/down`` | pyramid slope (rise / run)         | 0.0          | 0.4          |
| ``stairs_up/down``| step height (tread 0.3 m)          | 0.02 m       | 0.12 m       |
| ``obstacles``     | max obstacle height h, ``|z|`` in [0.02, h] | 0.02 m | 0.12 m    |

``slope`` and ``stairs`` pick up or down with probability 1/2 from ``rng`` (a mixed type, as in the paper's
Table II); the ``_up`` / ``_down`` names fix the direction. Gapped stepping-stone pits are ``PIT_DEPTH`` deep, or
less below a difficulty ramp (``pit_depth``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

SPAWN_SIZE = 1.0  # m, side of the flat square left at each tile centre
PIT_DEPTH = 0.5  # m, depth of the pits between stepping stones
STAIR_TREAD = 0.3  # m
ROUGH_LATTICE = 0.2  # m, spacing of the random lattice behind ``uniform`` (keeps slopes under the wall threshold)

Generator = Callable[[float, float, float, np.random.Generator], np.ndarray]


def _lerp(lo: float, hi: float, difficulty: float) -> float:
    return lo + (hi - lo) * difficulty


def _check(difficulty: float, size: float, horizontal_scale: float) -> int:
    if not 0.0 <= difficulty <= 1.0:
        raise ValueError(f"difficulty must be in [0, 1], got {difficulty!r}")
    if not size > 0.0:
        raise ValueError(f"size must be > 0, got {size!r}")
    if not horizontal_scale > 0.0:
        raise ValueError(f"horizontal_scale must be > 0, got {horizontal_scale!r}")
    n = int(round(size / horizontal_scale))
    if n < 4:
        raise ValueError(f"size / horizontal_scale must give at least 4 cells, got {size!r} / {horizontal_scale!r}")
    return n


def _local_coords(n: int, horizontal_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex coordinates relative to the tile centre (m), as an (n, n) pair (x along axis 0)."""
    u = (np.arange(n) - n // 2) * horizontal_scale
    return np.meshgrid(u, u, indexing="ij")


def _spawn_mask(n: int, horizontal_scale: float, margin: float = 0.0) -> np.ndarray:
    x, y = _local_coords(n, horizontal_scale)
    half = 0.5 * SPAWN_SIZE + margin + 1e-6
    return (np.abs(x) <= half) & (np.abs(y) <= half)


def _flatten_spawn(h: np.ndarray, horizontal_scale: float, level: float, ramp: float = 0.0) -> np.ndarray:
    """Set the spawn square to ``level``; with ``ramp`` > 0 blend back to ``h`` over that width (m), so
    continuous terrains get no step at the square's edge."""
    n = h.shape[0]
    x, y = _local_coords(n, horizontal_scale)
    dist = np.maximum(np.abs(x), np.abs(y)) - 0.5 * SPAWN_SIZE  # Chebyshev distance outside the square
    if ramp > 0.0:
        w = np.clip(dist / ramp, 0.0, 1.0)
    else:
        w = (dist > 1e-6).astype(np.float64)
    return level + w * (h - level)


def flat(difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator) -> np.ndarray:
    """Flat ground at height 0 (difficulty has no effect)."""
    n = _check(difficulty, size, horizontal_scale)
    return np.zeros((n, n), dtype=np.float32)


def uniform(difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator) -> np.ndarray:
    """Random rough ground: heights uniform in ±a, a = 0.01 + 0.04 d m (±5 cm at d = 1).

    Drawn on a ``ROUGH_LATTICE`` (0.2 m) lattice and interpolated linearly to the grid, so the steepest slope is
    2a / 0.2 m <= 0.5 (below the usual 0.75 wall threshold: rough ground stays a surface, not little walls)."""
    n = _check(difficulty, size, horizontal_scale)
    a = _lerp(0.01, 0.05, difficulty)
    step = max(ROUGH_LATTICE, horizontal_scale)
    m = int(np.ceil((n - 1) * horizontal_scale / step)) + 1
    lattice = rng.uniform(-a, a, size=(m, m))
    t = np.arange(n) * horizontal_scale / step  # lattice coordinate of every vertex
    i0 = np.minimum(np.floor(t).astype(int), m - 2)
    f = t - i0
    # separable linear interpolation: along x, then along y
    rows = lattice[i0] * (1 - f)[:, None] + lattice[i0 + 1] * f[:, None]
    h = rows[:, i0] * (1 - f)[None, :] + rows[:, i0 + 1] * f[None, :]
    h = _flatten_spawn(h, horizontal_scale, 0.0, ramp=0.5)
    return h.astype(np.float32)


def wave(difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth waves h = A/2 (cos(2 pi x / L) + cos(2 pi y / L)) - A, amplitude A = 0.2 d m, wavelength
    L = size / 2 (two waves per tile; 4 m on 8 m tiles). Heights lie in [-2A, 0]: 0 (a crest) at the tile centre
    and edges, so wave tiles meet their neighbours at ground level. Steepest slope pi A sqrt(2) / L (0.22 at
    d = 1 on 8 m tiles)."""
    n = _check(difficulty, size, horizontal_scale)
    amp = 0.2 * difficulty
    length = size / 2.0
    x, y = _local_coords(n, horizontal_scale)
    k = 2.0 * np.pi / length
    h = 0.5 * amp * (np.cos(k * x) + np.cos(k * y)) - amp
    h = _flatten_spawn(h, horizontal_scale, 0.0, ramp=0.5)
    return h.astype(np.float32)


def pit_depth(difficulty: float, ramp: float = 0.0) -> float:
    """Depth (m) of the stepping-stone pits at ``difficulty``: ``PIT_DEPTH`` (0.5 m) where ``ramp`` is 0 or
    ``difficulty >= ramp``, else ``PIT_DEPTH * (difficulty / ramp)^2``. A ramp lets the curriculum's first gapped
    levels have pits a misstep survives: with 0.5 m pits at every d > 0, trained teachers sat at stone level
    ~0.3-0.5 of 0-9 (they froze at the first gaps and were demoted to the gap-free level 0)."""
    if not ramp >= 0.0:
        raise ValueError(f"pit ramp must be >= 0, got {ramp!r}")
    if ramp == 0.0 or difficulty >= ramp:
        return PIT_DEPTH
    return PIT_DEPTH * (difficulty / ramp) ** 2


def stepping_stones(difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator) -> np.ndarray:
    """Table II's stepping stones, as the paper's authors built them: square blocks of side 1.5 (1.05 - d) m
    (1.575 -> 0.075 m) that touch (no gap), each at its own height drawn uniformly in +-0.05 d m, laid in rows
    along y whose x offset is random (so the block edges do not line up into straight seams). Edges between
    blocks are vertical steps; the spawn square is flat at 0."""
    n = _check(difficulty, size, horizontal_scale)
    stone = max(1, int(round(1.5 * (1.05 - difficulty) / horizontal_scale)))
    hmax = 0.05 * difficulty
    h = np.zeros((n, n), np.float32)
    for y0 in range(0, n, stone):
        x0 = -int(rng.integers(0, stone))  # the row's first block starts inside the tile edge
        for xs in range(x0, n, stone):
            h[max(0, xs) : xs + stone, y0 : y0 + stone] = rng.uniform(-hmax, hmax)
    h[_spawn_mask(n, horizontal_scale)] = 0.0
    return h


def stepping_stones_gaps(
    difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator, pit_ramp: float = 0.0
) -> np.ndarray:
    """Square stones with tops at 0 separated by pits ``pit_depth(difficulty, pit_ramp)`` deep (0.5 m by default).

    An extra type beside Table II's ``stepping_stones``: legged_gym's default gapped geometry, stone side
    1.5 (1.05 - d) m (1.575 -> 0.075 m), gap 0.1 m for d > 0 and none at d = 0 (a flat level the curriculum can
    start from), both in whole cells (at least one). Stones are laid in a regular pattern from the tile edge; the
    spawn square is one big stone."""
    n = _check(difficulty, size, horizontal_scale)
    stone = max(1, int(round(1.5 * (1.05 - difficulty) / horizontal_scale)))
    if difficulty == 0.0:
        return np.zeros((n, n), np.float32)
    gap = max(1, int(round(0.1 / horizontal_scale)))
    period = stone + gap
    idx = np.arange(n) % period
    on = idx >= gap  # each period starts with its gap, so the tile edge is a pit row
    h = np.where(on[:, None] & on[None, :], 0.0, -pit_depth(difficulty, pit_ramp))
    h[_spawn_mask(n, horizontal_scale)] = 0.0
    return h.astype(np.float32)


def _pyramid_slope(difficulty: float, size: float, horizontal_scale: float, up: bool) -> np.ndarray:
    n = _check(difficulty, size, horizontal_scale)
    slope = 0.4 * difficulty
    x, y = _local_coords(n, horizontal_scale)
    half = 0.5 * size
    # run from the tile edge toward the centre, flat on the spawn square
    run = np.clip(half - np.maximum(np.abs(x), np.abs(y)), 0.0, half - 0.5 * SPAWN_SIZE)
    h = slope * run * (1.0 if up else -1.0)
    return h.astype(np.float32)


def slope_up(difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator) -> np.ndarray:
    """Pyramid rising from 0 at the tile edge to a flat top (the spawn square); slope 0.4 d (rise / run)."""
    return _pyramid_slope(difficulty, size, horizontal_scale, up=True)


def slope_down(difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator) -> np.ndarray:
    """Inverted pyramid: falls from 0 at the tile edge to a flat pit bottom (the spawn square); slope 0.4 d."""
    return _pyramid_slope(difficulty, size, horizontal_scale, up=False)


def slope(difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator) -> np.ndarray:
    """``slope_up`` or ``slope_down`` with probability 1/2 each (drawn from ``rng``); slope 0.4 d."""
    return _pyramid_slope(difficulty, size, horizontal_scale, up=bool(rng.random() < 0.5))


def step_height(difficulty: float) -> float:
    """Stair step height (m) at a difficulty: 0.02 + 0.10 d."""
    return _lerp(0.02, 0.12, difficulty)


def _pyramid_stairs(difficulty: float, size: float, horizontal_scale: float, up: bool) -> np.ndarray:
    n = _check(difficulty, size, horizontal_scale)
    rise = step_height(difficulty)
    x, y = _local_coords(n, horizontal_scale)
    half = 0.5 * size
    # step index counted from the tile edge; the last (highest or lowest) step is the central platform,
    # which holds the spawn square
    k_max = int(np.floor((half - 0.5 * SPAWN_SIZE) / STAIR_TREAD + 1e-9))
    k = np.floor((half - np.maximum(np.abs(x), np.abs(y))) / STAIR_TREAD + 1e-9)
    k = np.clip(k, 0, k_max)
    h = rise * k * (1.0 if up else -1.0)
    return h.astype(np.float32)


def stairs_up(difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator) -> np.ndarray:
    """Pyramid stairs rising to the centre: treads 0.3 m, step height 0.02 + 0.10 d m (0.02 -> 0.12 m)."""
    return _pyramid_stairs(difficulty, size, horizontal_scale, up=True)


def stairs_down(difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator) -> np.ndarray:
    """Pyramid stairs falling to the centre: treads 0.3 m, step height 0.02 + 0.10 d m (0.02 -> 0.12 m)."""
    return _pyramid_stairs(difficulty, size, horizontal_scale, up=False)


def stairs(difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator) -> np.ndarray:
    """``stairs_up`` or ``stairs_down`` with probability 1/2 each (drawn from ``rng``); step 0.02 + 0.10 d m."""
    return _pyramid_stairs(difficulty, size, horizontal_scale, up=bool(rng.random() < 0.5))


def obstacle_height(difficulty: float) -> float:
    """Largest discrete-obstacle height (m) at a difficulty: 0.02 + 0.10 d."""
    return _lerp(0.02, 0.12, difficulty)


OBSTACLE_DENSITY = 20.0 / 64.0  # obstacles per m^2 (20 on an 8 m x 8 m tile)
OBSTACLE_SIDES = (0.4, 1.2)  # m, range of obstacle side lengths


def obstacles(difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator) -> np.ndarray:
    """Discrete rectangular blocks on flat ground (0): each block is raised or sunk (sign at random) by
    ``|z|`` uniform in [0.02, h], h = 0.02 + 0.10 d m (0.02 -> 0.12 m); sides uniform in 0.4-1.2 m; about 20
    blocks per 64 m^2. Later blocks overwrite earlier ones where they overlap. The spawn square is cleared."""
    n = _check(difficulty, size, horizontal_scale)
    hmax = obstacle_height(difficulty)
    h = np.zeros((n, n))
    count = max(1, int(round(OBSTACLE_DENSITY * size * size)))
    for _ in range(count):
        wx, wy = (np.maximum(1, np.round(rng.uniform(*OBSTACLE_SIDES, size=2) / horizontal_scale))).astype(int)
        x0 = int(rng.integers(0, max(1, n - wx)))
        y0 = int(rng.integers(0, max(1, n - wy)))
        z = rng.uniform(0.02, hmax) * (1.0 if rng.random() < 0.5 else -1.0)
        h[x0 : x0 + wx, y0 : y0 + wy] = z
    h[_spawn_mask(n, horizontal_scale)] = 0.0
    return h.astype(np.float32)


GENERATORS: dict[str, Generator] = {
    "flat": flat,
    "uniform": uniform,
    "wave": wave,
    "stepping_stones": stepping_stones,
    "stepping_stones_gaps": stepping_stones_gaps,
    "slope": slope,
    "slope_up": slope_up,
    "slope_down": slope_down,
    "stairs": stairs,
    "stairs_up": stairs_up,
    "stairs_down": stairs_down,
    "obstacles": obstacles,
}
TERRAIN_TYPES: tuple[str, ...] = tuple(GENERATORS)


def generate(
    name: str, difficulty: float, size: float, horizontal_scale: float, rng: np.random.Generator,
    pit_ramp: float = 0.0,
) -> np.ndarray:
    """Dispatch by type name; raises ValueError for an unknown name. ``pit_ramp``: gapped stepping stones only
    (``pit_depth``)."""
    if name not in GENERATORS:
        raise ValueError(f"unknown terrain type {name!r}; known: {', '.join(TERRAIN_TYPES)}")
    if name == "stepping_stones_gaps":
        return stepping_stones_gaps(difficulty, size, horizontal_scale, rng, pit_ramp=pit_ramp)
    return GENERATORS[name](difficulty, size, horizontal_scale, rng)


def spawn_level(h: np.ndarray, horizontal_scale: float) -> float:
    """Mean height (m) of the flat spawn square at the tile centre."""
    return float(h[_spawn_mask(h.shape[0], horizontal_scale)].mean())
