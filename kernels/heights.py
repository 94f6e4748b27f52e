"""Terrain height sampling on the device: point heights, the 187-point height scan, base height above ground.

The terrain is a height grid ``grid[i, j]`` (m) at world ``(origin.x + i * s, origin.y + j * s)``, s the
horizontal scale (``terrains/grid.py``). Between vertices the height is interpolated on the mesh's own two
triangles per cell (diagonal (i, j) - (i + 1, j + 1), as ``terrains/mesh.py`` builds them), which equals the
collision mesh exactly away from vertical walls; plain bilinear interpolation would not on twisted (rough) cells.
Near a wall the mesh is vertical where the grid ramps over one cell: there ``terrains/mesh.py`` slides the
step's lower vertices under the higher ones, and ``walled_height`` interpolates on those moved vertices (the
mesh's top sheet, searched over the 3 x 3 cells around the point), so every lookup equals the collision mesh,
walls included. Cells with no moved vertex nearby (flagged by ``walled_cells``) take the grid's triangles
directly. Points outside the grid clamp to the border vertices.

Height scan (``height_scan`` group, 187 values): a 17 x 11 grid of points, x in -0.8..0.8 m, y in -0.5..0.5 m,
0.1 m apart, in the base's heading frame (rotated by the base yaw only, the twist of the base quaternion about
world z, so pitch and roll don't tilt the scan),
placed at the base xy. Point k = ix * 11 + iy (x outer, y inner). Value = clip(base_z - h - offset, -clip, clip):
positive when the ground is below the base; ``offset`` (m, default 0) lets the env centre the values, e.g.
at the nominal base height.

All kernels are one thread per world (or world x point), with no allocation; ``HeightSampler`` holds the device
grid and the preallocated outputs, so its calls can be captured in a graph.
"""

from __future__ import annotations

import numpy as np
import warp as wp

SCAN_NX = 17
SCAN_NY = 11
SCAN_SPACING = 0.1  # m
#: flat ground (the plane) as a height grid: all-zero 2 x 2 heights, origin, scale spanning +-10 km, so the plane
#: and terrain share one lookup
PLANE_GRID = (np.zeros((2, 2), np.float32), (-1.0e4, -1.0e4), 2.0e4)
NO_HEIGHT = wp.constant(-1.0e9)  #: "no triangle covers the point"


def scan_points_xy() -> np.ndarray:
    """(187, 2) float32 scan offsets (m) in the heading frame, point k = ix * 11 + iy."""
    x = (np.arange(SCAN_NX) - (SCAN_NX - 1) / 2) * SCAN_SPACING
    y = (np.arange(SCAN_NY) - (SCAN_NY - 1) / 2) * SCAN_SPACING
    gx, gy = np.meshgrid(x, y, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=-1).astype(np.float32)


@wp.func
def terrain_height(grid: wp.array2d[float], origin: wp.vec2, inv_scale: float, x: float, y: float) -> float:
    """Ground height (m) at world (x, y): triangle interpolation, clamped to the grid."""
    nx = grid.shape[0]
    ny = grid.shape[1]
    u = wp.clamp((x - origin[0]) * inv_scale, 0.0, float(nx - 1))
    v = wp.clamp((y - origin[1]) * inv_scale, 0.0, float(ny - 1))
    i = wp.min(int(wp.floor(u)), nx - 2)
    j = wp.min(int(wp.floor(v)), ny - 2)
    fx = u - float(i)
    fy = v - float(j)
    h00 = grid[i, j]
    h11 = grid[i + 1, j + 1]
    if fx >= fy:
        h10 = grid[i + 1, j]
        return h00 + fx * (h10 - h00) + fy * (h11 - h10)
    h01 = grid[i, j + 1]
    return h00 + fy * (h01 - h00) + fx * (h11 - h01)


@wp.func
def _cover(
    sheet: wp.array2d[wp.vec2], heights: wp.array2d[float], ia: int, ja: int, ib: int, jb: int, ic: int, jc: int,
    x: float, y: float,
) -> float:
    """Height of triangle (a, b, c) of the sheet at (x, y) if it covers the point, else NO_HEIGHT."""
    a = sheet[ia, ja]
    b = sheet[ib, jb]
    c = sheet[ic, jc]
    det = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])
    if wp.abs(det) < 1.0e-10:  # a vertical wall: covers no area
        return NO_HEIGHT
    l1 = ((x - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (y - a[1])) / det
    l2 = ((b[0] - a[0]) * (y - a[1]) - (x - a[0]) * (b[1] - a[1])) / det
    l0 = 1.0 - l1 - l2
    eps = -1.0e-6
    if l0 < eps or l1 < eps or l2 < eps:
        return NO_HEIGHT
    return l0 * heights[ia, ja] + l1 * heights[ib, jb] + l2 * heights[ic, jc]


@wp.struct
class Ground:
    """The terrain as ``walled_height`` reads it, one argument for the kernels: the height grid, the mesh's
    top-sheet vertex xy, the cells that need the walled search, the grid's origin and 1 / horizontal scale."""

    heights: wp.array2d[float]
    sheet: wp.array2d[wp.vec2]
    walled: wp.array2d[wp.int32]
    origin: wp.vec2
    inv_scale: float


@wp.func
def walled_height(g: Ground, x: float, y: float) -> float:
    """Height of the terrain mesh's top sheet at world (x, y): vertices at ``g.sheet`` (moved under walls), the
    triangles of ``terrains/mesh.py`` (diagonal (i, j) - (i + 1, j + 1)). The highest covering triangle wins (on a
    wall's line both sides cover it); outside the grid, the clamped grid height. Cells with no moved vertex
    within reach (``g.walled`` 0, most of them) take the grid's own triangles directly."""
    heights = g.heights
    sheet = g.sheet
    origin = g.origin
    inv_scale = g.inv_scale
    nx = heights.shape[0]
    ny = heights.shape[1]
    i0 = int(wp.floor((x - origin[0]) * inv_scale))
    j0 = int(wp.floor((y - origin[1]) * inv_scale))
    if g.walled[wp.clamp(i0, 0, nx - 2), wp.clamp(j0, 0, ny - 2)] == 0:
        return terrain_height(heights, origin, inv_scale, x, y)
    best = float(NO_HEIGHT)
    for di in range(3):
        i = i0 - 1 + di
        if i >= 0 and i < nx - 1:
            for dj in range(3):
                j = j0 - 1 + dj
                if j >= 0 and j < ny - 1:
                    best = wp.max(best, _cover(sheet, heights, i, j, i + 1, j, i + 1, j + 1, x, y))
                    best = wp.max(best, _cover(sheet, heights, i, j, i + 1, j + 1, i, j + 1, x, y))
    if best == NO_HEIGHT:
        return terrain_height(heights, origin, inv_scale, x, y)
    return best


@wp.kernel
def ground_heights_at(g: Ground, points: wp.array[wp.vec2], out: wp.array[float]):
    """``walled_height`` at each point (for tests and tools)."""
    k = wp.tid()
    out[k] = walled_height(g, points[k][0], points[k][1])


@wp.func
def quat_yaw(q: wp.quat) -> float:
    """Heading (rad) of a unit quaternion in Warp's (x, y, z, w) order: the angle of its twist about world z
    (swing-twist split), 2 atan2(q_z, q_w). Unlike the Z-Y-X Euler yaw it stays defined with the trunk upright
    (pitch -90 deg, the biped stance), where it gives the heading the robot had before rearing up."""
    return 2.0 * wp.atan2(q[2], q[3])


@wp.kernel
def sample_heights(
    ground: Ground,
    points: wp.array2d[wp.vec3],
    heights: wp.array2d[float],
):
    """heights[w, k] = ground height (m) under world point points[w, k] (its z is ignored). dim = (worlds, points)."""
    w, k = wp.tid()
    p = points[w, k]
    heights[w, k] = walled_height(ground, p[0], p[1])


@wp.kernel
def feet_height(
    ground: Ground,
    foot_pos: wp.array2d[float],
    foot_vel: wp.array2d[float],
    radius: float,
    lookahead: float,
    height: wp.array2d[float],
):
    """height[w, f] = sole height of rear foot f (RR, RL) above the highest ground under it and, where lookahead > 0,
    at lookahead / 2 and lookahead metres ahead of it along its horizontal velocity: centre z - ground - radius (m).
    Looking ahead sees a step's or block's edge before the shin meets it. foot_pos, foot_vel (N, 6): RR xyz, RL xyz
    foot centres and velocities, world. dim = (worlds, 2)."""
    w, f = wp.tid()
    x = foot_pos[w, 3 * f]
    y = foot_pos[w, 3 * f + 1]
    g = walled_height(ground, x, y)
    vx = foot_vel[w, 3 * f]
    vy = foot_vel[w, 3 * f + 1]
    speed = wp.sqrt(vx * vx + vy * vy)
    if lookahead > 0.0 and speed > 0.05:  # a foot at rest has no "ahead"
        ux = vx / speed
        uy = vy / speed
        g = wp.max(g, walled_height(ground, x + 0.5 * lookahead * ux, y + 0.5 * lookahead * uy))
        g = wp.max(g, walled_height(ground, x + lookahead * ux, y + lookahead * uy))
    height[w, f] = foot_pos[w, 3 * f + 2] - g - radius


@wp.kernel
def height_scan(
    ground: Ground,
    base_pos: wp.array[wp.vec3],
    base_quat: wp.array[wp.quat],
    scan_xy: wp.array[wp.vec2],
    offset: float,
    clip: float,
    scan: wp.array2d[float],
):
    """scan[w, k] = clip(base_z - h(p_k) - offset, -clip, clip), p_k = base_xy + R(yaw) scan_xy[k].
    dim = (worlds, len(scan_xy))."""
    w, k = wp.tid()
    pos = base_pos[w]
    yaw = quat_yaw(base_quat[w])
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    o = scan_xy[k]
    x = pos[0] + c * o[0] - s * o[1]
    y = pos[1] + s * o[0] + c * o[1]
    h = walled_height(ground, x, y)
    scan[w, k] = wp.clamp(pos[2] - h - offset, -clip, clip)


@wp.kernel
def base_height(
    ground: Ground,
    base_pos: wp.array[wp.vec3],
    height: wp.array[float],
):
    """height[w] = base_z - ground height under the base xy (m). dim = worlds."""
    w = wp.tid()
    pos = base_pos[w]
    height[w] = pos[2] - walled_height(ground, pos[0], pos[1])


def window_max(h: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """out[i, j] = max of h[i + lo .. i + hi, j + lo .. j + hi] (clamped at the border), shape (nx - 1, ny - 1)."""
    nx, ny = h.shape
    pad = max(-lo, hi, 0)
    p = np.pad(h, pad, mode="edge")
    rows = np.full((nx - 1, p.shape[1]), -np.inf, np.float32)
    for d in range(lo, hi + 1):
        rows = np.maximum(rows, p[pad + d : pad + d + nx - 1, :])
    out = np.full((nx - 1, ny - 1), -np.inf, np.float32)
    for d in range(lo, hi + 1):
        out = np.maximum(out, rows[:, pad + d : pad + d + ny - 1])
    return out


def walled_cells(heights: np.ndarray, origin, horizontal_scale: float, sheet_xy) -> tuple[np.ndarray, np.ndarray]:
    """Host arrays for ``walled_height``: the top sheet's vertex xy (nx, ny, 2) float32 (``sheet_xy``, or the
    unmoved grid positions when None) and per cell (nx - 1, ny - 1) int32 1 where a moved vertex lies within the
    4 x 4 block around it (the cells whose lookup must search the neighbours), else 0."""
    h = np.asarray(heights, np.float32)
    nx, ny = h.shape
    s = float(horizontal_scale)
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    plain = np.stack([origin[0] + ii * s, origin[1] + jj * s], -1).astype(np.float32)
    sheet = plain if sheet_xy is None else np.asarray(sheet_xy, np.float32).reshape(nx, ny, 2)
    moved = np.any(np.abs(sheet - plain) > 1e-6 * s, axis=-1).astype(np.float32)
    return np.ascontiguousarray(sheet), (window_max(moved, -1, 2) > 0).astype(np.int32)


def make_ground(heights: np.ndarray, origin, horizontal_scale: float, sheet_xy=None, device=None) -> Ground:
    """A device ``Ground`` of the height grid ``heights[i, j]`` at ``origin + (i, j) * horizontal_scale`` with the
    mesh's top-sheet vertex xy ``sheet_xy`` (None: no walls, the grid's own triangles everywhere)."""
    h = np.ascontiguousarray(np.asarray(heights, np.float32))
    sheet, walled = walled_cells(h, origin, horizontal_scale, sheet_xy)
    g = Ground()
    g.heights = wp.array(h, dtype=float, device=device)
    g.sheet = wp.array(sheet, dtype=wp.vec2, device=device)
    g.walled = wp.array(walled, dtype=wp.int32, device=device)
    g.origin = wp.vec2(float(origin[0]), float(origin[1]))
    g.inv_scale = 1.0 / float(horizontal_scale)
    return g


class HeightSampler:
    """Device height grid plus preallocated outputs for ``num_worlds`` robots.

    >>> hs = HeightSampler.from_grid(terrain_grid, num_worlds=4096, device="cuda:0")
    >>> scan = hs.scan(base_pos, base_quat)      # wp.array2d[float] (N, 187), overwritten each call
    >>> z = hs.base_height(base_pos)             # wp.array[float] (N,)
    >>> hs.sample(points, out)                   # points wp.array2d[vec3] (N, P) -> out (N, P)

    base_pos: wp.array[wp.vec3] (N,), world frame (m); base_quat: wp.array[wp.quat] (N,), (x, y, z, w).
    ``sheet_xy`` (nx, ny, 2): the mesh's top-sheet vertex xy (``TerrainGrid.sheet_xy``), so lookups next to a
    wall give the mesh's height; None: the grid's own triangles everywhere.
    """

    def __init__(
        self,
        heights: np.ndarray,
        origin,
        horizontal_scale: float,
        num_worlds: int,
        device=None,
        offset: float = 0.0,
        clip: float = 1.0,
        sheet_xy: np.ndarray | None = None,
    ):
        self.device = wp.get_device(device)
        self.num_worlds = int(num_worlds)
        self.ground = make_ground(heights, origin, horizontal_scale, sheet_xy, self.device)
        self.horizontal_scale = float(horizontal_scale)
        self.offset = float(offset)
        self.clip = float(clip)
        self.scan_xy = wp.array(scan_points_xy(), dtype=wp.vec2, device=self.device)
        self.num_points = self.scan_xy.shape[0]
        self.scan_out = wp.zeros((self.num_worlds, self.num_points), dtype=float, device=self.device)
        self.base_height_out = wp.zeros(self.num_worlds, dtype=float, device=self.device)
        self.feet_height_out = wp.zeros((self.num_worlds, 2), dtype=float, device=self.device)

    @classmethod
    def from_grid(cls, grid, num_worlds: int, device=None, walls: bool = True, **kw) -> HeightSampler:
        """From a ``warp_biped.terrains.grid.TerrainGrid``: heights on its mesh's top sheet, vertical walls
        included (``walls=False``: on the grid's own triangles, which ramp over one cell where the mesh stands
        vertical)."""
        sheet = grid.sheet_xy() if walls else None
        return cls(grid.heights, grid.origin, grid.horizontal_scale, num_worlds, device, sheet_xy=sheet, **kw)

    def scan(self, base_pos: wp.array, base_quat: wp.array) -> wp.array:
        wp.launch(
            height_scan,
            dim=(self.num_worlds, self.num_points),
            inputs=[self.ground, base_pos, base_quat, self.scan_xy,
                    self.offset, self.clip],
            outputs=[self.scan_out],
            device=self.device,
        )
        return self.scan_out

    def base_height(self, base_pos: wp.array) -> wp.array:
        wp.launch(
            base_height,
            dim=self.num_worlds,
            inputs=[self.ground, base_pos],
            outputs=[self.base_height_out],
            device=self.device,
        )
        return self.base_height_out

    def feet_height(self, foot_pos: wp.array, radius: float, foot_vel: wp.array | None = None,
                    lookahead: float = 0.0) -> wp.array:
        """(N, 2) sole heights of the rear feet above the ground under them (and up to `lookahead` m ahead along
        foot_vel, see the kernel); foot_pos, foot_vel (N, 6) world centres and velocities."""
        if foot_vel is None:
            if lookahead > 0.0:
                raise ValueError(f"feet_height: a lookahead of {lookahead!r} m needs foot_vel")
            foot_vel = foot_pos  # unread at lookahead 0
        wp.launch(
            feet_height,
            dim=(self.num_worlds, 2),
            inputs=[self.ground, foot_pos, foot_vel, float(radius), float(lookahead)],
            outputs=[self.feet_height_out],
            device=self.device,
        )
        return self.feet_height_out

    def sample(self, points: wp.array, out: wp.array) -> wp.array:
        wp.launch(
            sample_heights,
            dim=points.shape,
            inputs=[self.ground, points],
            outputs=[out],
            device=self.device,
        )
        return out
