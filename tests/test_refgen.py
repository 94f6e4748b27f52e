"""SRBD model, gait optimisation (dynamics, friction, box), Warp/Tape gradients, failure reporting."""

import numpy as np
import pytest
import torch
from warp_biped.refgen import ik
from warp_biped.refgen.formulation import Q_C, Q_P, build_problem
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


@pytest.fixture(scope="module")
def solved():
    probs = [build_problem("walk"), build_problem("run")]
    solver = BatchSolver(probs)
    xs, infos = solver.solve()
    return probs, solver, xs, infos


def test_solution_satisfies_constraints(solved):
    probs, solver, xs, infos = solved
    r = solver.residuals(solver.x).numpy()
    for b, (p, info) in enumerate(zip(probs, infos)):
        assert info.converged and info.violation < 1e-4, info
        assert np.abs(r[b, :, :6]).max() < DYN_TOL
        assert np.abs(r[b, :, 6:N_EQ]).max() < 1e-4  # foot on the tangent of the hip-roll circle (0.2 mm)
        assert r[b, :, 8:18].max() < INEQ_TOL  # unilateral + friction pyramid (mu 0.8)
        assert r[b, :, 18:30].max() < INEQ_TOL  # kinematic box
        assert r[b, :, 30:38].max() < INEQ_TOL  # leg reach (hip-foot distance, hip-roll limit)
        q = p.evaluate(xs[b], p.col_times)
        feet_stance = q[:, Q_P + 2], q[:, Q_P + 5]
        assert min(f.min() for f in feet_stance) > -1e-9  # feet never below flat ground
        assert q[-1, Q_C] == pytest.approx(p.speed * 2.4, abs=1e-9)


def test_solution_independent_numpy_dynamics(solved):
    """Newton-Euler re-evaluated in numpy from the solution: m a = sum f + m g (at the dynamics points)."""
    probs, _, xs, _ = solved
    m = a1_biped_model()
    for p, x in zip(probs, xs):
        assert len(p.dyn_times) == 61 and np.allclose(np.diff(p.dyn_times), 0.04)
        q = p.evaluate(x, p.dyn_times)
        f = (q[:, 24:27] + q[:, 27:30]) * m.mass * m.gravity
        res = m.mass * q[:, 6:9] - f - m.mass * np.array([0, 0, -m.gravity])
        assert np.abs(res).max() / (m.mass * m.gravity) < DYN_TOL


def test_tape_jacobian_matches_finite_differences():
    s = BatchSolver([build_problem("run", 0.9)])
    rng = np.random.default_rng(0)
    x = s.x0 + 0.01 * torch.as_tensor(rng.normal(size=tuple(s.x0.shape)))
    r, jac = s.local_jacobian(x)
    u0 = s._quantities(x)
    np.testing.assert_allclose(r.numpy(), s._run_kernel(u0, s.mu)[0].numpy(), atol=1e-12)
    eps = 1e-6
    for q in range(u0.shape[-1]):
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
                           (["--max-iter", "0"], "--max-iter must be an integer >= 1"),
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

    probs, _, xs, _ = solved
    c = clip_from_solution(probs[0], xs[0], fps=1000.0)
    fd = lambda a: (a[2:].astype(np.float64) - a[:-2]) * 500.0  # noqa: E731
    np.testing.assert_allclose(fd(c["base_pose"][:, :3]), c["base_twist"][1:-1, :3], atol=0.02)
    # at touchdown the central difference straddles the end of the swing: O(1 ms x swing acceleration ~40 m/s^2)
    np.testing.assert_allclose(fd(c["foot_pos"]), c["foot_vel"][1:-1], atol=0.05)


def test_run_joint_angles_continuous_at_1khz(solved):
    """No hip-roll branch flips: at 1 kHz every rear joint moves < 0.02 rad per ms (20 rad/s) in the run.
    (Known gap: the walk still has swings where the foot passes ~1 mm outside the singular circle and the
    optimised roll itself flips by ~0.25 rad within 10 ms, so the walk is not checked here.)"""
    from warp_biped.refgen.clips import clip_from_solution

    probs, _, xs, _ = solved
    c = clip_from_solution(probs[1], xs[1], fps=1000.0)
    q = c["joint_pos"][:, 6:].astype(np.float64)
    assert np.abs(np.diff(q, axis=0)).max() < 0.02


def test_batch_of_perturbed_gaits_converges():
    """Perturbed speeds from the benchmark's draw (python -m warp_biped.refgen --bench, problems 0, 6, 11 of 16).
    Before the multiplier/penalty schedule fix the fast_run (1.351 m/s) ended with the penalty at its cap 1e8:
    updates after steps that only a large damping had made small grew rho x5 each time."""
    from warp_biped.refgen.formulation import GAITS

    gaits = ["walk", "run", "fast_run"]
    rng = np.random.default_rng(0)
    speeds = [GAITS[gaits[i % 3]][4] * rng.uniform(0.9, 1.1) for i in range(16)]
    probs = [build_problem(gaits[i % 3], speeds[i]) for i in (0, 6, 11)]
    _, infos = solve_gaits(probs, raise_on_failure=False)
    assert all(i.converged for i in infos), infos
    assert max(i.iterations for i in infos) < 300
