"""The terrain of a BipedEnv: the tile grid, its collision mesh, per-env origins and the curriculum.

`EnvCfg.terrain` selects it: "rough" = the curriculum grid of all types (rows = difficulty levels);
a type name (e.g. "stairs_up", "uniform") = a grid of that type only (`terrain_rows` x `terrain_cols` tiles), every
tile at `terrain_difficulty`.
"""

from __future__ import annotations

import torch
import warp as wp

from .curriculum import TerrainCurriculum
from .grid import TerrainCfg, TerrainGrid
from .heightfields import TERRAIN_TYPES

MIXED_TYPES = ("slope", "stairs")


class TerrainScene:
    """worlds=(start, stop): the scene of those worlds of the `env_cfg.num_envs` (BipedEnv worlds=)."""

    def __init__(self, env_cfg, worlds: tuple[int, int] | None = None):
        name = env_cfg.terrain
        common = dict(tile_size=env_cfg.terrain_tile_size, seed=env_cfg.seed, stone_pit_ramp=env_cfg.stone_pit_ramp)
        if name == "rough":
            tcfg = TerrainCfg(num_rows=env_cfg.terrain_rows, num_cols=env_cfg.terrain_cols,
                              proportions=dict(env_cfg.terrain_proportions), **common)
            curriculum = env_cfg.terrain_curriculum
        elif name in TERRAIN_TYPES or name in MIXED_TYPES:
            tcfg = TerrainCfg.single(
                name, env_cfg.terrain_difficulty, num_rows=env_cfg.terrain_rows, num_cols=env_cfg.terrain_cols, **common
            )
            curriculum = False
        else:
            known = ("plane", "rough") + tuple(TERRAIN_TYPES) + MIXED_TYPES
            raise ValueError(f"EnvCfg.terrain: unknown terrain {name!r}; expected one of {known}")
        self.grid = TerrainGrid(tcfg)
        self.device = wp.get_device(env_cfg.device if env_cfg.device != "cuda" else "cuda:0")
        tdev = "cpu" if self.device.is_cpu else f"cuda:{self.device.ordinal}"
        # start robots on the lower half of the levels; they earn the rest
        max_init = max(0, min(self.grid.tile_origins.shape[0] - 1, self.grid.tile_origins.shape[0] // 2 - 1))
        self.curriculum = TerrainCurriculum(
            self.grid.tile_origins,
            self.grid.tile_size,
            env_cfg.num_envs,
            device=tdev,
            max_init_level=max_init if curriculum else 0,
            enabled=curriculum,
            seed=env_cfg.seed,
            mode=env_cfg.curriculum_mode,
            promote_ratio=env_cfg.curriculum_promote_ratio,
            worlds=worlds,
        )
        if not curriculum and name != "rough":
            # one type: spread the robots over all its tiles, row by row
            rows, cols = self.grid.tile_origins.shape[:2]
            start, stop = worlds or (0, env_cfg.num_envs)
            i = torch.arange(start, stop, device=tdev)
            self.curriculum.levels[:] = i % rows
            self.curriculum.env_origins[:] = self.curriculum.tile_origins[i % rows, (i // rows) % cols]
        self._origins = self.curriculum.env_origins.contiguous()
        self.origins_wp = wp.from_torch(self._origins, dtype=wp.vec3)
        # per-type curriculum progress (a mixed grid only): which column type each env walks, as a one-hot (N, T)
        names = list(dict.fromkeys(self.grid.col_types))
        self.level_type_names = names if curriculum and len(names) > 1 else []
        col_type = torch.tensor([names.index(t) for t in self.grid.col_types], device=tdev)
        self._type_onehot = torch.nn.functional.one_hot(col_type[self.curriculum.types], len(names)).float()
        self._type_counts = self._type_onehot.sum(0).clamp(min=1.0)

    def mesh_arrays(self):
        return self.grid.mesh_arrays()

    def update_curriculum(self, env) -> None:
        """Before the done worlds reset: move them a level up or down by how far they walked."""
        if not self.curriculum.enabled:
            return
        walked = torch.linalg.norm(env.sim.root_pose[:, :2] - self._origins[:, :2], dim=-1)
        t = env.episode_length_buf.float() * env.step_dt
        cmd = torch.linalg.norm(env.commands[:, :2], dim=-1) * t
        fell = env.reset_buf & (env.time_out_buf == 0)  # ended by a termination, not a time-out
        self.curriculum.update_where(env.reset_buf, walked, cmd, fell)  # whole arrays, no host sync
        self._origins.copy_(self.curriculum.env_origins)  # changed only where done

    def set_levels(self, levels: torch.Tensor | None = None, counts=None) -> None:
        """Move the robots' tiles: to `levels` (N,), or drawn from saved level `counts` per column
        (`TerrainCurriculum.resume_from_counts`); the origins the env's kernels read follow."""
        if counts is not None:
            self.curriculum.resume_from_counts(counts)
        else:
            self.curriculum.set_levels(levels)
        self._origins.copy_(self.curriculum.env_origins)

    def mean_level(self) -> torch.Tensor:
        return self.curriculum.mean_level()

    def mean_level_by_type(self) -> dict[str, torch.Tensor]:
        """{"terrain_level/<type>": mean level of the envs on that type's columns} (0-dim tensors, no host sync);
        empty unless the grid mixes types under the curriculum."""
        if not self.level_type_names:
            return {}
        means = self.curriculum.levels.float() @ self._type_onehot / self._type_counts
        return {f"terrain_level/{name}": means[k] for k, name in enumerate(self.level_type_names)}


def make_terrain(env_cfg, worlds: tuple[int, int] | None = None) -> TerrainScene:
    return TerrainScene(env_cfg, worlds)
