"""Headless rendering of BipedEnv robots with MuJoCo's offscreen renderer (OSMesa by default: no display, no GPU).

    r = RobotRenderer(num_robots=4, terrain_grid=env.terrain.grid)   # or terrain_grid=None: the floor plane
    img = r.frame(env.sim.joint_q.cpu().numpy())                     # (H, W, 3) uint8
    write_video([img, ...], "walk.gif", fps=25)

The robots are drawn from `assets/a1/scene.xml` (the same MJCF the simulator loads): one MjData per robot gets
the simulator's root pose + joint positions, and all are added to one scene; the terrain is the tile grid as a
MuJoCo height field. GL backend: $MUJOCO_GL if set, else "osmesa" (Debian: `apt-get install libosmesa6`, see
.ci/install-render.sh); "egl" also works where an EGL driver is.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from warp_biped.paths import A1_SCENE_XML


def _use_gl_backend() -> str:
    """Points MuJoCo's Renderer at a headless GL context. MuJoCo picks its context class when it is first
    imported (from $MUJOCO_GL); the simulator imports it long before us, usually with $MUJOCO_GL unset (= GLFW,
    which needs a display), so the class is swapped here before a Renderer is made."""
    backend = os.environ.get("MUJOCO_GL", "").lower().strip() or "osmesa"
    os.environ.setdefault("MUJOCO_GL", backend)
    if backend == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    elif backend == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    from mujoco.rendering.classic import gl_context

    try:
        if backend == "osmesa":
            from mujoco.osmesa import GLContext
        elif backend == "egl":
            from mujoco.egl import GLContext
        else:
            return backend  # glfw/glx: whatever MuJoCo chose
    except Exception as e:  # missing libOSMesa.so / libEGL.so: say what to install
        raise RuntimeError(
            f"MuJoCo offscreen rendering with MUJOCO_GL={backend} is not available ({e}); on Debian/Ubuntu "
            "run `apt-get install -y libosmesa6` (see .ci/install-render.sh) or set MUJOCO_GL=egl"
        ) from e
    gl_context.GLContext = GLContext
    return backend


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
        self.backend = _use_gl_backend()
        import mujoco

        self._mj = mujoco
        spec = mujoco.MjSpec.from_file(str(A1_SCENE_XML))
        spec.visual.global_.offwidth = max(width, spec.visual.global_.offwidth)
        spec.visual.global_.offheight = max(height, spec.visual.global_.offheight)
        if terrain_grid is not None:
            _add_terrain(spec, terrain_grid)
        self.model = spec.compile()
        self.datas = [mujoco.MjData(self.model) for _ in range(num_robots)]
        self.renderer = mujoco.Renderer(self.model, height, width)
        self.option = mujoco.MjvOption()
        self.perturb = mujoco.MjvPerturb()
        # software GL: shadows and reflections cost most of the frame time and add little to a gait video
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance, self.camera.azimuth, self.camera.elevation = distance, azimuth, elevation
        if self.model.nq != 19:
            raise ValueError(f"{A1_SCENE_XML}: expected a floating base + 12 joints (nq 19), got nq {self.model.nq}")

    def frame(self, joint_q: np.ndarray, lookat: np.ndarray | None = None) -> np.ndarray:
        """joint_q (k, 19) as the simulator keeps it: position, quaternion (x, y, z, w), 12 joint angles.
        The camera looks at `lookat` (default: the robots' mean trunk position)."""
        mj = self._mj
        q = np.asarray(joint_q, dtype=np.float64).reshape(-1, 19)[: len(self.datas)]
        if q.shape[0] == 0:
            raise ValueError("frame: no robots to draw")
        for d, qi in zip(self.datas, q, strict=False):  # q may hold fewer robots
            d.qpos[:3] = qi[:3]
            d.qpos[3:7] = qi[[6, 3, 4, 5]]  # MuJoCo quaternions are (w, x, y, z)
            d.qpos[7:] = qi[7:]
            mj.mj_kinematics(self.model, d)
        self.camera.lookat[:] = q[:, :3].mean(0) if lookat is None else lookat
        self.renderer.update_scene(self.datas[0], camera=self.camera, scene_option=self.option)
        for d in self.datas[1 : q.shape[0]]:
            # only the moving geoms of the other robots; the floor/terrain came with the first
            mj.mjv_addGeoms(self.model, d, self.option, self.perturb, mj.mjtCatBit.mjCAT_DYNAMIC, self.renderer.scene)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()


def write_video(frames: list[np.ndarray], path: str | Path, fps: float = 25.0) -> Path:
    """GIF with Pillow (which merges identical consecutive frames into one longer frame); .mp4 only where imageio
    with its ffmpeg plugin is installed."""
    path = Path(path)
    if not frames:
        raise ValueError("write_video: no frames")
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
    if suffix in (".mp4", ".webm", ".mkv"):
        try:
            import imageio.v3 as iio
        except ImportError as e:
            raise RuntimeError(f"write_video: {suffix} needs imageio + imageio-ffmpeg (not installed); use .gif") from e
        iio.imwrite(path, np.stack(frames), fps=fps)
        return path
    raise ValueError(f"write_video: unknown video type {suffix!r}; use .gif (or .mp4 with imageio-ffmpeg)")
