"""Ground contacts of the robot's non-foot shapes found geometrically, for feet-only terrain collision.

With ``SimCfg.terrain_contacts = "feet"`` only the four foot spheres collide with the ground: the trunk, hips,
thighs and calves leave Newton's collision pipeline, whose per-shape mesh queries are most of the terrain's cost
(MuJoCo Playground's "feet only" scenes do the same). Any ground contact of those bodies ends an episode
(docs/design.md), so what the env needs from them is whether they touch, not how the ground pushes back. This module
answers that from the height grid the terrain mesh was built from:

* every non-foot shape carries sample points on its surface, in its body's frame (faces at most
  ``SAMPLE_SPACING`` apart, box edges and cylinder rims four times closer); a point below the ground at its xy
  lies inside the terrain;
* the ground is the mesh's top sheet exactly, vertical walls included: ``terrains/mesh.py`` slides a step's lower
  vertices sideways (one cell) under the higher ones, so the lookup takes the moved vertex positions and searches
  the 3 x 3 cells around the point for the triangle that covers it (a vertical wall covers nothing);
* per body the deepest sample's depth (the scan stops once one is ``STOP_DEPTH`` deep) becomes a stand-in
  contact force, ``(0, 0, stiffness * depth)`` in the Simulator's ``contact_forces`` (1e4 N/m: 0.1 mm reads as the
  1 N contact threshold), which the terminations, the collision reward and the privileged collision flags read as
  before. Foot forces stay the solver's.

The Simulator measures the depths on the pose every substep starts from and writes the stand-ins into that
substep's sensed forces, after the contact sensor's update, so they enter the step's mean and peak as the
solver's forces do (``SimCfg.limb_contacts_every_substep``; a shin that grazes a step's edge passes through it
within a substep or two, since only the feet collide; the peak is the deepest substep's). Without that flag it
measures only the pose its last substep starts from and writes that stand-in as both the step's mean and peak.
One thread per world x body; ``GroundOverlap`` holds the device arrays, allocated once, so its calls can be
graph-captured.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .heights import Ground, ground_heights_at, make_ground, walled_height, window_max

SAMPLE_SPACING = 0.02  #: m, largest gap between a shape's surface samples on its faces
#: edges (box edges, cylinder rims) get samples this much closer: a terrain edge (a stair's nose, an obstacle's
#: rim) that crosses a thin limb first reaches it at one of the limb's edges
EDGE_FRACTION = 0.25
STAND_IN_STIFFNESS = 1.0e4  #: N/m: stand-in contact force per metre of penetration
#: m: a body's scan stops at the first sample this deep (its stand-in force, 50 N, is far past any contact
#: threshold); a sunk body would otherwise look up the ground under each of its hundreds of samples
STOP_DEPTH = wp.constant(0.005)


# ------------------------------------------------------------------ surface samples (host)
def _box_surface(half: np.ndarray, d: float) -> np.ndarray:
    """Faces on a lattice at most ``d`` apart, the 12 edges at ``d * EDGE_FRACTION``."""
    axes = [np.linspace(-h, h, max(2, int(np.ceil(2 * h / d)) + 1)) for h in half]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    pts = [g[np.any(np.isclose(np.abs(g), half, rtol=0, atol=1e-9), axis=1)]]
    for a in range(3):
        t = np.linspace(-half[a], half[a], max(2, int(np.ceil(2 * half[a] / (d * EDGE_FRACTION))) + 1))
        b, c = [k for k in range(3) if k != a]
        for sb in (-1.0, 1.0):
            for sc in (-1.0, 1.0):
                e = np.zeros((len(t), 3))
                e[:, a], e[:, b], e[:, c] = t, sb * half[b], sc * half[c]
                pts.append(e)
    return np.unique(np.round(np.concatenate(pts), 9), axis=0)


def _ring(radius: float, z: float, d: float) -> np.ndarray:
    n = max(8, int(np.ceil(2 * np.pi * radius / d)))
    a = 2 * np.pi * np.arange(n) / n
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), np.full(n, z)])


def _cylinder_surface(radius: float, half_height: float, d: float) -> np.ndarray:
    """Axis z: rings along the side and concentric rings on both end discs (with their centres); the two rims
    (the edges) at ``d * EDGE_FRACTION``."""
    zs = np.linspace(-half_height, half_height, max(2, int(np.ceil(2 * half_height / d)) + 1))
    radii = np.linspace(0.0, radius, max(2, int(np.ceil(radius / d)) + 1))[1:-1]
    pts = [_ring(radius, z, d) for z in zs[1:-1]]
    pts += [_ring(radius, z, d * EDGE_FRACTION) for z in (-half_height, half_height)]
    pts += [_ring(r, z, d) for r in radii for z in (-half_height, half_height)]
    pts.append(np.array([[0.0, 0.0, -half_height], [0.0, 0.0, half_height]]))
    return np.concatenate(pts)


def _sphere_surface(radius: float, d: float, centre_offsets=((0.0, 0.0, 0.0),)) -> np.ndarray:
    """A Fibonacci lattice of about one point per d^2 of the sphere's area (at least 14), around each centre (a
    capsule: spheres along its axis; their points inside the capsule are harmless, being inside its solid too)."""
    n = max(14, int(np.ceil(4 * np.pi * radius**2 / d**2)))
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (3 - np.sqrt(5)) * k
    r = np.sqrt(1 - z * z)
    unit = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    return np.concatenate([np.asarray(c) + radius * unit for c in centre_offsets])


def shape_surface_samples(geo_type: int, scale, spacing: float = SAMPLE_SPACING) -> np.ndarray:
    """(K, 3) points on a shape's surface in its own frame, about ``spacing`` apart (Newton's conventions: box
    half extents, cylinder and capsule (radius, half height) along z, sphere radius). The A1's non-foot shapes are
    boxes and cylinders; spheres and capsules are here for other models."""
    from newton import GeoType

    s = np.asarray(scale, dtype=np.float64)
    if geo_type == GeoType.BOX:
        return _box_surface(s[:3], spacing)
    if geo_type == GeoType.CYLINDER:
        return _cylinder_surface(float(s[0]), float(s[1]), spacing)
    if geo_type == GeoType.SPHERE:
        return _sphere_surface(float(s[0]), spacing)
    if geo_type == GeoType.CAPSULE:
        r, h = float(s[0]), float(s[1])
        zs = np.linspace(-h, h, max(2, int(np.ceil(2 * h / spacing)) + 1))
        return _sphere_surface(r, spacing, [(0.0, 0.0, z) for z in zs])
    raise ValueError(f"feet-only ground contacts: shape type {GeoType(geo_type).name} has no surface samples")


def _transform_points(xform, pts: np.ndarray) -> np.ndarray:
    p = np.asarray(xform[:3], dtype=np.float64)
    x, y, z, w = (float(v) for v in xform[3:7])
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    return pts @ r.T + p


def body_samples(shapes: list[tuple[int, int, tuple, tuple]], spacing: float = SAMPLE_SPACING):
    """Sample points of the given shapes in their bodies' frames: ``shapes`` = (body, geo_type, scale,
    shape transform (px, py, pz, qx, qy, qz, qw)) per shape; returns (body index (K,) int32, point (K, 3) float32)."""
    bodies, points = [], []
    for body, geo, scale, xform in shapes:
        pts = _transform_points(xform, shape_surface_samples(geo, scale, spacing))
        bodies.append(np.full(len(pts), body, np.int32))
        points.append(pts)
    return np.concatenate(bodies), np.concatenate(points).astype(np.float32)


# ------------------------------------------------------------------ ground surface (device)
@wp.kernel
def limb_contacts(
    body_q: wp.array[wp.transform],
    body_start: wp.array[int],
    body_count: wp.array[int],
    body_radius: wp.array[float],
    sample_local: wp.array[wp.vec3],
    bodies_per_world: int,
    ground: Ground,
    block_top: wp.array2d[float],
    reach_top: wp.array2d[float],
    keep_deeper: int,
    depth: wp.array[float],
):
    """One thread per world x body: how deep a sensed body's deepest sample lies below the ground (m, 0 if none);
    ``keep_deeper`` 1 keeps the depth already stored where it is deeper (the deepest over several poses).
    A body whose samples all lie higher than any ground within their reach is skipped whole (most bodies, most
    steps); then each sample below the highest vertex near it looks up the ground."""
    w, lb = wp.tid()
    n = body_count[lb]
    if n == 0:
        return
    b = w * bodies_per_world + lb
    xf = body_q[b]
    o = wp.transform_get_translation(xf)
    nx = ground.heights.shape[0]
    ny = ground.heights.shape[1]
    origin = ground.origin
    inv_scale = ground.inv_scale
    i = wp.clamp(int(wp.floor((o[0] - origin[0]) * inv_scale)), 0, nx - 2)
    j = wp.clamp(int(wp.floor((o[1] - origin[1]) * inv_scale)), 0, ny - 2)
    deepest = wp.float32(0.0)  # a dynamic variable: the loop below updates it
    if o[2] - body_radius[lb] < reach_top[i, j]:
        s0 = body_start[lb]
        for k in range(s0, s0 + n):
            p = wp.transform_point(xf, sample_local[k])
            ci = wp.clamp(int(wp.floor((p[0] - origin[0]) * inv_scale)), 0, nx - 2)
            cj = wp.clamp(int(wp.floor((p[1] - origin[1]) * inv_scale)), 0, ny - 2)
            if p[2] < block_top[ci, cj]:
                d = walled_height(ground, p[0], p[1]) - p[2]
                deepest = wp.max(deepest, d)
                if deepest >= STOP_DEPTH:
                    break
    if keep_deeper != 0:
        deepest = wp.max(deepest, depth[b])
    depth[b] = deepest


@wp.kernel
def stand_in_forces(
    depth: wp.array[float],
    body_count: wp.array[int],
    bodies_per_world: int,
    stiffness: float,
    forces: wp.array[wp.vec3],
):
    """One thread per world x body: a sensed body's contact force becomes its stand-in, (0, 0, stiffness x depth)."""
    w, lb = wp.tid()
    if body_count[lb] > 0:
        b = w * bodies_per_world + lb
        forces[b] = wp.vec3(0.0, 0.0, stiffness * depth[b])


def block_top(heights: np.ndarray) -> np.ndarray:
    """(nx - 1, ny - 1): per cell, the highest vertex of the 4 x 4 block around it (every vertex whose triangles
    can cover the cell after a wall move of one cell)."""
    return window_max(np.asarray(heights, np.float32), -1, 2)


class GroundOverlap:
    """Geometric ground contacts of the given robot bodies' shapes (see the module docstring).

    ``grid`` = (heights (nx, ny), origin (2,), horizontal scale, sheet_xy (nx, ny, 2) or None): the height grid and
    the mesh's moved vertex positions (None: unmoved, no walls). ``shapes``: (body, geo type, scale, transform in
    the body) per shape. Bodies without shapes get no force written."""

    def __init__(self, grid, shapes, num_worlds: int, bodies_per_world: int, device,
                 stiffness: float = STAND_IN_STIFFNESS):
        heights, origin, scale, sheet = grid
        h = np.ascontiguousarray(np.asarray(heights, np.float32))
        self.device = device
        self.num_worlds = int(num_worlds)
        self.bodies_per_world = int(bodies_per_world)
        self.stiffness = float(stiffness)
        self.shapes = list(shapes)
        body, local = body_samples(self.shapes)
        order = np.argsort(body, kind="stable")
        body, local = body[order], local[order]
        count = np.bincount(body, minlength=bodies_per_world).astype(np.int32)
        start = (np.cumsum(count) - count).astype(np.int32)
        radius = np.zeros(bodies_per_world, np.float32)
        np.maximum.at(radius, body, np.linalg.norm(local, axis=1))
        # a body's samples reach at most `radius` from its origin: the cells within that, plus the 4 x 4 block
        reach = int(np.ceil(float(radius.max()) / float(scale)))
        with wp.ScopedDevice(device):
            self.ground = make_ground(h, origin, scale, sheet, device)
            self.block_top = wp.array(block_top(h), dtype=float)
            self.reach_top = wp.array(window_max(h, -1 - reach, 2 + reach), dtype=float)
            self.body_start = wp.array(start, dtype=int)
            self.body_count = wp.array(count, dtype=int)
            self.body_radius = wp.array(radius, dtype=float)
            self.sample_local = wp.array(local, dtype=wp.vec3)
            self.depth = wp.zeros(self.num_worlds * self.bodies_per_world, dtype=float)
        self.sample_body = body  # host copies, for tests and tools
        self.sample_points = local
        self.num_samples = len(body)

    def measure(self, body_q: wp.array, keep_deeper: bool = False) -> None:
        """Each sensed body's depth below the ground from the poses ``body_q`` (world x body transforms);
        ``keep_deeper``: the deeper of that and the depth the last ``measure`` left."""
        wp.launch(
            limb_contacts,
            dim=(self.num_worlds, self.bodies_per_world),
            inputs=[body_q, self.body_start, self.body_count, self.body_radius, self.sample_local,
                    self.bodies_per_world, self.ground, self.block_top, self.reach_top, int(keep_deeper)],
            outputs=[self.depth],
            device=self.device,
        )

    def write(self, forces: wp.array) -> None:
        """The last ``measure``'s stand-in forces into ``forces`` (world x body, vec3); other bodies untouched."""
        wp.launch(
            stand_in_forces,
            dim=(self.num_worlds, self.bodies_per_world),
            inputs=[self.depth, self.body_count, self.bodies_per_world, self.stiffness],
            outputs=[forces],
            device=self.device,
        )

    def __call__(self, body_q: wp.array, forces: wp.array) -> None:
        """``measure`` then ``write``."""
        self.measure(body_q)
        self.write(forces)

    def heights_at(self, xy: np.ndarray) -> np.ndarray:
        """Ground heights of the walled sheet at (M, 2) world points (host arrays in and out)."""
        pts = wp.array(np.asarray(xy, np.float32).reshape(-1, 2), dtype=wp.vec2, device=self.device)
        out = wp.zeros(len(pts), dtype=float, device=self.device)
        wp.launch(ground_heights_at, dim=len(pts), inputs=[self.ground, pts], outputs=[out], device=self.device)
        return out.numpy().copy()
