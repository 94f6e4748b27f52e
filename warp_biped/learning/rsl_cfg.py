"""The rsl-rl runner configuration (a plain dict) for each stage, and the actor/student model configs that
policies.py also builds its networks from."""

from __future__ import annotations

import dataclasses

from warp_biped.config import EnvCfg
from warp_biped.learning.config import TrainCfg
from warp_biped.paths import MOTIONS_DIR, default_motion_files

TEACHER_GROUPS = ["policy", "privileged", "height_scan"]
STUDENT_GROUPS = ["policy", "history"]


def teacher_actor_cfg(tc: TrainCfg) -> dict:
    return {
        "class_name": "warp_biped.models:TeacherModel",
        "hidden_dims": list(tc.actor_hidden_dims),
        "obs_normalization": True,
        "distribution_cfg": {"class_name": "warp_biped.models:SyncFreeGaussian", "init_std": tc.init_noise_std},
    }


def student_model_cfg(tc: TrainCfg) -> dict:
    return {
        "class_name": "warp_biped.models:StudentModel",
        "obs_normalization": True,
        "distribution_cfg": {"class_name": "warp_biped.models:SyncFreeGaussian", "init_std": 0.1},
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
                    f"no motion clips in {MOTIONS_DIR}: run `python -m warp_biped.refgen`, or pass --no_amp"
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
