"""The training configuration: PPO, AMP, latent adaptation and the run itself (TrainCfg, saved as train.yaml in each
run folder), with its checks and the per-device defaults of the train CLI. Plain dataclasses: no torch import."""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from warp_biped.checks import check_all_finite, check_number, check_positive_ints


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
    #: Gaussian noise on the reference pairs the discriminator trains on, in its normalised units (x the
    #: normalizer's per-feature std; one draw for s_t and s_t+1; warp_biped.amp_data.ReferenceNoise); 0 is off,
    #: at most 1
    reference_noise_std: float = 0.0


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
    #: AMPPPO's discriminator steps. Off by default: eager on an H200 it took 0.88-0.91x rsl-rl's speed (the A/B of
    #: `tools/bench_kernels.py --bench update`, docs/performance.md); its gain needs `update_capture`
    fused_update: bool = False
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
        check_number(a.reference_noise_std, "TrainCfg.amp.reference_noise_std", 0, 1)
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


#: what --stage finetune takes from its teacher's checkpoint (a policy-only one lacks them)
FINETUNE_TEACHER_NEEDS = ("critic_state_dict", "discriminator_state_dict", "discriminator_optimizer_state_dict")

#: critic warm-up iterations of a teacher started --init_from a policy-only checkpoint (TrainCfg.critic_warmup 0):
#: a fresh critic's values are noise at first, and advantages from them would pull a working actor off its gait
POLICY_ONLY_CRITIC_WARMUP = 50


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
    else:
        d = {"num_envs": 4096, "max_iterations": 5000, "terrain": "rough", "amp_mini_batch": 4096, "amp_batches": 4}
    return {**d, **PRESETS.get(preset, {})}
