"""Evaluation: the paper's Table II (Succ/Acc per terrain x speed), the push test and the Fig. 3/4 traces.

    python -m warp_biped.eval --checkpoint logs/a1_biped/<run>/model_<it>.pt [--device cuda:0] [--num_envs 256]
        [--seconds 20] [--out eval_out] [--terrains uniform,wave] [--speeds 0.5,1.0] [--parts table,push,plots]
        [--set env.height_walls=true ...]

The protocol (what every robot walks, on which env, with which changes to the training config) is in
`warp_biped.evaluation.protocol`, the metrics in `warp_biped.evaluation.metrics`; this module is the command line.
Terrain names are `EnvCfg.terrain`'s: "plane" is MuJoCo's ground plane, "flat" a flat tile of the terrain mesh.
"""

from __future__ import annotations

import argparse
import copy

import torch

from warp_biped.checks import check_device
from warp_biped.cli import bool_flag, set_flag
from warp_biped.config import EnvCfg
from warp_biped.evaluation.protocol import EvalCfg
from warp_biped.evaluation.report import PARTS, run


def _floats(s: str) -> tuple[float, ...]:
    out = []
    for x in (x.strip() for x in s.split(",")):
        if not x:
            continue
        try:
            out.append(float(x))
        except ValueError:  # argparse then names the flag: "argument --speeds: expected ..."
            where = "" if x == s.strip() else f" in {s!r}"
            raise argparse.ArgumentTypeError(f"expected comma-separated numbers (e.g. 0.5,1.0), got {x!r}{where}") \
                from None
    return tuple(out)


def _names(s: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in s.split(",") if x.strip())


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m warp_biped.eval", description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a checkpoint, or teacher / student: the shipped policies")
    ap.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu",
                    help="cpu, cuda or cuda:<i> (default: cuda:0 where torch sees a CUDA device, else cpu)")
    cuda, cpu = EvalCfg(device="cuda").robots_per_cell(), EvalCfg(device="cpu").robots_per_cell()
    ap.add_argument("--num_envs", type=int, default=None,
                    help=f"robots per cell (default: {cuda} on CUDA, {cpu} on the CPU)")
    ap.add_argument("--seconds", type=float, default=EvalCfg.seconds, help=f"horizon (default {EvalCfg.seconds:g})")
    ap.add_argument("--out", default="eval_out", help="folder for results.json, table.md, plots (default eval_out)")
    ap.add_argument("--terrains", type=_names, default=EvalCfg.terrains,
                    help=f"Table II terrains, comma-separated (default {','.join(EvalCfg.terrains)})")
    ap.add_argument("--speeds", type=_floats, default=EvalCfg.speeds,
                    help=f"commanded speeds [m/s] (default {','.join(f'{s:g}' for s in EvalCfg.speeds)})")
    ap.add_argument("--difficulty", type=float, default=EvalCfg.difficulty)
    ap.add_argument("--seed", type=int, default=EvalCfg.seed)
    ap.add_argument("--parts", type=_names, default=PARTS, help=f"any of {','.join(PARTS)} (default: all)")
    bool_flag(ap, "noise", EvalCfg.noise, "observation noise")
    bool_flag(ap, "randomization", EvalCfg.randomization, "property randomization with the training ranges")
    ap.add_argument("--env_cfg", default=None, help="EnvCfg YAML to start from (default: the checkpoint's)")
    set_flag(ap, "change a field of the env config the eval starts from, as train --set does (env.FIELD=VALUE, "
                 "repeatable; e.g. env.height_walls=true); the protocol's own settings still apply on top")
    bool_flag(ap, "push_in_privileged", EvalCfg.push_in_privileged,
              "the teacher's privileged observation reports the test push; off shows zeros there, as training "
              "without force pushes did")
    ap.add_argument("--collide_interval", type=int, default=EvalCfg.collide_interval,
                    help="substeps between contact passes (default 1, whatever the training used; 0 keeps the "
                         "checkpoint's)")
    ap.add_argument("--terrain_contacts", choices=["all", "feet"], default=EvalCfg.terrain_contacts,
                    help="robot shapes colliding with the ground (default all; feet: the others' contacts found "
                         "from the height grid, EnvCfg.terrain_contacts)")
    return ap


def _eval_cfg(ap: argparse.ArgumentParser, a: argparse.Namespace) -> EvalCfg:
    """The EvalCfg of the flags, checked before the policy loads: a typo costs nothing."""
    bad = set(a.parts) - set(PARTS)
    if bad:
        ap.error(f"--parts: unknown {sorted(bad)} (known: {', '.join(PARTS)})")
    if a.collide_interval is not None and a.collide_interval < 0:
        ap.error(f"--collide_interval must be >= 0, got {a.collide_interval}")
    for o in a.overrides:
        if not o.startswith("env.") or "=" not in o:
            ap.error(f"--set expects env.<field>=VALUE, got {o!r}")
    cfg = EvalCfg(device=a.device, num_envs=a.num_envs, seconds=a.seconds, terrains=a.terrains, speeds=a.speeds,
                  difficulty=a.difficulty, seed=a.seed, noise=a.noise, randomization=a.randomization,
                  collide_interval=a.collide_interval or None, push_in_privileged=a.push_in_privileged,
                  terrain_contacts=a.terrain_contacts)
    try:
        check_device(a.device)
        cfg.validate(prefix="--")
    except ValueError as e:
        ap.error(str(e))
    return cfg


def _base_env_cfg(ap: argparse.ArgumentParser, a: argparse.Namespace, policy) -> EnvCfg | None:
    """The env config the protocol starts from: --env_cfg's, or the checkpoint's, with --set applied."""
    try:
        base = EnvCfg.from_yaml(a.env_cfg) if a.env_cfg else None
    except (OSError, ValueError) as e:
        ap.error(f"--env_cfg: {e}")
    if not a.overrides:
        return base
    from warp_biped.learning.overrides import apply_overrides

    base = copy.deepcopy(base or getattr(policy, "env_cfg", None) or EnvCfg())  # not the policy's own
    try:
        apply_overrides(base, None, a.overrides)
        base.validate()
    except ValueError as e:
        ap.error(str(e))
    return base


def main(argv=None) -> dict:
    ap = _parser()
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # not a line per loaded kernel module
    cfg = _eval_cfg(ap, a)
    from warp_biped.policies import load_policy

    try:
        policy = load_policy(a.checkpoint, a.device, what="--checkpoint")
    except (ValueError, FileNotFoundError) as e:  # one line naming the path and what was expected, no traceback
        ap.exit(2, f"{ap.prog}: error: {e}\n")
    base = _base_env_cfg(ap, a, policy)
    return run(policy, cfg, a.out, a.parts, base, checkpoint=str(a.checkpoint))


if __name__ == "__main__":
    main()
