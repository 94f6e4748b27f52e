"""Train the biped: `python -m warp_biped.train [--device cpu|cuda[:i]] [--stage teacher|student|finetune] ...`

Teacher: PPO (rsl-rl-lib's OnPolicyRunner) with the AMP style reward (`warp_biped.amp:AMPPPO`) and the
teacher model (terrain + privileged encoders). Student: rsl-rl's DistillationRunner with
`warp_biped.distill:StudentDistillation`, driven by the student, labelled by the frozen teacher. Finetune: the
distilled student as the actor of the teacher's PPO + AMP (its critic, discriminator and action noise), so the
blind student learns to act on what its history cannot tell it (the terrain ahead) instead of copying a teacher
that sees it.

Runs go to logs/<experiment>/<timestamp>_<run_name>/ with env.yaml and train.yaml (the full configuration),
tensorboard events, and checkpoints model_<it>.pt with their resume_state_<it>.pt every `save_interval` iterations,
written so that a kill at any moment, SIGKILL included, leaves the newest complete pair readable
(`warp_biped.checkpoints`, which owns the format). `--resume` continues from a run's newest complete checkpoint:
iteration count, weights, optimizers, discriminator, the env's own state and the logged statistics (so a resumed
run continues the same episodes and logs what the uninterrupted run would have).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import datetime
import importlib.util
import os
import re
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from warp_biped import checkpoints
from warp_biped.checks import check_all_finite, check_device, check_number, check_positive_ints
from warp_biped.config import EnvCfg, _coerce, _from_plain  # noqa: F401 (policies and tests import it from here)
from warp_biped.config import _to_plain as _plain
from warp_biped.paths import MOTIONS_DIR, default_motion_files

CHECKPOINT_FORMAT = checkpoints.FORMAT


@dataclass
class PPOCfg:
    learning_rate: float = 1e-3
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.005
    max_grad_norm: float = 1.0
    desired_kl: float = 0.01
    schedule: str = "adaptive"


@dataclass
class AMPCfg:
    style_reward_weight: float = 0.02  #: w_s per step (the env's task terms are scale x dt ~ 0.03 per step)
    grad_penalty_coef: float = 10.0  #: alpha, eq. 3 of the paper
    hidden_dims: tuple[int, ...] = (1024, 512)
    learning_rate: float = 1e-4
    num_mini_batches: int = 4
    mini_batch_size: int = 1024
    replay_buffer_size: int = 100000
    motion_files: tuple[str, ...] = ()  #: default: the shipped clips walk, run, fast_run


@dataclass
class AdaptationCfg:
    """Regularized online adaptation of the teacher latent (`warp_biped/adaptation.py`), teacher stage only: an
    adaptation module learns the latent from the 45-step history during RL, and the teacher's latent is pulled toward
    its estimate, so the student (which starts from the module) can follow it."""

    enabled: bool = False
    coef: float = 0.5  #: weight of |l - sg(l_hat)|^2 in PPO's loss once ramped up
    ramp_iterations: int = 300  #: iterations (counted from the switch-on) over which coef rises from 0
    learning_rate: float = 1e-3
    num_epochs: int = 1
    num_mini_batches: int = 4
    #: pull the latent toward l_hat rescaled, per dimension and mini-batch, to the latent's own mean and spread: a
    #: regression estimate spreads less than its target, so the plain pull shrinks the latent run after run
    match_scale: bool = False


STAGES = ("teacher", "student", "finetune")
UPDATE_CAPTURES = ("none", "cuda_graph", "compile")  # warp_biped.learning.capture.CAPTURE_MODES (not imported: torch)


@dataclass
class TrainCfg:
    experiment: str = "a1_biped"
    run_name: str = ""
    stage: str = "teacher"
    seed: int = 0
    max_iterations: int = 300
    num_steps_per_env: int = 24
    save_interval: int = 50
    logger: str = "tensorboard"
    init_at_random_ep_len: bool = True
    actor_hidden_dims: tuple[int, ...] = (256, 128, 64)
    critic_hidden_dims: tuple[int, ...] = (512, 256, 128)
    init_noise_std: float = 1.0
    ppo: PPOCfg = field(default_factory=PPOCfg)
    amp: AMPCfg = field(default_factory=AMPCfg)
    amp_enabled: bool = True
    adaptation: AdaptationCfg = field(default_factory=AdaptationCfg)
    # student
    student_learning_rate: float = 1e-3
    reconstruction_coef: float = 1.0
    memory_encoder_dims: tuple[int, ...] = (512, 256)
    #: finetune: PPO's starting learning rate (the adaptive schedule moves it); lower than a teacher's 1e-3 because
    #: the actor starts from a working policy
    finetune_learning_rate: float = 1e-4
    #: finetune: first iterations with the student frozen while the teacher's critic learns the student's values, so
    #: the first policy steps follow the student's advantages, not the teacher's
    finetune_critic_warmup: int = 20
    #: teacher (AMP): first iterations with the actor frozen while the critic and discriminator learn. 0 (default)
    #: is none, except when --init_from gives a policy-only checkpoint (no critic, e.g. the shipped teacher): the
    #: fresh critic then gets POLICY_ONLY_CRITIC_WARMUP iterations, so the first policy steps follow learned values
    critic_warmup: int = 0
    #: torch.set_float32_matmul_precision on CUDA: "high" lets the MLPs' matmuls use TF32 tensor cores (PPO and
    #: discriminator updates are matmul bound at thousands of envs); "highest" keeps full FP32. CPU runs keep "highest".
    cuda_matmul_precision: str = "high"
    #: How many of the newest checkpoints keep their resume state (env state, RNG and the AMP replay buffer; ~23 KB
    #: per env: ~370 MB at 16,384 envs, plus up to 25 MB) in a resume_state_<it>.pt beside them; older ones keep
    #: weights, optimizers and normalizers and resume with fresh episodes and an empty replay buffer. 0 keeps all.
    keep_resume_states: int = 1
    #: rsl-rl's per-step NaN check and finished-episode logging each sync the host with the GPU (ten syncs a step);
    #: on, the same checks and statistics run once per iteration instead (`warp_biped.rollout_checks`)
    sync_free_rollout: bool = True
    #: PPO's update and the AMP discriminator's steps without host reads until the iteration's one log read
    #: (`warp_biped.learning.ppo_amp`, the same update to float rounding); false runs rsl-rl's PPO.update and
    #: AMPPPO's discriminator steps (the A/B of `tools/bench_kernels.py --bench update`)
    fused_update: bool = True
    #: the fused update's mini-batch steps: "none" (eager), "cuda_graph" (replayed CUDA graphs: CUDA, one process, no
    #: latent adaptation), "compile" (torch.compile reduce-overhead; the discriminator's double backward stays eager)
    update_capture: str = "none"

    def validate(self) -> None:
        check_all_finite(self, "TrainCfg")
        if self.stage not in STAGES:
            raise ValueError(f"TrainCfg.stage must be one of {', '.join(STAGES)}, got {self.stage!r}")
        check_number(self.seed, "TrainCfg.seed", 0, integer=True)
        for where, group, name in ((None, self, "amp_enabled"), (None, self, "init_at_random_ep_len"),
                                   (None, self, "sync_free_rollout"), (None, self, "fused_update"),
                                   ("adaptation", self.adaptation, "enabled"),
                                   ("adaptation", self.adaptation, "match_scale")):
            if not isinstance(getattr(group, name), bool):
                key = name if where is None else f"{where}.{name}"
                raise ValueError(f"TrainCfg.{key} must be true or false, got {getattr(group, name)!r}")
        for name in ("experiment", "run_name"):  # they name folders under the log root
            v = getattr(self, name)
            if not isinstance(v, str) or not re.fullmatch(r"[A-Za-z0-9._-]*", v) or v in (".", "..") \
                    or (name == "experiment" and not v):
                raise ValueError(f"TrainCfg.{name} (a folder name) may hold only letters, digits, '.', '_' and "
                                 f"'-'{' and must not be empty' if name == 'experiment' else ''}, got {v!r}")
        for name in ("actor_hidden_dims", "critic_hidden_dims", "memory_encoder_dims"):
            check_positive_ints(getattr(self, name), f"TrainCfg.{name}")
        check_positive_ints(self.amp.hidden_dims, "TrainCfg.amp.hidden_dims")
        for name in ("init_noise_std", "student_learning_rate", "finetune_learning_rate"):
            check_number(getattr(self, name), f"TrainCfg.{name}", 0, low_open=True)
        check_number(self.reconstruction_coef, "TrainCfg.reconstruction_coef", 0)
        p = self.ppo
        for name in ("learning_rate", "clip_param", "value_loss_coef", "max_grad_norm", "desired_kl"):
            check_number(getattr(p, name), f"TrainCfg.ppo.{name}", 0, low_open=True)
        check_number(p.entropy_coef, "TrainCfg.ppo.entropy_coef", 0)
        for name in ("gamma", "lam"):
            check_number(getattr(p, name), f"TrainCfg.ppo.{name}", 0, 1)
        for name in ("num_learning_epochs", "num_mini_batches"):
            check_number(getattr(p, name), f"TrainCfg.ppo.{name}", 1, integer=True)
        if p.schedule not in ("adaptive", "fixed"):
            raise ValueError(f"TrainCfg.ppo.schedule must be 'adaptive' or 'fixed', got {p.schedule!r}")
        a = self.amp
        for name in ("style_reward_weight", "grad_penalty_coef"):
            check_number(getattr(a, name), f"TrainCfg.amp.{name}", 0)
        check_number(a.learning_rate, "TrainCfg.amp.learning_rate", 0, low_open=True)
        for name in ("num_mini_batches", "mini_batch_size", "replay_buffer_size"):
            check_number(getattr(a, name), f"TrainCfg.amp.{name}", 1, integer=True)
        for name in ("max_iterations", "num_steps_per_env", "save_interval"):
            check_number(getattr(self, name), f"TrainCfg.{name}", 1, integer=True)
        for name in ("finetune_critic_warmup", "critic_warmup", "keep_resume_states"):
            check_number(getattr(self, name), f"TrainCfg.{name}", 0, integer=True)
        if self.critic_warmup and self.stage == "teacher" and not self.amp_enabled:  # (other stages ignore it)
            raise ValueError("TrainCfg.critic_warmup needs the AMP teacher (amp_enabled): the warm-up lives in AMPPPO")
        if self.cuda_matmul_precision not in ("highest", "high", "medium"):
            raise ValueError("TrainCfg.cuda_matmul_precision must be 'highest', 'high' or 'medium', "
                             f"got {self.cuda_matmul_precision!r}")
        ad = self.adaptation  # checked here too (LatentAdaptation checks its arguments): errors before the env builds
        check_number(ad.coef, "TrainCfg.adaptation.coef", 0)
        check_number(ad.learning_rate, "TrainCfg.adaptation.learning_rate", 0, low_open=True)
        for name, low in (("ramp_iterations", 0), ("num_epochs", 1), ("num_mini_batches", 1)):
            check_number(getattr(ad, name), f"TrainCfg.adaptation.{name}", low, integer=True)
        if ad.enabled and self.stage == "teacher" and not self.amp_enabled:
            raise ValueError("TrainCfg.adaptation.enabled needs the AMP teacher (amp_enabled): it lives in AMPPPO")
        if self.update_capture not in UPDATE_CAPTURES:
            raise ValueError(f"TrainCfg.update_capture must be one of {', '.join(map(repr, UPDATE_CAPTURES))}, "
                             f"got {self.update_capture!r}")
        if self.update_capture != "none" and not self.fused_update:
            raise ValueError(f"TrainCfg.update_capture={self.update_capture!r} captures the fused update: it needs "
                             "TrainCfg.fused_update true")
        if self.update_capture == "cuda_graph" and ad.enabled and self.stage == "teacher":
            raise ValueError("TrainCfg.update_capture='cuda_graph' does not run latent adaptation (its coefficient "
                             "ramps every update); use 'none' with adaptation.enabled")
        if self.logger not in ("tensorboard", "wandb"):
            raise ValueError(f"TrainCfg.logger must be 'tensorboard' or 'wandb', got {self.logger!r}")


TEACHER_GROUPS = ["policy", "privileged", "height_scan"]
STUDENT_GROUPS = ["policy", "history"]


def teacher_actor_cfg(tc: TrainCfg) -> dict:
    return {
        "class_name": "warp_biped.models:TeacherModel",
        "hidden_dims": list(tc.actor_hidden_dims),
        "obs_normalization": True,
        "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": tc.init_noise_std},
    }


def student_model_cfg(tc: TrainCfg) -> dict:
    return {
        "class_name": "warp_biped.models:StudentModel",
        "obs_normalization": True,
        "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.1},
        "memory_encoder_dims": list(tc.memory_encoder_dims),
        "latent_dim": 24,
    }


def _ppo_class(tc: TrainCfg) -> str:
    if tc.fused_update:
        return f"warp_biped.learning.ppo_amp:{'FusedAMPPPO' if tc.amp_enabled else 'FusedPPO'}"
    return "warp_biped.amp:AMPPPO" if tc.amp_enabled else "PPO"


def runner_cfg(tc: TrainCfg, env_cfg: EnvCfg) -> dict:
    """The rsl-rl runner configuration (a plain dict) for the chosen stage."""
    common = {
        "num_steps_per_env": tc.num_steps_per_env,
        "save_interval": tc.save_interval,
        # rsl-rl 5.5's dict form (its plain "wandb" string is deprecated and leaves the project unnamed)
        "logger": tc.logger if tc.logger == "tensorboard" else {"class_name": "WandbLogWriter",
                                                                 "project_name": tc.experiment},
        "check_for_nan": not tc.sync_free_rollout,  # else rollout_checks does it once per iteration
        "seed": tc.seed,
    }
    if tc.stage in ("teacher", "finetune"):
        alg = {"class_name": _ppo_class(tc), **dataclasses.asdict(tc.ppo)}
        if tc.fused_update:
            alg["update_capture"] = tc.update_capture
        if tc.stage == "finetune":
            alg["learning_rate"] = tc.finetune_learning_rate
            alg["critic_warmup_updates"] = tc.finetune_critic_warmup
        elif tc.critic_warmup:
            alg["critic_warmup_updates"] = tc.critic_warmup
        if tc.amp_enabled:
            files = list(tc.amp.motion_files) or default_motion_files()
            if not files:
                raise FileNotFoundError(
                    f"no motion clips in {MOTIONS_DIR}: run `python -m warp_biped.refgen`, or pass --no-amp"
                )
            amp = dataclasses.asdict(tc.amp)
            amp["motion_files"] = files
            amp["hidden_dims"] = list(tc.amp.hidden_dims)
            amp["dt"] = env_cfg.step_dt
            alg["amp_cfg"] = amp
        if tc.stage == "teacher" and tc.adaptation.enabled:
            ad = tc.adaptation
            alg["adaptation_cfg"] = {
                "coef": ad.coef,
                "ramp_updates": ad.ramp_iterations,
                "learning_rate": ad.learning_rate,
                "num_epochs": ad.num_epochs,
                "num_mini_batches": ad.num_mini_batches,
                "match_scale": ad.match_scale,
                "hidden_dims": list(tc.memory_encoder_dims),  # the student's memory encoder: it starts from this
            }
        student = tc.stage == "finetune"  # the student acts; the critic keeps the teacher's inputs
        return {
            **common,
            "obs_groups": {
                "actor": list(STUDENT_GROUPS if student else TEACHER_GROUPS),
                "critic": list(TEACHER_GROUPS),
            },
            "algorithm": alg,
            "actor": student_model_cfg(tc) if student else teacher_actor_cfg(tc),
            "critic": {
                "class_name": "MLPModel",
                "hidden_dims": list(tc.critic_hidden_dims),
                "obs_normalization": True,
            },
        }
    return {
        **common,
        "obs_groups": {"student": list(STUDENT_GROUPS), "teacher": list(TEACHER_GROUPS)},
        "algorithm": {
            "class_name": "warp_biped.distill:StudentDistillation",
            "learning_rate": tc.student_learning_rate,
            "gradient_length": 1,
            "num_learning_epochs": 1,
            "loss_type": "mse",
            "reconstruction_coef": tc.reconstruction_coef,
            "init_student_from_teacher": True,
        },
        "student": student_model_cfg(tc),
        "teacher": teacher_actor_cfg(tc),
    }


# ---------------------------------------------------------------------------- runners with our checkpoints
# the checkpoint format lives in warp_biped.checkpoints; these names stay importable from here
_atomic_torch_save = checkpoints.atomic_save
RESUME_STATE_PREFIX = checkpoints.RESUME_STATE_PREFIX
_prune_resume_states = checkpoints.prune_resume_states
_rng_state = checkpoints.rng_state
_set_rng_state = checkpoints.set_rng_state
read_checkpoint = checkpoints.read_checkpoint
read_stage_checkpoint = checkpoints.read_stage_checkpoint
newest_checkpoint = checkpoints.newest_checkpoint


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
            saved["warp_biped"] = {**self.meta, "format": CHECKPOINT_FORMAT}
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

        def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
            if not self.is_distributed or self.gpu_global_rank == 0:
                if self.is_distributed and self.logger.log_dir is None:
                    raise ValueError("rank 0 of a distributed run needs a log_dir: it does the saving others join")
                return super().learn(num_learning_iterations, init_at_random_ep_len)
            from warp_biped import distributed

            distributed.learn_following_saves(self, super().learn, num_learning_iterations, init_at_random_ep_len)

    Runner.__name__ = f"WarpBiped{base.__name__}"
    return Runner


#: what --stage finetune takes from its teacher's checkpoint (a policy-only one lacks them)
FINETUNE_TEACHER_NEEDS = ("critic_state_dict", "discriminator_state_dict", "discriminator_optimizer_state_dict")

#: critic warm-up iterations of a teacher started --init_from a policy-only checkpoint (TrainCfg.critic_warmup 0):
#: a fresh critic's values are noise at first, and advantages from them would pull a working actor off its gait
POLICY_ONLY_CRITIC_WARMUP = 50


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


# ---------------------------------------------------------------------------- CLI
#: --preset: named run sizes for new runs (flags given beside one still win)
PRESETS = {
    "smoke": {"num_envs": 64, "max_iterations": 100},  # the CPU default's setup, shortened to a few-minute check
}


def device_defaults(device: str, preset: str | None = None) -> dict:
    """CPU: a small flat-ground teacher that learns visibly in ~10 minutes on 2 cores. CUDA: the full setup.
    `preset` (PRESETS) replaces some of them."""
    if device == "cpu":
        # the discriminator's 1024 x 512 MLP dominates small CPU runs: fewer, smaller AMP batches there
        d = {"num_envs": 64, "max_iterations": 500, "terrain": "flat", "amp_mini_batch": 256, "amp_batches": 2}
        return {**d, **PRESETS.get(preset, {})}
    d = {"num_envs": 4096, "max_iterations": 5000, "terrain": "rough", "amp_mini_batch": 4096, "amp_batches": 4}
    return {**d, **PRESETS.get(preset, {})}


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m warp_biped.train", description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:<i>")
    p.add_argument("--stage", default=None, choices=list(STAGES),
                   help="default teacher; with --resume, the checkpoint's. finetune: PPO + AMP on a distilled student "
                        "(--student) with the teacher's critic (--teacher)")
    p.add_argument("--terrain", default=None, choices=["flat", "rough"], help="default: flat on CPU, rough on CUDA")
    p.add_argument("--num_envs", type=int, default=None)
    p.add_argument("--num_workers", type=int, default=None, metavar="K",
                   help="CPU: step the envs in K worker processes, one core each (0 or 1: in this process). Default: "
                        "the usable cores, at most one per 16 envs; on --resume, the checkpoint's number")
    p.add_argument("--preset", default=None, choices=sorted(PRESETS),
                   help="smoke: the CPU default's setup for 100 iterations, a check that training runs (--num_envs "
                        "and --max_iterations still override it)")
    p.add_argument("--max_iterations", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--run_name", default="")
    p.add_argument("--experiment", default="a1_biped")
    p.add_argument("--log_root", default="logs")
    p.add_argument("--resume", action="store_true", help="continue a run (--load_run, --checkpoint)")
    p.add_argument("--load_run", default=None,
                   help="run folder: its name under <log_root>/<experiment>/, or its path (default: the newest run)")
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
        " optimizers, at iteration 0 (e.g. a flat-ground teacher continued on --terrain rough). A policy-only"
        " checkpoint (the shipped assets/a1/policies/teacher_policy.pt, slim --policy) gives the actor alone: the"
        " critic and discriminator start fresh, with the actor frozen for train.critic_warmup iterations"
        f" (default {POLICY_ONLY_CRITIC_WARMUP} then)",
    )
    p.add_argument("--logger", default="tensorboard", choices=["tensorboard", "wandb"])
    p.add_argument("--save_interval", type=int, default=None)
    p.add_argument("--num_steps_per_env", type=int, default=None)
    p.add_argument("--no-amp", dest="amp", action="store_false", help="plain PPO without the style reward")
    p.add_argument("--kp", type=float, default=None, help="PD stiffness (paper 20; the authors' code 80)")
    p.add_argument("--kd", type=float, default=None)
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config field, e.g. env.init.reference_state_init=0.5, env.rewards.torques=-1e-4,"
        " train.ppo.learning_rate=3e-4 (YAML values; repeatable). With --resume it changes the continued run"
        " (recorded in its env.yaml/train.yaml and checkpoints); fields that define the run's shape are refused",
    )
    p.add_argument(
        "--distributed",
        action="store_true",
        help="one of K processes started by torchrun --nproc_per_node=K; --num_envs is the total (docs/multi_gpu.md)",
    )
    a = p.parse_args(argv)
    if a.stage is None and not a.resume:
        a.stage = "teacher"
    for name in ("num_envs", "max_iterations", "save_interval", "num_steps_per_env"):
        v = getattr(a, name)
        if v is not None and v <= 0:
            p.error(f"--{name} must be a positive integer, got {v}")
    if a.num_workers is not None and a.num_workers < 0:
        p.error(f"--num_workers must be an integer >= 0 (0 or 1: the env in this process), got {a.num_workers}")
    if a.preset and a.resume:
        p.error(f"--preset {a.preset} sizes a new run; --resume continues a run with its own size")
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
        p.error("--stage finetune continues its teacher's PPO + AMP (discriminator, critic warm-up): drop --no-amp")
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
    return a


def apply_overrides(env_cfg: EnvCfg, tc, overrides: list[str]) -> None:
    """`--set env.a.b=VALUE` / `train.a.b=VALUE`: VALUE is read as YAML and checked against the field's type as the
    config files are (lists become tuples, ints become floats); unknown fields are errors."""
    for o in overrides:
        key, raw = o.split("=", 1)
        root, *path = key.split(".")
        obj = env_cfg if root == "env" else tc
        for i, name in enumerate(path):
            if not dataclasses.is_dataclass(obj) or name not in {f.name for f in dataclasses.fields(obj)}:
                where = ".".join([root, *path[:i]])
                fields = sorted(f.name for f in dataclasses.fields(obj)) if dataclasses.is_dataclass(obj) else []
                raise ValueError(f"--set {o!r}: {where} has no field {name!r} (fields: {', '.join(fields)})")
            if i < len(path) - 1:
                obj = getattr(obj, name)
        if not path:
            raise ValueError(f"--set {o!r}: name a field, e.g. {root}.seed=1")
        old = getattr(obj, path[-1])
        if dataclasses.is_dataclass(old):
            raise ValueError(f"--set {o!r}: {key} is a group of fields; set one of them")
        try:
            val = yaml.safe_load(raw)
        except yaml.YAMLError as e:
            raise ValueError(f"--set {o!r}: {raw!r} is not a YAML value ({e})") from e
        if isinstance(val, str):  # YAML 1.1 reads 3e-4 (no dot) as a string
            try:
                val = float(val)
            except ValueError:
                pass
        tp = typing.get_type_hints(type(obj))[path[-1]]
        setattr(obj, path[-1], _coerce(tp, val, f"--set {o!r}: {key}"))  # the YAML loader's type checks


#: --set fields a resumed run cannot change: the env count and terrain size the saved state (its robots' tile origins
#: point into the grid's layout), the stage and seed name it
RUN_DEFINING = ("env.num_envs", "env.terrain", "env.terrain_rows", "env.terrain_cols", "env.terrain_tile_size",
                "env.terrain_proportions", "env.device", "env.seed", "train.stage", "train.seed", "train.experiment",
                "train.num_steps_per_env")


def resume_overrides(env_cfg: EnvCfg, tc, overrides: list[str], resume_path: Path) -> list[str]:
    """--set on --resume: applied to the checkpoint's config; returns 'key: old -> new' lines for the log. Fields
    that size the saved state (RUN_DEFINING) and network sizes (checked when the weights load) cannot change."""
    bad = [o for o in overrides if o.split("=", 1)[0] in RUN_DEFINING]
    if bad:
        raise SystemExit(
            f"train --resume {resume_path}: --set {', '.join(bad)} would redefine the run "
            f"({', '.join(RUN_DEFINING)} are fixed); start a new run (--init_from for a teacher's weights)"
        )
    before = {"env": env_cfg.to_dict(), "train": _plain(tc)}
    apply_overrides(env_cfg, tc, overrides)
    after = {"env": env_cfg.to_dict(), "train": _plain(tc)}
    changes = []
    for o in overrides:
        root, *path = o.split("=", 1)[0].split(".")
        old, new = before[root], after[root]
        for name in path:
            old, new = old[name], new[name]
        changes.append(f"{'.'.join([root, *path])}: {old!r} -> {new!r}")
    return changes


def check_resume_flags(args, env_cfg: EnvCfg, tc: TrainCfg, resume_path: Path) -> None:
    """--resume continues a run with the config saved in its checkpoint; a flag that would define the run
    differently is an error rather than silently ignored (a resumed 16,384-env run once ran on a laptop CPU that
    asked for --num_envs 16). --device, --max_iterations (a total) and --save_interval may change."""
    clash = []
    if args.num_envs is not None and args.num_envs != env_cfg.num_envs:
        clash.append(f"--num_envs {args.num_envs} (the run has {env_cfg.num_envs})")
    if args.terrain is not None and ("plane" if args.terrain == "flat" else "rough") != env_cfg.terrain:
        clash.append(f"--terrain {args.terrain} (the run's terrain is {env_cfg.terrain!r})")
    if args.stage is not None and args.stage != tc.stage:
        clash.append(f"--stage {args.stage} (the run is a {tc.stage} run)")
    if args.seed != 0 and args.seed != tc.seed:
        clash.append(f"--seed {args.seed} (the run has {tc.seed})")
    for flag, value, run_value in (("--kp", args.kp, env_cfg.kp), ("--kd", args.kd, env_cfg.kd),
                                   ("--num_steps_per_env", args.num_steps_per_env, tc.num_steps_per_env)):
        if value is not None and value != run_value:
            clash.append(f"{flag} {value} (the run has {run_value})")
    if args.teacher is not None:  # (--init_from with --resume is refused in parse_args; --set: resume_overrides)
        clash.append(f"--teacher {args.teacher}")
    if getattr(args, "student", None) is not None:
        clash.append(f"--student {args.student}")
    if clash:
        raise SystemExit(f"train --resume {resume_path}: the run keeps its own config; these flags would change it: "
                         + "; ".join(clash) + ". Drop them, or start a new run (--init_from for a teacher's weights).")


resolve_resume = checkpoints.resolve_resume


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
    process on one thread (vec_workers.learner_threads). More threads made a 2-worker rollout 3-6x and the
    update 5-7x slower on a 2-core machine that others were using too (docs/performance.md)."""
    import torch

    from warp_biped.vec_workers import usable_cores

    n = usable_cores()
    torch.set_num_threads(max(1, min(4, n // 2 if n > 2 else 1)))


def set_matmul_precision(tc: TrainCfg, device: str) -> str:
    """Applies tc.cuda_matmul_precision on CUDA devices (FP32 everywhere else); returns the precision in force."""
    import torch

    torch.set_float32_matmul_precision(tc.cuda_matmul_precision if str(device).startswith("cuda") else "highest")
    return torch.get_float32_matmul_precision()


def build(args: argparse.Namespace):
    """Env, runner and run folder from the CLI arguments (also used by tests)."""
    import torch
    import warp as wp
    from rsl_rl.runners import DistillationRunner, OnPolicyRunner

    from warp_biped import distributed, rollout_checks, vec_workers

    info = distributed.launch_info(getattr(args, "distributed", False))
    device = distributed.rank_device(args.device, info)  # cuda:LOCAL_RANK with K > 1 processes
    set_threads()
    if info.enabled and device == "cpu":  # the processes share the cores
        torch.set_num_threads(max(1, torch.get_num_threads() // info.world_size))
    wp.config.log_level = wp.LOG_WARNING  # Warp 1.19: quiet was replaced by log_level
    log_root = Path(args.log_root)
    resume_path, changes = None, []
    if args.resume:
        resume_path = checkpoints.resolve_resume(log_root, args.experiment, args.load_run, args.checkpoint,
                                                 log=print if info.is_main else None)
        ck = checkpoints.read_resume_checkpoint(resume_path)  # read once: config here, state after the env is built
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
    else:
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
            init_ck = read_stage_checkpoint(args.init_from, "--init_from")  # before the env is built: fail fast
            init_policy_only = "critic_state_dict" not in init_ck  # e.g. the shipped teacher: actor only
            # weights without optimizer states (tools/slim_checkpoint.py --weights): every network, fresh optimizers
            init_weights_only = not init_policy_only and "optimizer_state_dict" not in init_ck
        if args.stage in ("student", "finetune"):
            ft = args.stage == "finetune"  # finetune continues the teacher's critic and discriminator
            tck = read_stage_checkpoint(args.teacher, "--teacher", needs=FINETUNE_TEACHER_NEEDS if ft else ())
            teacher_env, tc = checkpoints.saved_configs(tck, args.teacher, "--teacher")
            tc.stage = args.stage
            env_cfg.terrain = teacher_env.terrain
            env_cfg.height_walls = teacher_env.height_walls  # the teacher labels from the height scan it learned on
            if ft:  # before the env is built: fail fast
                sck = read_stage_checkpoint(args.student, "--student", "student", needs=("student_state_dict",))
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
        if getattr(args, "init_from", None) and init_policy_only and tc.critic_warmup == 0:
            tc.critic_warmup = POLICY_ONLY_CRITIC_WARMUP  # recorded in train.yaml, so a resume keeps the warm-up
        log_dir = _new_run_dir(log_root, tc)
    tc.validate()
    env_cfg.validate()
    # K processes: env_cfg is the run's (total num_envs, base seed); each rank simulates its share with seed + rank
    rank_cfg = distributed.rank_env_cfg(env_cfg, info, device)
    distributed.init_process_group(info, device)
    if resume_path is None or log_dir != resume_path.parent:
        log_dir = Path(distributed.broadcast_object(str(log_dir), info))  # rank 0's time stamp names the run
    torch.manual_seed(tc.seed + info.rank)
    set_matmul_precision(tc, device)
    env = vec_workers.make_env(rank_cfg, getattr(args, "num_workers", None), distributed=info.enabled,
                               saved_state=ck.get("env_state") if resume_path is not None else None)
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
        vec_workers.learner_threads(runner)  # one torch thread while the workers step, set_threads' for updates
    runner.meta = {"stage": tc.stage, "env_cfg": env_cfg.to_dict(), "train_cfg": _plain(tc)}
    if resume_path is not None and log_dir != resume_path.parent:
        runner.meta["resumed_from"] = str(resume_path)
    if changes:
        runner.meta["resume_overrides"] = changes  # env_cfg / train_cfg above already hold the new values
    if info.enabled:
        runner.meta["distributed"] = distributed.meta(info, env_cfg, device)
    if resume_path is not None:
        runner.load(str(resume_path), map_location=env.device)
        runner.current_learning_iteration = ck["iter"] + 1  # model_<it>.pt holds the state after iteration it
        if "env_state" not in ck:  # slimmed (tools/slim_checkpoint.py), or an older one whose resume state was pruned
            why = (f"its {ck['resume_state']} was removed (TrainCfg.keep_resume_states keeps the newest only)"
                   if "resume_state" in ck else "no env state in the checkpoint")
            print(f"[warp_biped] {resume_path}: {why}; episodes start afresh, the replay buffer empty", flush=True)
        elif info.enabled:
            distributed.restore_rank_state(runner, ck, info)  # this rank's env, RNG and replay buffer
        else:
            env.load_state_dict(ck["env_state"])
            checkpoints.set_rng_state(ck["torch_rng"])
            if "amp_replay_buffer" in ck and getattr(runner.alg, "replay_buffer", None) is not None:
                runner.alg.replay_buffer.load_state_dict(ck["amp_replay_buffer"])  # (restore_rank_state does its own)
        if "env_state" in ck and "logger_state" in ck and info.is_main:  # rank 0 logs for all
            checkpoints.load_logger_state(runner.logger, ck["logger_state"])
    elif getattr(args, "init_from", None):
        try:  # a policy-only checkpoint: the actor (normalizer and action noise included); the rest starts fresh
            load_cfg = ({"actor": True} if init_policy_only
                        else {"actor": True, "critic": True, "discriminator": True} if init_weights_only else None)
            runner.alg.load(init_ck, load_cfg, strict=True)
        except (RuntimeError, KeyError) as e:
            raise ValueError(f"--init_from {args.init_from!r} does not fit this teacher: {e}") from e
        if init_policy_only:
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
        load_finetune(runner.alg, tck, sck, args.teacher, args.student, env.device)
        runner.current_learning_iteration = 0
        runner.meta["finetune_from"] = {"teacher": str(args.teacher), "student": str(args.student)}
    if info.is_main:
        # atomic: a resume rewrites them in a folder a kill must not leave half-written
        checkpoints.atomic_write_text(log_dir / "env.yaml", yaml.safe_dump(env_cfg.to_dict(), sort_keys=False))
        checkpoints.atomic_write_text(log_dir / "train.yaml", yaml.safe_dump(_plain(tc), sort_keys=False))
        checkpoints.atomic_write_text(log_dir / "runner.yaml", yaml.safe_dump(_plain(cfg), sort_keys=False))
        if info.enabled:
            checkpoints.atomic_write_text(log_dir / "distributed.yaml",
                                          yaml.safe_dump(runner.meta["distributed"], sort_keys=False))
    return env, runner, tc, log_dir


def train(args: argparse.Namespace):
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
    try:
        runner.learn(remaining, init_at_random_ep_len=tc.init_at_random_ep_len and start == 0)
    except KeyboardInterrupt:  # Ctrl-C, or SIGINT from a time limit: say where to pick up, then stop
        if runner.gpu_global_rank == 0:
            try:
                newest = checkpoints.newest_checkpoint(log_dir).name
                cmd = checkpoints.resume_command(log_dir, args.device, k)
                where = f"newest checkpoint {newest}; continue with: {cmd}"
            except (FileNotFoundError, ValueError):
                where = "no checkpoint written yet"
            print(f"\n[warp_biped] interrupted at iteration {runner.current_learning_iteration}: {where}", flush=True)
        raise
    if runner.gpu_global_rank == 0:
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
