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

from warp_biped import robot
from warp_biped.checks import check_number
from warp_biped.config import EnvCfg
from warp_biped.kernels import actuation, observations, randomization, resets, rewards, terminations
from warp_biped.kernels.amp_frames import AMP_DIM, amp_frame_kernel
from warp_biped.kernels.heights import PLANE_GRID, HeightSampler
from warp_biped.sim import SimCfg, Simulator

NUM_ACTIONS = robot.NUM_JOINTS


class BipedEnv(VecEnv):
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
        njmax, nconmax = cfg.constraint_budget()
        sim_cfg = SimCfg(
            num_worlds=n,
            device=cfg.device,
            sim_dt=cfg.sim_dt,
            decimation=cfg.decimation,
            kp=cfg.kp,
            kd=cfg.kd,
            pose="biped",
            njmax=njmax,
            nconmax=nconmax,
            solver_iterations=cfg.solver_iterations,
            ls_iterations=cfg.ls_iterations,
            cone=cfg.cone,
            merge_mesh_contacts=cfg.merge_mesh_contacts,
            plane_contacts=cfg.plane_contacts,
            collide_interval=cfg.collide_interval,
            contact_gap=cfg.contact_gap,
            terrain_mesh=None if self.terrain is None else self.terrain.mesh_arrays(),
            terrain_contacts=cfg.terrain_contacts,
            limb_contacts_every_substep=cfg.limb_contacts_every_substep,
            terrain_grid=None if self.terrain is None else self.terrain.grid.sim_grid(),
            use_graph=cfg.use_graph,  # False: the substeps run eagerly too (debugging, per-substep reads)
        )
        self.sim = Simulator(sim_cfg)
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

    # ------------------------------------------------------------------ setup
    def _make_terrain(self, cfg: EnvCfg):
        if cfg.terrain == "plane":
            return None
        from warp_biped.terrains.scene import make_terrain  # lazily: only terrain runs need trimesh

        return make_terrain(cfg, worlds=self.worlds)

    def _alloc(self, n: int) -> None:
        cfg, dev = self.cfg, self.wp_device
        z = lambda *shape, dtype=float: wp.zeros(shape, dtype=dtype, device=dev)  # noqa: E731
        with wp.ScopedDevice(dev):
            if self.terrain is None:
                # flat ground: the same sampler over an all-zero grid, so plane and terrain share one code path
                self.heights = HeightSampler(*PLANE_GRID, n, dev, offset=cfg.height_scan_offset)
                self.origins_wp = z(n, dtype=wp.vec3)
            else:
                self.heights = HeightSampler.from_grid(
                    self.terrain.grid, n, dev, walls=cfg.height_walls, offset=cfg.height_scan_offset
                )
                self.origins_wp = self.terrain.origins_wp
            self.default_q_wp = wp.array(robot.default_joint_pos("biped"), dtype=float)
            self.default_root_wp = wp.array(robot.default_root_pose("biped"), dtype=float)
            self.lower_wp = wp.array(robot.JOINT_LOWER, dtype=float)
            self.upper_wp = wp.array(robot.JOINT_UPPER, dtype=float)
            mid = 0.5 * (robot.JOINT_LOWER + robot.JOINT_UPPER)
            half = 0.5 * (robot.JOINT_UPPER - robot.JOINT_LOWER) * cfg.rewards.soft_joint_limit
            self.soft_lower_wp = wp.array(mid - half, dtype=float)
            self.soft_upper_wp = wp.array(mid + half, dtype=float)
            # counters
            self.step_wp = z(1, dtype=int)
            self.noise_flag_wp = wp.array([int(cfg.noise.enabled)], dtype=int)
            self.episode_length_wp = z(n, dtype=int)
            # actions and step memory
            self.actions_raw_wp = z(n, NUM_ACTIONS)
            self.actions_wp = z(n, NUM_ACTIONS)
            self.last_actions_wp = z(n, NUM_ACTIONS)
            self.last_joint_vel_wp = z(n, NUM_ACTIONS)
            self.commands_wp = z(n, 3)
            # base state
            self.base_pos_wp = z(n, dtype=wp.vec3)
            self.base_quat_wp = z(n, dtype=wp.quat)
            self.lin_vel_b_wp = z(n, dtype=wp.vec3)
            self.ang_vel_b_wp = z(n, dtype=wp.vec3)
            self.gravity_b_wp = z(n, dtype=wp.vec3)
            self.foot_pos_wp = z(n, 6)
            self.foot_vel_wp = z(n, 6)
            self.ground_h_wp = z(n)
            # observation groups
            self.obs_policy_wp = z(n, observations.POLICY_DIM)
            self.obs_priv_wp = z(n, observations.PRIVILEGED_DIM)
            self.obs_amp_wp = z(n, AMP_DIM)
            self.amp_next_wp = z(n, AMP_DIM)
            self.history_wp = z(n, observations.HISTORY_LEN, observations.POLICY_DIM)
            # rewards, terminations
            self.terms_wp = z(n, rewards.NUM_TERMS)
            self.reward_wp = z(n)
            self.episode_sums_wp = z(n, rewards.NUM_TERMS)
            self.air_time_wp = z(n, 2)
            self.last_contact_wp = wp.ones((n, 2), dtype=int)
            self.first_air_wp = z(n, 2)
            self.terminated_wp = z(n, dtype=int)
            self.time_out_wp = z(n, dtype=int)
            self.termination_cause_wp = z(n, dtype=int)
            self.rear_calf_limit_wp = z(n, dtype=float)  # per-world rear-calf termination force [N]
            self._rear_calf_limit = wp.to_torch(self.rear_calf_limit_wp)  # a view: written in place
            self._reset_mask = z(n, dtype=wp.bool)
            # randomized properties (privileged)
            self.friction_wp = z(n)
            self.restitution_wp = z(n)
            self.payload_wp = z(n)
            self.payload_offset_wp = z(n, dtype=wp.vec3)
            self.mass_factors_wp = z(n, robot.NUM_BODIES)
            self.gain_factors_wp = z(n, 2)
            # kicks and pushes
            self.next_kick_wp = z(n, dtype=int)
            self.next_force_wp = z(n, dtype=int)  # force pushes' own timer (RandomizationCfg.push_force_interval)
            self.push_force_wp = z(n, dtype=wp.vec3)
            self.push_point_wp = z(n, dtype=wp.vec3)
            self.push_steps_left_wp = z(n, dtype=int)
            self.ext_point_wp = z(n, dtype=wp.vec3)
            # constants as device arrays
            nb = self.sim.bodies_per_world
            m = self.sim.model
            self.nominal_mass_wp = wp.array(m.body_mass.numpy()[:nb].copy(), dtype=float)
            self.nominal_com_wp = wp.array(m.body_com.numpy()[:nb].copy(), dtype=wp.vec3)
            self.nominal_inertia_wp = wp.array(m.body_inertia.numpy()[:nb].copy(), dtype=wp.mat33)
            self.pend_mass_wp = wp.clone(m.body_mass)
            self.pend_inv_mass_wp = wp.clone(m.body_inv_mass)
            self.pend_com_wp = wp.clone(m.body_com)
            self.pend_inertia_wp = wp.clone(m.body_inertia)
            self.pend_inv_inertia_wp = wp.clone(m.body_inv_inertia)
            for name, vals in self._cfg_array_values(cfg).items():
                setattr(self, name, wp.array(vals, dtype=float))
            self._synced_cfg = copy.deepcopy(cfg)
            self._update_rear_calf_limits()
            self._load_reference_states()
        mj_attrs = getattr(self.sim.model, "mujoco", None)
        self._solref = getattr(mj_attrs, "solref", None)
        if self._solref is None:
            self._solref = z(self.sim.model.shape_count, dtype=wp.vec2)  # restitution has nowhere to go
        else:
            # SolverMuJoCo reads mujoco.solref only for shapes in SOLREF_MODE_RAW (= 1); otherwise it derives
            # geom_solref from shape_material_ke/kd and the randomized restitution never reaches the contacts
            mode = getattr(mj_attrs, "solref_mode", None)
            if mode is not None:
                wp.to_torch(mode)[: n * self.sim.shapes_per_world] = 1

    def _load_reference_states(self) -> None:
        cfg, dev = self.cfg, self.wp_device
        frames = {"root": np.zeros((0, 7)), "vel": np.zeros((0, 6)), "q": np.zeros((0, 12)), "qd": np.zeros((0, 12))}
        if cfg.init.reference_state_init > 0.0:
            from warp_biped.paths import default_motion_files
            from warp_biped.refgen.clips import load_clip

            files = cfg.motion_files or tuple(default_motion_files())
            if not files:
                raise FileNotFoundError("EnvCfg.init.reference_state_init > 0 but no motion clips were found")
            clips = [load_clip(f) for f in files]
            frames = {
                "root": np.concatenate([c.base_pose for c in clips]),
                "vel": np.concatenate([c.base_twist for c in clips]),
                "q": np.concatenate([c.joint_pos for c in clips]),
                "qd": np.concatenate([c.joint_vel for c in clips]),
            }
        self.clip_root_wp = wp.array(frames["root"].astype(np.float32), dtype=float, device=dev)
        self.clip_vel_wp = wp.array(frames["vel"].astype(np.float32), dtype=float, device=dev)
        self.clip_q_wp = wp.array(frames["q"].astype(np.float32), dtype=float, device=dev)
        self.clip_qd_wp = wp.array(frames["qd"].astype(np.float32), dtype=float, device=dev)

    def _build_views(self, n: int) -> None:
        t = wp.to_torch
        self.obs_buf = TensorDict(
            {
                "policy": t(self.obs_policy_wp),
                "privileged": t(self.obs_priv_wp),
                "height_scan": t(self.heights.scan_out),
                "amp": t(self.obs_amp_wp),
                "history": t(self.history_wp),
            },
            batch_size=[n],
            device=self.device,
        )
        self.rew_buf = t(self.reward_wp)
        self.reset_buf = t(self._reset_mask)
        self.time_out_buf = t(self.time_out_wp)
        self.terminated_buf = t(self.terminated_wp)
        #: (N,) bits of kernels.terminations.CAUSE_* that ended each episode this step (0: none)
        self.termination_cause = t(self.termination_cause_wp)
        self.commands = t(self.commands_wp)  #: (N, 3) v_x, v_y [m/s], yaw rate [rad/s]
        self.actions = t(self.actions_wp)
        self._actions_raw = t(self.actions_raw_wp)
        self.reward_terms = t(self.terms_wp)  #: (N, terms) this step's terms (scale x dt included)
        self.episode_sums = t(self.episode_sums_wp)
        self.amp_obs_next = t(self.amp_next_wp)
        self._episode_length = t(self.episode_length_wp)
        self.base_lin_vel = t(self.lin_vel_b_wp)  #: (N, 3) biped frame
        self.base_ang_vel = t(self.ang_vel_b_wp)
        self.projected_gravity = t(self.gravity_b_wp)
        self.base_height = t(self.heights.base_height_out)  #: (N,) trunk origin above terrain
        self.friction = t(self.friction_wp)
        self.restitution = t(self.restitution_wp)
        self.payload = t(self.payload_wp)
        self.mass_factors = t(self.mass_factors_wp)
        self.gain_factors = t(self.gain_factors_wp)
        self._episode_means = torch.zeros(len(rewards.REWARD_TERMS), device=self.device)  # extras["episode"]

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

    def _cfg_array_values(self, cfg: EnvCfg) -> dict[str, list[float]]:
        """Config values the kernels read from device arrays (so captured graphs follow later edits of `cfg`)."""
        r, c, sc, nz, rw = cfg.randomization, cfg.commands, cfg.obs_scales, cfg.noise, cfg.rewards
        return {
            "rand_ranges_wp": [*r.link_mass, *r.payload, r.payload_offset, *r.friction, *r.restitution,
                               *r.kp_factor, *r.kd_factor],
            "cmd_ranges_wp": [*c.lin_vel_x, *c.lin_vel_y, *c.ang_vel_yaw, c.zero_below],
            "obs_scales_wp": [sc.lin_vel, sc.ang_vel, sc.joint_pos, sc.joint_vel, sc.clip],
            "noise_wp": [nz.lin_vel, nz.ang_vel, nz.gravity, nz.joint_pos, nz.joint_vel],
            "reward_scales_wp": [getattr(rw, t) * self.step_dt for t in rewards.REWARD_TERMS],
            "reward_params_wp": [rw.base_height_target, rw.air_time_target, cfg.termination.contact_force,
                                 self.step_dt, 1.0 if rw.only_positive_rewards else 0.0, rw.clearance_target,
                                 rw.clearance_speed_scale],
            # randomization.DISTURBANCE_PARAMS; seconds -> policy steps
            "disturb_wp": [1.0 if r.enabled and (r.push_vel_xy > 0 or r.push_force[1] > 0) else 0.0,
                           r.push_interval[0] / self.step_dt, r.push_interval[1] / self.step_dt, r.push_vel_xy,
                           *r.push_force, r.push_force_fraction, r.push_force_duration[0] / self.step_dt,
                           r.push_force_duration[1] / self.step_dt, r.push_force_point,
                           r.push_force_interval[0] / self.step_dt, r.push_force_interval[1] / self.step_dt],
        }

    def _sync_runtime_flags(self) -> None:
        """Config switches that may change between steps (e.g. noise off for evaluation) live in device arrays
        read by the kernels, so the captured graphs follow them. Edited ranges and scales are re-uploaded in place."""
        self.noise_flag_wp.fill_(int(self.cfg.noise.enabled))
        if self.cfg != self._synced_cfg:
            self.cfg.validate()
            for name, vals in self._cfg_array_values(self.cfg).items():
                getattr(self, name).assign(np.asarray(vals, dtype=np.float32))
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

    # ------------------------------------------------------------------ step parts
    def _launch(self, kernel, dim, inputs, outputs=()):
        wp.launch(kernel, dim=dim, inputs=inputs, outputs=list(outputs), device=self.wp_device)

    def _pre_physics(self) -> None:
        cfg, n, sim = self.cfg, self.num_envs, self.sim
        self._launch(
            actuation.actions_to_targets,
            (n, NUM_ACTIONS),
            [self.actions_raw_wp, self.default_q_wp, cfg.action_scale, cfg.clip_actions, self.lower_wp, self.upper_wp],
            [self.actions_wp, sim.joint_targets_wp],
        )
        self._launch(
            randomization.kicks_and_pushes,
            n,
            [
                self._seed,
                self.step_wp,
                self._rng_worlds,
                self._world0,
                self.episode_length_wp,
                self.disturb_wp,
                self.next_kick_wp,
                self.next_force_wp,
                self.push_force_wp,
                self.push_point_wp,
                self.push_steps_left_wp,
                sim._jq2,
                sim._jqd2,
                sim.ext_wrench_wp,
                self.ext_point_wp,
            ],
        )

    def _base_state(self) -> None:
        sim = self.sim
        self._launch(
            observations.base_state,
            self.num_envs,
            [sim._jq2, sim.root_vel_wp, sim.state_0.body_q, sim.state_0.body_qd],
            [
                self.base_pos_wp,
                self.base_quat_wp,
                self.lin_vel_b_wp,
                self.ang_vel_b_wp,
                self.gravity_b_wp,
                self.foot_pos_wp,
                self.foot_vel_wp,
            ],
        )
        self.heights.base_height(self.base_pos_wp)
        self.heights.feet_height(self.foot_pos_wp, robot.FOOT_RADIUS, self.foot_vel_wp,
                                 self.cfg.rewards.clearance_lookahead)  # for the feet_clearance reward
        # ground height below the base, for the AMP state
        self._launch(
            _ground_from_base, self.num_envs, [self.base_pos_wp, self.heights.base_height_out], [self.ground_h_wp]
        )

    def _amp(self, out) -> None:
        sim = self.sim
        self._launch(
            amp_frame_kernel,
            self.num_envs,
            [
                sim._jq2[:, :7],
                sim.root_vel_wp,
                sim._jq2[:, 7:],
                sim._jqd2[:, 6:],
                self.foot_pos_wp,
                self.foot_vel_wp,
                self.ground_h_wp,
            ],
            [out],
        )

    def _post_physics(self) -> None:
        cfg, n, sim = self.cfg, self.num_envs, self.sim
        contacts = sim.contact_force_mean_wp  # the step's mean force; terminations read its peak (Simulator)
        self._launch(resets.advance, n, [self.step_wp], [self.episode_length_wp])
        self._base_state()
        self._launch(
            rewards.feet_air_time,
            (n, 2),
            [contacts, cfg.termination.contact_force, self.step_dt],
            [self.air_time_wp, self.last_contact_wp, self.first_air_wp],
        )
        t = cfg.termination
        self._launch(
            terminations.terminations,
            n,
            [
                sim.contact_force_peak_wp,
                self.heights.base_height_out,
                self.gravity_b_wp,
                self.episode_length_wp,
                self.max_episode_length,
                t.contact_force,
                self.rear_calf_limit_wp,
                t.min_base_height,
                t.max_tilt,
            ],
            [self.terminated_wp, self.time_out_wp, self._reset_mask, self.termination_cause_wp],
        )
        self._launch(
            rewards.reward_terms,
            n,
            [
                self.commands_wp,
                self.lin_vel_b_wp,
                self.ang_vel_b_wp,
                self.gravity_b_wp,
                self.heights.base_height_out,
                sim.torques_wp,
                sim._jq2,
                sim._jqd2,
                self.last_joint_vel_wp,
                self.actions_wp,
                self.last_actions_wp,
                self.default_q_wp,
                self.soft_lower_wp,
                self.soft_upper_wp,
                contacts,
                self.first_air_wp,
                self.terminated_wp,
                self.heights.feet_height_out,
                self.foot_vel_wp,
                self.reward_scales_wp,
                self.reward_params_wp,
            ],
            [self.terms_wp, self.reward_wp],
        )
        self._launch(rewards.accumulate_episode, (n, rewards.NUM_TERMS), [self.terms_wp], [self.episode_sums_wp])
        self._amp(self.amp_next_wp)  # s_{t+1} before any reset
        self._launch(
            resets.remember_step,
            (n, NUM_ACTIONS),
            [self.actions_wp, sim._jqd2, self._reset_mask],
            [self.last_actions_wp, self.last_joint_vel_wp],
        )

    def _capture_step(self) -> None:
        """Records the step's two device parts as graphs (recording does not run them)."""
        with wp.ScopedCapture(device=self.wp_device) as a:
            self._pre_physics()
            self.sim._substeps()  # the simulator's own launches, recorded into this graph
            self._post_physics()
        with wp.ScopedCapture(device=self.wp_device) as b:
            self._reset_kernels()
            self._sample_commands()
            self._compute_observations()
        self._graphs = (a.graph, b.graph)
        self._graph_cfg = copy.deepcopy(self.cfg)

    def _sample_commands(self) -> None:
        """New commands for the worlds in the reset mask and those whose resampling time came."""
        cfg = self.cfg
        self._launch(
            randomization.sample_commands,
            self.num_envs,
            [
                self._reset_mask,
                self.episode_length_wp,
                max(1, int(round(cfg.commands.resampling_time / self.step_dt))),
                self._seed,
                self.step_wp,
                self._rng_worlds,
                self._world0,
                self.cmd_ranges_wp,
                int(cfg.commands.fixed is not None),
                wp.vec3(*(cfg.commands.fixed or (0.0, 0.0, 0.0))),
            ],
            [self.commands_wp],
        )

    def _reset_worlds(self) -> None:
        """Resets the worlds flagged in the reset mask outside `step` (construction, `reset()`): properties,
        initial states, buffers, then MuJoCo's model update. The terrain curriculum moves a world only when an
        episode of it ended (inside `step`): here there is no walked distance to judge."""
        self._reset_kernels()
        self._apply_properties()

    def _reset_kernels(self) -> None:
        """Device part of a reset of the masked worlds (captured in the step's second graph)."""
        cfg, n, sim = self.cfg, self.num_envs, self.sim
        r = cfg.randomization
        m = sim.model
        self._launch(
            randomization.sample_properties,
            n,
            [
                self._reset_mask,
                self._seed,
                self.step_wp,
                self._rng_worlds,
                self._world0,
                int(r.enabled),
                self.rand_ranges_wp,
                self.nominal_mass_wp,
                self.nominal_com_wp,
                self.nominal_inertia_wp,
                cfg.kp,
                cfg.kd,
                sim.shapes_per_world,
            ],
            [
                self.friction_wp,
                self.restitution_wp,
                self.payload_wp,
                self.payload_offset_wp,
                self.mass_factors_wp,
                self.gain_factors_wp,
                self.pend_mass_wp,
                self.pend_inv_mass_wp,
                self.pend_com_wp,
                self.pend_inertia_wp,
                self.pend_inv_inertia_wp,
                m.shape_material_mu,
                self._solref,
                sim.kp_wp,
                sim.kd_wp,
            ],
        )
        mask, root_pose, root_vel, joint_pos, joint_vel = sim.reset_buffers()
        wp.copy(mask, self._reset_mask)
        i = cfg.init
        self._launch(
            randomization.sample_initial_states,
            n,
            [
                self._reset_mask,
                self._seed,
                self.step_wp,
                self._rng_worlds,
                self._world0,
                self.origins_wp,
                self.default_root_wp,
                self.default_q_wp,
                i.joint_pos_noise,
                i.base_vel_noise,
                int(i.random_yaw),
                self.lower_wp,
                self.upper_wp,
                i.reference_state_init,
                self.clip_root_wp,
                self.clip_vel_wp,
                self.clip_q_wp,
                self.clip_qd_wp,
            ],
            [root_pose, root_vel, joint_pos, joint_vel],
        )
        sim.apply_reset()
        self._launch(
            resets.clear_env_buffers,
            n,
            [self._reset_mask, self._seed, self.step_wp, self._rng_worlds, self._world0, self.disturb_wp],
            [
                self.episode_length_wp,
                self.episode_sums_wp,
                self.last_actions_wp,
                self.last_joint_vel_wp,
                self.air_time_wp,
                self.last_contact_wp,
                self.next_kick_wp,
                self.next_force_wp,
                self.push_steps_left_wp,
            ],
        )
        # a reset world's commands are resampled by sample_commands (mask) right after

    def _apply_properties(self) -> None:
        """Hands the randomized model arrays to MuJoCo without asking the host whether any world reset (that
        would be a sync). Shape properties (friction, contact damping) are cheap per-geom copies: every step.
        Inertial properties re-run MuJoCo's constant setup for all worlds (14 ms at 16 worlds on the CPU here):
        every `inertia_update_interval` steps, so a reset world gets its new masses within that time."""
        self.sim.notify_model_changed("shape")
        if self._host_steps % self.cfg.randomization.inertia_update_interval == 0:
            # sampled inertials wait in pending arrays and enter Newton's model only here, so Newton's model
            # and MuJoCo's always agree (and a checkpoint of Newton's model restores MuJoCo's exactly)
            m = self.sim.model
            for src, dst in (
                (self.pend_mass_wp, m.body_mass),
                (self.pend_inv_mass_wp, m.body_inv_mass),
                (self.pend_com_wp, m.body_com),
                (self.pend_inertia_wp, m.body_inertia),
                (self.pend_inv_inertia_wp, m.body_inv_inertia),
            ):
                wp.copy(dst, src)
            self.sim.notify_model_changed("body")
        self._host_steps += 1

    def _compute_observations(self) -> None:
        cfg, n, sim = self.cfg, self.num_envs, self.sim
        self._base_state()
        self.heights.scan(self.base_pos_wp, self.base_quat_wp)
        self._launch(
            observations.policy_obs,
            n,
            [
                self.lin_vel_b_wp,
                self.ang_vel_b_wp,
                self.gravity_b_wp,
                self.commands_wp,
                sim._jq2,
                sim._jqd2,
                self.default_q_wp,
                self.last_actions_wp,
                self.obs_scales_wp,
                self.noise_wp,
                self.noise_flag_wp,
                self._seed,
                self.step_wp,
                self._rng_worlds,
                self._world0,
            ],
            [self.obs_policy_wp],
        )
        self._launch(
            observations.privileged_obs,
            n,
            [
                self.friction_wp,
                self.restitution_wp,
                sim.contact_force_mean_wp,
                sim.ext_wrench_wp,
                self.ext_point_wp,
                self.payload_wp,
                self.payload_offset_wp,
                self.mass_factors_wp,
                self.gain_factors_wp,
                self.lin_vel_b_wp,
                self.heights.base_height_out,
                cfg.termination.contact_force,
                cfg.obs_scales.lin_vel,
                self._reset_mask,
            ],
            [self.obs_priv_wp],
        )
        if cfg.noise.height_scan > 0 or cfg.obs_scales.height_scan != 1.0:
            self._launch(
                observations.scan_noise_and_scale,
                (n, self.heights.num_points),
                [self._seed, self.step_wp, self._rng_worlds, self._world0, cfg.noise.height_scan, self.noise_flag_wp,
                 cfg.obs_scales.height_scan],
                [self.heights.scan_out],
            )
        self._amp(self.obs_amp_wp)
        self._launch(
            observations.push_history,
            (n, observations.POLICY_DIM),
            [self.obs_policy_wp, self._reset_mask],
            [self.history_wp],
        )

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

    # ------------------------------------------------------------------ checkpointing
    _STEP_OUTPUTS = ("termination_cause_wp",)
    _MJW_DATA_FIELDS = ("qpos", "qvel", "qacc_warmstart", "ctrl", "act", "qfrc_applied", "xfrc_applied", "time")
    _MODEL_FIELDS = ("body_mass", "body_inv_mass", "body_com", "body_inertia", "body_inv_inertia", "shape_material_mu")

    #: state arrays newer than some saved states (resume checkpoints of earlier versions), restored when present
    _STATE_ADDED_LATER = ("env.next_force_wp", "sim.contact_force_mean_wp", "sim.contact_force_peak_wp")
    #: per-term arrays, columns in REWARD_TERMS order, which grows only at its end: a state saved with fewer terms
    #: loads with the newer terms at 0
    _STATE_PER_TERM = ("env.terms_wp", "env.episode_sums_wp")

    def _state_arrays(self) -> dict:
        """Every device array that carries state from one step to the next (env, simulator, solver)."""
        sim = self.sim
        # termination_cause is written by every step before anything reads it, and checkpoints written before it
        # existed must still resume: not state
        arrays = {
            f"env.{k}": v for k, v in vars(self).items() if isinstance(v, wp.array) and k not in self._STEP_OUTPUTS
        }
        for prefix, obj in (("state_0", sim.state_0), ("state_1", sim.state_1), ("control", sim.control)):
            arrays.update({f"{prefix}.{k}": v for k, v in vars(obj).items() if isinstance(v, wp.array)})
        arrays.update({f"sim.{k}": v for k, v in vars(sim).items() if isinstance(v, wp.array)})
        arrays.update({f"model.{k}": getattr(sim.model, k) for k in self._MODEL_FIELDS})
        arrays["model.solref"] = self._solref
        arrays["sensor.total_force"] = sim.contact_sensor.total_force
        arrays["heights.scan_out"] = self.heights.scan_out
        arrays["heights.base_height_out"] = self.heights.base_height_out
        data = sim.solver.mjw_data
        arrays.update({f"mjw.{k}": getattr(data, k) for k in self._MJW_DATA_FIELDS if hasattr(data, k)})
        return arrays

    def state_dict(self) -> dict:
        """A copy of the env's full dynamic state (host numpy arrays), for checkpoints: restoring it continues
        the same episodes, randomized properties and RNG streams."""
        out = {k: v.numpy().copy() for k, v in self._state_arrays().items()}  # .numpy() is a view on CPU: copy
        out["host_steps"] = self._host_steps
        out["episode_log"] = dict(zip(rewards.REWARD_TERMS, self._episode_means.tolist()))
        if self.terrain is not None:
            out["curriculum_levels"] = self.terrain.curriculum.levels.cpu().numpy().copy()
            out["curriculum_origins"] = self.terrain.curriculum.env_origins.cpu().numpy().copy()
        return out

    def load_state_dict(self, state: dict) -> None:
        arrays = self._state_arrays()
        for k in self._STATE_ADDED_LATER:  # a state saved before the array existed: it keeps its reset value
            if k not in state:
                arrays.pop(k)
        missing = [k for k in arrays if k not in state]
        if missing:
            raise ValueError(f"env state is missing {missing[:5]}{'...' if len(missing) > 5 else ''}")
        for k, a in arrays.items():
            v = np.asarray(state[k])
            if k in self._STATE_PER_TERM and v.ndim == 2 and v.shape[0] == a.shape[0] and v.shape[1] < a.shape[1]:
                v = np.concatenate([v, np.zeros((v.shape[0], a.shape[1] - v.shape[1]), v.dtype)], axis=1)
            if v.shape != a.numpy().shape:
                raise ValueError(f"env state {k!r} has shape {v.shape}, this env needs {a.numpy().shape}")
            a.assign(wp.array(v, dtype=a.dtype, device=a.device))
        self._host_steps = int(state["host_steps"])
        old = dict(zip(rewards.REWARD_TERMS, self._episode_means.tolist()))  # terms a saved state lacks keep theirs
        self._episode_means = torch.tensor([state["episode_log"].get(k, old[k]) for k in rewards.REWARD_TERMS],
                                           dtype=torch.float32, device=self.device)
        if self.terrain is not None:
            self.terrain.curriculum.levels.copy_(torch.as_tensor(state["curriculum_levels"]))
            self.terrain.curriculum.env_origins.copy_(torch.as_tensor(state["curriculum_origins"]))
            self.terrain._origins.copy_(self.terrain.curriculum.env_origins)
        self.sim.notify_model_changed("all")  # Newton's model equals what MuJoCo had (see _apply_properties)

    def resume_curriculum(self, counts) -> None:
        """Levels drawn from a checkpoint's `TerrainCurriculum.level_counts` (a resume without the env state), then
        every world reset onto its new tile."""
        if self.terrain is None:
            raise ValueError("resume_curriculum: this env has no terrain grid (terrain 'plane')")
        self.terrain.curriculum.resume_from_counts(counts)
        self.terrain._origins.copy_(self.terrain.curriculum.env_origins)
        self._update_rear_calf_limits()
        self.reset()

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


@wp.kernel
def _ground_from_base(base_pos: wp.array[wp.vec3], height_above: wp.array[float], ground: wp.array[float]):
    w = wp.tid()
    ground[w] = base_pos[w][2] - height_above[w]


def make_env(num_envs: int = 64, device: str = "cpu", **kwargs) -> BipedEnv:
    """Shorthand: BipedEnv(EnvCfg(num_envs=..., device=..., **kwargs))."""
    torch.set_num_threads(max(1, min(4, (os.cpu_count() or 2) // 2)))
    return BipedEnv(EnvCfg(num_envs=num_envs, device=device, **kwargs))
