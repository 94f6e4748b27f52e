"""Terrain generators, tile grid, mesh, render and curriculum (numpy / trimesh / torch on the CPU)."""

import matplotlib.image
import numpy as np
import pytest
import torch
import trimesh
from warp_biped.terrains import heightfields as hf
from warp_biped.terrains.curriculum import TerrainCurriculum, commanded_distance
from warp_biped.terrains.grid import TerrainCfg, TerrainGrid, assign_columns
from warp_biped.terrains.mesh import export, heightfield_to_mesh
from warp_biped.terrains.render import render

torch.set_num_threads(1)
SIZE, SCALE = 8.0, 0.1
DIFFS = (0.0, 0.5, 1.0)


def gen(name, d, seed=0, size=SIZE, scale=SCALE):
    return hf.generate(name, d, size, scale, np.random.default_rng(seed))


def spawn_patch(h, scale=SCALE):
    n = h.shape[0]
    r = int(round(0.5 * hf.SPAWN_SIZE / scale))
    return h[n // 2 - r : n // 2 + r + 1, n // 2 - r : n // 2 + r + 1]


# ---------------------------------------------------------------- generators


@pytest.mark.parametrize("name", hf.TERRAIN_TYPES)
@pytest.mark.parametrize("d", DIFFS)
def test_generator_shape_dtype_spawn(name, d):
    h = gen(name, d)
    assert h.shape == (80, 80) and h.dtype == np.float32
    assert np.isfinite(h).all()
    patch = spawn_patch(h)  # 1 m x 1 m (11 x 11 vertices) flat at the centre
    assert patch.shape == (11, 11) and np.ptp(patch) == 0.0
    assert hf.spawn_level(h, SCALE) == pytest.approx(float(patch[0, 0]), abs=1e-6)
    # pure: same rng seed, same tile; finer resolutions work too
    np.testing.assert_array_equal(h, gen(name, d))
    assert gen(name, d, size=4.0, scale=0.05).shape == (80, 80)


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan")])
def test_generator_rejects_bad_difficulty(bad):
    with pytest.raises(ValueError, match="difficulty"):
        gen("stairs", bad)


@pytest.mark.parametrize("d", DIFFS)
def test_uniform_amplitude(d):
    a = 0.01 + 0.04 * d
    h = gen("uniform", d)
    assert np.abs(h).max() <= a + 1e-6
    assert np.abs(h).max() > 0.8 * a
    # lattice of 0.2 m: slope stays <= 2a / 0.2 (no vertical walls on rough ground)
    assert np.abs(np.diff(h, axis=0)).max() / SCALE <= 2 * a / 0.2 + 1e-5


@pytest.mark.parametrize("d", DIFFS)
def test_wave_amplitude(d):
    h = gen("wave", d)
    amp = 0.2 * d
    assert h.max() <= 1e-6 and h.min() >= -2 * amp - 1e-6
    assert np.ptp(h) == pytest.approx(2 * amp, abs=0.01)


@pytest.mark.parametrize("d", (0.0, 0.25, 0.5, 1.0))
def test_stepping_stones_are_touching_blocks_of_random_height(d):
    """Table II's stones (the authors' terrain): blocks of side 1.5 (1.05 - d) m without gaps, heights in +-0.05 d."""
    h = gen("stepping_stones", d)
    assert np.abs(h).max() <= 0.05 * d + 1e-7
    if d == 0.0:
        assert np.all(h == 0.0)
        return
    stone = max(1, int(round(1.5 * (1.05 - d) / SCALE)))
    # along x inside one row of blocks (away from the spawn square) the height changes only at block edges
    col = h[:, 0]
    edges = np.flatnonzero(np.diff(col) != 0) + 1
    assert len(edges) >= 1
    assert np.all(np.diff(edges) % stone == 0), (d, edges)
    assert len(np.unique(h.round(6))) > 3, "every block draws its own height"
    assert (h < 0).any() and (h > 0).any()


def test_stepping_stones_rows_are_offset():
    h = gen("stepping_stones", 0.5)
    stone = max(1, int(round(1.5 * (1.05 - 0.5) / SCALE)))
    first_edges = {int(np.flatnonzero(np.diff(h[:, y]) != 0)[0]) for y in range(0, h.shape[1] // 3, stone)}
    assert len(first_edges) > 1, "rows of blocks start at different x"


def test_gapped_stepping_stones_start_flat():
    assert np.all(gen("stepping_stones_gaps", 0.0) == 0.0), "difficulty 0 is the curriculum's flat entry"


@pytest.mark.parametrize("d", (0.25, 0.5, 1.0))
def test_gapped_stepping_stones(d):
    h = gen("stepping_stones_gaps", d)
    assert set(np.unique(h).round(6)) == {0.0, -hf.PIT_DEPTH}
    # along a line of stones, runs of stone (0) between pits are one stone side long (legged_gym's 1.5 (1.05 - d))
    stone = max(1, int(round(1.5 * (1.05 - d) / SCALE)))
    gap = int(round(0.1 / SCALE))
    assert np.all(h[:gap] == -hf.PIT_DEPTH)  # each period starts with its gap, at the tile edge
    row = h[:, gap]
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], (row == 0).astype(int), [0]]))))[::2]
    assert stone in runs


@pytest.mark.parametrize("d", (0.1, 0.2, 0.3, 0.45, 0.5, 1.0))
def test_gapped_stepping_stone_pits_ramp_in_depth(d):
    """With a ramp of 0.45 the pits are 0.5 (d / 0.45)^2 deep below it and 0.5 m from it on; the stones' layout is
    the ramp-free tile's."""
    deep = gen("stepping_stones_gaps", d)
    h = hf.generate("stepping_stones_gaps", d, SIZE, SCALE, np.random.default_rng(0), pit_ramp=0.45)
    want = hf.PIT_DEPTH * min(1.0, d / 0.45) ** 2
    assert np.array_equal(h < 0, deep < 0)
    assert float(-h.min()) == pytest.approx(want, rel=1e-6)
    levels = np.unique(h)
    assert len(levels) == 2 and levels[1] == 0.0 and levels[0] == pytest.approx(-want, rel=1e-6)


def test_gapped_stone_pit_ramp_reaches_the_grid_rows():
    cfg = TerrainCfg(num_rows=10, num_cols=1, tile_size=4.0, border_width=0.0,
                     proportions={"stepping_stones_gaps": 1.0}, stone_pit_ramp=0.45)
    grid = TerrainGrid(cfg)
    n = grid.tile_cells
    depth = [-grid.heights[r * n : (r + 1) * n].min() for r in range(10)]
    want = [hf.pit_depth(r / 9, 0.45) for r in range(10)]
    assert depth[0] == 0.0 and np.allclose(depth[1:], want[1:], rtol=1e-6)
    assert depth[1] < 0.05 < depth[2] < depth[3] < depth[4] < hf.PIT_DEPTH == depth[5] == depth[9]


def test_gapped_stepping_stones_harder_means_more_pit():
    pit = [np.mean(gen("stepping_stones_gaps", d) < 0) for d in DIFFS]
    assert pit[0] < pit[1] < pit[2]


@pytest.mark.parametrize("name,sign", [("slope_up", 1), ("slope_down", -1)])
@pytest.mark.parametrize("d", DIFFS)
def test_slope(name, sign, d):
    h = gen(name, d)
    grad = np.abs(np.diff(h.astype(np.float64), axis=0)).max() / SCALE
    assert grad == pytest.approx(0.4 * d, abs=1e-4)
    centre = float(spawn_patch(h)[0, 0])
    assert sign * centre == pytest.approx(0.4 * d * (SIZE / 2 - 0.5), abs=1e-4)


@pytest.mark.parametrize("name,sign", [("stairs_up", 1), ("stairs_down", -1)])
@pytest.mark.parametrize("d", DIFFS)
def test_stairs(name, sign, d):
    h = gen(name, d).astype(np.float64)
    rise = 0.02 + 0.10 * d
    assert hf.step_height(d) == pytest.approx(rise)
    row = h[:, h.shape[1] // 2]  # through the centre: steps up from the edge, then down again
    steps = np.diff(row)
    nz = steps[np.abs(steps) > 1e-6]
    np.testing.assert_allclose(np.abs(nz), rise, atol=1e-5)
    treads = np.diff(np.flatnonzero(np.abs(steps[: len(steps) // 2]) > 1e-6))
    assert np.all(treads == int(round(0.3 / SCALE)))
    assert sign * h.sum() > 0  # up: all heights >= 0; down: <= 0


def test_mixed_types_pick_both_directions():
    ups = {bool(gen("stairs", 0.5, seed=s).max() > 0) for s in range(12)}
    assert ups == {True, False}
    ups = {bool(gen("slope", 0.5, seed=s).max() > 0) for s in range(12)}
    assert ups == {True, False}


@pytest.mark.parametrize("d", DIFFS)
def test_obstacles_heights(d):
    hmax = 0.02 + 0.10 * d
    h = gen("obstacles", d)
    z = np.abs(h[h != 0])
    assert z.size > 0
    assert z.min() >= 0.02 - 1e-6 and z.max() <= hmax + 1e-6
    assert (h > 0).any() and (h < 0).any()
    if d == 1.0:
        assert z.max() > 0.09


# ---------------------------------------------------------------- grid


def small_cfg(**kw):
    base = dict(num_rows=3, num_cols=4, tile_size=3.0, border_width=1.0)
    base.update(kw)
    return TerrainCfg(**base)


def test_proportions_honoured():
    assert assign_columns({"uniform": 1, "stairs": 3}, 8) == ["uniform"] * 2 + ["stairs"] * 6
    cols = assign_columns({"flat": 1, "wave": 1, "stairs": 1}, 8)
    assert sorted(cols.count(t) for t in ("flat", "wave", "stairs")) == [2, 3, 3]
    assert assign_columns({"flat": 0, "wave": 2}, 5) == ["wave"] * 5
    grid = TerrainGrid(small_cfg(num_cols=8, proportions={"uniform": 1, "stairs": 3}))
    assert list(grid.tile_types[0]) == ["uniform"] * 2 + ["stairs"] * 6
    assert (grid.tile_types == np.array(grid.col_types, dtype=object)[None]).all()


def test_grid_layout_and_origins():
    grid = TerrainGrid(small_cfg(proportions={"stairs_up": 1, "slope_down": 1, "wave": 1, "obstacles": 1}))
    n, b = 30, 10
    assert grid.tile_cells == n and grid.border_cells == b
    assert grid.heights.shape == (3 * n + 2 * b, 4 * n + 2 * b) and grid.heights.dtype == np.float32
    np.testing.assert_allclose(grid.origin, [-1.0, -1.0])
    np.testing.assert_allclose(grid.row_difficulty, [0.0, 0.5, 1.0])
    assert grid.tile_difficulty.shape == (3, 4)
    # border flat at 0
    assert not grid.heights[:b].any() and not grid.heights[:, -b:].any()
    # origins: tile centres, z = height under the centre (the spawn square)
    assert grid.tile_origins.shape == (3, 4, 3)
    for r in range(3):
        for c in range(4):
            x, y, z = grid.tile_origins[r, c]
            assert (x, y) == pytest.approx(((r + 0.5) * 3.0, (c + 0.5) * 3.0))
            assert z == pytest.approx(float(grid.height_at(np.array([x]), np.array([y]))[0]), abs=1e-6)
    assert grid.tile_origins[2, 0, 2] == pytest.approx(0.12 * 3)  # stairs up, d=1: 3 steps of 0.12 on 3 m tiles
    assert grid.tile_origins[2, 1, 2] < 0  # pyramid pit
    # deterministic in the seed
    np.testing.assert_array_equal(grid.heights, TerrainGrid(grid.cfg).heights)
    assert not np.array_equal(grid.heights, TerrainGrid(grid.cfg.replace(seed=1)).heights)


def test_single_type_fixed_difficulty():
    cfg = TerrainCfg.single("stairs", difficulty=0.5, num_cols=2, tile_size=3.0, border_width=0.5)
    grid = TerrainGrid(cfg)
    assert grid.tile_types.shape == (1, 2) and set(grid.col_types) == {"stairs"}
    np.testing.assert_allclose(grid.tile_difficulty, 0.5)
    for r, c in np.ndindex(grid.tile_types.shape):
        up = grid.tile_origins[r, c, 2] > 0
        assert grid.tile_variants[r, c] == ("stairs_up" if up else "stairs_down")
    rows = TerrainGrid(small_cfg(difficulty=0.25))
    np.testing.assert_allclose(rows.row_difficulty, 0.25)


def test_plane_mode_and_quantisation():
    plane = TerrainGrid(small_cfg(mode="plane"))
    assert not plane.heights.any() and set(plane.col_types) == {"flat"}
    q = TerrainGrid(small_cfg(vertical_scale=0.005, proportions={"uniform": 1, "wave": 1}))
    k = q.heights / 0.005
    np.testing.assert_allclose(k, np.round(k), atol=1e-3)


@pytest.mark.parametrize(
    "field,value",
    [
        ("tile_size", 0.0),
        ("tile_size", -8.0),
        ("horizontal_scale", 0.0),
        ("horizontal_scale", -0.1),
        ("border_width", -1.0),
        ("num_rows", 0),
        ("num_cols", -2),
        ("difficulty", 1.5),
        ("difficulty", -0.2),
        ("mode", "voxels"),
        ("slope_threshold", -1.0),
        ("step_slope_threshold", 0.0),
        ("vertical_scale", 0.0),
        ("stone_pit_ramp", -0.1),
        ("stone_pit_ramp", 1.5),
        ("tile_size", float("inf")),
        ("border_width", float("nan")),
        ("slope_threshold", float("nan")),
        ("num_rows", 2.5),
        ("seed", -1),
    ],
)
def test_bad_config_raises(field, value):
    with pytest.raises(ValueError) as e:
        TerrainCfg(**{field: value})
    assert field in str(e.value) and repr(value) in str(e.value)


@pytest.mark.parametrize(
    "props,needle",
    [({"lava": 1.0}, "'lava'"), ({"flat": 0.0, "wave": 0.0}, "sum"), ({"flat": -1.0}, "-1.0"), ({}, "proportions")],
)
def test_bad_proportions_raise(props, needle):
    with pytest.raises(ValueError, match="proportions") as e:
        TerrainCfg(proportions=props)
    assert needle in str(e.value)


def test_single_rejects_unknown_type_and_bad_difficulty():
    with pytest.raises(ValueError, match="'ramp'"):
        TerrainCfg.single("ramp", 0.5)
    with pytest.raises(ValueError, match="difficulty.*2.0"):
        TerrainCfg.single("stairs", 2.0)


# ---------------------------------------------------------------- mesh


def test_mesh_vertical_walls_at_stairs():
    grid = TerrainGrid(TerrainCfg.single("stairs_up", 1.0, tile_size=4.0, border_width=0.5))
    v, f = heightfield_to_mesh(grid.heights, grid.origin, grid.horizontal_scale, 0.75, closed=False)
    m = trimesh.Trimesh(v, f, process=False)
    nz = np.abs(m.face_normals[:, 2])
    vertical = (nz < 0.01) & (m.area_faces > 1e-9)
    # each step edge is a ring of vertical faces: 2 faces per cell along the ring
    assert vertical.sum() > 100
    # without the threshold the same stairs have no vertical face, only one-cell ramps
    v0, f0 = heightfield_to_mesh(grid.heights, grid.origin, grid.horizontal_scale, None, closed=False)
    assert (np.abs(trimesh.Trimesh(v0, f0, process=False).face_normals[:, 2]) < 0.01).sum() == 0
    # flat ground: none
    flat = TerrainGrid(TerrainCfg.single("flat", 1.0, tile_size=4.0, border_width=0.5))
    vf, ff = heightfield_to_mesh(flat.heights, flat.origin, flat.horizontal_scale, 0.75, closed=False)
    assert (np.abs(trimesh.Trimesh(vf, ff, process=False).face_normals[:, 2]) < 0.01).sum() == 0


def test_mesh_closed_watertight_and_obj_round_trip(tmp_path):
    grid = TerrainGrid(small_cfg(proportions={"stairs": 1, "stepping_stones": 1, "uniform": 1, "obstacles": 1}))
    m = grid.mesh()
    nx, ny = grid.heights.shape
    assert len(m.faces) == 2 * (nx - 1) * (ny - 1) + 3 * 2 * ((nx - 1) + (ny - 1))
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    # top sheet keeps the heights, in grid order
    np.testing.assert_allclose(m.vertices[: nx * ny, 2], grid.heights.ravel(), atol=1e-6)
    v, f = grid.mesh_arrays()
    assert v.dtype == np.float32 and f.dtype == np.int32
    np.testing.assert_allclose(v, m.vertices, atol=1e-6)
    np.testing.assert_array_equal(f, m.faces)
    path = tmp_path / "terrain.obj"
    export(grid, str(path))
    back = trimesh.load(str(path), process=False)
    assert back.faces.shape == m.faces.shape
    np.testing.assert_allclose(back.vertices, m.vertices, atol=1e-4)
    np.testing.assert_allclose(back.bounds, m.bounds, atol=1e-4)
    export(grid, str(tmp_path / "terrain.ply"))
    assert len(trimesh.load(str(tmp_path / "terrain.ply"), process=False).faces) == len(m.faces)


def test_render_png(tmp_path):
    out = tmp_path / "t.png"
    render(TerrainGrid(small_cfg()), str(out), dpi=60)
    assert out.stat().st_size > 1000
    img = matplotlib.image.imread(str(out))
    assert img.ndim == 3 and img.shape[0] > 50 and img.shape[1] > 50


# ---------------------------------------------------------------- curriculum


def make_curriculum(num_envs=8, rows=5, cols=2, init=0, **kw):
    origins = np.zeros((rows, cols, 3), dtype=np.float32)
    origins[..., 0] = np.arange(rows)[:, None] * 8.0 + 4.0
    origins[..., 1] = np.arange(cols)[None, :] * 8.0 + 4.0
    origins[..., 2] = np.arange(rows)[:, None] * 0.1
    return TerrainCurriculum(origins, tile_size=8.0, num_envs=num_envs, max_init_level=init, seed=0, **kw)


def test_command_curriculum_promotes_at_the_commanded_speed_and_demotes_on_falls():
    cur = make_curriculum(mode="command", promote_ratio=0.8)
    cur.levels[:] = 2
    ids = torch.arange(6)
    # 0: 9 of 10 m, no fall -> up; 1: 5 of 10 m (past half a tile, then stood) -> stays (the distance rule promotes);
    # 2: 9 of 10 m but fell -> down; 3: 1 of 10 m -> down; 4: 4.5 of 5 m -> up; 5: 3 of 5 m, no fall -> stays
    walked = torch.tensor([9.0, 5.0, 9.0, 1.0, 4.5, 3.0])
    cmd = torch.tensor([10.0, 10.0, 10.0, 10.0, 5.0, 5.0])
    fell = torch.tensor([False, False, True, False, False, False])
    cur.update(ids, walked, cmd, fell)
    assert cur.levels[:6].tolist() == [3, 2, 1, 1, 3, 2]
    legacy = make_curriculum()
    legacy.levels[:] = 2
    legacy.update(ids, walked, cmd, fell)  # the distance rule ignores falls and promotes a half-tile stand
    assert legacy.levels[:6].tolist() == [3, 3, 3, 1, 3, 2]


def test_curriculum_mode_is_checked():
    with pytest.raises(ValueError, match="mode"):
        make_curriculum(mode="speed")
    with pytest.raises(ValueError, match="promote_ratio"):
        make_curriculum(mode="command", promote_ratio=1.5)
    from warp_biped.config import EnvCfg

    with pytest.raises(ValueError, match="curriculum_mode"):
        EnvCfg(curriculum_mode="speed").validate()


def test_curriculum_initial_assignment():
    cur = make_curriculum(init=0)
    assert cur.levels.dtype == torch.long and (cur.levels == 0).all()
    assert cur.types.tolist() == [0, 0, 0, 0, 1, 1, 1, 1]
    assert cur.env_origins.shape == (8, 3)
    torch.testing.assert_close(cur.env_origins[5], torch.tensor([4.0, 12.0, 0.0]))
    assert cur.mean_level().item() == 0.0
    spread = make_curriculum(num_envs=200, init=3)
    assert set(spread.levels.tolist()) == {0, 1, 2, 3}


def test_curriculum_promote_and_demote():
    cur = make_curriculum()
    cur.levels[:] = 2
    ids = torch.tensor([0, 1, 2, 5])
    walked = torch.tensor([4.5, 1.0, 3.0, 3.9])  # half a tile is 4 m
    cmd = torch.tensor([10.0, 10.0, 5.0, 6.0])  # env 1 covered 1 of 10 m: demote; env 2 covered 3 of 5 m: stay
    cur.update(ids, walked, cmd)
    assert cur.levels.tolist() == [3, 1, 2, 2, 2, 2, 2, 2]
    torch.testing.assert_close(cur.env_origins[0], torch.tensor([28.0, 4.0, 0.3]))
    torch.testing.assert_close(cur.env_origins[1], torch.tensor([12.0, 4.0, 0.1]))
    assert cur.mean_level().item() == pytest.approx(16 / 8)
    # level 0 does not go negative
    cur.levels[:] = 0
    cur.update(torch.tensor([3]), torch.tensor([0.0]), torch.tensor([20.0]))
    assert cur.levels[3].item() == 0


def test_curriculum_wraps_past_top_to_random_level():
    cur = make_curriculum(num_envs=400)
    cur.levels[:] = 4  # top level of 5
    ids = torch.arange(400)
    cur.update(ids, torch.full((400,), 6.0), torch.full((400,), 10.0))
    lv = cur.levels
    assert lv.min() >= 0 and lv.max() <= 4
    assert len(set(lv.tolist())) == 5  # spread over all levels
    np.testing.assert_allclose(cur.env_origins[:, 2].numpy(), lv.numpy() * 0.1, atol=1e-6)


def test_curriculum_zero_command_no_crash_no_demotion():
    cur = make_curriculum()
    cur.levels[:] = 3
    ids = torch.arange(8)
    cmd = commanded_distance(torch.zeros(8, 2), 20.0)
    assert (cmd == 0).all()
    cur.update(ids, torch.zeros(8), cmd)
    assert (cur.levels == 3).all() and torch.isfinite(cur.env_origins).all()
    # a positive command with no motion does demote
    cur.update(ids[:1], torch.zeros(1), torch.tensor([1.0]))
    assert cur.levels[0].item() == 2


def test_curriculum_disabled_is_frozen():
    cur = make_curriculum()
    cur.enabled = False
    cur.update(torch.arange(8), torch.full((8,), 100.0), torch.ones(8))
    assert (cur.levels == 0).all()


def test_curriculum_update_where_equals_update_on_the_masked_envs():
    """The env's sync-free path (a mask over all envs) moves the same envs to the same levels and origins as the
    id-based one, and leaves the others alone."""
    a, b = make_curriculum(num_envs=8), make_curriculum(num_envs=8)
    for c in (a, b):
        c.levels[:] = torch.tensor([2, 2, 2, 2, 0, 1, 3, 3])
    walked = torch.tensor([4.5, 1.0, 3.0, 3.9, 0.0, 5.0, 9.0, 0.1])
    cmd = torch.tensor([10.0, 10.0, 5.0, 6.0, 20.0, 0.0, 1.0, 0.0])
    mask = torch.tensor([True, True, True, False, True, True, False, True])
    ids = mask.nonzero().flatten()
    a.update(ids, walked[ids], cmd[ids])
    b.update_where(mask, walked, cmd)
    assert b.levels.tolist() == a.levels.tolist() == [3, 1, 2, 2, 0, 2, 3, 3]
    torch.testing.assert_close(b.env_origins, a.env_origins)


def test_curriculum_level_counts_resume_with_another_number_of_envs():
    """level_counts is the curriculum without its per-env assignment; a curriculum of another size drawing from it
    reproduces each column's level distribution, moves origins along, and every worker slice draws what the whole
    curriculum draws."""
    src = make_curriculum(num_envs=8)
    src.levels[:] = torch.tensor([0, 3, 3, 3, 4, 4, 1, 4])
    counts = src.level_counts()
    assert counts.tolist() == [[1, 0, 0, 3, 0], [0, 1, 0, 0, 3]]
    big = make_curriculum(num_envs=4000)
    big.resume_from_counts(counts.numpy())
    for col, want in enumerate(counts.float() / counts.sum(1, keepdim=True)):
        got = torch.bincount(big.levels[big.types == col], minlength=5).float() / (big.types == col).sum()
        torch.testing.assert_close(got, want, atol=0.04, rtol=0)
    np.testing.assert_allclose(big.env_origins[:, 2].numpy(), big.levels.numpy() * 0.1, atol=1e-6)
    whole = make_curriculum(num_envs=10)
    whole.resume_from_counts(counts)
    halves = [make_curriculum(num_envs=10, worlds=w) for w in ((0, 4), (4, 10))]
    for h in halves:
        h.resume_from_counts(counts)
    assert torch.cat([h.levels for h in halves]).tolist() == whole.levels.tolist()
    # a column with no counts keeps its levels; a grid of another shape is refused
    part = make_curriculum(num_envs=8)
    part.levels[:] = 2
    part.resume_from_counts(torch.tensor([[0, 0, 0, 0, 0], [0, 0, 0, 0, 5]]))
    assert part.levels.tolist() == [2, 2, 2, 2, 4, 4, 4, 4]
    with pytest.raises(ValueError, match=r"shape \(3, 5\).*\(2, 5\)"):
        part.resume_from_counts(np.ones((3, 5)))


def _made_of_steps(h: np.ndarray) -> bool:
    """A tile of flat pieces with steps between them: most neighbouring heights equal, every other pair at least
    1 cm apart (a slope's or a rough tile's rises are small and everywhere)."""
    d = np.concatenate([np.abs(np.diff(h, axis=0)).ravel(), np.abs(np.diff(h, axis=1)).ravel()])
    rises = d[d > 1e-6]
    return rises.size > 0 and rises.min() >= 0.01 and rises.size < 0.3 * d.size


def test_every_stepped_type_has_vertical_walls_at_low_difficulty():
    """Every generator whose tiles are made of steps (found from its heights, seeds 0-2 at d = 0.1) is in
    STEPPED_TYPES, and each of those types' mesh at d = 0.1, where its rises (3 cm stairs, 2-5 cm obstacles) lie
    below the general 7.5 cm threshold, stands vertical at every step: along the axis of each rise above 5 mm the
    lower vertex sits right under the higher one (at a stair's corner it moves along both axes), and the mesh
    has vertical faces. Not checked: a one-cell pit (a vertex lower than both its neighbours along the axis, which
    obstacles can make), whose vertex can move under one side only."""
    from warp_biped.terrains.grid import STEPPED_TYPES

    stepped = {t for t in hf.TERRAIN_TYPES for seed in range(3)
               if _made_of_steps(hf.generate(t, 0.1, 4.0, 0.1, np.random.default_rng(seed)))}
    # the detector works (Table II's stepping stones rise at most 1 cm at d = 0.1: below its 5 mm steps, often)
    assert {"stairs", "stairs_up", "stairs_down", "obstacles", "stepping_stones_gaps"} <= stepped
    assert not stepped & {"flat", "uniform", "wave", "slope", "slope_up", "slope_down"}, stepped
    assert stepped <= set(STEPPED_TYPES), f"made of steps but not in STEPPED_TYPES: {stepped - set(STEPPED_TYPES)}"
    for kind in STEPPED_TYPES:
        grid = TerrainGrid(TerrainCfg.single(kind, 0.1, tile_size=4.0, border_width=0.5, seed=1))
        h = grid.heights.astype(np.float64)
        v, f = grid.mesh_arrays(closed=False)
        xy = v[: h.size, :2].reshape(h.shape + (2,)).astype(np.float64)
        walls = 0
        for axis in (0, 1):
            rise = np.diff(h, axis=axis)
            a = xy[:-1] if axis == 0 else xy[:, :-1]
            b = xy[1:] if axis == 0 else xy[:, 1:]
            steps = np.abs(rise) > 0.005
            hp = np.pad(h, [(1, 1) if k == axis else (0, 0) for k in range(2)], mode="edge")
            n = h.shape[axis]
            mid, before, after = (np.take(hp, range(k, k + n), axis=axis) for k in (1, 0, 2))
            pit = (before - mid > 0.005) & (after - mid > 0.005)  # one-cell pits
            pit_a, pit_b = (np.take(pit, range(k, k + n - 1), axis=axis) for k in (0, 1))
            steps &= ~((rise > 0) & pit_a) & ~((rise < 0) & pit_b)  # the lower vertex is not a one-cell pit
            gap = np.abs(a[..., axis] - b[..., axis])[steps]
            assert gap.size and gap.max() < 1e-5, f"{kind}: {np.sum(gap > 1e-5)} of {gap.size} steps are ramps"
            walls += gap.size
        m = trimesh.Trimesh(v, f, process=False)
        vertical = (np.abs(m.face_normals[:, 2]) < 0.01) & (m.area_faces > 1e-9)
        assert vertical.sum() >= walls, (kind, vertical.sum(), walls)  # two triangles per wall cell


@pytest.mark.parametrize("kind", ["stairs", "obstacles"])
def test_low_steps_are_walls_not_ramps(kind):
    """At difficulty 0 stairs rise 2 cm and obstacles stand 2 cm: under the general 0.75 threshold (7.5 cm per 0.1 m
    cell) they would be one-cell ramps; on stepped tiles every such rise is a vertical wall, and a smooth tile (wave)
    next to them keeps its ramps."""
    from warp_biped.terrains.mesh import wall_offsets

    grid = TerrainGrid(TerrainCfg(num_rows=1, num_cols=2, tile_size=4.0, border_width=0.5, difficulty=0.0,
                                  proportions={kind: 1.0, "wave": 1.0}, seed=2))
    h, s, n, b = grid.heights, grid.horizontal_scale, grid.tile_cells, grid.border_cells
    mx, my = wall_offsets(h, s, grid.wall_threshold)
    tile = (slice(b, b + n), slice(b, b + n))
    rises = np.abs(np.diff(h[tile], axis=0))
    assert 0.015 < rises.max() < 0.075  # a low step, below the general threshold
    moved = (mx != 0)[b : b + n, b : b + n]
    assert moved.any() and moved.sum() >= 0.5 * (rises > 0.005).sum()
    # the same heights under the general threshold alone: no walls at all on this tile
    mx0, _ = wall_offsets(h, s, grid.cfg.slope_threshold)
    assert not (mx0 != 0)[tile].any()
    # the wave column (second tile) keeps the general threshold
    assert (grid.wall_threshold[b : b + n, b + n : b + 2 * n] == grid.cfg.slope_threshold).all()
    # and the mesh really stands vertical there: some top-sheet vertices share xy with a neighbour of another height
    v, _ = grid.mesh_arrays(closed=False)
    top = v[: h.size].reshape(h.shape + (3,))[tile]
    xy = np.round(top[..., :2].reshape(-1, 2), 5)
    _, counts = np.unique(xy, axis=0, return_counts=True)
    assert (counts > 1).any()
