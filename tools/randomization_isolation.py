"""Which domain-randomization term a policy is sensitive to, per ground: Succ/Acc with only one term randomized
(the others at their neutral values), e.g. on the MuJoCo plane against the flat terrain mesh.

python tools/randomization_isolation.py --checkpoint student --terms restitution friction --terrains plane flat
"""

from __future__ import annotations

import argparse
import dataclasses

NEUTRAL = dict(link_mass=(1.0, 1.0), payload=(0.0, 0.0), friction=(1.0, 1.0), restitution=(0.0, 0.0),
               kp_factor=(1.0, 1.0), kd_factor=(1.0, 1.0))
TERMS = {"link_mass": ("link_mass",), "payload": ("payload",), "friction": ("friction",),
         "restitution": ("restitution",), "gains": ("kp_factor", "kd_factor"), "all": tuple(NEUTRAL), "none": ()}


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default="student")
    p.add_argument("--terms", nargs="+", default=list(TERMS), choices=list(TERMS))
    p.add_argument("--terrains", nargs="+", default=["plane", "flat"])
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--num_envs", type=int, default=32)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--device", default="cpu")
    a = p.parse_args(argv)

    import torch
    import warp as wp

    from warp_biped.eval import EvalCfg, evaluate_terrain
    from warp_biped.policies import load_policy
    from warp_biped.train import set_threads

    set_threads()
    wp.config.quiet = True
    pol = load_policy(a.checkpoint, a.device)
    cfg = EvalCfg(device=a.device, num_envs=a.num_envs, seconds=a.seconds, speeds=(a.speed,))
    rows = []
    for term in a.terms:
        kept = TERMS[term]
        r = dataclasses.replace(pol.env_cfg.randomization,
                                **{k: v for k, v in NEUTRAL.items() if k not in kept})
        base = dataclasses.replace(pol.env_cfg, randomization=r)
        for terrain in a.terrains:
            with torch.inference_mode():
                c = evaluate_terrain(pol, terrain, cfg, base)[a.speed]
            rows.append(dict(term=term, terrain=terrain, succ=c["succ"], acc=c["acc"], falls_by=c["falls_by"]))
            print(f"randomized: {term:12s} {terrain:8s} succ {c['succ']:5.1f} %  acc {c['acc']:5.1f} %  "
                  f"falls {c['falls_by']}", flush=True)
    return rows


if __name__ == "__main__":
    main()
