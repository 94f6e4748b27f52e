"""Table II cells of a reduced set (eval's protocol) with the rear-foot force asymmetry read two ways: from the last
physics substep of each policy step (the contact sensor's `total_force` after a step) and from the step's mean over
its substeps (`Simulator.contact_forces`, where the Simulator has it). The numbers of docs/contact_forces.md.

Each cell: Succ / Acc as `warp_biped.eval` computes them (the same env, commands, heading hold and recorder), and
per reading the rear-left / rear-right mean F_z over the robots' alive steps and 100 x (L - R) / ((L + R) / 2).
The loop is eval's `evaluate_terrain`, so it also runs on a source tree whose Simulator has only the last-substep
reading (then the mean columns are absent).

Run: python tools/contact_forces_eval.py [--policies teacher,student] [--terrains plane,flat,stairs,stairs_up]
     [--speeds 0.5,1.0,1.5] [--num_envs 16] [--seconds 10] [--out results.json]
     [--stepped_types stairs,obstacles,stepping_stones]   (which tile types get walls at every step: an A/B knob)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

RL_FOOT, RR_FOOT = 16, 12  # robot.RL_FOOT / RR_FOOT, restated: the tool also runs on older source trees


def _commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def _asym(left: float, right: float) -> float | None:
    mid = 0.5 * (left + right)
    return 100.0 * (left - right) / mid if mid else None


def _pct(v) -> str:
    return "-" if v is None else f"{v:+.1f} %"


def evaluate(policy, terrain: str, cfg, base=None) -> dict:
    import torch
    import warp as wp

    from warp_biped.evaluation import metrics
    from warp_biped.evaluation import protocol as ev

    n = cfg.robots_per_cell()
    speeds = tuple(float(s) for s in cfg.speeds)
    env = ev.make_eval_env(terrain, n * len(speeds), cfg.seconds, max(speeds), cfg, base)
    cmd = ev.block_commands(n, speeds, env.device)
    obs = ev.start(env, cmd)
    names, touching = ev.forbidden_contacts(env)
    rec = metrics.TrackingRecorder(env.num_envs, env.device, names)
    # (N, bodies, 3); the body count from the array itself, so older source trees run too
    readings = {"last_substep": wp.to_torch(env.sim.contact_sensor.total_force).view(env.num_envs, -1, 3)}
    if hasattr(env.sim, "contact_force_mean_wp"):
        readings["step_mean"] = env.sim.contact_forces
    sums = {k: torch.zeros(env.num_envs, 2, dtype=torch.float64) for k in readings}
    with torch.inference_mode():
        for _ in range(int(round(cfg.seconds / env.step_dt))):
            ev.hold_heading(env, cmd, cfg)
            rise = ev.ground_rise(obs, env)
            obs, _, _, _ = env.step(policy(obs))
            rec.update(env.base_lin_vel[:, 0], cmd[:, 0], env.terminated_buf, env.termination_cause, touching(), rise)
            alive = rec.alive.cpu()[:, None]
            for k, f in readings.items():
                fz = f[:, [RL_FOOT, RR_FOOT], 2].double().cpu()
                sums[k] += torch.where(alive, fz, torch.zeros_like(fz))
    out = {}
    for b, s in enumerate(speeds):
        ids = slice(b * n, (b + 1) * n)
        c = rec.summary(ids, s, env.step_dt)
        cell = {"succ": c["succ"], "acc": c["acc"], "falls_by": c["falls_by"]}
        steps = float(rec.alive_steps[ids].sum())
        for k in readings:
            left, right = (sums[k][ids].sum(0) / max(steps, 1.0)).tolist()
            cell[k] = {"mean_fz_rl": left, "mean_fz_rr": right, "asymmetry_pct": _asym(left, right)}
        out[str(s)] = cell
    return out


def main(argv=None) -> dict:
    import torch

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policies", default="teacher,student", help="checkpoints, or teacher / student (shipped)")
    p.add_argument("--terrains", default="plane,flat,stairs,stairs_up")
    p.add_argument("--speeds", default="0.5,1.0,1.5")
    p.add_argument("--num_envs", type=int, default=16, help="robots per cell")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--difficulty", type=float, default=0.5)
    p.add_argument("--device", default="cpu")
    p.add_argument("--commit", default=None, help="the source tree's commit, for the record (default: git's HEAD)")
    p.add_argument("--out", default=None, help="JSON file for the numbers")
    p.add_argument("--stepped_types", default=None,
                   help="replace terrains.grid.STEPPED_TYPES (comma-separated) for this run, e.g. without the "
                        "fixed-direction stairs to see them as one-cell ramps again")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from warp_biped.terrains import grid

    from warp_biped.evaluation import protocol as ev
    from warp_biped.policies import load_policy

    if a.stepped_types is not None:
        grid.STEPPED_TYPES = tuple(t for t in a.stepped_types.split(",") if t)

    cfg = ev.EvalCfg(device=a.device, num_envs=a.num_envs, seconds=a.seconds, difficulty=a.difficulty,
                     terrains=tuple(t for t in a.terrains.split(",") if t),
                     speeds=tuple(float(s) for s in a.speeds.split(",") if s))
    try:
        cfg.validate(prefix="--")
    except ValueError as e:
        p.error(str(e))
    res = {"device": a.device, "num_envs_per_cell": a.num_envs, "seconds": a.seconds, "difficulty": a.difficulty,
           "commit": a.commit or _commit(), "stepped_types": list(grid.STEPPED_TYPES), "policies": {}}
    for name in (x for x in a.policies.split(",") if x):
        policy = load_policy(name, a.device)
        torch.manual_seed(cfg.seed)
        res["policies"][name] = {}
        for terrain in cfg.terrains:
            t0 = time.time()
            cells = evaluate(policy, terrain, cfg, getattr(policy, "env_cfg", None))
            res["policies"][name][terrain] = cells
            print(f"[{name}] {terrain} ({time.time() - t0:.0f} s): " + "; ".join(
                f"{s} m/s succ {c['succ']:.1f} acc {c['acc']:.1f} asym " + " / ".join(
                    f"{k} {_pct(c[k]['asymmetry_pct'])}" for k in ("last_substep", "step_mean") if k in c)
                for s, c in cells.items()), flush=True)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main()
