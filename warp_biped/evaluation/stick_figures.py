"""The fallback renderer for machines without a GL library: MuJoCo's CPU kinematics drawn as stick figures with
matplotlib (see `MatplotlibRenderer`)."""

from __future__ import annotations

import numpy as np

from warp_biped.evaluation.render import check_a1, set_poses
from warp_biped.paths import A1_SCENE_XML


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
        check_a1(m)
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
        q = set_poses(self._mj, self.model, self.datas, joint_q)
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
