"""Headless video of a few robots walking a trained policy (no display, no GPU needed).

    python -m warp_biped.play --checkpoint runs/x/model.pt --terrain uniform --speed 1.0 --out walk.gif
        [--seconds 6] [--num_envs 3] [--device cpu] [--fps 25] [--push]

Robots walk at the commanded forward speed, side by side (1 m apart in y), in the evaluation setup of
`warp_biped.eval` (noise off, property randomization on, no kicks, facing +x). Rendering: `warp_biped.render`
(MuJoCo offscreen, OSMesa by default; MUJOCO_GL=egl for EGL). Without a GL library (libOSMesa / libEGL), or with
MUJOCO_GL=matplotlib, it draws stick figures with matplotlib instead (slower; one warning line says so).
Output .gif (Pillow), or .mp4 where imageio-ffmpeg is installed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
import warp as wp

from warp_biped import eval as ev
from warp_biped.checks import check_device, check_number
from warp_biped.config import check_terrains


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
def play(policy, terrain: str = "plane", speed: float = 1.0, out: str | Path = "play.gif", seconds: float = 6.0,
         num_envs: int = 3, device: str = "cpu", fps: float = 25.0, width: int = 480, height: int = 320,
         push: bool = False, seed: int = 0, base=None) -> dict:
    """Rolls out `policy` and writes the video; returns {"path", "frames", "falls"}."""
    from warp_biped.render import RobotRenderer, write_video  # first: it imports MuJoCo with GL off (see there)

    cfg = ev.EvalCfg(device=device, seed=seed, start_rows=1)
    base = base if base is not None else getattr(policy, "env_cfg", None)
    env = ev.make_eval_env(terrain, num_envs, seconds, speed, cfg, base)
    spread_robots(env)
    obs = ev.start(env, ev.block_commands(num_envs, [speed], env.device))
    every = max(1, int(round(1.0 / (fps * env.step_dt))))
    renderer = RobotRenderer(num_envs, width, height, terrain_grid=None if env.terrain is None else env.terrain.grid,
                             azimuth=60.0, elevation=-20.0, distance=2.5 + 0.6 * num_envs)
    frames, falls = [renderer.frame(env.sim.joint_q.cpu().numpy())], 0
    push_step = int(round(cfg.push_time / env.step_dt)) if push else -1
    try:
        for k in range(int(round(seconds / env.step_dt))):
            if k == push_step:
                env.push(torch.arange(num_envs, device=env.device), (cfg.push_force, 0.0, 0.0), cfg.push_duration)
            obs, _, _, _ = env.step(policy(obs))
            falls += int(env.terminated_buf.sum())
            if (k + 1) % every == 0:
                frames.append(renderer.frame(env.sim.joint_q.cpu().numpy()))
    finally:
        renderer.close()
    path = write_video(frames, out, fps=1.0 / (every * env.step_dt))
    return {"path": str(path), "frames": len(frames), "falls": falls}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m warp_biped.play", description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a checkpoint, or teacher / student: the shipped policies")
    ap.add_argument("--terrain", default="plane", help="plane, or a terrain type (uniform, stairs, obstacles, ...)")
    ap.add_argument("--speed", type=float, default=1.0, help="commanded forward speed [m/s]")
    ap.add_argument("--out", default="play.gif", help=".gif (or .mp4 with imageio-ffmpeg)")
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--num_envs", type=int, default=3)
    ap.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--fps", type=float, default=25.0)
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=320)
    ap.add_argument("--push", action="store_true", help="push every robot (100 N, 0.1 s) at t = 2 s")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    try:  # before the policy loads
        check_device(a.device)
        check_terrains(a.terrain, "--terrain")
        check_number(a.speed, "--speed", 0)
        for name in ("seconds", "fps"):
            check_number(getattr(a, name), f"--{name}", 0, low_open=True)
        for name in ("num_envs", "width", "height"):
            check_number(getattr(a, name), f"--{name}", 1, integer=True)
        check_number(a.seed, "--seed", 0, integer=True)
        from warp_biped.render import check_video_path  # first MuJoCo import (GL off), as in play()

        check_video_path(a.out)
    except ValueError as e:
        ap.error(str(e))
    torch.set_num_threads(1)
    wp.config.log_level = wp.LOG_WARNING  # not a line per loaded kernel module
    from warp_biped.policies import load_policy

    try:
        policy = load_policy(a.checkpoint, a.device, what="--checkpoint")
    except (ValueError, FileNotFoundError) as e:  # one line naming the path and what was expected, no traceback
        ap.exit(2, f"{ap.prog}: error: {e}\n")
    res = play(policy, a.terrain, a.speed, a.out, a.seconds, a.num_envs, a.device, a.fps, a.width, a.height,
               a.push, a.seed)
    print(f"[play] wrote {res['path']} ({res['frames']} frames, {res['falls']} falls)")
    return res


if __name__ == "__main__":
    main()
