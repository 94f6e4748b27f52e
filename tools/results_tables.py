"""Rewrite the generated tables of docs/results.md, docs/performance.md and README.md from the committed data.

Data (nothing else is read; the paper's numbers come from the eval outputs, which copy warp_biped.evaluation.metrics):
  docs/results/*.json           eval outputs (`python -m warp_biped.eval ... --out DIR`: DIR/results.json),
                                listed with date and commit in docs/results/sources.json
  docs/data/training/*.csv      training logs (tools/tb_to_csv.py), listed in docs/data/training/stages.json
  docs/data/performance.json    throughput measurements, one row each

Each generated block sits between `<!-- generated NAME: ... -->` and `<!-- end generated NAME -->`; the text around
the blocks is written by hand. After adding or replacing data, run

    python tools/results_tables.py            # rewrite the blocks
    python tools/results_tables.py --check    # exit 1 if a block differs from what the data gives
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path("docs/results")
TRAINING = Path("docs/data/training")
PERFORMANCE = Path("docs/data/performance.json")

TERRAINS = ("uniform", "wave", "stepping_stones", "slope", "stairs", "obstacles")
LABELS = {"uniform": "Uniform", "wave": "Wave", "stepping_stones": "Stepping stones", "slope": "Sloped",
          "stairs": "Stairs", "obstacles": "Obstacles", "flat": "flat mesh tile", "plane": "plane"}
CAUSES = ("contact", "base_low", "tilt")
DEVICES = {"cpu": "CPU"}


def _read_json(root: Path, rel: Path | str) -> dict:
    return json.loads((root / rel).read_text())


def _speed_key(cells: dict, speed: float) -> str:
    for k in cells:
        if abs(float(k) - speed) < 1e-9:
            return k
    raise KeyError(f"no cell at {speed} m/s")


def _pct(x: float) -> str:
    return f"{x:.1f}"


# ---------------------------------------------------------------------------- eval outputs
def load_results(root: Path = ROOT) -> list[dict]:
    """Every eval output of sources.json, with its source entry under "source"."""
    out = []
    for s in _read_json(root, RESULTS / "sources.json")["files"]:
        r = _read_json(root, RESULTS / s["file"])
        r["source"] = s
        out.append(r)
    return out


def _pick(results: list[dict], policy: str, what: str) -> dict | None:
    """The eval output of `policy` holding `what`: "table" (the six Table II terrains), "flat", or "push"."""
    for r in results:
        if r["source"]["policy"] != policy:
            continue
        if what == "push" and "push" in r:
            return r
        if what == "table" and all(t in r.get("table", {}) for t in TERRAINS):
            return r
        if what == "flat" and "plane" in r.get("table", {}):
            return r
    return None


def table_stats(r: dict) -> dict:
    """Means over the 24 cells and the number of cells above the paper's."""
    succ, acc, above_s, above_a = [], [], 0, 0
    for t in TERRAINS:
        for k, c in r["table"][t].items():
            paper = r["paper_table_ii"][t][_speed_key(r["paper_table_ii"][t], float(k))]
            succ.append(c["succ"])
            acc.append(c["acc"])
            above_s += c["succ"] > paper["succ"]
            above_a += c["acc"] > paper["acc"]
    return {"succ": statistics.fmean(succ), "acc": statistics.fmean(acc), "above_succ": above_s,
            "above_acc": above_a, "cells": len(succ)}


def _protocol(r: dict) -> str:
    e = r["eval_cfg"]
    return (f"{DEVICES.get(e['device'], e['device'])}, {r['robots_per_cell']} robots a cell, {e['seconds']:g} s, "
            f"difficulty {e['difficulty']:g}, seed {e['seed']}")


def _stamp(r: dict) -> str:
    s = r["source"]
    return f"{s['date']}, commit {s['commit']}, `docs/results/{s['file']}`"


def _push_cell(p: dict) -> str:
    return f"{_pct(p['recovery_rate'])} % ({p['num_recovered']}/{p['num_pushed']})"


def block_summary(results: list[dict]) -> str:
    lines = ["| policy | mean Succ | mean Acc | cells above the paper (Succ / Acc) | push, plane | push, uniform "
             "| eval | date, commit, data |",
             "|---|---|---|---|---|---|---|---|"]
    for policy in ("student", "teacher"):
        r = _pick(results, policy, "table")
        st = table_stats(r)
        p = _pick(results, policy, "push")
        push = [_push_cell(p["push"][g]) for g in ("plane", "uniform")] if p else ["not run", "not run"]
        lines.append(f"| shipped {policy} | {_pct(st['succ'])} % | {_pct(st['acc'])} % | {st['above_succ']} / "
                     f"{st['above_acc']} of {st['cells']} | {push[0]} | {push[1]} | {_protocol(r)} | {_stamp(r)} |")
    return "\n".join(lines)


def block_table2(results: list[dict], policy: str) -> str:
    r = _pick(results, policy, "table")
    speeds = sorted(float(k) for k in r["table"][TERRAINS[0]])
    lines = ["| Speed | Metric | " + " | ".join(LABELS[t] for t in TERRAINS) + " |",
             "|---|---|" + "---|" * len(TERRAINS)]
    for v in speeds:
        for metric, name in (("acc", "Acc (%)"), ("succ", "Succ (%)")):
            row = []
            for t in TERRAINS:
                ours = r["table"][t][_speed_key(r["table"][t], v)][metric]
                paper = r["paper_table_ii"][t][_speed_key(r["paper_table_ii"][t], v)][metric]
                text = f"{ours:.2f}"
                row.append(f"**{text}** ({paper:.2f})" if ours > paper else f"{text} ({paper:.2f})")
            lines.append(f"| {v:g} m/s | {name} | " + " | ".join(row) + " |")
    lines.append("")
    lines.append(f"Ours (the paper's); bold: above the paper. {_protocol(r)}; {_stamp(r)}.")
    return "\n".join(lines)


def block_falls(results: list[dict]) -> str:
    """Falls per terrain over the four speeds, by cause, and the rear calves' share of the contact falls."""
    lines = ["| policy | terrain | robots | falls | by contact | base too low | tilted | a rear calf touched |",
             "|---|---|---|---|---|---|---|---|"]
    for policy in ("student", "teacher"):
        r = _pick(results, policy, "table")
        for t in TERRAINS:
            cells = r["table"][t].values()
            n = sum(c["num_robots"] for c in cells)
            falls = n - sum(c["num_success"] for c in cells)
            by = {k: sum(c.get("falls_by", {}).get(k, 0) for c in cells) for k in CAUSES}
            calf = sum(c.get("falls_by_body", {}).get(b, 0) for c in cells for b in ("RR_calf", "RL_calf"))
            lines.append(f"| {policy} | {LABELS[t]} | {n} | {falls} | {by['contact']} | {by['base_low']} | "
                         f"{by['tilt']} | {calf} |")
    r = _pick(results, "student", "table")
    lines.append("")
    lines.append("A fall can have several causes and name several bodies (a fall on both rear calves counts twice). "
                 f"{_protocol(r)}; data as in the tables above.")
    return "\n".join(lines)


def block_flat(results: list[dict]) -> str:
    lines = ["| policy | ground | robots | Succ | Acc | eval | date, commit, data |", "|---|---|---|---|---|---|---|"]
    for policy in ("student", "teacher"):
        r = _pick(results, policy, "flat")
        for g in ("flat", "plane"):
            if g not in r["table"]:
                continue
            for c in r["table"][g].values():
                lines.append(f"| shipped {policy} | {LABELS[g]}, {c['speed']:g} m/s | {c['num_robots']} | "
                             f"{_pct(c['succ'])} % | {_pct(c['acc'])} % | {_protocol(r)} | {_stamp(r)} |")
    return "\n".join(lines)


def block_push(results: list[dict]) -> str:
    lines = ["| policy | ground | standing at the push | recovered | fell before the push | eval "
             "| date, commit, data |", "|---|---|---|---|---|---|---|"]
    for policy in ("student", "teacher"):
        r = _pick(results, policy, "push")
        for g, p in r["push"].items():
            lines.append(f"| shipped {policy} | {LABELS.get(g, g).lower()} | {p['num_pushed']} | "
                         f"{_pct(p['recovery_rate'])} % ({p['num_recovered']}) | {p['num_fell_before_push']} | "
                         f"{_protocol(r)} | {_stamp(r)} |")
    return "\n".join(lines)


def block_readme(results: list[dict], perf: dict) -> str:
    out = []
    for policy in ("student", "teacher"):
        r = _pick(results, policy, "table")
        st = table_stats(r)
        p = _pick(results, policy, "push")["push"]
        push = p["plane"]["recovery_rate"], p["uniform"]["recovery_rate"]
        out.append(f"- Shipped {policy}: mean Succ {_pct(st['succ'])} %, mean Acc {_pct(st['acc'])} % over Table II's "
                   f"24 cells ({st['above_succ']} Succ / {st['above_acc']} Acc above the paper); push recovery "
                   f"{_pct(push[0])} % (plane), {_pct(push[1])} % (uniform); {r['robots_per_cell']} robots a cell: "
                   "[docs/results.md](docs/results.md).")
    plane, rough = perf["gpu_env"][0], perf["gpu_env"][1]
    out.append(f"- `BipedEnv.step` on one {plane['device']} at {plane['n']:,} envs: {plane['value']} on the plane, "
               f"{rough['value']} on the rough grid: [docs/performance.md](docs/performance.md).")
    return "\n".join(out)


# ---------------------------------------------------------------------------- training logs
def stage_summary(root: Path, s: dict, steps_per_env: int) -> dict:
    """Iterations, median env-steps/s, training time (each iteration's env-steps over its env-steps/s), the last
    mean episode length, the curriculum level at the first and last iteration, median collection / learning time."""
    with open(root / TRAINING / s["csv"], newline="") as f:
        rows = list(csv.DictReader(f))

    def col(name: str) -> list[float]:
        return [float(r[name]) for r in rows if r.get(name) not in (None, "")]

    it, fps, level = col("iteration"), col("Perf/total_fps"), col("Episode/terrain_level")
    collection, learning = col("Perf/collection_time"), col("Perf/learning_time")
    return {"first": int(it[0]), "last": int(it[-1]), "fps": statistics.median(fps),
            "minutes": sum(s["envs"] * steps_per_env / v for v in fps) / 60.0,
            "episode": col("Train/mean_episode_length")[-1],
            "level": f"{level[0]:.2f} -> {level[-1]:.2f}" if level else "not logged",
            "collection": statistics.median(collection) if collection else None,
            "learning": statistics.median(learning) if learning else None}


def _stages(root: Path) -> tuple[list[dict], int]:
    d = _read_json(root, TRAINING / "stages.json")
    return d["stages"], d["steps_per_env"]


def block_training(root: Path, shipped: bool) -> str:
    stages, steps = _stages(root)
    lines = ["| stage | device | envs | iterations | training time | median env-steps/s | last mean episode "
             "(policy steps) | terrain level (0-9) | date, commit | log |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for s in stages:
        if s["shipped"] != shipped:
            continue
        m = stage_summary(root, s, steps)
        lines.append(f"| {s['stage']} | {s['device']} | {s['envs']:,} | {m['first']}-{m['last']} | "
                     f"{m['minutes']:.1f} min | {m['fps']:,.0f} | {m['episode']:.0f} | {m['level']} | "
                     f"{s['date']}, {s['commit']} | `{s['csv']}` |")
    return "\n".join(lines)


def block_training_throughput(root: Path) -> str:
    lines = ["| stage | device | date | commit | N (envs) | median env-steps/s with learning | collection / learning "
             "per iteration |", "|---|---|---|---|---|---|---|"]
    stages, steps = _stages(root)
    for s in stages:
        if s["device"] == "CPU":
            continue
        m = stage_summary(root, s, steps)
        lines.append(f"| {s['stage']} (iterations {m['first']}-{m['last']}) | {s['device']} | {s['date']} | "
                     f"{s['commit']} | {s['envs']:,} | {m['fps']:,.0f} | {m['collection']:.2f} / "
                     f"{m['learning']:.2f} s |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- throughput rows
def _si(x: float, unit: str) -> str:
    return f"{x / 1e6:.2f}M {unit}" if x >= 1e6 else f"{x:,.0f} {unit}"


def row_value(root: Path, row: dict) -> str:
    if "value_from" not in row:
        return row["value"]
    v = _read_json(root, row["value_from"]["file"])
    for k in row["value_from"]["key"].split("."):
        v = v[k]
    return _si(float(v), row["unit"])


def block_perf(root: Path, perf: dict, group: str) -> str:
    lines = ["| what | device | date | commit | N | number | data |", "|---|---|---|---|---|---|---|"]
    for row in perf[group]:
        src = row.get("source") or (row.get("value_from") or {}).get("file")
        lines.append(f"| {row['what']} | {row['device']} | {row['date']} | {row['commit']} | {row['n']:,} | "
                     f"{row_value(root, row)} | {f'`{src}`' if src else ''} |")
    return "\n".join(lines)


def block_sweep(root: Path) -> str:
    """Succ (Acc) per terrain over difficulty, from the `tools/difficulty_sweep.py` outputs docs/results/sweep_*.json
    (one per shipped policy, `sweep_<policy>.json`)."""
    files = sorted((root / RESULTS).glob("sweep_*.json"))
    if not files:
        return ("No difficulty sweep of the shipped policies is committed yet: `python tools/difficulty_sweep.py "
                "--checkpoint student --device cuda --out DIR`, then DIR/sweep.json as "
                "`docs/results/sweep_student.json`.")
    lines = []
    for f in files:
        sw = json.loads(f.read_text())
        ds = [f"{d:g}" for d in sw["difficulties"]]
        policy = f.stem.removeprefix("sweep_")
        lines += [f"| {policy}, {sw['speed']:g} m/s | " + " | ".join(f"difficulty {d}" for d in ds) + " |",
                  "|---|" + "---|" * len(ds)]
        for terrain in TERRAINS:
            row = sw["cells"].get(terrain)
            if row is None:
                continue
            lines.append(f"| {LABELS[terrain]} | " + " | ".join(
                f"{_pct(row[d]['succ'])} ({_pct(row[d]['acc'])})" if d in row else "-" for d in ds) + " |")
        e = sw["eval_cfg"]
        lines += ["", f"Succ % (Acc %). {DEVICES.get(e['device'], e['device'])}, {sw['robots_per_cell']} robots a "
                      f"cell, {e['seconds']:g} s, seed {e['seed']}; `docs/results/{f.name}`.", ""]
    return "\n".join(lines).rstrip()


# ---------------------------------------------------------------------------- files
def blocks(root: Path = ROOT) -> dict[str, dict[str, str]]:
    """{file: {block name: generated text}}."""
    results = load_results(root)
    perf = _read_json(root, PERFORMANCE)
    return {
        "docs/results.md": {
            "summary": block_summary(results),
            "table2_student": block_table2(results, "student"),
            "table2_teacher": block_table2(results, "teacher"),
            "flat": block_flat(results),
            "push": block_push(results),
            "sweep": block_sweep(root),
            "falls": block_falls(results),
            "training": block_training(root, shipped=True),
            "training_later": block_training(root, shipped=False),
        },
        "docs/performance.md": {
            "gpu_env": block_perf(root, perf, "gpu_env"),
            "gpu_physics": block_perf(root, perf, "gpu_physics"),
            "gpu_training": block_training_throughput(root),
            "gpu_other": block_perf(root, perf, "gpu_other"),
            "cpu": block_perf(root, perf, "cpu"),
            "cpu_workers": block_perf(root, perf, "cpu_workers"),
        },
        "README.md": {"results": block_readme(results, perf)},
    }


def _pattern(name: str) -> re.Pattern:
    n = re.escape(name)
    return re.compile(rf"(<!-- generated {n}: [^\n]*-->\n)(.*?)(<!-- end generated {n} -->)", re.DOTALL)


def render(text: str, generated: dict[str, str], where: str) -> str:
    """`text` with each named block replaced; a block missing from the file is an error naming it."""
    for name, body in generated.items():
        pat = _pattern(name)
        if not pat.search(text):
            raise ValueError(f"{where}: no generated block {name!r} (markers <!-- generated {name}: ... --> and "
                             f"<!-- end generated {name} -->)")
        text = pat.sub(lambda m, body=body: m.group(1) + body + "\n" + m.group(3), text, count=1)
    return text


def rendered(root: Path = ROOT) -> dict[str, tuple[str, str]]:
    """{file: (its current text, the text with every block regenerated)}."""
    out = {}
    for rel, generated in blocks(root).items():
        text = (root / rel).read_text()
        out[rel] = (text, render(text, generated, rel))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="change nothing; exit 1 if a generated block is out of date")
    p.add_argument("--root", type=Path, default=ROOT, help="repository root (default: this checkout)")
    a = p.parse_args(argv)
    stale = []
    for rel, (old, new) in rendered(a.root).items():
        if old != new:
            stale.append(rel)
            if not a.check:
                (a.root / rel).write_text(new)
    if a.check and stale:
        print(f"out of date (run python tools/results_tables.py): {', '.join(stale)}", file=sys.stderr)
        return 1
    print(("rewrote " + ", ".join(stale)) if stale else "all generated tables are up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
