"""Height grid -> triangle mesh (trimesh), with vertical walls where the ground steps.

Each grid cell becomes two triangles split along the diagonal from vertex (i, j) to (i + 1, j + 1); the height
lookup (``terrains/sampling.py``, ``kernels/heights.py``) interpolates on the same triangles.

Vertical walls: a heightfield can only describe a step as a ramp one cell wide, which a foot slides down and
which makes stair edges round. Where the rise between two neighbouring vertices exceeds ``slope_threshold``
times the cell size, we slide the lower vertex sideways (by one cell, along that axis) until it sits right
under the higher one; the cell between them then stands vertical and the lower ground reaches all the way to
the foot of the wall. Only x/y of vertices change, never heights or connectivity, so the mesh stays one grid.

With ``closed=True`` the sheet gets side walls and a bottom (a fan around one centre vertex), which makes it a
closed, consistently wound (watertight) solid.
"""

from __future__ import annotations

import numpy as np


def wall_offsets(
    heights: np.ndarray, horizontal_scale: float, slope_threshold: float | np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex sideways moves in cells (int8 arrays, values -1, 0, 1) along x (axis 0) and y (axis 1).

    ``slope_threshold``: one value, or one per vertex (shape of ``heights``, inf = never a wall); a neighbour pair
    uses the smaller of its two vertices' thresholds."""
    h = np.asarray(heights, dtype=np.float64)
    mx = np.zeros(h.shape, dtype=np.int8)
    my = np.zeros(h.shape, dtype=np.int8)
    if slope_threshold is None:
        return mx, my
    lim = np.broadcast_to(np.asarray(slope_threshold, dtype=np.float64) * horizontal_scale, h.shape)
    lx = np.minimum(lim[1:, :], lim[:-1, :])
    ly = np.minimum(lim[:, 1:], lim[:, :-1])
    dx = h[1:, :] - h[:-1, :]
    mx[:-1, :] += dx > lx  # next vertex along +x much higher: move under it
    mx[1:, :] -= -dx > lx  # previous vertex much higher: move back under it
    dy = h[:, 1:] - h[:, :-1]
    my[:, :-1] += dy > ly
    my[:, 1:] -= -dy > ly
    return mx, my


def sheet_xy(heights: np.ndarray, origin, horizontal_scale: float, slope_threshold) -> np.ndarray:
    """(nx, ny, 2) float32 xy of the mesh's top-sheet vertices: the grid's, moved sideways under the walls."""
    s = float(horizontal_scale)
    mx, my = wall_offsets(heights, s, slope_threshold)
    ii, jj = np.meshgrid(np.arange(mx.shape[0]), np.arange(mx.shape[1]), indexing="ij")
    return np.stack([origin[0] + (ii + mx) * s, origin[1] + (jj + my) * s], -1).astype(np.float32)


def _boundary_loop(nx: int, ny: int) -> np.ndarray:
    """Indices of the grid's rim vertices, counter-clockwise seen from above (x right, y up)."""
    idx = np.arange(nx * ny).reshape(nx, ny)
    return np.concatenate([idx[:-1, 0], idx[-1, :-1], idx[:0:-1, -1], idx[0, :0:-1]])


def heightfield_to_mesh(
    heights: np.ndarray,
    origin,
    horizontal_scale: float,
    slope_threshold: float | np.ndarray | None = 0.75,
    closed: bool = True,
    bottom_depth: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float32 (m, world frame) and faces (F, 3) int32, counter-clockwise seen from above.

    heights[i, j] sits at (origin[0] + i * s, origin[1] + j * s); vertex index i * ny + j for the top sheet.
    ``bottom_depth``: how far below the lowest point the closing bottom lies (m)."""
    h = np.asarray(heights, dtype=np.float32)
    nx, ny = h.shape
    s = float(horizontal_scale)
    top = np.concatenate([sheet_xy(h, origin, s, slope_threshold), h[..., None]], axis=-1).reshape(-1, 3)

    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]  # (i,j) (i+1,j) (i+1,j+1) (i,j+1)
    faces = [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    verts = [top]
    if closed:
        rim = _boundary_loop(nx, ny)
        z0 = float(h.min()) - bottom_depth
        bottom = top[rim].copy()
        bottom[:, 2] = z0
        centre = np.array([[origin[0] + 0.5 * (nx - 1) * s, origin[1] + 0.5 * (ny - 1) * s, z0]])
        nb = len(rim)
        bot = nx * ny + np.arange(nb)  # index of the bottom copy of each rim vertex
        top_a, top_b = rim, np.roll(rim, -1)
        bot_a, bot_b = bot, np.roll(bot, -1)
        ctr = np.full(nb, nx * ny + nb)
        faces += [
            np.stack([top_a, bot_a, bot_b], -1),  # side walls, normals outward
            np.stack([top_a, bot_b, top_b], -1),
            np.stack([ctr, bot_b, bot_a], -1),  # bottom fan, normals down
        ]
        verts += [bottom, centre]
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.int32)


def grid_to_trimesh(grid, slope_threshold: float | None = 0.75, closed: bool = True):
    """``TerrainGrid`` -> ``trimesh.Trimesh`` (unprocessed, so vertex/face order is the grid order above)."""
    import trimesh

    v, f = heightfield_to_mesh(grid.heights, grid.origin, grid.horizontal_scale, slope_threshold, closed)
    return trimesh.Trimesh(vertices=v, faces=f, process=False)


def export(grid_or_mesh, path: str) -> None:
    """Write the grid's mesh (or a given trimesh) to ``path``; the format follows the suffix (.obj, .ply, .stl)."""
    mesh = grid_or_mesh.mesh() if hasattr(grid_or_mesh, "mesh") and callable(grid_or_mesh.mesh) else grid_or_mesh
    mesh.export(path)
