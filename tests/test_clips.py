"""AMP frame kernel vs an independent numpy reference; shipped clips; malformed clips."""

import math

import numpy as np
import pytest
from warp_biped.kernels.amp_frames import AMP_DIM, compute_amp_frames


def _rotmat_from_axis_angle(axis, angle):
    # Rodrigues, written here rather than taken from the package so the reference is independent
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def _quat_xyzw_from_axis_angle(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([a * math.sin(angle / 2), [math.cos(angle / 2)]])


def _reference_amp(p, R, v, w, q, qd, feet, feet_v, h):
    wb = R.T @ w
    out = np.zeros(31)
    out[0:6] = q[6:12]
    out[6:12] = qd[6:12]
    for k in range(2):
        pb = R.T @ (feet[k] - p)
        out[12 + 3 * k : 15 + 3 * k] = pb
        out[18 + 3 * k : 21 + 3 * k] = R.T @ (feet_v[k] - v) - np.cross(wb, pb)
    out[24:27] = R.T @ v
    out[27:30] = wb
    out[30] = p[2] - h
    return out


def test_amp_frame_matches_numpy_reference():
    rng = np.random.default_rng(0)
    n = 5
    poses, vels, qs, qds, fps, fvs, hs, refs = [], [], [], [], [], [], [], []
    for i in range(n):
        axis = rng.normal(size=3)
        ang = rng.uniform(-3, 3)
        if i == 0:  # the biped pose: trunk pitched -90 deg
            axis, ang = np.array([0.0, 1.0, 0.0]), -math.pi / 2
        R = _rotmat_from_axis_angle(axis, ang)
        quat = _quat_xyzw_from_axis_angle(axis, ang)
        p = rng.normal(size=3)
        v, w = rng.normal(size=3), rng.normal(size=3)
        q, qd = rng.normal(size=12), rng.normal(size=12)
        feet, feet_v = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
        h = rng.normal() * 0.1
        poses.append(np.concatenate([p, quat]))
        vels.append(np.concatenate([v, w]))
        qs.append(q), qds.append(qd), fps.append(feet), fvs.append(feet_v), hs.append(h)
        refs.append(_reference_amp(p, R, v, w, q, qd, feet, feet_v, h))
    got = compute_amp_frames(np.array(poses), np.array(vels), np.array(qs), np.array(qds), np.array(fps),
                             np.array(fvs), np.array(hs))
    assert got.shape == (n, AMP_DIM)
    np.testing.assert_allclose(got, np.array(refs), atol=1e-5)


def test_amp_foot_velocity_is_derivative_of_base_frame_position():
    """[18:24] must be d/dt of [12:18] along a moving, rotating trajectory (finite differences)."""
    dt = 1e-3
    ts = np.array([0.3 - dt, 0.3, 0.3 + dt])

    def state(t):
        ang = 0.7 * t + 0.2
        axis = np.array([0.3, 1.0, -0.2])
        axis = axis / np.linalg.norm(axis)
        p = np.array([0.5 * t, 0.1 * t * t, 0.4 + 0.05 * math.sin(3 * t)])
        v = np.array([0.5, 0.2 * t, 0.15 * math.cos(3 * t)])
        w = 0.7 * axis
        feet = np.array([[0.2 * t, -0.1, 0.02 * t], [0.1, 0.1 + 0.3 * t * t, 0.0]])
        feet_v = np.array([[0.2, 0.0, 0.02], [0.0, 0.6 * t, 0.0]])
        return np.concatenate([p, _quat_xyzw_from_axis_angle(axis, ang)]), np.concatenate([v, w]), feet, feet_v

    s = [state(t) for t in ts]
    z12 = np.zeros((3, 12))
    out = compute_amp_frames(np.array([x[0] for x in s]), np.array([x[1] for x in s]), z12, z12,
                             np.array([x[2] for x in s]), np.array([x[3] for x in s]))
    fd = (out[2, 12:18] - out[0, 12:18]) / (2 * dt)
    np.testing.assert_allclose(out[1, 18:24], fd, atol=2e-3)


# ---- shipped clips ------------------------------------------------------------------------------------------
from warp_biped.refgen.clips import load_clip  # noqa: E402

from warp_biped import robot  # noqa: E402
from warp_biped.paths import MOTIONS_DIR  # noqa: E402

CLIPS = {"walk": 0.5, "run": 1.0, "fast_run": 1.5, "stand": 0.0}


@pytest.fixture(scope="module", params=sorted(CLIPS))
def clip(request):
    return request.param, load_clip(MOTIONS_DIR / f"{request.param}.npz")


def test_clip_distance_and_timing(clip):
    name, c = clip
    assert c.fps >= 50 and c.duration == pytest.approx(2.4, abs=1e-6)
    dist = c.base_pose[-1, 0] - c.base_pose[0, 0]
    assert dist == pytest.approx(CLIPS[name] * 2.4, rel=0.05, abs=1e-4)
    assert c.joint_names == robot.JOINT_NAMES


def _fd(a, dt):
    return (a[2:] - a[:-2]) / (2 * dt)


def test_clip_velocities_match_finite_differences(clip):
    _, c = clip
    dt = 1.0 / c.fps
    # stored velocities are exact spline derivatives; central differences at 50 Hz differ by O(dt * jump in
    # acceleration) at the C1 knots of the base spline and at touchdown (tight check at 1 kHz: test_refgen.py)
    v = c.base_twist[1:-1, :3]
    np.testing.assert_allclose(_fd(c.base_pose[:, :3].astype(np.float64), dt), v, atol=0.25)
    fv = c.foot_vel[1:-1]
    # a stance foot's velocity is exactly 0: samples whose neighbours straddle a touchdown / lift-off differ by
    # O(dt x swing acceleration) and are left out
    moving = np.linalg.norm(c.foot_vel, axis=-1) > 0
    steady = (moving[:-2] == moving[2:])[..., None]
    err = np.abs(_fd(c.foot_pos.astype(np.float64), dt) - fv)
    assert np.all(np.where(steady, err, 0.0) < 0.3), err.max()
    # angular velocity: from the quaternion derivative, w = 2 dq q^-1 (vector part)
    q = c.base_pose[:, 3:7].astype(np.float64)
    dq = _fd(q, dt)
    qc = q[1:-1] * np.array([-1, -1, -1, 1])
    x1, y1, z1, w1 = dq.T
    x2, y2, z2, w2 = qc.T
    w_fd = 2 * np.stack([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                         w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)
    w = c.base_twist[1:-1, 3:]
    np.testing.assert_allclose(w_fd, w, atol=0.1)
    jv = c.joint_vel[1:-1]
    err = np.abs(_fd(c.joint_pos.astype(np.float64), dt) - jv)
    # 95 % of samples within 10 % of the peak rate: the IK is clipped at the hip-roll limit in places, where
    # the rate jumps to zero within one frame
    assert np.quantile(err, 0.95) < 0.1 * np.abs(jv).max() + 0.05


def test_clip_joint_angles_reproduce_feet(clip):
    """FK of the stored rear joint angles (within limits) = stored foot centres within 1 mm."""
    from warp_biped.refgen import ik

    _, c = clip
    rot = np.array([robot.quat_to_matrix(q) for q in c.base_pose[:, 3:7].astype(np.float64)])
    feet_b = np.einsum("tji,tkj->tki", rot, c.foot_pos.astype(np.float64) - c.base_pose[:, None, :3])
    q = c.joint_pos.astype(np.float64)
    assert np.all(q[:, 6:] >= np.tile(ik.LOWER, 2) - 1e-5) and np.all(q[:, 6:] <= np.tile(ik.UPPER, 2) + 1e-5)
    for k, leg in enumerate(robot.REAR_LEGS):
        err = np.linalg.norm(ik.leg_fk(q[:, 6 + 3 * k : 9 + 3 * k], leg) - feet_b[:, k], axis=-1)
        assert err.max() < 1e-3, (leg, err.max())


def test_clip_amp_frames_match_kernel(clip):
    _, c = clip
    got = compute_amp_frames(c.base_pose, c.base_twist, c.joint_pos, c.joint_vel, c.foot_pos, c.foot_vel, 0.0)
    np.testing.assert_allclose(c.amp_frames, got, atol=1e-5)


# ---- malformed clips ----------------------------------------------------------------------------------------
def _write(tmp_path, **changes):
    good = dict(np.load(MOTIONS_DIR / "walk.npz"))
    for k, v in changes.items():
        if v is None:
            good.pop(k)
        else:
            good[k] = v
    p = tmp_path / "bad.npz"
    np.savez(p, **good)
    return p


def test_malformed_clips_raise(tmp_path):
    good = dict(np.load(MOTIONS_DIR / "walk.npz"))
    with pytest.raises(ValueError, match="bad.npz.*missing.*joint_vel"):
        load_clip(_write(tmp_path, joint_vel=None))
    with pytest.raises(ValueError, match="bad.npz.*base_pose.*shape"):
        load_clip(_write(tmp_path, base_pose=good["base_pose"][:, :6]))
    nan = good["foot_pos"].copy()
    nan[3, 0, 1] = np.nan
    with pytest.raises(ValueError, match="bad.npz.*foot_pos.*NaN"):
        load_clip(_write(tmp_path, foot_pos=nan))
    with pytest.raises(ValueError, match="bad.npz.*fps"):
        load_clip(_write(tmp_path, fps=np.float64(30.0)))
    with pytest.raises(ValueError, match="bad.npz.*fps"):
        load_clip(_write(tmp_path, fps=np.float64(0.0)))


def test_clip_base_smooth(clip):
    """No jumps of the base: height change per frame, its third difference (jerk) and the trunk tilt away
    from the nominal biped pose are bounded. (Clips whose dynamics hold only at sample points kept the trunk
    within 1 deg; with the momentum balance holding everywhere, single-foot stance tilts the body by up to
    ~2.5 deg, and the runs' flight and loading move the COM by up to 0.8 m/s vertically.)"""
    from warp_biped.refgen.srbd import a1_biped_model

    _, c = clip
    dt = 1.0 / c.fps
    z = c.base_pose[:, 2].astype(np.float64)
    assert np.abs(np.diff(z)).max() < 0.02
    assert np.abs(np.diff(z, 3)).max() / dt**3 < 2000.0
    r0 = robot.quat_to_matrix(a1_biped_model().trunk_quat_nominal)
    tilt = [math.degrees(math.acos(np.clip((robot.quat_to_matrix(q) @ r0.T)[2, 2], -1, 1)))
            for q in c.base_pose[:, 3:7].astype(np.float64)]
    assert max(tilt) < 3.0
