"""SRBD model, gait optimisation (dynamics, friction, box), Warp/Tape gradients, failure reporting."""

import numpy as np
import pytest
import torch
from warp_biped.refgen import ik
from warp_biped.refgen.formulation import Q_C, Q_DYN, Q_KIN, Q_P, Q_TRQ, Q_WB, build_problem
from warp_biped.refgen.solver import N_EQ, BatchSolver, solve_gaits
from warp_biped.refgen.srbd import a1_biped_model

from warp_biped import robot

DYN_TOL = 1e-3  # force residual / (m g); torque residual / (m g x 0.1 m)
INEQ_TOL = 1e-3  # friction / unilateral in units of m g, box in metres


def test_model_whole_robot_upright():
    m = a1_biped_model()
    assert m.mass == pytest.approx(12.453, abs=1e-6)
    np.testing.assert_allclose(m.inertia, m.inertia.T)
    assert np.all(np.linalg.eigvalsh(m.inertia) > 0)
    # upright, legs stretched along z: pitch/roll inertia far above the trunk-alone values (< 0.07)
    assert m.inertia[0, 0] > 0.2 and m.inertia[1, 1] > 0.2 and m.inertia[2, 2] < m.inertia[0, 0]
    assert 0.4 < m.com_height < robot.BIPED_BASE_HEIGHT
    np.testing.assert_allclose(m.foot_nominal[:, 2], -m.com_height)


def test_kinematic_box_fore_aft_vertical_corners_reachable():
    """x/z corners of the box (at nominal lateral offset) reachable by the legs at nominal COM pose.
    (Lateral: in biped mode the hip-roll axis is vertical, see refgen/srbd.py.)"""
    m = a1_biped_model()
    r_t = robot.quat_to_matrix(m.trunk_quat_nominal)
    for k, leg in enumerate(robot.REAR_LEGS):
        for sx in (-1, 1):
            for sz in (-1, 1):
                contact = m.foot_nominal[k] + m.kin_box_half * np.array([sx, 0, sz])
                centre = contact + np.array([0, 0, m.foot_radius])
                p_b = r_t.T @ (centre - m.trunk_offset)
                ik.leg_ik(p_b[None], leg, clip=False)


def _shipped(gait):
    """The problem and the solved decision vector stored with a shipped clip (the clips are solved by
    `python -m warp_biped.refgen`; re-solving here would cost minutes)."""
    from warp_biped.paths import MOTIONS_DIR

    with np.load(MOTIONS_DIR / f"{gait}.npz") as d:
        return build_problem(str(d["gait"]), float(d["speed"]), mu=float(d["mu"])), d["solution"].copy()


@pytest.fixture(scope="module")
def solved():
    probs, xs = zip(*[_shipped(g) for g in ("walk", "run")])
    solver = BatchSolver(list(probs))
    x = torch.zeros((2, solver.n), dtype=torch.float64)
    for b, xb in enumerate(xs):
        x[b, : len(xb)] = torch.as_tensor(xb)
    solver.x = x
    return list(probs), solver, list(xs)


def test_solution_satisfies_constraints(solved):
    probs, solver, xs = solved
    r = solver.residuals(solver.x).numpy()
    for b, p in enumerate(probs):
        assert np.abs(r[b, :, :6]).max() < DYN_TOL
        assert np.abs(r[b, :, 6:N_EQ]).max() < 1e-4  # foot on the tangent of the hip-roll circle (0.2 mm)
        assert r[b, :, 8:18].max() < INEQ_TOL  # unilateral + friction pyramid (mu 0.8)
        assert r[b, :, 18:30].max() < INEQ_TOL  # kinematic box
        assert r[b, :, 30:38].max() < INEQ_TOL  # leg reach (hip-foot distance, hip-roll limit)
        q = p.evaluate(xs[b], p.col_times)
        feet_stance = q[:, Q_P + 2], q[:, Q_P + 5]
        assert min(f.min() for f in feet_stance) > -1e-9  # feet never below flat ground
        assert q[-1, Q_C] == pytest.approx(p.speed * 2.4, abs=1e-9)


def test_knots_at_contact_events_and_dynamics_points_inside():
    """Every touchdown / lift-off is a spline knot (so no interval mixes contact states), no interval is longer
    than DT_BASE, and each event knot is a dynamics point from both sides."""
    from warp_biped.refgen.formulation import DT_BASE

    for gait in ("walk", "run", "fast_run"):
        p = build_problem(gait)
        assert np.diff(p.knots).max() <= DT_BASE + 1e-12 and np.diff(p.knots).min() > 0.02
        events = [e for fs in p.feet for st in fs.stances for e in st[:2] if 0 < e < 2.4]
        assert events and all(np.abs(p.knots - e).min() < 1e-9 for e in events)
        pts = p.dyn_points()
        for e in events:
            assert sorted(side for t, side, _ in pts if abs(t - e) < 1e-9) == [-1, 1]
        # the quadrature weights integrate a constant over the horizon
        assert sum(w for _, _, w in pts) == pytest.approx(2.4, abs=1e-12)


def test_tape_jacobian_matches_finite_differences():
    s = BatchSolver([build_problem("run", 0.9)])
    rng = np.random.default_rng(0)
    x = s.x0 + 0.01 * torch.as_tensor(rng.normal(size=tuple(s.x0.shape)))
    r, jac = s.local_jacobian(x)
    u0 = s._quantities(x)
    np.testing.assert_allclose(r.numpy(), s._run_kernel(u0, s.mu)[0].numpy(), atol=1e-12)
    eps = 1e-6
    for q in range(u0.shape[-1]):
        if q in (Q_DYN, Q_WB, Q_KIN, Q_TRQ):
            continue  # point weights: constants (zero rows in every map), their columns are never used
        up, um = u0.clone(), u0.clone()
        up[..., q] += eps
        um[..., q] -= eps
        fd = (s._run_kernel(up, s.mu)[0] - s._run_kernel(um, s.mu)[0]) / (2 * eps)
        np.testing.assert_allclose(jac[..., q].numpy(), fd.numpy(), atol=1e-6)


def test_sparse_normal_equations_match_dense():
    """The banded + border Cholesky solves the scattered Gauss-Newton matrix like a dense solve."""
    s = BatchSolver([build_problem("walk"), build_problem("stand")])
    sp, (B, K, S) = s.spd, s.idx.shape
    n = sp.nband + sp.na
    gen = torch.Generator().manual_seed(0)
    h = torch.randn(B, K, S, 7, dtype=torch.float64, generator=gen)
    Hf = torch.zeros(B, sp.size, dtype=torch.float64)
    Hf.scatter_add_(1, s.hflat, (h @ h.mT).reshape(B, -1))
    Hf[:, s.diag_idx] += 1.0
    pos = s.cidx_flat.view(B, K, S)
    dense = torch.zeros(B, n + 1, n + 1, dtype=torch.float64)
    for b in range(B):
        rows = pos[b][:, :, None].expand(-1, -1, S).reshape(-1)
        cols = pos[b][:, None, :].expand(-1, S, -1).reshape(-1)
        dense[b].index_put_((rows, cols), (h[b] @ h[b].mT).reshape(-1), accumulate=True)
    dense = dense[:, :n, :n] + torch.eye(n, dtype=torch.float64)
    g = torch.randn(B, n, dtype=torch.float64, generator=gen)
    sol, ok = sp.solve(Hf, g)
    assert bool(ok.all())
    np.testing.assert_allclose(sol.numpy(), torch.linalg.solve(dense, g[..., None])[..., 0].numpy(), atol=1e-9)


def test_nonconvergence_raises_naming_gait():
    with pytest.raises(RuntimeError, match="fast_run"):
        solve_gaits([build_problem("fast_run")], max_iter=1)


def test_bad_refgen_values_are_refused_before_any_clip_is_written(tmp_path, capsys):
    """`--speeds -1` once solved a backward "walk" and overwrote the shipped clip; a bad second gait failed only
    after the first one's clip was rewritten."""
    from warp_biped.refgen.__main__ import main

    with pytest.raises(ValueError, match=r"walk speed \[m/s\] \(forward\) must be .* >= 0 or None, got -1"):
        build_problem("walk", -1.0)
    with pytest.raises(ValueError, match="mu .* must be a finite number > 0, got nan"):
        build_problem("walk", mu=float("nan"))
    for flags, message in ((["--gaits", "walk", "--speeds", "-1"], "walk speed"),
                           (["--gaits", "walk", "hop"], "unknown gait 'hop'"),
                           (["--gaits", "walk", "--mu", "nan"], "mu (friction coefficient)"),
                           (["--max_iter", "0"], "--max_iter must be an integer >= 1"),
                           (["--device", "cuda:99"], "--device cuda:99: not available here")):
        with pytest.raises(SystemExit):
            main(["--out", str(tmp_path / "clips"), *flags])
        assert message in capsys.readouterr().err
    assert not (tmp_path / "clips").exists(), "nothing written"


def test_stand_converges():
    _, (info,) = solve_gaits([build_problem("stand")])
    assert info.converged


def test_clip_velocities_are_derivatives_at_1khz(solved):
    from warp_biped.refgen.clips import clip_from_solution

    probs, _, xs = solved
    c = clip_from_solution(probs[0], xs[0], fps=1000.0)
    fd = lambda a: (a[2:].astype(np.float64) - a[:-2]) * 500.0  # noqa: E731
    np.testing.assert_allclose(fd(c["base_pose"][:, :3]), c["base_twist"][1:-1, :3], atol=0.02)
    # samples whose neighbours straddle a touchdown / lift-off (a stance foot's velocity is exactly 0) differ by
    # O(1 ms x swing acceleration) and are left out
    moving = np.linalg.norm(c["foot_vel"], axis=-1) > 0
    steady = (moving[:-2] == moving[2:])[..., None]
    err = np.abs(fd(c["foot_pos"]) - c["foot_vel"][1:-1])
    assert np.all(np.where(steady, err, 0.0) < 0.02), err.max()


def test_run_joint_angles_continuous_at_1khz(solved):
    """No hip-roll branch flips: at 1 kHz every rear joint moves < 0.02 rad per ms (20 rad/s) in the run."""
    from warp_biped.refgen.clips import clip_from_solution

    probs, _, xs = solved
    c = clip_from_solution(probs[1], xs[1], fps=1000.0)
    q = c["joint_pos"][:, 6:].astype(np.float64)
    assert np.abs(np.diff(q, axis=0)).max() < 0.02


def test_batch_matches_single_solves():
    """Gaits with different knot counts solved in one batch (padded points) follow the same iterates as alone."""
    from warp_biped.refgen.formulation import GAITS

    probs = [build_problem("walk", GAITS["walk"][4] * 1.05), build_problem("fast_run", GAITS["fast_run"][4] * 0.95)]
    assert len(probs[0].point_times) != len(probs[1].point_times)
    xb, ib = solve_gaits(probs, max_iter=12, raise_on_failure=False)
    for p, x, info in zip(probs, xb, ib):
        (xs,), (i1,) = solve_gaits([p], max_iter=12, raise_on_failure=False)
        np.testing.assert_allclose(x, xs, atol=1e-8)
        assert info.cost == pytest.approx(i1.cost, rel=1e-9)
