"""Training benchmarks: the rollout (policy, env step, book-keeping) and the PPO + AMP update."""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from benches.registry import DECIMATION, _best_of, _timed, register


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


def _gpu_busy_seconds(fn) -> float:
    """Seconds the GPU spends in the kernels of one call of `fn` (torch profiler, kernel durations summed)."""
    import torch
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CUDA]) as prof:
        fn()
        torch.cuda.synchronize()
    return sum(getattr(e, "self_device_time_total", getattr(e, "self_cuda_time_total", 0.0))
               for e in prof.key_averages()) / 1e6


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
                obs = fill(runner, env, obs)
                gpu_busy = _gpu_busy_seconds(alg.update)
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
