"""`--set KEY=VALUE` overrides of the env and train configs, and what a --resume may and may not change."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import yaml

from warp_biped.config import EnvCfg, _coerce
from warp_biped.config import _to_plain as _plain
from warp_biped.learning.config import TrainCfg


def apply_overrides(env_cfg: EnvCfg, tc, overrides: list[str]) -> None:
    """`--set env.a.b=VALUE` / `train.a.b=VALUE`: VALUE is read as YAML and checked against the field's type as the
    config files are (lists become tuples, ints become floats); unknown fields are errors."""
    for o in overrides:
        key, raw = o.split("=", 1)
        root, *path = key.split(".")
        obj = env_cfg if root == "env" else tc
        for i, name in enumerate(path):
            if not dataclasses.is_dataclass(obj) or name not in {f.name for f in dataclasses.fields(obj)}:
                where = ".".join([root, *path[:i]])
                fields = sorted(f.name for f in dataclasses.fields(obj)) if dataclasses.is_dataclass(obj) else []
                raise ValueError(f"--set {o!r}: {where} has no field {name!r} (fields: {', '.join(fields)})")
            if i < len(path) - 1:
                obj = getattr(obj, name)
        if not path:
            raise ValueError(f"--set {o!r}: name a field, e.g. {root}.seed=1")
        old = getattr(obj, path[-1])
        if dataclasses.is_dataclass(old):
            raise ValueError(f"--set {o!r}: {key} is a group of fields; set one of them")
        try:
            val = yaml.safe_load(raw)
        except yaml.YAMLError as e:
            raise ValueError(f"--set {o!r}: {raw!r} is not a YAML value ({e})") from e
        if isinstance(val, str):  # YAML 1.1 reads 3e-4 (no dot) as a string
            try:
                val = float(val)
            except ValueError:
                pass
        tp = typing.get_type_hints(type(obj))[path[-1]]
        setattr(obj, path[-1], _coerce(tp, val, f"--set {o!r}: {key}"))  # the YAML loader's type checks


#: --set fields a resumed run cannot change: the env count and terrain size the saved state (its robots' tile origins
#: point into the grid's layout), the stage and seed name it
RUN_DEFINING = ("env.num_envs", "env.terrain", "env.terrain_rows", "env.terrain_cols", "env.terrain_tile_size",
                "env.terrain_proportions", "env.device", "env.seed", "train.stage", "train.seed", "train.experiment",
                "train.num_steps_per_env")


def resume_overrides(env_cfg: EnvCfg, tc, overrides: list[str], resume_path: Path) -> list[str]:
    """--set on --resume: applied to the checkpoint's config; returns 'key: old -> new' lines for the log. Fields
    that size the saved state (RUN_DEFINING) and network sizes (checked when the weights load) cannot change."""
    bad = [o for o in overrides if o.split("=", 1)[0] in RUN_DEFINING]
    if bad:
        raise SystemExit(
            f"train --resume {resume_path}: --set {', '.join(bad)} would redefine the run "
            f"({', '.join(RUN_DEFINING)} are fixed); start a new run (--init_from for a teacher's weights)"
        )
    before = {"env": env_cfg.to_dict(), "train": _plain(tc)}
    apply_overrides(env_cfg, tc, overrides)
    after = {"env": env_cfg.to_dict(), "train": _plain(tc)}
    changes = []
    for o in overrides:
        root, *path = o.split("=", 1)[0].split(".")
        old, new = before[root], after[root]
        for name in path:
            old, new = old[name], new[name]
        changes.append(f"{'.'.join([root, *path])}: {old!r} -> {new!r}")
    return changes


def check_resume_flags(args, env_cfg: EnvCfg, tc: TrainCfg, resume_path: Path) -> None:
    """--resume continues a run with the config saved in its checkpoint; a flag that would define the run
    differently is an error rather than silently ignored (a resumed 16,384-env run once ran on a laptop CPU that
    asked for --num_envs 16). --device, --max_iterations (a total) and --save_interval may change."""
    clash = []
    if args.num_envs is not None and args.num_envs != env_cfg.num_envs:
        clash.append(f"--num_envs {args.num_envs} (the run has {env_cfg.num_envs})")
    if args.terrain is not None and ("plane" if args.terrain == "flat" else "rough") != env_cfg.terrain:
        clash.append(f"--terrain {args.terrain} (the run's terrain is {env_cfg.terrain!r})")
    if args.stage is not None and args.stage != tc.stage:
        clash.append(f"--stage {args.stage} (the run is a {tc.stage} run)")
    if args.seed != 0 and args.seed != tc.seed:
        clash.append(f"--seed {args.seed} (the run has {tc.seed})")
    for flag, value, run_value in (("--kp", args.kp, env_cfg.kp), ("--kd", args.kd, env_cfg.kd),
                                   ("--num_steps_per_env", args.num_steps_per_env, tc.num_steps_per_env)):
        if value is not None and value != run_value:
            clash.append(f"{flag} {value} (the run has {run_value})")
    if args.teacher is not None:  # (--init_from with --resume is refused in parse_args; --set: resume_overrides)
        clash.append(f"--teacher {args.teacher}")
    if getattr(args, "student", None) is not None:
        clash.append(f"--student {args.student}")
    if clash:
        raise SystemExit(f"train --resume {resume_path}: the run keeps its own config; these flags would change it: "
                         + "; ".join(clash) + ". Drop them, or start a new run (--init_from for a teacher's weights).")
