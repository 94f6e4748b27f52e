"""python -m warp_biped.refgen [--out DIR] [--gaits walk run fast_run] [--device cpu] [--bench]"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import warp as wp

from warp_biped.checks import check_number
from warp_biped.paths import MOTIONS_DIR
from warp_biped.sim import resolve_device

from .solver import MAX_ITER


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m warp_biped.refgen", description=__doc__)
    ap.add_argument("--out", default=str(MOTIONS_DIR), help="output folder for the npz clips")
    ap.add_argument("--gaits", nargs="+", default=["walk", "run", "fast_run", "stand"])
    ap.add_argument("--speeds", nargs="+", type=float, default=None, help="one forward speed per gait (m/s)")
    ap.add_argument("--mu", type=float, default=0.8, help="friction coefficient of the pyramid")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--max_iter", "--max-iter", type=int, default=MAX_ITER)
    ap.add_argument("--bench", action="store_true", help="run the benchmark instead (see refgen/bench.py)")
    ap.add_argument("--bench_sizes", "--bench-sizes", nargs="+", type=int, default=[1, 16, 128])
    ap.add_argument("--bench_json", "--bench-json", default=None)
    args = ap.parse_args(argv)
    try:
        check_number(args.max_iter, "--max_iter", 1, integer=True)
        for n in args.bench_sizes:
            check_number(n, "--bench_sizes entry", 1, integer=True)
    except ValueError as e:
        ap.error(str(e))
    wp.config.quiet = True
    wp.init()
    try:
        resolve_device(args.device)
    except ValueError as e:
        ap.error(f"--device {args.device}: not available here ({e})")
    if args.bench:
        from .bench import run_benchmark

        run_benchmark(device=args.device, sizes=args.bench_sizes, json_path=args.bench_json)
        return
    from .clips import clip_from_solution, save_clip
    from .formulation import build_problem
    from .solver import solve_gaits

    speeds = args.speeds or [None] * len(args.gaits)
    if len(speeds) != len(args.gaits):
        ap.error("--speeds needs one value per gait")
    try:  # every problem before any solve: a bad second gait must not leave the first one's clip rewritten
        problems = [build_problem(gait, speed, mu=args.mu) for gait, speed in zip(args.gaits, speeds)]
    except ValueError as e:
        ap.error(str(e))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for gait, prob in zip(args.gaits, problems):
        t0 = time.perf_counter()
        (x,), (info,) = solve_gaits([prob], device=args.device, max_iter=args.max_iter)
        path = out / f"{gait}.npz"
        save_clip(path, clip_from_solution(prob, x))
        kkt = "KKT test passed" if info.optimal else "KKT test not passed within the budget"
        print(f"{gait:9s} speed {prob.speed:.2f} m/s: {info.iterations:4d} iterations, violation {info.violation:.2e}, "
              f"dual {info.dual:.2e} ({kkt}), cost {info.cost:.4e}, {time.perf_counter() - t0:.2f} s -> {path}",
              flush=True)


if __name__ == "__main__":
    main()
