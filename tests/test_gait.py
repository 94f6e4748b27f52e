"""Gait measures (warp_biped.gait) on a synthetic gait of known numbers, on the shipped clips, and the CLI
(tools/gait_measures.py) on the shipped teacher."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

torch.set_num_threads(1)

from warp_biped import gait, robot  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DT = 0.02
STRIDE, STANCE = 40, 24  # steps: 0.8 s stride, 0.48 s stance, 0.32 s swing


def _quat_mul(a, b):
    """Hamilton product of xyzw quaternions (..., 4)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], -1)


def _axis_quat(axis, angle):
    q = np.zeros(np.shape(angle) + (4,))
    q[..., axis] = np.sin(np.asarray(angle) / 2)
    q[..., 3] = np.cos(np.asarray(angle) / 2)
    return q


def _synthetic(strides=5, robots=(0, 7), swing_h=0.05, radius=0.02, roll_amp=0.03, pitch_amp=0.02):
    """An alternating biped gait sampled at DT: each foot STANCE of every STRIDE steps on the ground (the two feet
    half a stride apart), in swing a sine arc of height swing_h; the trunk rolls and pitches with one sine per
    stride; a third robot fell (garbage data). Returns the Trajectory and the numbers it was built with."""
    t_steps = strides * STRIDE
    n = len(robots) + 1
    foot_z = np.full((t_steps, n, 2), radius)
    contact = np.zeros((t_steps, n, 2), bool)
    for i, off in enumerate(robots):
        for k, half in enumerate((0, STRIDE // 2)):
            j = (np.arange(t_steps) + off + half) % STRIDE
            contact[:, i, k] = j < STANCE
            u = (j - STANCE) / (STRIDE - STANCE)
            foot_z[:, i, k] = np.where(j < STANCE, radius, radius + swing_h * np.sin(np.pi * u))
    rng = np.random.default_rng(0)
    foot_z[:, -1] = rng.uniform(0, 0.3, (t_steps, 2))
    contact[:, -1] = rng.uniform(size=(t_steps, 2)) < 0.5
    phase = 2 * np.pi * np.arange(t_steps) / STRIDE
    roll, pitch = roll_amp * np.sin(phase), pitch_amp * np.cos(phase)
    # trunk = R_y(pitch) R_x(roll) R_nominal: Z-Y-X angles (yaw 0) of the biped frame
    q = _quat_mul(_quat_mul(_axis_quat(1, pitch), _axis_quat(0, roll)), robot.BIPED_BASE_QUAT.astype(np.float64))
    quat = np.repeat(q[:, None], n, axis=1)
    amps = np.linspace(0.1, 0.6, 12)
    joint_pos = np.repeat((robot.BIPED_JOINT_POS + amps * np.sin(phase)[:, None])[:, None], n, axis=1)
    # angular velocity of the trunk in the world: d/dt of R_y(pitch) R_x(roll) -> pitch' e_y + R_y(pitch) roll' e_x
    droll, dpitch = roll_amp * np.cos(phase) * 2 * np.pi / (STRIDE * DT), -pitch_amp * np.sin(phase) * 2 * np.pi / (
        STRIDE * DT)
    w = np.stack([np.cos(pitch) * droll, dpitch, -np.sin(pitch) * droll], -1)
    fz = np.zeros((t_steps, n, 2))
    fz[..., 0], fz[..., 1] = 50.0, 60.0  # RR, RL
    traj = gait.Trajectory(
        dt=DT, foot_z=foot_z, contact=contact, joint_pos=joint_pos, base_height=np.full((t_steps, n), 0.48),
        base_quat=quat, base_ang_vel=np.repeat(w[:, None], n, axis=1), forward_speed=np.full((t_steps, n), 0.8),
        foot_fz=fz, power=np.full((t_steps, n), 40.0), alive=np.array([True] * len(robots) + [False]))
    # in the biped frame (R^T w): the roll rate is roll', the pitch rate pitch' cos(roll)
    return traj, {"amps": amps, "roll": roll_amp, "pitch": pitch_amp, "swing_h": swing_h, "droll": droll,
                  "dpitch": dpitch * np.cos(roll)}


def test_synthetic_gait_measures_come_out_as_built():
    traj, built = _synthetic()
    m = gait.gait_measures(traj)
    assert m["robots"] == 2 and m["fallen"] == 1
    stride_s = STRIDE * DT
    assert m["step_frequency_hz"] == pytest.approx(2 / stride_s)  # both feet: 2.5 steps per second
    assert m["stance_duration_s"] == pytest.approx(STANCE * DT)
    assert m["swing_duration_s"] == pytest.approx((STRIDE - STANCE) * DT)
    assert m["duty_factor"] == pytest.approx(STANCE / STRIDE)
    assert m["swing_height_m"] == pytest.approx(built["swing_h"])  # the arc's top is sampled (u = 1/2)
    assert m["base_height_m"] == pytest.approx(0.48)
    # a sine sampled on whole periods: std A / sqrt(2); its peaks are samples, so peak-to-peak is 2 A
    assert m["trunk_roll_std_deg"] == pytest.approx(math.degrees(built["roll"]) / math.sqrt(2), rel=1e-6)
    assert m["trunk_pitch_std_deg"] == pytest.approx(math.degrees(built["pitch"]) / math.sqrt(2), rel=1e-6)
    assert m["trunk_roll_p2p_deg"] == pytest.approx(math.degrees(2 * built["roll"]), rel=1e-6)
    assert m["trunk_pitch_p2p_deg"] == pytest.approx(math.degrees(2 * built["pitch"]), rel=1e-6)
    assert m["trunk_roll_rate_std"] == pytest.approx(np.std(built["droll"]), rel=1e-6)
    assert m["trunk_pitch_rate_std"] == pytest.approx(np.std(built["dpitch"]), rel=1e-6)
    np.testing.assert_allclose(list(m["joint_range_rad"].values()), 2 * built["amps"], rtol=1e-6)
    assert m["fz_rl_n"] == 60.0 and m["fz_rr_n"] == 50.0
    assert m["fz_asymmetry_pct"] == pytest.approx(100 * 10 / 55)
    assert m["power_per_metre_jpm"] == pytest.approx(40.0 / 0.8)
    assert m["forward_speed_mps"] == pytest.approx(0.8)
    assert not m["missing"]


def test_phase_edges_and_missing_measures():
    c = np.array([1, 1, 0, 0, 1, 1, 1, 0, 1], bool)
    z = np.array([0, 0, 3, 1, 0, 0, 0, 2, 0], float)
    td, lo = gait.phases(c)
    assert td.tolist() == [4, 8] and lo.tolist() == [2, 7]
    p = gait.foot_phases(z, c, 0.5)
    assert p["stance_s"] == [1.5]  # 4 -> 7; the first stance began before the window, the last has no end
    assert p["swing_s"] == [1.0, 0.5] and p["swing_height_m"] == [3.0, 2.0]
    assert p["stride_frequency_hz"] == pytest.approx(1 / 2.0) and p["duty_factor"] == pytest.approx(6 / 9)
    traj, _ = _synthetic(strides=2)
    traj.foot_fz, traj.power = None, None
    traj.contact[:] = True  # standing: no phase at all
    m = gait.gait_measures(traj)
    for key in ("step_frequency_hz", "swing_height_m", "stance_duration_s", "fz_asymmetry_pct",
                "power_per_metre_jpm"):
        assert m[key] is None and key in m["missing"], key
    assert m["duty_factor"] == 1.0 and m["base_height_m"] == pytest.approx(0.48)
    traj.alive[:] = False
    assert gait.gait_measures(traj)["robots"] == 0
    with pytest.raises(ValueError, match=r"Trajectory.joint_pos must be \(80, 3, 12\)"):
        gait.Trajectory(dt=DT, foot_z=traj.foot_z, contact=traj.contact, joint_pos=traj.joint_pos[:, :, :6],
                        base_height=traj.base_height, base_quat=traj.base_quat, base_ang_vel=traj.base_ang_vel,
                        forward_speed=traj.forward_speed)


def test_reference_clips_measures_from_their_kinematics():
    from warp_biped.refgen.clips import load_clip

    from warp_biped.paths import default_motion_files

    for path in default_motion_files():
        clip = load_clip(path)
        m = gait.gait_measures(gait.clip_trajectory(clip))
        # forward along the biped frame's x: the clip's own speed; height: its trunk's
        assert m["forward_speed_mps"] == pytest.approx(clip.speed, rel=0.05), path
        assert m["base_height_m"] == pytest.approx(float(clip.base_pose[:, 2].mean()), rel=1e-6)
        z = clip.foot_pos[:, :, 2]
        assert 0.5 * (z.max() - z.min()) < m["swing_height_m"] <= z.max() - z.min() + 1e-6, path
        assert m["step_frequency_hz"] > 0 and 0 < m["duty_factor"] < 1
        assert m["fz_asymmetry_pct"] is None and "contact forces" in m["missing"]["fz_asymmetry_pct"]
        assert m["power_per_metre_jpm"] is None and "torques" in m["missing"]["power_per_metre_jpm"]
        assert m["joint_range_rad"]["FR_hip"] == 0.0  # the front legs are held at the arm pose


def _tool():
    sys.path.insert(0, str(ROOT / "tools"))
    import gait_measures

    return gait_measures


def test_gait_tool_on_the_shipped_teacher(tmp_path, capsys):
    tool = _tool()
    out = tmp_path / "gait"
    res = tool.main(["--checkpoint", "teacher", "--device", "cpu", "--num_envs", "2", "--speeds", "1.0",
                     "--seconds", "1.0", "--warmup", "0.2", "--out", str(out)])
    saved = json.loads((out / "gait_measures.json").read_text())
    assert list(saved["policies"]) == ["teacher"] and saved["reference_at_speed"]["1.0"] == "run"
    assert saved["policies"] == json.loads(json.dumps(tool._jsonable(res["policies"])))
    m = saved["policies"]["teacher"]["1.0"]
    assert m["robots"] + m["fallen"] == 2
    assert m["robots"] > 0  # the shipped teacher walks 1.2 s at 1 m/s on the plane
    assert m["fz_rl_n"] > 0 and m["fz_rr_n"] > 0 and m["power_per_metre_jpm"] > 0
    assert 0.3 < m["base_height_m"] < 0.6 and m["forward_speed_mps"] > 0
    md = (out / "gait_measures.md").read_text()
    assert "reference `run` (1 m/s)" in md and "| F_z asymmetry RL-RR [%] | – |" in md
    assert (out / "gait_measures.png").stat().st_size > 0
    with pytest.raises(SystemExit) as e:  # a bad path: one line naming it, before any rollout
        tool.main(["--checkpoint", "teacher", "--checkpoint", str(tmp_path / "no_such.pt"), "--device", "cpu",
                   "--out", str(tmp_path / "never")])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and "no_such.pt" in err[0] and not (tmp_path / "never").exists()


def test_gait_table_compares_several_checkpoints():
    tool = _tool()
    assert tool._labels(["runs/a/model_9.pt", "runs/b/model_9.pt", "x/amp.pt"]) == ["a/model_9", "b/model_9",
                                                                                   "x/amp"]
    assert tool._labels(["m.pt", "m.pt"]) == ["m", "m#2"]
    traj, _ = _synthetic()
    ref = gait.gait_measures(traj)
    near = dict(ref, step_frequency_hz=ref["step_frequency_hz"] + 0.1, base_height_m=0.40)
    far = dict(ref, step_frequency_hz=ref["step_frequency_hz"] + 1.0, base_height_m=0.47)
    res = {"device": "cpu", "num_envs": 2, "seconds": 1.0, "warmup_s": 0.2, "randomization": True, "seed": 0,
           "policy_contact": "force", "clip_contact": "height", "speeds": [0.5],
           "references": {"walk": {"speed": 0.5, "measures": ref}}, "reference_at_speed": {"0.5": "walk"},
           "policies": {"amp": {"0.5": near}, "no_amp": {"0.5": far}}}
    rows = {line.split(" | ")[0].strip("| "): line for line in tool.markdown(res).splitlines() if line.startswith("|")}
    assert rows["step frequency [Hz]"].endswith("| `amp` |")
    assert rows["base height [m]"].endswith("| `no_amp` |")
    assert rows["F_z asymmetry RL-RR [%]"].endswith("| `amp` |")  # a tie: the first named
