"""warp_biped.terrains: procedural terrains (heightfields -> tile grid -> trimesh mesh), curriculum levels.

    from warp_biped.terrains import TerrainCfg, TerrainGrid
    grid = TerrainGrid(TerrainCfg(num_rows=10, num_cols=8))
    grid.heights, grid.origin, grid.horizontal_scale, grid.tile_origins, grid.mesh()

``curriculum.TerrainCurriculum`` (torch) and ``render`` are imported from their modules.
"""

from .grid import TerrainCfg, TerrainGrid, assign_columns
from .heightfields import GENERATORS, TERRAIN_TYPES, generate

__all__ = ["TerrainCfg", "TerrainGrid", "assign_columns", "GENERATORS", "TERRAIN_TYPES", "generate"]
