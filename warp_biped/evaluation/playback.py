"""Playback: a few robots walking a policy side by side in the evaluation setup, rendered to a video.

Robots walk at the commanded forward speed, 1 m apart in y, in the setup of `warp_biped.evaluation.protocol` (noise
off, property randomization on, no kicks, facing +x); frames come from `warp_biped.evaluation.render`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import warp as wp

from warp_biped.config import EnvCfg
from warp_biped.evaluation import protocol as ev


def spread_robots(env, spacing: float = 1.0, search: float = 0.6, flat_tol: float = 0.01) -> None:
    """Places the robots' start points side by side along y (they would otherwise share one spot, each in its
    own world, and be drawn on top of each other). On a terrain each moves to the nearest point (within `search`
    m) where the ground under its trunk is flat to `flat_tol`: spread 1 m apart, robots otherwise started across
    stepping-stone gaps or stair edges and fell at once, ~25 times each in 6 s, while the eval's robots start on the
    tile's flat spawn square. The start height is the ground's highest point under the trunk, never inside it."""
    origins = wp.to_torch(env.origins_wp)  # the reset reads these; a view, so writing them is enough
    n = env.num_envs
    origins[:, 1] += (torch.arange(n, device=origins.device, dtype=origins.dtype) - 0.5 * (n - 1)) * spacing
    if env.terrain is None:
        return
    grid = env.terrain.grid
    o = origins.cpu().numpy()
    d = np.linspace(-0.25, 0.25, 6)  # the trunk's footprint
    foot = np.stack(np.meshgrid(d, d), -1).reshape(-1, 2)
    s = np.arange(-search, search + 1e-6, 0.05)
    cand = np.stack(np.meshgrid(s, s), -1).reshape(-1, 2)
    cand = cand[np.argsort(np.hypot(cand[:, 0], cand[:, 1]), kind="stable")]  # nearest first
    for i, (x, y) in enumerate(o[:, :2]):
        pts = np.array([x, y]) + cand[:, None, :] + foot[None, :, :]  # (candidates, footprint, 2)
        h = grid.height_at(pts[..., 0].ravel(), pts[..., 1].ravel()).reshape(len(cand), len(foot))
        flat = np.nonzero(h.max(1) - h.min(1) <= flat_tol)[0]
        k = flat[0] if len(flat) else 0  # nothing flat nearby: stay, on the highest point
        origins[i, 0] = float(x + cand[k, 0])
        origins[i, 1] = float(y + cand[k, 1])
        origins[i, 2] = float(h[k].max())


@torch.inference_mode()
def play(policy, terrain: str = "plane", speed: float = 1.0, video: str | Path = "play.gif", video_length: int = 300,
         num_envs: int = 3, device: str = "cpu", fps: float = 25.0, width: int = 480, height: int = 320,
         push: bool = False, seed: int = 0, base=None) -> dict:
    """Rolls out `policy` for `video_length` policy steps and writes the video; returns {"path", "frames", "falls"}."""
    from warp_biped.evaluation.render import RobotRenderer  # first: it imports MuJoCo with GL off (see there)
    from warp_biped.evaluation.video import write_video

    cfg = ev.EvalCfg(device=device, seed=seed, start_rows=1)
    base = base if base is not None else getattr(policy, "env_cfg", None)
    step_dt = (base or EnvCfg()).step_dt
    env = ev.make_eval_env(terrain, num_envs, video_length * step_dt, speed, cfg, base)
    spread_robots(env)
    obs = ev.start(env, ev.block_commands(num_envs, [speed], env.device))
    every = max(1, int(round(1.0 / (fps * env.step_dt))))
    renderer = RobotRenderer(num_envs, width, height, terrain_grid=None if env.terrain is None else env.terrain.grid,
                             azimuth=60.0, elevation=-20.0, distance=2.5 + 0.6 * num_envs)
    frames, falls = [renderer.frame(env.sim.joint_q.cpu().numpy())], 0
    push_step = int(round(cfg.push_time / env.step_dt)) if push else -1
    try:
        for k in range(video_length):
            if k == push_step:
                env.push(torch.arange(num_envs, device=env.device), (cfg.push_force, 0.0, 0.0), cfg.push_duration)
            obs, _, _, _ = env.step(policy(obs))
            falls += int(env.terminated_buf.sum())
            if (k + 1) % every == 0:
                frames.append(renderer.frame(env.sim.joint_q.cpu().numpy()))
    finally:
        renderer.close()
    path = write_video(frames, video, fps=1.0 / (every * env.step_dt))
    return {"path": str(path), "frames": len(frames), "falls": falls}
