"""BipedEnv's device arrays: allocated once at construction, with the torch views the env hands out.

Every array is an attribute of the env named `<what>_wp`; the checkpoint of the env's state (warp_biped/env_state.py)
saves them by those names, so a rename is a change of the checkpoint format. Config values the kernels read
from device arrays (ranges, scales, noise levels) come from `cfg_array_values`, so a captured graph follows
later edits of the config (BipedEnv re-uploads them in place).
"""

from __future__ import annotations

import copy

import numpy as np
import torch
import warp as wp
from tensordict import TensorDict

from warp_biped import robot
from warp_biped.config import EnvCfg
from warp_biped.kernels import observations, randomization, rewards
from warp_biped.kernels.amp_frames import AMP_DIM
from warp_biped.kernels.heights import PLANE_GRID, HeightSampler
from warp_biped.kernels.rng import make_streams

NUM_ACTIONS = robot.NUM_JOINTS


def cfg_array_values(cfg: EnvCfg, dt: float) -> dict[str, list[float]]:
    """Config values the kernels read from device arrays (so captured graphs follow later edits of `cfg`), by the
    env attribute that holds them; `dt` is the env's policy step [s]."""
    r, c, sc, nz, rw = cfg.randomization, cfg.commands, cfg.obs_scales, cfg.noise, cfg.rewards
    return {
        "rand_ranges_wp": [*r.link_mass, *r.payload, r.payload_offset, *r.friction, *r.restitution,
                           *r.kp_factor, *r.kd_factor],
        "cmd_ranges_wp": [*c.lin_vel_x, *c.lin_vel_y, *c.ang_vel_yaw, c.zero_below],
        "obs_scales_wp": [sc.lin_vel, sc.ang_vel, sc.joint_pos, sc.joint_vel, sc.clip],
        "noise_wp": [nz.lin_vel, nz.ang_vel, nz.gravity, nz.joint_pos, nz.joint_vel],
        "reward_scales_wp": [getattr(rw, t) * dt for t in rewards.REWARD_TERMS],
        "reward_params_wp": [rw.base_height_target, rw.air_time_target, cfg.termination.contact_force,
                             dt, 1.0 if rw.only_positive_rewards else 0.0, rw.clearance_target,
                             rw.clearance_speed_scale],
        # randomization.DISTURBANCE_PARAMS; seconds -> policy steps
        "disturb_wp": [1.0 if r.enabled and (r.push_vel_xy > 0 or r.push_force[1] > 0) else 0.0,
                       r.push_interval[0] / dt, r.push_interval[1] / dt, r.push_vel_xy,
                       *r.push_force, r.push_force_fraction, r.push_force_duration[0] / dt,
                       r.push_force_duration[1] / dt, r.push_force_point,
                       r.push_force_interval[0] / dt, r.push_force_interval[1] / dt],
    }


class EnvBuffers:
    """BipedEnv's allocation (a mixin: the arrays become attributes of the env)."""

    def _make_terrain(self, cfg: EnvCfg):
        if cfg.terrain == "plane":
            return None
        from warp_biped.terrains.scene import make_terrain  # lazily: only terrain runs need trimesh

        return make_terrain(cfg, worlds=self.worlds)

    def _alloc(self, n: int) -> None:
        cfg, dev = self.cfg, self.wp_device
        with wp.ScopedDevice(dev):
            if self.terrain is None:
                # flat ground: the same sampler over an all-zero grid, so plane and terrain share one code path
                self.heights = HeightSampler(*PLANE_GRID, n, dev, offset=cfg.height_scan_offset)
                self.origins_wp = wp.zeros(n, dtype=wp.vec3)
            else:
                self.heights = HeightSampler.from_grid(
                    self.terrain.grid, n, dev, walls=cfg.height_walls, offset=cfg.height_scan_offset
                )
                self.origins_wp = self.terrain.origins_wp
            self._alloc_robot_constants()
            self._alloc_step_buffers(n)
            self._alloc_properties(n)
            for name, vals in cfg_array_values(cfg, self.step_dt).items():
                setattr(self, name, wp.array(vals, dtype=float))
            self._synced_cfg = copy.deepcopy(cfg)
            self._update_rear_calf_limits()
            self._load_reference_states()
        self._streams = make_streams(self._seed, self.step_wp, self._rng_worlds, self._world0)
        self._props = randomization.Properties()
        for f in ("friction", "restitution", "payload", "payload_offset", "mass_factors", "gain_factors"):
            setattr(self._props, f, getattr(self, f"{f}_wp"))
        self._pending = randomization.Inertials()  # sampled inertials until _apply_properties hands them over
        for f in ("mass", "inv_mass", "com", "inertia", "inv_inertia"):
            setattr(self._pending, f, getattr(self, f"pend_{f}_wp"))
        self._alloc_solref(n)

    def _alloc_robot_constants(self) -> None:
        self.default_q_wp = wp.array(robot.default_joint_pos("biped"), dtype=float)
        self.default_root_wp = wp.array(robot.default_root_pose("biped"), dtype=float)
        self.lower_wp = wp.array(robot.JOINT_LOWER, dtype=float)
        self.upper_wp = wp.array(robot.JOINT_UPPER, dtype=float)
        mid = 0.5 * (robot.JOINT_LOWER + robot.JOINT_UPPER)
        half = 0.5 * (robot.JOINT_UPPER - robot.JOINT_LOWER) * self.cfg.rewards.soft_joint_limit
        self.soft_lower_wp = wp.array(mid - half, dtype=float)
        self.soft_upper_wp = wp.array(mid + half, dtype=float)

    def _alloc_step_buffers(self, n: int) -> None:
        """Counters, actions, base state, observation groups, rewards and terminations."""
        z = lambda *shape, dtype=float: wp.zeros(shape, dtype=dtype)  # noqa: E731
        feet = 3 * robot.NUM_REAR_FEET  # xyz per rear foot
        self.step_wp = z(1, dtype=int)
        self.noise_flag_wp = wp.array([int(self.cfg.noise.enabled)], dtype=int)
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
        self.foot_pos_wp = z(n, feet)
        self.foot_vel_wp = z(n, feet)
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
        self.air_time_wp = z(n, robot.NUM_REAR_FEET)
        self.last_contact_wp = wp.ones((n, robot.NUM_REAR_FEET), dtype=int)
        self.first_air_wp = z(n, robot.NUM_REAR_FEET)
        self.terminated_wp = z(n, dtype=int)
        self.time_out_wp = z(n, dtype=int)
        self.termination_cause_wp = z(n, dtype=int)
        self.rear_calf_limit_wp = z(n, dtype=float)  # per-world rear-calf termination force [N]
        self._rear_calf_limit = wp.to_torch(self.rear_calf_limit_wp)  # a view: written in place
        self._reset_mask = z(n, dtype=wp.bool)

    def _alloc_properties(self, n: int) -> None:
        """Randomized properties (privileged), disturbances, and the model's nominal and pending inertials."""
        z = lambda *shape, dtype=float: wp.zeros(shape, dtype=dtype)  # noqa: E731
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

    def _alloc_solref(self, n: int) -> None:
        """The contacts' solref per shape, where the randomized restitution goes (as contact damping)."""
        mj_attrs = getattr(self.sim.model, "mujoco", None)
        self._solref = getattr(mj_attrs, "solref", None)
        if self._solref is None:
            # restitution has nowhere to go
            self._solref = wp.zeros(self.sim.model.shape_count, dtype=wp.vec2, device=self.wp_device)
        else:
            # SolverMuJoCo reads mujoco.solref only for shapes in SOLREF_MODE_RAW (= 1); otherwise it derives
            # geom_solref from shape_material_ke/kd and the randomized restitution never reaches the contacts
            mode = getattr(mj_attrs, "solref_mode", None)
            if mode is not None:
                wp.to_torch(mode)[: n * self.sim.shapes_per_world] = 1

    def _load_reference_states(self) -> None:
        cfg, dev = self.cfg, self.wp_device
        nj = robot.NUM_JOINTS
        frames = {"root": np.zeros((0, robot.ROOT_COORDS)), "vel": np.zeros((0, robot.ROOT_DOFS)),
                  "q": np.zeros((0, nj)), "qd": np.zeros((0, nj))}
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
