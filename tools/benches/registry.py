"""The benchmark registry and the timing helpers every benchmark shares."""

from __future__ import annotations

import argparse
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
