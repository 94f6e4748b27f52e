"""Headless rendering: MuJoCo offscreen frames of the robots (plane and terrain) and the play video (GIF).
Needs libosmesa6 (.ci/install-render.sh)."""

import numpy as np
import pytest
import torch
from PIL import Image

from warp_biped import robot
from warp_biped.evaluation.render import RobotRenderer
from warp_biped.evaluation.video import write_video


def _standing(n, x=0.0):
    q = np.zeros((n, 19))
    q[:, :7] = robot.default_root_pose("biped")
    q[:, 7:] = robot.default_joint_pos("biped")
    q[:, 0] = x
    q[:, 1] = np.arange(n) - 0.5 * (n - 1)
    return q


def test_frames_plane_and_terrain():
    from warp_biped.terrains.grid import TerrainCfg, TerrainGrid

    grid = TerrainGrid(TerrainCfg.single("obstacles", 0.5, num_rows=1, num_cols=1, tile_size=4.0, border_width=1.0))
    for g in (None, grid):
        r = RobotRenderer(2, width=160, height=120, terrain_grid=g)
        try:
            a = r.frame(_standing(2, x=2.0))
            q = _standing(2, x=2.0)
            q[:, 7:] = 0.0  # another pose: the picture must change
            b = r.frame(q, lookat=np.array([2.0, 0.0, 0.4]))
        finally:
            r.close()
        assert a.shape == (120, 160, 3) and a.dtype == np.uint8
        assert a.std() > 5.0  # robots and ground, not a blank image
        assert np.abs(a.astype(int) - b.astype(int)).mean() > 0.5


def test_write_video_types(tmp_path):
    frames = [np.full((8, 8, 3), v, np.uint8) for v in (0, 128, 255)]
    gif = write_video(frames, tmp_path / "x.gif", fps=10)
    with Image.open(gif) as im:
        assert im.n_frames == 3
    with pytest.raises(ValueError):
        write_video(frames, tmp_path / "x.avi")
    with pytest.raises(ValueError):
        write_video([], tmp_path / "y.gif")


def test_play_refuses_an_unwritable_video_type_before_it_simulates(tmp_path, monkeypatch, capsys):
    """`play --video x.avi` is refused before anything is simulated or rendered (write_video would fail only after
    the whole clip)."""
    import importlib.util

    from warp_biped import play

    monkeypatch.setattr("warp_biped.policies.load_policy", lambda *a, **k: pytest.fail("the policy was loaded"))
    with pytest.raises(SystemExit):
        play.main(["--checkpoint", "student", "--device", "cpu", "--video", str(tmp_path / "x.avi")])
    assert "unknown video type '.avi'" in capsys.readouterr().err
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "imageio" else real(name, *a))
    with pytest.raises(SystemExit):
        play.main(["--checkpoint", "student", "--device", "cpu", "--video", str(tmp_path / "x.mp4")])
    assert ".mp4 needs imageio + imageio-ffmpeg" in capsys.readouterr().err
    assert not any(tmp_path.iterdir()), "nothing written"


class ZeroPolicy:
    def __call__(self, obs):
        return torch.zeros(obs["policy"].shape[0], 12, device=obs["policy"].device)


def test_play_writes_a_gif(tmp_path):
    from warp_biped.evaluation.playback import play

    res = play(ZeroPolicy(), terrain="uniform", speed=1.0, video=tmp_path / "walk.gif", video_length=20, num_envs=2,
               width=160, height=120)
    assert res["frames"] == 1 + 10  # the start plus one frame every 2 policy steps (25 fps at 50 Hz)
    with Image.open(res["path"]) as im:
        assert im.size == (160, 120) and 1 < im.n_frames <= res["frames"]  # Pillow merges identical frames
        im.seek(0)
        first = np.asarray(im.convert("RGB"), dtype=int)
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("RGB"), dtype=int)
    assert first.std() > 5.0
    assert np.abs(first - last).mean() > 0.1  # the robots moved


def test_play_starts_robots_on_flat_ground_on_gapped_stepping_stones():
    """Spread 1 m apart, robots used to start across stepping-stone gaps and fall at once; each now starts where
    the ground under its trunk is flat, at the stones' top, and the robots stay apart."""
    import warp as wp

    from warp_biped.evaluation import protocol as ev
    from warp_biped.evaluation.playback import spread_robots

    env = ev.make_eval_env("stepping_stones_gaps", 4, 1.0, 1.0, ev.EvalCfg(device="cpu", start_rows=1))
    centre = wp.to_torch(env.origins_wp).cpu().numpy()[0, :2].copy()
    spread_robots(env)
    o = wp.to_torch(env.origins_wp).cpu().numpy()
    grid = env.terrain.grid
    d = np.linspace(-0.25, 0.25, 6)
    dx, dy = (a.ravel() for a in np.meshgrid(d, d))
    for x, y, z in o:
        h = grid.height_at(x + dx, y + dy)
        assert h.max() - h.min() <= 0.01 and abs(z - h.max()) < 1e-6, f"robot at ({x:.2f}, {y:.2f}) straddles a gap"
    assert np.all(np.diff(o[:, 1]) > 0.3), "the robots stay side by side"
    assert np.abs(o[:, :2] - centre).max() < 2.2
    # the old layout (centre +- 0.5 and 1.5 m along y) straddles a gap: what the test guards against
    h = grid.height_at(centre[0] + dx, centre[1] + 1.5 + dy)
    assert h.max() - h.min() > 0.1


def test_play_video_flags_and_their_old_spellings(tmp_path, monkeypatch, capsys):
    """--video PATH --video_length N (policy steps); the old --out still names the video, the old --seconds is
    refused naming --video_length; all before the policy loads."""
    from warp_biped import play

    monkeypatch.setattr("warp_biped.policies.load_policy", lambda *a, **k: pytest.fail("the policy was loaded"))
    a = play._parser().parse_args(["--checkpoint", "student", "--out", "old.gif"])
    assert a.video == "old.gif"
    assert play._parser().parse_args(["--checkpoint", "student"]).video == "play.gif"
    steps_per_s = round(1.0 / play.EnvCfg().step_dt)
    for flags, says in ((["--seconds", "6"], f"--seconds is now --video_length N (policy steps, {steps_per_s} a "
                                             "second)"),
                        (["--video_length", "0"], "--video_length must be an integer >= 1, got 0"),
                        (["--out", str(tmp_path / "x.avi")], "unknown video type '.avi'")):
        with pytest.raises(SystemExit):
            play.main(["--checkpoint", "student", "--device", "cpu", *flags])
        assert says in capsys.readouterr().err
    assert not any(tmp_path.iterdir()), "nothing written"
