"""Terrain contact physics: things come to rest where the terrain's height grid says, on every terrain type.

1. Spheres (r 5 cm, translation-only so they cannot roll down slopes) dropped on every terrain type (4 m tiles,
   difficulty 0.5) through the Newton mesh + CollisionPipeline path the Simulator uses: after 1 s and until 5 s,
   each centre sits where a sphere of that radius touches the surface z = `TerrainGrid.height_at(x, y)` (the
   numpy twin of the HeightSampler) within 5 mm, and nothing sinks, slides or jitters.
2. The A1 (quadruped pose, Kp 80 / Kd 1) stands across two stair steps and on a 0.2 slope for 3 s: feet at
   terrain height + foot radius within 5 mm, the base sags no more than on flat ground and pitches as the feet's
   heights say, the weight is carried by the feet alone. (With Kp 20 / Kd 0.5 the pitched stance folds its rear
   legs until the rear calves sit on the ground: 25 deg nose-up instead of 10 and a third of the weight on the
   calves, measured; physical for that soft PD, so the test uses the authors' Kp 80 preset.)
3. The same stance on `SimCfg.terrain_heightfield` (MuJoCo hfield contacts), which also checks the grid's
   orientation in the hfield (x along rows of `heights`, y along columns).

One simulator per terrain build (module fixtures); about a minute warm on 2 CPU cores.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp
from warp_biped.terrains import TerrainCfg, TerrainGrid

from warp_biped import robot

TYPES = ("flat", "uniform", "wave", "stepping_stones", "slope", "stairs", "obstacles")
DIFFICULTY = 0.5
TILE = 4.0
R = 0.05  # sphere radius [m]
SPHERES_PER_TILE = 3
DT = 0.005
FOOT_R = 0.02  # a1.xml foot sphere radius [m]
TOL = 0.005


def expected_centre_height(grid: TerrainGrid, x, y, radius: float, step: float = 0.002) -> np.ndarray:
    """Lowest centre height of a sphere at xy that does not cut the terrain surface z = h(q) (h =
    `TerrainGrid.height_at`): max over q within the radius of h(q) + sqrt(r^2 - |q - xy|^2). Exact for any height
    surface (planes, creases, rough ground); sampled on a `step` grid (error ~ step^2 / 8r, < 0.01 mm here)."""
    u = np.arange(-radius, radius + 1e-9, step)
    du, dv = np.meshgrid(u, u, indexing="ij")
    keep = du**2 + dv**2 <= radius**2
    du, dv = du[keep], dv[keep]
    cap = np.sqrt(np.maximum(radius**2 - du**2 - dv**2, 0.0))
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    h = grid.height_at(x[..., None] + du, y[..., None] + dv)
    return (h + cap).max(-1)


def pick_points(grid: TerrainGrid, col: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """k xy points (cell centres) on tile (0, col): on cells whose mesh is the grid's (no vertex slid under a wall:
    there the mesh is vertical and the grid a one-cell ramp), no steeper than 0.5 (the sphere touches only that
    cell; on soft MuJoCo friction a sphere creeps down steeper ramps) and with no wall rising beside them, spread
    over distinct ground heights where the tile has several."""
    from warp_biped.terrains.mesh import wall_offsets

    s = grid.horizontal_scale
    h = grid.heights
    mx, my = wall_offsets(h, s, grid.wall_threshold)
    moved = (mx != 0) | (my != 0)  # vertices slid under a wall
    n0 = grid.border_cells + col * grid.tile_cells

    def max_rise(a):
        return max(np.abs(np.diff(a, axis=0)).max(), np.abs(np.diff(a, axis=1)).max())

    cand = []
    for i in range(grid.border_cells + 3, grid.border_cells + grid.tile_cells - 3):
        for j in range(n0 + 3, n0 + grid.tile_cells - 3):
            own = h[i : i + 2, j : j + 2]
            # the cell's own mesh is the grid's (no vertex slid), it is gentle, and no wall rises next to it
            # (the sphere would lean on it); 3-cell stair treads leave no cell 2 cells from every wall
            if (not moved[i : i + 2, j : j + 2].any() and max_rise(own) <= 0.5 * s
                    and (not moved[i - 1 : i + 3, j - 1 : j + 3].any()
                         or h[i - 1 : i + 3, j - 1 : j + 3].max() <= own.max() + 0.005)):
                cand.append((i, j))
    cand = np.array(cand)
    levels = np.round(h[cand[:, 0], cand[:, 1]], 3)
    order = rng.permutation(len(cand))
    chosen, seen = [], set()
    for idx in order:  # distinct heights first, then anything
        if levels[idx] not in seen:
            chosen.append(idx)
            seen.add(levels[idx])
        if len(chosen) == k:
            break
    for idx in order:
        if len(chosen) == k:
            break
        if idx not in chosen:
            chosen.append(idx)
    ij = cand[chosen].astype(np.float64) + 0.5  # cell centres: inside one cell, off the diagonals' vertices
    return np.stack([grid.origin[0] + ij[:, 0] * s, grid.origin[1] + ij[:, 1] * s], axis=-1)


@pytest.fixture(scope="module")
def spheres():
    """One Newton model: the 7-tile grid as a mesh, SPHERES_PER_TILE spheres per tile, simulated 5 s."""
    import newton

    grid = TerrainGrid(TerrainCfg(num_rows=1, num_cols=len(TYPES), proportions={t: 1.0 for t in TYPES},
                                  difficulty=DIFFICULTY, tile_size=TILE, border_width=0.5, seed=3))
    assert tuple(grid.col_types) == TYPES
    rng = np.random.default_rng(0)
    xy = np.concatenate([pick_points(grid, c, SPHERES_PER_TILE, rng) for c in range(len(TYPES))])
    tile = np.repeat(np.arange(len(TYPES)), SPHERES_PER_TILE)
    z0 = expected_centre_height(grid, xy[:, 0], xy[:, 1], R) + 0.05  # dropped from 5 cm

    b = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(b)
    b.rigid_gap = 0.005
    shape_cfg = newton.ModelBuilder.ShapeConfig(mu=1.0, gap=0.005)
    axis = newton.ModelBuilder.JointDofConfig
    for (x, y), z in zip(xy, z0, strict=True):
        start = wp.transform((float(x), float(y), float(z)), wp.quat_identity())
        body = b.add_link(xform=start)
        b.add_shape_sphere(body, radius=R, cfg=shape_cfg)  # density 1000: 0.52 kg
        # x, y, z slides: on a slope a free sphere rolls away; this one must be held by friction
        j = b.add_joint_d6(-1, body, parent_xform=start,
                           linear_axes=[axis(axis=(1, 0, 0)), axis(axis=(0, 1, 0)), axis(axis=(0, 0, 1))])
        b.add_articulation([j])
    v, f = grid.mesh_arrays()
    b.add_shape_mesh(body=-1, mesh=newton.Mesh(v, f.reshape(-1)), cfg=shape_cfg)
    model = b.finalize(device="cpu")
    nb = model.body_count
    solver = newton.solvers.SolverMuJoCo(model, njmax=16 * nb, nconmax=4 * nb, use_mujoco_contacts=False)
    s0, s1, ctrl = model.state(), model.state(), model.control()
    newton.eval_fk(model, model.joint_q, model.joint_qd, s0)
    pipe = newton.CollisionPipeline(model, rigid_contact_max=8 * nb)
    contacts = pipe.contacts()
    record = {}
    checkpoints = {int(round(t / DT)): t for t in (1.0, 2.5, 5.0)}
    for k in range(1, max(checkpoints) + 1):
        pipe.collide(s0, contacts)
        solver.step(s0, s1, ctrl, contacts, DT)
        s0, s1 = s1, s0
        if k in checkpoints:
            record[checkpoints[k]] = (s0.body_q.numpy()[:, :3].copy(), s0.body_qd.numpy()[:, :3].copy())
    return grid, tile, xy, record


@pytest.mark.parametrize("terrain", TYPES)
def test_sphere_rests_at_terrain_height(spheres, terrain):
    grid, tile, xy, record = spheres
    sel = tile == TYPES.index(terrain)
    if terrain != "flat":
        # the points sample the tile's relief, not only its flat spawn level (stones: all tops at 0)
        h = grid.height_at(xy[sel, 0], xy[sel, 1])
        assert terrain == "stepping_stones" or np.ptp(h) > 0.01, (terrain, h)
    for t, (pos, vel) in record.items():
        p = pos[sel]
        want = expected_centre_height(grid, p[:, 0], p[:, 1], R)
        err = p[:, 2] - want
        assert np.all(np.isfinite(p)), (terrain, t, p)
        assert np.abs(err).max() < TOL, f"{terrain} t={t}s: centre - expected [mm] {np.round(1000 * err, 2)}"
        assert np.abs(vel[sel]).max() < 0.02, f"{terrain} t={t}s: still moving {vel[sel]}"
    # from 1 s to 5 s: no sinking and no creep
    p1, p5 = record[1.0][0][sel], record[5.0][0][sel]
    assert np.abs(p5[:, 2] - p1[:, 2]).max() < 0.002, (terrain, p5[:, 2] - p1[:, 2])
    assert np.linalg.norm(p5[:, :2] - p1[:, :2], axis=-1).max() < 0.01, (terrain, p5[:, :2] - p1[:, :2])


# ---------------------------------------------------------------------------------------------- the A1
STANCE_TILES = ("flat", "stairs_up", "slope_up")
#: 0.7: 9 cm steps, above the mesh's wall threshold (0.75 x 0.1 m cell), so the risers are vertical walls; at 0.5
#: the 7 cm risers are one-cell ramps of slope 0.7 (front feet placed on one slid back and pitched the robot 18 deg)
STANCE_DIFFICULTY = 0.7
REAR_INTO_TREAD = 0.035  # m: rear feet 3.5 cm past the riser behind them, front feet 4 cm before the next


def _stance_grid() -> TerrainGrid:
    return TerrainGrid(TerrainCfg(num_rows=1, num_cols=len(STANCE_TILES), proportions={t: 1.0 for t in STANCE_TILES},
                                  difficulty=STANCE_DIFFICULTY, tile_size=TILE, border_width=0.5))


def _run_stance(terrain_kw: dict, grid: TerrainGrid, seconds: float):
    """World w stands on tile w of STANCE_TILES, heading +x from the tile's -x half. On the stairs the rear
    feet are just past the riser of tread 2 and the front feet on tread 3 (one step higher); on the slope the
    whole robot is on the 0.28 incline. The start pose is pitched to the ground with the lowest foot 3 mm up.
    Returns (sim, feet, records {t: (feet pos, base pose, contact forces)})."""
    from warp_biped.sim import SimCfg, Simulator

    n = len(STANCE_TILES)
    sim = Simulator(SimCfg(num_worlds=n, device="cpu", pose="quadruped", kp=80.0, kd=1.0, **terrain_kw))
    feet = [sim.body_index(f"{leg}_foot") for leg in robot.LEGS]
    root0 = robot.default_root_pose("quadruped")
    foot_off = sim.body_q[0, feet, :3].numpy() - root0[:3]  # quadruped pose at the origin
    half = 0.5 * grid.tile_size
    pose = np.tile(root0, (n, 1)).astype(np.float32)
    assert np.allclose(root0[3:], (0, 0, 0, 1))  # the quadruped pose is level; we pitch it to the ground below
    for w in range(n):
        cx, cy = grid.tile_origins[0, w, :2]
        rear = cx - half + 2 * 0.3 + REAR_INTO_TREAD  # the rear feet's x
        fx = rear + foot_off[:, 0] - foot_off[2:, 0].mean()
        gz = grid.height_at(fx, cy + foot_off[:, 1])
        pitch = np.arctan2(gz[:2].mean() - gz[2:].mean(), foot_off[:2, 0].mean() - foot_off[2:, 0].mean())
        c, sn = np.cos(pitch), np.sin(pitch)  # nose up = rotation by -pitch about y
        fo = foot_off
        off = np.stack([c * fo[:, 0] - sn * fo[:, 2], fo[:, 1], sn * fo[:, 0] + c * fo[:, 2]], -1)
        pose[w, :2] = (rear - off[2:, 0].mean(), cy)
        gz = grid.height_at(pose[w, 0] + off[:, 0], pose[w, 1] + off[:, 1])
        pose[w, 2] = (gz + FOOT_R + 0.003 - off[:, 2]).max()  # lowest foot 3 mm above its ground
        pose[w, 3:] = (0.0, -np.sin(pitch / 2), 0.0, np.cos(pitch / 2))
    sim.reset(torch.ones(n, dtype=torch.bool), root_pose=torch.from_numpy(pose))
    records = {}
    steps = int(round(seconds / sim.dt))
    marks = {int(round(t / sim.dt)): t for t in np.arange(1.0, seconds + 1e-6, 1.0)}
    for k in range(1, steps + 1):
        sim.step()
        if k in marks:
            records[float(marks[k])] = (sim.body_q[:, feet, :3].numpy().copy(), sim.root_pose.numpy().copy(),
                                        sim.contact_forces.numpy().copy())
    return sim, feet, records


def _check_stance(grid, sim, feet, records, creep_tol=0.05):
    s = robot.TOTAL_MASS * 9.81
    ts = sorted(records)
    fp0 = records[ts[0]][0]
    h0 = grid.height_at(fp0[..., 0], fp0[..., 1])
    # preconditions: the stair world stands across a step (front feet one step above the rear), slope on incline
    from warp_biped.terrains.heightfields import step_height

    w_st, w_sl = STANCE_TILES.index("stairs_up"), STANCE_TILES.index("slope_up")
    assert abs((h0[w_st, :2].mean() - h0[w_st, 2:].mean()) - step_height(STANCE_DIFFICULTY)) < 1e-4, h0[w_st]
    assert np.all(h0[w_sl] > 0.05) and np.ptp(h0[w_sl]) > 0.05, h0[w_sl]
    for t in ts:
        fp, base, cf = records[t]
        assert np.all(np.isfinite(base)), (t, base)
        want = expected_centre_height(grid, fp[..., 0], fp[..., 1], FOOT_R)
        err = fp[..., 2] - want
        assert np.abs(err).max() < TOL, f"t={t}s: foot - (terrain + r) [mm] per world x leg\n{np.round(1000 * err, 2)}"
        # all the weight on the feet, nothing else touches (a calf or thigh against a riser would show here)
        fz = cf[:, :, 2]
        assert np.allclose(fz[:, feet].sum(1), s, rtol=0.05), (t, fz[:, feet].sum(1), s)
        others = [i for i in range(cf.shape[1]) if i not in feet]
        assert np.abs(cf[:, others]).max() < 0.01 * s, (t, cf[:, others])
    # base height over the ground under the feet: after settling it changes no more than on flat ground
    z = np.array([records[t][1][:, 2] - grid.height_at(*records[t][0][..., :2].transpose(2, 0, 1)).mean(1) for t in ts])
    sag = z[-1] - z[0]
    flat = STANCE_TILES.index("flat")
    assert np.abs(sag - sag[flat]).max() < TOL, f"base height change {ts[0]}->{ts[-1]} s per world [mm] {1000 * sag}"
    # feet stay put on flat ground and stairs; on the slope MuJoCo's soft friction lets the stance creep down
    # (measured 1.5 cm/s on 0.28 with mu 1, the same with hfield contacts: a solver property, not the terrain's)
    feet_xy = np.array([records[t][0][..., :2] for t in ts])
    creep = np.linalg.norm(feet_xy[-1] - feet_xy[0], axis=-1).max(1)  # per world
    slope = STANCE_TILES.index("slope_up")
    assert np.all(np.delete(creep, slope) < 0.01), creep  # flat: 3.5 mm while the PD settles
    assert creep[slope] < creep_tol, creep
    # pitch (nose up > 0) as the ground under the feet says: atan(rise front - rear over the feet's x spacing)
    for t in ts:
        fp, base = records[t][0], records[t][1]
        qx, qy, qz, qw = base[:, 3:].T
        assert np.all(np.abs(qx) < 0.02) and np.all(np.abs(qz) < 0.02), (t, base[:, 3:])  # no roll, no yaw
        pitch = np.degrees(-2.0 * np.arctan2(qy, qw))
        gz = grid.height_at(fp[..., 0], fp[..., 1])
        rise, run = gz[:, :2].mean(1) - gz[:, 2:].mean(1), fp[:, :2, 0].mean(1) - fp[:, 2:, 0].mean(1)
        want = np.degrees(np.arctan2(rise, run))
        assert np.abs(pitch - want).max() < 3.0, (t, pitch, want)


@pytest.mark.parametrize("contacts", ["all", "feet"])
def test_a1_stands_on_stairs_and_slope_mesh(contacts):
    """Also with only the feet colliding (SimCfg.terrain_contacts): the same stance, and the geometric limb
    contacts report nothing touching next to the riser (what `_check_stance` asserts of the contact forces)."""
    grid = _stance_grid()
    kw = {"terrain_contacts": "feet", "terrain_grid": grid.sim_grid()} if contacts == "feet" else {}
    sim, feet, records = _run_stance({"terrain_mesh": grid.mesh_arrays(), "njmax": 128, **kw}, grid, seconds=3.0)
    assert (sim._overlap is not None) == (contacts == "feet")
    _check_stance(grid, sim, feet, records)


@pytest.mark.parametrize("contacts", ["mujoco", "newton"])
def test_a1_stands_on_stairs_and_slope_heightfield(contacts):
    """`SimCfg.terrain_heightfield`: MuJoCo hfield contacts, and Newton's heightfield contacts
    (`heightfield_contacts="newton"`), give the same stance (feet mid-tread, so the hfield's one-cell ramps at the
    risers are not touched). Also fails if x/y of the grid were swapped."""
    grid = _stance_grid()
    assert grid.heights.shape[0] != grid.heights.shape[1]  # non-square: a transposed hfield would misplace tiles
    hf = (grid.heights, grid.origin, grid.horizontal_scale)
    sim, feet, records = _run_stance(
        {"terrain_heightfield": hf, "heightfield_contacts": contacts, "njmax": 128}, grid, seconds=2.0
    )
    assert (sim._pipeline is not None) == (sim._merge is not None) == (contacts == "newton")  # feet merged as on a mesh
    _check_stance(grid, sim, feet, records)


def test_terrain_heightfield_arguments():
    from warp_biped.sim import SimCfg

    grid = _stance_grid()
    with pytest.raises(ValueError, match="not both"):
        SimCfg(terrain_mesh=grid.mesh_arrays(), terrain_heightfield=(grid.heights, grid.origin, 0.1)).validate()
    with pytest.raises(ValueError, match="terrain_heightfield"):
        SimCfg(terrain_heightfield=(np.zeros(5), grid.origin, 0.1)).validate()
    with pytest.raises(ValueError, match="heightfield_contacts.*'bullet'"):
        SimCfg(heightfield_contacts="bullet").validate()
