"""Train the biped: `python -m warp_biped.train [--device cpu|cuda[:i]] [--task flat|rough]
[--stage teacher|student|finetune] ...`

Teacher: PPO (rsl-rl-lib's OnPolicyRunner) with the AMP style reward (`warp_biped.amp:AMPPPO`) and the
teacher model (terrain + privileged encoders). Student: rsl-rl's DistillationRunner with
`warp_biped.distill:StudentDistillation`, driven by the student, labelled by the frozen teacher. Finetune: the
distilled student as the actor of the teacher's PPO + AMP (its critic, discriminator and action noise), so the
blind student learns to act on what its history cannot tell it (the terrain ahead) instead of copying a teacher
that sees it.

Runs go to logs/<experiment_name>/<timestamp>_<stage>[_<run_name>]/: env.yaml and train.yaml (the configuration),
tensorboard events, and model_<it>.pt with resume_state_<it>.pt every `save_interval` iterations (and at
`--time_limit`), so that any kill leaves the newest complete pair readable (`warp_biped.checkpoints`). `--resume`
continues from it: iteration count, weights, optimizers, discriminator, the env's own state and the logged
statistics (the same episodes, and the logs the uninterrupted run would have).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time

from warp_biped import checkpoints, cli
from warp_biped.checks import check_device
from warp_biped.learning.config import POLICY_ONLY_CRITIC_WARMUP, PRESETS, STAGES, TrainCfg
from warp_biped.learning.runner import TimeLimitReached, build


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m warp_biped.train", description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:<i> (default cpu)")
    p.add_argument("--task", default=None, choices=list(cli.TASK_TERRAIN),
                   help="flat: walk on the ground plane (EnvCfg.terrain 'plane'); rough: the terrain curriculum "
                        f"('rough'); {cli.defaults_help('terrain')}; "
                        "with --resume, the checkpoint's")
    p.add_argument("--terrain", dest="task", type=cli.terrain_alias, default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    p.add_argument("--stage", default=None, choices=list(STAGES),
                   help="default teacher; with --resume, the checkpoint's. finetune: PPO + AMP on a distilled student "
                        "(--student) with the teacher's critic (--teacher)")
    p.add_argument("--num_envs", type=int, default=None, help=f"{cli.defaults_help('num_envs')}; with --distributed, "
                                                                "the total")
    p.add_argument("--num_workers", type=int, default=None, metavar="K",
                   help="CPU: step the envs in K worker processes, one core each (0 or 1: in this process). Default: "
                        "the usable cores, at most one per 16 envs; on --resume, the checkpoint's number")
    p.add_argument("--preset", default=None, choices=sorted(PRESETS),
                   help="smoke: the CPU default's setup for 100 iterations, a check that training runs (--num_envs "
                        "and --max_iterations still override it)")
    p.add_argument("--max_iterations", type=int, default=None,
                   help=f"{cli.defaults_help('max_iterations')}; with --resume, the total to reach")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time_limit", type=float, default=None, metavar="SECONDS",
                   help="stop after the first iteration ending this long after the run began (build included)")
    p.add_argument("--run_name", default="", help="appended to the run folder's name")
    p.add_argument("--experiment_name", dest="experiment", default="a1_biped", metavar="NAME",
                   help="runs go to <log_root>/<experiment_name>/ (default a1_biped)")
    p.add_argument("--log_root", default="logs", help="(default logs)")
    p.add_argument("--resume", action="store_true", help="continue a run (--load_run, --checkpoint)")
    p.add_argument("--load_run", default=None,
                   help="run folder: its name under <log_root>/<experiment_name>/, or its path (default: the newest "
                        "run)")
    p.add_argument("--checkpoint", default=None,
                   help="model_<it>.pt in that run (default: its newest complete one), or a checkpoint file's path "
                        "(one outside a run folder, e.g. a slimmed campaign state, continues in a new run folder)")
    p.add_argument("--teacher", default=None, help="teacher checkpoint for --stage student and --stage finetune")
    p.add_argument("--student", default=None, help="distilled student checkpoint for --stage finetune")
    p.add_argument(
        "--init_from",
        default=None,
        metavar="PATH",
        help="new teacher run that starts from this teacher checkpoint's weights, normalizers, discriminator and"
        " optimizers, at iteration 0 (e.g. a flat-ground teacher continued with --task rough). A policy-only"
        " checkpoint (the shipped assets/a1/policies/teacher_policy.pt, slim --policy) gives the actor alone: the"
        " critic and discriminator start fresh, with the actor frozen for train.critic_warmup iterations"
        f" (default {POLICY_ONLY_CRITIC_WARMUP} then)",
    )
    p.add_argument("--logger", default="tensorboard", choices=["tensorboard", "wandb"])
    p.add_argument("--save_interval", type=int, default=None, help=f"iterations between checkpoints (default "
                                                                     f"{TrainCfg.save_interval})")
    p.add_argument("--num_steps_per_env", type=int, default=None,
                   help=f"rollout steps per iteration (default {TrainCfg.num_steps_per_env})")
    p.add_argument("--no_amp", dest="amp", action="store_false", help="plain PPO without the style reward")
    p.add_argument("--no-amp", dest="amp", action="store_false", help=argparse.SUPPRESS)  # the old spelling
    p.add_argument("--kp", type=float, default=None, help="PD stiffness (paper 20; the authors' code 80)")
    p.add_argument("--kd", type=float, default=None)
    cli.set_flag(p, "override a config field, e.g. env.init.reference_state_init=0.5, env.rewards.torques=-1e-4,"
                " train.ppo.learning_rate=3e-4 (YAML values; repeatable). With --resume it changes the continued run"
                " (recorded in its env.yaml/train.yaml and checkpoints); fields that define the run's shape are "
                "refused")
    p.add_argument(
        "--distributed",
        action="store_true",
        help="one of K processes started by torchrun --nproc_per_node=K; --num_envs is the total (docs/multi_gpu.md)",
    )
    a = p.parse_args(argv)
    if a.stage is None and not a.resume:
        a.stage = "teacher"
    a.terrain = a.task  # learning.runner reads the task as args.terrain (flat | rough)
    _check_args(p, a)
    return a


def _check_args(p: argparse.ArgumentParser, a: argparse.Namespace) -> None:
    """What argparse cannot check alone: values, and flags that need or exclude each other."""
    for name in ("num_envs", "max_iterations", "save_interval", "num_steps_per_env"):
        v = getattr(a, name)
        if v is not None and v <= 0:
            p.error(f"--{name} must be a positive integer, got {v}")
    if a.num_workers is not None and a.num_workers < 0:
        p.error(f"--num_workers must be an integer >= 0 (0 or 1: the env in this process), got {a.num_workers}")
    if a.preset and a.resume:
        p.error(f"--preset {a.preset} sizes a new run; --resume continues a run with its own size")
    if a.time_limit is not None and not (a.time_limit > 0 and a.time_limit < float("inf")):
        p.error(f"--time_limit must be a finite number of seconds > 0, got {a.time_limit}")
    if a.time_limit is not None and a.distributed:
        p.error("--time_limit stops one process; a distributed run's ranks would not stop together")
    try:
        check_device(a.device)
    except ValueError as e:
        p.error(str(e))
    if a.logger == "wandb" and importlib.util.find_spec("wandb") is None:
        p.error("--logger wandb needs the wandb package (pip install wandb), or use --logger tensorboard")
    if a.stage == "student" and not a.teacher and not a.resume:
        p.error("--stage student needs --teacher PATH (a teacher checkpoint), or --resume")
    if a.stage == "finetune" and not a.resume and not (a.teacher and a.student):
        p.error("--stage finetune needs --student PATH (a distilled student) and --teacher PATH (its teacher: critic, "
                "discriminator and action noise), or --resume")
    if a.stage == "finetune" and not a.amp:
        p.error("--stage finetune continues its teacher's PPO + AMP (discriminator, critic warm-up): drop --no_amp")
    if a.student and a.stage not in ("finetune", None):  # (None: --resume, where check_resume_flags names it)
        p.error(f"--student is for --stage finetune (this is --stage {a.stage})")
    if (a.load_run or a.checkpoint) and not a.resume and a.stage == "teacher":
        p.error("--load_run/--checkpoint are for --resume")
    if a.init_from and (a.resume or a.stage != "teacher"):
        p.error("--init_from starts a new teacher run; it does not combine with --resume or --stage student")
    for o in a.overrides:
        key = o.split("=", 1)[0]
        if "=" not in o or not key.startswith(("env.", "train.")):
            p.error(f"--set expects env.<field>=VALUE or train.<field>=VALUE, got {o!r}")


@cli.plain_stdout_when_redirected()  # (per call: a log file or pipe gets rsl-rl's log without its ANSI codes)
def train(args: argparse.Namespace):
    began = time.monotonic()
    env, runner, tc, log_dir = build(args)
    start = runner.current_learning_iteration
    remaining = tc.max_iterations - start
    k = runner.gpu_world_size
    rank = f"rank {runner.gpu_global_rank}/{k} " if k > 1 else ""
    print(
        f"[warp_biped] {rank}{tc.stage} on {env.device}: {env.num_envs} envs{f' (x {k} processes)' if k > 1 else ''}, "
        f"terrain {env.cfg.terrain}, iterations {start}..{tc.max_iterations - 1}, run {log_dir}",
        flush=True,
    )
    if remaining <= 0:
        more = checkpoints.resume_command(log_dir, args.device, k, max_iterations=2 * tc.max_iterations)
        print(f"[warp_biped] nothing to do: the run already reached {tc.max_iterations} iterations; train further "
              f"with: {more}")
        return runner
    if args.time_limit is not None:
        runner.stop_after(args.time_limit - (time.monotonic() - began))  # the build counts
    try:
        runner.learn(remaining, init_at_random_ep_len=tc.init_at_random_ep_len and start == 0)
    except TimeLimitReached:  # --time_limit: the iteration that crossed it is saved; a clean stop
        if runner.gpu_global_rank == 0:
            print(f"[warp_biped] --time_limit {args.time_limit:g} s reached, stopped "
                  f"{cli.interrupted_line(runner, log_dir, args.device, k)}", flush=True)
        return runner
    except KeyboardInterrupt:  # Ctrl-C, or SIGINT from a time limit: say where to pick up, then stop
        if runner.gpu_global_rank == 0:
            print(f"\n[warp_biped] interrupted {cli.interrupted_line(runner, log_dir, args.device, k)}", flush=True)
        raise
    if runner.gpu_global_rank == 0:
        for line in cli.closing_lines(args, runner, env, tc, log_dir):
            print(f"[warp_biped] {line}", flush=True)
        more = checkpoints.resume_command(log_dir, args.device, k, max_iterations=tc.max_iterations + remaining)
        print(f"[warp_biped] done: checkpoints in {log_dir}; train further with: {more}", flush=True)
    return runner


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        train(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130  # the shell's code for SIGINT
    finally:
        if args.distributed:
            from warp_biped import distributed

            distributed.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
