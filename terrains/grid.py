"""Tile grid: a ``TerrainCfg`` becomes one height array of ``num_rows x num_cols`` tiles plus a flat border.

Layout (world frame, metres): tile ``(r, c)`` covers ``x in [r L, (r + 1) L)``, ``y in [c L, (c + 1) L)`` with
``L = tile_size``; row r is a difficulty level, column c a terrain type. ``heights[i, j]`` is the ground height at
``x = origin[0] + i * horizontal_scale``, ``y = origin[1] + j * horizontal_scale``, where ``origin`` is
``(-border, -border)`` (the border is flat at height 0 around the tiles).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from warp_biped.checks import check_number

from . import heightfields as hf

MODES = ("plane", "trimesh", "heightfield")

DEFAULT_PROPORTIONS = {
    "flat": 1.0,
    "uniform": 1.0,
    "wave": 1.0,
    "stepping_stones": 1.0,
    "slope": 1.0,
    "stairs": 2.0,
    "obstacles": 1.0,
}


def check_proportions(props, where: str) -> None:
    """Type -> weight of a tile grid (TerrainCfg.proportions, EnvCfg.terrain_proportions): a ValueError naming `where`
    and the bad entry unless it is a non-empty mapping of known types to finite weights >= 0 with a positive sum."""
    if not isinstance(props, dict) or not props:
        raise ValueError(f"{where} must be a non-empty mapping type -> weight, got {props!r}")
    for name, w in props.items():
        if name not in hf.GENERATORS:
            raise ValueError(f"{where}: unknown terrain type {name!r} (known: {', '.join(hf.TERRAIN_TYPES)})")
        if isinstance(w, bool) or not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0):
            raise ValueError(f"{where}[{name!r}] must be a finite weight >= 0, got {w!r}")
    if not sum(props.values()) > 0:
        raise ValueError(f"{where}: weights must sum to a positive value, got {props!r}")


def check_difficulty(value, where: str, allow_none: bool = False) -> None:
    """A difficulty in [0, 1] (TerrainCfg.difficulty / stone_pit_ramp, EnvCfg.terrain_difficulty / stone_pit_ramp):
    a ValueError naming `where` and the value otherwise (None passes where `allow_none`)."""
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
        raise ValueError(f"{where} must be a difficulty in [0, 1]{' or None' if allow_none else ''}, got {value!r}")


@dataclass
class TerrainCfg:
    """Terrain configuration. Lengths in metres.

    mode: "plane" (no heightfield: every tile flat, heights all 0), "trimesh" (collide with ``TerrainGrid.mesh()``)
        or "heightfield" (collide with the height array itself).
    tile_size: side of a square tile (m).
    horizontal_scale: grid spacing (m); ``tile_size`` and ``border_width`` are rounded to whole cells.
    vertical_scale: if set, heights are rounded to multiples of it (m); None keeps float heights.
    border_width: flat band (height 0) around the tile grid (m), may be 0.
    num_rows: difficulty levels; row r has difficulty r / (num_rows - 1) (0 for one row) unless ``difficulty``.
    num_cols: columns, shared out among types by ``proportions``.
    proportions: type name -> weight (>= 0, sum > 0); columns are assigned in proportion by largest remainders,
        in dict order, each type's columns contiguous.
    difficulty: fixed difficulty in [0, 1] for every tile (evaluation); None for the row ladder.
    slope_threshold: cells steeper than this (rise / run) become vertical walls in the mesh; None: no walls.
    step_slope_threshold: the same on tiles of STEPPED_TYPES, whose heights are flat pieces with steps between
        (stairs, obstacles, stepping stones): 0.05 makes every rise above 5 mm per 0.1 m cell a wall, so a 5 cm
        stair is a step, not the 0.1 m ramp the general threshold leaves below 7.5 cm. None: use slope_threshold.
    seed: seeds every tile's rng (each tile its own stream from (seed, row, col)).
    stone_pit_ramp: gapped stepping-stone pits reach their full 0.5 m depth at this difficulty and are shallower below
        it (``heightfields.pit_depth``); 0: full depth at every difficulty.
    """

    mode: str = "trimesh"
    tile_size: float = 8.0
    horizontal_scale: float = 0.1
    vertical_scale: float | None = None
    border_width: float = 4.0
    num_rows: int = 10
    num_cols: int = 8
    proportions: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_PROPORTIONS))
    difficulty: float | None = None
    slope_threshold: float | None = 0.75
    step_slope_threshold: float | None = 0.05
    seed: int = 0
    stone_pit_ramp: float = 0.0

    def __post_init__(self) -> None:
        self.validate()

    @classmethod
    def single(cls, terrain_type: str, difficulty: float, num_rows: int = 1, num_cols: int = 1, **kw) -> TerrainCfg:
        """A grid of one type at one fixed difficulty (evaluation), e.g. ``TerrainCfg.single("stairs", 0.5)``."""
        return cls(num_rows=num_rows, num_cols=num_cols, proportions={terrain_type: 1.0}, difficulty=difficulty, **kw)

    def validate(self) -> None:
        def bad(name: str, value, why: str):
            raise ValueError(f"TerrainCfg.{name} {why}, got {value!r}")

        if self.mode not in MODES:
            bad("mode", self.mode, f"must be one of {MODES}")
        for name in ("tile_size", "horizontal_scale"):
            check_number(getattr(self, name), f"TerrainCfg.{name}", 0, low_open=True)
        check_number(self.vertical_scale, "TerrainCfg.vertical_scale", 0, low_open=True, allow_none=True)
        check_number(self.border_width, "TerrainCfg.border_width", 0)
        for name in ("num_rows", "num_cols"):
            check_number(getattr(self, name), f"TerrainCfg.{name}", 1, integer=True)
        check_number(self.seed, "TerrainCfg.seed", 0, integer=True)
        if round(self.tile_size / self.horizontal_scale) < 4:
            bad("tile_size", self.tile_size, f"must span at least 4 cells of horizontal_scale={self.horizontal_scale}")
        check_proportions(self.proportions, "TerrainCfg.proportions")
        check_difficulty(self.difficulty, "TerrainCfg.difficulty", allow_none=True)
        check_difficulty(self.stone_pit_ramp, "TerrainCfg.stone_pit_ramp")
        for name in ("slope_threshold", "step_slope_threshold"):
            check_number(getattr(self, name), f"TerrainCfg.{name}", 0, low_open=True, allow_none=True)

    def replace(self, **changes) -> TerrainCfg:
        return dataclasses.replace(self, **changes)


#: tile types built of flat pieces with steps between them: every step of them is a wall (step_slope_threshold);
#: tests/test_terrains.py finds every generator whose tiles are made of steps and checks that it is listed here
STEPPED_TYPES = ("stairs", "stairs_up", "stairs_down", "obstacles", "stepping_stones", "stepping_stones_gaps")


def assign_columns(proportions: dict[str, float], num_cols: int) -> list[str]:
    """Type of each column: counts proportional to the weights (largest-remainder rounding, ties to the earlier
    type), contiguous blocks in dict order. E.g. {uniform: 1, stairs: 3} over 8 columns -> 2 + 6."""
    names = list(proportions)
    w = np.array([proportions[k] for k in names], dtype=np.float64)
    quota = w / w.sum() * num_cols
    counts = np.floor(quota + 1e-9).astype(int)
    rest = num_cols - counts.sum()
    order = sorted(range(len(names)), key=lambda i: (-(quota[i] - counts[i]), i))
    for i in order[:rest]:
        counts[i] += 1
    return [name for name, k in zip(names, counts, strict=True) for _ in range(k)]


class TerrainGrid:
    """The tile grid built from a ``TerrainCfg``.

    Attributes (lengths in metres, arrays numpy):
      cfg, horizontal_scale, tile_cells (cells per tile side), border_cells, border (= border_cells * scale)
      heights: float32 (nx, ny), heights[i, j] at world (origin[0] + i * scale, origin[1] + j * scale)
      origin: float64 (2,) world xy of heights[0, 0] (= -border, -border)
      col_types: list[str] (num_cols,); tile_types: object array (num_rows, num_cols) of type names as configured
      tile_variants: like tile_types, with the mixed types resolved ("stairs" -> "stairs_up" / "stairs_down",
        "slope" -> "slope_up" / "slope_down", read off the built tile; a flat d = 0 slope stays "slope")
      row_difficulty: float32 (num_rows,); tile_difficulty: float32 (num_rows, num_cols)
      tile_origins: float32 (num_rows, num_cols, 3): tile centre xy and the spawn-square height
    """

    def __init__(self, cfg: TerrainCfg):
        cfg.validate()
        self.cfg = cfg
        s = float(cfg.horizontal_scale)
        self.horizontal_scale = s
        self.tile_cells = n = int(round(cfg.tile_size / s))
        self.tile_size = n * s  # the size actually built, after rounding to cells
        self.border_cells = b = int(round(cfg.border_width / s))
        self.border = b * s
        self.origin = np.array([-self.border, -self.border], dtype=np.float64)
        R, C = cfg.num_rows, cfg.num_cols

        if cfg.difficulty is not None:
            self.row_difficulty = np.full(R, cfg.difficulty, dtype=np.float32)
        else:
            self.row_difficulty = (np.arange(R) / max(R - 1, 1)).astype(np.float32)
        self.col_types = ["flat"] * C if cfg.mode == "plane" else assign_columns(cfg.proportions, C)
        self.tile_types = np.array([[t for t in self.col_types] for _ in range(R)], dtype=object)
        self.tile_difficulty = np.repeat(self.row_difficulty[:, None], C, axis=1)

        heights = np.zeros((R * n + 2 * b, C * n + 2 * b), dtype=np.float32)
        origins = np.zeros((R, C, 3), dtype=np.float32)
        self.tile_variants = self.tile_types.copy()
        for r in range(R):
            for c in range(C):
                rng = np.random.default_rng([cfg.seed, r, c])
                tile = hf.generate(self.col_types[c], float(self.row_difficulty[r]), self.tile_size, s, rng,
                                   pit_ramp=cfg.stone_pit_ramp)
                if cfg.vertical_scale is not None:
                    tile = (np.round(tile / cfg.vertical_scale) * cfg.vertical_scale).astype(np.float32)
                heights[b + r * n : b + (r + 1) * n, b + c * n : b + (c + 1) * n] = tile
                origins[r, c] = ((r + 0.5) * self.tile_size, (c + 0.5) * self.tile_size, hf.spawn_level(tile, s))
                if self.col_types[c] in ("stairs", "slope") and origins[r, c, 2] != 0:
                    self.tile_variants[r, c] = self.col_types[c] + ("_up" if origins[r, c, 2] > 0 else "_down")
        self.heights = heights
        self.tile_origins = origins
        self.wall_threshold = self._wall_threshold()
        self._mesh = None
        self._sheet_xy = None

    def _wall_threshold(self) -> np.ndarray | None:
        """Per-vertex slope threshold of the mesh's walls (float32, shape of heights), or None (no walls)."""
        cfg = self.cfg
        if cfg.slope_threshold is None:
            return None
        out = np.full(self.heights.shape, cfg.slope_threshold, dtype=np.float32)
        if cfg.step_slope_threshold is not None:
            n, b = self.tile_cells, self.border_cells
            for c, t in enumerate(self.col_types):
                if t in STEPPED_TYPES:
                    out[b : b + cfg.num_rows * n, b + c * n : b + (c + 1) * n] = cfg.step_slope_threshold
        return out

    @property
    def shape(self) -> tuple[int, int]:
        return self.heights.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the height grid's vertices (m)."""
        nx, ny = self.heights.shape
        s = self.horizontal_scale
        return (self.origin[0], self.origin[0] + (nx - 1) * s, self.origin[1], self.origin[1] + (ny - 1) * s)

    def height_at(self, x: np.ndarray, y: np.ndarray, walls: bool = True) -> np.ndarray:
        """Ground height (m) at world xy, the numpy reference of the Warp sampler: on the mesh's top sheet, vertical
        walls included (``walls=False``: the grid's own triangles, which ramp over a cell at walls); clamped to the
        border."""
        from .sampling import sample_height_np, sample_mesh_height_np

        if walls:
            return sample_mesh_height_np(self.heights, self.sheet_xy(), self.origin, self.horizontal_scale, x, y)
        return sample_height_np(self.heights, self.origin, self.horizontal_scale, x, y)

    def mesh_arrays(self, closed: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Collision mesh as plain arrays for the simulator: vertices (V, 3) float32 (m, world frame) and faces
        (F, 3) int32, walls made with ``wall_threshold`` (the config's two thresholds, see ``terrains/mesh.py``)."""
        from .mesh import heightfield_to_mesh

        return heightfield_to_mesh(self.heights, self.origin, self.horizontal_scale, self.wall_threshold, closed)

    def sheet_xy(self) -> np.ndarray:
        """(nx, ny, 2) float32 xy of the mesh's top-sheet vertices (``terrains.mesh.sheet_xy``): the mesh's first
        nx * ny vertices. Computed once (the sampler, the Simulator's limb contacts and every ``height_at`` call
        read it); read-only."""
        if self._sheet_xy is None:
            from .mesh import sheet_xy

            self._sheet_xy = sheet_xy(self.heights, self.origin, self.horizontal_scale, self.wall_threshold)
            self._sheet_xy.flags.writeable = False
        return self._sheet_xy

    def sim_grid(self) -> tuple:
        """``SimCfg.terrain_grid`` of this grid's mesh: (heights, origin, horizontal scale, sheet_xy())."""
        return self.heights, self.origin, self.horizontal_scale, self.sheet_xy()

    def mesh(self, slope_threshold: float | None = "cfg"):
        """The grid as one ``trimesh.Trimesh`` (cached for the config's threshold); vertices (V, 3) float,
        faces (F, 3) int via ``.vertices`` / ``.faces``."""
        from .mesh import grid_to_trimesh

        if slope_threshold == "cfg":
            if self._mesh is None:
                self._mesh = grid_to_trimesh(self, self.wall_threshold)
            return self._mesh
        return grid_to_trimesh(self, slope_threshold)
