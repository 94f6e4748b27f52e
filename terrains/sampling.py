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
