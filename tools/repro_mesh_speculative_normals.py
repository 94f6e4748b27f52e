"""Newton only: the contacts of the A1 trunk's box hovering 3 mm above flat ground, as a plane and as a 0.1 m mesh.

Why it matters here: with SimCfg.collide_interval > 1 SolverMuJoCo reuses a contact set for the substeps between
collision passes, only recomputing each contact's distance and point from the bodies' new poses. On the plane the
set is the box's four corners. On the mesh (Newton's per-pair contact reduction) it is the mesh vertices under the
box face plus 45-degree edge contacts where a box edge runs near a grid line, and the box's corners are missing: a
box that tilts between passes sinks at its corners with nothing to hold them. A robot dropped on its back (test
setup of tests/test_env_randomization.py) then bounced at 1.5 m/s instead of 0.4 and lay 4 cm too high.
Run: python tools/repro_mesh_speculative_normals.py [--height 0.003] [--gap 0.005]
"""

from __future__ import annotations

import argparse

import numpy as np
import warp as wp


def contact_normals(ground: str, height: float, gap: float) -> np.ndarray:
    import newton

    b = newton.ModelBuilder()
    b.rigid_gap = gap
    # the A1 trunk's box; its long edges run 3 mm inside the grid lines y = +-0.1 m of the mesh below
    body = b.add_body(xform=wp.transform((0.0, 0.0, 0.057 + height), wp.quat_identity()))
    b.add_shape_box(body, hx=0.1335, hy=0.097, hz=0.057, cfg=newton.ModelBuilder.ShapeConfig(gap=gap))
    cfg = newton.ModelBuilder.ShapeConfig(gap=gap)
    if ground == "plane":
        b.add_ground_plane(cfg=cfg)
    else:
        # a flat 2 m x 2 m grid of 0.1 m cells, two triangles each, as the terrain's tiles are meshed
        k = 21
        x, y = np.meshgrid(np.linspace(-1.0, 1.0, k), np.linspace(-1.0, 1.0, k), indexing="ij")
        verts = np.stack([x.ravel(), y.ravel(), np.zeros(k * k)], 1).astype(np.float32)
        i, j = np.meshgrid(np.arange(k - 1), np.arange(k - 1), indexing="ij")
        v0 = (i * k + j).ravel()
        faces = np.concatenate([np.stack([v0, v0 + k, v0 + k + 1], 1), np.stack([v0, v0 + k + 1, v0 + 1], 1)])
        mesh = newton.Mesh(verts, faces.astype(np.int32).ravel())
        b.add_shape_mesh(body=-1, mesh=mesh, cfg=cfg)
    model = b.finalize(device="cpu")
    pipeline = newton.CollisionPipeline(model)
    contacts = pipeline.contacts()
    pipeline.collide(model.state(), contacts)
    n = int(contacts.rigid_contact_count.numpy()[0])
    c = contacts
    ok = c.rigid_contact_shape0.numpy()[:n] >= 0
    normal = c.rigid_contact_normal.numpy()[:n][ok]
    # signed distance as SolverMuJoCo computes it: along the normal between the world-space support points, less
    # each side's thickness (the box body sits at its start pose, so body frame + its translation is world space)
    body_q = model.body_q.numpy()
    shape_body = model.shape_body.numpy()
    pts, dist = [], []
    for i in np.flatnonzero(ok):
        w = []
        for side in (0, 1):
            sh = getattr(c, f"rigid_contact_shape{side}").numpy()[i]
            p = getattr(c, f"rigid_contact_point{side}").numpy()[i]
            w.append(p + body_q[shape_body[sh], :3] if shape_body[sh] >= 0 else p)
        th = c.rigid_contact_margin0.numpy()[i] + c.rigid_contact_margin1.numpy()[i]
        pts.append(w[1] if shape_body[c.rigid_contact_shape1.numpy()[i]] >= 0 else w[0])
        dist.append(float(np.dot(c.rigid_contact_normal.numpy()[i], w[1] - w[0]) - th))
    return normal, np.array(dist), np.array(pts)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--height", type=float, default=0.003, help="box bottom above the ground [m]")
    p.add_argument("--gap", type=float, default=0.005, help="contact detection gap [m]")
    a = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    for ground in ("plane", "mesh"):
        nrm, dist, pts = contact_normals(ground, a.height, a.gap)
        tilt = np.degrees(np.arccos(np.clip(np.abs(nrm[:, 2]), 0.0, 1.0)))
        print(f"{ground}: {len(nrm)} contacts (tilt from vertical [deg], distance [mm], point on the box [m])")
        for t, d, p in zip(tilt, dist, pts, strict=True):
            print(f"  {t:5.1f}  {1e3 * d:+6.2f}  {[round(float(v), 3) for v in p]}")


if __name__ == "__main__":
    main()
