"""The matplotlib renderer (no GL library needed): frames, a GIF, and the fall back to it when the GL backend cannot
be set up (missing libEGL / libOSMesa) instead of a crash."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from PIL import Image
from test_render import _standing

from warp_biped.evaluation import render, stick_figures
from warp_biped.evaluation.render import RobotRenderer
from warp_biped.evaluation.video import write_video


def _robot_mask(img, empty):
    return np.abs(img.astype(int) - empty.astype(int)).sum(-1) > 30


def test_matplotlib_frames_and_gif(monkeypatch, tmp_path):
    monkeypatch.setenv("MUJOCO_GL", "matplotlib")
    r = RobotRenderer(1, width=160, height=120)  # default camera: looks along +y, so +x is to the right
    assert r.backend == "matplotlib"
    q = _standing(1)
    look = q[0, :3].copy()
    try:
        away = q.copy()
        away[:, 0] += 100.0  # out of view: the same ground, no robot
        empty = r.frame(away, lookat=look)
        a = r.frame(q, lookat=look)
        side = q.copy()
        side[:, 0] += 0.3
        b = r.frame(side, lookat=look)
        bent = q.copy()
        bent[:, 7:] = 0.0  # legs straight, arms down
        c = r.frame(bent, lookat=look)
        two = RobotRenderer(2, width=160, height=120).frame(_standing(2))
    finally:
        r.close()
    assert a.shape == (120, 160, 3) and a.dtype == np.uint8 and two.shape == a.shape
    assert empty.std() > 3.0  # the checkered floor
    ma, mb = _robot_mask(a, empty), _robot_mask(b, empty)
    assert ma.sum() > 100, ma.sum()  # the robot is there ...
    assert a[ma].mean() < empty[ma].mean() - 15  # ... darker than the floor behind it
    cols = np.arange(160)
    shift = (mb * cols).sum() / mb.sum() - (ma * cols).sum() / ma.sum()
    assert 5.0 < shift < 30.0, shift  # 0.3 m to the right is ~14 px at this zoom
    assert (ma ^ _robot_mask(c, empty)).sum() > 100  # another pose, another picture (~300 px change)

    gif = write_video([empty, a, b, c], tmp_path / "fallback.gif", fps=10)
    with Image.open(gif) as im:
        assert im.size == (160, 120) and im.n_frames == 4
        im.seek(1)
        first = np.asarray(im.convert("RGB"), dtype=int)
    assert np.abs(first - a.astype(int)).mean() < 10.0  # the palette keeps the picture


def test_matplotlib_terrain():
    from warp_biped.terrains.grid import TerrainCfg, TerrainGrid

    grid = TerrainGrid(TerrainCfg.single("stairs", 0.5, num_rows=1, num_cols=1, tile_size=4.0, border_width=1.0))
    r = stick_figures.MatplotlibRenderer(1, width=96, height=64, terrain_grid=grid, azimuth=60.0, elevation=-20.0)
    a = r.frame(_standing(1, x=2.0))
    r.close()
    assert a.shape == (64, 96, 3) and a.std() > 5.0


class _Boom(Exception):
    pass


@pytest.mark.parametrize("stage", ["import", "context"])
def test_gl_failure_falls_back(monkeypatch, capsys, stage):
    import mujoco

    monkeypatch.setenv("MUJOCO_GL", "egl")
    monkeypatch.setattr(render, "_gl_failure", None)  # restored afterwards: the other tests may use GL again

    def broken(*a, **kw):
        if stage == "import":  # what PyOpenGL raises at import when libEGL is missing
            raise AttributeError("'NoneType' object has no attribute 'eglQueryString'")
        raise _Boom("cannot create an EGL context")

    if stage == "import":
        monkeypatch.setattr(render, "_use_gl_backend", broken)
    else:
        monkeypatch.setattr(render, "_use_gl_backend", lambda backend: backend)
        monkeypatch.setattr(mujoco, "Renderer", broken)
    r = RobotRenderer(1, width=96, height=64)
    img = r.frame(_standing(1))
    r.close()
    assert r.backend == "matplotlib" and img.shape == (64, 96, 3) and img.std() > 3.0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "warning" in err and "MUJOCO_GL=egl" in err and "libosmesa6" in err
    assert ("eglQueryString" if stage == "import" else "EGL context") in err
    # PyOpenGL keeps its first platform: later renderers go straight to matplotlib, without another warning
    assert RobotRenderer(1, width=96, height=64).backend == "matplotlib"
    assert capsys.readouterr().err == ""


def test_missing_libegl_does_not_break_import_mujoco(tmp_path):
    """The real failure, in a fresh process: MUJOCO_GL=egl and no loadable libEGL made `import mujoco` itself raise
    (Newton imports it while building the env), before any renderer was made; importing warp_biped guards it."""
    code = textwrap.dedent("""
        import ctypes, os, sys
        _init = ctypes.CDLL.__init__
        def init(self, name, *a, **kw):  # as if libEGL.so were not installed
            if name and "libEGL" in str(name):
                raise OSError(f"{name}: cannot open shared object file")
            _init(self, name, *a, **kw)
        ctypes.CDLL.__init__ = init
        import numpy as np
        import warp_biped  # any entry point (python -m warp_biped.play) imports the package first
        import mujoco  # what Newton's solver does next, before any renderer exists
        from warp_biped import robot
        from warp_biped.evaluation import render
        assert os.environ["MUJOCO_GL"] == "egl"
        r = render.RobotRenderer(1, width=64, height=48)
        q = np.concatenate([robot.default_root_pose("biped"), robot.default_joint_pos("biped")])[None]
        img = r.frame(q)
        print(r.backend, img.shape)
    """)
    env = dict(os.environ, MUJOCO_GL="egl")
    env.pop("PYOPENGL_PLATFORM", None)
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split("\n")[-2] == "matplotlib (48, 64, 3)"
    # the reason as PyOpenGL gives it: 3.1 fails on eglQueryString, 4.0 finds "no EGL library to bind to"
    assert "MUJOCO_GL=egl failed" in res.stderr and ("eglQueryString" in res.stderr or "EGL library" in res.stderr)
