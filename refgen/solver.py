"""Batched gait optimisation on Warp: SRBD residuals as a kernel, Jacobians from wp.Tape, augmented Lagrangian
with Levenberg-Marquardt (Gauss-Newton) steps, normal equations solved with torch batched Cholesky.

Structure: every quantity at a collocation point (COM and Euler angles with their derivatives, contact points,
forces) is affine in the decision vector, u_k = A_k x_S + a_k over a small support S (formulation.py). The
nonlinear part, u_k -> residuals, is one Warp kernel with one thread per (problem, collocation point). Its
local Jacobian d r_k / d u_k comes from wp.Tape (one backward pass per residual row, seeded for all threads at
once: threads share no inputs, so their adjoints do not mix); the chain rule with A_k and a scatter-add gives
the dense Gauss-Newton matrix of each problem (a few hundred variables).

Residual rows per collocation point (scaled to be O(1)):
  [0:3]  (m c_dd - sum F - m g) / (m g)                       equality
  [3:6]  (I w_dot + w x I w - sum (p_i - c) x F_i) / (m g L)    equality, L = TORQUE_SCALE_M
  [6:16] per foot: -f_z, +-f_x - mu f_z, +-f_y - mu f_z (forces in m g)   <= 0 (unilateral, friction pyramid)
  [16:28] per foot: +-(R^T (p_i - c) - p_nominal_i) - box_half           <= 0 (kinematic box)
  [28:38] cost: W_ACC c_dd / g, W_ANG_ACC theta_dd, W_HEIGHT (c_z - h), W_ORI theta   (least squares)
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from .formulation import NQ_KERNEL, GaitProblem

torch.set_num_threads(1)

N_EQ, N_INEQ, N_COST = 6, 22, 10
N_RES = N_EQ + N_INEQ + N_COST
TORQUE_SCALE_M = 0.1
W_ACC, W_ANG_ACC, W_HEIGHT, W_ORI = 0.01, 0.01, 0.3, 0.3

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
    out: wp.array3d[f64],
):
    """One thread per (problem, collocation point): u (B, K, 30) quantities -> out (B, K, 38) residuals."""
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
    _put(out, b, k, 0, cdd / gravity - (f_rr + f_rl) + col_y)
    mg = mass * gravity
    torque = wp.cross(p_rr - c, f_rr) + wp.cross(p_rl - c, f_rl)  # in m g metres
    _put(out, b, k, 3, ((iw * wd + wp.cross(w, iw * w)) / mg - torque) / f64(TORQUE_SCALE_M))
    m = mu[b]
    _foot_rows(out, b, k, 6, 16, f_rr, wp.transpose(rot) * (p_rr - c) - nominal_rr, box_half, m)
    _foot_rows(out, b, k, 11, 22, f_rl, wp.transpose(rot) * (p_rl - c) - nominal_rl, box_half, m)
    _put(out, b, k, 28, f64(W_ACC) * cdd / gravity)
    _put(out, b, k, 31, f64(W_ANG_ACC) * thdd)
    out[b, k, 34] = f64(W_HEIGHT) * (c[2] - height)
    _put(out, b, k, 35, f64(W_ORI) * th)


@dataclass
class SolveInfo:
    gait: str
    speed: float
    converged: bool
    violation: float  # max constraint violation, scaled units (force / m g)
    cost: float
    iterations: int
    seconds: float


class BatchSolver:
    """B gait problems (any mix of gaits, same collocation grid) solved together; variables padded to the
    largest problem."""

    def __init__(self, problems: list[GaitProblem], device: str = "cpu"):
        self.problems = problems
        self.device = device
        self.tdev = torch.device("cuda:0" if wp.get_device(device).is_cuda else "cpu")
        model = problems[0].model
        maps = [p.collocation_maps() for p in problems]
        self.B, self.K = len(problems), maps[0][0].shape[0]
        self.S = max(m[0].shape[1] for m in maps)
        self.n = max(p.n for p in problems)
        idx = np.zeros((self.B, self.K, self.S), np.int64)
        A = np.zeros((self.B, self.K, NQ_KERNEL, self.S))
        a = np.zeros((self.B, self.K, NQ_KERNEL))
        x0 = np.zeros((self.B, self.n))
        free = np.zeros((self.B, self.n))
        for b, (p, (i_, A_, a_)) in enumerate(zip(problems, maps)):
            idx[b, :, : i_.shape[1]], A[b, :, :, : i_.shape[1]], a[b] = i_, A_, a_
            x0[b, : p.n] = p.x0
            free[b, : p.n] = ~p.fixed
        t = lambda v, dt=torch.float64: torch.as_tensor(v, dtype=dt, device=self.tdev)  # noqa: E731
        self.idx, self.A, self.a, self.x0, self.free = t(idx, torch.int64), t(A), t(a), t(x0), t(free)
        self.flat_hidx = (self.idx[:, :, :, None] * self.n + self.idx[:, :, None, :]).reshape(self.B, -1)
        self.mu = wp.array(np.array([p.mu for p in problems]), dtype=f64, device=device)
        self.params = (
            f64(model.mass), f64(model.gravity), wp.mat33d(*model.inertia.flatten().tolist()),
            wp.vec3d(*model.foot_nominal[0]), wp.vec3d(*model.foot_nominal[1]), wp.vec3d(*model.kin_box_half),
            f64(model.com_height),
        )  # fmt: skip
        # persistent buffers shared by torch and warp (zero-copy), so iterations allocate no warp arrays
        self.u_t = torch.zeros((self.B, self.K, NQ_KERNEL), dtype=torch.float64, device=self.tdev)
        self.ug_t = torch.zeros_like(self.u_t)
        self.r_t = torch.zeros((self.B, self.K, N_RES), dtype=torch.float64, device=self.tdev)
        self.rg_t = torch.zeros_like(self.r_t)
        self.u_wp = wp.from_torch(self.u_t, dtype=f64, grad=self.ug_t, requires_grad=True)
        self.r_wp = wp.from_torch(self.r_t, dtype=f64, grad=self.rg_t, requires_grad=True)

    # ---- residuals and Jacobians ------------------------------------------------------------------------
    def _quantities(self, x):
        xs = torch.gather(x, 1, self.idx.reshape(self.B, -1)).reshape(self.B, self.K, self.S)
        return torch.einsum("bkqs,bks->bkq", self.A, xs) + self.a

    def _launch(self):
        wp.launch(srbd_residuals, dim=(self.B, self.K), inputs=[self.u_wp, self.mu, *self.params],
                  outputs=[self.r_wp], device=self.device)

    def residuals(self, x: torch.Tensor) -> torch.Tensor:
        self.u_t.copy_(self._quantities(x))
        self._launch()
        wp.synchronize_device(self.device)
        return self.r_t.clone()

    def local_jacobian(self, x: torch.Tensor):
        """Residuals (B, K, 38) and d residual / d u (B, K, 38, 30) from wp.Tape."""
        self.u_t.copy_(self._quantities(x))
        tape = wp.Tape()
        with tape:
            self._launch()
        jac = torch.empty((self.B, self.K, N_RES, NQ_KERNEL), dtype=torch.float64, device=self.tdev)
        for r in range(N_RES):
            self.rg_t.zero_()
            self.rg_t[:, :, r] = 1.0
            self.ug_t.zero_()
            tape.backward(grads={self.r_wp: self.r_wp.grad})
            wp.synchronize_device(self.device)
            jac[:, :, r] = self.ug_t
        tape.reset()
        return self.r_t.clone(), jac

    # ---- augmented Lagrangian ---------------------------------------------------------------------------
    def _al_residual(self, r, lam, nu, rho):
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
    def cost(r):
        return 0.5 * (r[..., N_EQ + N_INEQ :] ** 2).sum(dim=(1, 2))

    def solve(self, max_iter: int = 300, tol: float = 1e-4, raise_on_failure: bool = True, verbose=False):
        t_start = time.perf_counter()
        B, dev = self.B, self.tdev
        x = self.x0.clone()
        lam = torch.zeros((B, self.K, N_EQ), dtype=torch.float64, device=dev)
        nu = torch.zeros((B, self.K, N_INEQ), dtype=torch.float64, device=dev)
        rho = torch.full((B,), 100.0, dtype=torch.float64, device=dev)
        damp = torch.full((B,), 1e-4, dtype=torch.float64, device=dev)
        done = torch.zeros(B, dtype=torch.bool, device=dev)
        iters = torch.zeros(B, dtype=torch.int64, device=dev)
        eye = torch.eye(self.n, dtype=torch.float64, device=dev)
        fixed_diag = torch.diag_embed(1.0 - self.free)
        r, jloc = self.local_jacobian(x)
        viol_prev = self.violation(r)
        since_update = torch.zeros(B, dtype=torch.int64, device=dev)
        for it in range(max_iter):
            rt, active = self._al_residual(r, lam, nu, rho)
            merit = 0.5 * (rt**2).sum(dim=(1, 2))
            # chain rule: d r / d x_S = (d r / d u) A, weighted like the AL residual
            w = torch.cat([rho.sqrt()[:, None, None].expand(B, self.K, N_EQ),
                           rho.sqrt()[:, None, None] * active,
                           torch.ones((B, self.K, N_COST), dtype=torch.float64, device=dev)], dim=-1)
            js = torch.einsum("bkrq,bkqs->bkrs", jloc * w[..., None], self.A)
            h_loc = torch.einsum("bkrs,bkrt->bkst", js, js).reshape(B, -1)
            g_loc = torch.einsum("bkrs,bkr->bks", js, rt).reshape(B, -1)
            H = torch.zeros((B, self.n * self.n), dtype=torch.float64, device=dev)
            H.scatter_add_(1, self.flat_hidx, h_loc)
            H = H.view(B, self.n, self.n)
            g = torch.zeros((B, self.n), dtype=torch.float64, device=dev)
            g.scatter_add_(1, self.idx.reshape(B, -1), g_loc)
            fm = self.free[:, :, None] * self.free[:, None, :]
            diag = torch.diagonal(H, dim1=1, dim2=2)
            Hd = H * fm + fixed_diag + torch.diag_embed(damp[:, None] * (diag + 1e-6) * self.free) + 1e-12 * eye
            L, info = torch.linalg.cholesky_ex(Hd)
            step = torch.cholesky_solve((g * self.free)[..., None], L)[..., 0]
            step = torch.where((info == 0)[:, None], step, torch.zeros_like(step))
            x_try = x - step
            r_try = self.residuals(x_try)
            rt_try, _ = self._al_residual(r_try, lam, nu, rho)
            merit_try = 0.5 * (rt_try**2).sum(dim=(1, 2))
            accept = (merit_try < merit) & (info == 0) & ~done
            x = torch.where(accept[:, None], x_try, x)
            damp = torch.where(accept, (damp / 3).clamp(min=1e-9), (damp * 4).clamp(max=1e12))
            iters += (~done).to(torch.int64)
            since_update += 1
            r, jloc = self.local_jacobian(x)
            viol = self.violation(r)
            rel = (merit - torch.where(accept, merit_try, merit)) / merit.clamp(min=1e-30)
            # multipliers: when the inner LM has settled (small progress) or after a few steps
            upd = ~done & accept & ((rel < 1e-2) | (since_update >= 10))
            if bool(upd.any()):
                gi = r[..., N_EQ : N_EQ + N_INEQ]
                m3 = upd[:, None, None]
                lam = torch.where(m3, lam + rho[:, None, None] * r[..., :N_EQ], lam)
                nu = torch.where(m3, (nu + rho[:, None, None] * gi).clamp(min=0), nu)
                grow = upd & (viol > 0.25 * viol_prev)
                rho = torch.where(grow, (rho * 5).clamp(max=1e8), rho)
                viol_prev = torch.where(upd, viol, viol_prev)
                since_update = torch.where(upd, torch.zeros_like(since_update), since_update)
                damp = torch.where(upd, damp.clamp(max=1e-2), damp)
            done = done | (viol < tol)
            if verbose:
                print(it, viol.cpu().numpy(), rho.cpu().numpy(), damp.cpu().numpy(), accept.cpu().numpy(), merit.cpu().numpy())
            if bool(done.all()):
                break
        seconds = time.perf_counter() - t_start
        self.x = x
        xs = x.cpu().numpy()
        viol = self.violation(r).cpu().numpy()
        costs = self.cost(r).cpu().numpy()
        infos = [
            SolveInfo(p.gait, p.speed, bool(d), float(v), float(c), int(i), seconds)
            for p, d, v, c, i in zip(self.problems, done.cpu().numpy(), viol, costs, iters.cpu().numpy())
        ]
        bad = [i for i in infos if not i.converged]
        if bad and raise_on_failure:
            names = ", ".join(f"{i.gait} (speed {i.speed:.3f}, violation {i.violation:.2e})" for i in bad)
            raise RuntimeError(f"refgen: gait optimisation did not converge within {max_iter} iterations: {names}")
        return [xs[b, : p.n].copy() for b, p in enumerate(self.problems)], infos


def solve_gaits(problems: list[GaitProblem], device: str = "cpu", **kw):
    """Solves the problems in one batch; returns (solutions, infos)."""
    return BatchSolver(problems, device=device).solve(**kw)
