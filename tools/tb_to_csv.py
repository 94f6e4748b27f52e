"""Tensorboard scalars of a run folder -> one CSV (iteration, then one column per tag), for the training logs kept
in the repository (docs/data/training/) and for plotting without tensorboard.

python tools/tb_to_csv.py RUN_DIR OUT.csv [--tags Train/mean_reward Train/mean_episode_length ...]
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path


def scalars(run_dir: str | Path) -> dict[str, dict[int, float]]:
    """{tag: {step: value}} from every event file under run_dir (later files win on repeated steps)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(Path(run_dir).rglob("events.out.tfevents.*"))
    if not files:
        raise FileNotFoundError(f"{run_dir}: no tensorboard event files")
    out: dict[str, dict[int, float]] = {}
    for f in files:
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})  # 0: keep every point
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out.setdefault(tag, {}).update({e.step: e.value for e in acc.Scalars(tag)})
    return out


def write_csv(data: dict[str, dict[int, float]], path: str | Path, tags: list[str] | None = None) -> int:
    if not tags:  # rsl-rl's ".../time" series are stepped by wall-clock seconds, not iterations: rows of their own
        tags = sorted(t for t in data if not t.endswith("/time"))
    else:
        tags = [t for t in tags if t in data]
    if not tags:
        raise ValueError(f"none of the requested tags is in the run (it has: {', '.join(sorted(data))})")
    steps = sorted(set().union(*(data[t].keys() for t in tags)))
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", *tags])
        for s in steps:
            w.writerow([s, *(f"{data[t][s]:.6g}" if s in data[t] else "" for t in tags)])
    return len(steps)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("out")
    ap.add_argument("--tags", nargs="+", default=None, help="default: every scalar tag stepped by iteration")
    a = ap.parse_args()
    n = write_csv(scalars(a.run_dir), a.out, a.tags)
    print(f"{a.out}: {n} iterations")
