"""The transitions an AMP discriminator trains on: reference pairs sampled from motion clips (optionally with noise)
and a ring buffer of the policy's pairs.

- :class:`MotionLibrary`: reference transitions sampled from motion clips by interpolation at the policy dt.
- :class:`ReferenceNoise`: Gaussian noise on reference pairs in the discriminator's normalised units.
- :class:`ReplayBuffer`: ring buffer of policy transitions for the discriminator.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
from rsl_rl.modules import EmpiricalNormalization

from warp_biped.checks import check_number


class ReferenceNoise:
    """Gaussian noise on reference pairs, in the discriminator's normalised units: std x the normalizer's current
    per-feature std, so one number suits features of any unit (rad, rad/s, m). One draw per pair serves s_t and
    s_t+1: the noise widens the reference states without jittering the transition (policy pairs at the policy dt
    are smooth, and independent draws would hand the discriminator that difference as a new cue).

    The normalizer is fed the noisy reference pairs too (both update paths do), so its std settles wider: for a
    feature the reference barely spreads, std^2 = 0.5 var_policy / (1 - 0.5 std_noise^2) at equal batch sizes,
    which is why AMPCfg keeps std_noise <= 1 (at 1 the reference's spread there matches the policy's).
    """

    MAX_STD = 1.0

    def __init__(self, std: float, normalizer: EmpiricalNormalization) -> None:
        check_number(std, "amp_cfg['reference_noise_std']", 0.0, self.MAX_STD)
        self.std = float(std)
        self.normalizer = normalizer

    def __call__(self, s: torch.Tensor, s_next: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        norm = self.normalizer
        # before its first update the normalizer's std is a placeholder of ones, not a spread: no noise then
        scale = norm.std * (norm.count > 0)
        eps = torch.randn_like(s) * (self.std * scale)
        return s + eps, s_next + eps


class MotionLibrary:
    """Reference AMP transitions from motion clips.

    Each clip i is a (T_i, obs_dim) array of frames at fps_i. A pair is (s(t), s(t + dt)) with t uniform in
    [0, duration_i - dt] and s(.) the linear interpolation between the clip's frames at float time, so a pair never
    crosses a clip end or mixes clips. Clips are drawn with probability proportional to their duration, i.e. every
    instant of reference motion is equally likely. ``noise`` (None, or e.g. a :class:`ReferenceNoise`) is applied to
    every pair `sample` returns.
    """

    def __init__(
        self,
        frames: Sequence[np.ndarray | torch.Tensor],
        fps: Sequence[float],
        dt: float = 0.02,
        device: str | torch.device = "cpu",
    ) -> None:
        if len(frames) == 0 or len(frames) != len(fps):
            raise ValueError("MotionLibrary needs one fps per clip and at least one clip.")
        self.device = device
        self.dt = float(dt)
        clips = [torch.as_tensor(np.asarray(f), dtype=torch.float32) for f in frames]
        self.obs_dim = clips[0].shape[-1]
        for c in clips:
            if c.ndim != 2 or c.shape[-1] != self.obs_dim or c.shape[0] < 2:
                raise ValueError(f"Every clip must be (T >= 2, {self.obs_dim}), got {tuple(c.shape)}.")
        self.num_frames = torch.tensor([c.shape[0] for c in clips], dtype=torch.long, device=device)
        self.fps = torch.tensor([float(f) for f in fps], dtype=torch.float32, device=device)
        # Float seconds: a clip of T frames at fps lasts (T - 1) / fps
        self.durations = (self.num_frames - 1).float() / self.fps
        if torch.any(self.durations < self.dt):
            raise ValueError(f"Every clip must last at least dt = {self.dt} s; durations {self.durations.tolist()}.")
        self.frame_offsets = torch.cumsum(self.num_frames, 0) - self.num_frames
        self.frames = torch.cat(clips, dim=0).to(device)
        self.clip_weights = self.durations / self.durations.sum()
        self.noise: Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]] | None = None

    @classmethod
    def from_files(cls, paths: Sequence[str], dt: float = 0.02, device: str | torch.device = "cpu") -> MotionLibrary:
        """Build from refgen npz clips (fields ``amp_frames`` (T, 31) and ``fps``)."""
        from warp_biped.refgen.clips import load_clip  # lazy: refgen is optional for training code paths

        clips = [load_clip(p) for p in paths]
        return cls([c.amp_frames for c in clips], [float(c.fps) for c in clips], dt=dt, device=device)

    def to(self, device: str | torch.device) -> MotionLibrary:
        """Move the clips to ``device`` (in place); returns self."""
        self.device = device
        for name in ("frames", "num_frames", "fps", "durations", "frame_offsets", "clip_weights"):
            setattr(self, name, getattr(self, name).to(device))
        return self

    @property
    def num_clips(self) -> int:
        return int(self.num_frames.shape[0])

    def frame_at(self, clip_ids: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
        """Linear interpolation of clip ``clip_ids`` at float time ``times`` (seconds)."""
        f = times * self.fps[clip_ids]
        last = self.num_frames[clip_ids] - 1
        # The segment index stays inside [0, T-2] so both ends belong to the same clip
        i0 = torch.minimum(torch.floor(f).long().clamp(min=0), last - 1)
        alpha = (f - i0.float()).clamp(0.0, 1.0).unsqueeze(-1)
        g0 = self.frame_offsets[clip_ids] + i0
        return (1.0 - alpha) * self.frames[g0] + alpha * self.frames[g0 + 1]

    def sample_times(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        clip_ids = torch.multinomial(self.clip_weights, n, replacement=True)
        times = torch.rand(n, device=self.device) * (self.durations[clip_ids] - self.dt)
        return clip_ids, times

    def sample(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample n reference pairs (s_t, s_t+dt), each (n, obs_dim)."""
        clip_ids, times = self.sample_times(n)
        s, s_next = self.frame_at(clip_ids, times), self.frame_at(clip_ids, times + self.dt)
        return (s, s_next) if self.noise is None else self.noise(s, s_next)


class ReplayBuffer:
    """Fixed-capacity ring buffer of policy AMP transitions (s_t, s_t+1)."""

    def __init__(self, obs_dim: int, capacity: int, device: str | torch.device = "cpu") -> None:
        self.capacity = int(capacity)
        self.device = device
        self.states = torch.zeros(self.capacity, obs_dim, device=device)
        self.next_states = torch.zeros(self.capacity, obs_dim, device=device)
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def insert(self, states: torch.Tensor, next_states: torch.Tensor) -> None:
        n = states.shape[0]
        if n >= self.capacity:  # only the newest capacity items survive
            states, next_states, n = states[-self.capacity :], next_states[-self.capacity :], self.capacity
        idx = (self.ptr + torch.arange(n, device=self.device)) % self.capacity
        self.states[idx] = states
        self.next_states[idx] = next_states
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        idx = torch.randint(0, self.size, (n,), device=self.device)
        return self.states[idx], self.next_states[idx]

    def state_dict(self) -> dict:
        # Rows fill from 0 until the first wrap, so the first `size` rows are all that hold data: a short run's
        # checkpoint does not carry the whole (25 MB by default) capacity. Cloned: torch.save writes a view's
        # whole storage.
        n = self.size
        states, next_states = self.states[:n].clone(), self.next_states[:n].clone()
        return {"states": states, "next_states": next_states, "ptr": self.ptr, "size": n}

    def load_state_dict(self, state: dict) -> None:
        n = state["states"].shape[0]  # older checkpoints stored every row
        if n > self.capacity or int(state["size"]) > n:
            raise ValueError(f"replay buffer state of {n} rows (size {state['size']}) does not fit capacity "
                             f"{self.capacity} (AMPCfg.replay_buffer_size)")
        self.states[:n].copy_(state["states"])
        self.next_states[:n].copy_(state["next_states"])
        self.ptr, self.size = int(state["ptr"]), int(state["size"])
