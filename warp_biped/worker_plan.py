"""How the CPU trainer's envs are shared among worker processes: how many (`resolve_num_workers`, from the flag,
a resumed run's saved state and the usable cores), which worlds each steps (`split_worlds`), and the learner's
torch threads beside them (`learner_threads`). `warp_biped.vec_workers` runs the processes."""

from __future__ import annotations

import os

import torch

from warp_biped.config import EnvCfg


def split_worlds(num_envs: int, num_workers: int) -> list[tuple[int, int]]:
    """Contiguous (start, stop) world ranges, sizes differing by one at most (the larger first)."""
    base, extra = divmod(num_envs, num_workers)
    out, start = [], 0
    for k in range(num_workers):
        stop = start + base + (1 if k < extra else 0)
        out.append((start, stop))
        start = stop
    return out


def check_num_workers(num_workers, num_envs: int, device: str, flag: str = "--num_workers") -> int:
    """num_workers as an int, or a ValueError naming `flag`: at least 1, at most num_envs, CPU only above 1."""
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 0:
        raise ValueError(f"{flag} must be an integer >= 0 (0 or 1: the env in this process), got {num_workers!r}")
    if num_workers > num_envs:
        raise ValueError(f"{flag} {num_workers} is more than the {num_envs} envs (--num_envs): every worker needs "
                         f"at least one env; pass {flag} {num_envs} or fewer")
    if num_workers > 1 and str(device) != "cpu":
        raise ValueError(f"{flag} {num_workers} is for --device cpu (a GPU steps all envs in one process), "
                         f"got device {device!r}; drop {flag}")
    return num_workers


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask, e.g. under taskset or a container's cpuset)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


#: ~0.33 ms per env on one core, so smaller shares spend a fifth or more of their time on the fixed part
MIN_ENVS_PER_WORKER = 16


def default_num_workers(num_envs: int) -> int:
    """The usable cores, at most one per MIN_ENVS_PER_WORKER envs (1: the env stays in this process)."""
    return max(1, min(usable_cores(), num_envs // MIN_ENVS_PER_WORKER))


def resolve_num_workers(cfg: EnvCfg, num_workers: int | None = None, *, saved_state: dict | None = None,
                        distributed: bool = False, log=print) -> int:
    """How many worker processes the trainer's env gets (1: the env in this process). num_workers None (the flag
    not given): a resumed run's saved env state decides (its worker split, or one process for a state saved by
    an in-process env), else `default_num_workers` on the CPU, and 1 on a GPU or under --distributed (its
    processes already share the cores)."""
    if num_workers is not None:
        k = check_num_workers(num_workers, cfg.num_envs, cfg.device)
        if k > 1 and distributed:
            raise ValueError(f"--num_workers {k} does not combine with --distributed (its processes already step "
                             "the envs in parallel); drop --num_workers")
        return max(k, 1)
    if str(cfg.device) != "cpu" or distributed:
        return 1
    if saved_state is not None:
        if "vec_workers" in saved_state:
            return len(saved_state["vec_workers"]["worlds"])
        if default_num_workers(cfg.num_envs) > 1:
            log("[warp_biped] the saved env state is of an env in one process, so the run resumes in one process "
                "(--num_workers 1): a saved state does not move between worker splits", flush=True)
        return 1
    return default_num_workers(cfg.num_envs)


def learner_threads(runner) -> None:
    """With workers, torch in this process runs one thread during the rollout and the threads it has now (train's
    set_threads) during the update: between a rollout's parallel regions torch's idle threads spin on the cores the
    workers step on (a 2-worker rollout measured ~10 ms of this process's CPU a step with 2 threads, ~1 ms with
    one), while the update, which the workers wait for, gains from them on an otherwise idle machine."""
    threads = torch.get_num_threads()
    alg = runner.alg
    update = alg.update

    def update_with_threads(*args, **kwargs):
        torch.set_num_threads(threads)
        try:
            return update(*args, **kwargs)
        finally:
            torch.set_num_threads(1)

    alg.update = update_with_threads
    torch.set_num_threads(1)
