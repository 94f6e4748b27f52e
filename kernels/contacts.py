"""Merging of a robot shape's duplicate contacts with the static terrain mesh, between collision and the solver.

Newton's narrow phase collides a primitive with a mesh triangle by triangle. A foot sphere that presses into a flat
tile near a triangle edge therefore gets one contact per nearby triangle: the one below it, plus contacts at the
shared edges whose normals tilt by up to ~40 degrees and that also penetrate. MuJoCo then pushes back through each
of them, so the foot meets a stiffer, more damped ground on the mesh than on a plane, and one that depends on where
it lands on the triangulation (2.4 contacts per touching foot while walking, measured; exactly 1 on a plane).

Per sphere (the feet), the deepest contact with the static terrain is kept, together with any contact whose normal
differs from it by more than the cluster angle (the tread and the riser of a stair corner are two real contacts).
Only spheres: a box or capsule lying on a face has several real contacts with one normal (a manifold at its
corners), and merging those let a dropped robot's calves and trunk bounce (tested).
The others are switched off by writing shape -1, which SolverMuJoCo skips. Three passes, one thread per shape or
per contact slot; `MeshContactMerge` holds the scratch arrays, allocated once.

`accumulate_step_forces` folds each substep's per-body contact forces into the policy step's mean and peak (the
Simulator's `contact_forces` / `contact_forces_max`), one thread per body, no host read: a graph can hold it.
"""

import math

import newton
import warp as wp

NO_CONTACT = 1.0e9  # "no contact yet" separation [m], larger than any real one


@wp.func
def _slot_sphere(
    tid: int,
    count: wp.array[wp.int32],
    shape0: wp.array[wp.int32],
    shape1: wp.array[wp.int32],
    shape_body: wp.array[int],
    mergeable: wp.array[wp.int32],
) -> int:
    """The mergeable shape (a sphere on a body) of contact slot `tid` if it is a live contact with a static shape,
    else -1 (a slot past the count, a switched-off contact, any other pair)."""
    if tid >= count[0]:
        return -1
    a = shape0[tid]
    b = shape1[tid]
    if a < 0 or b < 0:
        return -1
    ba = shape_body[a]
    bb = shape_body[b]
    if ba >= 0 and bb < 0 and mergeable[a] != 0:
        return a
    if bb >= 0 and ba < 0 and mergeable[b] != 0:
        return b
    return -1


@wp.func
def _separation(
    tid: int,
    body_q: wp.array[wp.transform],
    shape_body: wp.array[int],
    shape0: wp.array[wp.int32],
    shape1: wp.array[wp.int32],
    point0: wp.array[wp.vec3],
    point1: wp.array[wp.vec3],
    normal: wp.array[wp.vec3],
    margin0: wp.array[wp.float32],
    margin1: wp.array[wp.float32],
) -> float:
    """Signed distance between the contact's effective surfaces (negative = penetration), as the solver sees it."""
    xa = wp.transform_identity()
    xb = wp.transform_identity()
    ba = shape_body[shape0[tid]]
    bb = shape_body[shape1[tid]]
    if ba >= 0:
        xa = body_q[ba]
    if bb >= 0:
        xb = body_q[bb]
    pa = wp.transform_point(xa, point0[tid])
    pb = wp.transform_point(xb, point1[tid])
    return wp.dot(normal[tid], pb - pa) - (margin0[tid] + margin1[tid])


@wp.kernel
def clear_best(best_sep: wp.array[float], best_idx: wp.array[wp.int32], dropped: wp.array[wp.int32]):
    s = wp.tid()
    best_sep[s] = NO_CONTACT
    best_idx[s] = -1
    if s == 0:
        dropped[0] = 0


@wp.kernel
def find_deepest(
    count: wp.array[wp.int32],
    body_q: wp.array[wp.transform],
    shape_body: wp.array[int],
    mergeable: wp.array[wp.int32],
    shape0: wp.array[wp.int32],
    shape1: wp.array[wp.int32],
    point0: wp.array[wp.vec3],
    point1: wp.array[wp.vec3],
    normal: wp.array[wp.vec3],
    margin0: wp.array[wp.float32],
    margin1: wp.array[wp.float32],
    owner: wp.array[wp.int32],
    sep: wp.array[float],
    best_sep: wp.array[float],
):
    """Per slot, its mergeable sphere (`owner`, -1 for any other slot) and separation; per sphere, the smallest
    separation of its terrain contacts (atomic min: order-independent). The later passes read `owner` only."""
    tid = wp.tid()
    s = _slot_sphere(tid, count, shape0, shape1, shape_body, mergeable)
    owner[tid] = s
    if s < 0:
        return
    d = _separation(tid, body_q, shape_body, shape0, shape1, point0, point1, normal, margin0, margin1)
    sep[tid] = d
    wp.atomic_min(best_sep, s, d)


@wp.kernel
def pick_deepest(
    owner: wp.array[wp.int32],
    sep: wp.array[float],
    best_sep: wp.array[float],
    best_idx: wp.array[wp.int32],
):
    """The contact slot that holds the deepest separation; ties go to the highest slot, so the pick is
    deterministic whatever order the threads run in."""
    tid = wp.tid()
    s = owner[tid]
    if s >= 0 and sep[tid] == best_sep[s]:
        wp.atomic_max(best_idx, s, tid)


@wp.kernel
def drop_duplicates(
    owner: wp.array[wp.int32],
    normal: wp.array[wp.vec3],
    best_idx: wp.array[wp.int32],
    cos_cluster: float,
    shape0: wp.array[wp.int32],
    shape1: wp.array[wp.int32],
    dropped: wp.array[wp.int32],
):
    """Switches off a sphere's terrain contacts whose normal lies within the cluster angle of its deepest one.

    A thread reads shape0 of its own slot and of the deepest slot; the deepest slot is never written, and a slot is
    written only by its own thread, so no thread sees a half-updated pair."""
    tid = wp.tid()
    s = owner[tid]
    if s < 0:
        return
    k = best_idx[s]
    if k == tid:
        return
    # normals point from shape 0 to shape 1; compare them both pointing away from the terrain
    n_t = normal[tid]
    if shape0[tid] == s:
        n_t = -n_t
    n_k = normal[k]
    if shape0[k] == s:
        n_k = -n_k
    if wp.dot(n_t, n_k) > cos_cluster:
        shape0[tid] = -1
        shape1[tid] = -1
        wp.atomic_add(dropped, 0, 1)


class MeshContactMerge:
    """The three passes above for one model and contact buffer; scratch allocated here, once.

    Call after `CollisionPipeline.collide` and before the solver step, with the state the contacts were found in.
    `dropped` (1,) holds how many contacts the last call switched off."""

    def __init__(self, model, contacts, cluster_deg: float = 45.0):
        if not 0.0 < cluster_deg <= 90.0:
            raise ValueError(f"cluster_deg must be in (0, 90] degrees, got {cluster_deg!r}")
        self.model, self.contacts = model, contacts
        self.cos_cluster = math.cos(math.radians(cluster_deg))
        dev = model.device
        self.best_sep = wp.zeros(model.shape_count, dtype=float, device=dev)
        self.best_idx = wp.zeros(model.shape_count, dtype=wp.int32, device=dev)
        self.sep = wp.zeros(contacts.rigid_contact_shape0.shape[0], dtype=float, device=dev)  #: per contact slot
        self.owner = wp.zeros(contacts.rigid_contact_shape0.shape[0], dtype=wp.int32, device=dev)  #: per slot
        self.dropped = wp.zeros(1, dtype=wp.int32, device=dev)
        spheres = model.shape_type.numpy() == int(newton.GeoType.SPHERE)
        self.mergeable = wp.array(spheres.astype("int32"), dtype=wp.int32, device=dev)

    def __call__(self, state) -> None:
        c, m, dev = self.contacts, self.model, self.model.device
        slots = c.rigid_contact_shape0.shape[0]
        pair = [c.rigid_contact_shape0, c.rigid_contact_shape1]
        geo = [*pair, c.rigid_contact_point0, c.rigid_contact_point1, c.rigid_contact_normal]
        geo += [c.rigid_contact_margin0, c.rigid_contact_margin1]
        count = c.rigid_contact_count
        wp.launch(clear_best, dim=m.shape_count, outputs=[self.best_sep, self.best_idx, self.dropped], device=dev)
        wp.launch(
            find_deepest,
            dim=slots,
            inputs=[count, state.body_q, m.shape_body, self.mergeable, *geo],
            outputs=[self.owner, self.sep, self.best_sep],
            device=dev,
        )
        wp.launch(
            pick_deepest, dim=slots, inputs=[self.owner, self.sep, self.best_sep], outputs=[self.best_idx], device=dev
        )
        wp.launch(
            drop_duplicates,
            dim=slots,
            inputs=[self.owner, c.rigid_contact_normal, self.best_idx, self.cos_cluster],
            outputs=[*pair, self.dropped],
            device=dev,
        )


@wp.kernel
def accumulate_step_forces(
    force: wp.array[wp.vec3],
    first: int,
    scale: float,
    mean: wp.array[wp.vec3],
    peak: wp.array[wp.vec3],
):
    """One substep's forces (per body) into the step's running sum and peak. `first` (the step's first substep)
    starts both afresh instead of adding to the last step's; `scale` is 1 except on the last substep, where
    1 / substeps turns the sum into the mean. `peak` keeps the substep force with the largest magnitude (the
    earlier one on ties)."""
    i = wp.tid()
    f = force[i]
    s = f
    p = f
    if first == 0:
        s = mean[i] + f
        p = peak[i]
        if wp.length_sq(f) > wp.length_sq(p):
            p = f
    mean[i] = s * scale
    peak[i] = p
