"""Headless video of a few robots walking a trained policy (no display, no GPU needed).

    python -m warp_biped.play --checkpoint student --terrain uniform --speed 1.0 --video walk.gif
        [--video_length 300] [--num_envs 3] [--device cpu] [--fps 25] [--push]

Robots walk side by side in the evaluation setup (`warp_biped.evaluation.playback`). Rendering:
`warp_biped.evaluation.render` (MuJoCo offscreen, OSMesa by default; MUJOCO_GL=egl for EGL). Without a GL library
(libOSMesa / libEGL), or with MUJOCO_GL=matplotlib, it draws stick figures with matplotlib instead (slower; one
warning line says so). Output .gif (Pillow), or .mp4 where imageio-ffmpeg is installed.
"""

from __future__ import annotations

import argparse

import torch

from warp_biped.checks import check_device, check_number
from warp_biped.cli import renamed
from warp_biped.config import EnvCfg, check_terrains

#: policy steps per second of the env's default config (the help's unit for --video_length)
_STEPS_PER_S = round(1.0 / EnvCfg().step_dt)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m warp_biped.play", description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a checkpoint, or teacher / student: the shipped policies")
    ap.add_argument("--terrain", default="plane",
                    help="plane (MuJoCo's ground plane, the default), flat (a flat mesh tile), or a terrain type "
                         "(uniform, stairs, obstacles, ...)")
    ap.add_argument("--speed", type=float, default=1.0, help="commanded forward speed [m/s] (default 1.0)")
    ap.add_argument("--video", default="play.gif",
                    help="the video to write: .gif (or .mp4 with imageio-ffmpeg) (default play.gif)")
    ap.add_argument("--out", dest="video", default=argparse.SUPPRESS, help=argparse.SUPPRESS)  # the old spelling
    ap.add_argument("--video_length", type=int, default=6 * _STEPS_PER_S,
                    help=f"policy steps to record ({_STEPS_PER_S} a second; default {6 * _STEPS_PER_S})")
    renamed(ap, "--seconds", "--video_length N", f"policy steps, {_STEPS_PER_S} a second")
    ap.add_argument("--num_envs", type=int, default=3, help="robots side by side (default 3)")
    ap.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu",
                    help="cpu, cuda or cuda:<i> (default: cuda:0 where torch sees a CUDA device, else cpu)")
    ap.add_argument("--fps", type=float, default=25.0)
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=320)
    ap.add_argument("--push", action="store_true", help="push every robot (100 N, 0.1 s) at t = 2 s")
    ap.add_argument("--seed", type=int, default=0)
    return ap


def _check(ap: argparse.ArgumentParser, a: argparse.Namespace) -> None:
    """Values checked before the policy loads or anything simulates."""
    try:
        check_device(a.device)
        check_terrains(a.terrain, "--terrain")
        check_number(a.speed, "--speed", 0)
        check_number(a.fps, "--fps", 0, low_open=True)
        for name in ("video_length", "num_envs", "width", "height"):
            check_number(getattr(a, name), f"--{name}", 1, integer=True)
        check_number(a.seed, "--seed", 0, integer=True)
        import warp_biped.evaluation.render  # noqa: F401  (the first MuJoCo import, with GL off: see there)
        from warp_biped.evaluation.video import check_video_path

        check_video_path(a.video)
    except ValueError as e:
        ap.error(str(e))


def main(argv=None) -> dict:
    ap = _parser()
    a = ap.parse_args(argv)
    _check(ap, a)
    torch.set_num_threads(1)
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # not a line per loaded kernel module
    from warp_biped.evaluation.playback import play
    from warp_biped.policies import load_policy

    try:
        policy = load_policy(a.checkpoint, a.device, what="--checkpoint")
    except (ValueError, FileNotFoundError) as e:  # one line naming the path and what was expected, no traceback
        ap.exit(2, f"{ap.prog}: error: {e}\n")
    res = play(policy, a.terrain, a.speed, a.video, a.video_length, a.num_envs, a.device, a.fps, a.width, a.height,
               a.push, a.seed)
    print(f"[play] wrote {res['path']} ({res['frames']} frames, {res['falls']} falls)")
    return res


if __name__ == "__main__":
    main()
