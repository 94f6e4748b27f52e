"""SimCfg, the Simulator's physics settings, and the device check every entry point shares."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import warp as wp

from warp_biped.checks import check_number
from warp_biped.paths import A1_XML


@dataclass
class SimCfg:
    """Physics settings. kp, kd: the nominal PD gains; the Simulator's per-world gains are these times a per-world
    factor (`Simulator.write_gains`, the one writer of the gain arrays)."""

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


def resolve_device(device, what: str = "device") -> wp.context.Device:
    """The Warp device for 'cpu', 'cuda' or 'cuda:<i>', checked for Warp and for torch (the views the Simulator
    hands out are torch tensors), before anything is built. A ValueError naming `what` and the value otherwise."""
    if not isinstance(device, str):
        raise ValueError(f"{what} must be a string like 'cpu' or 'cuda:0', got {device!r}")
    wp.init()
    name = "cuda:0" if device == "cuda" else device
    if name != "cpu" and not (name.startswith("cuda:") and name[5:].isdigit()):
        raise ValueError(f"{what} {device!r} is not a device: expected 'cpu', 'cuda' or 'cuda:<index>'")
    try:
        dev = wp.get_device(name)
    except Exception as e:  # warp raises RuntimeError/ValueError depending on the failure
        avail = ", ".join(str(d) for d in wp.get_devices())
        raise ValueError(f"{what} {device!r} is not available (available: {avail})") from e
    if dev.is_cuda:
        import torch

        if not torch.cuda.is_available() or torch.cuda.device_count() <= dev.ordinal:
            raise ValueError(f"{what} {device!r}: Warp has it but torch does not (a CPU-only torch build?); "
                             f"torch sees {torch.cuda.device_count()} CUDA device(s)")
    return dev
