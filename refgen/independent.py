"""An independent solve of refgen's gait problem: the same variables, constraints and cost written again as CasADi
expressions (not from the Warp kernel) and solved by IPOPT with its exact Hessian. It checks that refgen's own
solver reaches the optimum, and its residuals check the kernel row by row.

Needs the optional extra `casadi` (pip install "warp-biped[ipopt]"); refgen itself never imports this module.
"""

from __future__ import annotations

import time

import numpy as np

from . import ik
from .formulation import (
    NQ_KERNEL,
    Q_C,
    Q_CDD,
    Q_DYN,
    Q_F,
    Q_KIN,
    Q_P,
    Q_ROLL,
    Q_ROLLD,
    Q_TH,
    Q_THD,
    Q_THDD,
    Q_TRQ,
    Q_WB,
    GaitProblem,
)
from .solver import (
    HIP_ROLL_MARGIN,
    N_EQ,
    N_INEQ,
    REACH_MARGIN,
    TANGENT_SCALE_M,
    TORQUE_SCALE_M,
    W_ACC,
    W_ANG_ACC,
    W_FORCE,
    W_HEIGHT,
    W_ORI,
    W_ROLL,
    W_ROLL_RATE,
)


def _casadi():
    try:
        import casadi
    except ImportError as e:  # optional extra
        raise ImportError("refgen.independent needs casadi: pip install 'warp-biped[ipopt]'") from e
    return casadi


def _euler_zyx(ca, th):
    cr, sr, cp, sp, cy, sy = ca.cos(th[0]), ca.sin(th[0]), ca.cos(th[1]), ca.sin(th[1]), ca.cos(th[2]), ca.sin(th[2])
    rz = ca.vertcat(ca.horzcat(cy, -sy, 0), ca.horzcat(sy, cy, 0), ca.horzcat(0, 0, 1))
    ry = ca.vertcat(ca.horzcat(cp, 0, sp), ca.horzcat(0, 1, 0), ca.horzcat(-sp, 0, cp))
    rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, cr, -sr), ca.horzcat(0, sr, cr))
    return rz @ ry @ rx


def point_residuals(ca, u, mu: float, model):
    """Residual rows of one point (the solver's layout: N_EQ equalities, N_INEQ inequalities <= 0, then the cost
    rows), from the quantities u (NQ_KERNEL entries, casadi or numpy)."""
    from warp_biped import robot

    g, mass = model.gravity, model.mass
    c, cdd = u[Q_C : Q_C + 3], u[Q_CDD : Q_CDD + 3]
    th, thd, thdd = u[Q_TH : Q_TH + 3], u[Q_THD : Q_THD + 3], u[Q_THDD : Q_THDD + 3]
    p = [u[Q_P : Q_P + 3], u[Q_P + 3 : Q_P + 6]]
    f = [u[Q_F : Q_F + 3], u[Q_F + 3 : Q_F + 6]]
    roll, rolld = [u[Q_ROLL], u[Q_ROLL + 1]], [u[Q_ROLLD], u[Q_ROLLD + 1]]
    dyn, wb, kin, trq = u[Q_DYN], u[Q_WB], u[Q_KIN], u[Q_TRQ]
    R = _euler_zyx(ca, th)
    # angular velocity w = vee(R_dot R^T) from the Euler rates, and its derivative, by casadi's differentiation
    th_s, thd_s, thdd_s = ca.SX.sym("th", 3), ca.SX.sym("thd", 3), ca.SX.sym("thdd", 3)
    R_s = _euler_zyx(ca, th_s)
    Rdot = ca.reshape(ca.jacobian(ca.reshape(R_s, 9, 1), th_s) @ thd_s, 3, 3)
    W = Rdot @ R_s.T
    w_s = ca.vertcat(W[2, 1], W[0, 2], W[1, 0])
    wd_s = ca.jacobian(w_s, th_s) @ thd_s + ca.jacobian(w_s, thd_s) @ thdd_s
    w, wd = ca.Function("w", [th_s, thd_s, thdd_s], [w_s, wd_s])(th, thd, thdd)
    Iw = R @ ca.DM(model.inertia) @ R.T
    rows = []
    rows += list(ca.vertsplit(dyn * (cdd / g - f[0] - f[1] + ca.DM([0, 0, 1]))))
    torque = ca.cross(p[0] - c, f[0]) + ca.cross(p[1] - c, f[1])
    rows += list(ca.vertsplit(trq * ((Iw @ wd + ca.cross(w, Iw @ w)) / (mass * g) - torque) / TORQUE_SCALE_M))
    rt = robot.quat_to_matrix(model.trunk_quat_nominal).astype(np.float64).T
    off = np.asarray(model.trunk_offset, np.float64) - np.array([0.0, 0.0, model.foot_radius])
    lim = float(robot.JOINT_UPPER[6]) - HIP_ROLL_MARGIN
    rmax, rmin = ik.REACH_MAX - REACH_MARGIN, ik.REACH_MIN + REACH_MARGIN
    eqs, ineq = [], []
    for i, leg in enumerate(robot.REAR_LEGS):
        side = 1.0 if leg[1] == "L" else -1.0
        e = R.T @ (p[i] - c)
        dh = ca.DM(rt) @ (e - ca.DM(off)) - ca.DM(ik.hip_position(leg))
        eqs.append(kin * (side * (dh[1] * ca.cos(roll[i]) + dh[2] * ca.sin(roll[i])) - ik.L1) / TANGENT_SCALE_M)
        fi = f[i]
        ineq.append([-fi[2], fi[0] - mu * fi[2], -fi[0] - mu * fi[2], fi[1] - mu * fi[2], -fi[1] - mu * fi[2]])
        d = e - ca.DM(model.foot_nominal[i])
        half = model.kin_box_half
        ineq.append([d[j] - half[j] for j in range(3)] + [-d[j] - half[j] for j in range(3)])
        d2 = ca.dot(dh, dh)
        ineq.append([(d2 - rmax**2) / (2 * rmax), (rmin**2 - d2) / (2 * rmin), roll[i] - lim, -roll[i] - lim])
    rows += eqs
    # the solver's inequality order: friction RR, RL; box RR, RL; reach RR, RL
    rows += ineq[0] + ineq[3] + ineq[1] + ineq[4] + ineq[2] + ineq[5]
    rows += [wb * W_ACC * cdd[j] / g for j in range(3)] + [wb * W_ANG_ACC * thdd[j] for j in range(3)]
    rows += [wb * W_HEIGHT * (c[2] - model.com_height)] + [wb * W_ORI * th[j] for j in range(3)]
    rows += [kin * W_ROLL * roll[0], kin * W_ROLL * roll[1], kin * W_ROLL_RATE * rolld[0],
             kin * W_ROLL_RATE * rolld[1]]
    rows += [wb * W_FORCE * f[i][j] for i in range(2) for j in range(3)]
    return ca.vertcat(*rows)


def _point_function(ca, mu: float, model):
    u = ca.SX.sym("u", NQ_KERNEL)
    return ca.Function("point", [u], [point_residuals(ca, u, mu, model)])


def stacked_maps(problem: GaitProblem):
    """(A (K NQ_KERNEL, n) scipy sparse, a (K NQ_KERNEL,)): the quantities of every point, stacked."""
    import scipy.sparse as sps

    rows, cols, vals, a = [], [], [], []
    for k, (Ak, ak) in enumerate(problem.point_maps()):
        r, c = np.nonzero(Ak[:NQ_KERNEL])
        rows.append(r + k * NQ_KERNEL)
        cols.append(c)
        vals.append(Ak[r, c])
        a.append(ak[:NQ_KERNEL])
    K = len(a)
    A = sps.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(K * NQ_KERNEL, problem.n))
    return A, np.concatenate(a)


def residual_function(problem: GaitProblem):
    """casadi Function x (n,) -> residuals (K, rows) of every point, the solver's row layout."""
    ca = _casadi()
    A, a = stacked_maps(problem)
    K = len(a) // NQ_KERNEL
    point = _point_function(ca, problem.mu, problem.model)
    x = ca.MX.sym("x", problem.n)
    Acoo = A.tocoo()
    Am = ca.DM(ca.Sparsity.triplet(A.shape[0], A.shape[1], Acoo.row.tolist(), Acoo.col.tolist()), Acoo.data)
    U = ca.reshape(Am @ x + ca.DM(a), NQ_KERNEL, K)
    R = point.map(K)(U)  # (rows, K)
    return ca.Function("residuals", [x], [R.T]), K


def solve_ipopt(problem: GaitProblem, x0: np.ndarray | None = None, tol: float = 1e-9, max_iter: int = 3000,
                verbose: bool = False):
    """IPOPT on the problem from x0 (default the problem's initial guess). Returns (x, info dict: cost,
    violation, status, seconds, iterations)."""
    ca = _casadi()
    res, K = residual_function(problem)
    x = ca.MX.sym("x", problem.n)
    R = res(x)
    n_c = N_EQ + N_INEQ
    # equalities only where their point weight is not zero: dynamics rows at the dynamics points, the reach
    # equality at the kinematic points (IPOPT must not see rows that are identically zero)
    n_kin = len(problem.col_times)
    trq = np.array([side <= 0 for _, side, _ in problem.dyn_points()])
    n_dyn = len(trq)
    dyn_eq = ca.vertcat(ca.reshape(R[n_kin : n_kin + n_dyn, :3], -1, 1),
                        ca.reshape(R[n_kin + np.nonzero(trq)[0], 3:6], -1, 1))
    kin_eq = ca.reshape(R[:n_kin, 6:N_EQ], -1, 1)
    g = ca.vertcat(dyn_eq, kin_eq, ca.reshape(R[:, N_EQ:n_c], -1, 1))
    cost = 0.5 * ca.sumsqr(R[:, n_c:])
    n_eq = dyn_eq.shape[0] + kin_eq.shape[0]
    lbg = np.r_[np.zeros(n_eq), np.full(K * N_INEQ, -np.inf)]
    ubg = np.zeros(n_eq + K * N_INEQ)
    x0 = problem.x0 if x0 is None else np.asarray(x0, np.float64)
    lbx = np.where(problem.fixed, problem.x0, -np.inf)
    ubx = np.where(problem.fixed, problem.x0, np.inf)
    opts = {"ipopt.tol": tol, "ipopt.max_iter": max_iter, "ipopt.print_level": 5 if verbose else 0,
            "print_time": False, "ipopt.sb": "yes", "expand": True}
    solver = ca.nlpsol("refgen_ipopt", "ipopt", {"x": x, "f": cost, "g": g}, opts)
    t0 = time.perf_counter()
    out = solver(x0=np.where(problem.fixed, problem.x0, x0), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    seconds = time.perf_counter() - t0
    xs = np.asarray(out["x"]).reshape(-1)
    r = np.asarray(res(xs))
    viol = max(np.abs(r[:, :N_EQ]).max(), np.clip(r[:, N_EQ:n_c], 0, None).max())
    stats = solver.stats()
    return xs, {"cost": float(out["f"]), "violation": float(viol), "status": stats["return_status"],
                "seconds": seconds, "iterations": int(stats["iter_count"])}
