"""Physics benchmarks: the Simulator alone, MuJoCo C's rollout on the same model, the terrain options."""

from __future__ import annotations

import argparse
import time

import numpy as np
from benches.registry import DECIMATION, _best_of, _warm_and_time, register


@register("sim")
def bench_sim(n: int, opts: argparse.Namespace) -> dict:
    """Simulator.step() (decimation x (PD kernel + SolverMuJoCo step), one captured graph) on a plane."""

    from warp_biped.sim import SimCfg, Simulator

    t0 = time.perf_counter()
    sim = Simulator(SimCfg(num_worlds=n, device=opts.device, pose=opts.pose, decimation=DECIMATION,
                           use_graph=not opts.no_graph))
    build, rates = _warm_and_time(sim, n, opts, t0)
    z = float(sim.root_pose[:, 2].mean())  # sanity: the robots are still standing
    env = _best_of(rates)
    return {
        "env_steps_per_s": env["best"],
        "physics_steps_per_s": env["best"] * DECIMATION,
        "env_steps_per_s_windows": env,
        "build_and_warmup_s": build,
        "base_height_end": z,
        "device": str(sim.device),
    }


def pd_position_model(kp: float = 20.0, kv: float = 0.5):
    """scene.xml with every motor turned into a position actuator (kp, kv, forcerange = effort limit)."""
    import mujoco

    from warp_biped.paths import A1_SCENE_XML

    spec = mujoco.MjSpec.from_file(str(A1_SCENE_XML))
    for act in spec.actuators:
        effort = float(act.ctrlrange[1])  # the motors' ctrlrange is the effort limit
        act.set_to_position(kp=kp, kv=kv)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-effort, effort]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE  # controls are now joint angles
    return spec.compile()


@register("mujoco_c")
def bench_mujoco_c(n: int, opts: argparse.Namespace) -> dict:
    """mujoco.rollout of N worlds with --mj_threads threads, PD as position actuators (see module docstring)."""
    import mujoco
    from mujoco import rollout

    from warp_biped import robot

    model = pd_position_model()
    data = [mujoco.MjData(model) for _ in range(opts.mj_threads)]
    d = data[0]
    pose = robot.default_root_pose(opts.pose).astype(np.float64)
    target = robot.default_joint_pos(opts.pose).astype(np.float64)
    d.qpos[:3], d.qpos[3:7], d.qpos[7:] = pose[:3], pose[[6, 3, 4, 5]], target  # MuJoCo quaternions are wxyz
    mujoco.mj_forward(model, d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, d, state0, spec)
    state0 = np.tile(state0, (n, 1))
    control = np.tile(target, (n, 1, 1))  # constant PD targets, tiled over steps by rollout
    with rollout.Rollout(nthread=opts.mj_threads) as r:
        # calibrate nstep so one timed rollout lasts about opts.seconds (rollouts start from the standing state)
        nstep = 20
        t0 = time.perf_counter()
        r.rollout(model, data, state0, control, nstep=nstep)
        rate = n * nstep / (time.perf_counter() - t0)
        nstep = max(DECIMATION, int(rate * opts.seconds / opts.repeat / n) // DECIMATION * DECIMATION)
        rates = []
        for _ in range(opts.repeat):
            t0 = time.perf_counter()
            states, _ = r.rollout(model, data, state0, control, nstep=nstep)
            rates.append(n * nstep / (time.perf_counter() - t0))
    z = float(states[:, -1, 1 + 2].mean())  # state = [time, qpos, ...]
    phys = _best_of(rates)
    return {
        "env_steps_per_s": phys["best"] / DECIMATION,
        "physics_steps_per_s": phys["best"],
        "physics_steps_per_s_windows": phys,
        "timed_physics_steps_per_rollout": nstep,
        "threads": opts.mj_threads,
        "base_height_end": z,
    }



def _bench_grid(opts: argparse.Namespace):
    """The terrain of terrain_options: the curriculum grid of every type (rows = difficulty 0..1), 4 m tiles."""
    from warp_biped.terrains import TerrainCfg, TerrainGrid

    return TerrainGrid(TerrainCfg(num_rows=opts.terrain_rows, num_cols=opts.terrain_cols, tile_size=opts.terrain_tile,
                                  border_width=1.0, seed=0))


def _spread_on_terrain(sim, grid, pose: str, seed: int = 0) -> None:
    """Resets world i to a random xy on the grid's tiles (not only the flat spawn squares), yaw random, feet
    just above the highest ground under them."""
    import torch

    from warp_biped import robot

    rng = np.random.default_rng(seed)
    n = sim.num_worlds
    root0 = robot.default_root_pose(pose)
    feet = [sim.body_index(f"{leg}_foot") for leg in robot.LEGS]
    off = sim.body_q[0, feet, :3].cpu().numpy() - sim.root_pose[0, :3].cpu().numpy()[None]  # (4, 3) yaw 0
    x0, y0 = 0.5, 0.5
    x1 = grid.tile_size * grid.cfg.num_rows - 0.5
    y1 = grid.tile_size * grid.cfg.num_cols - 0.5
    xy = np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)], -1)
    yaw = rng.uniform(-np.pi, np.pi, n)
    c, s = np.cos(yaw), np.sin(yaw)
    fx = xy[:, :1] + c[:, None] * off[None, :, 0] - s[:, None] * off[None, :, 1]
    fy = xy[:, 1:] + s[:, None] * off[None, :, 0] + c[:, None] * off[None, :, 1]
    ground = grid.height_at(fx, fy).max(1)
    qz = np.stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)], -1)  # yaw about world z, xyzw
    q0 = np.broadcast_to(root0[3:], (n, 4))
    # q = qz * q0 (Hamilton product, xyzw)
    x1_, y1_, z1_, w1_ = qz.T
    x2_, y2_, z2_, w2_ = q0.T
    q = np.stack([w1_ * x2_ + x1_ * w2_ + y1_ * z2_ - z1_ * y2_, w1_ * y2_ - x1_ * z2_ + y1_ * w2_ + z1_ * x2_,
                  w1_ * z2_ + x1_ * y2_ - y1_ * x2_ + z1_ * w2_, w1_ * w2_ - x1_ * x2_ - y1_ * y2_ - z1_ * z2_], -1)
    root = np.concatenate([xy, (root0[2] + ground + 0.01)[:, None], q], -1).astype(np.float32)
    sim.reset(torch.ones(n, dtype=torch.bool), root_pose=torch.from_numpy(root))


@register("terrain_options")
def bench_terrain_options(n: int, opts: argparse.Namespace) -> dict:
    """Simulator.step() at N worlds on the plane (Newton's contacts, the default, and MuJoCo's own), on the terrain
    grid as a trimesh through Newton's CollisionPipeline (SimCfg.terrain_mesh, the BipedEnv path) and as a
    newton.Heightfield through MuJoCo's hfield contacts (SimCfg.terrain_heightfield) or through Newton's
    (heightfield_newton, SimCfg.heightfield_contacts); mesh_feet: the mesh colliding the feet alone, the other
    shapes' ground contacts found from the height grid (SimCfg.terrain_contacts = "feet").
    Terrain worlds start at random places of the grid (not the flat spawn squares). Reports physics steps/s per mode,
    the ratio to the plane, `low`: worlds whose trunk ended less than 0.1 m above the ground under it (fallen, e.g.
    into a stepping-stone pit) and `sunk`: trunk below the surface."""

    from warp_biped.sim import SimCfg, Simulator

    grid = _bench_grid(opts)
    modes = {}
    runs = []  # (name, mode, collide interval): the mesh once per --collide_intervals entry
    for mode in opts.terrain_modes:
        cis = opts.collide_intervals if mode == "mesh" else [1]
        runs += [(mode if ci == 1 else f"{mode}_collide{ci}", mode, ci) for ci in cis]
    for name, mode, ci in runs:
        kw = {"collide_interval": ci}
        if mode in ("mesh", "mesh_feet"):
            kw.update(terrain_mesh=grid.mesh_arrays(), njmax=opts.terrain_njmax)
            if mode == "mesh_feet":  # only the feet collide; the limbs' contacts found from the height grid
                kw.update(terrain_contacts="feet", terrain_grid=grid.sim_grid())
        elif mode == "plane_mujoco":  # the plane through MuJoCo's own collision (SimCfg.plane_contacts)
            kw.update(plane_contacts="mujoco")
        elif mode.startswith("heightfield"):  # heightfield_newton: the same field through Newton's CollisionPipeline
            kw.update(terrain_heightfield=(grid.heights, grid.origin, grid.horizontal_scale), njmax=opts.terrain_njmax,
                      heightfield_contacts="newton" if mode == "heightfield_newton" else "mujoco")
        t0 = time.perf_counter()
        sim = Simulator(SimCfg(num_worlds=n, device=opts.device, pose=opts.pose, decimation=DECIMATION,
                               use_graph=not opts.no_graph, **kw))
        on_plane = mode.startswith("plane")
        if not on_plane:
            _spread_on_terrain(sim, grid, opts.pose)
        build, rates = _warm_and_time(sim, n, opts, t0)
        pos = sim.root_pose[:, :3].cpu().numpy()
        above = pos[:, 2] - (grid.height_at(pos[:, 0], pos[:, 1]) if not on_plane else 0.0)
        env = _best_of(rates)
        modes[name] = {
            "physics_steps_per_s": env["best"] * DECIMATION,
            "env_steps_per_s": env["best"],
            "env_steps_per_s_windows": env,
            "build_and_warmup_s": build,
            "base_height_end": float(above.mean()),
            "low": int((above < 0.1).sum()),  # trunk < 0.1 m over the ground: fallen (a pit counts too)
            "sunk": int((above < -0.02).sum()),  # trunk under the ground surface: fell through
            "njmax": sim.cfg.njmax,
        }
        # a line per mode as it finishes: a call cut short by its time limit still reports the modes it ran
        print(f"  terrain_options N={n} {name}: {modes[name]['physics_steps_per_s']:,.0f} physics steps/s "
              f"(build {build:.0f} s)", flush=True)
        del sim
    base = modes.get("plane", {}).get("physics_steps_per_s")
    line = [f"N={n}"]
    for mode, r in modes.items():
        r["ratio_to_plane"] = r["physics_steps_per_s"] / base if base else None
        ratio = f" ({r['ratio_to_plane']:.2f}x plane)" if base and mode != "plane" else ""
        line.append(f"{mode} {r['physics_steps_per_s']:,.0f}{ratio} low {r['low']} sunk {r['sunk']}")
    print("  terrain_options " + " | ".join(line), flush=True)
    main_mode = "mesh" if "mesh" in modes else next(iter(modes))
    return {**{k: modes[main_mode][k] for k in ("physics_steps_per_s", "env_steps_per_s", "base_height_end")},
            "reported_mode": main_mode, "modes": modes, "grid_shape": list(grid.heights.shape),
            "device": opts.device}
