"""Numpy reference of the terrain height lookup used by ``kernels/heights.py`` (for tests and host-side tools).

The height between grid vertices is interpolated on the same two triangles per cell as the mesh
(``terrains/mesh.py``: diagonal from vertex (i, j) to (i + 1, j + 1)), not bilinearly: on a non-planar cell
(rough ground) bilinear interpolation departs from the collision surface by up to a quarter of the cell's twist,
the triangle rule matches it exactly away from vertical walls. Points outside the grid clamp to the border.
"""

from __future__ import annotations

import numpy as np


def sample_height_np(heights: np.ndarray, origin, horizontal_scale: float, x, y) -> np.ndarray:
    """Heights (m) at world points ``x``, ``y`` (same shape) on ``heights[i, j]`` at
    ``origin + (i, j) * horizontal_scale``."""
    h = np.asarray(heights, dtype=np.float64)
    nx, ny = h.shape
    u = np.clip((np.asarray(x, dtype=np.float64) - origin[0]) / horizontal_scale, 0.0, nx - 1)
    v = np.clip((np.asarray(y, dtype=np.float64) - origin[1]) / horizontal_scale, 0.0, ny - 1)
    i = np.minimum(np.floor(u).astype(np.int64), nx - 2)
    j = np.minimum(np.floor(v).astype(np.int64), ny - 2)
    fx = u - i
    fy = v - j
    h00, h10, h01, h11 = h[i, j], h[i + 1, j], h[i, j + 1], h[i + 1, j + 1]
    lower = h00 + fx * (h10 - h00) + fy * (h11 - h10)  # triangle (i,j) (i+1,j) (i+1,j+1), where fx >= fy
    upper = h00 + fy * (h01 - h00) + fx * (h11 - h01)  # triangle (i,j) (i+1,j+1) (i,j+1)
    return np.where(fx >= fy, lower, upper)


def sample_mesh_height_np(heights: np.ndarray, sheet_xy: np.ndarray, origin, horizontal_scale: float, x, y):
    """Heights (m) on the mesh's top sheet, vertical walls included: the triangles of ``terrains/mesh.py`` over
    the moved vertex positions ``sheet_xy`` (nx, ny, 2) (``TerrainGrid.sheet_xy``), searched over the 3 x 3 cells
    around each point, the highest covering triangle winning (numpy twin of ``kernels.heights.walled_height``).
    Where none covers (outside the grid), the clamped grid height."""
    h = np.asarray(heights, dtype=np.float64)
    sheet = np.asarray(sheet_xy, dtype=np.float64)
    nx, ny = h.shape
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    px, py = x.ravel(), y.ravel()
    i0 = np.floor((px - origin[0]) / horizontal_scale).astype(np.int64)
    j0 = np.floor((py - origin[1]) / horizontal_scale).astype(np.int64)
    best = np.full(px.shape, -np.inf)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            i, j = i0 + di, j0 + dj
            inside = (i >= 0) & (i < nx - 1) & (j >= 0) & (j < ny - 1)
            i, j = np.clip(i, 0, nx - 2), np.clip(j, 0, ny - 2)
            for (ib, jb), (ic, jc) in (((1, 0), (1, 1)), ((1, 1), (0, 1))):  # the two triangles of cell (i, j)
                a, b, c = sheet[i, j], sheet[i + ib, j + jb], sheet[i + ic, j + jc]
                det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
                flat = np.abs(det) < 1e-10  # a vertical wall covers nothing
                det = np.where(flat, 1.0, det)
                l1 = ((px - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (py - a[:, 1])) / det
                l2 = ((b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (px - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
                l0 = 1.0 - l1 - l2
                z = l0 * h[i, j] + l1 * h[i + ib, j + jb] + l2 * h[i + ic, j + jc]
                cover = inside & ~flat & (l0 >= -1e-6) & (l1 >= -1e-6) & (l2 >= -1e-6)
                best = np.where(cover, np.maximum(best, z), best)
    plain = sample_height_np(h, origin, horizontal_scale, px, py)
    return np.where(np.isfinite(best), best, plain).reshape(x.shape)
