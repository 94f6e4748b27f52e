"""Height-sampling kernels (kernels/heights.py) against trimesh ray casts and a numpy reference, on Warp's CPU."""

import numpy as np
import pytest
import trimesh
import warp as wp
from warp_biped.kernels import heights as kh
from warp_biped.terrains import heightfields as hf
from warp_biped.terrains.grid import TerrainCfg, TerrainGrid
from warp_biped.terrains.mesh import heightfield_to_mesh, wall_offsets
from warp_biped.terrains.sampling import sample_height_np

wp.config.quiet = True
wp.init()
DEVICE = "cpu"


class _BoxTree:
    """Stand-in for the rtree index that ``trimesh.ray.ray_triangle`` uses for its broad phase (rtree is not a
    dependency): brute-force AABB overlap, same ``bounds`` / ``intersection`` interface."""

    def __init__(self, triangles):
        self.lo = triangles.min(axis=1)
        self.hi = triangles.max(axis=1)
        self.bounds = np.concatenate([self.lo.min(axis=0), self.hi.max(axis=0)])

    def intersection(self, box):
        box = np.asarray(box)
        hit = np.all(self.lo <= box[3:], axis=1) & np.all(self.hi >= box[:3], axis=1)
        return np.nonzero(hit)[0]


def _ray_heights(vertices, faces, x, y):
    """Height of the first surface hit by a downward ray at each (x, y), via trimesh.ray."""
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    tris = mesh.triangles
    z0 = tris[:, :, 2].max() + 1.0
    origins = np.stack([x, y, np.full_like(x, z0)], axis=-1)
    dirs = np.tile([0.0, 0.0, -1.0], (len(x), 1))
    _, ray_id, loc = trimesh.ray.ray_triangle.ray_triangle_id(
        tris, origins, dirs, triangles_normal=mesh.face_normals, tree=_BoxTree(tris), multiple_hits=False
    )
    out = np.full(len(x), np.nan)
    out[ray_id] = loc[:, 2]
    return out


@pytest.fixture(scope="module")
def all_types_grid():
    """One column per generator, rows at difficulty 0 and 1 (4 m tiles keep it small)."""
    cfg = TerrainCfg(
        num_rows=2, num_cols=len(hf.TERRAIN_TYPES), tile_size=4.0, border_width=0.5,
        proportions={t: 1.0 for t in hf.TERRAIN_TYPES}, seed=3,
    )
    return TerrainGrid(cfg)


def _points_away_from_walls(grid, rng, count, margin_cells=2):
    mx, my = wall_offsets(grid.heights, grid.horizontal_scale, grid.wall_threshold)
    moved = (mx != 0) | (my != 0)
    nx, ny = grid.heights.shape
    s = grid.horizontal_scale
    xs, ys = [], []
    while len(xs) < count:
        u, v = rng.uniform(0, nx - 1), rng.uniform(0, ny - 1)
        i, j = int(u), int(v)
        win = moved[max(i - margin_cells, 0) : i + margin_cells + 2, max(j - margin_cells, 0) : j + margin_cells + 2]
        if not win.any():
            xs.append(grid.origin[0] + u * s)
            ys.append(grid.origin[1] + v * s)
    return np.array(xs), np.array(ys)


def _sampler_heights(grid, x, y, walls=True):
    hs = kh.HeightSampler.from_grid(grid, num_worlds=1, device=DEVICE, walls=walls)
    pts = wp.array(np.stack([x, y, np.zeros_like(x)], -1)[None].astype(np.float32), dtype=wp.vec3, device=DEVICE)
    out = wp.zeros(pts.shape, dtype=float, device=DEVICE)
    hs.sample(pts, out)
    return out.numpy()[0]


def _points_at_walls(grid, rng, count):
    """Points within a cell of a moved (wall) vertex: where the mesh stands vertical and the grid ramps."""
    mx, my = wall_offsets(grid.heights, grid.horizontal_scale, grid.wall_threshold)
    moved = np.argwhere((mx != 0) | (my != 0))
    assert len(moved) > 100  # the grid has walls
    uv = moved[rng.integers(0, len(moved), count)] + rng.uniform(-1.0, 1.0, (count, 2))
    return grid.origin[0] + uv[:, 0] * grid.horizontal_scale, grid.origin[1] + uv[:, 1] * grid.horizontal_scale


def test_sample_heights_match_mesh_ray_casts(all_types_grid):
    """The sampler (and its numpy twin) equals the collision mesh everywhere: away from walls and within a cell of
    them, on every tile type."""
    grid = all_types_grid
    v, f = heightfield_to_mesh(grid.heights, grid.origin, grid.horizontal_scale, grid.wall_threshold, closed=False)
    rng = np.random.default_rng(0)
    xa, ya = _points_away_from_walls(grid, rng, 600)
    xw, yw = _points_at_walls(grid, rng, 600)
    x, y = np.concatenate([xa, xw]), np.concatenate([ya, yw])
    ray = _ray_heights(v, f, x, y)
    ok = np.isfinite(ray)  # a ray exactly on a wall's line may slip between its faces
    assert ok[:600].all() and ok.mean() > 0.99
    got = _sampler_heights(grid, x, y)
    assert np.abs(got[ok] - ray[ok]).max() < 1e-4
    # and the numpy twin agrees with the kernel
    np.testing.assert_allclose(got, grid.height_at(x, y), atol=2e-5)
    # every tile type was sampled
    n = grid.tile_cells
    cols = ((ya - grid.origin[1]) / grid.horizontal_scale - grid.border_cells) // n
    assert set(cols[(cols >= 0) & (cols < grid.cfg.num_cols)].astype(int)) == set(range(grid.cfg.num_cols))


def test_grid_triangle_lookup_differs_only_near_walls(all_types_grid):
    """``walls=False`` (how the shipped policies trained) interpolates on the grid's own triangles: equal to the
    mesh away from walls, off by up to the step height within a cell of them."""
    grid = all_types_grid
    rng = np.random.default_rng(1)
    xa, ya = _points_away_from_walls(grid, rng, 300)
    xw, yw = _points_at_walls(grid, rng, 300)
    x, y = np.concatenate([xa, xw]), np.concatenate([ya, yw])
    plain = _sampler_heights(grid, x, y, walls=False)
    np.testing.assert_allclose(plain, sample_height_np(grid.heights, grid.origin, grid.horizontal_scale, x, y),
                               atol=1e-5)
    np.testing.assert_allclose(plain, grid.height_at(x, y, walls=False), atol=1e-5)
    exact = _sampler_heights(grid, x, y)
    np.testing.assert_allclose(plain[:300], exact[:300], atol=1e-5)
    off = np.abs(plain[300:] - exact[300:])
    assert off.max() > 0.02 and off.max() <= np.ptp(grid.heights) + 1e-6


def test_clamps_outside_grid():
    h = np.arange(20, dtype=np.float32).reshape(4, 5)
    hs = kh.HeightSampler(h, origin=(1.0, 2.0), horizontal_scale=0.5, num_worlds=1, device=DEVICE)
    pts = np.array([[[-10.0, -10.0, 0], [100.0, 100.0, 0], [-10.0, 3.0, 0], [1.0 + 0.5 * 3, 2.0 + 0.5 * 4, 0]]])
    out = wp.zeros((1, 4), dtype=float, device=DEVICE)
    hs.sample(wp.array(pts.astype(np.float32), dtype=wp.vec3, device=DEVICE), out)
    np.testing.assert_allclose(out.numpy()[0], [h[0, 0], h[-1, -1], h[0, 2], h[3, 4]], atol=1e-6)


def _quat_xyzw(yaw, pitch=0.0, roll=0.0):
    """World-from-body quaternion, (x, y, z, w), for intrinsic z-y-x (yaw, pitch, roll)."""
    q = wp.quat_rpy(roll, pitch, yaw)
    return np.array([q[0], q[1], q[2], q[3]], dtype=np.float32)


def test_scan_points_layout():
    p = kh.scan_points_xy()
    assert p.shape == (187, 2)
    np.testing.assert_allclose(p[0], [-0.8, -0.5], atol=1e-6)
    np.testing.assert_allclose(p[1], [-0.8, -0.4], atol=1e-6)  # y inner
    np.testing.assert_allclose(p[11], [-0.7, -0.5], atol=1e-6)
    np.testing.assert_allclose(p[-1], [0.8, 0.5], atol=1e-6)


def test_height_scan_rotates_with_yaw_only():
    # a ramp along x, so rotation shows: h = 0.3 x
    nx = ny = 60
    s = 0.1
    x = np.arange(nx) * s - 3.0
    h = np.repeat((0.3 * x)[:, None], ny, axis=1).astype(np.float32)
    origin = (-3.0, -3.0)
    n = 4
    pos = np.array([[0.0, 0.0, 0.5], [0.2, -0.3, 0.6], [0.5, 0.5, 0.4], [0.0, 0.0, 0.5]], dtype=np.float32)
    yaw = np.array([0.0, np.pi / 2, -2.3, np.pi / 2])
    pitch = np.array([0.0, 0.0, 0.3, -np.pi / 2])  # the last stands upright (biped): same scan as a level robot
    roll = np.array([0.0, 0.0, -0.2, 0.0])
    quat = np.stack([_quat_xyzw(a, b, c) for a, b, c in zip(yaw, pitch, roll, strict=True)])
    heading = 2 * np.arctan2(quat[:, 2], quat[:, 3])  # twist about world z
    np.testing.assert_allclose(heading[[0, 1, 3]], yaw[[0, 1, 3]], atol=1e-5)
    assert abs(heading[2] - yaw[2]) < 0.1  # small pitch and roll: close to the Euler yaw
    hs = kh.HeightSampler(h, origin, s, num_worlds=n, device=DEVICE, offset=0.1, clip=1.0)
    scan = hs.scan(wp.array(pos, dtype=wp.vec3, device=DEVICE), wp.array(quat, dtype=wp.quat, device=DEVICE)).numpy()
    assert scan.shape == (n, 187)

    off = kh.scan_points_xy().astype(np.float64)
    for w in range(n):
        c, sn = np.cos(heading[w]), np.sin(heading[w])
        px = pos[w, 0] + c * off[:, 0] - sn * off[:, 1]
        py = pos[w, 1] + sn * off[:, 0] + c * off[:, 1]
        ref = np.clip(pos[w, 2] - sample_height_np(h, origin, s, px, py) - 0.1, -1, 1)
        np.testing.assert_allclose(scan[w], ref, atol=1e-5)
    # yawed 90 degrees: the robot's x axis is world +y and its y axis world -x, so the ramp (along world x)
    # shows across iy instead of across ix
    s0 = scan[0].reshape(17, 11)
    s1 = scan[3].reshape(17, 11)
    assert np.ptp(s0[:, 0]) > 0.4 and np.ptp(s0[0, :]) < 1e-5  # level robot: ramp along its x
    assert np.ptp(s1[:, 0]) < 1e-5 and np.ptp(s1[0, :]) > 0.25  # yawed: ramp along its y
    # ground rises toward world +x = the robot's -y, so base_z - h is smallest at iy = 0
    assert s1[0, 0] < s1[0, -1]


def test_base_height():
    h = np.full((10, 10), 0.25, dtype=np.float32)
    hs = kh.HeightSampler(h, (0.0, 0.0), 0.1, num_worlds=2, device=DEVICE)
    pos = wp.array(np.array([[0.3, 0.4, 0.7], [5.0, -5.0, 0.2]], dtype=np.float32), dtype=wp.vec3, device=DEVICE)
    np.testing.assert_allclose(hs.base_height(pos).numpy(), [0.45, -0.05], atol=1e-6)


def test_feet_height_looks_ahead_along_the_foot_velocity():
    """A 10 cm step 0.2 m ahead of a swing foot: with a lookahead the sole's clearance is measured to the step top
    (before the shin meets its edge); behind the foot, at rest, or without a lookahead it is not."""
    h = np.zeros((40, 40), dtype=np.float32)
    h[22:, :] = 0.10  # a step up at x = 2.2 m (cells of 0.1 m from x = 0)
    hs = kh.HeightSampler(h, (0.0, 0.0), 0.1, num_worlds=4, device=DEVICE)
    r = 0.02
    # both rear feet at x = 2.0 m, centre 0.07 m up (sole 5 cm above the ground under it)
    pos = np.tile([2.0, 1.0, 0.07, 2.0, 1.0, 0.07], (4, 1)).astype(np.float32)
    vel = np.array([[1.0, 0, 0, 1.0, 0, 0],  # toward the step
                    [-1.0, 0, 0, -1.0, 0, 0],  # away from it
                    [0.01, 0, 0, 0.01, 0, 0],  # at rest
                    [0.0, 1.0, 0, 0.0, 1.0, 0]], np.float32)  # along it
    fp = wp.array(pos, dtype=float, device=DEVICE)
    fv = wp.array(vel, dtype=float, device=DEVICE)
    under = hs.feet_height(fp, r).numpy().copy()
    ahead = hs.feet_height(fp, r, fv, lookahead=0.2).numpy()
    np.testing.assert_allclose(under, 0.05, atol=1e-5)
    np.testing.assert_allclose(ahead[0], 0.05 - 0.10, atol=1e-5)
    np.testing.assert_allclose(ahead[1:], 0.05, atol=1e-5)
    with pytest.raises(ValueError, match="lookahead"):
        hs.feet_height(fp, r, lookahead=0.1)


def test_sampler_calls_capture_in_a_graph():
    h = np.random.default_rng(0).uniform(0, 1, (30, 30)).astype(np.float32)
    hs = kh.HeightSampler(h, (0.0, 0.0), 0.1, num_worlds=3, device=DEVICE)
    pos = wp.array(np.array([[1, 1, 2], [2, 1, 2], [0.5, 2, 1]], np.float32), dtype=wp.vec3, device=DEVICE)
    quat = wp.array(np.tile([0, 0, 0.3827, 0.9239], (3, 1)).astype(np.float32), dtype=wp.quat, device=DEVICE)
    ref = hs.scan(pos, quat).numpy().copy()
    ref_z = hs.base_height(pos).numpy().copy()
    hs.scan_out.zero_()
    hs.base_height_out.zero_()
    with wp.ScopedCapture(device=DEVICE) as cap:  # no allocation inside, so the calls record as a graph
        hs.scan(pos, quat)
        hs.base_height(pos)
    wp.capture_launch(cap.graph)
    np.testing.assert_allclose(hs.scan_out.numpy(), ref)
    np.testing.assert_allclose(hs.base_height_out.numpy(), ref_z)
