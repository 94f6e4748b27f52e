"""Where a policy stops: Table II's six terrains at one speed over several terrain difficulties.

Runs `python -m warp_biped.eval` once per difficulty (same seed, robots and protocol as the table) and gathers the
cells into one JSON: {"checkpoint", "speed", "difficulties", "cells": {terrain: {difficulty: {succ, acc, ...}}}}.
`tools/results_tables.py` reads such files from `docs/results/` (listed in sources.json with `"sweep": true`).

python tools/difficulty_sweep.py --checkpoint student --device cuda --out sweep_student
python tools/difficulty_sweep.py --checkpoint teacher --device cpu --num_envs 16 --difficulties 0.25 0.5 --out s
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

DIFFICULTIES = (0.25, 0.5, 0.75, 1.0)
KEPT = ("num_robots", "num_success", "succ", "acc")  # per cell: what the table shows, and its counts


def _difficulty(text: str) -> float:
    try:
        d = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a difficulty must be a number in [0, 1], got {text!r}") from None
    if not 0.0 <= d <= 1.0:
        raise argparse.ArgumentTypeError(f"a difficulty must be in [0, 1], got {text!r}")
    return d


def gather(outputs: dict[float, dict], checkpoint: str, speed: float) -> dict:
    """One sweep record from eval's results.json per difficulty."""
    cells: dict[str, dict[str, dict]] = {}
    first = next(iter(outputs.values()))
    for d, r in sorted(outputs.items()):
        for terrain, row in r["table"].items():
            c = row[str(float(speed))]  # eval keys its cells by the speed as a float string
            cells.setdefault(terrain, {})[f"{d:g}"] = {k: c[k] for k in KEPT}
    return {"checkpoint": checkpoint, "speed": speed, "difficulties": sorted(outputs),
            "robots_per_cell": first["robots_per_cell"],
            "eval_cfg": {k: v for k, v in first["eval_cfg"].items() if k != "difficulty"}, "cells": cells}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, help="a checkpoint, or teacher / student: the shipped policies")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--num_envs", type=int, default=None, help="robots per cell (eval's default when left out)")
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--difficulties", type=_difficulty, nargs="+", default=list(DIFFICULTIES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=None, help="run length (eval's default, 20 s, when left out)")
    ap.add_argument("--out", required=True, help="folder: one eval output per difficulty and sweep.json")
    a = ap.parse_args(argv)
    out = Path(a.out)
    outputs = {}
    for d in a.difficulties:
        run = out / f"difficulty_{d:g}"
        cmd = [sys.executable, "-m", "warp_biped.eval", "--checkpoint", a.checkpoint, "--device", a.device,
               "--speeds", f"{a.speed:g}", "--difficulty", f"{d:g}", "--seed", str(a.seed), "--parts", "table",
               "--out", str(run)]
        if a.num_envs is not None:
            cmd += ["--num_envs", str(a.num_envs)]
        if a.seconds is not None:
            cmd += ["--seconds", f"{a.seconds:g}"]
        print(f"[sweep] difficulty {d:g}: {' '.join(cmd[1:])}", flush=True)
        if subprocess.run(cmd).returncode != 0:
            print(f"error: eval failed at difficulty {d:g} (its output is above)", file=sys.stderr)
            return 1
        outputs[d] = json.loads((run / "results.json").read_text())
    sweep = gather(outputs, a.checkpoint, a.speed)
    (out / "sweep.json").write_text(json.dumps(sweep, indent=1))
    for terrain, row in sweep["cells"].items():
        print(f"[sweep] {terrain}: " + ", ".join(f"d {d} Succ {c['succ']:.1f} %" for d, c in row.items()))
    print(f"[sweep] wrote {out / 'sweep.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
