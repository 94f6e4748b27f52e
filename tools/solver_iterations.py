"""How many constraint-solver iterations mujoco_warp takes per physics substep under a policy, per world and per
batch, against the cap `EnvCfg.solver_iterations`.

Why it matters: mujoco_warp runs its solver loop as a `capture_while` (a CUDA graph node on the GPU, a host loop on
the CPU) that repeats until every world has converged or the cap is reached, so a batch pays the slowest world's
count every substep, not the mean. This tool measures those counts (on either device).

The eval protocol's env (fixed commands, heading held, no curriculum) is stepped without graph capture so that
every substep's `solver_niter` can be read. Printed per terrain: the mean and 99th percentile per world-substep,
the share at the cap, and the batch's loop count (the slowest world of each substep: its mean and maximum).

Run: python tools/solver_iterations.py [--checkpoint teacher] [--terrains plane,stairs] [--num_envs 512]
     [--steps 100] [--speed 1.0] [--set solver_iterations=4 ...] [--out counts.json]
"""

from __future__ import annotations

import argparse
import json


def parse_args(argv=None) -> argparse.Namespace:
    from warp_biped.checks import check_number
    from warp_biped.config import ENV_TERRAINS, check_terrains

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default="teacher", help="a checkpoint, or teacher / student (the shipped ones)")
    p.add_argument("--terrains", default="plane,stairs", help=f"comma-separated, of {', '.join(ENV_TERRAINS)}")
    p.add_argument("--num_envs", type=int, default=512)
    p.add_argument("--steps", type=int, default=100, help="policy steps recorded per terrain")
    p.add_argument("--speed", type=float, default=1.0, help="commanded forward speed [m/s]")
    p.add_argument("--difficulty", type=float, default=0.5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="EnvCfg override, e.g. solver_iterations=4 (repeatable)")
    p.add_argument("--out", default=None, help="JSON file for the numbers")
    a = p.parse_args(argv)
    try:
        a.terrains = tuple(t.strip() for t in a.terrains.split(",") if t.strip())
        check_terrains(a.terrains, "--terrains")
        check_number(a.num_envs, "--num_envs", 1, integer=True)
        check_number(a.steps, "--steps", 1, integer=True)
        check_number(a.speed, "--speed", 0)
        check_number(a.difficulty, "--difficulty", 0, 1)
        for kv in a.set:
            if "=" not in kv:
                raise ValueError(f"--set {kv!r}: expected FIELD=VALUE")
    except ValueError as e:
        p.error(str(e))
    return a


def summarize(counts, cap: int) -> dict:
    """counts: (substeps, worlds) iterations per world and substep. The batch's loop count is the row maximum."""
    import numpy as np

    c = np.asarray(counts)
    per_substep_max = c.max(axis=1)
    return {
        "substeps": int(c.shape[0]),
        "worlds": int(c.shape[1]),
        "cap": int(cap),
        "mean": float(c.mean()),
        "p99": float(np.percentile(c, 99)),
        "at_cap_share": float((c >= cap).mean()),
        "batch_loop_mean": float(per_substep_max.mean()),
        "batch_loop_max": int(per_substep_max.max()),
        # the GPU loop's work against the worlds' own: how much of it is waiting for the slowest world
        "batch_over_mean": float(per_substep_max.mean() / max(c.mean(), 1e-9)),
        # world-substeps per count 0..cap: the tail sets what a larger batch's slowest world will need
        "histogram": np.bincount(c.ravel().clip(0, cap), minlength=cap + 1).tolist(),
    }


def record(policy, terrain: str, a: argparse.Namespace, base) -> dict:
    import dataclasses

    import torch
    import warp as wp

    from warp_biped.evaluation.protocol import EvalCfg, block_commands, hold_heading, make_eval_env, start

    cfg = EvalCfg(device=a.device, num_envs=a.num_envs, speeds=(a.speed,), difficulty=a.difficulty, seed=a.seed)
    horizon = a.steps * base.sim_dt * base.decimation
    env = make_eval_env(terrain, a.num_envs, horizon, a.speed, cfg, dataclasses.replace(base, use_graph=False))
    solver = env.sim.solver
    niter = solver.mjw_data.solver_niter
    rows = []
    inner = solver.step

    def step(*args, **kwargs):  # every substep's counts (eager: no graph, so the host may read between substeps)
        inner(*args, **kwargs)
        rows.append(niter.numpy().copy())  # numpy() is a view on the CPU: copy before keeping it

    solver.step = step
    cmd = block_commands(a.num_envs, (a.speed,), env.device)
    obs = start(env, cmd)
    rows.clear()  # only the policy's steps count (nothing in the start should step, but make sure)
    falls = 0
    with torch.inference_mode():
        for _ in range(a.steps):
            hold_heading(env, cmd, cfg)
            obs, _, _, _ = env.step(policy(obs))
            falls += int(env.terminated_buf.sum())
    wp.synchronize()
    out = summarize(rows, env.cfg.solver_iterations)
    out["falls"] = falls
    return out


def main(argv=None) -> dict:
    a = parse_args(argv)

    import copy

    import warp as wp

    from warp_biped.checks import check_device
    from warp_biped.learning.overrides import apply_overrides
    from warp_biped.learning.runner import set_threads
    from warp_biped.policies import load_policy

    try:
        check_device(a.device, "--device")
    except ValueError as e:
        raise SystemExit(str(e)) from None
    wp.config.log_level = wp.LOG_WARNING
    set_threads()
    policy = load_policy(a.checkpoint, a.device)
    base = copy.deepcopy(policy.env_cfg)
    try:
        apply_overrides(base, None, [f"env.{kv}" for kv in a.set])
        base.validate()
    except ValueError as e:
        raise SystemExit(str(e)) from None
    results = {}
    for terrain in a.terrains:
        r = record(policy, terrain, a, base)
        results[terrain] = r
        print(f"{terrain}: {r['worlds']} worlds x {r['substeps']} substeps, cap {r['cap']}: mean {r['mean']:.2f}, "
              f"p99 {r['p99']:.0f}, at the cap {100 * r['at_cap_share']:.2f} %; batch loop (slowest world) mean "
              f"{r['batch_loop_mean']:.2f}, max {r['batch_loop_max']} ({r['batch_over_mean']:.1f}x the mean); "
              f"falls {r['falls']}", flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"args": {k: v for k, v in vars(a).items()}, "results": results}, f, indent=1)
    return results


if __name__ == "__main__":
    main()
