"""Closed-form rear-leg IK: round trip, limits, Jacobian, agreement with warp_biped.robot's FK."""

import numpy as np
import pytest
from warp_biped.refgen import ik

from warp_biped import robot


def _random_q(rng, n):
    return rng.uniform(ik.LOWER, ik.UPPER, size=(n, 3))


@pytest.mark.parametrize("leg", ["RR", "RL"])
def test_leg_fk_matches_robot_fk(leg):
    rng = np.random.default_rng(1)
    q = _random_q(rng, 20)
    k = robot.LEGS.index(leg)
    for qi, pi in zip(q, ik.leg_fk(q, leg)):
        full = robot.BIPED_JOINT_POS.astype(np.float64).copy()
        full[3 * k : 3 * k + 3] = qi
        np.testing.assert_allclose(robot.foot_positions_trunk(full)[k], pi, atol=1e-12)


@pytest.mark.parametrize("leg", ["RR", "RL"])
def test_ik_round_trip_and_limits(leg):
    rng = np.random.default_rng(2)
    q = _random_q(rng, 2000)
    target = ik.leg_fk(q, leg)
    sol = ik.leg_ik(target, leg, clip=False)  # raises if any target were missed by > 0.1 mm
    err = np.linalg.norm(ik.leg_fk(sol, leg) - target, axis=-1)
    assert err.max() < 1e-3  # 1 mm
    assert np.all(sol >= ik.LOWER - 1e-9) and np.all(sol <= ik.UPPER + 1e-9)


def test_ik_biped_pose():
    feet = robot.foot_positions_trunk(robot.BIPED_JOINT_POS)[2:4]
    q, _ = ik.rear_legs_ik(feet[None])
    np.testing.assert_allclose(q[0], robot.BIPED_JOINT_POS[6:12], atol=1e-5)


def test_unreachable_target_clipped_or_raises():
    far = np.array([[-0.183 - 0.5, -0.13, 0.0]])
    q = ik.leg_ik(far, "RR", clip=True)
    assert np.all(q >= ik.LOWER - 1e-9) and np.all(q <= ik.UPPER + 1e-9)
    with pytest.raises(ValueError, match="unreachable"):
        ik.leg_ik(far, "RR", clip=False)


@pytest.mark.parametrize("leg", ["RR", "RL"])
def test_jacobian_matches_finite_differences(leg):
    rng = np.random.default_rng(3)
    q = _random_q(rng, 10)
    jac = ik.leg_jacobian(q, leg)
    eps = 1e-6
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = eps
        fd = (ik.leg_fk(q + dq, leg) - ik.leg_fk(q - dq, leg)) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, j], fd, atol=1e-7)


def test_joint_velocities_from_jacobian():
    rng = np.random.default_rng(4)
    q = np.concatenate([_random_q(rng, 5), _random_q(rng, 5)], axis=-1)
    q[:, 2] = np.clip(q[:, 2], -2.4, -1.2)  # away from the knee limits, where IK would clip
    q[:, 5] = np.clip(q[:, 5], -2.4, -1.2)
    qd = rng.normal(size=(5, 6))
    feet = np.stack([ik.leg_fk(q[:, 0:3], "RR"), ik.leg_fk(q[:, 3:6], "RL")], axis=1)
    fv = np.stack([np.einsum("nij,nj->ni", ik.leg_jacobian(q[:, 3 * k : 3 * k + 3], leg), qd[:, 3 * k : 3 * k + 3])
                   for k, leg in enumerate(("RR", "RL"))], axis=1)
    q_ik, qd_ik = ik.rear_legs_ik(feet, fv)
    # the IK may pick another branch (same foot), so compare foot velocities, not joint rates
    for k, leg in enumerate(("RR", "RL")):
        v = np.einsum("nij,nj->ni", ik.leg_jacobian(q_ik[:, 3 * k : 3 * k + 3], leg), qd_ik[:, 3 * k : 3 * k + 3])
        np.testing.assert_allclose(v, fv[:, k], atol=1e-8)


@pytest.mark.parametrize("leg", ["RR", "RL"])
def test_ik_roll_reference(leg):
    """leg_ik_roll: exact with the true roll as reference; with a perturbed one the roll moves no further from
    it than a foot error of tau allows, joints within limits."""
    rng = np.random.default_rng(3)
    q = _random_q(rng, 2000)
    q[:, 1], q[:, 2] = rng.uniform(1.8, 3.0, 2000), rng.uniform(-2.5, -1.0, 2000)
    target = ik.leg_fk(q, leg)
    np.testing.assert_allclose(ik.leg_ik_roll(target, leg, q[:, 0]), q, atol=1e-9)
    sol = ik.leg_ik_roll(target, leg, q[:, 0] + rng.normal(0, 0.05, 2000), tau=5e-4)
    err = np.linalg.norm(ik.leg_fk(sol, leg) - target, axis=-1)
    assert err.max() < 5e-4 + 1e-9
    assert np.all(sol >= ik.LOWER - 1e-9) and np.all(sol <= ik.UPPER + 1e-9)
