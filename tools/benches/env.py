"""Env benchmarks: the full BipedEnv.step (in process and in CPU workers), its kernel launches, its GPU profile."""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import numpy as np
from benches.registry import BENCHMARKS, DECIMATION, _best_of, _timed, register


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
