"""Batched gait optimisation on Warp: SRBD residuals as a kernel, Jacobians from one wp.Tape backward pass,
augmented Lagrangian with Levenberg-Marquardt (Gauss-Newton) steps, and a sparse (banded + dense border)
Cholesky of the normal equations, batched over the problems with torch.

Structure: every quantity at a collocation point (COM and Euler angles with their derivatives, contact points,
forces) is affine in the decision vector, u_k = A_k x_S + a_k over a small support S (formulation.py). The
nonlinear part, u_k -> residuals, is one Warp kernel with one thread per (problem, collocation point, residual
row): each thread gets its own copy of u_k, so seeding the adjoint of "its" row with 1 makes one backward pass
of the tape return the whole local Jacobian d r_k / d u_k (rows never share inputs, adjoints do not mix); only
the rows that are nonlinear in u_k are replicated (NONLINEAR_ROWS), the linear ones have a constant Jacobian
(times each point's constant weights), and the Gauss-Newton part of the (linear) cost rows is precomputed. The
chain rule with A_k and a scatter-add give the Gauss-Newton matrix of each problem directly in a sparse layout:
variables that act over a short time (base nodes, force nodes of short stances) are ordered by time, so their
block is banded (block size BLOCK, a few blocks wide); footholds and long force polynomials form a dense
border; block Cholesky plus a Schur complement on the border solves it. Problems that have converged are
frozen: every iteration only gathers, evaluates and factors the active ones.

Residual rows per point (formulation.py: kinematic points every DT_COL, then the dynamics points; scaled to O(1)):
  [0:3]  (m c_dd - sum F - m g) / (m g)                       equality, dynamics points (weight Q_DYN)
  [3:6]  (I w_dot + w x I w - sum (p_i - c) x F_i) / (m g L)    equality, L = TORQUE_SCALE_M (weight Q_TRQ)
  [6:8]  per foot: foot on the tangent of the hip-roll circle at the leg's roll variable (/ TANGENT_SCALE_M),
         kinematic points (weight Q_KIN)
  [8:18] per foot: -f_z, +-f_x - mu f_z, +-f_y - mu f_z (forces in m g)   <= 0 (unilateral, friction pyramid)
  [18:30] per foot: +-(R^T (p_i - c) - p_nominal_i) - box_half           <= 0 (kinematic box)
  [30:38] per foot: max / min hip-foot distance (metres), hip roll within +-(limit - margin)   <= 0
  [38:58] cost: W_ACC c_dd / g, W_ANG_ACC theta_dd, W_HEIGHT (c_z - h), W_ORI theta (dynamics points, times the
          quadrature weight Q_WB), W_ROLL roll, W_ROLL_RATE roll rate (kinematic points), W_FORCE forces (Q_WB)
          (least squares)
Stopping: the KKT test, feasibility (violation, complementarity) and the dual residual (the largest entry of the
gradient of the Lagrangian at the AL multiplier estimates, which is the gradient of the AL merit).

Leg reach (why the box alone is not enough): in biped mode the hip-roll axis is vertical. In the trunk frame, the
foot centre relative to the hip is Rx(q0) (ux, sy l1, uz) with l1 the thigh offset, so its projection on the
plane normal to the roll axis, (a, b) = (outward lateral, fore-aft), satisfies a cos q0 + b sin q0 = l1: it lies
outside the circle of radius l1 (the leg Jacobian is singular on it), on the tangent at angle q0. A foot directly
below the hip (b = 0) cannot move inward at all, and outward only as far as the roll limit allows. Each foot
position has two roll angles (branches) that meet on the circle; a reach condition on the foot alone leaves the
branch open, and the IK afterwards may flip between branches from sample to sample. So the hip roll of each leg
is a decision variable (formulation.py: one node per collocation point) with the tangent condition as an
equality and the joint limit as bounds; the hip-foot distance bounds the calf. Thigh and calf then follow from
the foot position in closed form (ik.py) on the branch the optimisation chose.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from warp_biped import robot

from .formulation import NQ_KERNEL, Q_DYN, Q_KIN, Q_TRQ, Q_WB, GaitProblem, variable_times

torch.set_num_threads(1)

N_EQ, N_INEQ, N_COST = 8, 30, 20
N_RES = N_EQ + N_INEQ + N_COST
TORQUE_SCALE_M = 0.1
W_ACC, W_ANG_ACC, W_HEIGHT, W_ORI, W_ROLL, W_ROLL_RATE = 0.01, 0.01, 0.3, 0.3, 0.05, 0.01
#: contact forces (units of m g): in double support the split of the total force between the feet is otherwise
#: free (no cost), and the internal force along the line between the feet wanders between the points
W_FORCE = 0.005
#: hip-roll limit used by the reach rows (the joint limit less a margin, rad) and hip-foot distance margin (m)
HIP_ROLL_MARGIN = 0.1
REACH_MARGIN = 0.01
#: unit of the tangent (roll) equality (m): converged means within 1e-4 units, 0.2 mm (the clip IK trades up to
#: clips.ROLL_TAU = 0.3 mm of foot error for a continuous roll, the clips' FK is checked to 1 mm)
TANGENT_SCALE_M = 2.0
#: residual rows that are nonlinear in the quantities (dynamics, tangent, box, hip-foot distance); the others
#: (friction pyramid, roll limits, costs) are linear, their Jacobian is constant
NONLINEAR_ROWS = np.r_[0:8, 18:30, 30:32, 34:36]
#: of those, the rows that go through the tape every iteration; the others follow from them without it: the
#: force balance [0:3] is linear in u times the constant dynamics weight u[Q_DYN] (its Jacobian is taken once at
#: a dynamics point and scaled), the lower box faces are the negated upper ones, and the minimum hip-foot
#: distance row is the maximum one scaled by -(max / min)
TAPE_ROWS = np.r_[3:8, 18:21, 24:27, 30, 34]


def _reach_bounds():
    from . import ik

    return ik.REACH_MAX - REACH_MARGIN, ik.REACH_MIN + REACH_MARGIN


#: d row31 / du = -REACH_RATIO d row30 / du (and rows 35 / 34): (d^2 - max^2) / (2 max) vs (min^2 - d^2) / (2 min)
REACH_RATIO = _reach_bounds()[0] / _reach_bounds()[1]
#: the multipliers are updated when an accepted step at damping <= SETTLED_DAMPING decreased the merit by less
#: than SETTLED_REL, or after UPDATE_EVERY iterations; the penalty rho grows (x5, when the violation fell by less
#: than 4x since the last update) only on the former: updates after steps that a large damping had made tiny
#: would run rho up to its cap and stall the problem there.
SETTLED_DAMPING = 1.0
#: initial and largest penalty: above ~1e5 the Gauss-Newton system is so ill-conditioned that the cost stops
#: improving once the point is feasible (walk: cost 0.435 at rho 1e8 against 0.042 at 1e5, both feasible)
RHO_INIT = 100.0
RHO_MAX = 1e5
#: step fractions tried in turn when the full Gauss-Newton step does not decrease the merit
BACKTRACK = (0.5, 0.25)
#: stopping test on the dual (KKT) residual, and the iteration budget
DUAL_TOL = 1e-5
MAX_ITER = 600
SETTLED_REL = 1e-3
UPDATE_EVERY = 40
BLOCK = 48  # block size of the banded part
BORDER_SPAN = 0.3  # s: variables acting over longer go to the dense border

f64 = wp.float64


@wp.func
def _v(u: wp.array3d[f64], b: int, k: int, o: int):
    return wp.vec3d(u[b, k, o], u[b, k, o + 1], u[b, k, o + 2])


@wp.func
def _put(out: wp.array3d[f64], b: int, k: int, o: int, v: wp.vec3d):
    out[b, k, o] = v[0]
    out[b, k, o + 1] = v[1]
    out[b, k, o + 2] = v[2]


@wp.func
def _foot_rows(
    out: wp.array3d[f64], b: int, k: int, fo: int, bo: int, f: wp.vec3d, d: wp.vec3d, half: wp.vec3d, mu: f64
):
    out[b, k, fo + 0] = -f[2]
    out[b, k, fo + 1] = f[0] - mu * f[2]
    out[b, k, fo + 2] = -f[0] - mu * f[2]
    out[b, k, fo + 3] = f[1] - mu * f[2]
    out[b, k, fo + 4] = -f[1] - mu * f[2]
    _put(out, b, k, bo, d - half)
    _put(out, b, k, bo + 3, -d - half)


@wp.func
def _reach_rows(out: wp.array3d[f64], b: int, k: int, eo: int, o: int, dh: wp.vec3d, q0: f64, side: f64,
                leg: wp.vec4d, reach: wp.vec2d, w_eq: f64):
    """dh: foot centre minus hip, trunk frame (x = hip-roll axis); q0 the leg's hip-roll variable; w_eq the weight of
    the equality (0 off the kinematic points); side +1
    left / -1 right; leg = (l1, roll limit, -, -), reach = (max, min) hip-foot distance. Metres / rad.
    Equality (row eo, in units of TANGENT_SCALE_M): the foot lies on the tangent of the hip-roll circle at angle q0,
    side (dy cos q0 + dz sin q0) = l1 (the leg chain Rx(q0) (ux, side l1, uz)); inequalities (rows o..o+3)
    <= 0: hip-foot distance within (min, max) (the calf range), roll within +-limit."""
    l1 = leg[0]
    out[b, k, eo] = w_eq * (side * (dh[1] * wp.cos(q0) + dh[2] * wp.sin(q0)) - l1) / f64(TANGENT_SCALE_M)
    d2 = wp.dot(dh, dh)
    out[b, k, o + 0] = (d2 - reach[0] * reach[0]) / (f64(2.0) * reach[0])
    out[b, k, o + 1] = (reach[1] * reach[1] - d2) / (f64(2.0) * reach[1])
    out[b, k, o + 2] = q0 - leg[1]
    out[b, k, o + 3] = -q0 - leg[1]


@wp.kernel
def srbd_residuals(
    u: wp.array3d[f64],
    mu: wp.array[f64],
    mass: f64,
    gravity: f64,
    inertia: wp.mat33d,
    nominal_rr: wp.vec3d,
    nominal_rl: wp.vec3d,
    box_half: wp.vec3d,
    height: f64,
    trunk_rot_t: wp.mat33d,
    trunk_offset: wp.vec3d,
    hip_rr: wp.vec3d,
    hip_rl: wp.vec3d,
    leg: wp.vec4d,
    reach: wp.vec2d,
    out: wp.array3d[f64],
):
    """One thread per (problem, collocation point): u (B, K, 35) quantities -> out (B, K, 52) residuals.
    trunk_rot_t: R_trunk_nominal^T; trunk_offset: trunk origin minus COM, SRBD frame, minus the foot radius
    along z (so that contact point - trunk_offset is the foot centre relative to the trunk origin)."""
    b, k = wp.tid()
    one = f64(1.0)
    c = _v(u, b, k, 0)
    cdd = _v(u, b, k, 6)
    th = _v(u, b, k, 9)
    thd = _v(u, b, k, 12)
    thdd = _v(u, b, k, 15)
    p_rr = _v(u, b, k, 18)
    p_rl = _v(u, b, k, 21)
    f_rr = _v(u, b, k, 24)
    f_rl = _v(u, b, k, 27)
    # Euler ZYX: R = Rz(yaw) Ry(pitch) Rx(roll)
    cr, sr = wp.cos(th[0]), wp.sin(th[0])
    cp, sp = wp.cos(th[1]), wp.sin(th[1])
    cy, sy = wp.cos(th[2]), wp.sin(th[2])
    rot = wp.mat33d(
        cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
        sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
        -sp, cp * sr, cp * cr,
    )  # fmt: skip
    # world angular velocity w = roll_d Rz Ry e_x + pitch_d Rz e_y + yaw_d e_z, and its time derivative
    col_r = wp.vec3d(cy * cp, sy * cp, -sp)
    col_p = wp.vec3d(-sy, cy, f64(0.0))
    col_y = wp.vec3d(f64(0.0), f64(0.0), one)
    dcol_r = wp.vec3d(-sy * thd[2] * cp - cy * sp * thd[1], cy * thd[2] * cp - sy * sp * thd[1], -cp * thd[1])
    dcol_p = wp.vec3d(-cy * thd[2], -sy * thd[2], f64(0.0))
    w = thd[0] * col_r + thd[1] * col_p + thd[2] * col_y
    wd = thdd[0] * col_r + thd[0] * dcol_r + thdd[1] * col_p + thd[1] * dcol_p + thdd[2] * col_y
    iw = rot * inertia * wp.transpose(rot)
    dyn = u[b, k, 34]  # 1 at dynamics points, else 0
    wb = u[b, k, 35]  # base-cost quadrature weight (dynamics points)
    kin = u[b, k, 36]  # 1 at kinematic points: reach equality, roll costs
    _put(out, b, k, 0, dyn * (cdd / gravity - (f_rr + f_rl) + col_y))
    mg = mass * gravity
    torque = wp.cross(p_rr - c, f_rr) + wp.cross(p_rl - c, f_rl)  # in m g metres
    _put(out, b, k, 3, u[b, k, 37] * ((iw * wd + wp.cross(w, iw * w)) / mg - torque) / f64(TORQUE_SCALE_M))
    m = mu[b]
    e_rr = wp.transpose(rot) * (p_rr - c)  # contact points relative to the COM, SRBD frame
    e_rl = wp.transpose(rot) * (p_rl - c)
    q_rr = u[b, k, 30]
    q_rl = u[b, k, 31]
    _foot_rows(out, b, k, 8, 18, f_rr, e_rr - nominal_rr, box_half, m)
    _foot_rows(out, b, k, 13, 24, f_rl, e_rl - nominal_rl, box_half, m)
    _reach_rows(out, b, k, 6, 30, trunk_rot_t * (e_rr - trunk_offset) - hip_rr, q_rr, -one, leg, reach, kin)
    _reach_rows(out, b, k, 7, 34, trunk_rot_t * (e_rl - trunk_offset) - hip_rl, q_rl, one, leg, reach, kin)
    _put(out, b, k, 38, wb * f64(W_ACC) * cdd / gravity)
    _put(out, b, k, 41, wb * f64(W_ANG_ACC) * thdd)
    out[b, k, 44] = wb * f64(W_HEIGHT) * (c[2] - height)
    _put(out, b, k, 45, wb * f64(W_ORI) * th)
    out[b, k, 48] = kin * f64(W_ROLL) * q_rr
    out[b, k, 49] = kin * f64(W_ROLL) * q_rl
    out[b, k, 50] = kin * f64(W_ROLL_RATE) * u[b, k, 32]
    out[b, k, 51] = kin * f64(W_ROLL_RATE) * u[b, k, 33]
    _put(out, b, k, 52, wb * f64(W_FORCE) * f_rr)
    _put(out, b, k, 55, wb * f64(W_FORCE) * f_rl)


def kernel_params(model):
    """The model constants srbd_residuals takes after u and mu."""
    from . import ik

    lim = float(robot.JOINT_UPPER[6]) - HIP_ROLL_MARGIN
    off = np.asarray(model.trunk_offset, np.float64) - np.array([0.0, 0.0, model.foot_radius])
    rt = robot.quat_to_matrix(model.trunk_quat_nominal).astype(np.float64).T
    return (
        f64(model.mass), f64(model.gravity), wp.mat33d(*model.inertia.flatten().tolist()),
        wp.vec3d(*model.foot_nominal[0]), wp.vec3d(*model.foot_nominal[1]), wp.vec3d(*model.kin_box_half),
        f64(model.com_height), wp.mat33d(*rt.flatten().tolist()), wp.vec3d(*off),
        wp.vec3d(*ik.hip_position("RR")), wp.vec3d(*ik.hip_position("RL")),
        wp.vec4d(ik.L1, lim, 0.0, 0.0),
        wp.vec2d(*_reach_bounds()),
    )  # fmt: skip


@dataclass
class SolveInfo:
    gait: str
    speed: float
    converged: bool  # feasible: violation below tol
    violation: float  # max constraint violation, scaled units (force / m g)
    cost: float
    iterations: int
    seconds: float
    dual: float = float("nan")  # KKT residual: largest entry of the Lagrangian gradient
    optimal: bool = False  # the KKT test passed too (dual below dual_tol, complementarity below tol)


def _lower_solve(L, B):
    """L^-1 B for batched lower-triangular L."""
    return torch.linalg.solve_triangular(L, B, upper=False)


class _SparseSpd:
    """Batched SPD solve for matrices [[band, border^T], [border, dense]] stored flat per problem:
    band: (nb, w+1, bs, bs) blocks, [i, d] = block (i, i - d) (the diagonal blocks full), then the
    band x border part (Nb, Na), the border block (Na, Na), and one trash slot."""

    def __init__(self, nb: int, w: int, bs: int, na: int):
        self.nb, self.w, self.bs, self.na = nb, w, bs, na
        self.nband = nb * bs
        self.o_ba = nb * (w + 1) * bs * bs
        self.o_aa = self.o_ba + self.nband * na
        self.trash = self.o_aa + na * na
        self.size = self.trash + 1

    def flat(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Flat index of entry (p, q) (positions, -1 = fixed variable) or the trash slot for entries that are
        the transpose of a stored one."""
        bs, nbd = self.bs, self.nband
        out = np.full(p.shape, self.trash, np.int64)
        valid = (p >= 0) & (q >= 0)
        pb, qb = valid & (p < nbd), valid & (q < nbd)
        bi, bj = p // bs, q // bs
        m = pb & qb & (bi >= bj) & (bi - bj <= self.w)
        out[m] = ((bi[m] * (self.w + 1) + (bi[m] - bj[m])) * bs + p[m] % bs) * bs + q[m] % bs
        if np.any(pb & qb & (np.abs(bi - bj) > self.w)):
            raise AssertionError("band width exceeded")
        m = pb & valid & ~qb
        out[m] = self.o_ba + p[m] * self.na + (q[m] - nbd)
        m = valid & ~pb & ~qb
        out[m] = self.o_aa + (p[m] - nbd) * self.na + (q[m] - nbd)
        return out

    def diag_index(self) -> np.ndarray:
        pos = np.arange(self.nband + self.na)
        return self.flat(pos, pos)

    def solve(self, Hf: torch.Tensor, g: torch.Tensor):
        """Hf (A, size), g (A, nband + na) -> (solution (A, nband + na), ok (A,) bool)."""
        nb, w, bs, na = self.nb, self.w, self.bs, self.na
        A = Hf.shape[0]
        Hb = Hf[:, : self.o_ba].view(A, nb, w + 1, bs, bs)
        Hba = Hf[:, self.o_ba : self.o_aa].view(A, nb, bs, na)
        Haa = Hf[:, self.o_aa : self.trash].view(A, na, na)
        ok = torch.ones(A, dtype=torch.bool, device=Hf.device)
        eye = torch.eye(bs, dtype=Hf.dtype, device=Hf.device)
        L = [[None] * (w + 1) for _ in range(nb)]
        for i in range(nb):
            for d in range(w, 0, -1):
                j = i - d
                if j < 0:
                    continue
                M = Hb[:, i, d]
                for e in range(d + 1, w + 1):
                    if i - e >= 0:
                        M = M - L[i][e] @ L[j][e - d].mT
                L[i][d] = torch.linalg.solve_triangular(L[j][0].mT, M, upper=True, left=False)
            M = Hb[:, i, 0]
            for e in range(1, w + 1):
                if i - e >= 0:
                    M = M - L[i][e] @ L[i][e].mT
            Lii, info = torch.linalg.cholesky_ex(M)
            bad = info != 0
            if bool(bad.any()):
                ok &= ~bad
                Lii = torch.where(bad[:, None, None], eye, Lii)
            L[i][0] = Lii
        # border: Y = Lb^-1 Hba, Schur complement S = Haa - Y^T Y
        Yc = torch.cat(_forward_blocks(L, Hba, nb, w), dim=1)  # (A, nband, na)
        Ls, info = torch.linalg.cholesky_ex(Haa - Yc.mT @ Yc)
        ok &= info == 0
        gb = g[:, : self.nband].view(A, nb, bs, 1)
        zc = torch.cat(_forward_blocks(L, gb, nb, w), dim=1)
        xa = torch.cholesky_solve(g[:, self.nband :, None] - Yc.mT @ zc, Ls)
        rhs = (zc - Yc @ xa).view(A, nb, bs, 1)
        xb = [None] * nb
        for i in range(nb - 1, -1, -1):
            M = rhs[:, i]
            for d in range(1, w + 1):
                if i + d < nb:
                    M = M - L[i + d][d].mT @ xb[i + d]
            xb[i] = torch.linalg.solve_triangular(L[i][0].mT, M, upper=True)
        sol = torch.cat([torch.cat(xb, dim=1)[..., 0], xa[..., 0]], dim=1)
        ok &= torch.isfinite(sol).all(dim=1)
        return torch.nan_to_num(sol), ok


def _forward_blocks(L, rhs, nb: int, w: int) -> list:
    """Forward substitution with a block-banded lower factor: L[i][0] diagonal blocks, L[i][d] the blocks d below
    it; rhs[:, i] the i-th block of the right-hand side. Returns the solution blocks."""
    out = []
    for i in range(nb):
        M = rhs[:, i]
        for d in range(1, w + 1):
            if i - d >= 0:
                M = M - L[i][d] @ out[i - d]
        out.append(_lower_solve(L[i][0], M))
    return out


class BatchSolver:
    """B gait problems (any mix of gaits, same collocation grid) solved together."""

    def __init__(self, problems: list[GaitProblem], device: str = "cpu"):
        self.problems = problems
        self.device = device
        self.tdev = torch.device("cuda:0" if wp.get_device(device).is_cuda else "cpu")
        model = problems[0].model
        n_points = max(len(p.point_times) for p in problems)  # gaits differ in knots: pad to the longest
        maps = [p.collocation_maps(n_points) for p in problems]
        self.B, self.K = len(problems), n_points
        self.S = max(m[0].shape[1] for m in maps)
        self.n = max(p.n for p in problems)
        B, K, S, n = self.B, self.K, self.S, self.n
        idx = np.zeros((B, K, S), np.int64)
        A = np.zeros((B, K, NQ_KERNEL, S))
        a = np.zeros((B, K, NQ_KERNEL))
        x0 = np.zeros((B, n))
        real = np.zeros((B, K, 1))  # 0 at padding points: all their rows are dropped
        for b, (p, (i_, A_, a_)) in enumerate(zip(problems, maps)):
            idx[b, :, : i_.shape[1]], A[b, :, :, : i_.shape[1]], a[b] = i_, A_, a_
            x0[b, : p.n] = p.x0
            real[b, : len(p.point_times)] = 1.0
        # ---- sparse layout: band (short-span variables by time) + border (long-span), fixed ones dropped
        pos = np.full((B, n), -1, np.int64)
        band_n, border_n = [], []
        orders = []
        for b, p in enumerate(problems):
            t, span = variable_times(p)
            free = ~p.fixed
            band = np.nonzero(free & (span <= BORDER_SPAN))[0]
            band = band[np.argsort(t[band], kind="stable")]
            border = np.nonzero(free & (span > BORDER_SPAN))[0]
            orders.append((band, border))
            band_n.append(len(band))
            border_n.append(len(border))
        nb = -(-max(band_n) // BLOCK)
        na = max(1, max(border_n))
        for b, (band, border) in enumerate(orders):
            pos[b, band] = np.arange(len(band))
            pos[b, border] = nb * BLOCK + np.arange(len(border))
        # block band width from the supports (only entries with a non-zero weight couple variables)
        w = 0
        for b in range(B):
            for sup in [idx[b, k][np.any(A[b, k] != 0, axis=0)] for k in range(K)]:
                ps = pos[b, sup]
                ps = ps[(ps >= 0) & (ps < nb * BLOCK)]
                if len(ps):
                    w = max(w, int(ps.max() // BLOCK - ps.min() // BLOCK))
        self.spd = _SparseSpd(nb, w, BLOCK, na)
        live = np.zeros((B, n), bool)
        for b in range(B):  # variables that enter any residual (with a non-zero weight)
            for k in range(K):
                live[b, idx[b, k][np.any(A[b, k] != 0, axis=0)]] = True
        sp = self.spd
        pos_c = pos[np.arange(B)[:, None, None], idx]  # (B, K, S)
        hflat = sp.flat(np.repeat(pos_c[..., :, None], S, -1), np.repeat(pos_c[..., None, :], S, -2))
        gpos = np.where(pos >= 0, pos, sp.nband + sp.na)  # trash slot of the gradient
        used = np.zeros((B, sp.nband + sp.na + 1), bool)
        used[np.arange(B)[:, None], gpos] = True
        pad = (~used[:, :-1]).astype(np.float64)
        t = lambda v, dt=torch.float64: torch.as_tensor(v, dtype=dt, device=self.tdev)  # noqa: E731
        self.idx, self.A, self.a, self.x0 = t(idx, torch.int64), t(A), t(a), t(x0)
        self.real = t(real)
        self.hflat = t(hflat.reshape(B, -1), torch.int64)
        self.gpos, self.pad = t(gpos, torch.int64), t(pad)
        self.cidx_flat = t(np.where(pos_c >= 0, pos_c, sp.nband + sp.na).reshape(B, -1), torch.int64)
        self.diag_idx = t(sp.diag_index(), torch.int64)
        self.free = t((pos >= 0) & live)
        self.mu = t(np.array([p.mu for p in problems]))
        self.params = kernel_params(model)
        self.tape_rows = t(TAPE_ROWS, torch.int64)
        # Jacobian of the linear rows at unit point weights; local_jacobian scales them by each point's weights
        lin = np.union1d(np.setdiff1d(np.arange(N_RES), NONLINEAR_ROWS), np.arange(3))
        u1 = self._quantities(self.x0)[:, :1].clone()
        u1[..., [Q_DYN, Q_WB, Q_KIN, Q_TRQ]] = 1.0
        jl = torch.zeros((B, N_RES, NQ_KERNEL), dtype=torch.float64, device=self.tdev)
        jl[:, t(lin, torch.int64)] = self._tape_rows(u1, self.mu, t(lin, torch.int64))[1][:, 0]
        self.j_lin = jl
        # per point and row: the weight that multiplies the row (dynamics force rows, cost rows)
        self.row_w = torch.ones((B, K, N_RES), dtype=torch.float64, device=self.tdev)
        self.row_w[..., 0:3] = self.a[..., Q_DYN, None]
        self.row_w[..., N_EQ + N_INEQ : N_EQ + N_INEQ + 10] = self.a[..., Q_WB, None]
        self.row_w[..., N_EQ + N_INEQ + 10 : N_EQ + N_INEQ + 14] = self.a[..., Q_KIN, None]
        self.row_w[..., N_EQ + N_INEQ + 14 :] = self.a[..., Q_WB, None]
        # constant part of the Gauss-Newton matrix (the linear cost rows), per problem
        self.h_const = torch.zeros((B, sp.size), dtype=torch.float64, device=self.tdev)
        nc = N_EQ + N_INEQ
        for b in range(B):
            jsc = torch.matmul(self.j_lin[b, nc:] * self.row_w[b, :, nc:, None], self.A[b])  # (K, N_COST, S)
            self.h_const[b].scatter_add_(0, self.hflat[b], torch.matmul(jsc.mT, jsc).reshape(-1))

    # ---- residuals and Jacobians ------------------------------------------------------------------------
    def _quantities(self, x, act=None):
        act = None if act is not None and len(act) == self.B else act
        idx, A, a = (self.idx, self.A, self.a) if act is None else (self.idx[act], self.A[act], self.a[act])
        xs = torch.gather(x, 1, idx.reshape(len(x), -1)).reshape(idx.shape)
        return torch.einsum("bkqs,bks->bkq", A, xs) + a

    def _run_kernel(self, u: torch.Tensor, mu: torch.Tensor, tape=None):
        """u (A, K', NQ_KERNEL) -> residuals (A, K', N_RES); with a tape, the warp arrays (for backward)."""
        u = u.contiguous()
        r = torch.zeros((*u.shape[:2], N_RES), dtype=torch.float64, device=self.tdev)
        ug, rg = (torch.zeros_like(u), torch.zeros_like(r)) if tape is not None else (None, None)
        u_wp = wp.from_torch(u, dtype=f64, grad=ug, requires_grad=tape is not None)
        r_wp = wp.from_torch(r, dtype=f64, grad=rg, requires_grad=tape is not None)
        mu_wp = wp.from_torch(mu.contiguous(), dtype=f64)
        if tape is not None:
            with tape:
                wp.launch(srbd_residuals, dim=u.shape[:2], inputs=[u_wp, mu_wp, *self.params], outputs=[r_wp],
                          device=self.device)
        else:
            wp.launch(srbd_residuals, dim=u.shape[:2], inputs=[u_wp, mu_wp, *self.params], outputs=[r_wp],
                      device=self.device)
        wp.synchronize_device(self.device)
        return r, (u_wp, r_wp, ug, rg)

    def residuals(self, x: torch.Tensor, act=None) -> torch.Tensor:
        act = None if act is not None and len(act) == self.B else act
        mu = self.mu if act is None else self.mu[act]
        return self._run_kernel(self._quantities(x, act), mu)[0] * (self.real if act is None else self.real[act])

    def _tape_rows(self, u: torch.Tensor, mu: torch.Tensor, rows: torch.Tensor):
        """Residuals (A, K, R) and d residual[rows] / d u (A, K, len(rows), NQ_KERNEL): one forward and one
        backward pass of the kernel over (problem, point x row) copies of u, copy j seeded at row rows[j]."""
        nA, K = u.shape[:2]
        nr = len(rows)
        u_rep = u[:, :, None, :].expand(nA, K, nr, NQ_KERNEL).reshape(nA, K * nr, NQ_KERNEL)
        tape = wp.Tape()
        r, (u_wp, r_wp, ug, rg) = self._run_kernel(u_rep, mu, tape)
        rg.view(nA, K, nr, N_RES)[:, :, torch.arange(nr), rows] = 1.0
        tape.backward(grads={r_wp: r_wp.grad})
        wp.synchronize_device(self.device)
        return r.view(nA, K, nr, N_RES)[:, :, 0].clone(), ug.view(nA, K, nr, NQ_KERNEL)

    def local_jacobian(self, x: torch.Tensor, act=None):
        """Residuals (A, K, R) and d residual / d u (A, K, R, NQ_KERNEL). Only the rows that are nonlinear in u
        (NONLINEAR_ROWS) go through the tape; the others have constant Jacobians (per problem: mu), taken once
        in __init__."""
        act = None if act is not None and len(act) == self.B else act
        mu = self.mu if act is None else self.mu[act]
        j_lin = self.j_lin if act is None else self.j_lin[act]
        u = self._quantities(x, act)
        r, jt = self._tape_rows(u, mu, self.tape_rows)
        row_w = self.row_w if act is None else self.row_w[act]
        real = self.real if act is None else self.real[act]
        # the point weights are constants (their A rows are zero), so their Jacobian columns are never used
        jac = j_lin[:, None] * row_w[..., None]
        jac[:, :, 3:8] = jt[:, :, 0:5]
        jac[:, :, 18:21] = jt[:, :, 5:8]
        jac[:, :, 21:24] = -jt[:, :, 5:8]
        jac[:, :, 24:27] = jt[:, :, 8:11]
        jac[:, :, 27:30] = -jt[:, :, 8:11]
        jac[:, :, 30] = jt[:, :, 11]
        jac[:, :, 31] = -REACH_RATIO * jt[:, :, 11]
        jac[:, :, 34] = jt[:, :, 12]
        jac[:, :, 35] = -REACH_RATIO * jt[:, :, 12]
        return r * real, jac * real[..., None]

    # ---- augmented Lagrangian ---------------------------------------------------------------------------
    @staticmethod
    def _al_residual(r, lam, nu, rho):
        """Stacked least-squares residual whose half squared norm is the AL merit (up to constants)."""
        sr = rho.sqrt()[:, None, None]
        eq = sr * (r[..., :N_EQ] + lam / rho[:, None, None])
        gi = r[..., N_EQ : N_EQ + N_INEQ] + nu / rho[:, None, None]
        active = (gi > 0).to(r.dtype)
        ineq = sr * gi * active
        return torch.cat([eq, ineq, r[..., N_EQ + N_INEQ :]], dim=-1), active

    @staticmethod
    def violation(r):
        eq = r[..., :N_EQ].abs().amax(dim=(1, 2))
        ineq = r[..., N_EQ : N_EQ + N_INEQ].clamp(min=0).amax(dim=(1, 2))
        return torch.maximum(eq, ineq)

    @staticmethod
    def complementarity(r, nu, rho):
        """max_i min(nu+_i, -g_i) over the inequalities, nu+ = max(0, nu + rho g) the multipliers the AL gradient
        uses: zero when every constraint is either (nearly) active or carries no multiplier."""
        gi = r[..., N_EQ : N_EQ + N_INEQ]
        nu_p = (nu + rho[:, None, None] * gi).clamp(min=0)
        return torch.minimum(nu_p, (-gi).clamp(min=0)).amax(dim=(1, 2))

    @staticmethod
    def cost(r, x=None):
        return 0.5 * (r[..., N_EQ + N_INEQ :] ** 2).sum(dim=(1, 2))

    def _merit(self, r, lam, nu, rho):
        rt, active = self._al_residual(r, lam, nu, rho)
        return 0.5 * (rt**2).sum(dim=(1, 2)), rt, active

    def _step(self, act, x, r, jloc, lam, nu, rho, damp):
        """Damped Gauss-Newton step of the AL merit for the active problems act; also the dual residual: the
        largest entry of the merit gradient, which is the gradient of the Lagrangian at the multiplier estimates
        lam + rho h, max(0, nu + rho g)."""
        nA, sp = len(act), self.spd
        merit, rt, active = self._merit(r, lam, nu, rho)
        sr = rho.sqrt()[:, None, None]
        nc = N_EQ + N_INEQ  # constraint rows; the cost rows after them are linear
        w = torch.cat([sr.expand(nA, self.K, N_EQ), sr * active], dim=-1)
        every = nA == self.B  # all problems active: no gathered copies of the (large) per-problem tables
        pick = (lambda v: v) if every else (lambda v: v[act])  # noqa: E731
        A = pick(self.A)
        js = torch.matmul(jloc[:, :, :nc] * w[..., None], A)
        h_loc = torch.matmul(js.mT, js).reshape(nA, -1)
        gq = torch.einsum("bkr,bkrq->bkq", rt[..., nc:], jloc[:, :, nc:])
        g_loc = (torch.einsum("bkrs,bkr->bks", js, rt[..., :nc])
                 + torch.einsum("bkq,bkqs->bks", gq, A)).reshape(nA, -1)
        Hf = self.h_const.clone() if every else self.h_const[act]  # constant part: cost rows
        Hf.scatter_add_(1, pick(self.hflat), h_loc)
        g = torch.zeros((nA, sp.nband + sp.na + 1), dtype=torch.float64, device=self.tdev)
        g.scatter_add_(1, self.cidx_flat[act], g_loc)
        diag = Hf[:, self.diag_idx]
        pad = self.pad[act]
        dual = (g[:, :-1] * (1 - pad)).abs().amax(dim=1)
        Hf[:, self.diag_idx] = diag + damp[:, None] * (diag.abs() + 1e-6) * (1 - pad) + pad + 1e-12
        sol, ok = sp.solve(Hf, g[:, :-1] * (1 - pad))
        sol = torch.cat([sol, torch.zeros((nA, 1), dtype=sol.dtype, device=sol.device)], dim=1)
        step = torch.gather(sol, 1, self.gpos[act]) * self.free[act]
        return step, ok, merit, dual

    def solve(self, max_iter: int = MAX_ITER, tol: float = 1e-4, dual_tol: float = DUAL_TOL,
              raise_on_failure: bool = True, verbose=False):
        """Iterates until the KKT test passes (constraint violation and complementarity below tol, dual residual
        below dual_tol) or max_iter. A problem is converged when feasible (violation below tol), optimal when
        the KKT test passed; raise_on_failure raises for problems that are not feasible."""
        t_start = time.perf_counter()
        B, dev = self.B, self.tdev
        f = dict(dtype=torch.float64, device=dev)
        x = self.x0.clone()
        lam = torch.zeros((B, self.K, N_EQ), **f)
        nu = torch.zeros((B, self.K, N_INEQ), **f)
        rho = torch.full((B,), RHO_INIT, **f)
        damp = torch.full((B,), 1e-4, **f)
        done = torch.zeros(B, dtype=torch.bool, device=dev)
        iters = torch.zeros(B, dtype=torch.int64, device=dev)
        since_update = torch.zeros(B, dtype=torch.int64, device=dev)
        dual_all = torch.full((B,), float("inf"), **f)
        optimal = torch.zeros(B, dtype=torch.bool, device=dev)
        r, jloc = self.local_jacobian(x)
        viol_prev = self.violation(r)
        jloc_all = jloc.clone()
        r_all = r.clone()
        for it in range(max_iter + 1):
            act = torch.nonzero(~done)[:, 0]
            if len(act) == 0:
                break
            xa, ra, ja = x[act], r_all[act], jloc_all[act]
            la, na_, rh, dp = lam[act], nu[act], rho[act], damp[act]
            step, ok, merit, dual = self._step(act, xa, ra, ja, la, na_, rh, dp)
            dual_all[act] = dual
            stop = ((self.violation(ra) < tol) & (self.complementarity(ra, na_, rh) < tol) & (dual < dual_tol))
            optimal[act] = stop
            if it == max_iter:
                break
            x_try = xa - step
            merit_try, _, _ = self._merit(self.residuals(x_try, act), la, na_, rh)
            full = merit_try < merit
            for frac in BACKTRACK:  # a shorter step where the Gauss-Newton step overshoots (strong curvature)
                sel = torch.nonzero(~(merit_try < merit) & ok)[:, 0]
                if len(sel) == 0:
                    break
                xs_ = xa[sel] - frac * step[sel]
                m_ = self._merit(self.residuals(xs_, act[sel]), la[sel], na_[sel], rh[sel])[0]
                x_try[sel] = xs_
                merit_try[sel] = m_
            accept = (merit_try < merit) & ok & ~stop
            dp_step = dp
            xa = torch.where(accept[:, None], x_try, xa)
            dp = torch.where(accept & full, (dp / 3).clamp(min=1e-9), torch.where(accept, dp, (dp * 4).clamp(max=1e12)))
            iters[act] += (~stop).long()
            su = since_update[act] + 1
            acc = torch.nonzero(accept)[:, 0]
            if len(acc):  # a rejected step leaves x, its residuals and Jacobian as they were
                r_new, j_new = self.local_jacobian(xa[acc], act[acc])
                ra[acc] = r_new
                jloc_all[act[acc]] = j_new
            viol = self.violation(ra)
            rel = (merit - torch.where(accept, merit_try, merit)) / merit.clamp(min=1e-30)
            # multipliers: when the inner LM has settled (small progress) or after a few steps
            # (a small decrease counts only for a step taken near Gauss-Newton, at low damping: a tiny step that
            # a large damping forced is no sign of a settled inner problem; a forced update does not grow rho)
            settled = accept & (rel < SETTLED_REL) & (dp_step <= SETTLED_DAMPING)
            upd = settled | (accept & (su >= UPDATE_EVERY))
            if bool(upd.any()):
                gi = ra[..., N_EQ : N_EQ + N_INEQ]
                m3 = upd[:, None, None]
                la = torch.where(m3, la + rh[:, None, None] * ra[..., :N_EQ], la)
                na_ = torch.where(m3, (na_ + rh[:, None, None] * gi).clamp(min=0), na_)
                vp = viol_prev[act]
                grow = settled & (viol > 0.25 * vp)  # rho grows only where the inner problem has settled
                rh = torch.where(grow, (rh * 5).clamp(max=RHO_MAX), rh)
                viol_prev[act] = torch.where(upd, viol, vp)
                su = torch.where(upd, torch.zeros_like(su), su)
                dp = torch.where(upd, dp.clamp(max=1e-2), dp)
            x[act], r_all[act] = xa, ra
            lam[act], nu[act], rho[act], damp[act], since_update[act] = la, na_, rh, dp, su
            done[act] = stop
            if verbose:
                print(it, len(act), viol.cpu().numpy(), dual.cpu().numpy(), rh.cpu().numpy(), dp.cpu().numpy(),
                      self.cost(ra).cpu().numpy())
        seconds = time.perf_counter() - t_start
        self.x, self.lam, self.nu = x, lam, nu
        self.rho, self.damp = rho, damp
        xs = x.cpu().numpy()
        viol = self.violation(r_all).cpu().numpy()
        costs = self.cost(r_all).cpu().numpy()
        duals = dual_all.cpu().numpy()
        infos = [
            SolveInfo(p.gait, p.speed, bool(v < tol), float(v), float(c), int(i), seconds, float(du), bool(o))
            for p, o, v, c, i, du in zip(self.problems, optimal.cpu().numpy(), viol, costs, iters.cpu().numpy(), duals)
        ]
        bad = [i for i in infos if not i.converged]
        if bad and raise_on_failure:
            names = ", ".join(f"{i.gait} (speed {i.speed:.3f}, violation {i.violation:.2e}, dual {i.dual:.2e})"
                              for i in bad)
            raise RuntimeError(f"refgen: gait optimisation did not converge within {max_iter} iterations: {names}")
        return [xs[b, : p.n].copy() for b, p in enumerate(self.problems)], infos


def solve_gaits(problems: list[GaitProblem], device: str = "cpu", **kw):
    """Solves the problems in one batch; returns (solutions, infos)."""
    return BatchSolver(problems, device=device).solve(**kw)
