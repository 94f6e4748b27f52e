"""Simulator: N A1 worlds in Newton, stepped by SolverMuJoCo (mujoco_warp), PD-controlled, graph-captured.

    sim = Simulator(SimCfg(num_worlds=64, device="cpu"))
    sim.set_targets(q_targets)         # (N, 12) torch or numpy, joint position targets [rad]
    sim.step()                          # decimation x (PD + physics), one graph launch
    sim.root_pose, sim.joint_pos, ...   # zero-copy torch views of the Warp state

Every array is allocated once in the constructor; `step()` launches a captured graph (CUDA, and Warp 1.19's CPU
graphs) and never synchronises with the host. Views stay valid for the simulator's lifetime. The settings are
`SimCfg` (warp_biped/sim_cfg.py); building the model, solver and contacts is warp_biped/sim_build.py.
"""

from __future__ import annotations

import os

import numpy as np
import warp as wp

from warp_biped import robot
from warp_biped.checks import check_number
from warp_biped.kernels import actuation, contacts, ground_overlap
from warp_biped.sim_build import (
    add_ground,
    drop_limb_collisions,
    ground_grid,
    load_robot_builder,
    make_contacts,
    make_solver,
)
from warp_biped.sim_cfg import SimCfg, resolve_device

__all__ = ["SimCfg", "Simulator", "resolve_device"]

NQ, NV, NJ = robot.NUM_JOINT_COORDS, robot.NUM_DOFS, robot.NUM_JOINTS  # per world: joint_q, joint_qd, joints


class Simulator:
    """N worlds of the A1 on a plane or a terrain mesh. See the module docstring.

    Contact sensor. Every substep the solver's contact forces are summed per body (Newton's `SensorContact`, its
    `total_force` then holds that substep's forces only), and a kernel folds them into two per-step arrays, world
    frame [N], (N x 17) vec3 / (N, 17, 3) views:

    * `contact_force_mean_wp` / `contact_forces`: the mean over the step's substeps. For what measures how the
      ground carries the robot: observations (privileged foot forces and collision flags), rewards (feet air time,
      collisions, clearance), eval's rear-foot force asymmetry and Fig. 4.
    * `contact_force_peak_wp` / `contact_forces_max`: per body the substep force with the largest magnitude. For
      what asks whether a body touched at all within the step: terminations and eval's falls by body. A shin that
      grazes a stair's edge for one substep reaches the threshold here, where the mean would dilute it.

    With terrain_contacts "feet" the limbs' stand-in forces (kernels/ground_overlap.py) enter both per substep, from
    the pose each substep starts from; with limb_contacts_every_substep False the stand-in of the last substep's
    start pose is both the mean and the peak of those bodies. The sums start afresh on a step's first substep
    (no zeroing pass, no host read), so the step stays one graph.
    """

    def __init__(self, cfg: SimCfg | None = None, **overrides):
        import newton

        cfg = cfg or SimCfg()
        for k, v in overrides.items():
            if not hasattr(cfg, k):
                raise ValueError(f"unknown SimCfg field {k!r}")
            setattr(cfg, k, v)
        cfg.validate()
        self.cfg = cfg
        self.device = resolve_device(cfg.device, "SimCfg.device")
        self.num_worlds = n = int(cfg.num_worlds)
        self.dt = cfg.sim_dt * cfg.decimation

        with wp.ScopedDevice(self.device):
            robot_builder = load_robot_builder(cfg)
            limb_shapes = drop_limb_collisions(robot_builder) if cfg.terrain_contacts == "feet" else []
            self.bodies_per_world = robot_builder.body_count
            self.shapes_per_world = robot_builder.shape_count
            scene = newton.ModelBuilder()
            newton.solvers.SolverMuJoCo.register_custom_attributes(scene)
            scene.rigid_gap = cfg.contact_gap
            scene.replicate(robot_builder, n)
            add_ground(scene, cfg)
            self.model = model = scene.finalize(device=self.device)
            self.solver = make_solver(model, cfg)
            self.state_0, self.state_1 = model.state(), model.state()
            self.control = model.control()
            newton.eval_fk(model, model.joint_q, model.joint_qd, self.state_0)
            self._pipeline, self.contacts, self._merge = make_contacts(model, self.solver, cfg, n, self.device)
            self.contact_sensor = newton.sensors.SensorContact(
                model, sensing_bodies=[i for i in range(model.body_count)], request_contact_attributes=False
            )
            self._observables = self.solver.observables(
                kinds=self.contact_sensor.solver_observable_kinds, contacts=self.contacts
            )
            # the policy step's contact forces, folded in from every substep (see the class docstring)
            self.contact_force_mean_wp = wp.zeros(n * self.bodies_per_world, dtype=wp.vec3)
            self.contact_force_peak_wp = wp.zeros(n * self.bodies_per_world, dtype=wp.vec3)
            self._overlap = None
            if limb_shapes:
                self._overlap = ground_overlap.GroundOverlap(
                    ground_grid(cfg), limb_shapes, n, self.bodies_per_world, self.device
                )
            self._alloc_actuation(n)
        self._build_views()
        self._update_derived()
        self._graph = None
        if cfg.use_graph:
            # capture now, from the initial state: every simulator then has the same history (a capture
            # runs the substeps once eagerly, which moves solver state such as warm starts), so a run
            # restored from a checkpoint continues exactly as the original did
            self._capture()

    def _alloc_actuation(self, n: int) -> None:
        """Per-world actuation and reset arrays (ours), allocated once."""
        cfg = self.cfg
        self.joint_targets_wp = wp.array(np.tile(robot.default_joint_pos(cfg.pose), (n, 1)), dtype=float)
        self.kp_wp = wp.zeros((n, NJ), dtype=float)
        self.kd_wp = wp.zeros((n, NJ), dtype=float)
        self.write_gains(wp.full(n, True, dtype=wp.bool), wp.ones((n, 2), dtype=float))  # nominal gains
        self.effort_limit_wp = wp.array(np.tile(robot.EFFORT_LIMIT, (n, 1)), dtype=float)
        self.torques_wp = wp.zeros((n, NJ), dtype=float)
        self.ext_wrench_wp = wp.zeros((n, 6), dtype=float)  #: world-frame wrench on the trunk COM
        self.root_vel_wp = wp.zeros((n, 6), dtype=float)
        self._reset_mask = wp.zeros(n, dtype=wp.bool)
        self._reset_root_pose = wp.zeros((n, robot.ROOT_COORDS), dtype=float)
        self._reset_root_vel = wp.zeros((n, robot.ROOT_DOFS), dtype=float)
        self._reset_joint_pos = wp.zeros((n, NJ), dtype=float)
        self._reset_joint_vel = wp.zeros((n, NJ), dtype=float)

    # ------------------------------------------------------------------ views
    def _build_views(self) -> None:
        n, nb = self.num_worlds, self.bodies_per_world
        s = self.state_0
        self._jq2 = s.joint_q.reshape((n, NQ))
        self._jqd2 = s.joint_qd.reshape((n, NV))
        self._jq2_other = self.state_1.joint_q.reshape((n, NQ))
        self._jqd2_other = self.state_1.joint_qd.reshape((n, NV))
        self._jf2 = self.control.joint_f.reshape((n, NV))
        t = wp.to_torch
        self.joint_q = t(self._jq2)  #: (N, 19) root pose + 12 joint positions
        self.joint_qd = t(self._jqd2)  #: (N, 18) root COM velocity (world) + 12 joint velocities
        self.root_pose = self.joint_q[:, : robot.ROOT_COORDS]  #: (N, 7) trunk position + quaternion xyzw, world
        self.joint_pos = self.joint_q[:, robot.ROOT_COORDS :]  #: (N, 12) joint positions [rad]
        self.joint_vel = self.joint_qd[:, robot.ROOT_DOFS :]  #: (N, 12) joint velocities [rad/s]
        self.root_vel = t(self.root_vel_wp)  #: (N, 6) trunk-origin linear + angular velocity, world frame
        self.body_q = t(s.body_q).view(n, nb, 7)  #: (N, 17, 7) body poses (position, quaternion xyzw)
        self.body_qd = t(s.body_qd).view(n, nb, 6)  #: (N, 17, 6) body COM velocity + angular velocity
        self.torques = t(self.torques_wp)  #: (N, 12) PD torques of the last substep [N m]
        self.joint_targets = t(self.joint_targets_wp)  #: (N, 12) PD position targets [rad]
        self.kp = t(self.kp_wp)  #: (N, 12) per-world stiffness
        self.kd = t(self.kd_wp)  #: (N, 12) per-world damping
        self.ext_wrench = t(self.ext_wrench_wp)  #: (N, 6) external wrench on the trunk, world frame
        #: (N, 17, 3) world frame [N], mean over the step's substeps (see the class docstring)
        self.contact_forces = t(self.contact_force_mean_wp).view(n, nb, 3)
        #: (N, 17, 3) world frame [N], per body the substep force of largest magnitude in the step
        self.contact_forces_max = t(self.contact_force_peak_wp).view(n, nb, 3)

    @property
    def joint_q_wp(self) -> wp.array:
        """(N, 19) Warp view of state_0's joint coordinates (root pose, then the joints), what kernels read."""
        return self._jq2

    @property
    def joint_qd_wp(self) -> wp.array:
        """(N, 18) Warp view of state_0's joint velocities (root COM velocity, world frame, then the joints)."""
        return self._jqd2

    #: MuJoCo data that carries over from one step to the next (checkpoints save it)
    SOLVER_STATE_FIELDS = ("qpos", "qvel", "qacc_warmstart", "ctrl", "act", "qfrc_applied", "xfrc_applied", "time")

    def solver_state(self) -> dict[str, wp.array]:
        """The solver's own state arrays (mujoco_warp data, SOLVER_STATE_FIELDS it has), by field name."""
        data = self.solver.mjw_data
        return {k: getattr(data, k) for k in self.SOLVER_STATE_FIELDS if hasattr(data, k)}

    def body_index(self, name: str) -> int:
        """Index of a robot body within a world (0 = trunk), by name."""
        try:
            return robot.BODY_NAMES.index(name)
        except ValueError:
            raise ValueError(f"unknown body {name!r}; bodies: {robot.BODY_NAMES}") from None

    # ------------------------------------------------------------------ stepping
    def substeps(self) -> None:
        """Launches one step's `decimation` substeps eagerly, or records them into a graph the caller is capturing
        (BipedEnv records them into its step graph; `step()` launches the Simulator's own)."""
        n = self.num_worlds
        s_in, s_out = self.state_0, self.state_1
        for k in range(self.cfg.decimation):
            jq = self._jq2 if s_in is self.state_0 else self._jq2_other
            jqd = self._jqd2 if s_in is self.state_0 else self._jqd2_other
            wp.launch(
                actuation.pd_torques,
                dim=(n, NJ),
                inputs=[jq, jqd, self.joint_targets_wp, self.kp_wp, self.kd_wp, self.effort_limit_wp],
                outputs=[self.torques_wp, self._jf2],
                device=self.device,
            )
            s_in.clear_forces()
            wp.launch(
                actuation.apply_body_wrench,
                dim=n,
                inputs=[self.ext_wrench_wp, self.bodies_per_world, 0],
                outputs=[s_in.body_f],
                device=self.device,
            )
            last = k == self.cfg.decimation - 1
            every = self.cfg.limb_contacts_every_substep
            if self._overlap is not None and (last or every):
                # terrain_contacts "feet": the limbs' ground contacts, found geometrically on the pose this substep
                # starts from (the state whose contacts give this substep's solver forces)
                self._overlap.measure(s_in.body_q)
            if self._pipeline is not None and k % self.cfg.collide_interval == 0:
                self._pipeline.collide(s_in, self.contacts)
                if self._merge is not None:
                    self._merge(s_in)
            self.solver.step(s_in, s_out, self.control, self.contacts, self.cfg.sim_dt, observables=self._observables)
            # this substep's forces per body (no state: the sensing frames are not needed, a kernel less)
            self.contact_sensor.update(None, self.contacts, observables=self._observables)
            if self._overlap is not None and every:
                self._overlap.write(self.contact_sensor.total_force)
            wp.launch(
                contacts.accumulate_step_forces,
                dim=self.contact_force_mean_wp.shape[0],
                inputs=[self.contact_sensor.total_force, int(k == 0), 1.0 / self.cfg.decimation if last else 1.0],
                outputs=[self.contact_force_mean_wp, self.contact_force_peak_wp],
                device=self.device,
            )
            s_in, s_out = s_out, s_in
        if s_in is not self.state_0:  # odd decimation: bring the result back into state_0 (views point there)
            self.state_0.assign(s_in)
        if self._overlap is not None and not self.cfg.limb_contacts_every_substep:
            # the old rule: the last substep's start pose stands for the whole step
            self._overlap.write(self.contact_force_mean_wp)
            self._overlap.write(self.contact_force_peak_wp)
        self._update_derived()

    def _update_derived(self) -> None:
        wp.launch(
            actuation.root_origin_velocity,
            dim=self.num_worlds,
            inputs=[self._jq2, self._jqd2, self.model.body_com, self.bodies_per_world],
            outputs=[self.root_vel_wp],
            device=self.device,
        )

    def step(self) -> None:
        """Advances by decimation x sim_dt under the current targets and external wrench."""
        if not self.cfg.use_graph:
            self.substeps()
            return
        if self._graph is None:
            self._capture()
        wp.capture_launch(self._graph)

    def _capture(self) -> None:
        # one eager run first: solvers allocate lazily, and a capture must not allocate
        saved = (wp.clone(self.state_0.joint_q), wp.clone(self.state_0.joint_qd))
        self.substeps()
        wp.copy(self.state_0.joint_q, saved[0])
        wp.copy(self.state_0.joint_qd, saved[1])
        self._refresh_bodies(None)
        with wp.ScopedCapture(device=self.device) as cap:
            self.substeps()
        self._graph = cap.graph

    def set_targets(self, targets) -> None:
        """PD position targets (N, 12) [rad] (torch tensor or numpy array)."""
        self.joint_targets.copy_(self._as_tensor(targets, (self.num_worlds, NJ), "targets"))

    def write_gains(self, mask: wp.array, factors: wp.array) -> None:
        """kp, kd (N, 12) of the masked worlds = SimCfg.kp, SimCfg.kd times factors (N, 2) [kp, kd factor]: the one
        writer of the gain arrays (construction: factors 1; BipedEnv: the randomized factors at each reset). The
        `kp`/`kd` views stay writable for experiments; the next write_gains of a world overwrites them."""
        wp.launch(
            actuation.pd_gains,
            dim=(self.num_worlds, NJ),
            inputs=[mask, factors, float(self.cfg.kp), float(self.cfg.kd)],
            outputs=[self.kp_wp, self.kd_wp],
            device=self.device,
        )

    # ------------------------------------------------------------------ resets
    def reset(self, mask, root_pose=None, root_vel=None, joint_pos=None, joint_vel=None) -> None:
        """Writes the given states into the worlds where `mask` (N,) is true; others stay bit-identical.

        root_pose (N, 7) [x y z qx qy qz qw], root_vel (N, 6) trunk-origin linear + angular velocity (world),
        joint_pos / joint_vel (N, 12). Omitted parts default to the configured pose at rest. Rows of unmasked
        worlds are ignored."""
        import torch

        n = self.num_worlds
        m = self._as_tensor(mask, (n,), "mask", dtype=torch.bool)
        pose = robot.default_root_pose(self.cfg.pose)
        defaults = {
            "root_pose": (root_pose, (n, robot.ROOT_COORDS), pose),
            "root_vel": (root_vel, (n, robot.ROOT_DOFS), np.zeros(robot.ROOT_DOFS)),
            "joint_pos": (joint_pos, (n, NJ), robot.default_joint_pos(self.cfg.pose)),
            "joint_vel": (joint_vel, (n, NJ), np.zeros(NJ)),
        }
        bufs = {
            "root_pose": self._reset_root_pose,
            "root_vel": self._reset_root_vel,
            "joint_pos": self._reset_joint_pos,
            "joint_vel": self._reset_joint_vel,
        }
        for name, (value, shape, default) in defaults.items():
            dst = wp.to_torch(bufs[name])
            if value is None:
                dst.copy_(torch.as_tensor(default, dtype=torch.float32, device=dst.device).expand(shape))
            else:
                dst.copy_(self._as_tensor(value, shape, name))
        wp.to_torch(self._reset_mask).copy_(m)
        self.apply_reset()

    def reset_buffers(self):
        """The device arrays `apply_reset` reads: (mask, root_pose, root_vel, joint_pos, joint_vel). Kernels may
        write them directly (no host round trip), then call `apply_reset()`."""
        return (
            self._reset_mask,
            self._reset_root_pose,
            self._reset_root_vel,
            self._reset_joint_pos,
            self._reset_joint_vel,
        )

    def apply_reset(self) -> None:
        """Writes the reset buffers into the masked worlds (see `reset_buffers`)."""
        wp.launch(
            actuation.write_states,
            dim=self.num_worlds,
            inputs=[
                self._reset_mask,
                self._reset_root_pose,
                self._reset_root_vel,
                self._reset_joint_pos,
                self._reset_joint_vel,
                self.model.body_com,
                self.bodies_per_world,
            ],
            outputs=[self._jq2, self._jqd2],
            device=self.device,
        )
        self._refresh_bodies(self._reset_mask)

    def _refresh_bodies(self, mask) -> None:
        import newton

        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0, mask=mask)
        self._update_derived()

    def _as_tensor(self, value, shape, name, dtype=None):
        import torch

        dtype = dtype or torch.float32
        dev = self.joint_q.device
        if isinstance(value, wp.array):
            value = wp.to_torch(value)
        if isinstance(value, np.ndarray):
            value = torch.from_numpy(value)
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"{name} must be a torch tensor or numpy array, got {type(value).__name__}")
        if tuple(value.shape) != tuple(shape):
            raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(value.shape)}")
        if dtype == torch.bool:
            if value.dtype != torch.bool:
                raise TypeError(f"{name} must be a bool tensor, got dtype {value.dtype}")
        elif not value.dtype.is_floating_point:
            raise TypeError(f"{name} must be a floating-point tensor, got dtype {value.dtype}")
        return value.to(device=dev, dtype=dtype)

    # ------------------------------------------------------------------ model properties
    def notify_model_changed(self, what: str = "all") -> None:
        """Call after writing model arrays (friction, masses, inertia) between steps."""
        import newton

        flags = {
            "shape": newton.ModelFlags.SHAPE_PROPERTIES,
            "body": newton.ModelFlags.BODY_INERTIAL_PROPERTIES,
            "all": newton.ModelFlags.SHAPE_PROPERTIES | newton.ModelFlags.BODY_INERTIAL_PROPERTIES,
        }
        if what not in flags:
            raise ValueError(f"notify_model_changed: unknown {what!r}; expected one of {sorted(flags)}")
        self.solver.notify_model_changed(flags[what])

    @property
    def body_mass(self):
        """(N, 17) body masses [kg], writable (call notify_model_changed('body') after)."""
        return wp.to_torch(self.model.body_mass).view(self.num_worlds, self.bodies_per_world)

    @property
    def body_com(self):
        return wp.to_torch(self.model.body_com).view(self.num_worlds, self.bodies_per_world, 3)

    @property
    def body_inertia(self):
        return wp.to_torch(self.model.body_inertia).view(self.num_worlds, self.bodies_per_world, 3, 3)

    @property
    def shape_friction(self):
        """(N, shapes per world) friction of the robot's shapes; contacts use it (robot geoms carry priority)."""
        return wp.to_torch(self.model.shape_material_mu)[: self.num_worlds * self.shapes_per_world].view(
            self.num_worlds, self.shapes_per_world
        )


def main(argv=None) -> None:
    """Demo: 64 worlds hold the biped pose under PD; prints throughput and base heights."""
    import argparse
    import time

    import torch

    p = argparse.ArgumentParser(prog="python -m warp_biped.sim", description=main.__doc__)
    p.add_argument("--device", default="cpu")
    p.add_argument("--num_worlds", type=int, default=64)
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--kp", type=float, default=80.0, help="PD stiffness; Kp 20 (Table I) cannot hold a static pose")
    p.add_argument("--kd", type=float, default=1.0)
    a = p.parse_args(argv)
    try:
        check_number(a.seconds, "--seconds", 0, low_open=True)
        resolve_device(a.device, "--device")
    except ValueError as e:
        p.error(str(e))
    torch.set_num_threads(min(4, os.cpu_count() or 1))
    wp.config.log_level = wp.LOG_WARNING  # Warp 1.19: quiet was replaced by log_level
    t0 = time.perf_counter()
    sim = Simulator(SimCfg(num_worlds=a.num_worlds, device=a.device, kp=a.kp, kd=a.kd))
    sim.step()
    wp.synchronize()
    print(f"built and compiled {a.num_worlds} worlds on {sim.device} in {time.perf_counter() - t0:.1f} s")
    steps = int(a.seconds / sim.dt)
    t0 = time.perf_counter()
    for i in range(steps):
        sim.step()
        if (i + 1) % int(0.5 / sim.dt) == 0:
            z = sim.root_pose[:, 2]
            print(
                f"t={(i + 2) * sim.dt:4.1f} s  base height mean {z.mean():.3f} m  min {z.min():.3f}  max {z.max():.3f}"
            )
    wp.synchronize()
    el = time.perf_counter() - t0
    print(
        f"{steps * a.num_worlds / el:,.0f} env-steps/s, "
        f"{steps * a.num_worlds * sim.cfg.decimation / el:,.0f} physics steps/s ({a.num_worlds} worlds)"
    )


if __name__ == "__main__":
    main()
