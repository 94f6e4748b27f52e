"""Headless rendering of BipedEnv robots with MuJoCo's offscreen renderer (OSMesa by default: no display, no GPU).

    r = RobotRenderer(num_robots=4, terrain_grid=env.terrain.grid)   # or terrain_grid=None: the floor plane
    img = r.frame(env.sim.joint_q.cpu().numpy())                     # (H, W, 3) uint8
    write_video([img, ...], "walk.gif", fps=25)                      # warp_biped.evaluation.video

The robots are drawn from `assets/a1/scene.xml` (the same MJCF the simulator loads): one MjData per robot gets the
simulator's root pose + joint positions, and all are added to one scene; the terrain is the tile grid as a MuJoCo
height field. GL backend: $MUJOCO_GL if set, else "osmesa" (Debian: `apt-get install libosmesa6`, see
.ci/install-render.sh); "egl" also works where an EGL driver is. Where no GL backend can be set up (no libOSMesa /
libEGL), or with MUJOCO_GL=matplotlib, the frames come from `stick_figures.MatplotlibRenderer` instead (stick
figures, CPU only, slower), after one warning line; `renderer.backend` says which one draws. $MUJOCO_GL is read
when this module is imported (see `_import_mujoco_gl_off`): import it before anything imports MuJoCo (Newton's
solver does).
"""

from __future__ import annotations

import os
import sys

import numpy as np

from warp_biped.paths import A1_SCENE_XML

_NO_GL = ("matplotlib", "mpl", "disable", "disabled", "off", "false", "0")  # $MUJOCO_GL values that mean: no GL
_gl_failure: str | None = None  # why GL failed in this process: later renderers go straight to matplotlib


def _import_mujoco_gl_off() -> None:
    """Imports MuJoCo with its own GL setup switched off. `import mujoco` loads the GL context named by $MUJOCO_GL
    and dies there when that cannot work: MUJOCO_GL=egl without libEGL raises AttributeError from PyOpenGL (not the
    ImportError MuJoCo catches), and a value it does not know (matplotlib) is a RuntimeError. The context is set up
    later by `_use_gl_backend`, where a failure can fall back to matplotlib. A no-op once MuJoCo is imported."""
    if "mujoco" in sys.modules:
        return
    saved = os.environ.get("MUJOCO_GL")
    os.environ["MUJOCO_GL"] = "disable"
    try:
        import mujoco  # noqa: F401
    finally:
        if saved is None:
            del os.environ["MUJOCO_GL"]
        else:
            os.environ["MUJOCO_GL"] = saved


_import_mujoco_gl_off()


def _requested_backend() -> str:
    backend = os.environ.get("MUJOCO_GL", "").lower().strip() or "osmesa"
    return "matplotlib" if backend in _NO_GL else backend


def _use_gl_backend(backend: str) -> str:
    """Points MuJoCo's Renderer at a headless GL context. MuJoCo picks its context class when it is first
    imported (from $MUJOCO_GL, switched off above), so the class is set here before a Renderer is made. Raises
    whatever the GL import raises; PyOpenGL fixes its platform at its first import, so after one failure another
    GL backend in the same process is not worth trying."""
    os.environ.setdefault("MUJOCO_GL", backend)
    if backend in ("osmesa", "egl"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    from mujoco.rendering.classic import gl_context

    if backend == "osmesa":
        from mujoco.osmesa import GLContext
    elif backend == "egl":
        from mujoco.egl import GLContext
    elif backend in ("glfw", "glx"):  # needs a display
        from mujoco.glfw import GLContext
    else:
        raise ValueError(f"unknown MUJOCO_GL={backend!r} (osmesa, egl, glfw or matplotlib)")
    gl_context.GLContext = GLContext
    return backend


def _gl_failed(backend: str, err: Exception) -> None:
    global _gl_failure
    _gl_failure = " ".join(f"{type(err).__name__}: {err}".split())
    egl = ", or an EGL driver (libegl1) for egl" if backend == "egl" else ""
    print(f"[render] warning: GL rendering with MUJOCO_GL={backend} failed ({_gl_failure}); drawing stick figures "
          f"with matplotlib instead (slower). For MuJoCo's GL renderer install OSMesa (`apt-get install -y libosmesa6`,"
          f" .ci/install-render.sh; MUJOCO_GL unset or osmesa){egl}", file=sys.stderr)


def check_a1(model) -> None:
    if model.nq != 19:
        raise ValueError(f"{A1_SCENE_XML}: expected a floating base + 12 joints (nq 19), got nq {model.nq}")


def set_poses(mj, model, datas, joint_q: np.ndarray) -> np.ndarray:
    """Simulator poses into the MjDatas + forward kinematics; returns the (k, 19) poses used (k <= len(datas))."""
    q = np.asarray(joint_q, dtype=np.float64).reshape(-1, 19)[: len(datas)]
    if q.shape[0] == 0:
        raise ValueError("frame: no robots to draw")
    for d, qi in zip(datas, q, strict=False):  # q may hold fewer robots
        d.qpos[:3] = qi[:3]
        d.qpos[3:7] = qi[[6, 3, 4, 5]]  # MuJoCo quaternions are (w, x, y, z)
        d.qpos[7:] = qi[7:]
        mj.mj_kinematics(model, d)
    return q


def _add_terrain(spec, grid) -> None:
    """The tile grid as a MuJoCo height field geom (replacing the floor plane, which would hide the pits)."""
    h = np.asarray(grid.heights, dtype=np.float64)  # (nx, ny), i along x, j along y
    s = float(grid.horizontal_scale)
    nx, ny = h.shape
    lo, hi = float(h.min()), float(h.max())
    elev = max(hi - lo, 1e-3)
    rx, ry = 0.5 * (nx - 1) * s, 0.5 * (ny - 1) * s
    # MuJoCo's hfield rows run along y and columns along x: data[row * ncol + col] = h[col, row]
    spec.add_hfield(name="terrain", size=[rx, ry, elev, 0.1], nrow=ny, ncol=nx,
                    userdata=((h.T - lo) / elev).astype(np.float32).ravel().tolist())
    floor = spec.geom("floor")
    if floor is not None:
        spec.delete(floor)
    import mujoco

    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain",
                            pos=[grid.origin[0] + rx, grid.origin[1] + ry, lo], rgba=[0.62, 0.6, 0.56, 1.0],
                            contype=0, conaffinity=0)


class RobotRenderer:
    """Draws up to `num_robots` A1s per frame; see the module docstring."""

    def __init__(self, num_robots: int, width: int = 480, height: int = 320, terrain_grid=None,
                 distance: float = 3.0, azimuth: float = 90.0, elevation: float = -15.0):
        import mujoco

        self._mj = mujoco
        spec = mujoco.MjSpec.from_file(str(A1_SCENE_XML))
        spec.visual.global_.offwidth = max(width, spec.visual.global_.offwidth)
        spec.visual.global_.offheight = max(height, spec.visual.global_.offheight)
        if terrain_grid is not None:
            _add_terrain(spec, terrain_grid)
        self.model = spec.compile()
        check_a1(self.model)
        self.datas = [mujoco.MjData(self.model) for _ in range(num_robots)]
        self.renderer = self._fallback = None
        backend = _requested_backend()
        if backend != "matplotlib" and _gl_failure is None:
            try:  # any failure (no libOSMesa / libEGL, no EGL device, no display) falls back to matplotlib
                self.backend = _use_gl_backend(backend)
                self.renderer = mujoco.Renderer(self.model, height, width)
            except Exception as e:
                _gl_failed(backend, e)
        if self.renderer is None:
            from warp_biped.evaluation.stick_figures import MatplotlibRenderer

            self._fallback = MatplotlibRenderer(num_robots, width, height, terrain_grid, distance, azimuth, elevation)
            self.backend, self.model, self.datas = "matplotlib", self._fallback.model, self._fallback.datas
            return
        self.option = mujoco.MjvOption()
        self.perturb = mujoco.MjvPerturb()
        # software GL: shadows and reflections cost most of the frame time and add little to a gait video
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance, self.camera.azimuth, self.camera.elevation = distance, azimuth, elevation

    def frame(self, joint_q: np.ndarray, lookat: np.ndarray | None = None) -> np.ndarray:
        """joint_q (k, 19) as the simulator keeps it: position, quaternion (x, y, z, w), 12 joint angles.
        The camera looks at `lookat` (default: the robots' mean trunk position)."""
        if self._fallback is not None:
            return self._fallback.frame(joint_q, lookat)
        mj = self._mj
        q = set_poses(mj, self.model, self.datas, joint_q)
        self.camera.lookat[:] = q[:, :3].mean(0) if lookat is None else lookat
        self.renderer.update_scene(self.datas[0], camera=self.camera, scene_option=self.option)
        for d in self.datas[1 : q.shape[0]]:
            # only the moving geoms of the other robots; the floor/terrain came with the first
            mj.mjv_addGeoms(self.model, d, self.option, self.perturb, mj.mjtCatBit.mjCAT_DYNAMIC, self.renderer.scene)
        return self.renderer.render().copy()

    def close(self) -> None:
        (self._fallback or self.renderer).close()
