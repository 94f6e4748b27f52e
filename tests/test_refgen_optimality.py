"""refgen's problem written again in CasADi (refgen/independent.py) agrees with the Warp kernel row by row, and
the shipped clips' cost is within 5 % of IPOPT's optimum of the same problem. Needs the optional extra casadi;
the IPOPT solves take 10-20 minutes per gait on 2 cores, so they run only with REFGEN_IPOPT=1 (docs/refgen.md
has the last results).
"""

import os

import numpy as np
import pytest
import torch
from warp_biped.refgen.formulation import build_problem
from warp_biped.refgen.solver import N_EQ, N_INEQ, BatchSolver

from warp_biped.paths import MOTIONS_DIR

casadi = pytest.importorskip("casadi")
from warp_biped.refgen import independent  # noqa: E402


def _shipped(gait):
    with np.load(MOTIONS_DIR / f"{gait}.npz") as d:
        return build_problem(str(d["gait"]), float(d["speed"]), mu=float(d["mu"])), d["solution"].copy()


@pytest.mark.parametrize("gait", ["walk", "fast_run"])
def test_casadi_rows_match_kernel(gait):
    p = build_problem(gait)
    res, K = independent.residual_function(p)
    rng = np.random.default_rng(1)
    x = p.x0 + 0.02 * rng.normal(size=p.n)
    rk = BatchSolver([p]).residuals(torch.as_tensor(x)[None]).numpy()[0]
    np.testing.assert_allclose(np.asarray(res(x)), rk[:K], atol=1e-11)


@pytest.mark.skipif(os.environ.get("REFGEN_IPOPT") != "1", reason="IPOPT solves take minutes: REFGEN_IPOPT=1")
@pytest.mark.parametrize("gait", ["walk", "run", "fast_run"])
def test_cost_within_5_percent_of_ipopt(gait):
    p, x = _shipped(gait)
    r = BatchSolver([p]).residuals(torch.as_tensor(x)[None]).numpy()[0]
    cost = 0.5 * float((r[:, N_EQ + N_INEQ :] ** 2).sum())
    _, info = independent.solve_ipopt(p)
    assert info["violation"] < 1e-6, info
    assert cost <= 1.05 * info["cost"], (gait, cost, info)
