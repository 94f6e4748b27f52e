"""Gait measures of policies on the plane next to the reference clips (warp_biped.gait): JSON, a markdown table per
speed (reference, then each checkpoint) and a plot.

python tools/gait_measures.py --checkpoint A.pt [--checkpoint B.pt ...] [--device cuda:0] [--num_envs 64]
    [--speeds 0.5,1.0,1.5] [--seconds 10] [--warmup 1] [--out gait_out] [--motions a.npz,b.npz]
    [--no_randomization] [--no_plot]

Each checkpoint (or "teacher" / "student", the shipped policies) walks `num_envs` robots per speed with eval's
protocol (warp_biped.eval: commands (v, 0, 0), heading hold, noise off, randomization on unless
--no_randomization). The reference at a speed is the clip whose `speed` is nearest (default: the shipped
gait clips walk, run, fast_run). Writes OUT/gait_measures.json, OUT/gait_measures.md and OUT/gait_measures.png.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the repository root on the path, as for the other tools
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _floats(s: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in s.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers (e.g. 0.5,1.0), got {s!r}") from None


def _labels(paths: list[str]) -> list[str]:
    """Short unique names: the file stem, with parent folders added while two collide."""
    parts = [Path(p).with_suffix("").parts or (p,) for p in paths]
    depth = 1
    while True:
        names = ["/".join(p[-depth:]) for p in parts]
        if len(set(names)) == len(names) or depth >= max(len(p) for p in parts):
            break
        depth += 1
    seen: dict[str, int] = {}
    out = []
    for n in names:  # the same path twice
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}#{seen[n]}")
    return out


def _jsonable(x):
    """NaN and infinities as null (strict JSON), numpy scalars as Python numbers."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def reference_measures(motion_files) -> dict[str, dict]:
    """{clip name: {"speed": clip speed, "measures": gait_measures}} of each clip file."""
    from warp_biped.refgen.clips import load_clip

    from warp_biped.gait import clip_trajectory, gait_measures

    out = {}
    for path in motion_files:
        clip = load_clip(path)
        out[Path(path).stem] = {"speed": float(clip.speed), "file": str(path), "gait": clip.gait,
                                "measures": gait_measures(clip_trajectory(clip))}
    return out


def nearest_clip(refs: dict[str, dict], speed: float) -> str | None:
    moving = {k: v for k, v in refs.items() if v["speed"] > 0} or refs
    return min(moving, key=lambda k: abs(moving[k]["speed"] - speed)) if moving else None


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def _rows() -> list[tuple[str, str]]:
    from warp_biped.gait import JOINT_LABELS, SCALAR_MEASURES

    return list(SCALAR_MEASURES) + [(f"joint_range_rad.{j}", f"range {j} [rad]") for j in JOINT_LABELS]


def _get(m: dict, key: str):
    if key.startswith("joint_range_rad."):
        return (m.get("joint_range_rad") or {}).get(key.split(".", 1)[1])
    return m.get(key)


def markdown(res: dict) -> str:
    """One table per speed: measure, the reference clip, each checkpoint, and which checkpoint is nearest the
    reference (with two or more checkpoints)."""
    labels = list(res["policies"])
    lines = ["# Gait measures: policies on the plane and the reference clips\n",
             f"Device {res['device']}, {res['num_envs']} robots per speed, {res['seconds']} s measured after "
             f"{res['warmup_s']} s, randomization {'on' if res['randomization'] else 'off'}, seed {res['seed']}. "
             f"Policy contact: {res['policy_contact']}; clip contact: {res['clip_contact']}. "
             "Robots that fell inside the window are left out (row 'robots measured'). "
             "'–': not available (reasons in the JSON's `missing`).\n"]
    for speed in res["speeds"]:
        key = str(speed)
        clip = res["reference_at_speed"].get(key)
        ref = res["references"][clip]["measures"] if clip else {}
        head = ["measure", f"reference `{clip}` ({res['references'][clip]['speed']:g} m/s)" if clip else "reference"]
        head += [f"`{n}`" for n in labels]
        closest = len(labels) >= 2 and bool(ref)
        if closest:
            head.append("nearest the reference")
        lines += [f"\n## v* = {speed:g} m/s\n", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        pol = [res["policies"][n][key] for n in labels]
        counts = ["robots measured", "–"] + [f"{p['robots']} (fell {p['fallen']})" for p in pol]
        lines.append("| " + " | ".join(counts + (["–"] if closest else [])) + " |")
        for k, label in _rows():
            r = _get(ref, k)
            vals = [_get(p, k) for p in pol]
            row = [label, _fmt(r)] + [_fmt(v) for v in vals]
            if closest:
                d = [abs(v - r) if v is not None and r is not None else None for v in vals]
                known = [(x, n) for x, n in zip(d, labels) if x is not None]
                # ties go to the first named checkpoint
                row.append(f"`{min(known, key=lambda xn: xn[0])[1]}`" if known and r is not None else "–")
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def plot(res: dict, path: Path) -> None:
    """One panel per scalar measure: the value against the commanded speed, reference clips as black squares."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from warp_biped.gait import SCALAR_MEASURES

    keys = [(k, lab) for k, lab in SCALAR_MEASURES if k != "forward_speed_mps"]
    cols = 4
    rows = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.8 * rows), squeeze=False)
    speeds = res["speeds"]
    for ax, (k, lab) in zip(axes.flat, keys):
        for name, cells in res["policies"].items():
            ys = [cells[str(s)].get(k) for s in speeds]
            ax.plot(speeds, [math.nan if y is None else y for y in ys], "o-", label=name)
        ref = [(v["speed"], v["measures"].get(k)) for v in res["references"].values() if v["speed"] > 0]
        ref = [(s, y) for s, y in ref if y is not None]
        if ref:
            ax.plot(*zip(*sorted(ref)), "ks--", label="reference")
        ax.set_title(lab, fontsize=9)
        ax.set_xlabel("v* [m/s]", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    import torch

    from warp_biped.cli import bool_flag

    ap = argparse.ArgumentParser(prog="python tools/gait_measures.py", description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", action="append", required=True,
                    help="a checkpoint, or teacher / student (the shipped policies); repeat to compare several")
    ap.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--num_envs", type=int, default=None, help="robots per speed (default 64 on CUDA, 8 on CPU)")
    ap.add_argument("--speeds", type=_floats, default=(0.5, 1.0, 1.5))
    ap.add_argument("--seconds", type=float, default=10.0, help="measured window")
    ap.add_argument("--warmup", type=float, default=1.0, help="seconds run before the window (start transient)")
    ap.add_argument("--seed", type=int, default=0)
    bool_flag(ap, "randomization", True, "property randomization with the training ranges, as eval")
    ap.add_argument("--motions", default=None, help="comma-separated clip files (default: assets/a1/motions/*.npz)")
    ap.add_argument("--out", default="gait_out")
    bool_flag(ap, "plot", True, "write gait_measures.png")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from warp_biped.checks import check_device, check_number
    from warp_biped.evaluation import protocol as ev
    from warp_biped.gait import CLIP_CONTACT_TOL, gait_measures, rollout
    from warp_biped.paths import MOTIONS_DIR, default_motion_files
    from warp_biped.policies import load_policy

    n = a.num_envs or (64 if a.device.startswith("cuda") else 8)
    cfg = ev.EvalCfg(device=a.device, num_envs=n, seconds=a.seconds, speeds=a.speeds, seed=a.seed,
                     randomization=a.randomization)
    try:
        check_device(a.device)
        cfg.validate(prefix="--")
        check_number(a.warmup, "--warmup", 0)
    except ValueError as e:
        ap.error(str(e))
    motions = [Path(p) for p in (a.motions.split(",") if a.motions else default_motion_files()) if p]
    missing = [str(p) for p in motions if not p.is_file()]
    if missing or not motions:
        ap.error(f"--motions: no such clip file {', '.join(missing)}" if missing else f"no clips in {MOTIONS_DIR}")
    policies = {}
    for label, path in zip(_labels(a.checkpoint), a.checkpoint):
        try:  # before any rollout: a typo in the second path costs nothing
            policies[label] = load_policy(path, a.device, what="--checkpoint")
        except (ValueError, FileNotFoundError) as e:
            ap.exit(2, f"{ap.prog}: error: {e}\n")
    try:
        refs = reference_measures(motions)
    except ValueError as e:
        ap.error(f"--motions: {e}")
    res = {"device": a.device, "num_envs": n, "speeds": list(a.speeds), "seconds": a.seconds, "warmup_s": a.warmup,
           "seed": a.seed, "randomization": a.randomization, "terrain": "plane",
           "clip_contact": f"foot within {CLIP_CONTACT_TOL * 1e3:.0f} mm of its lowest height",
           "checkpoints": dict(zip(policies, a.checkpoint)), "references": refs,
           "reference_at_speed": {str(s): nearest_clip(refs, s) for s in a.speeds}, "policies": {}}
    for label, policy in policies.items():
        torch.manual_seed(a.seed)
        trajs = rollout(policy, a.speeds, n, a.seconds, a.warmup, cfg, getattr(policy, "env_cfg", None))
        res["policy_contact"] = next(iter(trajs.values())).contact_source
        res["policies"][label] = {str(s): gait_measures(t) for s, t in trajs.items()}
        print(f"[gait] {label}: " + "; ".join(
            f"{s} m/s step {_fmt(m['step_frequency_hz'])} Hz, swing {_fmt(m['swing_height_m'])} m, "
            f"asym {_fmt(m['fz_asymmetry_pct'])} %" for s, m in res["policies"][label].items()), flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "gait_measures.json").write_text(json.dumps(_jsonable(res), indent=2, allow_nan=False))
    (out / "gait_measures.md").write_text(markdown(res))
    if a.plot:
        plot(res, out / "gait_measures.png")
    print(f"[gait] wrote {out}/gait_measures.json, .md" + (", .png" if a.plot else ""), flush=True)
    return res


if __name__ == "__main__":
    main()
