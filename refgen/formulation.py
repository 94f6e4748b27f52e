"""TOWR-like gait problem for the SRBD biped (Winkler et al. 2018), reduced to affine maps of a decision vector,
built so that the motion obeys its dynamics everywhere, not only at sample points.

Decision vector x of one problem (fixed phase durations):
  - base: one node per spline knot, [c (3), c_dot (3), c_ddot (3), theta (3), theta_dot (3), theta_ddot (3)];
    c the COM, theta Euler ZYX angles (roll, pitch, yaw) of the SRBD frame relative to the nominal biped pose.
    Quintic Hermite between knots: position, velocity and acceleration are continuous (C2), so the base
    acceleration has no jumps at the knots;
  - knots: every contact event (touchdown, lift-off of either foot) is a knot, and each phase between two
    events is split into equal intervals of at most DT_BASE. So on every interval the set of stance feet is fixed;
  - footholds: per foot and per stance phase (x, y) of the contact point, z = 0 (flat ground); a swing that
    crosses t = 0 or t = T gets a virtual foothold before / after the horizon;
  - forces: per foot and stance phase one node [f (3), f_dot (3)] (units of m g) per knot of the stance, cubic
    Hermite between them, zero in swing. Swing feet follow a cubic Hermite in xy between the two footholds (zero
    end velocities) and a fixed two-piece Hermite bump in z (clearance per gait), so swings add no variables;
  - hip roll: per foot one node per kinematic point (every DT_COL, piecewise linear in between), the roll angle
    of the leg, tied to the foot position by an exact reach condition at the kinematic points, so the roll
    branch of the leg IK is a decision of the optimisation.

Why the dynamics hold between points: on each interval the COM acceleration (quintic position) and every
force (cubic Hermite) are cubic polynomials, so the linear momentum residual is a cubic on each interval,
continuous at the knots except at contact events. Imposed at the 4 Gauss-Lobatto points of every interval (the
knots once, event knots from both sides: GaitProblem.dyn_points) it vanishes on the whole interval; in a flight
interval the COM is ballistic, and a force that starts or stops does so from zero. The angular equation is
nonlinear and holds at those points (the tests bound it in between). A knot's side is chosen explicitly, never
by float rounding of a time. The friction pyramid acts on the 4 Bernstein control points of every force cubic
(GaitProblem.control_points): a cubic lies in the hull of its control points, so the force stays inside the
pyramid, and f_z >= 0, on the whole stance.

Everything the residual kernel needs at a time t is affine in x: quantities(t) = A(t) x + a(t), NQ values
(Q_* layout below). The points are the kinematic grid (every DT_COL: reach, box, friction, hip-roll rows and
roll costs) followed by the dynamics points (dynamics rows, base and force costs with their quadrature weight,
and box / friction rows too). The boundary conditions fix base node variables (initial state at
steady speed or at rest; final x = speed * T), handled as fixed variables by the solver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from warp_biped.checks import check_number

from .srbd import SRBDModel, a1_biped_model

T_TOTAL = 2.4
#: longest base spline interval (s); the phases between contact events are split into equal intervals
DT_BASE = 0.05
DT_COL = 0.01
N_COL = int(round(T_TOTAL / DT_COL)) + 1
#: 4-point Gauss-Lobatto rule on [0, 1]: both ends (the knots, shared by neighbouring intervals) and two inside
LOBATTO_S = np.array([0.0, 0.5 - 0.5 / math.sqrt(5.0), 0.5 + 0.5 / math.sqrt(5.0), 1.0])
LOBATTO_W = np.array([1.0, 5.0, 5.0, 1.0]) / 12.0
NODE = 18  # variables per base node
NQ = 44  # quantities per time, see Q_*
NQ_KERNEL = 38  # the first 38 go to the residual kernel
# Q_P/Q_F/Q_PD: RR 3, RL 3; Q_ROLL / Q_ROLLD: hip-roll angle and its rate (slope of the linear piece) RR, RL.
# Point weights (constant, a(t) only): Q_DYN 1 at dynamics points; Q_WB the square root of the base-cost
# quadrature weight (in units of DT_COL) at dynamics points; Q_KIN 1 at kinematic points (reach equality and
# roll costs); Q_TRQ 1 at dynamics points that carry the angular equation (all but the right-hand copy of an
# event knot). A padding point (batches of gaits with different point counts) has all four zero.
Q_C, Q_CD, Q_CDD, Q_TH, Q_THD, Q_THDD, Q_P, Q_F, Q_ROLL, Q_ROLLD, Q_DYN, Q_WB, Q_KIN, Q_TRQ, Q_PD = (
    0, 3, 6, 9, 12, 15, 18, 24, 30, 32, 34, 35, 36, 37, 38)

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
#: events closer than this (s) are one knot
EVENT_TOL = 1e-9


def hermite(s, h: float):
    """Cubic Hermite weights on [0, h] at s in [0, 1] for (p0, v0, p1, v1): value, 1st, 2nd derivative."""
    s2, s3 = s * s, s * s * s
    w0 = np.array([2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * h, -2 * s3 + 3 * s2, (s3 - s2) * h])
    w1 = np.array([6 * s2 - 6 * s, (3 * s2 - 4 * s + 1) * h, -6 * s2 + 6 * s, (3 * s2 - 2 * s) * h]) / h
    w2 = np.array([12 * s - 6, (6 * s - 4) * h, -12 * s + 6, (6 * s - 2) * h]) / (h * h)
    return w0, w1, w2


# quintic Hermite basis in s for (p0, v0 h, a0 h^2, p1, v1 h, a1 h^2): coefficients of s^0..s^5
_QUINTIC = np.array([
    [1, 0, 0, -10, 15, -6],
    [0, 1, 0, -6, 8, -3],
    [0, 0, 0.5, -1.5, 1.5, -0.5],
    [0, 0, 0, 10, -15, 6],
    [0, 0, 0, -4, 7, -3],
    [0, 0, 0, 0.5, -1, 0.5],
])  # fmt: skip


def quintic(s: float, h: float):
    """Quintic Hermite weights on [0, h] at s in [0, 1] for (p0, v0, a0, p1, v1, a1): value, 1st, 2nd derivative."""
    powers = np.array([s**k for k in range(6)])
    d1 = np.array([k * s ** (k - 1) if k else 0.0 for k in range(6)])
    d2 = np.array([k * (k - 1) * s ** (k - 2) if k > 1 else 0.0 for k in range(6)])
    scale = np.array([1.0, h, h * h, 1.0, h, h * h])
    return (_QUINTIC @ powers) * scale, (_QUINTIC @ d1) * scale / h, (_QUINTIC @ d2) * scale / (h * h)


@dataclass
class FootSchedule:
    swings: list  # [(t0, t1)], may extend beyond [0, T]
    holds: list  # variable offset of each foothold (x, y); len(swings) + 1
    stances: list  # [(t0, t1, hold index, force variable offset, first knot, last knot)] inside [0, T]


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
    knots: np.ndarray  # spline knot times, 0 ... T_TOTAL
    roll: list = field(default_factory=list)  # per foot the variable offset of its N_COL hip-roll nodes
    col_times: np.ndarray = field(default_factory=lambda: np.linspace(0.0, T_TOTAL, N_COL))

    @property
    def n_intervals(self) -> int:
        return len(self.knots) - 1

    def dyn_points(self):
        """The dynamics points as (time, side, quadrature weight s): the 4-point Gauss-Lobatto nodes of every
        interval, each knot once, except at contact events, where a force starts or stops and the knot is taken
        from both sides (side -1: the limit from the left, +1: from the right, 0: a continuous point).
        Why Lobatto and not 4 Gauss points per interval: the linear-momentum residual is a piecewise cubic that
        is continuous at every knot but the events, so 3 values per interval plus one per knot fix it; 4 per
        interval would be redundant rows (a rank-deficient constraint Jacobian, which stalls the solver)."""
        kn = self.knots
        h = np.diff(kn)
        events = {e for fs in self.feet for st in fs.stances for e in st[:2] if 0.0 < e < T_TOTAL}
        out = []
        for j, t in enumerate(kn):
            wl = LOBATTO_W[3] * h[j - 1] if j > 0 else 0.0
            wr = LOBATTO_W[0] * h[j] if j < len(h) else 0.0
            if any(abs(t - e) < 1e-6 for e in events):
                out += [(t, -1, wl), (t, 1, wr)]
            else:
                out.append((t, 0, wl + wr))
            if j < len(h):
                out += [(t + s * h[j], 0, w * h[j]) for s, w in zip(LOBATTO_S[1:3], LOBATTO_W[1:3])]
        return out

    def control_points(self):
        """(time, 1 or 2) per interval: the points whose forces are the interval's inner Bernstein control points
        (friction rows only; the time, 1/3 or 2/3 into the interval, places the other quantities)."""
        kn = self.knots
        return [(kn[j] + c / 3 * (kn[j + 1] - kn[j]), c) for j in range(len(kn) - 1) for c in (1, 2)]

    @property
    def dyn_times(self) -> np.ndarray:
        return np.array([t for t, _, _ in self.dyn_points()])

    @property
    def point_times(self) -> np.ndarray:
        """All residual points: the kinematic grid, the dynamics points, then the force control points."""
        return np.concatenate([self.col_times, self.dyn_times, [t for t, _ in self.control_points()]])

    def interval(self, t: float) -> int:
        return int(min(max(np.searchsorted(self.knots, t, side="right") - 1, 0), self.n_intervals - 1))

    # ---- affine maps ---------------------------------------------------------------------------------
    def quantity_map(self, t: float, kind: str = "kin", weight: float = 0.0, side: int = 0, control: int = 0):
        """(A (NQ, n), a (NQ,)): quantities(t) = A x + a. kind "kin" (kinematic point), "dyn" (dynamics point
        with quadrature weight `weight` in s) or "pad" (no equality, no cost). At a contact event side -1 / +1
        takes the feet's state just before / after it (0: a foot touching down or lifting off counts as in
        stance). control 1 / 2: the forces are the inner Bernstein control points of their cubic on t's interval
        instead of their values (the friction rows on all four control points bound the force on the whole
        interval: a cubic lies in the convex hull of its control points, and the pyramid is convex)."""
        A = np.zeros((NQ, self.n))
        a = np.zeros(NQ)
        t = float(np.clip(t, 0.0, T_TOTAL))
        j = self.interval(t)
        h = self.knots[j + 1] - self.knots[j]
        w0, w1, w2 = quintic((t - self.knots[j]) / h, h)
        for node in range(2):
            base = NODE * (j + node)
            for part, (qv, off) in enumerate(((Q_C, 0), (Q_TH, 9))):
                for d in range(3):
                    for k in range(3):  # position / velocity / acceleration variable of the node
                        col = base + off + 3 * k + d
                        wk = 3 * node + k
                        A[qv + d, col] += w0[wk]
                        A[qv + 3 + d, col] += w1[wk]
                        A[qv + 6 + d, col] += w2[wk]
        for i, fs in enumerate(self.feet):
            self._foot_map(fs, i, t, A, a, side, control)
        # hip roll: piecewise linear between its nodes at the kinematic points
        s = t / DT_COL
        k = min(int(s), N_COL - 2)
        s = s - k
        if s < 1e-9:
            s = 0.0
        elif s > 1 - 1e-9:
            k, s = k + 1, 0.0
        kd = min(k, N_COL - 2)
        for i, off in enumerate(self.roll):
            A[Q_ROLL + i, off + k] += 1.0 - s
            if s > 0.0:
                A[Q_ROLL + i, off + k + 1] += s
            A[Q_ROLLD + i, off + kd] -= 1.0 / DT_COL
            A[Q_ROLLD + i, off + kd + 1] += 1.0 / DT_COL
        if kind == "dyn":
            a[Q_DYN] = 1.0
            a[Q_WB] = math.sqrt(weight / DT_COL)
            # at an event only the force jumps, and the torque jump (p - c) x f follows from it: the angular
            # rows of the right-hand copy would be redundant
            a[Q_TRQ] = 0.0 if side > 0 else 1.0
        elif kind == "kin":
            a[Q_KIN] = 1.0
        elif kind != "pad":
            raise ValueError(f"point kind must be 'kin', 'dyn' or 'pad', got {kind!r}")
        return A, a

    def _foot_map(self, fs: FootSchedule, i: int, t: float, A, a, side: int = 0, control: int = 0):
        for t0, t1, hold, foff, k0, k1 in fs.stances:
            if side < 0 and t0 > 0.0 and abs(t - t0) < 1e-6 or side > 0 and t1 < T_TOTAL and abs(t - t1) < 1e-6:
                continue  # the foot is in swing on this side of the event
            if t0 - EVENT_TOL <= t <= t1 + EVENT_TOL:
                for d in range(2):
                    A[Q_P + 3 * i + d, fs.holds[hold] + d] = 1.0
                j = min(max(self.interval(t), k0), k1 - 1)
                h = self.knots[j + 1] - self.knots[j]
                w0, _, _ = hermite(np.clip((t - self.knots[j]) / h, 0.0, 1.0), h)
                if control:  # Bernstein control points of the Hermite cubic: f0 + h fd0 / 3, f1 - h fd1 / 3
                    w0 = np.array([1.0, h / 3, 0.0, 0.0]) if control == 1 else np.array([0.0, 0.0, 1.0, -h / 3])
                for node in range(2):
                    nb = foff + 6 * (j - k0 + node)
                    for d in range(3):
                        A[Q_F + 3 * i + d, nb + d] += w0[2 * node]
                        A[Q_F + 3 * i + d, nb + 3 + d] += w0[2 * node + 1]
                return
        for k, (s0, s1) in enumerate(fs.swings):
            if s0 - 1e-6 <= t <= s1 + 1e-6:
                dur = s1 - s0
                w0, w1, _ = hermite(min(max((t - s0) / dur, 0.0), 1.0), dur)
                for d in range(2):  # xy: Hermite between the footholds, zero end velocities
                    A[Q_P + 3 * i + d, fs.holds[k] + d] = w0[0]
                    A[Q_P + 3 * i + d, fs.holds[k + 1] + d] = w0[2]
                    A[Q_PD + 3 * i + d, fs.holds[k] + d] = w1[0]
                    A[Q_PD + 3 * i + d, fs.holds[k + 1] + d] = w1[2]
                half = dur / 2  # z: 0 -> clearance (zero velocity at the apex) -> 0
                s = min(max(t - s0, 0.0), dur)
                if s <= half:
                    z0, z1, _ = hermite(s / half, half)
                    a[Q_P + 3 * i + 2], a[Q_PD + 3 * i + 2] = z0[2] * self.clearance, z1[2] * self.clearance
                else:
                    z0, z1, _ = hermite((s - half) / half, half)
                    a[Q_P + 3 * i + 2], a[Q_PD + 3 * i + 2] = z0[0] * self.clearance, z1[0] * self.clearance
                return
        raise AssertionError(f"t={t} in neither stance nor swing")

    def point_maps(self):
        """[(A, a)] per residual point (point_times order)."""
        maps = [self.quantity_map(t, "kin") for t in self.col_times]
        maps += [self.quantity_map(t, "dyn", w, side) for t, side, w in self.dyn_points()]
        maps += [self.quantity_map(t, "pad", control=c) for t, c in self.control_points()]
        return maps

    def collocation_maps(self, n_points: int | None = None):
        """Per residual point the compressed map: idx (K, S) variable ids, A (K, NQ_KERNEL, S), a (K, NQ_KERNEL);
        S the largest support (padded with column 0 and zero weights). n_points >= the problem's own count
        pads with copies of the last kinematic point marked "pad" (no equality, no cost)."""
        maps = self.point_maps()
        if n_points is not None:
            if n_points < len(maps):
                raise ValueError(f"n_points {n_points} < the {len(maps)} points of the {self.gait} problem")
            pad = self.quantity_map(T_TOTAL, "pad")
            maps += [pad] * (n_points - len(maps))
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

    def stance_mask(self, times: np.ndarray) -> np.ndarray:
        """(len(times), 2) bool: foot in stance (inside a stance phase; its touchdown and lift-off excluded, the
        horizon's ends included)."""
        out = np.zeros((len(times), 2), bool)
        for i, fs in enumerate(self.feet):
            for t0, t1, *_ in fs.stances:
                after = (times > t0 + EVENT_TOL) | (t0 <= 0.0)
                before = (times < t1 - EVENT_TOL) | (t1 >= T_TOTAL)
                out[:, i] |= after & before & (times >= t0 - EVENT_TOL) & (times <= t1 + EVENT_TOL)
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


def _knots(swings_per_foot) -> np.ndarray:
    """Every contact event inside (0, T) is a knot; each phase between events is split into equal intervals of
    at most DT_BASE."""
    events = [0.0, T_TOTAL] + [t for sw in swings_per_foot for s in sw for t in s if 0.0 < t < T_TOTAL]
    events = np.sort(np.array(events))
    ev = [events[0]]
    for t in events[1:]:
        if t - ev[-1] > EVENT_TOL:
            ev.append(t)
    ev[-1] = T_TOTAL
    knots = [0.0]
    for a, b in zip(ev[:-1], ev[1:]):
        m = max(1, math.ceil((b - a) / DT_BASE - 1e-9))
        knots += [a + (b - a) * (i + 1) / m for i in range(m)]
    return np.array(knots)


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
    swings = [_swings(gait, i) for i in range(2)]
    knots = _knots(swings)
    n = NODE * len(knots)
    feet = []
    for sw in swings:
        holds = []
        for _ in range(len(sw) + 1):
            holds.append(n)
            n += 2
        stances = []
        bounds = [-np.inf] + [v for s in sw for v in s] + [np.inf]
        for h in range(len(sw) + 1):
            t0, t1 = max(bounds[2 * h], 0.0), min(bounds[2 * h + 1], T_TOTAL)
            if t1 - t0 > EVENT_TOL:
                k0 = int(np.argmin(np.abs(knots - t0)))
                k1 = int(np.argmin(np.abs(knots - t1)))
                stances.append((t0, t1, h, n, k0, k1))
                n += 6 * (k1 - k0 + 1)
        feet.append(FootSchedule(sw, holds, stances))
    roll = []
    for _ in range(2):
        roll.append(n)
        n += N_COL
    prob = GaitProblem(gait, speed, mu, model, n, feet, np.zeros(n), np.zeros(n, bool), GAITS[gait][3], knots,
                       roll)
    _initial_guess_and_bounds(prob)
    return prob


def _initial_roll(p: GaitProblem):
    """Hip-roll nodes of the initial guess: per kinematic point the angle halfway between the two exact roll
    branches of the initial foot position (atan2 of the foot's lateral / vertical offset from the hip in the
    trunk frame). Starting every node on a smooth curve between the branches lets the solver keep one branch
    through a stance; from rolls at 0 each node picks its own branch, and the roll flips between them."""
    from warp_biped import robot

    from . import ik
    from .clips import _kinematics

    feet_b = _kinematics(p, p.x0, p.col_times)[-1]
    lim = float(robot.JOINT_UPPER[6]) - 0.1
    for i, leg in enumerate(robot.REAR_LEGS):
        side = 1.0 if leg[1] == "L" else -1.0
        d = feet_b[:, i] - ik.hip_position(leg)
        p.x0[p.roll[i] : p.roll[i] + N_COL] = np.clip(np.arctan2(side * d[:, 2], side * d[:, 1]), -lim, lim)


def _initial_guess_and_bounds(p: GaitProblem):
    m, h, v = p.model, p.model.com_height, p.speed
    x = p.x0
    for j, t in enumerate(p.knots):
        x[NODE * j : NODE * j + 3] = [v * t, 0.0, h]
        x[NODE * j + 3] = v
    # boundary: initial COM, forward/lateral velocity and orientation; final x, forward velocity and orientation
    last = NODE * (len(p.knots) - 1)
    for col in (0, 1, 2, 3, 4, 9, 10, 11, last + 0, last + 3, last + 9, last + 10, last + 11):
        p.fixed[col] = True
    if v == 0.0:  # at rest: also zero vertical / angular rates and accelerations at both ends, same final position
        for base in (0, last):
            p.fixed[base : base + NODE] = True
        x[last + 1], x[last + 2] = 0.0, h
    loaded = np.zeros((len(p.knots), 2))  # feet that carry load at each knot (not at their touchdown / lift-off)
    for i, fs in enumerate(p.feet):
        for t0, t1, _, _, k0, k1 in fs.stances:
            loaded[k0 + (t0 > 0) : k1 + (t1 >= T_TOTAL), i] = 1.0
    for i, fs in enumerate(p.feet):
        nominal = m.foot_nominal[i]
        times = [0.0] + [0.5 * (a + b) for a, b in zip([s[1] for s in fs.swings], [s[0] for s in fs.swings[1:]])]
        if fs.swings:
            half_stance = 0.5 * (GAITS[p.gait][0] - GAITS[p.gait][1])
            times = [fs.swings[0][0] - half_stance] + times[1:] + [fs.swings[-1][1] + half_stance]
        in_horizon = {st[2] for st in fs.stances}
        for k, hold in enumerate(fs.holds):
            tk = times[k] if fs.swings else T_TOTAL / 2
            x[hold : hold + 2] = [v * tk + nominal[0], nominal[1]]
            # a virtual foothold (its stance lies outside [0, T]) enters only a swing that the horizon cuts: free,
            # nothing bounds it and the swing foot's velocity at the horizon's end grows without limit; it stays at
            # the steady-speed step instead
            p.fixed[hold : hold + 2] = k not in in_horizon
        for _, _, _, foff, k0, k1 in fs.stances:
            for node, kn in enumerate(range(k0, k1 + 1)):
                if loaded[kn, i]:
                    x[foff + 6 * node + 2] = 1.0 / loaded[kn].sum()
    _initial_roll(p)


# ---- structure for the sparse solver ---------------------------------------------------------------------
def variable_times(p: GaitProblem):
    """(time (n,), span (n,)): per variable a time key (s) and the length of the interval over which it acts
    (base and force node: its two spline intervals; foothold: stance plus the neighbouring swings). The solver
    orders short-span variables by time (a banded system) and puts long-span ones in a dense border."""
    t = np.zeros(p.n)
    span = np.zeros(p.n)
    kn = p.knots
    for j, tj in enumerate(kn):
        t[NODE * j : NODE * j + NODE] = tj
        span[NODE * j : NODE * j + NODE] = kn[min(j + 1, len(kn) - 1)] - kn[max(j - 1, 0)]
    for fs in p.feet:
        for h in fs.holds:
            span[h : h + 2] = np.inf
        for t0, t1, _, foff, k0, k1 in fs.stances:
            for node, j in enumerate(range(k0, k1 + 1)):
                t[foff + 6 * node : foff + 6 * node + 6] = kn[j]
                span[foff + 6 * node : foff + 6 * node + 6] = kn[min(j + 1, len(kn) - 1)] - kn[max(j - 1, 0)]
    for off in p.roll:
        t[off : off + N_COL] = np.arange(N_COL) * DT_COL
        span[off : off + N_COL] = 2 * DT_COL
    return t, span
