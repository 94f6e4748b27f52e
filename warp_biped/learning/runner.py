"""The rsl-rl runner subclass (our checkpoints, distributed set-up) and `build`: env, runner and run folder from the
train CLI's arguments."""

from __future__ import annotations

import argparse
import copy
import datetime
import os
import time
from pathlib import Path

import yaml

from warp_biped import checkpoints
from warp_biped.checkpoints import read_stage_checkpoint
from warp_biped.config import EnvCfg
from warp_biped.config import _to_plain as _plain
from warp_biped.learning.config import FINETUNE_TEACHER_NEEDS, POLICY_ONLY_CRITIC_WARMUP, TrainCfg, device_defaults
from warp_biped.learning.overrides import apply_overrides, check_resume_flags, resume_overrides
from warp_biped.learning.rsl_cfg import runner_cfg


class TimeLimitReached(Exception):
    """Raised by a runner after `stop_after`'s deadline, once the iteration that crossed it is logged and saved."""


def _make_runner_class(base):
    class Runner(base):
        """rsl-rl runner whose checkpoints are atomic and carry our configs and the env's state."""

        meta: dict = {}

        def _configure_multi_gpu(self) -> None:
            from warp_biped import distributed

            distributed.configure_runner(self)  # rsl-rl's hard-codes NCCL and cuda:LOCAL_RANK; ours does gloo too

        def save(self, path: str, infos: dict | None = None) -> None:
            ranks = None
            if self.is_distributed:  # collective: every rank hands its state to rank 0, which alone writes
                from warp_biped import distributed

                info = distributed.DistInfo(self.gpu_world_size, self.gpu_global_rank, self.gpu_local_rank)
                ranks = distributed.gather_to_main(distributed.rank_state(self), info)
                if not info.is_main:
                    return
            it = self.current_learning_iteration
            saved = self.alg.save()
            saved["iter"] = it
            saved["infos"] = infos
            saved["warp_biped"] = {**self.meta, "format": checkpoints.FORMAT}
            counts = _curriculum_counts(self.env)
            if counts is not None:  # not per env: a slim campaign state keeps it (a distributed run: rank 0's share)
                saved["curriculum_counts"] = counts
            # The env state and the AMP replay buffer (25 MB once full) are most of a checkpoint's size, and only an
            # exact resume needs them: they go to a file of their own, kept for the newest checkpoints only
            # (TrainCfg.keep_resume_states); eval, export and an older checkpoint's resume do without
            buf = saved.pop("amp_replay_buffer", None)
            if ranks is None:
                state = {"env_state": self.env.state_dict(), "torch_rng": checkpoints.rng_state()}
            else:  # rank 0's entries where single-process tools look for them, every rank's in rank_states
                state = {"env_state": ranks[0]["env_state"], "torch_rng": ranks[0]["torch_rng"], "rank_states": ranks}
                buf = ranks[0].get("amp_replay_buffer", buf)
            if buf is not None:
                state["amp_replay_buffer"] = buf
            state["logger_state"] = checkpoints.logger_state(self.logger)  # rank 0 logs for all
            keep = self.meta.get("train_cfg", {}).get("keep_resume_states", 1)
            checkpoints.save_checkpoint(path, saved, state, keep)
            self.logger.save_model(path, it)

        def stop_after(self, seconds: float) -> None:
            """End `learn` after the first iteration that finishes `seconds` after this call (the first, if <= 0): it is
            logged, saved as model_<it>.pt (as a save_interval save would), and TimeLimitReached raised. A job with
            a wall-clock budget then loses no iterations, where a SIGINT at its deadline loses those since the
            last save."""
            deadline = time.monotonic() + seconds
            log = self.logger.log

            def log_then_stop(*args, **kwargs):
                log(*args, **kwargs)
                if time.monotonic() >= deadline:
                    if self.logger.writer is not None:
                        self.save(os.path.join(self.logger.log_dir, f"model_{self.current_learning_iteration}.pt"))
                    raise TimeLimitReached

            self.logger.log = log_then_stop

        def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
            if not self.is_distributed or self.gpu_global_rank == 0:
                if self.is_distributed and self.logger.log_dir is None:
                    raise ValueError("rank 0 of a distributed run needs a log_dir: it does the saving others join")
                return super().learn(num_learning_iterations, init_at_random_ep_len)
            from warp_biped import distributed

            distributed.learn_following_saves(self, super().learn, num_learning_iterations, init_at_random_ep_len)

    Runner.__name__ = f"WarpBiped{base.__name__}"
    return Runner


def load_finetune(alg, teacher_ck: dict, student_ck: dict, teacher_path, student_path, device) -> None:
    """The finetune stage's start: the student's weights act, with the teacher's action noise (the level its critic
    learned values for); the teacher's critic and discriminator (with its optimizer) continue; PPO's optimizer is
    fresh (its parameters are new)."""
    import torch

    def to(sd: dict) -> dict:
        return {k: v.to(device) for k, v in sd.items()}

    try:
        alg.actor.load_state_dict(to(student_ck["student_state_dict"]), strict=True)
    except RuntimeError as e:
        raise ValueError(f"--student {str(student_path)!r} does not fit the finetune actor: {e}") from e
    teacher_actor = teacher_ck["actor_state_dict"]
    key = "distribution.std_param"
    if key in teacher_actor and key in alg.actor.state_dict():
        with torch.no_grad():
            alg.actor.distribution.std_param.copy_(teacher_actor[key].to(device))
    try:  # (read_stage_checkpoint made sure they are there; finetune always runs AMPPPO)
        alg.critic.load_state_dict(to(teacher_ck["critic_state_dict"]), strict=True)
        alg.discriminator.load_state_dict(to(teacher_ck["discriminator_state_dict"]), strict=True)
        alg.disc_optimizer.load_state_dict(teacher_ck["discriminator_optimizer_state_dict"])
    except (RuntimeError, ValueError) as e:
        raise ValueError(f"--teacher {str(teacher_path)!r} does not fit the finetune critic/discriminator: {e}") from e


def _new_run_dir(log_root: Path, tc: TrainCfg) -> Path:
    stamp = datetime.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    name = f"{stamp}_{tc.stage}" + (f"_{tc.run_name}" if tc.run_name else "")
    d, k = log_root / tc.experiment / name, 2
    while d.exists():  # two runs started within the same second must not share a folder
        d, k = log_root / tc.experiment / f"{name}_{k}", k + 1
    return d


def set_threads() -> None:
    """Small CPUs: one torch thread per usable core at most, and never more than 4 (oversubscription of 2 shared
    cores made small runs 30x slower); Warp's CPU kernels are single-threaded anyway. The same for the updates
    with env worker processes (--num_workers), which take one torch thread each; their rollouts run this
    process on one thread (worker_plan.learner_threads). More threads made a 2-worker rollout 3-6x and the
    update 5-7x slower on a 2-core machine that others were using too (docs/performance.md)."""
    import torch

    from warp_biped.worker_plan import usable_cores

    n = usable_cores()
    torch.set_num_threads(max(1, min(4, n // 2 if n > 2 else 1)))


def set_matmul_precision(tc: TrainCfg, device: str) -> str:
    """Applies tc.cuda_matmul_precision on CUDA devices (FP32 everywhere else); returns the precision in force."""
    import torch

    torch.set_float32_matmul_precision(tc.cuda_matmul_precision if str(device).startswith("cuda") else "highest")
    return torch.get_float32_matmul_precision()


def _resume_configs(args: argparse.Namespace, log_root: Path, info):
    """--resume: the checkpoint (read once: config here, state after the env is built), its configs with the flags
    and --set applied, the 'key: old -> new' lines of those, and the run folder that continues."""
    from warp_biped import distributed

    resume_path = checkpoints.resolve_resume(log_root, args.experiment, args.load_run, args.checkpoint,
                                             log=print if info.is_main else None)
    ck = checkpoints.read_resume_checkpoint(resume_path)
    distributed.check_world_size(ck, resume_path, info)
    env_cfg, tc = checkpoints.saved_configs(ck, resume_path, "--resume checkpoint",
                                            log=lambda m: print(f"[warp_biped] {resume_path}: {m}"))
    env_cfg.device = args.device
    check_resume_flags(args, env_cfg, tc, resume_path)
    if args.max_iterations:
        tc.max_iterations = args.max_iterations
    if args.save_interval:
        tc.save_interval = args.save_interval
    changes = resume_overrides(env_cfg, tc, getattr(args, "overrides", []), resume_path)
    for c in changes:
        print(f"[warp_biped] resume with --set {c}", flush=True)
    if (resume_path.parent / "train.yaml").is_file():
        log_dir = resume_path.parent  # the run's own folder: its checkpoints and events continue there
        if info.is_main:
            for t in checkpoints.remove_stale_temporaries(log_dir):  # what a killed writer left
                print(f"[warp_biped] removed {t.name}, a checkpoint write that was cut off", flush=True)
    else:  # a loose file (shipped, slimmed, carried): the continuation gets a run folder of its own
        if args.run_name:
            tc.run_name = args.run_name
        log_dir = _new_run_dir(log_root, tc)
    return resume_path, ck, env_cfg, tc, changes, log_dir


def _new_configs(args: argparse.Namespace, log_root: Path):
    """A new run: its configs from the flags, device defaults and --set, its run folder, and the checkpoints it
    starts from (`start`: init_ck with init_policy_only / init_weights_only, or the teacher's tck and the student's
    sck), all read before the env is built so that a bad one fails fast."""
    start = {}
    d = device_defaults(args.device, getattr(args, "preset", None))
    env_cfg = EnvCfg(
        num_envs=args.num_envs or d["num_envs"],
        device=args.device,
        seed=args.seed,
        terrain="plane" if (args.terrain or d["terrain"]) == "flat" else "rough",
    )
    if args.kp is not None:
        env_cfg.kp = args.kp
    if args.kd is not None:
        env_cfg.kd = args.kd
    if getattr(args, "init_from", None):
        init_ck = start["init_ck"] = read_stage_checkpoint(args.init_from, "--init_from")
        start["init_policy_only"] = "critic_state_dict" not in init_ck  # e.g. the shipped teacher: actor only
        # weights without optimizer states (tools/slim_checkpoint.py --weights): every network, fresh optimizers
        start["init_weights_only"] = not start["init_policy_only"] and "optimizer_state_dict" not in init_ck
    if args.stage in ("student", "finetune"):
        ft = args.stage == "finetune"  # finetune continues the teacher's critic and discriminator
        needs = FINETUNE_TEACHER_NEEDS if ft else ()
        tck = start["tck"] = read_stage_checkpoint(args.teacher, "--teacher", needs=needs)
        teacher_env, tc = checkpoints.saved_configs(tck, args.teacher, "--teacher")
        tc.stage = args.stage
        env_cfg.terrain = teacher_env.terrain
        env_cfg.height_walls = teacher_env.height_walls  # the teacher labels from the height scan it learned on
        if ft:
            sck = start["sck"] = read_stage_checkpoint(args.student, "--student", "student",
                                                       needs=("student_state_dict",))
            tc.memory_encoder_dims = tuple(sck["warp_biped"]["train_cfg"]["memory_encoder_dims"])
    else:
        tc = TrainCfg()
    tc.seed = args.seed
    tc.run_name = args.run_name
    tc.experiment = args.experiment
    tc.logger = args.logger
    tc.amp_enabled = args.amp and tc.stage in ("teacher", "finetune")
    tc.max_iterations = args.max_iterations or d["max_iterations"]
    tc.amp.mini_batch_size = d["amp_mini_batch"]
    tc.amp.num_mini_batches = d["amp_batches"]
    if args.save_interval:
        tc.save_interval = args.save_interval
    if args.num_steps_per_env:
        tc.num_steps_per_env = args.num_steps_per_env
    apply_overrides(env_cfg, tc, getattr(args, "overrides", []))
    if getattr(args, "init_from", None) and start["init_policy_only"] and tc.critic_warmup == 0:
        tc.critic_warmup = POLICY_ONLY_CRITIC_WARMUP  # recorded in train.yaml, so a resume keeps the warm-up
    return env_cfg, tc, _new_run_dir(log_root, tc), start


def _curriculum_counts(env):
    """The terrain curriculum's level counts per column (numpy), or None: no curriculum in this process."""
    terrain = getattr(env, "terrain", None)
    if terrain is None or not terrain.curriculum.enabled:
        return None
    return terrain.curriculum.level_counts().cpu().numpy()


def _resume_state(runner, env, ck: dict, resume_path: Path, info) -> None:
    """--resume: weights, optimizers and iteration, then the env's state, RNG, replay buffer and logged statistics
    where the checkpoint still has them."""
    from warp_biped import distributed

    runner.load(str(resume_path), map_location=env.device)
    runner.current_learning_iteration = ck["iter"] + 1  # model_<it>.pt holds the state after iteration it
    if "env_state" not in ck:  # slimmed (tools/slim_checkpoint.py), or an older one whose resume state was pruned
        why = (f"its {ck['resume_state']} was removed (TrainCfg.keep_resume_states keeps the newest only)"
               if "resume_state" in ck else "no env state in the checkpoint")
        print(f"[warp_biped] {resume_path}: {why}; episodes start afresh, the replay buffer empty", flush=True)
        if ck.get("curriculum_counts") is not None:
            if hasattr(env, "resume_curriculum") and _curriculum_counts(env) is not None:
                env.resume_curriculum(ck["curriculum_counts"])
                print(f"[warp_biped] terrain levels drawn from the checkpoint's curriculum (mean level "
                      f"{env.terrain.mean_level().item():.2f})", flush=True)
            else:
                print("[warp_biped] the checkpoint's terrain curriculum is not applied: this env has no curriculum "
                      "grid in this process", flush=True)
    elif info.enabled:
        distributed.restore_rank_state(runner, ck, info)  # this rank's env, RNG and replay buffer
    else:
        env.load_state_dict(ck["env_state"])
        checkpoints.set_rng_state(ck["torch_rng"])
        if "amp_replay_buffer" in ck and getattr(runner.alg, "replay_buffer", None) is not None:
            runner.alg.replay_buffer.load_state_dict(ck["amp_replay_buffer"])  # (restore_rank_state does its own)
    if "env_state" in ck and "logger_state" in ck and info.is_main:  # rank 0 logs for all
        checkpoints.load_logger_state(runner.logger, ck["logger_state"])


def _start_from(runner, env, args: argparse.Namespace, tc: TrainCfg, start: dict) -> None:
    """A new run's starting weights: --init_from's, the teacher's (student), or the student's and the teacher's
    (finetune); a plain teacher starts fresh."""
    if getattr(args, "init_from", None):
        policy_only = start["init_policy_only"]
        try:  # a policy-only checkpoint: the actor (normalizer and action noise included); the rest starts fresh
            load_cfg = ({"actor": True} if policy_only
                        else {"actor": True, "critic": True, "discriminator": True} if start["init_weights_only"]
                        else None)
            runner.alg.load(start["init_ck"], load_cfg, strict=True)
        except (RuntimeError, KeyError) as e:
            raise ValueError(f"--init_from {args.init_from!r} does not fit this teacher: {e}") from e
        if policy_only:
            print(f"[warp_biped] --init_from {args.init_from}: policy-only checkpoint, so the critic, discriminator "
                  f"and optimizers start fresh; the actor is frozen for the first {tc.critic_warmup} iterations "
                  "(train.critic_warmup)", flush=True)
        runner.current_learning_iteration = 0
        runner.meta["init_from"] = str(args.init_from)
    elif tc.stage == "student":
        try:
            runner.load(args.teacher, map_location=env.device)
        except RuntimeError as e:
            raise ValueError(f"--teacher {args.teacher!r} does not fit the student's teacher network: {e}") from e
        runner.current_learning_iteration = 0
    elif tc.stage == "finetune":
        load_finetune(runner.alg, start["tck"], start["sck"], args.teacher, args.student, env.device)
        runner.current_learning_iteration = 0
        runner.meta["finetune_from"] = {"teacher": str(args.teacher), "student": str(args.student)}


def build(args: argparse.Namespace):
    """Env, runner and run folder from the CLI arguments (also used by tests)."""
    import torch
    import warp as wp
    from rsl_rl.runners import DistillationRunner, OnPolicyRunner

    from warp_biped import distributed, rollout_checks, vec_workers, worker_plan

    info = distributed.launch_info(getattr(args, "distributed", False))
    device = distributed.rank_device(args.device, info)  # cuda:LOCAL_RANK with K > 1 processes
    set_threads()
    if info.enabled and device == "cpu":  # the processes share the cores
        torch.set_num_threads(max(1, torch.get_num_threads() // info.world_size))
    # Warp 1.19: quiet was replaced by log_level. WARP_BIPED_LOG_MODULES=1 prints each module load with
    # "(compiled)" or "(cached)", which tells whether a carried kernel cache was used.
    wp.config.log_level = wp.LOG_INFO if os.environ.get("WARP_BIPED_LOG_MODULES") == "1" else wp.LOG_WARNING
    t_start = time.perf_counter()
    log_root = Path(args.log_root)
    resume_path, changes = None, []
    if args.resume:
        resume_path, ck, env_cfg, tc, changes, log_dir = _resume_configs(args, log_root, info)
    else:
        env_cfg, tc, log_dir, start = _new_configs(args, log_root)
    tc.validate()
    env_cfg.validate()
    # K processes: env_cfg is the run's (total num_envs, base seed); each rank simulates its share with seed + rank
    rank_cfg = distributed.rank_env_cfg(env_cfg, info, device)
    distributed.init_process_group(info, device)
    if resume_path is None or log_dir != resume_path.parent:
        log_dir = Path(distributed.broadcast_object(str(log_dir), info))  # rank 0's time stamp names the run
    torch.manual_seed(tc.seed + info.rank)
    set_matmul_precision(tc, device)
    t_env = time.perf_counter()
    env = vec_workers.make_env(rank_cfg, getattr(args, "num_workers", None), distributed=info.enabled,
                               saved_state=ck.get("env_state") if resume_path is not None else None)
    t_runner = time.perf_counter()
    cfg = runner_cfg(tc, env_cfg)
    base = DistillationRunner if tc.stage == "student" else OnPolicyRunner
    runner_cls = _make_runner_class(base)
    if info.is_main:
        log_dir.mkdir(parents=True, exist_ok=True)
    # other ranks get no log_dir, so rsl-rl's logger writes nothing there
    runner = runner_cls(env, copy.deepcopy(cfg), log_dir=str(log_dir) if info.is_main else None, device=env.device)
    if tc.sync_free_rollout:
        rollout_checks.install(runner)
    if getattr(env, "num_workers", 0) > 1:
        worker_plan.learner_threads(runner)  # one torch thread while the workers step, set_threads' for updates
    runner.meta = {"stage": tc.stage, "env_cfg": env_cfg.to_dict(), "train_cfg": _plain(tc)}
    if resume_path is not None and log_dir != resume_path.parent:
        runner.meta["resumed_from"] = str(resume_path)
    if changes:
        runner.meta["resume_overrides"] = changes  # env_cfg / train_cfg above already hold the new values
    if info.enabled:
        runner.meta["distributed"] = distributed.meta(info, env_cfg, device)
    if resume_path is not None:
        _resume_state(runner, env, ck, resume_path, info)
    else:
        _start_from(runner, env, args, tc, start)
    done = time.perf_counter()
    #: where a job's start-up goes (configs and imports, env build with its kernel loads, runner and its state)
    runner.startup_seconds = {"configs": t_env - t_start, "env": t_runner - t_env, "runner": done - t_runner}
    if info.is_main:
        print("[warp_biped] start-up: " + ", ".join(f"{k} {v:.1f} s" for k, v in runner.startup_seconds.items()),
              flush=True)
    if info.is_main:
        # atomic: a resume rewrites them in a folder a kill must not leave half-written
        checkpoints.atomic_write_text(log_dir / "env.yaml", yaml.safe_dump(env_cfg.to_dict(), sort_keys=False))
        checkpoints.atomic_write_text(log_dir / "train.yaml", yaml.safe_dump(_plain(tc), sort_keys=False))
        checkpoints.atomic_write_text(log_dir / "runner.yaml", yaml.safe_dump(_plain(cfg), sort_keys=False))
        if info.enabled:
            checkpoints.atomic_write_text(log_dir / "distributed.yaml",
                                          yaml.safe_dump(runner.meta["distributed"], sort_keys=False))
    return env, runner, tc, log_dir
