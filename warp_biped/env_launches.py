"""The device part of BipedEnv's step and reset: every kernel launch, in the order the step runs them.

`BipedEnv.step` runs `_pre_physics`, the Simulator's substeps and `_post_physics` (one graph), then, after the host
part, `_reset_kernels`, `_sample_commands` and `_compute_observations` (the second graph). The arrays are the
env's own (warp_biped/env_buffers.py); the Simulator's state is read through its public views (`joint_q_wp`,
`joint_qd_wp`, `root_vel_wp`, `state_0`). Launch arguments that several kernels share travel as structs: the
random streams (`kernels.rng.Streams`), the randomized properties and the pending inertials
(`kernels.randomization.Properties`, `Inertials`).
"""

from __future__ import annotations

import copy

import warp as wp

from warp_biped import robot
from warp_biped.kernels import actuation, observations, randomization, resets, rewards, terminations
from warp_biped.kernels.amp_frames import amp_frame_kernel

NUM_ACTIONS = robot.NUM_JOINTS


@wp.kernel
def _ground_from_base(base_pos: wp.array[wp.vec3], height_above: wp.array[float], ground: wp.array[float]):
    w = wp.tid()
    ground[w] = base_pos[w][2] - height_above[w]


class EnvLaunches:
    """BipedEnv's kernel launches (a mixin: the env's arrays are attributes of the env)."""

    def _launch(self, kernel, dim, inputs, outputs=()):
        wp.launch(kernel, dim=dim, inputs=inputs, outputs=list(outputs), device=self.wp_device)

    # ------------------------------------------------------------------ before and after physics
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
            [self._streams, self.episode_length_wp, self.disturb_wp, self.next_kick_wp, self.next_force_wp,
             self.push_force_wp, self.push_point_wp, self.push_steps_left_wp, sim.joint_q_wp, sim.joint_qd_wp,
             sim.ext_wrench_wp, self.ext_point_wp],
        )

    def _base_state(self) -> None:
        sim = self.sim
        self._launch(
            observations.base_state,
            self.num_envs,
            [sim.joint_q_wp, sim.root_vel_wp, sim.state_0.body_q, sim.state_0.body_qd],
            [self.base_pos_wp, self.base_quat_wp, self.lin_vel_b_wp, self.ang_vel_b_wp, self.gravity_b_wp,
             self.foot_pos_wp, self.foot_vel_wp],
        )
        self.heights.base_height(self.base_pos_wp)
        self.heights.feet_height(self.foot_pos_wp, robot.FOOT_RADIUS, self.foot_vel_wp,
                                 self.cfg.rewards.clearance_lookahead)  # for the feet_clearance reward
        # ground height below the base, for the AMP state
        self._launch(
            _ground_from_base, self.num_envs, [self.base_pos_wp, self.heights.base_height_out], [self.ground_h_wp]
        )

    def _amp(self, out) -> None:
        sim, rc, rd = self.sim, robot.ROOT_COORDS, robot.ROOT_DOFS
        self._launch(
            amp_frame_kernel,
            self.num_envs,
            [sim.joint_q_wp[:, :rc], sim.root_vel_wp, sim.joint_q_wp[:, rc:], sim.joint_qd_wp[:, rd:],
             self.foot_pos_wp, self.foot_vel_wp, self.ground_h_wp],
            [out],
        )

    def _post_physics(self) -> None:
        cfg, n, sim = self.cfg, self.num_envs, self.sim
        contacts = sim.contact_force_mean_wp  # the step's mean force; terminations read its peak (Simulator)
        self._launch(resets.advance, n, [self.step_wp], [self.episode_length_wp])
        self._base_state()
        self._launch(
            rewards.feet_air_time,
            (n, robot.NUM_REAR_FEET),
            [contacts, cfg.termination.contact_force, self.step_dt],
            [self.air_time_wp, self.last_contact_wp, self.first_air_wp],
        )
        t = cfg.termination
        self._launch(
            terminations.terminations,
            n,
            [sim.contact_force_peak_wp, self.heights.base_height_out, self.gravity_b_wp, self.episode_length_wp,
             self.max_episode_length, t.contact_force, self.rear_calf_limit_wp, t.min_base_height, t.max_tilt],
            [self.terminated_wp, self.time_out_wp, self._reset_mask, self.termination_cause_wp],
        )
        self._launch(
            rewards.reward_terms,
            n,
            [self.commands_wp, self.lin_vel_b_wp, self.ang_vel_b_wp, self.gravity_b_wp, self.heights.base_height_out,
             sim.torques_wp, sim.joint_q_wp, sim.joint_qd_wp, self.last_joint_vel_wp, self.actions_wp,
             self.last_actions_wp, self.default_q_wp, self.soft_lower_wp, self.soft_upper_wp, contacts,
             self.first_air_wp, self.terminated_wp, self.heights.feet_height_out, self.foot_vel_wp,
             self.reward_scales_wp, self.reward_params_wp],
            [self.terms_wp, self.reward_wp],
        )
        self._launch(rewards.accumulate_episode, (n, rewards.NUM_TERMS), [self.terms_wp], [self.episode_sums_wp])
        self._amp(self.amp_next_wp)  # s_{t+1} before any reset
        self._launch(
            resets.remember_step,
            (n, NUM_ACTIONS),
            [self.actions_wp, sim.joint_qd_wp, self._reset_mask],
            [self.last_actions_wp, self.last_joint_vel_wp],
        )

    def _capture_step(self) -> None:
        """Records the step's two device parts as graphs (recording does not run them)."""
        with wp.ScopedCapture(device=self.wp_device) as a:
            self._pre_physics()
            self.sim.substeps()  # the simulator's own launches, recorded into this graph
            self._post_physics()
        with wp.ScopedCapture(device=self.wp_device) as b:
            self._reset_kernels()
            self._sample_commands()
            self._compute_observations()
        self._graphs = (a.graph, b.graph)
        self._graph_cfg = copy.deepcopy(self.cfg)

    # ------------------------------------------------------------------ resets and commands
    def _sample_commands(self) -> None:
        """New commands for the worlds in the reset mask and those whose resampling time came."""
        c = self.cfg.commands
        self._launch(
            randomization.sample_commands,
            self.num_envs,
            [self._reset_mask, self.episode_length_wp, max(1, int(round(c.resampling_time / self.step_dt))),
             self._streams, self.cmd_ranges_wp, int(c.fixed is not None), wp.vec3(*(c.fixed or (0.0, 0.0, 0.0)))],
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
        self._launch(
            randomization.sample_properties,
            n,
            [self._reset_mask, self._streams, int(cfg.randomization.enabled), self.rand_ranges_wp,
             self.nominal_mass_wp, self.nominal_com_wp, self.nominal_inertia_wp, sim.shapes_per_world],
            [self._props, self._pending, sim.model.shape_material_mu, self._solref],
        )
        sim.write_gains(self._reset_mask, self.gain_factors_wp)  # the new worlds' kp, kd factors
        mask, root_pose, root_vel, joint_pos, joint_vel = sim.reset_buffers()
        wp.copy(mask, self._reset_mask)
        i = cfg.init
        self._launch(
            randomization.sample_initial_states,
            n,
            [self._reset_mask, self._streams, self.origins_wp, self.default_root_wp, self.default_q_wp,
             i.joint_pos_noise, i.base_vel_noise, int(i.random_yaw), self.lower_wp, self.upper_wp,
             i.reference_state_init, self.clip_root_wp, self.clip_vel_wp, self.clip_q_wp, self.clip_qd_wp],
            [root_pose, root_vel, joint_pos, joint_vel],
        )
        sim.apply_reset()
        self._launch(
            resets.clear_env_buffers,
            n,
            [self._reset_mask, self._streams, self.disturb_wp],
            [self.episode_length_wp, self.episode_sums_wp, self.last_actions_wp, self.last_joint_vel_wp,
             self.air_time_wp, self.last_contact_wp, self.next_kick_wp, self.next_force_wp, self.push_steps_left_wp],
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

    # ------------------------------------------------------------------ observations
    def _compute_observations(self) -> None:
        cfg, n, sim = self.cfg, self.num_envs, self.sim
        self._base_state()
        self.heights.scan(self.base_pos_wp, self.base_quat_wp)
        self._launch(
            observations.policy_obs,
            n,
            [self.lin_vel_b_wp, self.ang_vel_b_wp, self.gravity_b_wp, self.commands_wp, sim.joint_q_wp,
             sim.joint_qd_wp, self.default_q_wp, self.last_actions_wp, self.obs_scales_wp, self.noise_wp,
             self.noise_flag_wp, self._streams],
            [self.obs_policy_wp],
        )
        self._launch(
            observations.privileged_obs,
            n,
            [self._props, sim.contact_force_mean_wp, sim.ext_wrench_wp, self.ext_point_wp, self.lin_vel_b_wp,
             self.heights.base_height_out, cfg.termination.contact_force, cfg.obs_scales.lin_vel, self._reset_mask],
            [self.obs_priv_wp],
        )
        if cfg.noise.height_scan > 0 or cfg.obs_scales.height_scan != 1.0:
            self._launch(
                observations.scan_noise_and_scale,
                (n, self.heights.num_points),
                [self._streams, cfg.noise.height_scan, self.noise_flag_wp, cfg.obs_scales.height_scan],
                [self.heights.scan_out],
            )
        self._amp(self.obs_amp_wp)
        self._launch(
            observations.push_history,
            (n, observations.POLICY_DIM),
            [self.obs_policy_wp, self._reset_mask],
            [self.history_wp],
        )
