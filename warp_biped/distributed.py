"""Data-parallel training over K processes: ``torchrun --nproc_per_node=K -m warp_biped.train --distributed ...``.

Each process (rank r of K) simulates its own ``num_envs / K`` environments with env seed ``seed + r`` and torch
seed ``seed + r``, on ``cuda:LOCAL_RANK`` (NCCL) or on the CPU (gloo, for tests). rsl-rl 5.5.1 does the rest of
PPO's data parallelism once ``cfg["multi_gpu"]`` is set: parameters broadcast from rank 0 at the start of
``learn``, gradients averaged after every backward pass, the adaptive-KL learning rate decided on rank 0 and
broadcast, and its ``EmpiricalNormalization.update`` all-reducing the batch count, mean and variance whenever
``torch.distributed`` is initialised (so every normalizer, the AMP discriminator's included, is updated with the
statistics of the union of all ranks' batches). ``AMPPPO`` broadcasts the discriminator and averages its
gradients the same way.

What this module adds to rsl-rl's multi-GPU path (which hard-codes NCCL and ``cuda:LOCAL_RANK``):

- :func:`launch_info` / :func:`rank_device` / :func:`init_process_group`: the process group for CUDA (NCCL, plus a
  gloo group for Python objects) or the CPU (gloo), initialised before the env is built.
- :func:`configure_runner`: replaces ``OnPolicyRunner._configure_multi_gpu`` in our runner subclass.
- Checkpoints (their format: ``warp_biped.checkpoints``): ``save`` is collective. Every rank hands its own state
  (:func:`rank_state`: env state, torch RNG, AMP replay buffer) to rank 0 (:func:`gather_to_main`, over gloo, on
  the host), which alone writes the pair: ``model_<it>.pt`` with ``warp_biped.distributed.world_size = K`` and its
  ``resume_state_<it>.pt`` with ``rank_states`` (a list of K such dicts). On resume every rank reads the same files
  and restores its own entry (:func:`restore_rank_state`); a checkpoint holding the env states of a different
  number of processes is refused (:func:`check_world_size`).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

_LAUNCH_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK")
#: process group for Python objects (gather/broadcast of checkpoint pieces): gloo beside NCCL, None = default
_OBJECT_GROUP = None


@dataclass(frozen=True)
class DistInfo:
    world_size: int = 1
    rank: int = 0
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


SINGLE = DistInfo()


def launch_info(distributed: bool) -> DistInfo:
    """Rank and world size from torchrun's environment variables; errors when the flag and the launch disagree."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if not distributed:
        if world > 1:
            raise ValueError(
                f"this process is one of WORLD_SIZE={world} launched together but --distributed is not set: "
                "pass --distributed, or start a single process"
            )
        return SINGLE
    missing = [k for k in _LAUNCH_VARS if k not in os.environ]
    if missing:
        raise ValueError(
            f"--distributed needs the launcher's environment ({', '.join(missing)} unset): start it with "
            "`torchrun --nproc_per_node=K -m warp_biped.train --distributed ...`"
        )
    info = DistInfo(world, int(os.environ["RANK"]), int(os.environ["LOCAL_RANK"]))
    if world < 1 or not 0 <= info.rank < world or not 0 <= info.local_rank < world:
        raise ValueError(f"bad launch environment: RANK={info.rank}, LOCAL_RANK={info.local_rank}, WORLD_SIZE={world}")
    return info


def rank_device(device: str, info: DistInfo) -> str:
    """This rank's device: ``cpu`` stays ``cpu``; with K > 1 processes ``cuda`` becomes ``cuda:LOCAL_RANK``."""
    if device == "cpu" or not info.enabled:
        return device
    want = f"cuda:{info.local_rank}"
    if device not in ("cuda", want):
        raise ValueError(f"--distributed puts local rank {info.local_rank} on {want}: pass --device cuda, not {device}")
    n = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if info.local_rank >= n:
        raise ValueError(f"local rank {info.local_rank} needs {want}, but this host has {n} CUDA device(s)")
    return want


def backend_for(device: str) -> str:
    return "nccl" if device.startswith("cuda") else "gloo"


def init_process_group(info: DistInfo, device: str) -> None:
    """Initialise torch.distributed for this rank (no-op for one process or when already initialised)."""
    global _OBJECT_GROUP
    if not info.enabled or dist.is_initialized():
        return
    backend = backend_for(device)
    if backend == "nccl":
        import warp as wp

        torch.cuda.set_device(device)
        wp.set_device(device)  # Warp launches without an explicit device go to this rank's GPU, not cuda:0
    dist.init_process_group(backend=backend, rank=info.rank, world_size=info.world_size)
    # checkpoint pieces (env states: ~20 kB per env) travel through host memory, not through the GPUs
    _OBJECT_GROUP = dist.new_group(backend="gloo") if backend == "nccl" else None


def shutdown() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def split_envs(total: int, info: DistInfo) -> int:
    """Environments per rank; ``--num_envs`` is the total over all ranks."""
    if total % info.world_size:
        raise ValueError(
            f"--num_envs {total} (the total over all processes) is not divisible by the {info.world_size} processes: "
            f"pass a multiple of {info.world_size}"
        )
    return total // info.world_size


def rank_env_cfg(env_cfg, info: DistInfo, device: str):
    """This rank's EnvCfg: its share of the envs, seed + rank, its device. The run's config itself when K = 1."""
    if not info.enabled:
        return env_cfg
    return dataclasses.replace(
        env_cfg, num_envs=split_envs(env_cfg.num_envs, info), seed=env_cfg.seed + info.rank, device=device
    )


def meta(info: DistInfo, env_cfg, device: str) -> dict:
    """``warp_biped.distributed`` entry of the checkpoint (and distributed.yaml)."""
    return {
        "world_size": info.world_size,
        "num_envs_per_rank": split_envs(env_cfg.num_envs, info),
        "rank_seeds": [env_cfg.seed + r for r in range(info.world_size)],
        "backend": backend_for(device),
    }


def check_world_size(ck: dict, path, info: DistInfo) -> None:
    """Refuse to resume a checkpoint written by a different number of processes, when it holds their env states
    (one without, slimmed or pruned, starts fresh episodes with any number)."""
    if "env_state" not in ck and "rank_states" not in ck:
        return
    written = int((ck["warp_biped"].get("distributed") or {}).get("world_size", 1))
    if written != info.world_size:
        how = (
            f"torchrun --nproc_per_node={written} -m warp_biped.train --distributed --resume ..."
            if written > 1
            else "a single process (no torchrun, no --distributed)"
        )
        raise ValueError(
            f"checkpoint {str(path)!r} was written by {written} process(es), this run has {info.world_size}: "
            f"every process restores its own environments, so resume with the same number: {how}"
        )


def broadcast_object(obj, info: DistInfo):
    """Rank 0's ``obj`` on every rank."""
    if not info.enabled:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0, group=_OBJECT_GROUP)
    return box[0]


def gather_to_main(obj, info: DistInfo) -> list | None:
    """Collective: the list of every rank's ``obj`` on rank 0, None on the others."""
    if not info.enabled:
        return [obj]
    out = [None] * info.world_size if info.is_main else None
    dist.gather_object(obj, out, dst=0, group=_OBJECT_GROUP)
    return out


# ---------------------------------------------------------------------------- per-rank state
def rank_state(runner) -> dict:
    """What differs between ranks and a resume needs: env state, torch RNG (this rank's GPU only), AMP replay buffer
    (host copies)."""
    from warp_biped.checkpoints import rng_state

    s = {"env_state": runner.env.state_dict(), "torch_rng": rng_state(str(runner.device))}
    buf = getattr(runner.alg, "replay_buffer", None)
    if buf is not None:
        s["amp_replay_buffer"] = {k: v.cpu() if torch.is_tensor(v) else v for k, v in buf.state_dict().items()}
    return s


def restore_rank_state(runner, ck: dict, info: DistInfo) -> None:
    states = ck.get("rank_states")
    if not isinstance(states, list) or len(states) != info.world_size:
        raise ValueError(f"checkpoint has no per-rank states for {info.world_size} processes")
    from warp_biped.checkpoints import set_rng_state

    s = states[info.rank]
    runner.env.load_state_dict(s["env_state"])
    set_rng_state(s["torch_rng"], str(runner.device))
    buf = getattr(runner.alg, "replay_buffer", None)
    if buf is not None and "amp_replay_buffer" in s:
        buf.load_state_dict(s["amp_replay_buffer"])


# ---------------------------------------------------------------------------- runner hooks
def configure_runner(runner) -> None:
    """Our ``OnPolicyRunner._configure_multi_gpu``: the same attributes and ``cfg["multi_gpu"]``, for CUDA or CPU.

    rsl-rl's own version insists on ``cuda:LOCAL_RANK`` and NCCL; here the process group (NCCL or gloo) was
    initialised by ``build`` (or is initialised now from the launch environment).
    """
    world = dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1
    if world == 1:
        if int(os.environ.get("WORLD_SIZE", "1")) > 1:
            raise ValueError("WORLD_SIZE > 1 but torch.distributed is not initialised: pass --distributed")
        runner.gpu_world_size, runner.is_distributed = 1, False
        runner.gpu_local_rank = runner.gpu_global_rank = 0
        runner.cfg["multi_gpu"] = None
        return
    runner.gpu_world_size, runner.is_distributed = world, True
    runner.gpu_global_rank = dist.get_rank()
    runner.gpu_local_rank = int(os.environ.get("LOCAL_RANK", runner.gpu_global_rank))
    device = str(runner.device)
    if device != "cpu" and device != f"cuda:{runner.gpu_local_rank}":
        want = f"cuda:{runner.gpu_local_rank}"
        raise ValueError(f"device {device!r} does not match local rank {runner.gpu_local_rank} ({want})")
    runner.cfg["multi_gpu"] = {
        "global_rank": runner.gpu_global_rank,
        "local_rank": runner.gpu_local_rank,
        "world_size": world,
    }


def learn_following_saves(runner, learn, num_learning_iterations: int, init_at_random_ep_len: bool) -> None:
    """Run rsl-rl's ``learn`` on a rank other than 0, joining rank 0's collective ``save`` calls.

    rsl-rl saves only where the log writer lives (rank 0): after ``logger.log`` of every iteration ``it`` with
    ``it % save_interval == 0``, and once more after the loop. This rank calls ``save`` at the same points.
    """
    orig_log = runner.logger.log
    interval = runner.cfg["save_interval"]

    def log(*args, **kw):
        orig_log(*args, **kw)
        it = kw["it"] if "it" in kw else args[0]
        if it % interval == 0:
            runner.save("")

    runner.logger.log = log
    try:
        learn(num_learning_iterations, init_at_random_ep_len=init_at_random_ep_len)
    finally:
        runner.logger.log = orig_log
    runner.save("")  # rank 0's final save
