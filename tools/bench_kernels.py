"""Throughput benchmarks: the Simulator (Newton + mujoco_warp) against MuJoCo C, for a list of world counts.

    python tools/bench_kernels.py --device cpu --num_worlds 16 64 256 --out bench.json
    python tools/bench_kernels.py --quick                   # about a minute on a 2-core CPU
    python tools/bench_kernels.py --device cuda --num_worlds 1024 4096 16384 --bench sim

One function per benchmark, registered by name in BENCHMARKS (tools/benches/: physics, env, training); each takes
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
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tools/benches, also when loaded from a file path

from benches import physics  # noqa: E402,F401,I001  (each module registers its benchmarks, in this order)
from benches import env  # noqa: E402,F401,I001
from benches import training  # noqa: E402,F401,I001
from benches.env import _own_kernel_names, count_launches, is_own_kernel  # noqa: E402,F401
from benches.registry import BENCHMARKS, DECIMATION  # noqa: E402,F401
from benches.training import UPDATE_IMPLS  # noqa: E402,F401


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
