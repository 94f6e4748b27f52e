"""Terrain curriculum: each environment lives on one tile (level = row, type = column) and moves between rows.

At reset of some environments, ``update(env_ids, distance_walked, commanded_distance, fell)``, by ``mode``:

"distance" (legged_gym's rule):
  promote  if the robot walked more than half a tile from its origin;
  demote   if it covered less than half of its commanded distance (|command xy| * episode time, m), only when
           that distance is positive: a robot commanded to stand still is never demoted for standing still,
           and nothing is divided by the command.
"command" (walk at the commanded speed to move up):
  promote  if it did not fall, walked more than half a tile, and covered at least ``promote_ratio`` of its
           commanded distance: a robot that crosses half a tile and then stands still stays where it is;
  demote   if it fell (``fell``: a termination, not a time-out), or covered less than half of its commanded
           distance (positive only), so standing still on a hard tile is never the way up, and falling is the
           way down.
Both:
  wrap     robots promoted past the top level go to a uniformly random level (so top-level robots keep
           spreading over the grid rather than piling up); demotion below level 0 stays at 0.
All state is torch tensors on the env's device; no host synchronisation.
"""

from __future__ import annotations

import numpy as np
import torch


def commanded_distance(command_xy: torch.Tensor, episode_time: torch.Tensor | float) -> torch.Tensor:
    """|command xy| (m/s) * time (s) -> distance (m), per environment."""
    return torch.linalg.norm(command_xy, dim=-1) * episode_time


MODES = ("distance", "command")


class TerrainCurriculum:
    """Per-environment tile assignment.

    tile_origins: (num_rows, num_cols, 3) array (``TerrainGrid.tile_origins``), metres.
    tile_size: m (``TerrainGrid.tile_size``). max_init_level: initial levels uniform in [0, max_init_level].
    enabled: False freezes levels (evaluation on a fixed difficulty). mode, promote_ratio: see the module docstring.
    worlds=(start, stop): keep only those environments of the num_envs, with the levels, types and random draws they
    have among all num_envs (every draw is made for all of them and sliced), so slices concatenate to the whole.

    Attributes: levels (N,) long, types (N,) long (columns, spread evenly over environments),
    env_origins (N, 3) float, the origin of each environment's tile.
    """

    def __init__(
        self,
        tile_origins,
        tile_size: float,
        num_envs: int,
        device="cpu",
        max_init_level: int = 0,
        enabled: bool = True,
        seed: int = 0,
        mode: str = "distance",
        promote_ratio: float = 0.8,
        worlds: tuple[int, int] | None = None,
    ):
        origins = torch.as_tensor(np.asarray(tile_origins), dtype=torch.float32, device=device)
        if origins.ndim != 3 or origins.shape[2] != 3:
            raise ValueError(f"tile_origins must have shape (rows, cols, 3), got {tuple(origins.shape)}")
        if not tile_size > 0:
            raise ValueError(f"tile_size must be > 0, got {tile_size!r}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs!r}")
        if mode not in MODES:
            raise ValueError(f"curriculum mode must be one of {MODES}, got {mode!r}")
        if isinstance(promote_ratio, bool) or not (isinstance(promote_ratio, (int, float)) and 0 < promote_ratio <= 1):
            raise ValueError(f"curriculum promote_ratio must be in (0, 1], got {promote_ratio!r}")
        self.mode = mode
        self.promote_ratio = float(promote_ratio)
        self.device = torch.device(device)
        self.tile_origins = origins
        self.num_rows, self.num_cols = origins.shape[:2]
        if not 0 <= max_init_level < self.num_rows:
            raise ValueError(f"max_init_level must be in [0, {self.num_rows - 1}], got {max_init_level!r}")
        self.tile_size = float(tile_size)
        self.enabled = enabled
        start, stop = worlds or (0, num_envs)
        if not 0 <= start < stop <= num_envs:
            raise ValueError(f"curriculum worlds must be (start, stop) within [0, {num_envs}], got {worlds!r}")
        self._all, self._slice = num_envs, slice(start, stop)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self.levels = torch.randint(
            0, max_init_level + 1, (num_envs,), device=self.device, generator=self.generator
        )[self._slice].clone()
        # equal blocks of environments per column, so every type gets the same share of robots
        self.types = torch.div(
            torch.arange(start, stop, device=self.device) * self.num_cols, num_envs, rounding_mode="floor"
        )
        self.env_origins = self.tile_origins[self.levels, self.types].clone()

    def _new_levels(self, levels, distance_walked, commanded_distance, fell=None, every_env: bool = False):
        up = distance_walked > 0.5 * self.tile_size
        short = (commanded_distance > 0) & (distance_walked < 0.5 * commanded_distance)
        if self.mode == "command":
            fell = torch.zeros_like(up) if fell is None else fell.bool()
            up = up & ~fell & (distance_walked >= self.promote_ratio * commanded_distance)
            down = (fell | short) & ~up
        else:
            down = short & ~up
        lv = (levels + up.long() - down.long()).clamp_min(0)
        if every_env:  # one draw per env of all num_envs, this slice's kept: the whole env's stream
            rand = torch.randint(0, self.num_rows, (self._all,), device=self.device, generator=self.generator)
            rand = rand[self._slice]
        else:
            rand = torch.randint(0, self.num_rows, lv.shape, device=self.device, generator=self.generator)
        return torch.where(lv >= self.num_rows, rand, lv)

    def update(self, env_ids: torch.Tensor, distance_walked: torch.Tensor, commanded_distance: torch.Tensor,
               fell: torch.Tensor | None = None) -> None:
        """Move ``env_ids`` up or down a level and refresh their origins.

        distance_walked: (len(env_ids),) m from the tile origin (xy); commanded_distance: (len(env_ids),) m;
        fell: (len(env_ids),) bool, episodes that ended in a termination (mode "command"; None: none fell)."""
        if not self.enabled or env_ids.numel() == 0:
            return
        lv = self._new_levels(self.levels[env_ids], distance_walked, commanded_distance, fell)
        self.levels[env_ids] = lv
        self.env_origins[env_ids] = self.tile_origins[lv, self.types[env_ids]]

    def update_where(self, mask: torch.Tensor, distance_walked: torch.Tensor, commanded_distance: torch.Tensor,
                     fell: torch.Tensor | None = None) -> None:
        """`update` for the environments where ``mask`` (N,) is set, with (N,) distances: whole-array operations
        and no ``nonzero``, so the env step needs no host synchronisation on terrain either."""
        if not self.enabled:
            return
        new = self._new_levels(self.levels, distance_walked, commanded_distance, fell, every_env=True)
        lv = torch.where(mask, new, self.levels)
        self.levels.copy_(lv)
        self.env_origins.copy_(torch.where(mask[:, None], self.tile_origins[lv, self.types], self.env_origins))

    def level_counts(self) -> torch.Tensor:
        """(num_cols, num_rows) long: how many of these environments stand on each tile. The curriculum's progress
        without its per-env assignment, so a resume with any number of environments can continue it
        (`resume_from_counts`)."""
        flat = self.types * self.num_rows + self.levels
        counts = torch.zeros(self.num_cols * self.num_rows, dtype=torch.long, device=self.device)
        counts.index_add_(0, flat, torch.ones_like(flat))
        return counts.view(self.num_cols, self.num_rows)

    def resume_from_counts(self, counts) -> None:
        """Each environment draws its level from the saved `level_counts` of its column (a column with none keeps
        its levels); origins follow. One draw per env of all num_envs, sliced, so worker slices agree."""
        c = torch.as_tensor(np.asarray(counts), dtype=torch.float32, device=self.device)
        if c.shape != (self.num_cols, self.num_rows):
            raise ValueError(f"curriculum level counts have shape {tuple(c.shape)}, this grid needs "
                             f"({self.num_cols}, {self.num_rows}) (columns, rows)")
        if not self.enabled:
            return
        if not torch.isfinite(c).all() or (c < 0).any():
            raise ValueError("curriculum level counts must be finite and >= 0")
        cols = torch.div(torch.arange(self._all, device=self.device) * self.num_cols, self._all, rounding_mode="floor")
        probs = c[cols]
        empty = probs.sum(1) == 0
        probs[empty] = 1.0  # drawn but not used: those keep their levels
        drawn = torch.multinomial(probs, 1, generator=self.generator).squeeze(1)[self._slice]
        self.set_levels(torch.where(empty[self._slice], self.levels, drawn))

    def set_levels(self, levels: torch.Tensor) -> None:
        """Every environment on the given level (N,) of its column; origins follow."""
        self.levels.copy_(levels)
        self.env_origins.copy_(self.tile_origins[self.levels, self.types])

    def mean_level(self) -> torch.Tensor:
        """Mean level over all environments (0-dim tensor; ``.item()`` it outside the step for logging)."""
        return self.levels.float().mean()
