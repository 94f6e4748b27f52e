"""TOWR-like gait problem for the SRBD biped (Winkler et al. 2018), reduced to affine maps of a decision vector.

Decision vector x of one problem (all polynomials cubic Hermite, fixed durations):
  - base: N_BASE + 1 nodes every DT_BASE, each [c (3), c_dot (3), theta (3), theta_dot (3)]; c the COM,
    theta Euler ZYX angles (roll, pitch, yaw) of the SRBD frame relative to the nominal biped pose;
  - footholds: per foot and per stance phase (x, y) of the contact point, z = 0 (flat ground); a swing that
    crosses t = 0 or t = T gets a virtual foothold before / after the horizon;
  - forces: per foot and stance phase N_FORCE_POLYS polynomials, nodes [f (3), f_dot (3)] in units of m g;
    the force is zero in swing. Swing feet follow a cubic Hermite in xy between the two footholds (zero
    end velocities) and a fixed two-piece Hermite bump in z (clearance per gait), so swings add no variables;
  - hip roll: per foot one node per collocation point (piecewise linear in between), the roll angle of the
    leg; the solver ties it to the foot position (an exact reach condition) so that the roll branch of the
    leg IK is a continuous decision of the optimisation rather than a choice made afterwards.

Everything the residual kernels need at a time t is affine in x: quantities(t) = A(t) x + a(t), NQ values
(Q_* layout below). Collocation points are every DT_COL over [0, T]. The boundary conditions fix base
node variables (initial state at steady speed or at rest; final x = speed * T), so they are handled as fixed
variables by the solver rather than as constraints.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from warp_biped.checks import check_number

from .srbd import SRBDModel, a1_biped_model

T_TOTAL = 2.4
DT_BASE = 0.05
DT_COL = 0.01
#: the dynamics rows are collocated on a coarser grid (every DT_DYN) than the kinematic ones (every DT_COL):
#: dense dynamics over-constrain the C1 base spline against the stance force polynomials
DT_DYN = 0.04
N_BASE = int(round(T_TOTAL / DT_BASE))
N_COL = int(round(T_TOTAL / DT_COL)) + 1
N_FORCE_POLYS = 2
NQ = 41  # quantities per time, see Q_*
NQ_KERNEL = 35  # the first 35 go to the residual kernel
# Q_P/Q_F/Q_PD: RR 3, RL 3; Q_ROLL / Q_ROLLD: hip-roll angle and its rate (slope of the linear piece) RR, RL;
# Q_DYN: weight of the dynamics rows at this time (constant: 1 on the DT_DYN grid, else 0)
Q_C, Q_CD, Q_CDD, Q_TH, Q_THD, Q_THDD, Q_P, Q_F, Q_ROLL, Q_ROLLD, Q_DYN, Q_PD = (
    0, 3, 6, 9, 12, 15, 18, 24, 30, 32, 34, 35)

#: gait name -> (period s, swing duration s, RL phase lag as a fraction of the period, swing clearance m,
#: default speed m/s). walk: 2 x 0.07 s double support per cycle; run/fast_run: 2 x 0.05 / 0.06 s flight.
GAITS = {
    "stand": (None, None, None, 0.0, 0.0),
    "walk": (0.5, 0.18, 0.5, 0.04, 0.5),
    "run": (0.4, 0.25, 0.5, 0.06, 1.0),
    "fast_run": (0.36, 0.24, 0.5, 0.06, 1.5),
}
#: first swing start of RR (s) per gait
FIRST_SWING = {"walk": 0.1, "run": 0.15, "fast_run": 0.12}


def hermite(s: float, h: float):
    """Cubic Hermite weights on [0, h] at s in [0, 1] for (p0, v0, p1, v1): value, 1st, 2nd derivative."""
    s2, s3 = s * s, s * s * s
    w0 = np.array([2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * h, -2 * s3 + 3 * s2, (s3 - s2) * h])
    w1 = np.array([6 * s2 - 6 * s, (3 * s2 - 4 * s + 1) * h, -6 * s2 + 6 * s, (3 * s2 - 2 * s) * h]) / h
    w2 = np.array([12 * s - 6, (6 * s - 4) * h, -12 * s + 6, (6 * s - 2) * h]) / (h * h)
    return w0, w1, w2


@dataclass
class FootSchedule:
    swings: list  # [(t0, t1)], may extend beyond [0, T]
    holds: list  # variable offset of each foothold (x, y); len(swings) + 1
    stances: list  # [(t0, t1, hold index, force variable offset)] inside [0, T], positive duration


@dataclass
class GaitProblem:
    gait: str
    speed: float
    mu: float
    model: SRBDModel
    n: int
    feet: list
    x0: np.ndarray
    fixed: np.ndarray  # bool (n,): variables set by the boundary conditions
    clearance: float
    roll: list = field(default_factory=list)  # per foot the variable offset of its N_COL hip-roll nodes
    col_times: np.ndarray = field(default_factory=lambda: np.linspace(0.0, T_TOTAL, N_COL))

    @property
    def dyn_times(self) -> np.ndarray:
        """The collocation times at which the dynamics rows act (every DT_DYN)."""
        return self.col_times[:: int(round(DT_DYN / DT_COL))]

    # ---- affine maps ---------------------------------------------------------------------------------
    def quantity_map(self, t: float):
        """(A (NQ, n), a (NQ,)): quantities(t) = A x + a."""
        A = np.zeros((NQ, self.n))
        a = np.zeros(NQ)
        t = float(np.clip(t, 0.0, T_TOTAL))
        j = min(int(t / DT_BASE), N_BASE - 1)
        w0, w1, w2 = hermite((t - j * DT_BASE) / DT_BASE, DT_BASE)
        for node, (iw0, iw1, iw2) in enumerate(zip(w0.reshape(2, 2), w1.reshape(2, 2), w2.reshape(2, 2))):
            base = 12 * (j + node)
            for d in range(3):
                for part, off in ((0, 0), (1, 6)):  # c and theta share the node layout [pos 3, vel 3]
                    qv = (Q_C, Q_TH)[part]
                    for k in range(2):  # value / derivative variable of the node
                        col = base + off + 3 * k + d
                        A[qv + d, col] += iw0[k]
                        A[qv + 3 + d, col] += iw1[k]
                        A[qv + 6 + d, col] += iw2[k]
        for i, fs in enumerate(self.feet):
            self._foot_map(fs, i, t, A, a)
        # hip roll: piecewise linear between its nodes at the collocation times
        s = t / DT_COL
        k = min(int(s), N_COL - 2)
        s = s - k
        if s < 1e-9:
            s = 0.0
        elif s > 1 - 1e-9:
            k, s = k + 1, 0.0
        kd = min(k, N_COL - 2)
        ratio = int(round(DT_DYN / DT_COL))
        if s == 0.0 and k % ratio == 0:
            a[Q_DYN] = 1.0
        for i, off in enumerate(self.roll):
            A[Q_ROLL + i, off + k] += 1.0 - s
            if s > 0.0:
                A[Q_ROLL + i, off + k + 1] += s
            A[Q_ROLLD + i, off + kd] -= 1.0 / DT_COL
            A[Q_ROLLD + i, off + kd + 1] += 1.0 / DT_COL
        return A, a

    def _foot_map(self, fs: FootSchedule, i: int, t: float, A, a):
        for t0, t1, hold, foff in fs.stances:
            if t0 - 1e-9 <= t <= t1 + 1e-9:
                for d in range(2):
                    A[Q_P + 3 * i + d, fs.holds[hold] + d] = 1.0
                h = (t1 - t0) / N_FORCE_POLYS
                p = min(int((t - t0) / h), N_FORCE_POLYS - 1)
                w0, _, _ = hermite(np.clip((t - t0 - p * h) / h, 0.0, 1.0), h)
                for node in range(2):
                    nb = foff + 6 * (p + node)
                    for d in range(3):
                        A[Q_F + 3 * i + d, nb + d] += w0[2 * node]
                        A[Q_F + 3 * i + d, nb + 3 + d] += w0[2 * node + 1]
                return
        for k, (s0, s1) in enumerate(fs.swings):
            if s0 <= t <= s1:
                dur = s1 - s0
                w0, w1, _ = hermite((t - s0) / dur, dur)
                for d in range(2):  # xy: Hermite between the footholds, zero end velocities
                    A[Q_P + 3 * i + d, fs.holds[k] + d] = w0[0]
                    A[Q_P + 3 * i + d, fs.holds[k + 1] + d] = w0[2]
                    A[Q_PD + 3 * i + d, fs.holds[k] + d] = w1[0]
                    A[Q_PD + 3 * i + d, fs.holds[k + 1] + d] = w1[2]
                half = dur / 2  # z: 0 -> clearance (zero velocity at the apex) -> 0
                s = t - s0
                if s <= half:
                    z0, z1, _ = hermite(s / half, half)
                    a[Q_P + 3 * i + 2], a[Q_PD + 3 * i + 2] = z0[2] * self.clearance, z1[2] * self.clearance
                else:
                    z0, z1, _ = hermite((s - half) / half, half)
                    a[Q_P + 3 * i + 2], a[Q_PD + 3 * i + 2] = z0[0] * self.clearance, z1[0] * self.clearance
                return
        raise AssertionError(f"t={t} in neither stance nor swing")

    def collocation_maps(self):
        """Per collocation point the compressed map: idx (K, S) variable ids, A (K, NQ_KERNEL, S), a (K,
        NQ_KERNEL); S the largest support (padded with column 0 and zero weights)."""
        maps = [self.quantity_map(t) for t in self.col_times]
        supports = [np.nonzero(np.any(A[:NQ_KERNEL] != 0, axis=0))[0] for A, _ in maps]
        s_max = max(len(s) for s in supports)
        idx = np.zeros((len(maps), s_max), dtype=np.int64)
        Al = np.zeros((len(maps), NQ_KERNEL, s_max))
        al = np.zeros((len(maps), NQ_KERNEL))
        for k, ((A, a), sup) in enumerate(zip(maps, supports)):
            idx[k, : len(sup)] = sup
            Al[k, :, : len(sup)] = A[:NQ_KERNEL, sup]
            al[k] = a[:NQ_KERNEL]
        return idx, Al, al

    def evaluate(self, x: np.ndarray, times: np.ndarray) -> np.ndarray:
        """(len(times), NQ) quantities for a solution x (forces in units of m g)."""
        out = np.zeros((len(times), NQ))
        for k, t in enumerate(times):
            A, a = self.quantity_map(t)
            out[k] = A @ x + a
        return out


def _swings(gait: str, foot: int):
    period, swing, lag, _, _ = GAITS[gait]
    if period is None:
        return []
    start = FIRST_SWING[gait] + foot * lag * period
    out = []
    for k in range(-2, int(T_TOTAL / period) + 3):
        s0 = start + k * period
        s1 = s0 + swing
        if s1 > 1e-9 and s0 < T_TOTAL - 1e-9:
            out.append((s0, s1))
    return out


def build_problem(gait: str, speed: float | None = None, mu: float = 0.8, model: SRBDModel | None = None):
    """The problem for one gait; speed defaults to GAITS[gait][4]."""
    if gait not in GAITS:
        raise ValueError(f"unknown gait {gait!r}: expected one of {sorted(GAITS)}")
    check_number(speed, f"{gait} speed [m/s] (forward)", 0, allow_none=True)
    check_number(mu, "mu (friction coefficient)", 0, low_open=True)
    model = model or a1_biped_model()
    speed = float(GAITS[gait][4] if speed is None else speed)
    if gait == "stand":
        speed = 0.0
    n = 12 * (N_BASE + 1)
    feet = []
    for i in range(2):
        sw = _swings(gait, i)
        holds = []
        for _ in range(len(sw) + 1):
            holds.append(n)
            n += 2
        stances = []
        bounds = [-np.inf] + [v for s in sw for v in s] + [np.inf]
        for h in range(len(sw) + 1):
            t0, t1 = max(bounds[2 * h], 0.0), min(bounds[2 * h + 1], T_TOTAL)
            if t1 - t0 > 1e-9:
                stances.append((t0, t1, h, n))
                n += 6 * (N_FORCE_POLYS + 1)
        feet.append(FootSchedule(sw, holds, stances))
    roll = []
    for _ in range(2):
        roll.append(n)
        n += N_COL
    prob = GaitProblem(gait, speed, mu, model, n, feet, np.zeros(n), np.zeros(n, bool), GAITS[gait][3], roll)
    _initial_guess_and_bounds(prob)
    return prob


def _initial_guess_and_bounds(p: GaitProblem):
    m, h, v = p.model, p.model.com_height, p.speed
    x = p.x0
    for j in range(N_BASE + 1):
        t = j * DT_BASE
        x[12 * j : 12 * j + 3] = [v * t, 0.0, h]
        x[12 * j + 3] = v
    # boundary: initial COM, forward/lateral velocity and orientation; final x, forward velocity and orientation
    last = 12 * N_BASE
    for col in (0, 1, 2, 3, 4, 6, 7, 8, last + 0, last + 3, last + 6, last + 7, last + 8):
        p.fixed[col] = True
    if v == 0.0:  # at rest: also zero vertical and angular rates at both ends, and the same final position
        for col in (5, 9, 10, 11, last + 1, last + 2, last + 4, last + 5, last + 9, last + 10, last + 11):
            p.fixed[col] = True
        x[last + 1], x[last + 2] = 0.0, h
    for i, fs in enumerate(p.feet):
        nominal = m.foot_nominal[i]
        times = [0.0] + [0.5 * (a + b) for a, b in zip([s[1] for s in fs.swings], [s[0] for s in fs.swings[1:]])]
        if fs.swings:
            half_stance = 0.5 * (GAITS[p.gait][0] - GAITS[p.gait][1])
            times = [fs.swings[0][0] - half_stance] + times[1:] + [fs.swings[-1][1] + half_stance]
        for k, hold in enumerate(fs.holds):
            tk = times[k] if fs.swings else T_TOTAL / 2
            x[hold : hold + 2] = [v * tk + nominal[0], nominal[1]]
        for t0, t1, _, foff in fs.stances:
            for node in range(N_FORCE_POLYS + 1):
                x[foff + 6 * node + 2] = 0.5  # half the weight on each foot


# ---- structure for the sparse solver ---------------------------------------------------------------------
def variable_times(p: GaitProblem):
    """(time (n,), span (n,)): per variable a time key (s) and the length of the interval over which it acts
    (base node: its two spline intervals; force node: its polynomial pieces; foothold: stance plus the
    neighbouring swings). The solver orders short-span variables by time (a banded system) and puts long-span
    ones (footholds, the stand's long force polynomials) in a dense border."""
    t = np.zeros(p.n)
    span = np.zeros(p.n)
    for j in range(N_BASE + 1):
        t[12 * j : 12 * j + 12] = j * DT_BASE
        span[12 * j : 12 * j + 12] = 2 * DT_BASE
    for fs in p.feet:
        for h in fs.holds:
            span[h : h + 2] = np.inf
        for t0, t1, _, foff in fs.stances:
            h = (t1 - t0) / N_FORCE_POLYS
            for node in range(N_FORCE_POLYS + 1):
                t[foff + 6 * node : foff + 6 * node + 6] = t0 + node * h
                span[foff + 6 * node : foff + 6 * node + 6] = 2 * h
    for off in p.roll:
        t[off : off + N_COL] = np.arange(N_COL) * DT_COL
        span[off : off + N_COL] = 2 * DT_COL
    return t, span


def knot_jump_maps(p: GaitProblem):
    """Jumps of the base acceleration (COM 3, Euler angles 3) across the interior spline knots, affine in x:
    per knot j = 1..N_BASE-1, idx (N_BASE-1, 36) the variables of nodes j-1, j, j+1 and D (N_BASE-1, 6, 36)
    with jump = D x[idx] (cubic Hermite splines are C1, the acceleration jumps at the knots)."""
    _, _, w2_end = hermite(1.0, DT_BASE)  # second derivative at the end of the interval before the knot
    _, _, w2_start = hermite(0.0, DT_BASE)  # and at the start of the interval after it
    # jump = c_dd(start of [j, j+1]) - c_dd(end of [j-1, j]); weights per (node j-1, j, j+1) x (pos, vel)
    w = np.zeros((3, 2))
    w[0] -= w2_end[0:2]
    w[1] -= w2_end[2:4]
    w[1] += w2_start[0:2]
    w[2] += w2_start[2:4]
    nk = N_BASE - 1
    idx = np.zeros((nk, 36), np.int64)
    D = np.zeros((nk, 6, 36))
    for kk, j in enumerate(range(1, N_BASE)):
        for node in range(3):
            base = 12 * (j - 1 + node)
            idx[kk, 12 * node : 12 * node + 12] = np.arange(base, base + 12)
            for part in range(2):  # c (offset 0) and theta (offset 6)
                for d in range(3):
                    for kv in range(2):  # value, derivative variable
                        D[kk, 3 * part + d, 12 * node + 6 * part + 3 * kv + d] = w[node, kv]
    return idx, D
