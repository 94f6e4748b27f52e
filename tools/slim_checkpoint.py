"""Drops the resume state from a training checkpoint so it can travel (at 4,096 envs the observation history alone
is ~100 MB); the result is a resumable "campaign state" of a few MB.

python tools/slim_checkpoint.py SRC DST            # resumable: `train --resume --checkpoint DST`
python tools/slim_checkpoint.py --float32_optimizer SRC DST   # the same, Adam's moments kept in float32
python tools/slim_checkpoint.py --policy SRC DST   # only what eval/play/export need (the files in assets/a1/policies)
python tools/slim_checkpoint.py --weights SRC DST  # every network (critic, discriminator, adaptation module...) but no
                                                   # optimizer state: small enough to commit beside the policies;
                                                   # `train --init_from DST` continues all of them, optimizers fresh

What the resumable file keeps, for every stage: the networks with their observation normalizers (teacher and
finetune: actor, critic, AMP discriminator with its normalizer, latent-adaptation module; student: student and
frozen teacher), every optimizer's state (PPO's Adam, with the learning rate the adaptive schedule reached; the
discriminator's; the adaptation module's; the student's), the iteration, PPO's update count (so a critic warm-up
does not start over), and the env and training configs the run used. A resume from it (`train --resume
--checkpoint DST`, which opens a new run folder under logs/) continues the iteration count, optimizers and
normalizers with the env config of the checkpoint. Adam's running moments (exp_avg, exp_avg_sq) are stored in
bfloat16, which halves the optimizers' share of the file (the default student's state is 16.3 MB in float32, 11 MB
so; a campaign file is committed, at most 15 MB): each moment is off by at most 0.4 % of itself, the optimizer casts
them back to float32 on loading, and step counts and weights stay exact. `--float32_optimizer` keeps them whole.

What it drops (warp_biped.checkpoints.RESUME_ENTRIES), all of it per env or per process: the env state (robot
states, episodes under way, the randomized per-env properties, observation histories), the terrain curriculum's
per-env levels and origins (the env keeps no curriculum state beyond them: a resumed rough run starts every robot
on its start level again and the curriculum promotes them anew), the torch RNG, the AMP replay buffer (refilled by
the first iterations' rollouts), rsl-rl's episode statistics (the logged mean reward and length start from the
resumed run's own episodes), and the per-rank states of a distributed run (so a slim file resumes with any number
of processes). Files read on a CPU machine may come from a GPU one: tensors are loaded onto the CPU.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from warp_biped.checkpoints import RESUME_ENTRIES, STATE_LINK, atomic_save, read_checkpoint

DROPPED = RESUME_ENTRIES + STATE_LINK
POLICY_KEPT = ("warp_biped", "iter", "actor_state_dict", "student_state_dict")  # what warp_biped.policies reads


#: Adam's per-parameter running averages: what --float32_optimizer keeps in float32 (never the step counts)
MOMENTS = ("exp_avg", "exp_avg_sq", "max_exp_avg_sq")


def _compact_optimizer(sd: dict) -> dict:
    import torch

    def compact(state: dict) -> dict:
        return {k: v.to(torch.bfloat16) if k in MOMENTS and torch.is_tensor(v) and v.is_floating_point() else v
                for k, v in state.items()}

    return {**sd, "state": {i: compact(st) for i, st in sd["state"].items()}}


def slim(src: str | Path, dst: str | Path, policy_only: bool = False, weights_only: bool = False,
         float32_optimizer: bool = False) -> dict:
    ck = read_checkpoint(src, what="SRC")  # without its resume_state_<it>.pt
    if policy_only:
        out = {k: v for k, v in ck.items() if k in POLICY_KEPT}
        if ck["warp_biped"].get("stage") == "student":
            out.pop("actor_state_dict", None)  # a student acts with student_state_dict alone
    else:
        out = {k: v for k, v in ck.items() if k not in DROPPED}
        if weights_only:
            out = {k: v for k, v in out.items() if not k.endswith("optimizer_state_dict")}
            if "adaptation_state_dict" in out:
                roa = out["adaptation_state_dict"]
                out["adaptation_state_dict"] = {k: v for k, v in roa.items() if k != "optimizer"}
        elif not float32_optimizer:
            out = {k: _compact_optimizer(v) if k.endswith("optimizer_state_dict") else v for k, v in out.items()}
            roa = out.get("adaptation_state_dict")
            if roa is not None and "optimizer" in roa:
                out["adaptation_state_dict"] = {**roa, "optimizer": _compact_optimizer(roa["optimizer"])}
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    atomic_save(out, dst)  # never a half-written DST
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    kind = ap.add_mutually_exclusive_group()
    kind.add_argument("--policy", action="store_true", help="keep only the acting network and the configs")
    kind.add_argument("--weights", action="store_true", help="keep every network, drop the optimizer states")
    kind.add_argument("--float32_optimizer", action="store_true", help="keep Adam's moments in float32")
    ap.add_argument("src")
    ap.add_argument("dst")
    a = ap.parse_args()
    try:
        out = slim(a.src, a.dst, policy_only=a.policy, weights_only=a.weights, float32_optimizer=a.float32_optimizer)
    except (ValueError, FileNotFoundError) as e:
        ap.exit(2, f"{ap.prog}: error: {e}\n")
    print(f"{a.dst}: iteration {out['iter']}, {Path(a.dst).stat().st_size / 1e6:.1f} MB")
