"""Feet-only ground collision (SimCfg.terrain_contacts = "feet"): the walled ground lookup against the mesh, the
shapes' surface samples, and the geometric limb contacts against Newton's collision of the same poses."""

import numpy as np
import pytest
import torch
import warp as wp
from test_heights import _ray_heights
from warp_biped.kernels import ground_overlap as go
from warp_biped.terrains import heightfields as hf
from warp_biped.terrains.grid import TerrainCfg, TerrainGrid
from warp_biped.terrains.mesh import wall_offsets

from warp_biped import robot

wp.config.quiet = True
FEET = [4, 8, 12, 16]
LIMBS = [b for b in range(17) if b not in FEET]


@pytest.fixture(scope="module")
def grid():
    """Every generator at difficulty 0 and 1 (4 m tiles): walls on stairs, obstacles and stepping stones."""
    return TerrainGrid(TerrainCfg(num_rows=2, num_cols=len(hf.TERRAIN_TYPES), tile_size=4.0, border_width=0.5,
                                  proportions={t: 1.0 for t in hf.TERRAIN_TYPES}, seed=3))


def _lookup(grid):
    return go.GroundOverlap(grid.sim_grid(), [(0, 7, (0.1, 0.1, 0.1), (0, 0, 0, 0, 0, 0, 1))], 1, 1, "cpu")


def test_sheet_is_the_meshs_top_sheet(grid):
    v, _ = grid.mesh_arrays()
    nx, ny = grid.shape
    assert np.array_equal(grid.sheet_xy().reshape(-1, 2), v[: nx * ny, :2])


def test_walled_height_matches_mesh_ray_casts_at_walls(grid):
    """Points in the cells next to walls, where the mesh stands vertical and the grid's own triangles ramp: the
    walled lookup equals a downward ray cast on the mesh; the plain lookup (the height scan's) does not."""
    mx, my = wall_offsets(grid.heights, grid.horizontal_scale, grid.wall_threshold)
    moved = np.argwhere((mx != 0) | (my != 0))
    assert len(moved) > 100  # the grid has walls
    rng = np.random.default_rng(0)
    pick = moved[rng.integers(0, len(moved), 600)]
    s = grid.horizontal_scale
    uv = pick + rng.uniform(-1.0, 1.0, (len(pick), 2))  # within a cell of a moved vertex
    x, y = grid.origin[0] + uv[:, 0] * s, grid.origin[1] + uv[:, 1] * s
    # 120 more anywhere on the grid
    x0, x1, y0, y1 = grid.extent
    x = np.concatenate([x, rng.uniform(x0 + 0.05, x1 - 0.05, 120)])
    y = np.concatenate([y, rng.uniform(y0 + 0.05, y1 - 0.05, 120)])
    v, f = grid.mesh_arrays()
    ray = _ray_heights(v, f, x, y)
    ok = np.isfinite(ray)
    assert ok.mean() > 0.99
    got = _lookup(grid).heights_at(np.stack([x, y], -1))
    assert np.abs(got[ok] - ray[ok]).max() < 1e-4
    plain = grid.height_at(x, y, walls=False)
    assert np.abs(plain[ok] - ray[ok]).max() > 0.02  # the ramps: what the walled lookup must not do


def _nearest(samples, points):
    return np.linalg.norm(points[:, None] - samples[None], axis=-1).min(1)


def test_surface_samples_lie_on_and_cover_each_shape():
    """On the surface, and no surface point farther than SAMPLE_SPACING / sqrt(2) (the middle of a square of
    samples) from one: the trunk's box and a hip's cylinder."""
    rng = np.random.default_rng(1)
    m, tol = 3000, go.SAMPLE_SPACING / np.sqrt(2) + 1e-9
    half = np.array([0.1335, 0.097, 0.057])
    box = go.shape_surface_samples(7, half)  # GeoType.BOX
    assert np.allclose(np.abs(box / half).max(1), 1.0)
    p = rng.uniform(-half, half, (m, 3))
    axis = rng.integers(0, 3, m)
    p[np.arange(m), axis] = half[axis] * rng.choice([-1.0, 1.0], m)
    assert _nearest(box, p).max() <= tol
    r, h = 0.046, 0.02
    cyl = go.shape_surface_samples(6, (r, h, 0.0))  # GeoType.CYLINDER, axis z
    rad, z = np.linalg.norm(cyl[:, :2], axis=1), cyl[:, 2]
    on_side = np.isclose(rad, r) & (np.abs(z) <= h + 1e-12)
    on_end = np.isclose(np.abs(z), h) & (rad <= r + 1e-12)
    assert np.all(on_side | on_end)
    a = rng.uniform(0, 2 * np.pi, m)
    side = np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-h, h, m)])
    rr = r * np.sqrt(rng.uniform(0, 1, m))
    end = np.column_stack([rr * np.cos(a), rr * np.sin(a), h * rng.choice([-1.0, 1.0], m)])
    assert _nearest(cyl, side).max() <= tol and _nearest(cyl, end).max() <= tol
    sph = go.shape_surface_samples(3, (0.1, 0.0, 0.0))  # GeoType.SPHERE (not on the A1; other models)
    assert np.allclose(np.linalg.norm(sph, axis=1), 0.1)
    u = rng.normal(size=(m, 3))
    assert _nearest(sph, 0.1 * u / np.linalg.norm(u, axis=1, keepdims=True)).max() <= go.SAMPLE_SPACING
    with pytest.raises(ValueError, match="MESH"):
        go.shape_surface_samples(8, (1.0, 1.0, 1.0))


def _random_poses(grid, n, rng):
    """Random orientations and joint angles at random places of the grid (half next to walls), lowered until the
    robot's lowest surface point (on a 4 mm lattice of the limb shapes, or of a foot sphere) is 0-15 mm inside
    the ground."""
    from warp_biped.sim import SimCfg, Simulator

    x0, x1, y0, y1 = grid.extent
    xy = np.stack([rng.uniform(x0 + 0.5, x1 - 0.5, n), rng.uniform(y0 + 0.5, y1 - 0.5, n)], -1)
    # half of them within 15 cm of a wall (a vertex the mesh moved), where the ramped grid and the mesh differ
    mx, my = wall_offsets(grid.heights, grid.horizontal_scale, grid.wall_threshold)
    moved = np.argwhere((mx != 0) | (my != 0))
    wall = grid.origin + moved[rng.integers(0, len(moved), n // 2)] * grid.horizontal_scale
    xy[: n // 2] = wall + rng.uniform(-0.15, 0.15, (n // 2, 2))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    jp = rng.uniform(robot.JOINT_LOWER, robot.JOINT_UPPER, (n, 12)).astype(np.float32)
    probe = Simulator(SimCfg(num_worlds=n, device="cpu", use_graph=False, terrain_mesh=grid.mesh_arrays(),
                             terrain_contacts="feet", terrain_grid=grid.sim_grid()))
    high = 3.0
    root = np.concatenate([xy, np.full((n, 1), high), q], -1).astype(np.float32)
    probe.reset(torch.ones(n, dtype=torch.bool), root_pose=torch.from_numpy(root), joint_pos=torch.from_numpy(jp))
    bq = probe.body_q.numpy().copy()
    ov = probe._overlap
    body, local = go.body_samples(ov.shapes, spacing=0.004)  # a dense reference, not the detector's own samples
    clear = np.empty(n)
    for w in range(n):
        pts = np.concatenate([go._transform_points(bq[w, b], local[body == b]) for b in np.unique(body)])
        c = pts[:, 2] - ov.heights_at(pts[:, :2])
        fz = bq[w, FEET, 2] - 0.02 - grid.height_at(bq[w, FEET, 0], bq[w, FEET, 1])
        clear[w] = min(c.min(), fz.min())
    root[:, 2] = high - clear - rng.uniform(0.0, 0.015, n)
    return root, jp


def _limb_flags(grid, mode, root, jp):
    """One 1 ms physics step from the pose, PD targets at the pose: which non-foot bodies touch (> 1 N)."""
    from warp_biped.sim import SimCfg, Simulator

    n = len(root)
    kw = {"terrain_contacts": "feet", "terrain_grid": grid.sim_grid()} if mode == "feet" else {}
    sim = Simulator(SimCfg(num_worlds=n, device="cpu", use_graph=False, decimation=1, sim_dt=0.001, njmax=256,
                           nconmax=64, terrain_mesh=grid.mesh_arrays(), **kw))
    sim.set_targets(torch.from_numpy(jp))
    sim.reset(torch.ones(n, dtype=torch.bool), root_pose=torch.from_numpy(root), joint_pos=torch.from_numpy(jp),
              joint_vel=torch.zeros(n, 12))
    sim.step()
    return sim.contact_forces.norm(dim=-1).numpy()[:, LIMBS] > 1.0


def test_feet_only_limb_contacts_agree_with_newtons_collision(grid):
    """Robots in random poses just touching the ground anywhere on the grid: per world, whether a trunk, hip,
    thigh or calf touches (what ends an episode) agrees with Newton's collision of all shapes; per body too, except
    at contacts a few millimetres from the surface (Newton reports some within its detection gap, the samples
    lie up to SAMPLE_SPACING / sqrt(2) apart)."""
    rng = np.random.default_rng(1)
    root, jp = _random_poses(grid, 48, rng)
    a = _limb_flags(grid, "all", root, jp)
    b = _limb_flags(grid, "feet", root, jp)
    assert a.any(1).sum() >= 15  # enough worlds touch to judge
    assert (a.any(1) == b.any(1)).mean() >= 0.9, (a.any(1).astype(int), b.any(1).astype(int))
    assert (a & b).sum() / (a | b).sum() >= 0.7


def test_feet_only_collides_the_feet_and_rejects_bad_config(grid):
    from newton import ShapeFlags

    from warp_biped.sim import SimCfg, Simulator

    def colliding(sim):
        flags, body, labels = sim.model.shape_flags.numpy(), sim.model.shape_body.numpy(), sim.model.shape_label
        return sorted(labels[i].rsplit("/", 1)[-1] for i in range(len(flags))
                      if body[i] >= 0 and flags[i] & int(ShapeFlags.COLLIDE_SHAPES))

    feet = Simulator(SimCfg(num_worlds=1, device="cpu", use_graph=False, terrain_contacts="feet"))
    assert colliding(feet) == ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]
    assert len(colliding(Simulator(SimCfg(num_worlds=1, device="cpu", use_graph=False)))) == 17
    with pytest.raises(ValueError, match="terrain_contacts.*'everything'"):
        SimCfg(terrain_contacts="everything").validate()
    with pytest.raises(ValueError, match="needs terrain_grid"):
        SimCfg(terrain_contacts="feet", terrain_mesh=grid.mesh_arrays()).validate()
    from warp_biped.env import EnvCfg

    with pytest.raises(ValueError, match="EnvCfg.terrain_contacts.*'limbs'"):
        EnvCfg(terrain_contacts="limbs").validate()


def _trunk_passes(grid, decimation, steps, every_substep=True, reading="contact_forces_max"):
    """Upside-down robots on the grid's flat border whose trunks start 2-4 mm above or below the ground, moving
    0.8 m/s up or down (only the feet collide, so a trunk passes through): per step, the trunk's stand-in force
    (the step's peak, or with `reading` "contact_forces" its mean)."""
    from warp_biped.sim import SimCfg, Simulator

    x0, _, y0, _ = grid.extent
    offset, vz = np.meshgrid([-0.004, -0.002, 0.002, 0.004], [-0.8, 0.8])
    n = offset.size
    sim = Simulator(SimCfg(num_worlds=n, device="cpu", use_graph=False, decimation=decimation,
                           sim_dt=0.005, terrain_mesh=grid.mesh_arrays(), terrain_contacts="feet",
                           terrain_grid=grid.sim_grid(), limb_contacts_every_substep=every_substep))
    ov = sim._overlap
    trunk_half_height = ov.sample_points[ov.sample_body == 0, 2].max()  # the trunk box's top face, in its frame
    root = np.zeros((n, 7), np.float32)
    root[:, 0], root[:, 1] = x0 + 0.25, y0 + 1.0 + 0.5 * np.arange(n)  # the border (x < 0) is flat at height 0
    assert np.all(grid.height_at(root[:, 0], root[:, 1]) == 0.0)
    root[:, 2] = trunk_half_height + offset.ravel()
    root[:, 3] = 1.0  # 180 degrees about x: the trunk's back faces the ground, the legs point up
    vel = np.zeros((n, 6), np.float32)
    vel[:, 2] = vz.ravel()
    jp = np.tile(robot.default_joint_pos("quadruped"), (n, 1)).astype(np.float32)
    sim.set_targets(torch.from_numpy(jp))
    sim.reset(torch.ones(n, dtype=torch.bool), root_pose=torch.from_numpy(root), root_vel=torch.from_numpy(vel),
              joint_pos=torch.from_numpy(jp), joint_vel=torch.zeros(n, 12))
    out = []
    for _ in range(steps):
        sim.step()
        out.append(getattr(sim, reading)[:, 0, 2].numpy().copy())
    return np.stack(out)


def test_limb_contacts_keep_the_deepest_substep(grid):
    """With only the feet colliding, a limb's contact is measured on the pose every substep starts from: one
    4-substep step's peak is the largest of the four 1-substep steps' stand-in forces over the same motion, its
    mean their mean (the old rule, last substep only, reports the fourth as both, and misses trunks that cross the
    ground early)."""
    fine = _trunk_passes(grid, 1, 4)  # (substeps, worlds)
    coarse = _trunk_passes(grid, 4, 1)[0]
    coarse_mean = _trunk_passes(grid, 4, 1, reading="contact_forces")[0]
    old = _trunk_passes(grid, 4, 1, every_substep=False)[0]
    old_mean = _trunk_passes(grid, 4, 1, every_substep=False, reading="contact_forces")[0]
    missed = (fine.max(0) > 1.0) & (fine[-1] < 1.0)
    assert missed.sum() >= 2, fine  # the motion has grazes that the last substep does not see
    np.testing.assert_allclose(coarse, fine.max(0), rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(coarse_mean, fine.mean(0), rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(old, fine[-1], rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(old_mean, fine[-1], rtol=1e-5, atol=1e-3)
    with pytest.raises(ValueError, match="limb_contacts_every_substep"):
        from warp_biped.sim import SimCfg

        SimCfg(limb_contacts_every_substep="yes").validate()
