"""Throughput benchmarks: the Simulator (Newton + mujoco_warp) against MuJoCo C, for a list of world counts.

    python tools/bench_kernels.py --device cpu --num_worlds 16 64 256 --out bench.json
    python tools/bench_kernels.py --quick                   # about a minute on a 2-core CPU
    python tools/bench_kernels.py --device cuda --num_worlds 1024 4096 16384 --bench sim

One function per benchmark, registered by name in BENCHMARKS (add the env / terrain steps there); each takes
(num_worlds, opts) and returns a dict with at least physics_steps_per_s and env_steps_per_s. Timings are
wall-clock after a warm-up (graph capture and compilation excluded), with wp.synchronize() before every clock read;
--seconds is split into --repeat windows and the best window is reported (the median is in the JSON).

MuJoCo C baseline (`mujoco_c`): `mujoco.rollout.Rollout(nthread=--mj_threads)` over N independent rollouts of
scene.xml. Rollouts are open-loop, so the explicit PD of the Simulator cannot be computed in Python between
steps; instead the model is rebuilt in memory (mujoco.MjSpec) with each motor replaced by a position actuator
with kp=20, kv=0.5 and forcerange = the motor's effort limit, and the PD targets are the (constant) controls.
This is the same PD law (MuJoCo's implicitfast treats the kv term implicitly, a negligible cost difference).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable

import numpy as np

DECIMATION = 4  # one env step = 4 physics steps of 0.005 s (policy at 50 Hz)

BENCHMARKS: dict[str, Callable[[int, argparse.Namespace], dict]] = {}


def register(name: str):
    def deco(fn):
        BENCHMARKS[name] = fn
        return fn

    return deco


def _timed(step: Callable[[], None], sync: Callable[[], None], min_seconds: float, batch: int) -> tuple[int, float]:
    """Calls step() in batches until min_seconds have passed; returns (calls, seconds)."""
    sync()
    calls, t0 = 0, time.perf_counter()
    while True:
        for _ in range(batch):
            step()
        calls += batch
        sync()
        el = time.perf_counter() - t0
        if el >= min_seconds:
            return calls, el


def _best_of(rates: list[float]) -> dict:
    # shared machines are noisy: report the best window (least disturbed) and the median
    return {"best": max(rates), "median": float(np.median(rates)), "windows": rates}


def _warm_and_time(sim, n: int, opts: argparse.Namespace, t0: float) -> tuple[float, list[float]]:
    """Warm-up steps (the first captures the graph and compiles on a cold cache), then `opts.repeat` timed windows
    of Simulator.step(): (build + warm-up seconds since t0, env-steps/s per window)."""
    import warp as wp

    for _ in range(opts.warmup):
        sim.step()
    wp.synchronize()
    build = time.perf_counter() - t0
    rates = []
    for _ in range(opts.repeat):
        calls, el = _timed(sim.step, wp.synchronize, opts.seconds / opts.repeat, batch=10)
        rates.append(calls * n / el)
    return build, rates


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



def _env_step_workers(n: int, opts: argparse.Namespace) -> dict:
    """env_step for each K of --num_workers (0: the env in this process; K >= 1: WorkerVecEnv, K processes), then
    MuJoCo C's rollout with max(K, 1) threads right after it. Reported per run, in order, plus for each K > 1 its
    speed-up over K = 1 from the neighbouring K = 1 run (the one just before, else just after), so every ratio
    compares runs minutes apart on the same machine."""
    import torch

    from warp_biped.env import BipedEnv
    from warp_biped.vec_workers import WorkerVecEnv

    terrains = {}
    for terrain in opts.env_terrains:
        runs = []
        for k in opts.num_workers:
            t0 = time.perf_counter()
            cfg = _env_cfg(n, terrain, opts)
            env = BipedEnv(cfg) if k == 0 else WorkerVecEnv(cfg, k)
            try:
                actions = torch.zeros(n, env.num_actions)
                step = lambda env=env, actions=actions: env.step(actions)  # noqa: E731
                for _ in range(opts.warmup):
                    step()
                build = time.perf_counter() - t0
                pids = [p.pid for p in env._procs] if k > 0 else []
                rates, cpu0, steps = [], _cpu_seconds(pids), 0
                for _ in range(opts.repeat):
                    calls, el = _timed(step, lambda: None, opts.seconds / opts.repeat, batch=10)
                    rates.append(calls * n / el)
                    steps += calls
                cpu1 = _cpu_seconds(pids)
            finally:
                if k > 0:
                    env.close()
            del env
            r = _best_of(rates)
            # CPU time a step (all threads; load from other processes shows in wall time, hardly here): the
            # main process's share is serial with the workers' (it waits while they step, they wait while it runs)
            cpu_ms = {"main": 1e3 * (cpu1["main"] - cpu0["main"]) / steps,
                      "workers": [1e3 * (b - a) / steps for a, b in zip(cpu0["workers"], cpu1["workers"])]}
            mj = BENCHMARKS["mujoco_c"](n, argparse.Namespace(**{**vars(opts), "mj_threads": max(k, 1)}))
            run = {"num_workers": k, "env_steps_per_s": r["best"], "env_steps_per_s_windows": r,
                   "cpu_ms_per_step": cpu_ms, "build_and_warmup_s": build, "mujoco_c_threads": max(k, 1),
                   "mujoco_c_env_steps_per_s": mj["env_steps_per_s"],
                   "ratio_to_mujoco_c": r["best"] / mj["env_steps_per_s"], "load_avg": os.getloadavg()}
            runs.append(run)
            print(f"  env_step N={n} {terrain} workers={k}: {r['best']:,.0f} env/s, MuJoCo C {max(k, 1)} threads "
                  f"{mj['env_steps_per_s']:,.0f} env/s ({run['ratio_to_mujoco_c']:.2f}x), load "
                  f"{run['load_avg'][0]:.1f} (build {build:.0f} s); CPU ms a step: main {cpu_ms['main']:.2f}, workers "
                  + (" ".join(f"{w:.2f}" for w in cpu_ms["workers"]) or "-"), flush=True)
        for i, run in enumerate(runs):
            if run["num_workers"] <= 1:
                continue
            ones = [j for j, o in enumerate(runs) if o["num_workers"] == 1]
            before = [j for j in ones if j < i]
            j = before[-1] if before else next((j for j in ones if j > i), None)
            if j is not None:
                run["speedup_over_1_worker"] = run["env_steps_per_s"] / runs[j]["env_steps_per_s"]
                print(f"  env_step N={n} {terrain}: {run['num_workers']} workers / 1 worker (runs {j + 1} and "
                      f"{i + 1}) = {run['speedup_over_1_worker']:.2f}x", flush=True)
        terrains[terrain] = {"runs": runs}
    main = (terrains.get("plane") or next(iter(terrains.values())))["runs"][-1]
    return {"env_steps_per_s": main["env_steps_per_s"], "physics_steps_per_s": main["env_steps_per_s"] * DECIMATION,
            "base_height_end": float("nan"), "terrains": terrains, "device": "cpu"}


def _cpu_seconds(pids: list[int]) -> dict:
    """CPU seconds (user + system) used so far by this process and by each of `pids` (Linux /proc; NaN elsewhere)."""
    def of(pid: int) -> float:
        try:
            fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            return float("nan")

    return {"main": time.process_time(), "workers": [of(p) for p in pids]}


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


@register("env_step")
def bench_env_step(n: int, opts: argparse.Namespace) -> dict:
    """Full BipedEnv.step (actions -> targets, physics, observations incl. the 187-point height scan, rewards,
    terminations, resets) with zero actions, on the plane and on "rough" terrain (EnvCfg defaults: the 10 x 12
    curriculum grid of 8 m tiles, trimesh), env-steps/s; plus MuJoCo C's rollout (the mujoco_c benchmark: bare
    physics on a plane, --mj_threads threads, always on the CPU) at the same N and the ratios to it.
    With --num_workers: the same N envs stepped by K worker processes (`warp_biped.vec_workers`, CPU) for each K
    listed, in the order listed (1 2 1 2 alternates them on a shared machine), each against MuJoCo C with K
    threads; see _env_step_workers."""
    if opts.num_workers:
        return _env_step_workers(n, opts)
    import torch
    import warp as wp

    from warp_biped.env import BipedEnv

    terrains = {}
    for terrain in opts.env_terrains:
        t0 = time.perf_counter()
        env = BipedEnv(_env_cfg(n, terrain, opts))
        actions = torch.zeros(n, env.num_actions, device=env.device)
        step = lambda env=env, actions=actions: env.step(actions)  # noqa: E731
        for _ in range(opts.warmup):
            step()
        wp.synchronize()
        build = time.perf_counter() - t0
        rates = []
        for _ in range(opts.repeat):
            calls, el = _timed(step, wp.synchronize, opts.seconds / opts.repeat, batch=10)
            rates.append(calls * n / el)
        r = _best_of(rates)
        terrains[terrain] = {"env_steps_per_s": r["best"], "physics_steps_per_s": r["best"] * DECIMATION,
                             "env_steps_per_s_windows": r, "build_and_warmup_s": build,
                             "base_height_end": float(env.base_height.mean())}
        # printed at once: a call cut short (a fresh GPU compiling, MuJoCo C at large N) still shows it
        print(f"  env_step N={n} {terrain}: {r['best']:,.0f} env/s (build + warmup {build:.0f} s)", flush=True)
        del env
    mj = BENCHMARKS["mujoco_c"](n, opts)
    line = [f"N={n}"]
    for terrain, r in terrains.items():
        r["ratio_to_mujoco_c"] = r["env_steps_per_s"] / mj["env_steps_per_s"]
        line.append(f"{terrain} {r['env_steps_per_s']:,.0f} env/s ({r['ratio_to_mujoco_c']:.2f}x MuJoCo C)")
    line.append(f"MuJoCo C {mj['env_steps_per_s']:,.0f} env/s")
    print("  env_step " + " | ".join(line), flush=True)
    main = terrains.get("plane") or next(iter(terrains.values()))
    return {**{k: main[k] for k in ("physics_steps_per_s", "env_steps_per_s", "base_height_end")},
            "terrains": terrains, "mujoco_c": mj, "device": opts.device}


def _kernel_origin(kernel) -> tuple[str, str]:
    """(package, name) of a launched Warp kernel: warp_biped, newton, mujoco_warp, ..."""
    return kernel.func.__module__.split(".")[0], kernel.key


def count_launches(step: Callable[[], None]) -> dict:
    """Runs step() once with wp.launch / wp.launch_tiled counted: launches over an empty range are left out (Warp
    skips them), tiled ones count as one. Returns {"total", "by_package": {pkg: n}, "kernels": {name: n}}."""
    import warp as wp

    kernels: dict[str, int] = {}
    packages: dict[str, int] = {}
    launch, launch_tiled = wp.launch, wp.launch_tiled

    def counting(real):
        def counted(*args, **kw):  # both take (kernel, dim, ...)
            kernel = kw.get("kernel", args[0] if args else None)
            dim = kw.get("dim", args[1] if len(args) > 1 else None)
            if dim is None or int(np.prod(dim if isinstance(dim, tuple | list) else [dim])) > 0:
                pkg, name = _kernel_origin(kernel)
                packages[pkg] = packages.get(pkg, 0) + 1
                kernels[name] = kernels.get(name, 0) + 1
            return real(*args, **kw)

        return counted

    wp.launch, wp.launch_tiled = counting(launch), counting(launch_tiled)
    try:
        step()
        wp.synchronize()
    finally:
        wp.launch, wp.launch_tiled = launch, launch_tiled
    return {"total": sum(packages.values()), "by_package": packages,
            "kernels": dict(sorted(kernels.items(), key=lambda kv: -kv[1]))}


@register("launches")
def bench_launches(n: int, opts: argparse.Namespace) -> dict:
    """Kernel launches in one eager BipedEnv.step (zero actions, after the warm-up steps), by package, for each of
    --env_terrains. A CUDA graph replays the same launches: at 16,384 worlds each costs a few microseconds whatever
    it computes, so the count is the CPU-visible part of the GPU step. Solver iterations vary with the state (on
    the CPU mujoco_warp's solver loop runs on the host and every iteration counts). No timing: rates are NaN."""
    import torch

    from warp_biped.env import BipedEnv

    terrains = {}
    for terrain in opts.env_terrains:
        cfg = _env_cfg(n, terrain, opts)
        cfg.use_graph = False
        env = BipedEnv(cfg)
        actions = torch.zeros(n, env.num_actions, device=env.device)
        for _ in range(max(opts.warmup, 1)):
            env.step(actions)
        r = count_launches(lambda env=env, actions=actions: env.step(actions))
        terrains[terrain] = r
        print(f"  launches N={n} {terrain}: {r['total']} per env step {r['by_package']}", flush=True)
        del env
    main = terrains.get("plane") or next(iter(terrains.values()))
    return {"env_steps_per_s": float("nan"), "physics_steps_per_s": float("nan"), "base_height_end": float("nan"),
            "launches_per_env_step": main["total"], "terrains": terrains, "device": opts.device}


def _own_kernel_names() -> set[str]:
    """Names of the Warp kernels warp_biped defines itself (env kernels, terrain sampling)."""
    import importlib

    import warp as wp

    names = set()
    for mod in ("actuation", "observations", "rewards", "terminations", "randomization", "resets", "heights",
                "amp_frames", "contacts"):
        m = importlib.import_module(f"warp_biped.kernels.{mod}")
        names |= {v.key for v in vars(m).values() if isinstance(v, wp.Kernel)}
    return names


def is_own_kernel(timed_name: str, own: set[str]) -> bool:
    """Whether an activity-timer record names one of our kernels. CUDA records read "forward kernel <key>_<hash>"
    (the key being the kernel's name, or module-qualified for closures), so the prefix and hash are stripped."""
    name = timed_name.removeprefix("forward kernel ").removeprefix("backward kernel ")
    return any(name == o or name.startswith(o + "_") for o in own)


def _env_cfg(n: int, terrain: str, opts: argparse.Namespace):
    """The env_step / env_profile config: defaults, plus any --set env.FIELD=VALUE overrides (train --set's rules)."""
    from warp_biped.config import EnvCfg
    from warp_biped.learning.config import TrainCfg
    from warp_biped.learning.overrides import apply_overrides

    cfg = EnvCfg(num_envs=n, device=opts.device, terrain=terrain)
    apply_overrides(cfg, TrainCfg(), opts.overrides)
    return cfg


@register("env_profile")
def bench_env_profile(n: int, opts: argparse.Namespace) -> dict:
    """Where an env step's GPU time goes (CUDA; not in the default set): wall time per step with the captured
    graphs and eagerly, then the eager step under Warp's activity timer, kernel time summed per kernel and split
    into the env's own kernels (warp_biped.kernels) and everything else (Newton / mujoco_warp physics), plus copies
    and memsets. The gap between wall time and the kernel sum is launch and host overhead."""
    import torch
    import warp as wp

    from warp_biped.env import BipedEnv

    own = _own_kernel_names()
    terrains = {}
    for terrain in opts.env_terrains:
        env = BipedEnv(_env_cfg(n, terrain, opts))
        actions = torch.zeros(n, env.num_actions, device=env.device)
        step = lambda env=env, actions=actions: env.step(actions)  # noqa: E731
        for _ in range(opts.warmup):
            step()
        calls, el = _timed(step, wp.synchronize, opts.seconds, batch=10)
        graph_ms = 1e3 * el / calls
        # the same step split in graph mode: the Simulator's own substep graph alone (physics, contact sensor,
        # limb overlap), and the two MuJoCo model hand-overs env.step makes (shape every step, body every
        # `inertia_update_interval` steps); the rest is the env's graphs, torch ops and host time
        parts_ms = {}
        for name, fn, b in (("physics (Simulator.step)", env.sim.step, 10),
                            ("notify shape", lambda env=env: env.sim.notify_model_changed("shape"), 10),
                            ("notify body", lambda env=env: env.sim.notify_model_changed("body"), 2)):
            c, e = _timed(fn, wp.synchronize, min(opts.seconds, 1.0), batch=b)
            parts_ms[name] = 1e3 * e / c
        interval = env.cfg.randomization.inertia_update_interval
        parts_ms["rest"] = (graph_ms - parts_ms["physics (Simulator.step)"] - parts_ms["notify shape"]
                            - parts_ms["notify body"] / interval)
        print(f"  env_profile N={n} {terrain}: graph-mode split of {graph_ms:.3f} ms/step: "
              + ", ".join(f"{k} {v:.3f} ms" for k, v in parts_ms.items()) + f" (body every {interval} steps)",
              flush=True)
        # the next steps run kernel by kernel, so each one is timed: the env's graphs and the Simulator's own
        # substep graph both off (a launched graph's kernels are invisible to the activity timer)
        env.cfg.use_graph = False
        env.sim.cfg.use_graph = False
        for _ in range(opts.warmup):
            step()
        calls, el = _timed(step, wp.synchronize, opts.seconds, batch=10)
        eager_ms = 1e3 * el / calls
        k = 20
        wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_MEMCPY | wp.TIMING_MEMSET, synchronize=True)
        for _ in range(k):
            step()
        results = wp.timing_end(synchronize=True)
        per_name: dict[str, float] = {}
        groups = {"env kernels": 0.0, "physics kernels": 0.0, "copies/memsets": 0.0}
        for r in results:
            ms = r.elapsed / k
            per_name[r.name] = per_name.get(r.name, 0.0) + ms
            if r.filter != wp.TIMING_KERNEL:
                groups["copies/memsets"] += ms
            elif is_own_kernel(r.name, own):
                groups["env kernels"] += ms
            else:
                groups["physics kernels"] += ms
        top = sorted(per_name.items(), key=lambda kv: -kv[1])[:15]
        print(f"  env_profile N={n} {terrain}: graph {graph_ms:.3f} ms/step, eager {eager_ms:.3f} ms/step; "
              + ", ".join(f"{g} {v:.3f} ms" for g, v in groups.items())
              + ("" if results else " (no activity timing on this device)"), flush=True)
        for name, ms in top:
            print(f"      {ms:8.3f} ms  {name}")
        terrains[terrain] = {"graph_ms_per_step": graph_ms, "graph_parts_ms": parts_ms, "eager_ms_per_step": eager_ms,
                             "groups_ms": groups,
                             "top_kernels_ms": dict(top), "env_steps_per_s": n / graph_ms * 1e3,
                             "physics_steps_per_s": n / graph_ms * 1e3 * DECIMATION,
                             "base_height_end": float(env.base_height.mean())}
        del env
    main = terrains.get("plane") or next(iter(terrains.values()))
    return {**main, "terrains": terrains, "device": opts.device}


def _training_runner(n: int, opts: argparse.Namespace, terrain: str, sync_free: bool = True,
                     train_set: tuple[str, ...] = (), num_workers: int | None = None):
    """The env and rsl-rl runner that `python -m warp_biped.train` builds for n envs ("plane" = the flat teacher,
    else a rough teacher), with --set and `train_set` ("field=value" of TrainCfg) applied (and --num_workers
    when given); returns (env, runner, the temporary log folder to clean up)."""
    import contextlib
    import io
    import tempfile

    from warp_biped import train
    from warp_biped.learning.runner import build

    logs = tempfile.TemporaryDirectory()  # the run folder and events the runner writes: removed after
    argv = ["--device", opts.device, "--num_envs", str(n), "--max_iterations", "1",
            "--task", "flat" if terrain == "plane" else terrain, "--log_root", logs.name,
            "--set", f"train.sync_free_rollout={sync_free}"]
    for o in opts.overrides:
        argv += ["--set", o]
    for kv in train_set:
        argv += ["--set", f"train.{kv}"]
    argv += ["--num_workers", str(num_workers or 0)]  # not given: the env in this process, as these benches were
    with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints the networks
        env, runner, _, _ = build(train.parse_args(argv))
        runner.logger.init_logging_writer()  # without a writer, rsl-rl's logger skips its per-step work
    return env, runner, logs


def _rollout_parts(runner, env, state: dict, n: int) -> dict:
    """Where a sync-free rollout step's time goes: each part (policy and critic `act`, `env.step`, the book-keeping:
    style reward, storage, NaN flags, episode logging) timed alone, with the device synchronized around it, over
    one iteration's worth of steps; and what makes the host wait for the device over those steps (the iteration's
    one NaN read and episode copy are expected, anything per step is not)."""
    import warp as wp

    from warp_biped import rollout_checks

    steps = runner.alg.storage.num_transitions_per_env
    totals = dict.fromkeys(("act", "env", "book"), 0.0)
    cpu = dict.fromkeys(totals, 0.0)  # this process's CPU time (worker processes not included)
    clock = {"t": 0.0, "c": 0.0}

    def mark(part):
        wp.synchronize()  # the whole device: torch's stream too
        now, c = time.perf_counter(), time.process_time()
        totals[part] += now - clock["t"]
        cpu[part] += c - clock["c"]
        clock["t"], clock["c"] = now, c

    for _ in range(steps):
        wp.synchronize()
        clock["t"], clock["c"] = time.perf_counter(), time.process_time()
        state["obs"] = rollout_checks.rollout_step(runner, env, state["obs"], mark)
    with rollout_checks.count_host_syncs() as syncs:
        for _ in range(steps):
            state["obs"] = rollout_checks.rollout_step(runner, env, state["obs"])
    ms = {k: 1e3 * v / steps for k, v in totals.items()}
    ms["sum"] = sum(ms.values())
    ms["sum_env_steps_per_s"] = n / (ms["sum"] / 1e3)
    return {"serial_ms_per_step": ms, "cpu_ms_per_step": {k: 1e3 * v / steps for k, v in cpu.items()},
            "steps_counted": steps,
            "host_syncs_per_iteration": {k: v for k, v in syncs.items() if v}}


def _time_rollout(runner, env, n: int, opts: argparse.Namespace, sync) -> tuple[dict, list[float]]:
    """The runner's rollout step (`rollout_checks.rollout_step`) after --warmup steps, timed in --repeat windows:
    (the rollout state, env-steps/s of each window)."""
    from warp_biped import rollout_checks

    state = {"obs": env.get_observations()}

    def step():
        state["obs"] = rollout_checks.rollout_step(runner, env, state["obs"])

    for _ in range(opts.warmup):
        step()
    windows = []
    for _ in range(opts.repeat):
        calls, el = _timed(step, sync, opts.seconds / opts.repeat, batch=8)
        windows.append(calls * n / el)
    return state, windows


@register("rollout")
def bench_rollout(n: int, opts: argparse.Namespace) -> dict:
    """The training rollout (not in the default set): env-steps/s of rsl-rl's rollout loop body (teacher policy and
    critic inference, env step, AMP style reward, storage, logging; `rollout_checks.rollout_step`) with rsl-rl's
    per-step NaN check and episode logging (ten host syncs a step) and with `train.sync_free_rollout`, against
    `BipedEnv.step` alone on the same env, per --env_terrains entry ("plane" = the flat teacher)."""
    if opts.num_workers:
        return _rollout_workers(n, opts)
    import torch
    import warp as wp


    terrains, parts = {}, {}
    for terrain in opts.env_terrains:
        rates = {}
        for sync_free in (False, True):
            env, runner, logs = _training_runner(n, opts, terrain, sync_free)
            state, windows = _time_rollout(runner, env, n, opts, wp.synchronize)
            rates["rollout_sync_free" if sync_free else "rollout_rsl_rl_checks"] = _best_of(windows)
            if sync_free:  # the parts of a step, then the env alone: same env and state, zero actions (as env_step)
                parts[terrain] = _rollout_parts(runner, env, state, n)
                actions = torch.zeros(n, env.num_actions, device=env.device)
                windows = []
                for _ in range(opts.repeat):
                    calls, el = _timed(lambda env=env, a=actions: env.step(a), wp.synchronize,
                                       opts.seconds / opts.repeat, batch=8)
                    windows.append(calls * n / el)
                rates["env_step_alone"] = _best_of(windows)
            runner.logger.stop_logging_writer()
            del env, runner
            logs.cleanup()
        best = {k: v["best"] for k, v in rates.items()}
        terrains[terrain] = {**{f"{k}_env_steps_per_s": v for k, v in best.items()}, "windows": rates,
                             "sync_free_over_rsl_rl": best["rollout_sync_free"] / best["rollout_rsl_rl_checks"],
                             "sync_free_over_env_alone": best["rollout_sync_free"] / best["env_step_alone"],
                             **parts[terrain]}
        print(f"  rollout N={n} {terrain}: rsl-rl's checks {best['rollout_rsl_rl_checks']:,.0f}, sync-free "
              f"{best['rollout_sync_free']:,.0f}, env step alone {best['env_step_alone']:,.0f} env-steps/s", flush=True)
        ms, syncs = parts[terrain]["serial_ms_per_step"], parts[terrain]["host_syncs_per_iteration"]
        print(f"  rollout N={n} {terrain}, each part alone (synchronized), ms a step: "
              + ", ".join(f"{k} {v:.3f}" for k, v in ms.items() if k != "sum_env_steps_per_s")
              + f" ({ms['sum_env_steps_per_s']:,.0f} env-steps/s); host syncs in "
              f"{parts[terrain]['steps_counted']} steps: {syncs or 'none'}", flush=True)
    main = terrains.get("plane") or next(iter(terrains.values()))
    return {"env_steps_per_s": main["rollout_sync_free_env_steps_per_s"],
            "physics_steps_per_s": main["rollout_sync_free_env_steps_per_s"] * DECIMATION,
            "base_height_end": float("nan"), "terrains": terrains, "device": opts.device}


#: --update_impls: the update each one times, as TrainCfg fields
UPDATE_IMPLS = {
    "rsl_rl": ("fused_update=false",),  # rsl-rl's PPO.update, then AMPPPO's discriminator steps
    "fused": ("fused_update=true", "update_capture=none"),  # warp_biped.learning.ppo_amp, eager
    "cuda_graph": ("fused_update=true", "update_capture=cuda_graph"),
    "compile": ("fused_update=true", "update_capture=compile"),
}


def _rollout_workers(n: int, opts: argparse.Namespace) -> dict:
    """rollout with --num_workers: the sync-free training rollout (policy, env step, book-keeping) for each K in
    order (0 / 1: the env in this process; K > 1: K worker processes), with the trainer's torch threads
    (learning.runner.set_threads), and each part alone; the env step's share is what the workers speed up, the rest (the
    learner's share of a rollout) stays in this process."""
    import torch


    terrains = {}
    for terrain in opts.env_terrains:
        runs = []
        for k in opts.num_workers:
            env, runner, logs = _training_runner(n, opts, terrain, True, num_workers=k)
            try:
                state, windows = _time_rollout(runner, env, n, opts, lambda: None)
                parts = _rollout_parts(runner, env, state, n)
                run = {"num_workers": getattr(env, "num_workers", 0), "torch_threads": torch.get_num_threads(),
                       "rollout_env_steps_per_s": _best_of(windows), **parts, "load_avg": os.getloadavg()}
            finally:
                runner.logger.stop_logging_writer()
                if hasattr(env, "close"):
                    env.close()
                del env, runner
                logs.cleanup()
            runs.append(run)
            ms = run["serial_ms_per_step"]
            c = run["cpu_ms_per_step"]
            print(f"  rollout N={n} {terrain} workers={run['num_workers']} (torch threads {run['torch_threads']}): "
                  f"{run['rollout_env_steps_per_s']['best']:,.0f} env-steps/s; ms a step: act {ms['act']:.2f}, env "
                  f"{ms['env']:.2f}, book-keeping {ms['book']:.2f} (CPU ms here: {c['act']:.2f}, {c['env']:.2f}, "
                  f"{c['book']:.2f}); load {run['load_avg'][0]:.1f}", flush=True)
        terrains[terrain] = {"runs": runs}
    main = (terrains.get("plane") or next(iter(terrains.values())))["runs"][-1]
    rate = main["rollout_env_steps_per_s"]["best"]
    return {"env_steps_per_s": rate, "physics_steps_per_s": rate * DECIMATION, "base_height_end": float("nan"),
            "terrains": terrains, "device": opts.device}


@register("update")
def bench_update(n: int, opts: argparse.Namespace) -> dict:
    """The training update (not in the default set): seconds of one PPO + AMP update (epochs x mini-batches, then
    the discriminator's steps) on a full rollout of n envs, for each --update_impls entry (rsl-rl's update and the
    fused one, eager or captured: `TrainCfg.fused_update` / `update_capture`), per --env_terrains entry ("plane" =
    the flat teacher); on CUDA also the GPU's busy time inside it (torch profiler: its kernels' durations summed),
    so the rest is the host's launching and waiting; and the update's host syncs (`rollout_checks.count_host_syncs`).
    Reported as env-steps/s of learning alone: the rollout's env-steps over the update's seconds; the speed-up of
    each impl is rsl_rl's best time over its best time (same env, same run)."""
    import torch
    import warp as wp

    from warp_biped import rollout_checks

    def fill(runner, env, obs):  # the runner's rollout, storage left full for the update
        for _ in range(runner.alg.storage.num_transitions_per_env):
            obs = rollout_checks.rollout_step(runner, env, obs, clear_full_storage=False)
        with torch.inference_mode():
            runner.alg.compute_returns(obs)
        return obs

    terrains = {}
    for terrain in opts.env_terrains:
        impls = {}
        for impl in opts.update_impls:
            env, runner, logs = _training_runner(n, opts, terrain, train_set=UPDATE_IMPLS[impl])
            alg, obs = runner.alg, env.get_observations()
            steps = alg.storage.num_transitions_per_env * n
            # the first updates allocate optimizer state and gradients, and capture or compile the steps (a CUDA
            # graph is recorded after a few eager steps, the discriminator's in the second update)
            for _ in range(max(2, opts.warmup // 10)):
                obs = fill(runner, env, obs)
                alg.update()
            secs, cpu = [], []
            for _ in range(opts.repeat):
                obs = fill(runner, env, obs)
                wp.synchronize()
                t0, c0 = time.perf_counter(), time.process_time()
                alg.update()
                wp.synchronize()
                secs.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            obs = fill(runner, env, obs)
            with rollout_checks.count_host_syncs() as syncs:
                alg.update()
            gpu_busy = None
            if torch.cuda.is_available() and str(env.device).startswith("cuda"):
                from torch.profiler import ProfilerActivity, profile

                obs = fill(runner, env, obs)
                with profile(activities=[ProfilerActivity.CUDA]) as prof:
                    alg.update()
                    torch.cuda.synchronize()
                events = prof.key_averages()
                gpu_busy = sum(getattr(e, "self_device_time_total", getattr(e, "self_cuda_time_total", 0.0))
                               for e in events) / 1e6
            best = min(secs)
            # host_cpu_s: this process's CPU seconds in the update (on a GPU the host's launching; on a shared CPU a
            # measure other processes' load does not move)
            impls[impl] = {"update_s": {"best": best, "median": float(np.median(secs)), "windows": secs},
                           "host_cpu_s": {"best": min(cpu), "median": float(np.median(cpu)), "windows": cpu},
                           "env_steps_per_update": steps, "learning_env_steps_per_s": steps / best,
                           "gpu_busy_s": gpu_busy, "host_syncs": {k: v for k, v in syncs.items() if v}}
            busy = f", GPU busy {gpu_busy:.3f} s" if gpu_busy is not None else ""
            print(f"  update N={n} {terrain} {impl}: {best:.4f} s a PPO + AMP update (median {np.median(secs):.4f}), "
                  f"host CPU {min(cpu):.4f} s{busy}; host syncs {impls[impl]['host_syncs']}", flush=True)
            runner.logger.stop_logging_writer()
            del env, runner, alg
            logs.cleanup()
        speedup, cpu_ratio = {}, {}
        if "rsl_rl" in impls:
            base = impls["rsl_rl"]["update_s"]["best"]
            speedup = {k: base / v["update_s"]["best"] for k, v in impls.items() if k != "rsl_rl"}
            base_cpu = impls["rsl_rl"]["host_cpu_s"]["best"]
            cpu_ratio = {k: base_cpu / v["host_cpu_s"]["best"] for k, v in impls.items() if k != "rsl_rl"}
            if speedup:
                print(f"  update N={n} {terrain}: rsl_rl's time over each one's: "
                      + ", ".join(f"{k} {v:.2f}x" for k, v in speedup.items()) + "; host CPU time: "
                      + ", ".join(f"{k} {v:.2f}x" for k, v in cpu_ratio.items()), flush=True)
        main_impl = next((k for k in ("fused", "cuda_graph", "compile") if k in impls), next(iter(impls)))
        terrains[terrain] = {"updates": impls, "speedup_over_rsl_rl": speedup, "main": main_impl,
                             "host_cpu_over_rsl_rl": cpu_ratio}
    main = terrains.get("plane") or next(iter(terrains.values()))
    rate = main["updates"][main["main"]]["learning_env_steps_per_s"]
    return {"env_steps_per_s": rate, "physics_steps_per_s": rate * DECIMATION,
            "base_height_end": float("nan"), "terrains": terrains, "device": opts.device}


def run(opts: argparse.Namespace) -> dict:
    results: dict[str, dict[int, dict]] = {name: {} for name in opts.bench}
    for n in opts.num_worlds:
        for name in opts.bench:
            r = BENCHMARKS[name](n, opts)
            results[name][n] = r
            print(f"  {name:>10s}  N={n:<6d} {r['physics_steps_per_s']:>12,.0f} physics steps/s  "
                  f"{r['env_steps_per_s']:>12,.0f} env-steps/s  (z_end {r['base_height_end']:.3f} m)", flush=True)
    return results


def table(results: dict, baseline: str = "mujoco_c") -> str:
    names = list(results)
    ns = sorted({n for r in results.values() for n in r})
    head = ["N"] + [f"{b} phys/s" for b in names] + [f"{b} env/s" for b in names]
    others = [b for b in names if b != baseline]
    if baseline in results:
        head += [f"{b}/{baseline}" for b in others]
    rows = []
    for n in ns:
        row = [str(n)]
        row += [f"{results[b][n]['physics_steps_per_s']:,.0f}" if n in results[b] else "-" for b in names]
        row += [f"{results[b][n]['env_steps_per_s']:,.0f}" if n in results[b] else "-" for b in names]
        if baseline in results:
            for b in others:
                ok = n in results[b] and n in results[baseline]
                row.append(f"{results[b][n]['physics_steps_per_s'] / results[baseline][n]['physics_steps_per_s']:.2f}x"
                           if ok else "-")
        rows.append(row)
    w = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
    line = lambda r: "| " + " | ".join(c.rjust(w[i]) for i, c in enumerate(r)) + " |"  # noqa: E731
    return "\n".join([line(head), "|" + "|".join("-" * (x + 2) for x in w) + "|"] + [line(r) for r in rows])


def parse_args(argv=None) -> argparse.Namespace:
    from warp_biped.cli import set_flag

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu", help="Warp device for the Simulator: cpu, cuda, cuda:<i>")
    p.add_argument("--num_worlds", type=int, nargs="+", default=None, help="world counts (default 64 256 1024)")
    p.add_argument("--bench", nargs="+", default=None, choices=sorted(BENCHMARKS),
                   help="default: all but env_profile, rollout, update and launches")
    p.add_argument("--seconds", type=float, default=None, help="timed wall-clock per measurement (default 3)")
    p.add_argument("--warmup", type=int, default=3, help="untimed env steps before timing")
    p.add_argument("--repeat", type=int, default=3, help="timed windows per measurement (best is reported)")
    p.add_argument("--mj_threads", type=int, default=2, help="MuJoCo C rollout threads")
    p.add_argument("--pose", default="quadruped", choices=["quadruped", "biped"],
                   help="initial pose (quadruped: stands still under Kp 20; the biped falls, adding contacts)")
    p.add_argument("--no_graph", action="store_true", help="step the Simulator eagerly (no graph capture)")
    p.add_argument("--quick", action="store_true", help="N = 16 64 (~30 s warm)")
    p.add_argument("--terrain_modes", nargs="+",
                   default=["plane", "plane_mujoco", "mesh", "heightfield", "heightfield_newton"],
                   choices=["plane", "plane_mujoco", "mesh", "mesh_feet", "heightfield", "heightfield_newton"],
                   help="terrain_options: ground representations (plane_mujoco: MuJoCo's own plane contacts; "
                        "mesh_feet: only the feet collide, SimCfg.terrain_contacts='feet')")
    p.add_argument("--collide_intervals", nargs="+", type=int, default=[1],
                   help="terrain_options: SimCfg.collide_interval values for the mesh (mesh_collide<k> for k > 1)")
    p.add_argument("--terrain_rows", type=int, default=5, help="terrain_options: difficulty rows of 4 m tiles")
    p.add_argument("--terrain_cols", type=int, default=5, help="terrain_options: type columns")
    p.add_argument("--terrain_tile", type=float, default=4.0, help="terrain_options: tile size [m]")
    p.add_argument("--terrain_njmax", type=int, default=128, help="terrain_options: SimCfg.njmax on terrain")
    p.add_argument("--env_terrains", nargs="+", default=["plane", "rough"], help="env_step: EnvCfg.terrain values")
    p.add_argument("--update_impls", nargs="+", default=["rsl_rl", "fused"], choices=list(UPDATE_IMPLS),
                   help="update: the updates to time in one run (rsl_rl: rsl-rl's PPO.update + AMPPPO's "
                        "discriminator; fused: warp_biped.learning.ppo_amp; cuda_graph / compile: it captured)")
    set_flag(p, "env_step/env_profile: an EnvCfg override as train --set takes it, e.g. env.solver_iterations=10 "
                "(repeatable)")
    p.add_argument("--num_workers", type=int, nargs="+", default=None, metavar="K",
                   help="CPU, for each K in order (e.g. 1 2 1 2): env_step with K worker processes (0: the env in "
                        "this process); rollout: the trainer's rollout with train --num_workers K (0, 1: in process)")
    p.add_argument("--out", default=None, help="write results as JSON here")
    opts = p.parse_args(argv)
    if opts.num_worlds is None:
        opts.num_worlds = [16, 64] if opts.quick else [64, 256, 1024]
    if opts.seconds is None:
        opts.seconds = 3.0
    opts.bench = opts.bench or [b for b in BENCHMARKS if b not in ("env_profile", "rollout", "update", "launches")]
    from warp_biped.checks import check_number
    from warp_biped.config import check_terrains

    try:
        for n in opts.num_worlds:
            check_number(n, "--num_worlds entry", 1, integer=True)
        check_number(opts.seconds, "--seconds", 0, low_open=True)
        check_number(opts.terrain_tile, "--terrain_tile", 0, low_open=True)
        check_number(opts.warmup, "--warmup", 0, integer=True)
        for name in ("repeat", "mj_threads", "terrain_rows", "terrain_cols", "terrain_njmax"):
            check_number(getattr(opts, name), f"--{name}", 1, integer=True)
        for k in opts.collide_intervals:
            check_number(k, "--collide_intervals entry", 1, integer=True)
        check_terrains(opts.env_terrains, "--env_terrains")
        for o in opts.overrides:
            if not o.startswith("env.") or "=" not in o:
                raise ValueError(f"--set expects env.<field>=VALUE, got {o!r}")
        if opts.num_workers:
            from warp_biped.worker_plan import check_num_workers

            if opts.device != "cpu":
                raise ValueError(f"--num_workers is for --device cpu, got --device {opts.device}")
            for k in opts.num_workers:
                for n in opts.num_worlds:
                    check_num_workers(k, n, "cpu", flag="--num_workers entry")
    except ValueError as e:
        p.error(str(e))
    return opts


def main(argv=None) -> dict:
    opts = parse_args(argv)
    import torch
    import warp as wp

    wp.config.quiet = True  # Warp < 1.19
    wp.config.log_level = getattr(wp, "LOG_WARNING", 30)  # Warp 1.19: module-load logs off
    torch.set_num_threads(1)  # keep torch's pool off the cores Warp and MuJoCo use
    print(f"bench: {opts.bench} on {opts.device}, N = {opts.num_worlds}, {opts.seconds} s each, "
          f"MuJoCo C with {opts.mj_threads} threads, pose {opts.pose}", flush=True)
    results = run(opts)
    print()
    print(table(results))
    if opts.out:
        import mujoco

        payload = {
            "config": {k: v for k, v in vars(opts).items() if k != "out"},
            "host": {"platform": platform.platform(), "cpu_count": os.cpu_count(), "python": sys.version.split()[0],
                     "warp": wp.__version__, "mujoco": mujoco.__version__},
            "decimation": DECIMATION,
            "results": {b: {str(n): r for n, r in res.items()} for b, res in results.items()},
        }
        with open(opts.out, "w") as f:
            json.dump(payload, f, indent=2)
        print(f"wrote {opts.out}")
    return results


if __name__ == "__main__":
    main()
