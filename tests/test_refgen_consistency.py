"""The shipped clips obey their own SRBD dynamics between the optimisation's points (sampled at 1 kHz from the
solution each clip stores), their joint velocities are the derivatives of their joint angles, and the
formulation's dynamics rows are not redundant (a rank-deficient constraint Jacobian stalls the solver)."""

import numpy as np
import pytest
from warp_biped.refgen import consistency
from warp_biped.refgen.formulation import build_problem

from warp_biped.paths import MOTIONS_DIR

GAITS = ["walk", "run", "fast_run", "stand"]
FORCE_TOL_G = 0.05  # |sum f - m (a - g)| / (m g)
FLIGHT_TOL = 0.1  # m/s^2 from -9.81 in flight
# m g: max(|f_x|, |f_y|) - mu f_z and -f_z of a stance foot. The pyramid holds on the Bernstein control points
# of every force cubic, so on the whole stance up to the solver's tolerance
CONE_TOL = 1e-3
TORQUE_TOL = 0.02  # m g x 1 m: the angular residual between the points (0.2 g at a 0.1 m lever)


def _solution(gait):
    with np.load(MOTIONS_DIR / f"{gait}.npz") as d:
        if "solution" not in d.files:
            pytest.fail(f"{gait}.npz has no 'solution' field: regenerate the clips (python -m warp_biped.refgen)")
        return build_problem(str(d["gait"]), float(d["speed"]), mu=float(d["mu"])), d["solution"].copy()


@pytest.fixture(scope="module", params=GAITS)
def solved_clip(request):
    prob, x = _solution(request.param)
    return request.param, prob, x, consistency.report(prob, x, rate=1000.0)


def test_linear_momentum_holds_at_1khz(solved_clip):
    gait, _, _, rep = solved_clip
    assert rep["force_g"] < FORCE_TOL_G, (gait, rep)


def test_angular_momentum_holds_at_1khz(solved_clip):
    gait, _, _, rep = solved_clip
    assert rep["torque_mg_m"] < TORQUE_TOL, (gait, rep)


def test_zero_force_in_swing(solved_clip):
    gait, _, _, rep = solved_clip
    assert rep["swing_force"] < 1e-6, (gait, rep)  # at lift-off the force is zero to the solver's tolerance


def test_forces_unilateral_and_inside_friction_pyramid(solved_clip):
    """The problem's friction model is the pyramid |f_x|, |f_y| <= mu f_z; its corners lie outside the cone
    (by up to 0.003 m g on the fast_run, reported as "cone")."""
    gait, _, _, rep = solved_clip
    assert rep["pyramid"] < CONE_TOL and rep["min_fz"] > -CONE_TOL, (gait, rep)


def test_flight_is_ballistic(solved_clip):
    gait, _, _, rep = solved_clip
    if gait in ("run", "fast_run"):
        assert rep["flight_samples"] > 100, (gait, rep)  # 6 flight phases of 0.05 / 0.06 s in 2.4 s
    assert rep["flight_acc"] < FLIGHT_TOL, (gait, rep)


def test_report_catches_a_violation():
    """The check is not vacuous: a solution with one force node scaled breaks the momentum balance."""
    prob, x = _solution("walk")
    t0, t1, _, foff, k0, k1 = prob.feet[0].stances[1]
    bad = x.copy()
    bad[foff + 6 * ((k1 - k0) // 2) + 2] += 0.1  # f_z of a mid-stance node, in m g
    rep = consistency.report(prob, bad, rate=1000.0)
    assert rep["force_g"] > 0.05, rep


@pytest.mark.parametrize("gait", ["walk", "run"])
def test_joint_velocities_are_derivatives_at_1khz(gait):
    from warp_biped.refgen.clips import clip_from_solution

    prob, x = _solution(gait)
    c = clip_from_solution(prob, x, fps=1000.0)
    q = c["joint_pos"][:, 6:].astype(np.float64)
    fd = (q[2:] - q[:-2]) * 500.0
    err = np.abs(fd - c["joint_vel"][1:-1, 6:])
    # 0.1 rad/s where the angles are smooth; samples next to a clip at a joint limit or a touchdown differ by
    # up to their one-sided jump, at most 2 % of the samples
    assert np.quantile(err, 0.98) < 0.1, np.quantile(err, [0.9, 0.98, 1.0])


def test_dynamics_rows_full_rank():
    """The linear-momentum rows at the dynamics points are independent (rank = rows) on a walk and a run."""
    for gait in ("walk", "run"):
        p = build_problem(gait)
        rows = []
        for A, a in p.point_maps():
            if a[34] > 0:  # Q_DYN: a dynamics point; the balance is linear in A x
                rows.append(A[6:9] / p.model.gravity - A[24:27] - A[27:30])
        J = np.concatenate(rows)[:, ~p.fixed]
        sv = np.linalg.svd(J, compute_uv=False)
        assert (sv > 1e-9 * sv[0]).sum() == J.shape[0], (gait, J.shape, sv[-3:])
