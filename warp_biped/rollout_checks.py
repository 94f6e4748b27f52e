"""Rollout book-keeping without a host sync per env step.

rsl-rl's runner checks every env step for NaN (`check_nan`: one `.any()` per observation group, the rewards and the
dones, each a host sync) and its Logger finds the finished episodes with `nonzero()` and copies their returns and
lengths to the host (three more syncs). On CUDA each sync drains the queue: the host then launches the next step's
torch and Warp work while the GPU waits, instead of ahead of it. Ten of them a step, 24 steps an iteration.

`install(runner)` keeps the same checks and the same statistics, moved to once per iteration:
  * NaN: flags accumulated on the device every step (`torch.isnan(x).any()` into a bool tensor, no sync) and read
    once before the returns are computed, so a NaN still stops the run before PPO learns from it, with rsl-rl's
    message naming the group;
  * episode returns and lengths: each step's finished-episode values are kept on the device (NaN where no episode
    ended) and moved to the host in one copy before the iteration's log, into the same `rewbuffer` / `lenbuffer`
    in the same order (steps in order, envs ascending), so the logged means are rsl-rl's.

`TrainCfg.sync_free_rollout` (default on) chooses it; off gives rsl-rl's per-step versions (the A/B of the GPU bench).
"""

from __future__ import annotations

import collections
import contextlib
import types
import warnings

import torch
import warp as wp


class DeferredNaNCheck:
    """Per-step NaN flags on the device; one host read per iteration (`raise_if_nan`)."""

    def __init__(self) -> None:
        self.names: list[str] = []
        self.flags: torch.Tensor | None = None

    def record(self, obs, rewards: torch.Tensor, dones: torch.Tensor) -> None:
        items = [(f"observation group {k!r}", v) for k, v in obs.items()]
        items += [("rewards", rewards), ("dones", dones)]
        step = torch.stack([torch.isnan(v).any() for _, v in items])
        if self.flags is None:
            self.names = [n for n, _ in items]
            self.flags = step
        else:
            self.flags.logical_or_(step)

    def raise_if_nan(self) -> None:
        if self.flags is None:
            return
        bad = [n for n, f in zip(self.names, self.flags.tolist()) if f]  # the one sync
        self.flags = None
        if bad:
            raise ValueError(
                f"the environment returned NaN values in {', '.join(bad)} during this rollout. This usually "
                "indicates a bug in the environment's step() or reset() function."
            )


def _deferred_process_env_step(self, rewards, dones, extras, intrinsic_rewards=None) -> None:
    """rsl-rl's Logger.process_env_step, with the finished episodes' values kept on the device."""
    if intrinsic_rewards is not None:  # RND's extra buffers: rsl-rl's own version (we never use RND)
        return self._rsl_process_env_step(rewards, dones, extras, intrinsic_rewards)
    if self.writer is None:
        return None
    if "episode" in extras:
        self.ep_extras.append(extras["episode"])
    elif "log" in extras:
        self.ep_extras.append(extras["log"])
    self.cur_reward_sum += rewards
    self.cur_episode_length += 1
    done = dones > 0
    nan = float("nan")
    self._pending.append(torch.stack([torch.where(done, self.cur_reward_sum, nan),
                                      torch.where(done, self.cur_episode_length, nan)]))
    keep = (~done).to(self.cur_reward_sum.dtype)
    self.cur_reward_sum.mul_(keep)
    self.cur_episode_length.mul_(keep)
    return None


def _flush(self) -> None:
    """Moves the pending finished episodes into rewbuffer / lenbuffer: one device-to-host copy."""
    if not self._pending:
        return
    vals = torch.stack(self._pending).cpu()  # (steps, 2, envs)
    self._pending.clear()
    done = ~torch.isnan(vals[:, 1])  # (steps, envs) from the lengths; row-major = steps in order, envs ascending
    self.rewbuffer.extend(vals[:, 0][done].tolist())
    self.lenbuffer.extend(vals[:, 1][done].tolist())


def _deferred_log(self, *args, **kwargs):
    self.flush_episodes()
    return self._rsl_log(*args, **kwargs)


def defer_logger(logger) -> None:
    """Turns an rsl-rl Logger instance into the deferred one (rsl-rl's runner builds it in __init__, no hook)."""
    logger._pending = []
    logger._rsl_process_env_step = logger.process_env_step
    logger._rsl_log = logger.log
    logger.process_env_step = types.MethodType(_deferred_process_env_step, logger)
    logger.flush_episodes = types.MethodType(_flush, logger)
    logger.log = types.MethodType(_deferred_log, logger)


def rollout_step(runner, env, obs, mark=None, clear_full_storage: bool = True):
    """One step of the rollout loop of rsl-rl 5.5.1's OnPolicyRunner.learn, as the runner runs it (act, env step,
    the per-step NaN check when the runner's cfg asks for it, the algorithm's and the logger's book-keeping), plus
    what the loop does once per iteration when the storage is full: for benchmarks and tests. Returns the new obs.
    ``mark(part)``, when given, is called after each part ("act", "env", "book"): the benchmark's timer.
    ``clear_full_storage=False`` leaves a full storage for an update instead of rewinding it."""
    from rsl_rl.utils import check_nan

    mark = mark or (lambda part: None)
    alg = runner.alg
    with torch.inference_mode():
        actions = alg.act(obs)
        mark("act")
        obs, rewards, dones, extras = env.step(actions)
        mark("env")
        if runner.cfg.get("check_for_nan", True):
            check_nan(obs, rewards, dones)
        alg.process_env_step(obs, rewards, dones, extras)
        runner.logger.process_env_step(rewards, dones, extras, None)
        mark("book")
        if alg.storage.step >= alg.storage.num_transitions_per_env:  # the iteration's end, without the update
            if hasattr(runner, "nan_check"):
                runner.nan_check.raise_if_nan()
            if hasattr(runner.logger, "flush_episodes"):
                runner.logger.flush_episodes()
            if clear_full_storage:
                alg.storage.clear()
    return obs


def install(runner) -> None:
    """Both deferrals on a built rsl-rl runner (OnPolicyRunner or DistillationRunner) whose cfg has
    check_for_nan False; the algorithm's process_env_step and compute_returns are wrapped for the NaN check."""
    if runner.cfg.get("check_for_nan", True):
        raise ValueError("rollout_checks.install: the runner still checks NaN every step (cfg check_for_nan)")
    check = DeferredNaNCheck()
    alg = runner.alg
    step, returns = alg.process_env_step, alg.compute_returns

    def process_env_step(obs, rewards, dones, extras):
        check.record(obs, rewards, dones)
        return step(obs, rewards, dones, extras)

    def compute_returns(obs):
        check.raise_if_nan()  # before the update learns from the rollout
        return returns(obs)

    alg.process_env_step, alg.compute_returns = process_env_step, compute_returns
    runner.nan_check = check
    defer_logger(runner.logger)


#: torch tensor methods that read a value to the host; Warp calls that wait for the device or copy to the host
_TORCH_READS = ("__bool__", "item", "cpu", "tolist", "numpy", "nonzero", "__int__", "__float__")
_WARP_WAITS = ("synchronize", "synchronize_device", "synchronize_stream", "synchronize_event")
_WARP_READS = ("numpy", "list")


@contextlib.contextmanager
def count_host_syncs():
    """Counts, while the block runs, what makes the host wait for the device: torch tensor methods that read a
    value (``torch.item``, ``torch.__bool__``, ...), Warp's synchronize calls and array reads (``warp.numpy``, ...),
    and on CUDA the syncs torch's sync-debug mode reports (``cuda_sync_debug``: also those hidden inside ops, such as
    boolean-mask indexing). Yields a Counter, complete when the block exits. On the CPU the torch and Warp calls
    are counted as they would sync on CUDA; so is a read of a tensor that stays on the host even in a CUDA run
    (Adam's step counters: 592 `.item()`s in one PPO + AMP update, against rsl-rl's 60 loss reads there)."""
    counts: collections.Counter = collections.Counter()
    patched = []

    def patch(owner, name, key):
        orig = getattr(owner, name)

        def wrapped(*a, _orig=orig, **k):
            counts[key] += 1
            return _orig(*a, **k)

        patched.append((owner, name, orig))
        setattr(owner, name, wrapped)

    cuda = torch.cuda.is_available()
    mode = torch.cuda.get_sync_debug_mode() if cuda else 0
    try:
        for name in _TORCH_READS:
            patch(torch.Tensor, name, f"torch.{name}")
        for name in _WARP_WAITS:
            patch(wp, name, f"warp.{name}")
        for name in _WARP_READS:
            patch(wp.array, name, f"warp.{name}")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if cuda:
                torch.cuda.set_sync_debug_mode("warn")
            yield counts
        debug = sum("synchroniz" in str(w.message) for w in caught)
        if debug:
            counts["cuda_sync_debug"] += debug
    finally:
        if cuda:
            torch.cuda.set_sync_debug_mode(mode)
        for owner, name, orig in reversed(patched):
            setattr(owner, name, orig)
