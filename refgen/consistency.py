"""How well a solved gait obeys its own SRBD dynamics between the optimisation's points: everything sampled on a
fine grid (default 1 kHz) from the solution's splines, in numpy, independent of the solver's residual kernel."""

from __future__ import annotations

import numpy as np

from .clips import euler_zyx_matrix, euler_zyx_rates_to_omega
from .formulation import Q_C, Q_CDD, Q_F, Q_P, Q_TH, Q_THD, Q_THDD, T_TOTAL, GaitProblem


def sample(problem: GaitProblem, x: np.ndarray, rate: float = 1000.0):
    """(times, quantities (T, NQ)) on a grid of `rate` Hz over [0, T]."""
    t = np.arange(int(round(T_TOTAL * rate)) + 1) / rate
    return t, problem.evaluate(x, t)


def angular_residual(problem: GaitProblem, q: np.ndarray) -> np.ndarray:
    """(T, 3) I w_dot + w x I w - sum (p_i - c) x f_i in units of m g x 1 m (world frame, about the COM)."""
    m = problem.model
    th, thd, thdd = q[:, Q_TH : Q_TH + 3], q[:, Q_THD : Q_THD + 3], q[:, Q_THDD : Q_THDD + 3]
    R = euler_zyx_matrix(th)
    w = euler_zyx_rates_to_omega(th, thd)
    eps = 1e-6  # w_dot by a central difference of w(theta(t), theta_dot(t)) along the spline's own derivatives
    w_dot = (euler_zyx_rates_to_omega(th + eps * thd, thd + eps * thdd)
             - euler_zyx_rates_to_omega(th - eps * thd, thd - eps * thdd)) / (2 * eps)
    Iw = np.einsum("tij,jk,tlk->til", R, m.inertia, R)
    lhs = np.einsum("tij,tj->ti", Iw, w_dot) + np.cross(w, np.einsum("tij,tj->ti", Iw, w))
    c = q[:, Q_C : Q_C + 3]
    p, f = q[:, Q_P : Q_P + 6].reshape(-1, 2, 3), q[:, Q_F : Q_F + 6].reshape(-1, 2, 3)
    torque = np.cross(p[:, 0] - c, f[:, 0]) + np.cross(p[:, 1] - c, f[:, 1])
    return lhs / (m.mass * m.gravity) - torque


def report(problem: GaitProblem, x: np.ndarray, rate: float = 1000.0) -> dict:
    """Largest deviations on the fine grid:
    force_g: |sum f - m (a - g)| / (m g); torque_mg_m: the angular residual (m g x 1 m);
    cone / pyramid: largest |f_xy| - mu f_z / max(|f_x|, |f_y|) - mu f_z (m g) of a stance foot (the problem's
    friction model is the pyramid, whose corners lie outside the cone), and smallest f_z; flight_acc: largest
    |c_dd - g| (m/s^2) where no foot is in stance; swing_force: largest |f| of a foot in swing."""
    m = problem.model
    t, q = sample(problem, x, rate)
    acc = q[:, Q_CDD : Q_CDD + 3]
    f = q[:, Q_F : Q_F + 6].reshape(-1, 2, 3)
    g = np.array([0.0, 0.0, -m.gravity])
    force = np.linalg.norm(f.sum(1) - (acc - g) / m.gravity, axis=1)
    stance = problem.stance_mask(t)
    cone = np.linalg.norm(f[..., :2], axis=-1) - problem.mu * f[..., 2]
    pyramid = np.abs(f[..., :2]).max(-1) - problem.mu * f[..., 2]  # the problem's friction model
    flight = ~stance.any(1)
    out = {
        "force_g": float(force.max()),
        "force_rms_g": float(np.sqrt(np.mean(force**2))),
        "torque_mg_m": float(np.abs(angular_residual(problem, q)).max()),
        "cone": float(cone[stance].max()) if stance.any() else 0.0,
        "pyramid": float(pyramid[stance].max()) if stance.any() else 0.0,
        "min_fz": float(f[..., 2][stance].min()) if stance.any() else 0.0,
        "swing_force": float(np.abs(f[~stance]).max()) if (~stance).any() else 0.0,
        "flight_acc": float(np.abs(acc[flight] - g).max()) if flight.any() else 0.0,
        "flight_samples": int(flight.sum()),
    }
    return out
