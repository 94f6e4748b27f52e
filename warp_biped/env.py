"""BipedEnv: the A1 walking on its rear legs, as an rsl-rl VecEnv whose whole step runs in Warp kernels.

    from warp_biped import BipedEnv, EnvCfg
    env = BipedEnv(EnvCfg(num_envs=4096, device="cuda:0"))
    obs = env.get_observations()                 # TensorDict: policy, privileged, height_scan, amp, history
    obs, rew, done, extras = env.step(actions)   # actions (N, 12) in [-1, 1]-ish; target = q0 + 0.25 a

One step: actions -> PD targets, kicks/pushes, `decimation` physics substeps (one graph launch), then
terminations, rewards, the AMP state of s_{t+1} (`extras["amp_obs_next"]`, taken *before* resets), resets of
the done worlds (new randomized properties, commands, initial states), and the observations of the new states.
Every observation group is a zero-copy torch view of a Warp array that the kernels overwrite in place; the
TensorDict returned is the same object every step (copy what you keep). No Python loop over environments and no
host synchronisation inside `step` (except `notify_model_changed` bookkeeping, see `_apply_properties`).

The class is split by job: this module holds the VecEnv API and the step's host part; the arrays and views are
warp_biped/env_buffers.py, the kernel launches warp_biped/env_launches.py, the checkpoint warp_biped/env_state.py.
"""

from __future__ import annotations

import copy
import dataclasses
import os

import numpy as np
import torch
import warp as wp
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from warp_biped.checks import check_number
from warp_biped.config import EnvCfg
from warp_biped.env_buffers import NUM_ACTIONS, EnvBuffers, cfg_array_values
from warp_biped.env_launches import EnvLaunches
from warp_biped.env_state import EnvCheckpoint
from warp_biped.kernels import rewards
from warp_biped.sim import Simulator, resolve_device

__all__ = ["BipedEnv", "NUM_ACTIONS", "check_world_slice", "make_env"]


class BipedEnv(EnvLaunches, EnvBuffers, EnvCheckpoint, VecEnv):
    """See the module docstring. Construct from an `EnvCfg`; `cfg` is kept (and saved by the trainer).

    `worlds=(start, stop)`: simulate only worlds start..stop-1 of the env `cfg` describes (`cfg.num_envs` worlds).
    They get exactly the random streams, terrain tiles and curriculum draws they have in the whole env, so envs of
    the slices of 0..num_envs, stepped with the matching rows of the actions, concatenate to the whole env's
    rollout (the per-process shares of `warp_biped.vec_workers`). `num_envs` is then stop - start."""

    def __init__(self, cfg: EnvCfg | None = None, *, worlds: tuple[int, int] | None = None, **overrides):
        cfg = cfg or EnvCfg()
        if overrides:
            cfg = dataclasses.replace(cfg, **overrides)
        cfg.validate()
        resolve_device(cfg.device, "EnvCfg.device")  # before the terrain or any array is built on it
        self.cfg = cfg
        start, stop = check_world_slice(worlds, cfg.num_envs)
        self.worlds = (start, stop)
        self._rng_worlds, self._world0 = cfg.num_envs, start  # the kernels' RNG counters: (step, world of the whole)
        self.num_envs = n = stop - start
        self.num_actions = NUM_ACTIONS
        self.max_episode_length = cfg.max_episode_length
        self.step_dt = cfg.step_dt
        self._seed = int(cfg.seed)
        self._graphs = None
        self._eager_steps = 0
        self._host_steps = 0

        self.terrain = self._make_terrain(cfg)
        terrain = {} if self.terrain is None else {"terrain_mesh": self.terrain.mesh_arrays(),
                                                   "terrain_grid": self.terrain.grid.sim_grid()}
        self.sim = Simulator(cfg.sim_cfg(n, **terrain))
        self.wp_device = self.sim.device
        self.device = str(self.sim.joint_q.device)
        self._alloc(n)
        self._build_views(n)
        # first states: every world "resets" once
        wp.to_torch(self._reset_mask).fill_(True)
        self._reset_worlds()
        self._sample_commands()
        self._compute_observations()
        wp.to_torch(self._reset_mask).fill_(False)

    # ------------------------------------------------------------------ VecEnv API
    @property
    def episode_length_buf(self) -> torch.Tensor:
        """(N,) int32 policy steps since each world's reset (a view; assigning copies into it)."""
        return self._episode_length

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        # rsl-rl assigns a new tensor (init_at_random_ep_len); keep the kernels' buffer and copy into it
        self._episode_length.copy_(torch.as_tensor(value, device=self.device))

    def get_observations(self) -> TensorDict:
        return self.obs_buf

    def _sync_runtime_flags(self) -> None:
        """Config switches that may change between steps (e.g. noise off for evaluation) live in device arrays
        read by the kernels, so the captured graphs follow them. Edited ranges and scales are re-uploaded in place."""
        self.noise_flag_wp.fill_(int(self.cfg.noise.enabled))
        if self.cfg != self._synced_cfg:
            self.cfg.validate()
            for name, vals in cfg_array_values(self.cfg, self.step_dt).items():
                getattr(self, name).assign(np.asarray(vals, dtype=np.float32))
            # the nominal gains the Simulator's write_gains scales at each reset
            self.sim.cfg.kp, self.sim.cfg.kd = self.cfg.kp, self.cfg.kd
            self._synced_cfg = copy.deepcopy(self.cfg)
            self._update_rear_calf_limits()

    def _rear_calf_free(self) -> bool:
        """Rear-calf contacts are free on the low curriculum levels (training on the grid only)."""
        return (self.cfg.termination.rear_calf_free_levels > 0 and self.terrain is not None
                and self.cfg.terrain_curriculum and self.terrain.curriculum.enabled)

    def _update_rear_calf_limits(self) -> None:
        """The rear calves' per-world termination force: TerminationCfg.rear_calf_force (None: contact_force), or
        inf below TerminationCfg.rear_calf_free_levels. Torch on the device, no host sync."""
        t = self.cfg.termination
        limit = t.contact_force if t.rear_calf_force is None else float(t.rear_calf_force)
        out = self._rear_calf_limit
        out.fill_(limit)
        if self._rear_calf_free():
            out.masked_fill_(self.terrain.curriculum.levels < t.rear_calf_free_levels, float("inf"))

    def reset(self) -> TensorDict:
        """Resets every world (the env also resets done worlds itself inside `step`)."""
        self._sync_runtime_flags()
        self.reset_buf.fill_(True)
        self._reset_worlds()
        self._sample_commands()
        self._compute_observations()
        self.reset_buf.fill_(False)
        return self.obs_buf

    def step(self, actions: torch.Tensor):
        if not isinstance(actions, torch.Tensor) or tuple(actions.shape) != (self.num_envs, NUM_ACTIONS):
            kind = type(actions).__module__ + "." + type(actions).__qualname__
            shape = f" of shape {tuple(actions.shape)}" if hasattr(actions, "shape") else ""
            raise ValueError(f"actions must be a torch.Tensor of shape ({self.num_envs}, {NUM_ACTIONS}), got a "
                             f"{kind}{shape}")
        self._actions_raw.copy_(actions)
        self._sync_runtime_flags()
        # two graphs per step (CUDA and CPU): physics through rewards, then resets through observations; between
        # them the host-side parts (episode logging in torch, the terrain curriculum), after them MuJoCo's
        # model update. The first step runs eagerly (it loads the kernels a capture may not load).
        if self._graphs is not None and self.cfg != self._graph_cfg:
            self._graphs = None  # scalars such as termination thresholds are baked into the graphs: re-record
        if self._graphs is None and self.cfg.use_graph and self._eager_steps > 0:
            self._capture_step()
        if self._graphs is not None:
            wp.capture_launch(self._graphs[0])
        else:
            self._pre_physics()
            self.sim.step()
            self._post_physics()
        self._log_finished_episodes()
        if self.terrain is not None and self.cfg.terrain_curriculum:
            self.terrain.update_curriculum(self)
            if self._rear_calf_free():
                self._update_rear_calf_limits()  # the levels just moved
        if self._graphs is not None:
            wp.capture_launch(self._graphs[1])
        else:
            self._reset_kernels()
            self._sample_commands()
            self._compute_observations()
            self._eager_steps += 1
        self._apply_properties()
        extras = {
            "time_outs": self.time_out_buf,
            "episode": self._episode_extras(),
            "amp_obs_next": self.amp_obs_next,
        }
        return self.obs_buf, self.rew_buf, self.reset_buf, extras

    def _log_finished_episodes(self) -> None:
        """extras['episode']: mean per-second value of each term over the episodes that ended this step; when
        none ended, the previous values stay (computed on device with torch, no host sync)."""
        done = self.reset_buf.unsqueeze(1).float()
        count = done.sum()
        means = (self.episode_sums * done).sum(0) / count.clamp(min=1.0) / self.cfg.episode_length_s
        # a new tensor each step, not an in-place update: rsl-rl's logger keeps every step's dict until the log
        self._episode_means = torch.where(count > 0, means, self._episode_means)

    def _episode_extras(self) -> dict:
        out = dict(zip(rewards.REWARD_TERMS, self._episode_means.unbind()))  # views: no kernel per term
        if self.terrain is not None:
            out["terrain_level"] = self.terrain.mean_level()  # curriculum progress (rsl-rl logs it per iteration)
            out.update(self.terrain.mean_level_by_type())
        return out

    # ------------------------------------------------------------------ evaluation helpers
    def push(self, env_ids, force=(100.0, 0.0, 0.0), duration: float = 0.1, point=(0.0, 0.0, 0.0)) -> None:
        """Applies `force` [N] (world frame) at `point` (trunk frame, from the trunk origin) to the trunk of the
        given envs for `duration` seconds, starting with the next step (rounded to whole policy steps)."""
        ids = torch.as_tensor(env_ids, device=self.device, dtype=torch.long).reshape(-1)
        if ids.numel() and (ids.min() < 0 or ids.max() >= self.num_envs):
            raise ValueError(f"push: env ids must be in [0, {self.num_envs}), got {ids.tolist()}")
        check_number(duration, "push: duration [s]", 0, low_open=True)
        vecs = {}
        for name, v in (("force", force), ("point", point)):
            t = torch.as_tensor(v, dtype=torch.float32).reshape(-1).cpu()  # a host API call: the copy is fine
            if t.numel() != 3 or not torch.isfinite(t).all():
                raise ValueError(f"push: {name} must be 3 finite numbers (x, y, z), got {v!r}")
            vecs[name] = t.to(self.device)
        steps = max(1, int(round(duration / self.step_dt)))
        wp.to_torch(self.push_force_wp)[ids] = vecs["force"]
        wp.to_torch(self.push_point_wp)[ids] = vecs["point"]
        wp.to_torch(self.push_steps_left_wp)[ids] = steps

    def set_commands(self, commands) -> None:
        """Overwrites the commands (N, 3) now (they are still resampled at the resampling time unless
        EnvCfg.commands.fixed is set)."""
        c = torch.as_tensor(commands, dtype=torch.float32, device=self.device)
        if c.shape not in ((3,), (1, 3), (self.num_envs, 3)):
            raise ValueError(f"set_commands: expected (v_x, v_y, yaw rate) as (3,) or ({self.num_envs}, 3), "
                             f"got shape {tuple(c.shape)}")
        self.commands.copy_(c.expand(self.num_envs, 3))


def check_world_slice(worlds, num_envs: int) -> tuple[int, int]:
    """(start, stop) of `BipedEnv(worlds=...)`, checked; None is all the worlds."""
    if worlds is None:
        return 0, num_envs
    try:
        start, stop = (int(v) for v in worlds)
        ok = tuple(worlds) == (start, stop) and 0 <= start < stop <= num_envs
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"BipedEnv worlds must be (start, stop) with 0 <= start < stop <= num_envs ({num_envs}), "
                         f"got {worlds!r}")
    return start, stop


def make_env(num_envs: int = 64, device: str = "cpu", **kwargs) -> BipedEnv:
    """Shorthand: BipedEnv(EnvCfg(num_envs=..., device=..., **kwargs))."""
    torch.set_num_threads(max(1, min(4, (os.cpu_count() or 2) // 2)))
    return BipedEnv(EnvCfg(num_envs=num_envs, device=device, **kwargs))
