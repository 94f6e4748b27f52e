"""A tiny torch-only stand-in for BipedEnv with the same observation groups and extras.

A "point mass" in 31 dims: its state x is the AMP state, x' = x + dt * gain * tanh(a @ B), with a per-episode gain
drawn from the privileged observation (so the history tells something about it) and a "height scan" that is a
fixed function of x (so the terrain latent is inferable). Observation buffers are updated in place, as the real
env's Warp views are.
"""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

AMP_DIM, POLICY_DIM, PRIV_DIM, SCAN_DIM, HIST_LEN, NUM_ACTIONS = 31, 48, 45, 187, 45, 12


class ToyBipedEnv(VecEnv):
    def __init__(
        self,
        num_envs: int = 16,
        max_episode_length: int = 24,
        device: str = "cpu",
        seed: int = 0,
        termination_prob: float = 0.02,
    ) -> None:
        self.num_envs = num_envs
        self.num_actions = NUM_ACTIONS
        self.max_episode_length = max_episode_length
        self.device = device
        self.step_dt = 0.02
        self.cfg = {"toy": True}
        self.termination_prob = termination_prob
        self.gen = torch.Generator(device=device).manual_seed(seed)
        self.B = torch.randn(NUM_ACTIONS, AMP_DIM, generator=self.gen, device=device) / NUM_ACTIONS**0.5
        # The "terrain" under the mass is a fixed function of its state, so a student can infer it
        self.W_scan = torch.randn(AMP_DIM, SCAN_DIM, generator=self.gen, device=device) / AMP_DIM**0.5
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.x = torch.zeros(num_envs, AMP_DIM, device=device)
        self.prev_action = torch.zeros(num_envs, NUM_ACTIONS, device=device)
        self.commands = torch.zeros(num_envs, POLICY_DIM - AMP_DIM - NUM_ACTIONS, device=device)
        # Persistent buffers, written in place
        self.obs = TensorDict(
            {
                "policy": torch.zeros(num_envs, POLICY_DIM, device=device),
                "privileged": torch.zeros(num_envs, PRIV_DIM, device=device),
                "height_scan": torch.zeros(num_envs, SCAN_DIM, device=device),
                "amp": torch.zeros(num_envs, AMP_DIM, device=device),
                "history": torch.zeros(num_envs, HIST_LEN, POLICY_DIM, device=device),
            },
            batch_size=[num_envs],
            device=device,
        )
        self._reset(torch.arange(num_envs, device=device))
        self._write_obs()

    def _rand(self, *shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=self.gen, device=self.device)

    def _reset(self, ids: torch.Tensor) -> None:
        n = ids.numel()
        if n == 0:
            return
        self.x[ids] = 2.0 * self._rand(n, AMP_DIM) - 1.0
        self.prev_action[ids] = 0.0
        self.commands[ids] = 2.0 * self._rand(n, self.commands.shape[1]) - 1.0
        self.obs["privileged"][ids] = 2.0 * self._rand(n, PRIV_DIM) - 1.0
        self.obs["history"][ids] = 0.0
        self.episode_length_buf[ids] = 0

    def _gain(self) -> torch.Tensor:
        return 1.0 + 0.5 * self.obs["privileged"][:, :1]

    def _write_obs(self) -> None:
        self.obs["policy"][:] = torch.cat([self.x, self.commands, self.prev_action], dim=-1)
        self.obs["amp"][:] = self.x
        self.obs["height_scan"][:] = 0.3 * torch.tanh(self.x @ self.W_scan)

    def get_observations(self) -> TensorDict:
        return self.obs

    def step(self, actions: torch.Tensor):
        actions = actions.clamp(-5.0, 5.0)
        # History of past policy observations, oldest first
        hist = self.obs["history"]
        hist[:] = torch.cat([hist[:, 1:], self.obs["policy"].unsqueeze(1)], dim=1)
        self.x = self.x + self.step_dt * self._gain() * torch.tanh(actions @ self.B)
        self.prev_action = actions.clone()
        self.episode_length_buf += 1
        rewards = 1.0 - self.x.pow(2).mean(dim=-1) + 0.1 * self.x[:, 0]
        amp_obs_next = self.x.clone()  # pre-reset state
        terminated = self._rand(self.num_envs) < self.termination_prob
        time_outs = (self.episode_length_buf >= self.max_episode_length) & ~terminated
        dones = terminated | time_outs
        self._reset(dones.nonzero(as_tuple=False).flatten())
        self._write_obs()
        extras = {
            "time_outs": time_outs,
            "episode": {"rew_task": rewards.mean()},
            "amp_obs_next": amp_obs_next,
        }
        return self.obs, rewards, dones, extras


def synthetic_clips(num_clips: int = 3, seed: int = 0, fps: float = 50.0, frames: int = 121):
    """Smooth synthetic AMP clips (sinusoids), a stand-in for refgen's walk/run clips."""
    g = torch.Generator().manual_seed(seed)
    clips, rates = [], []
    for i in range(num_clips):
        t = torch.arange(frames + 10 * i, dtype=torch.float32)[:, None] / fps
        freq = 1.0 + 2.0 * torch.rand(1, AMP_DIM, generator=g)
        phase = 6.28 * torch.rand(1, AMP_DIM, generator=g)
        clips.append((0.8 * torch.sin(6.28 * freq * t + phase)).numpy())
        rates.append(fps)
    return clips, rates
