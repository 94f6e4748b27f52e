"""Building the Simulator's Newton model, MuJoCo solver and contact pipeline from a SimCfg (construction only)."""

from __future__ import annotations

import os

import numpy as np
import warp as wp

from warp_biped import robot
from warp_biped.kernels import contacts
from warp_biped.kernels.heights import PLANE_GRID
from warp_biped.sim_cfg import SimCfg


def _mjcf_without_actuators(path: str) -> str:
    """The MJCF text of `path` without its `<actuator>` blocks. The PD torques reach MuJoCo as generalized forces
    (`control.joint_f`), so the file's motors (kept for MuJoCo C, which drives them through `ctrl`) would only add
    their transmission, force and derivative kernels on zero controls (9 launches a physics step)."""
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    for block in root.findall("actuator"):
        root.remove(block)
    return ET.tostring(root, encoding="unicode")


def load_robot_builder(cfg: SimCfg):
    """One A1 from `cfg.model_file`, checked against robot.py's bodies and joints, in the configured pose."""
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
        raise ValueError(f"model file {cfg.model_file!r} lacks joints {missing} or is not a floating "
                         f"{robot.NUM_JOINTS}-joint A1")
    pose = robot.default_root_pose(cfg.pose)
    b.joint_q[: robot.ROOT_COORDS] = pose.tolist()
    b.joint_q[robot.ROOT_COORDS :] = robot.default_joint_pos(cfg.pose).tolist()
    for i in range(len(b.shape_material_mu)):
        b.shape_material_mu[i] = cfg.ground_friction
    return b


def drop_limb_collisions(b) -> list[tuple[int, int, tuple, tuple]]:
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


def add_ground(scene, cfg: SimCfg) -> None:
    """The plane, the terrain heightfield or the terrain mesh, as `cfg` asks."""
    import newton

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


def is_plane(cfg: SimCfg) -> bool:
    return cfg.terrain_mesh is None and cfg.terrain_heightfield is None


def uses_newton_contacts(cfg: SimCfg) -> bool:
    """Whether Newton's CollisionPipeline (not MuJoCo's own collision) finds the robot's ground contacts."""
    return (
        cfg.terrain_mesh is not None
        or (is_plane(cfg) and cfg.plane_contacts == "newton")
        or (cfg.terrain_heightfield is not None and cfg.heightfield_contacts == "newton")
    )


def make_solver(model, cfg: SimCfg):
    import mujoco_warp as mjw
    import newton

    solver = newton.solvers.SolverMuJoCo(
        model,
        njmax=cfg.njmax,
        nconmax=cfg.nconmax,
        iterations=cfg.solver_iterations,
        ls_iterations=cfg.ls_iterations,
        cone=cfg.cone,
        use_mujoco_contacts=not uses_newton_contacts(cfg),
        # the root never turns kinematic here: without this, every world carries an inactive weld whose
        # equality kernel still runs each substep
        kinematic_switchable_roots=False,
        include_sites=False,  # no MuJoCo sensor reads them; their frames would be computed each substep
    )
    # falls and piles of contacts hit the line-search limit, and a low `solver_iterations` cap is hit by
    # design (tools/solver_iterations.py counts how often): neither is an error worth a line per world and
    # substep (mujoco_warp prints them from the kernels)
    quiet = mjw.OverflowType.LS_ITERATIONS | mjw.OverflowType.ITERATIONS
    solver.mjw_model.opt.warn_overflow &= ~int(quiet)
    return solver


def make_contacts(model, solver, cfg: SimCfg, num_worlds: int, device):
    """(collision pipeline or None, contacts, foot-contact merge or None) for the ground `cfg` names."""
    import newton

    if not uses_newton_contacts(cfg):
        found = newton.Contacts(solver.get_max_contact_count(), 0, device=device, requested_attributes={"force"})
        return None, found, None
    pipeline = newton.CollisionPipeline(
        model,
        rigid_contact_max=num_worlds * cfg.nconmax,
        max_triangle_pairs=max(num_worlds * cfg.triangle_pairs_per_world, 1 << 16),
    )
    found = pipeline.contacts()
    merge = None
    if cfg.merge_mesh_contacts and not is_plane(cfg):  # triangles: a mesh, or a heightfield through Newton
        merge = contacts.MeshContactMerge(model, found, cfg.mesh_contact_cluster_deg)
    return pipeline, found, merge


def ground_grid(cfg: SimCfg) -> tuple:
    """(heights, origin, scale, sheet_xy) of the ground, for the geometric limb contacts."""
    if cfg.terrain_grid is not None:
        return cfg.terrain_grid
    if cfg.terrain_heightfield is not None:
        heights, origin, scale = cfg.terrain_heightfield
        return heights, origin, scale, None
    return (*PLANE_GRID, None)  # the plane
