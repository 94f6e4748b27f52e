"""Drops the env state, RNG state and AMP replay buffer from a training checkpoint (weights, optimizers,
normalizers and iteration kept), so it can travel: at 4,096 envs the observation history alone is ~100 MB.
Resuming from it continues the iteration count and optimizers with fresh episodes and an empty replay buffer.

python tools/slim_checkpoint.py SRC DST            # resumable
python tools/slim_checkpoint.py --policy SRC DST   # only what eval/play/export need (the files in assets/a1/policies)
python tools/slim_checkpoint.py --weights SRC DST  # every network (critic, discriminator, adaptation module...) but no
                                                   # optimizer state: small enough to commit beside the policies;
                                                   # `train --init_from DST` continues all of them, optimizers fresh
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

DROPPED = ("env_state", "torch_rng", "amp_replay_buffer", "rank_states", "resume_state")
POLICY_KEPT = ("warp_biped", "iter", "actor_state_dict", "student_state_dict")  # what warp_biped.policies reads


def slim(src: str | Path, dst: str | Path, policy_only: bool = False, weights_only: bool = False) -> dict:
    import torch

    from warp_biped.train import read_checkpoint

    ck = read_checkpoint(src)  # without its resume_state_<it>.pt
    if policy_only:
        out = {k: v for k, v in ck.items() if k in POLICY_KEPT}
        if ck["warp_biped"].get("stage") == "student":
            out.pop("actor_state_dict", None)  # a student's "actor" is its frozen teacher: not needed to act
    else:
        out = {k: v for k, v in ck.items() if k not in DROPPED}
        if weights_only:
            out = {k: v for k, v in out.items() if not k.endswith("optimizer_state_dict")}
            if "adaptation_state_dict" in out:
                roa = out["adaptation_state_dict"]
                out["adaptation_state_dict"] = {k: v for k, v in roa.items() if k != "optimizer"}
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=dst.parent, suffix=".tmp")  # atomic: never a half-written DST
    os.close(fd)
    torch.save(out, tmp)
    os.replace(tmp, dst)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    kind = ap.add_mutually_exclusive_group()
    kind.add_argument("--policy", action="store_true", help="keep only the acting network and the configs")
    kind.add_argument("--weights", action="store_true", help="keep every network, drop the optimizer states")
    ap.add_argument("src")
    ap.add_argument("dst")
    a = ap.parse_args()
    out = slim(a.src, a.dst, policy_only=a.policy, weights_only=a.weights)
    print(f"{a.dst}: iteration {out['iter']}, {Path(a.dst).stat().st_size / 1e6:.1f} MB")
