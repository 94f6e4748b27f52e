"""Simulator: N A1 worlds in Newton, stepped by SolverMuJoCo (mujoco_warp), PD-controlled, graph-captured.

    sim = Simulator(SimCfg(num_worlds=64, device="cpu"))
    sim.set_targets(q_targets)         # (N, 12) torch or numpy, joint position targets [rad]
    sim.step()                          # decimation x (PD + physics), one graph launch
    sim.root_pose, sim.joint_pos, ...   # zero-copy torch views of the Warp state

Every array is allocated once in the constructor; `step()` launches a captured graph (CUDA, and Warp 1.19's CPU
graphs) and never synchronises with the host. Views stay valid for the simulator's lifetime.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import warp as wp

from warp_biped import robot
from warp_biped.checks import check_number
from warp_biped.kernels import actuation, contacts, ground_overlap
from warp_biped.kernels.heights import PLANE_GRID
from warp_biped.paths import A1_XML


@dataclass
class SimCfg:
    """Physics settings. Gains are defaults; per-world gains are writable arrays on the Simulator."""

    num_worlds: int = 64
    device: str = "cpu"
    model_file: str = str(A1_XML)
    sim_dt: float = 0.005  #: physics step [s]
    decimation: int = 4  #: physics steps per `step()` (policy at 1 / (sim_dt * decimation) = 50 Hz)
    kp: float = 20.0  #: default PD stiffness [N m / rad] (paper's Table I)
    kd: float = 0.5  #: default PD damping [N m s / rad]
    pose: str = "biped"  #: initial pose: "biped" or "quadruped"
    #: Contact detection gap [m]. Newton's default 0.1 m makes every nearby geom pair a contact candidate,
    #: which floods mujoco_warp's contact buffer (robots then fall through the floor).
    contact_gap: float = 0.005
    njmax: int = 96  #: constraint rows per world (pyramidal contacts take 4 rows each, limits 1)
    nconmax: int = 32  #: contacts per world
    solver_iterations: int = 20
    #: Friction cone. Pyramidal cones soften the normal direction as friction grows (MuJoCo regularizes each pyramid
    #: edge by ~mu^2): at the paper's top friction 2.75 the A1's feet sank 30 mm and its calves hit the ground.
    cone: str = "elliptic"
    ls_iterations: int = 20
    use_graph: bool = True  #: capture the substep loop as a graph (CUDA and CPU)
    ground_friction: float = 1.0  #: default friction of the robot's geoms (they carry priority, see a1.xml)
    terrain_mesh: tuple | None = field(default=None, repr=False)  #: (vertices (V,3), faces (F,3)) or None: plane
    #: (heights (nx, ny), origin (2,), horizontal_scale) as in `TerrainGrid` (heights[i, j] at origin + (i, j) * s):
    #: the terrain as a `newton.Heightfield` through MuJoCo's own hfield contacts instead of a mesh (no vertical
    #: walls: steps are one-cell ramps; like "mujoco" plane contacts, restitution then reaches friction too).
    #: Exclusive with terrain_mesh. See tools/bench_kernels.py terrain_options.
    terrain_heightfield: tuple | None = field(default=None, repr=False)
    #: Who finds the robot's contacts with a terrain_heightfield: "mujoco" (MuJoCo's hfield collision) or "newton"
    #: (Newton's CollisionPipeline, which culls the cells under each shape's box and collides their triangles, as
    #: for a mesh but without its BVH; feet merged as on a mesh, `merge_mesh_contacts`).
    heightfield_contacts: str = "mujoco"
    #: Narrow-phase triangle-pair budget per world on a terrain mesh. Newton's automatic estimate budgets ~2,200 per
    #: A1 world (714 MB at 4,096 worlds); robots falling on the rough grid used at most ~30 per world here.
    triangle_pairs_per_world: int = 256
    #: On a terrain mesh (or a heightfield through Newton), merge each foot sphere's near-duplicate contacts (one per
    #: nearby triangle) into its deepest one, so a foot on a flat tile meets the same ground as on a plane. Contacts
    #: whose normals differ from the deepest by more than `mesh_contact_cluster_deg` (a stair's tread and riser) stay.
    #: See kernels/contacts.py.
    merge_mesh_contacts: bool = True
    mesh_contact_cluster_deg: float = 45.0
    #: Who finds the robot's contacts with the plane: "newton" (Newton's CollisionPipeline, as on a terrain mesh) or
    #: "mujoco" (MuJoCo's own collision). MuJoCo's own contacts damp their friction rows with the contact's solref,
    #: so the randomized restitution (a normal-direction damping) also undamps friction: at e -> 1 a foot's
    #: tangential grip became an undamped spring, and policies fell 2-3x more often on the plane than on the mesh.
    #: Newton's contacts damp friction critically whatever the restitution, on every ground alike.
    plane_contacts: str = "newton"
    #: Substeps between Newton collision passes (terrain mesh, or the plane with "newton" contacts). 1: every
    #: substep. Larger reuses the contact set in between: SolverMuJoCo then recomputes each contact's distance and
    #: point from the bodies' new poses (its fast path), but contacts that begin between passes wait for the next.
    #: Measured on the CPU (N = 64, tools/bench_kernels.py terrain_options): the mesh 0.49x the plane at 1, 0.81x at
    #: 2, 0.85x at 4 (a shorter timing right after the robots landed: 0.43 -> 0.49 -> 0.56x); on one H100 at
    #: N = 16,384 the mesh's physics steps/s rose 1.50x at 2. But a box's contact set on the mesh is not its
    #: corners (as on the plane) but the mesh vertices under its face plus 45-degree edge contacts
    #: (tools/repro_mesh_speculative_normals.py), so a trunk that tilts between passes sinks at its corners: one
    #: 5 ms substep after a pass the reused set of a falling trunk held one contact at -2.3 mm where a fresh pass
    #: found four corners at -2.1 to -2.4 mm. A robot dropped on its back at restitution 0 then rebounds at 1.5 m/s
    #: instead of 0.4 (the plane at 2 also gives 0.4) and lies 4 cm too high; a wider or narrower contact_gap
    #: (0.5-25 mm) does not help. So the default stays 1.
    collide_interval: int = 1
    #: Which robot shapes collide with the ground: "all", or "feet" (the four foot spheres only; the trunk's, hips',
    #: thighs' and calves' ground contacts are then found geometrically from the height grid, each as a stand-in
    #: force in `contact_forces`, see kernels/ground_overlap.py: what terminations, the collision reward and the
    #: privileged collision flags read, while such a body passes through the ground instead of resting on it).
    #: Any such contact ends a BipedEnv episode anyway; the terrain mesh then collides 4 shapes per robot, not 17.
    terrain_contacts: str = "all"
    #: terrain_contacts "feet": a limb's ground contact is measured on the pose every substep starts from and its
    #: stand-in force enters the step's mean and peak as a solver force would (a limb that only the height grid
    #: sees passes through an edge within a substep or two); False: the pose the last substep starts from stands
    #: for the whole step (the rule of configs saved before this field), which misses such grazes
    limb_contacts_every_substep: bool = True
    #: The height grid a terrain_mesh was built from, for terrain_contacts "feet": (heights (nx, ny), origin (2,),
    #: horizontal scale, the mesh's top-sheet vertex xy (nx, ny, 2) (moved under walls, terrains/mesh.py) or None).
    terrain_grid: tuple | None = field(default=None, repr=False)

    def validate(self) -> None:
        check_number(self.num_worlds, "SimCfg.num_worlds", 1, integer=True)
        for name in ("sim_dt", "kp", "contact_gap"):
            check_number(getattr(self, name), f"SimCfg.{name}", 0, low_open=True)
        check_number(self.kd, "SimCfg.kd", 0)
        check_number(self.ground_friction, "SimCfg.ground_friction", 0)
        for name in ("decimation", "njmax", "nconmax", "solver_iterations", "ls_iterations",
                     "triangle_pairs_per_world", "collide_interval"):
            check_number(getattr(self, name), f"SimCfg.{name}", 1, integer=True)
        check_number(self.mesh_contact_cluster_deg, "SimCfg.mesh_contact_cluster_deg", 0, 90, low_open=True)
        for name in ("plane_contacts", "heightfield_contacts"):
            if getattr(self, name) not in ("newton", "mujoco"):
                raise ValueError(f"SimCfg.{name} must be 'newton' or 'mujoco', got {getattr(self, name)!r}")
        if self.terrain_contacts not in ("all", "feet"):
            raise ValueError(f"SimCfg.terrain_contacts must be 'all' or 'feet', got {self.terrain_contacts!r}")
        if not isinstance(self.limb_contacts_every_substep, (bool, np.bool_)):
            raise ValueError(f"SimCfg.limb_contacts_every_substep must be True or False, got "
                             f"{self.limb_contacts_every_substep!r}")
        if self.terrain_contacts == "feet" and self.terrain_mesh is not None and self.terrain_grid is None:
            raise ValueError("SimCfg.terrain_contacts='feet' on a terrain_mesh needs terrain_grid (the grid it was "
                             "built from: heights, origin, horizontal scale, top-sheet xy)")
        if self.terrain_grid is not None and len(self.terrain_grid) != 4:
            raise ValueError("SimCfg.terrain_grid must be (heights, origin, horizontal scale, sheet_xy or None)")
        if self.cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"SimCfg.cone must be 'elliptic' or 'pyramidal', got {self.cone!r}")
        if self.pose not in ("biped", "quadruped"):
            raise ValueError(f"SimCfg.pose must be 'biped' or 'quadruped', got {self.pose!r}")
        if self.terrain_mesh is not None and self.terrain_heightfield is not None:
            raise ValueError("SimCfg: give terrain_mesh or terrain_heightfield, not both")
        if self.terrain_heightfield is not None:
            h = np.asarray(self.terrain_heightfield[0])
            if len(self.terrain_heightfield) != 3 or h.ndim != 2 or min(h.shape) < 2:
                raise ValueError(
                    "SimCfg.terrain_heightfield must be (heights (nx, ny) with nx, ny >= 2, origin, scale)"
                )
        path = Path(self.model_file)
        if not path.is_file():
            raise FileNotFoundError(f"SimCfg.model_file {str(path)!r} does not exist")


def resolve_device(device: str) -> wp.context.Device:
    """Warp device for 'cpu', 'cuda' or 'cuda:i', with an error naming the bad value."""
    if not isinstance(device, str):
        raise ValueError(f"device must be a string like 'cpu' or 'cuda:0', got {device!r}")
    wp.init()
    if device == "cuda":
        device = "cuda:0"
    if device != "cpu" and not device.startswith("cuda:"):
        raise ValueError(f"unknown device {device!r}: expected 'cpu', 'cuda' or 'cuda:<index>'")
    try:
        return wp.get_device(device)
    except Exception as e:  # warp raises RuntimeError/ValueError depending on the failure
        avail = ", ".join(str(d) for d in wp.get_devices())
        raise ValueError(f"device {device!r} is not available (available: {avail})") from e


def _mjcf_without_actuators(path: str) -> str:
    """The MJCF text of `path` without its `<actuator>` blocks. The PD torques reach MuJoCo as generalized forces
    (`control.joint_f`), so the file's motors (kept for MuJoCo C, which drives them through `ctrl`) would only add
    their transmission, force and derivative kernels on zero controls (9 launches a physics step)."""
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    for block in root.findall("actuator"):
        root.remove(block)
    return ET.tostring(root, encoding="unicode")


def _load_robot_builder(cfg: SimCfg):
    import newton

    b = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(b)
    b.rigid_gap = cfg.contact_gap
    try:
        model_dir = os.path.dirname(os.path.abspath(cfg.model_file))
        b.add_mjcf(
            _mjcf_without_actuators(cfg.model_file),
            enable_self_collisions=False,
            path_resolver=lambda base, f: os.path.join(base or model_dir, f),
        )
    except Exception as e:
        raise ValueError(f"could not parse model file {cfg.model_file!r}: {e}") from e
    names = [lbl.rsplit("/", 1)[-1] for lbl in b.body_label]
    if tuple(names) != robot.BODY_NAMES:
        raise ValueError(f"model file {cfg.model_file!r} does not have the A1's bodies {robot.BODY_NAMES}: {names}")
    jnames = [lbl.rsplit("/", 1)[-1] for lbl in b.joint_label]
    missing = [j for j in robot.JOINT_NAMES if j not in jnames]
    if missing or len(b.joint_q) != robot.NUM_JOINT_COORDS:
        raise ValueError(f"model file {cfg.model_file!r} lacks joints {missing} or is not a floating 12-joint A1")
    pose = robot.default_root_pose(cfg.pose)
    b.joint_q[:7] = pose.tolist()
    b.joint_q[7:] = robot.default_joint_pos(cfg.pose).tolist()
    for i in range(len(b.shape_material_mu)):
        b.shape_material_mu[i] = cfg.ground_friction
    return b


def _drop_limb_collisions(b) -> list[tuple[int, int, tuple, tuple]]:
    """terrain_contacts "feet": every colliding robot shape but the foot spheres stops colliding; returns those
    shapes as (body, geo type, scale, transform) for their geometric ground contacts."""
    from newton import ShapeFlags

    dropped = []
    for i, label in enumerate(b.shape_label):
        if b.shape_body[i] < 0 or not b.shape_flags[i] & int(ShapeFlags.COLLIDE_SHAPES) or label.endswith("_foot"):
            continue
        b.shape_flags[i] &= ~int(ShapeFlags.COLLIDE_SHAPES)
        dropped.append((int(b.shape_body[i]), int(b.shape_type[i]), tuple(b.shape_scale[i]),
                        tuple(float(v) for v in b.shape_transform[i])))
    return dropped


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
        self.device = resolve_device(cfg.device)
        self.num_worlds = n = int(cfg.num_worlds)
        self.dt = cfg.sim_dt * cfg.decimation

        with wp.ScopedDevice(self.device):
            robot_builder = _load_robot_builder(cfg)
            limb_shapes = _drop_limb_collisions(robot_builder) if cfg.terrain_contacts == "feet" else []
            self.bodies_per_world = robot_builder.body_count
            self.shapes_per_world = robot_builder.shape_count
            scene = newton.ModelBuilder()
            newton.solvers.SolverMuJoCo.register_custom_attributes(scene)
            scene.rigid_gap = cfg.contact_gap
            scene.replicate(robot_builder, n)
            # the robot geoms carry priority, so contacts take their friction; MuJoCo needs mu >= 1e-5 on every geom
            ground_cfg = newton.ModelBuilder.ShapeConfig(mu=1e-3, gap=cfg.contact_gap)
            if cfg.terrain_heightfield is not None:
                heights, origin, scale = cfg.terrain_heightfield
                h = np.asarray(heights, np.float32)
                nx, ny = h.shape
                hx, hy = 0.5 * (nx - 1) * float(scale), 0.5 * (ny - 1) * float(scale)
                # MuJoCo's hfield rows run along y and columns along x: data[r, c] = heights[c, r]
                hfield = newton.Heightfield(data=np.ascontiguousarray(h.T), nrow=ny, ncol=nx, hx=hx, hy=hy)
                centre = wp.transform((float(origin[0]) + hx, float(origin[1]) + hy, 0.0), wp.quat_identity())
                scene.add_shape_heightfield(xform=centre, heightfield=hfield, cfg=ground_cfg, label="terrain")
            elif cfg.terrain_mesh is None:
                scene.add_ground_plane(cfg=ground_cfg)
            else:
                verts, faces = cfg.terrain_mesh
                mesh = newton.Mesh(np.asarray(verts, np.float32), np.asarray(faces, np.int32).reshape(-1))
                scene.add_shape_mesh(body=-1, mesh=mesh, cfg=ground_cfg, label="terrain")
            self.model = model = scene.finalize(device=self.device)
            plane = cfg.terrain_mesh is None and cfg.terrain_heightfield is None
            newton_contacts = (
                cfg.terrain_mesh is not None
                or (plane and cfg.plane_contacts == "newton")
                or (cfg.terrain_heightfield is not None and cfg.heightfield_contacts == "newton")
            )
            self.solver = newton.solvers.SolverMuJoCo(
                model,
                njmax=cfg.njmax,
                nconmax=cfg.nconmax,
                iterations=cfg.solver_iterations,
                ls_iterations=cfg.ls_iterations,
                cone=cfg.cone,
                use_mujoco_contacts=not newton_contacts,
                # the root never turns kinematic here: without this, every world carries an inactive weld whose
                # equality kernel still runs each substep
                kinematic_switchable_roots=False,
                include_sites=False,  # no MuJoCo sensor reads them; their frames would be computed each substep
            )
            # falls and piles of contacts hit the line-search limit, and a low `solver_iterations` cap is hit by
            # design (tools/solver_iterations.py counts how often): neither is an error worth a line per world and
            # substep (mujoco_warp prints them from the kernels)
            import mujoco_warp as mjw

            quiet = mjw.OverflowType.LS_ITERATIONS | mjw.OverflowType.ITERATIONS
            self.solver.mjw_model.opt.warn_overflow &= ~int(quiet)
            self.state_0, self.state_1 = model.state(), model.state()
            self.control = model.control()
            newton.eval_fk(model, model.joint_q, model.joint_qd, self.state_0)
            self._pipeline = self._merge = None
            if newton_contacts:
                self._pipeline = newton.CollisionPipeline(
                    model,
                    rigid_contact_max=n * cfg.nconmax,
                    max_triangle_pairs=max(n * cfg.triangle_pairs_per_world, 1 << 16),
                )
                self.contacts = self._pipeline.contacts()
                if cfg.merge_mesh_contacts and not plane:  # triangles: a mesh, or a heightfield through Newton
                    self._merge = contacts.MeshContactMerge(model, self.contacts, cfg.mesh_contact_cluster_deg)
            else:
                self._pipeline = None
                self.contacts = newton.Contacts(
                    self.solver.get_max_contact_count(), 0, device=self.device, requested_attributes={"force"}
                )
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
                    self._ground_grid(cfg), limb_shapes, n, self.bodies_per_world, self.device
                )

            # --- per-world actuation arrays (ours), allocated once
            self.joint_targets_wp = wp.array(np.tile(robot.default_joint_pos(cfg.pose), (n, 1)), dtype=float)
            self.kp_wp = wp.full((n, 12), float(cfg.kp), dtype=float)
            self.kd_wp = wp.full((n, 12), float(cfg.kd), dtype=float)
            self.effort_limit_wp = wp.array(np.tile(robot.EFFORT_LIMIT, (n, 1)), dtype=float)
            self.torques_wp = wp.zeros((n, 12), dtype=float)
            self.ext_wrench_wp = wp.zeros((n, 6), dtype=float)  #: world-frame wrench on the trunk COM
            self.root_vel_wp = wp.zeros((n, 6), dtype=float)
            self._reset_mask = wp.zeros(n, dtype=wp.bool)
            self._reset_root_pose = wp.zeros((n, 7), dtype=float)
            self._reset_root_vel = wp.zeros((n, 6), dtype=float)
            self._reset_joint_pos = wp.zeros((n, 12), dtype=float)
            self._reset_joint_vel = wp.zeros((n, 12), dtype=float)
        self._build_views()
        self._update_derived()
        self._graph = None
        if cfg.use_graph:
            # capture now, from the initial state: every simulator then has the same history (a capture
            # runs the substeps once eagerly, which moves solver state such as warm starts), so a run
            # restored from a checkpoint continues exactly as the original did
            self._capture()

    # ------------------------------------------------------------------ views
    def _build_views(self) -> None:
        n, nb = self.num_worlds, self.bodies_per_world
        s = self.state_0
        self._jq2 = s.joint_q.reshape((n, 19))
        self._jqd2 = s.joint_qd.reshape((n, 18))
        self._jq2_other = self.state_1.joint_q.reshape((n, 19))
        self._jqd2_other = self.state_1.joint_qd.reshape((n, 18))
        self._jf2 = self.control.joint_f.reshape((n, 18))
        t = wp.to_torch
        self.joint_q = t(self._jq2)  #: (N, 19) root pose + 12 joint positions
        self.joint_qd = t(self._jqd2)  #: (N, 18) root COM velocity (world) + 12 joint velocities
        self.root_pose = self.joint_q[:, :7]  #: (N, 7) trunk position + quaternion xyzw, world frame
        self.joint_pos = self.joint_q[:, 7:]  #: (N, 12) joint positions [rad]
        self.joint_vel = self.joint_qd[:, 6:]  #: (N, 12) joint velocities [rad/s]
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

    def body_index(self, name: str) -> int:
        """Index of a robot body within a world (0 = trunk), by name."""
        try:
            return robot.BODY_NAMES.index(name)
        except ValueError:
            raise ValueError(f"unknown body {name!r}; bodies: {robot.BODY_NAMES}") from None

    # ------------------------------------------------------------------ stepping
    def _substeps(self) -> None:
        n = self.num_worlds
        s_in, s_out = self.state_0, self.state_1
        for k in range(self.cfg.decimation):
            jq = self._jq2 if s_in is self.state_0 else self._jq2_other
            jqd = self._jqd2 if s_in is self.state_0 else self._jqd2_other
            wp.launch(
                actuation.pd_torques,
                dim=(n, 12),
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

    @staticmethod
    def _ground_grid(cfg: SimCfg) -> tuple:
        """(heights, origin, scale, sheet_xy) of the ground, for the geometric limb contacts."""
        if cfg.terrain_grid is not None:
            return cfg.terrain_grid
        if cfg.terrain_heightfield is not None:
            heights, origin, scale = cfg.terrain_heightfield
            return heights, origin, scale, None
        return (*PLANE_GRID, None)  # the plane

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
            self._substeps()
            return
        if self._graph is None:
            self._capture()
        wp.capture_launch(self._graph)

    def _capture(self) -> None:
        # one eager run first: solvers allocate lazily, and a capture must not allocate
        saved = (wp.clone(self.state_0.joint_q), wp.clone(self.state_0.joint_qd))
        self._substeps()
        wp.copy(self.state_0.joint_q, saved[0])
        wp.copy(self.state_0.joint_qd, saved[1])
        self._refresh_bodies(None)
        with wp.ScopedCapture(device=self.device) as cap:
            self._substeps()
        self._graph = cap.graph

    def set_targets(self, targets) -> None:
        """PD position targets (N, 12) [rad] (torch tensor or numpy array)."""
        self.joint_targets.copy_(self._as_tensor(targets, (self.num_worlds, 12), "targets"))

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
            "root_pose": (root_pose, (n, 7), pose),
            "root_vel": (root_vel, (n, 6), np.zeros(6)),
            "joint_pos": (joint_pos, (n, 12), robot.default_joint_pos(self.cfg.pose)),
            "joint_vel": (joint_vel, (n, 12), np.zeros(12)),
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
