"""Headless rendering of BipedEnv robots with MuJoCo's offscreen renderer (OSMesa by default: no display, no GPU).

    r = RobotRenderer(num_robots=4, terrain_grid=env.terrain.grid)   # or terrain_grid=None: the floor plane
    img = r.frame(env.sim.joint_q.cpu().numpy())                     # (H, W, 3) uint8
    write_video([img, ...], "walk.gif", fps=25)

The robots are drawn from `assets/a1/scene.xml` (the same MJCF the simulator loads): one MjData per robot gets
the simulator's root pose + joint positions, and all are added to one scene; the terrain is the tile grid as a
MuJoCo height field. GL backend: $MUJOCO_GL if set, else "osmesa" (Debian: `apt-get install libosmesa6`, see
.ci/install-render.sh); "egl" also works where an EGL driver is. Where no GL backend can be set up (no libOSMesa /
libEGL), or with MUJOCO_GL=matplotlib, the frames come from `MatplotlibRenderer` instead (stick figures, CPU only,
slower), after one warning line; `renderer.backend` says which one draws. $MUJOCO_GL is read when this module is
imported (see `_import_mujoco_gl_off`): import it before anything imports MuJoCo (Newton's solver does).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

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


def _check_a1(model) -> None:
    if model.nq != 19:
        raise ValueError(f"{A1_SCENE_XML}: expected a floating base + 12 joints (nq 19), got nq {model.nq}")


def _set_poses(mj, model, datas, joint_q: np.ndarray) -> np.ndarray:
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
        _check_a1(self.model)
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
        q = _set_poses(mj, self.model, self.datas, joint_q)
        self.camera.lookat[:] = q[:, :3].mean(0) if lookat is None else lookat
        self.renderer.update_scene(self.datas[0], camera=self.camera, scene_option=self.option)
        for d in self.datas[1 : q.shape[0]]:
            # only the moving geoms of the other robots; the floor/terrain came with the first
            mj.mjv_addGeoms(self.model, d, self.option, self.perturb, mj.mjtCatBit.mjCAT_DYNAMIC, self.renderer.scene)
        return self.renderer.render().copy()

    def close(self) -> None:
        (self._fallback or self.renderer).close()


class MatplotlibRenderer:
    """The fallback for machines without a GL library (libOSMesa, libEGL): a play video must be possible anywhere.
    Same interface as RobotRenderer; no GL at all, only MuJoCo's CPU kinematics (`mj_kinematics`, same MJCF) and
    matplotlib's Agg canvas. Each robot is a stick figure: a thick segment per link (body to parent), the trunk
    box as one wide segment along its length, the feet as dots; the ground is a checkered patch (0.5 m squares, so
    the motion shows) following the terrain heights when a grid is given. The camera is MuJoCo's free camera
    (distance, azimuth, elevation) as a matplotlib 3D view, framed like the GL one but with a weaker perspective
    (matplotlib's eye sits far away). A 480x320 frame takes ~0.08 s on the floor, ~0.2 s on a terrain (OSMesa:
    ~0.05 s)."""

    backend = "matplotlib"
    sky, floor_colors = (0.72, 0.8, 0.88), ((0.92, 0.92, 0.9), (0.78, 0.78, 0.8))

    def __init__(self, num_robots: int, width: int = 480, height: int = 320, terrain_grid=None,
                 distance: float = 3.0, azimuth: float = 90.0, elevation: float = -15.0):
        import mujoco
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self._mj, m = mujoco, mujoco.MjModel.from_xml_path(str(A1_SCENE_XML))
        _check_a1(m)
        self.model, self.datas = m, [mujoco.MjData(m) for _ in range(num_robots)]
        self.links = [(int(m.body_parentid[b]), b) for b in range(1, m.nbody) if m.body_parentid[b] > 0]
        self.trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "trunk")
        self.feet = np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_SPHERE)
        self.grid, self.size, self.distance = terrain_grid, (width, height), distance
        half_fov = np.radians(m.vis.global_.fovy) / 2
        self.view = dict(elev=-elevation, azim=azimuth + 180.0)  # MuJoCo gives the look direction, mpl the eye's
        el, az = np.radians(self.view["elev"]), np.radians(self.view["azim"])
        self.to_eye = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        self.points_per_m = height / (2 * distance * np.tan(half_fov)) * 72 / 100  # line widths in points, 100 dpi
        self.fig = Figure(figsize=((width + 0.01) / 100, (height + 0.01) / 100), dpi=100, facecolor=self.sky)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0, 0, 1, 1), projection="3d", computed_zorder=False)
        self.focal = 1 / np.tan(half_fov)

    def frame(self, joint_q: np.ndarray, lookat: np.ndarray | None = None) -> np.ndarray:
        q = _set_poses(self._mj, self.model, self.datas, joint_q)
        c = q[:, :3].mean(0) if lookat is None else np.asarray(lookat, dtype=np.float64)
        ax, h = self.ax, 0.24 * self.distance  # half the 3D axes' box; 0.24: the robots' size in the GL frame
        ax.cla()
        ax.set_axis_off()
        ax.set_facecolor(self.sky)
        ax.set_proj_type("persp", focal_length=self.focal)
        ax.view_init(**self.view)
        ax.set_box_aspect((1, 1, 1))
        ax.set(xlim=(c[0] - h, c[0] + h), ylim=(c[1] - h, c[1] + h), zlim=(c[2] - h, c[2] + h))
        self._draw_ground(c, (1.5 if self.grid is None else 1.1) * self.distance)
        parts = []  # (where, points, width [m], rgba); drawn far to near, so that near parts cover far ones
        for d in self.datas[: q.shape[0]]:
            g = self.model.geom_size[self.trunk]
            axis = d.geom_xmat[self.trunk].reshape(3, 3)[:, 0] * g[0]
            tc = d.geom_xpos[self.trunk]
            parts.append((tc, np.stack([tc - axis, tc + axis]), g[1] + g[2], self.model.geom_rgba[self.trunk]))
            for a, b in self.links:
                seg = d.xpos[[a, b]]
                parts.append((seg.mean(0), seg, 0.03, self.model.geom_rgba[self.trunk]))
            for f in self.feet:
                parts.append((d.geom_xpos[f], d.geom_xpos[[f]], 2 * self.model.geom_size[f, 0],
                              self.model.geom_rgba[f]))
        for _, pts, width, rgba in sorted(parts, key=lambda p: float(p[0] @ self.to_eye)):
            w = max(1.5, width * self.points_per_m)
            if len(pts) == 1:  # a foot
                ax.plot(*pts.T, "o", ms=w, color=rgba[:3], zorder=2, clip_on=False)
            else:
                ax.plot(*pts.T, lw=w, color=rgba[:3], solid_capstyle="round", zorder=2, clip_on=False)
        self.canvas.draw()
        w, hgt = self.size
        return np.asarray(self.canvas.buffer_rgba())[:hgt, :w, :3].copy()

    def _draw_ground(self, c: np.ndarray, r: float) -> None:
        """A square of side 2r around c: the floor (z = 0) or the terrain heights, sampled coarsely."""
        step = 0.5 if self.grid is None else max(float(self.grid.horizontal_scale), 2 * r / 64)
        xs = np.arange(np.floor((c[0] - r) / step), np.ceil((c[0] + r) / step) + 1) * step
        ys = np.arange(np.floor((c[1] - r) / step), np.ceil((c[1] + r) / step) + 1) * step
        x, y = np.meshgrid(xs, ys, indexing="ij")
        z = np.zeros_like(x) if self.grid is None else self.grid.height_at(x.ravel(), y.ravel()).reshape(x.shape)
        odd = (np.floor(x / 0.5 + 1e-6) + np.floor(y / 0.5 + 1e-6)) % 2 == 1
        colors = np.where(odd[..., None], self.floor_colors[1], self.floor_colors[0])
        # clip_on=False: matplotlib keeps 3D axes square, in the middle of the frame; the ground fills all of it
        self.ax.plot_surface(x, y, z, facecolors=colors, shade=True, rstride=1, cstride=1, linewidth=0,
                             antialiased=False, zorder=0, clip_on=False)

    def close(self) -> None:
        self.fig.clear()


VIDEO_TYPES = (".gif", ".mp4", ".webm", ".mkv")


def check_video_path(path: str | Path) -> None:
    """A ValueError unless write_video can write `path` (its type, and imageio-ffmpeg for the non-GIF ones): play
    checks this before it simulates and renders."""
    suffix = Path(path).suffix.lower()
    if suffix not in VIDEO_TYPES:
        raise ValueError(f"unknown video type {suffix!r} of {str(path)!r}; use .gif (or .mp4 with imageio-ffmpeg)")
    if suffix != ".gif":
        import importlib.util

        if importlib.util.find_spec("imageio") is None or importlib.util.find_spec("imageio_ffmpeg") is None:
            raise ValueError(f"{suffix} needs imageio + imageio-ffmpeg (not installed); use .gif")


def write_video(frames: list[np.ndarray], path: str | Path, fps: float = 25.0) -> Path:
    """GIF with Pillow (which merges identical consecutive frames into one longer frame); .mp4 only where imageio
    with its ffmpeg plugin is installed."""
    path = Path(path)
    if not frames:
        raise ValueError("write_video: no frames")
    check_video_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix.lower()
    if suffix == ".gif":
        from PIL import Image

        imgs = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
        # one adaptive palette, made from a few frames spread over the clip, keeps the colours steady across frames
        picks = [imgs[i] for i in np.linspace(0, len(imgs) - 1, min(len(imgs), 8)).round().astype(int)]
        sheet = Image.new("RGB", (picks[0].width, picks[0].height * len(picks)))
        for i, im in enumerate(picks):
            sheet.paste(im.convert("RGB"), (0, i * picks[0].height))
        pal = sheet.quantize(colors=255)
        imgs = [im.quantize(palette=pal, dither=Image.Dither.NONE) for im in imgs]
        imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(round(1000.0 / fps)), loop=0)
        return path
    import imageio.v3 as iio  # the other VIDEO_TYPES; check_video_path made sure it is installed

    iio.imwrite(path, np.stack(frames), fps=fps)
    return path
