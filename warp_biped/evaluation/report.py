"""The evaluation driver: runs the requested parts (Table II, push test, plots), logs one summary line per result
and writes table.md, results.json and the plots."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from warp_biped.config import EnvCfg
from warp_biped.evaluation import metrics
from warp_biped.evaluation.protocol import EvalCfg
from warp_biped.evaluation.rollouts import evaluate_terrain, push_test, record_traces

PARTS = ("table", "push", "plots")


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def _log_terrain(terrain: str, cells: dict[float, dict], seconds: float, log) -> None:
    """The summary lines of one terrain's cells: Acc/Succ, falls by cause, body and ground, foot-force asymmetry."""
    log(f"[eval] {terrain}: " + ", ".join(
        f"{s:g} m/s acc {c['acc']:.1f} succ {c['succ']:.1f}" for s, c in cells.items()) + f" ({seconds:.0f} s)")
    falls = {k: sum(c["falls_by"][k] for c in cells.values()) for k in metrics.CAUSE_NAMES.values()}
    log(f"[eval] {terrain}: falls by cause " + ", ".join(f"{k} {v}" for k, v in falls.items()))
    log(f"[eval] {terrain}: rear-foot F_z asymmetry (RL-RR)/mean " + ", ".join(
        f"{s:g} m/s {metrics._signed(c['asymmetry_pct'])} %" for s, c in cells.items()))
    bodies = sum((Counter(c["falls_by_body"]) for c in cells.values()), Counter())
    if bodies:
        log(f"[eval] {terrain}: contact falls by body " + ", ".join(f"{k} {v}" for k, v in bodies.most_common()))
    ground = sum((Counter(c.get("falls_by_ground", {})) for c in cells.values()), Counter())
    if ground and terrain != "plane":
        log(f"[eval] {terrain}: falls where the ground " + ", ".join(
            f"{k} {ground[k]}" for k in ("ascending", "descending", "level")))


def _table(policy, cfg: EvalCfg, base, res: dict, out: Path | None, log) -> None:
    cells = {}
    for terrain in cfg.terrains:
        t0 = time.time()
        cells[terrain] = evaluate_terrain(policy, terrain, cfg, base)
        _log_terrain(terrain, cells[terrain], time.time() - t0, log)
    table = metrics.markdown_table(cells)
    log(table)
    res["table"] = {t: {str(s): c for s, c in row.items()} for t, row in cells.items()}
    res["table_md"] = table
    if out is not None:
        (out / "table.md").write_text(table + "\n")


def _push(policy, cfg: EvalCfg, base, res: dict, log) -> None:
    res["push"] = {}
    for terrain in cfg.push_terrains:
        p = push_test(policy, terrain, cfg, base)
        res["push"][terrain] = p
        rate = "no robot was standing at the push" if p["recovery_rate"] is None else f"{p['recovery_rate']:.1f} %"
        log(f"[push] {terrain}: recovered {p['num_recovered']}/{p['num_pushed']} standing ({rate}; "
            f"{p['recovered_of_all']:.1f} % of all {p['num_robots']}), "
            f"peak |dv_x| mean {metrics._fmt(p['peak_dev_mean'])} m/s max {metrics._fmt(p['peak_dev_max'])} m/s")
        if p["num_pushed"] > p["num_recovered"]:
            why = ", ".join(f"{k} {v}" for k, v in p["falls_by"].items())
            by_body = ", ".join(f"{k} {v}" for k, v in Counter(p["falls_by_body"]).most_common())
            log(f"[push] {terrain}: falls after the push by cause {why}" + (f"; by body {by_body}" if by_body else ""))


def _plots(policy, cfg: EvalCfg, base, res: dict, out: Path, log) -> None:
    from warp_biped.evaluation import plots

    traces = [record_traces(policy, t, cfg, base) for t in cfg.plot_terrains]
    res["plots"] = {
        "velocity": str(plots.plot_velocity_tracking(traces, out / "velocity_tracking.png")),
        "contact": str(plots.plot_contact_forces(traces, out / "contact_forces.png")),
    }
    res["asymmetry"] = {tr["terrain"]: plots.asymmetry(tr) for tr in traces}
    for t, a in res["asymmetry"].items():
        log(f"[fz] {t}: mean Fz RL {a['mean_fz_rl']:.1f} N, RR {a['mean_fz_rr']:.1f} N, "
            f"asymmetry (RL-RR)/mean {a['asymmetry_pct']:+.1f} %")


def run(policy, cfg: EvalCfg, out: str | Path | None = None, parts=PARTS, base: EnvCfg | None = None,
        checkpoint: str | None = None, log=print) -> dict:
    """Runs the requested parts; writes table.md, results.json (and plots) under `out` if given, and logs the files
    it wrote."""
    cfg.validate()
    torch.manual_seed(cfg.seed)
    if base is None:
        base = getattr(policy, "env_cfg", None)  # the checkpoint's training env config (gains, scales, ...)
    out = Path(out) if out is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    res = {
        "checkpoint": checkpoint,
        "stage": getattr(policy, "stage", None),
        "eval_cfg": _jsonable(dataclasses.asdict(cfg)),
        "robots_per_cell": cfg.robots_per_cell(),
        "env_cfg_base": _jsonable((base or EnvCfg()).to_dict()),
        "paper_table_ii": {t: {str(s): {"acc": a, "succ": p} for s, (a, p) in row.items()}
                           for t, row in metrics.PAPER_TABLE_II.items()},
    }
    if "table" in parts:
        _table(policy, cfg, base, res, out, log)
    if "push" in parts:
        _push(policy, cfg, base, res, log)
    if "plots" in parts and out is not None:
        _plots(policy, cfg, base, res, out, log)
    if out is not None:
        (out / "results.json").write_text(json.dumps(_jsonable(res), indent=2))
        names = ["results.json"] + (["table.md"] if "table" in res else [])
        names += [Path(p).name for p in res.get("plots", {}).values()]
        log(f"[eval] wrote {out}: {', '.join(names)}")
    return res
