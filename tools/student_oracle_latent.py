"""Which part of the latent the student lacks: Table II cells of the student with part of its estimated latent
replaced by the teacher's own (the teacher sees the height scan and the privileged state; the student acts).

    python tools/student_oracle_latent.py --replace terrain --terrains stairs,obstacles --speeds 0.5,1.0

--replace none reproduces the student; terrain swaps in the teacher's 16 terrain dimensions, privileged its 8
privileged ones. If Succ rises to the teacher's with the terrain part, the student's history cannot tell it the
terrain the teacher's low-level network relies on (tools/student_latent_r2.py measures the same as R^2).
"""

from __future__ import annotations

import argparse
import json

PARTS = ("none", "terrain", "privileged", "both")


class OraclePolicy:
    """The student's low-level network on [its normalized proprioception, a latent mixing its own estimate and
    the teacher's]: `replace` is one of PARTS."""

    stage = "student"

    def __init__(self, student, teacher, replace: str):
        if replace not in PARTS:
            raise ValueError(f"replace must be one of {PARTS}, got {replace!r}")
        self.student, self.teacher, self.replace = student, teacher, replace
        self.env_cfg = student.env_cfg

    def __call__(self, obs):
        s = self.student.model
        z = s.latent(obs).clone()
        if self.replace != "none":
            zt = self.teacher.model.latent(obs)
            nt = self.teacher.model.terrain_latent_dim  # the latent is [z_terrain, z_privileged]
            sl = {"terrain": slice(0, nt), "privileged": slice(nt, None), "both": slice(None)}[self.replace]
            z[:, sl] = zt[:, sl]
        return s.act_on_latent(obs, z)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--teacher", default="teacher", help="teacher checkpoint (default: the shipped one)")
    p.add_argument("--student", default="student", help="student checkpoint (default: the shipped one)")
    p.add_argument("--replace", default="terrain", choices=PARTS)
    p.add_argument("--terrains", default="stairs,obstacles")
    p.add_argument("--speeds", default="0.5,1.0")
    p.add_argument("--num_envs", type=int, default=32, help="robots per cell")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default=None, help="JSON file for the cells")
    a = p.parse_args()

    import torch
    import warp as wp

    from warp_biped import eval as ev
    from warp_biped.policies import load_policy
    from warp_biped.train import set_threads

    wp.config.log_level = wp.LOG_WARNING
    set_threads()
    teacher, student = load_policy(a.teacher, a.device), load_policy(a.student, a.device)
    policy = OraclePolicy(student, teacher, a.replace)
    cfg = ev.EvalCfg(device=a.device, num_envs=a.num_envs, speeds=tuple(float(s) for s in a.speeds.split(",")))
    res = {}
    for terrain in a.terrains.split(","):
        with torch.inference_mode():
            cells = ev.evaluate_terrain(policy, terrain, cfg, student.env_cfg)
        res[terrain] = {str(v): {"succ": c["succ"], "acc": c["acc"]} for v, c in cells.items()}
        line = ", ".join(f"{v} m/s Succ {c['succ']:.1f} Acc {c['acc']:.1f}" for v, c in res[terrain].items())
        print(f"[oracle {a.replace}] {terrain}: {line}", flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"replace": a.replace, "teacher": a.teacher, "student": a.student, "cells": res}, f, indent=1)


if __name__ == "__main__":
    main()
