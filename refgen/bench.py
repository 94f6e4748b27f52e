"""Solve-time benchmark: per gait (B = 1) and batched throughput (B problems, perturbed speeds, one launch), with
the problem size, the dynamics residual between the points (1 kHz) and the previous solver's numbers beside.

python -m warp_biped.refgen --bench [--device cpu] [--bench_sizes 1 16 128] [--bench_json out.json]
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from . import consistency
from .formulation import GAITS, build_problem
from .solver import solve_gaits

PREVIOUS = Path(__file__).with_name("bench_previous.json")

TOWR_NOTE = "TOWR (Winkler et al. 2018) reports < 100 ms per gait with Ipopt (C++, one gait at a time, CPU)"


def run_benchmark(device: str = "cpu", sizes=(1, 16, 128), json_path: str | None = None, seed: int = 0):
    gaits = ["walk", "run", "fast_run"]
    solve_gaits([build_problem("walk")], device=device)  # warm-up: kernel compile/load
    per_gait = {}
    for g in gaits:
        prob = build_problem(g)
        t0 = time.perf_counter()
        (x,), (info,) = solve_gaits([prob], device=device)
        per_gait[g] = {"seconds": time.perf_counter() - t0, "iterations": info.iterations,
                       "violation": info.violation, "dual": info.dual, "optimal": info.optimal, "cost": info.cost,
                       "n": prob.n, "free": int((~prob.fixed).sum()), "points": len(prob.point_times),
                       "force_g": consistency.report(prob, x)["force_g"]}
    rng = np.random.default_rng(seed)
    batched = {}
    for b in sizes:
        probs = [build_problem(gaits[i % 3], GAITS[gaits[i % 3]][4] * rng.uniform(0.9, 1.1)) for i in range(b)]
        t0 = time.perf_counter()
        _, infos = solve_gaits(probs, device=device, raise_on_failure=False)
        dt = time.perf_counter() - t0
        its = sum(i.iterations for i in infos)
        batched[b] = {"seconds": dt, "gaits_per_s": b / dt, "converged": sum(i.converged for i in infos),
                      "max_iterations": max(i.iterations for i in infos),
                      "ms_per_problem_iteration": 1000 * dt / max(its, 1)}
        print(f"  B={b}: {dt:.2f} s, {b / dt:.2f} gaits/s, {batched[b]['converged']}/{b} converged", flush=True)
        _write(json_path, device, per_gait, batched)  # after every size: a run cut short keeps what it measured
    result = _write(json_path, device, per_gait, batched)
    prev = json.loads(PREVIOUS.read_text())
    print(f"refgen benchmark on {device}; previous solver: {prev['note']}")
    print(f"{'gait':10s} {'solver':8s} {'n':>5s} {'points':>6s} {'seconds':>8s} {'iters':>6s} {'cost':>8s} "
          f"{'violation':>10s} {'dual':>9s} {'|F-ma|/mg':>10s}")
    for g, r in per_gait.items():
        print(f"{g:10s} {'new':8s} {r['n']:5d} {r['points']:6d} {r['seconds']:8.3f} {r['iterations']:6d} "
              f"{r['cost']:8.4f} {r['violation']:10.2e} {r['dual']:9.2e} {r['force_g']:10.1e}")
        if g in prev["per_gait"]:
            p = prev["per_gait"][g]
            print(f"{'':10s} {'previous':8s} {p['n']:5d} {'':6s} {p['seconds']:8.3f} {p['iterations']:6d} "
                  f"{p['cost']:8.4f} {p['violation']:10.2e} {'-':>9s} {p['force_g']:10.1e}")
    print(f"{'B':>5s} {'seconds':>8s} {'gaits/s':>8s} {'converged':>10s} {'iters':>6s} {'ms/prob-it':>10s}")
    for b, r in batched.items():
        conv = f"{r['converged']:>6d}/{b:<3d}"
        print(f"{b:5d} {r['seconds']:8.2f} {r['gaits_per_s']:8.2f} {conv} {r['max_iterations']:6d} "
              f"{r['ms_per_problem_iteration']:10.1f}")
    print(f"compare: {TOWR_NOTE}")
    return result


def _write(json_path: str | None, device: str, per_gait: dict, batched: dict) -> dict:
    result = {"device": device, "per_gait": per_gait, "batched": batched, "reference": TOWR_NOTE,
              "previous": json.loads(PREVIOUS.read_text())}
    if json_path:
        with open(json_path, "w") as f:
            json.dump(result, f, indent=2)
    return result
