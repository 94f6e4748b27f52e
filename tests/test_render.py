"""Headless rendering: MuJoCo offscreen frames of the robots (plane and terrain) and the play video (GIF).
Needs libosmesa6 (.ci/install-render.sh)."""

import numpy as np
import pytest
import torch
from PIL import Image

from warp_biped import robot
from warp_biped.render import RobotRenderer, write_video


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


class ZeroPolicy:
    def __call__(self, obs):
        return torch.zeros(obs["policy"].shape[0], 12, device=obs["policy"].device)


def test_play_writes_a_gif(tmp_path):
    from warp_biped.play import play

    res = play(ZeroPolicy(), terrain="uniform", speed=1.0, out=tmp_path / "walk.gif", seconds=0.4, num_envs=2,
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
