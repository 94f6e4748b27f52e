"""Terrain-mesh contact merging (kernels/contacts.py): a foot on a flat mesh meets the same ground as on a plane.

Foot-sized spheres (r 2 cm, translation-only) are dropped sliding (0.3 m/s, as a foot lands) on a flat triangle
mesh (0.1 m cells split along a diagonal) at a cell's interior, on a diagonal edge and on a vertex, and on a plane,
through the Newton CollisionPipeline + SolverMuJoCo path the Simulator uses. Unmerged, the spheres that cross edges
and vertices get one penetrating contact per nearby triangle at times; merged, every touching sphere has exactly
one, and all land, slide and stop as on the plane.
A sphere in a stair's inner corner keeps both its tread and its riser contact and does not enter the riser.

Contact forces over a policy step (Simulator.contact_forces: the mean over its 4 substeps, contact_forces_max: the
peak): an A1 flies over thin posts or a ledge on a mesh, so that a body touches in chosen substeps only; the same
motion stepped one substep per step gives each substep's forces (the truth the 4-substep step must fold).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp
from warp_biped.kernels.contacts import MeshContactMerge
from warp_biped.kernels.randomization import CONTACT_STIFFNESS

from warp_biped import robot
from warp_biped.sim import SimCfg, Simulator

R = 0.02  # a1.xml foot radius [m]
DT = 0.005
CELL = 0.1
# interior of a cell, on a diagonal (the shared edge of its two triangles), on a grid vertex (six triangles)
SPOTS = {"interior": (0.327, 0.271), "edge": (0.35, 0.35), "vertex": (0.4, 0.3)}


def flat_mesh(n: int = 10, cell: float = CELL):
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    v = np.stack([i.ravel() * cell, j.ravel() * cell, np.zeros(i.size)], -1).astype(np.float32)
    a = (i[:-1, :-1] * (n + 1) + j[:-1, :-1]).ravel()
    b, c, d = a + (n + 1), a + (n + 1) + 1, a + 1
    f = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)]).astype(np.int32)  # diagonal a-c
    return v, f


def corner_mesh():
    """A floor at z = 0 for x < 0.5, a 0.1 m riser at x = 0.5, a tread at z = 0.1 beyond it (y in [0, 1])."""
    v = np.array([[0, 0, 0], [0.5, 0, 0], [0.5, 1, 0], [0, 1, 0], [0.5, 0, 0.1], [0.5, 1, 0.1], [1, 0, 0.1],
                  [1, 1, 0.1]], np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2], [4, 6, 7], [4, 7, 5]], np.int32)
    return v, f


def drop(ground, starts, merge: bool, seconds: float = 1.0, vel=None):
    """Spheres at `starts` (k, 3) over `ground` ("plane" or (verts, faces)); returns z (steps, k), x (steps, k) and
    penetrating contacts per sphere at every step (steps, k)."""
    import newton

    b = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(b)
    b.rigid_gap = 0.005
    cfg = newton.ModelBuilder.ShapeConfig(mu=1.0, gap=0.005, density=2.0e5)  # 6.7 kg: about an A1 foot's load
    axis = newton.ModelBuilder.JointDofConfig
    for x, y, z in starts:
        start = wp.transform((float(x), float(y), float(z)), wp.quat_identity())
        body = b.add_link(xform=start)
        b.add_shape_sphere(body, radius=R, cfg=cfg)
        j = b.add_joint_d6(-1, body, parent_xform=start,
                           linear_axes=[axis(axis=(1, 0, 0)), axis(axis=(0, 1, 0)), axis(axis=(0, 0, 1))])
        b.add_articulation([j])
    if ground == "plane":
        b.add_ground_plane(cfg=cfg)
    else:
        v, f = ground
        b.add_shape_mesh(body=-1, mesh=newton.Mesh(v, f.reshape(-1)), cfg=cfg)
    model = b.finalize(device="cpu")
    k = len(starts)
    solver = newton.solvers.SolverMuJoCo(model, njmax=32 * k, nconmax=8 * k, use_mujoco_contacts=False)
    s0, s1, ctrl = model.state(), model.state(), model.control()
    if vel is not None:
        qd = model.joint_qd.numpy().reshape(k, 3)
        qd[:] = vel
        s0.joint_qd.assign(qd.ravel())
    newton.eval_fk(model, model.joint_q, model.joint_qd, s0)
    pipe = newton.CollisionPipeline(model, rigid_contact_max=16 * k)
    contacts = pipe.contacts()
    merger = MeshContactMerge(model, contacts) if merge else None
    sphere_shape = np.array([model.shape_body.numpy()[s] >= 0 for s in range(model.shape_count)])
    zs, xs, counts = [], [], []
    for _ in range(int(round(seconds / DT))):
        pipe.collide(s0, contacts)
        if merger is not None:
            merger(s0)
        counts.append(_penetrating_per_body(model, contacts, s0, sphere_shape, k))
        solver.step(s0, s1, ctrl, contacts, DT)
        s0, s1 = s1, s0
        q = s0.body_q.numpy()
        zs.append(q[:, 2].copy())
        xs.append(q[:, 0].copy())
    return np.array(zs), np.array(xs), np.array(counts)


def _penetrating_per_body(model, contacts, state, sphere_shape, k):
    """Live contacts (shape >= 0) with negative separation, per sphere body (numpy, for the test's eyes only)."""
    n = int(contacts.rigid_contact_count.numpy()[0])
    s0 = contacts.rigid_contact_shape0.numpy()[:n]
    s1 = contacts.rigid_contact_shape1.numpy()[:n]
    live = s0 >= 0
    s0, s1 = s0[live], s1[live]
    p0 = contacts.rigid_contact_point0.numpy()[:n][live]
    p1 = contacts.rigid_contact_point1.numpy()[:n][live]
    nrm = contacts.rigid_contact_normal.numpy()[:n][live]
    m = (contacts.rigid_contact_margin0.numpy()[:n] + contacts.rigid_contact_margin1.numpy()[:n])[live]
    sb = model.shape_body.numpy()
    q = state.body_q.numpy()

    def world(shape, p):
        body = sb[shape]
        if body < 0:
            return p
        pos, quat = q[body, :3], q[body, 3:]  # translation-only bodies: quaternion stays identity
        assert np.allclose(quat, [0, 0, 0, 1], atol=1e-6)
        return p + pos

    out = np.zeros(k, int)
    for a, b, pa, pb, nn, mm in zip(s0, s1, p0, p1, nrm, m, strict=True):
        sep = np.dot(nn, world(b, pb) - world(a, pa)) - mm
        sphere = a if sphere_shape[a] else b
        if sep < 0:
            out[sb[sphere]] += 1
    return out


@pytest.fixture(scope="module")
def flat_drops():
    starts = np.array([[x, y, R + 0.01] for x, y in SPOTS.values()])  # dropped from 1 cm
    mesh, vel = flat_mesh(), (0.3, 0.1, 0.0)
    return {
        "plane": drop("plane", starts, merge=False, vel=vel),
        "mesh": drop(mesh, starts, merge=False, vel=vel),
        "merged": drop(mesh, starts, merge=True, vel=vel),
    }


def test_unmerged_mesh_has_duplicate_contacts(flat_drops):
    """The scene does exercise the problem: crossing edges and vertices, a sphere presses into several triangles."""
    _, _, c = flat_drops["mesh"]
    assert (c[:, 1] >= 2).sum() >= 3, f"edge sphere: {np.unique(c[:, 1])} contacts"
    assert (c[:, 2] >= 2).sum() >= 3, f"vertex sphere: {np.unique(c[:, 2])} contacts"


def test_merged_mesh_has_one_contact_per_sphere(flat_drops):
    _, _, c = flat_drops["merged"]
    assert c.max() == 1, f"contacts per sphere: {np.unique(c)}"
    assert (c[-100:] == 1).all(), "a sphere lost its contact while resting"


@pytest.mark.parametrize("spot", list(SPOTS))
def test_merged_mesh_falls_and_rests_like_the_plane(flat_drops, spot):
    """z(t) and x(t) of landing, sliding and rest, wherever the sphere lands on the triangulation, are the plane's."""
    i = list(SPOTS).index(spot)
    z_plane, x_plane, _ = flat_drops["plane"]
    z, x, _ = flat_drops["merged"]
    assert np.abs(z[:, i] - z_plane[:, i]).max() < 2e-4, f"{spot}: z differs by {np.abs(z - z_plane).max():.2e} m"
    assert np.abs(x[:, i] - x_plane[:, i]).max() < 2e-4, f"{spot}: drifted {np.abs(x - x_plane).max():.2e} m"


def test_stair_corner_keeps_tread_and_riser_contacts():
    """Both real contacts of an inner corner stay (their normals are 90 deg apart), and a sphere driven into the
    riser at 0.5 m/s stops at it."""
    start = np.array([[0.5 - R + 0.001, 0.5, R - 0.001]])  # 1 mm into the tread and the riser
    _, x, c = drop(corner_mesh(), start, merge=True, seconds=0.5, vel=(0.5, 0.0, 0.0))
    assert c[0, 0] == 2, f"{c[0, 0]} contacts in the corner"
    assert x[:, 0].max() < 0.5 - R + 0.003, f"entered the riser: x = {x[:, 0].max():.4f}"


def test_cluster_angle_is_validated():
    import newton

    b = newton.ModelBuilder()
    b.add_ground_plane()
    model = b.finalize(device="cpu")
    with pytest.raises(ValueError, match="cluster_deg"):
        MeshContactMerge(model, newton.CollisionPipeline(model).contacts(), cluster_deg=120.0)


def _standing_sway(damping: float, **sim_kw) -> float:
    """RMS horizontal trunk speed [m/s] of the A1 standing (quadruped pose, Kp 80) over its second second, with the
    robot's contacts at the randomization's stiffness and the given normal damping (direct solref)."""
    sim = Simulator(SimCfg(num_worlds=1, pose="quadruped", kp=80.0, kd=1.0, **sim_kw))
    m, k = sim.model, sim.shapes_per_world
    solref = m.mujoco.solref.numpy()
    solref[:k] = (-CONTACT_STIFFNESS, -damping)
    m.mujoco.solref.assign(solref)
    mode = m.mujoco.solref_mode.numpy()
    mode[:k] = 1  # direct solref, as the env writes it
    m.mujoco.solref_mode.assign(mode)
    sim.notify_model_changed("shape")
    v = []
    for step in range(100):
        sim.step()
        if step >= 50:
            v.append(sim.root_vel.numpy()[0, :2].copy())
    return float(np.sqrt((np.array(v) ** 2).sum(-1).mean()))


@pytest.mark.parametrize("ground", ["plane", "mesh"])
def test_full_restitution_does_not_shake_a_standing_robot(ground):
    """Restitution sets the damping of the contact's normal direction only. With e = 1 (no normal damping) the
    standing A1 sways no more than with e = 0. (MuJoCo's own plane contacts damp their friction rows with the same
    solref: there e = 1 made the trunk sway at 0.27 m/s against 0.011 m/s, measured; SimCfg.plane_contacts.)"""
    flat = (np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], np.float32), np.array([[0, 1, 2], [0, 2, 3]]))
    kw = {} if ground == "plane" else {"terrain_mesh": flat}
    critical = 2.0 * np.sqrt(CONTACT_STIFFNESS)  # e = 0
    damped, undamped = _standing_sway(critical, **kw), _standing_sway(0.0, **kw)
    assert undamped < 2.0 * damped + 0.005, f"{ground}: sway {undamped:.4f} m/s at e = 1, {damped:.4f} at e = 0"
    assert damped < 0.03, f"{ground}: the robot does not stand still ({damped:.4f} m/s)"


# ------------------------------------------------------------------ contact forces over a policy step
RR_FOOT, RL_FOOT, FR_CALF = 12, 16, 3  # body indices within a world


def _box(lo, hi):
    """Closed box mesh (vertices, faces wound outwards) between corners lo and hi."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], np.float32)
    f = np.array([[4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6],
                  [3, 0, 4], [3, 4, 7], [0, 2, 1], [0, 3, 2]], np.int32)
    return v, f


def _ground_with(boxes):
    """A 6 m floor at z = 0 with the given boxes ((lo, hi) corners) standing on it, as one mesh."""
    parts = [(np.array([[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]], np.float32), np.array([[0, 1, 2], [0, 2, 3]]))]
    parts += [_box(lo, hi) for lo, hi in boxes]
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    return (np.concatenate([v for v, _ in parts]).astype(np.float32),
            np.concatenate([f + o for (_, f), o in zip(parts, offsets)]).astype(np.int32))


def _flying(mesh, root, jp, vel, decimation=4, use_graph=False, friction=None, heavy_trunk=None, **kw):
    """One A1 at `root` with joints `jp` (held by PD), moving at `vel` (trunk origin, world); `friction` for every
    robot shape; `heavy_trunk`: the trunk's mass and inertia times this, and its whole weight carried by an
    external force, so that the trunk flies straight and the legs do not act on each other through it."""
    sim = Simulator(SimCfg(num_worlds=1, device="cpu", decimation=decimation, use_graph=use_graph,
                           terrain_mesh=mesh, **kw))
    if friction is not None:
        sim.shape_friction.fill_(friction)
    if heavy_trunk is not None:
        m = sim.model
        sim.body_mass[0, 0] *= heavy_trunk
        sim.body_inertia[0, 0] *= heavy_trunk
        wp.to_torch(m.body_inv_mass)[0] /= heavy_trunk
        wp.to_torch(m.body_inv_inertia)[0] /= heavy_trunk
        sim.ext_wrench[0, 2] = float(sim.body_mass[0].sum()) * 9.81
    sim.notify_model_changed("all")
    sim.set_targets(torch.from_numpy(jp[None]))
    sim.reset(torch.ones(1, dtype=torch.bool), root_pose=torch.from_numpy(root[None]),
              root_vel=torch.from_numpy(np.asarray(vel, np.float32)[None]), joint_pos=torch.from_numpy(jp[None]),
              joint_vel=torch.zeros(1, 12))
    return sim


def _readings(sim, steps):
    """Per step: (mean, peak, last substep's) forces of the world's 17 bodies, (steps, 17, 3) each."""
    out = []
    for _ in range(steps):
        sim.step()
        last = wp.to_torch(sim.contact_sensor.total_force).view(1, -1, 3)  # holds the step's last substep
        out.append([sim.contact_forces[0].numpy().copy(), sim.contact_forces_max[0].numpy().copy(),
                    last[0].numpy().copy()])
    return [np.array(x) for x in zip(*out)]


def _box_corners_world(sim, body):
    """World corners of the box shapes on a body of world 0 (from the model's shape arrays and the body pose)."""
    import newton

    m = sim.model
    corners = []
    q = sim.body_q[0, body].numpy().astype(np.float64)
    for s in np.nonzero(m.shape_body.numpy() == body)[0]:
        if m.shape_type.numpy()[s] != int(newton.GeoType.BOX):
            continue
        half = m.shape_scale.numpy()[s].astype(np.float64)
        x = m.shape_transform.numpy()[s].astype(np.float64)
        local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
        corners.append(_apply(q, _apply(x, local)))
    return np.concatenate(corners)


def _apply(xform, p):
    """(x, y, z, qx, qy, qz, qw) applied to points (k, 3)."""
    u, w = xform[3:6], xform[6]
    t = 2.0 * np.cross(u, p)
    return xform[:3] + p + w * t + np.cross(u, t)


def test_a_foot_strike_inside_substep_two_enters_the_step_mean():
    """The biped flies at 3 m/s over a 4 mm post whose top the rear-right foot dips 1 mm into at the start of
    substep 2 only (the foot passes 15 mm per substep). Each substep's forces, stepped one substep at a time, are
    [0, F, 0, 0]; one 4-substep step (graph-captured) reports F / 4 as its mean and F as its peak; the last
    substep's reading, what the step used to report, is 0."""
    jp = robot.default_joint_pos("biped").astype(np.float32)
    root = robot.default_root_pose("biped").astype(np.float32).copy()
    foot = robot.foot_positions_world(root[:3], root[3:], jp)[2]  # rear right
    vx, top, pen, dt = 3.0, 0.1, 0.001, 0.005
    root[2] += top - pen + R - foot[2]
    x = foot[0] + vx * dt  # under the foot where substep 2 starts
    mesh = _ground_with([((x - 0.002, foot[1] - 0.02, 0.0), (x + 0.002, foot[1] + 0.02, top))])
    vel = (vx, 0, 0, 0, 0, 0)
    truth = _readings(_flying(mesh, root, jp, vel, decimation=1), 4)[0]  # (4 substeps, 17, 3)
    mean, peak, last = (r[0] for r in _readings(_flying(mesh, root, jp, vel, use_graph=True), 1))
    fz = truth[:, RR_FOOT, 2]
    assert fz[1] > 50.0 and fz[[0, 2, 3]].max() == 0.0, fz  # the strike lies inside substep 2 alone
    assert np.delete(truth, RR_FOOT, axis=1).max() == 0.0 and np.delete(truth, RR_FOOT, axis=1).min() == 0.0
    np.testing.assert_allclose(mean, truth.mean(0), rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(peak[RR_FOOT], truth[1, RR_FOOT], rtol=1e-3, atol=1e-3)
    assert mean[RR_FOOT, 2] > 10.0 and last[RR_FOOT, 2] == 0.0


def test_mirrored_gait_has_no_rear_foot_asymmetry():
    """A mirrored gait reduced to its footfalls: the rear feet pass at 3 m/s over two rows of posts, the right
    row the left's mirror image shifted by half its spacing, so every left footfall falls inside substep 2 of a
    step and the right one 1.5 steps later, inside substep 4. The trunk is made heavy and carried by an external
    force, so neither leg acts on the other through it: the right foot's forces are the left's, delayed. Eval's
    asymmetry (TrackingRecorder over the per-step means) is 0 within 1 %; the last-substep reading of the same run
    never sees a left footfall (-200 %)."""
    from warp_biped.evaluation import metrics

    jp = robot.default_joint_pos("biped").astype(np.float32)
    root = robot.default_root_pose("biped").astype(np.float32).copy()
    root[2] += 0.3
    vx, dt, pen, settle, posts = 3.0, 0.005, 0.003, 15, 6
    kw = dict(vel=(vx, 0, 0, 0, 0, 0), friction=0.01, heavy_trunk=1e4, kp=80.0, kd=2.0)
    probe = _flying(None, root, jp, **kw)  # the same flight without posts: where the feet are after settling
    for _ in range(settle):
        probe.step()
    feet = probe.body_q[0, [RL_FOOT, RR_FOOT], :3].numpy().astype(np.float64)
    feet_v = probe.body_qd[0, [RL_FOOT, RR_FOOT], 0].numpy().astype(np.float64)
    boxes = []
    for k in range(posts):
        for side, later in ((0, 0), (1, 6)):  # the right foot's post 6 substeps (1.5 steps) after the left's
            j = 4 * (1 + 3 * k) + 1 + later  # substeps after the settling steps: substep 2 (left) or 4 (right)
            x = feet[side, 0] + feet_v[side] * dt * j
            top = feet[side, 2] - R + pen
            boxes.append(((x - 0.002, feet[side, 1] - 0.02, 0.0), (x + 0.002, feet[side, 1] + 0.02, top)))
    sim = _flying(_ground_with(boxes), root, jp, use_graph=True, **kw)
    rec = {name: metrics.TrackingRecorder(1) for name in ("mean", "last")}
    counts = np.zeros((2, 2), int)  # footfalls per side (RL, RR) seen in the step mean, in the last substep
    for _ in range(settle + 3 * posts + 3):
        sim.step()
        last = wp.to_torch(sim.contact_sensor.total_force).view(1, -1, 3)
        for name, f in (("mean", sim.contact_forces), ("last", last)):
            rec[name].update(torch.zeros(1), torch.ones(1), torch.zeros(1), rear_fz=f[:, [RL_FOOT, RR_FOOT], 2])
        counts[:, 0] += (sim.contact_forces[0, [RL_FOOT, RR_FOOT], 2] > 0.5).numpy()
        counts[:, 1] += (last[0, [RL_FOOT, RR_FOOT], 2] > 0.5).numpy()
    assert (counts[:, 0] == posts).all(), counts  # every footfall of both feet, one step each
    mean = rec["mean"].fz_summary(slice(None))
    assert mean["mean_fz_rl"] > 0.1, mean  # six footfalls of ~2.6 N (their step means) over 36 steps
    assert abs(mean["asymmetry_pct"]) < 1.0, mean
    assert counts[0, 1] == 0 and counts[1, 1] == posts, counts
    assert rec["last"].fz_summary(slice(None))["asymmetry_pct"] == pytest.approx(-200.0)
    assert sim.contact_forces_max[0, [i for i in range(17) if i not in (RL_FOOT, RR_FOOT)]].abs().max() == 0


def test_all_shapes_termination_catches_a_limb_touching_in_substeps_one_to_three():
    """Every shape colliding (SimCfg.terrain_contacts "all"): the quadruped's front-right knee (calf folded) slides
    at 2 m/s, 1 mm deep, over the top of a slippery ledge whose edge it passes between substeps 3 and 4. Stepped
    one substep at a time, the calf carries force in substeps 1-3 and none in 4. One 4-substep step's peak ends the
    episode by contact (the termination kernel on the array the env passes it), and eval's falls by body name
    the calf; the last substep's forces, what the termination used to read, would not."""
    from types import SimpleNamespace

    from warp_biped.kernels import terminations as T

    from warp_biped.config import EnvCfg
    from warp_biped.evaluation.protocol import forbidden_contacts

    jp = np.array([0.0, 0.0, -2.69] + [0.0, 1.0, -2.69] * 3, np.float32)  # FR thigh down, every calf folded
    root = robot.default_root_pose("quadruped").astype(np.float32).copy()
    root[2] = 1.0
    probe = _flying(None, root, jp, (0, 0, 0, 0, 0, 0), decimation=1)
    calf = _box_corners_world(probe, FR_CALF)
    low = calf[calf[:, 2].argmin()]  # the calf's corner at the knee: the robot's lowest point (the truth checks)
    vx, pen = 2.0, 0.001
    ledge = ((0.10, -0.18, 0.0), (low[0] + 0.025, -0.10, low[2] + pen))  # edge 25 mm ahead: 10 mm per substep
    mesh = _ground_with([ledge])
    kw = dict(vel=(vx, 0, 0, 0, 0, 0), friction=0.01)
    truth = _readings(_flying(mesh, root, jp, decimation=1, **kw), 4)[0]
    peak_step = _flying(mesh, root, jp, use_graph=True, **kw)
    mean, peak, last = (r[0] for r in _readings(peak_step, 1))
    f = np.linalg.norm(truth[:, FR_CALF], axis=-1)
    assert f[:3].min() > 5.0 and f[3] == 0.0, f  # touches in substeps 1-3 only
    assert np.delete(truth, FR_CALF, axis=1).max() == 0.0 and np.delete(truth, FR_CALF, axis=1).min() == 0.0
    np.testing.assert_allclose(np.linalg.norm(peak[FR_CALF]), f.max(), rtol=1e-3)
    np.testing.assert_allclose(mean, truth.mean(0), rtol=1e-3, atol=1e-3)

    def terminated(forces) -> int:
        out = [wp.zeros(1, dtype=int) for _ in range(2)]
        done, cause = wp.zeros(1, dtype=wp.bool), wp.zeros(1, dtype=int)
        wp.launch(T.terminations, dim=1, inputs=[
            wp.array(forces.reshape(-1, 3), dtype=wp.vec3), wp.full(1, 0.5, dtype=float),
            wp.array(np.array([[0.0, 0.0, -1.0]], np.float32), dtype=wp.vec3), wp.zeros(1, dtype=int), 1000,
            1.0, wp.full(1, 1.0, dtype=float), 0.25, 1.0], outputs=[*out, done, cause])
        return int(out[0].numpy()[0]), int(cause.numpy()[0])

    assert terminated(peak_step.contact_force_peak_wp.numpy()) == (1, int(T.CAUSE_CONTACT))
    assert terminated(last) == (0, 0)
    names, touching = forbidden_contacts(SimpleNamespace(num_envs=1, cfg=EnvCfg(), sim=peak_step))
    assert [n for n, t in zip(names, touching()[0].tolist()) if t] == ["FR_calf"]
