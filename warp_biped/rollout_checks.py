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

import types

import torch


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


def rollout_step(runner, env, obs):
    """One step of the rollout loop of rsl-rl 5.5.1's OnPolicyRunner.learn, as the runner runs it (act, env step,
    the per-step NaN check when the runner's cfg asks for it, the algorithm's and the logger's book-keeping), plus
    what the loop does once per iteration when the storage is full: for benchmarks and tests. Returns the new obs."""
    from rsl_rl.utils import check_nan

    alg = runner.alg
    with torch.inference_mode():
        actions = alg.act(obs)
        obs, rewards, dones, extras = env.step(actions)
        if runner.cfg.get("check_for_nan", True):
            check_nan(obs, rewards, dones)
        alg.process_env_step(obs, rewards, dones, extras)
        runner.logger.process_env_step(rewards, dones, extras, None)
        if alg.storage.step >= alg.storage.num_transitions_per_env:  # the iteration's end, without the update
            if hasattr(runner, "nan_check"):
                runner.nan_check.raise_if_nan()
            if hasattr(runner.logger, "flush_episodes"):
                runner.logger.flush_episodes()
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
