"""Adversarial motion priors (AMP) on top of rsl-rl's PPO.

Pieces:
- :class:`Discriminator`: least-squares discriminator on AMP transitions (s_t, s_t+1) with its own normalizer.
- the reference and policy transitions it trains on: :mod:`warp_biped.amp_data` (MotionLibrary, ReferenceNoise,
  ReplayBuffer).
- :class:`AMPPPO`: PPO whose stored rewards include the style reward and whose ``update`` also trains the
  discriminator. Select it with ``"class_name": "warp_biped.amp:AMPPPO"`` in the runner's algorithm config.

Reference: Peng et al., "AMP: Adversarial Motion Priors for Stylized Physics-Based Character Control" (2021);
the paper's eq. 3 (least squares, gradient penalty on reference samples) and eq. 4 (style reward).
"""

from __future__ import annotations

import contextlib
import copy
import io
import warnings
from collections.abc import Sequence

import torch
import torch.nn as nn
from rsl_rl.algorithms import PPO
from rsl_rl.env import VecEnv
from rsl_rl.modules import MLP, EmpiricalNormalization
from rsl_rl.utils import reduce_gradients_in_buckets, resolve_obs_groups
from tensordict import TensorDict

from warp_biped.adaptation import LatentAdaptation
from warp_biped.amp_data import MotionLibrary, ReferenceNoise, ReplayBuffer
from warp_biped.learning.logs import AMP_PREFIX, read_logs, route_metrics, step_log

#: the discriminator's accuracies as `update_discriminator` names them -> their training-log tags
_ACCURACY_TAGS = {"amp_acc_ref": f"{AMP_PREFIX}accuracy_reference", "amp_acc_policy": f"{AMP_PREFIX}accuracy_policy"}


class Discriminator(nn.Module):
    """Least-squares AMP discriminator D(s_t, s_t+1).

    One normalizer over the AMP state is applied to both s_t and s_t+1 (they share units), then an MLP on the
    concatenation outputs an unbounded score d. Reference pairs are pushed to +1, policy pairs to -1.
    """

    def __init__(
        self,
        obs_dim: int,
        hidden_dims: Sequence[int] = (1024, 512),
        activation: str = "relu",
        style_reward_weight: float = 1.0,
        grad_penalty_coef: float = 10.0,
    ) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.style_reward_weight = style_reward_weight
        self.grad_penalty_coef = grad_penalty_coef
        self.normalizer = EmpiricalNormalization(obs_dim)
        self.mlp = MLP(2 * obs_dim, 1, list(hidden_dims), activation)

    def normalize(self, s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """Normalized discriminator input [s_t, s_t+1]."""
        return torch.cat([self.normalizer(s), self.normalizer(s_next)], dim=-1)

    def score(self, x: torch.Tensor) -> torch.Tensor:
        """Score d of already normalized inputs, shape (B,)."""
        return self.mlp(x).squeeze(-1)

    def forward(self, s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return self.score(self.normalize(s, s_next))

    @torch.no_grad()
    def style_reward(self, s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """Weighted style reward w_s * max(0, 1 - 0.25 (d - 1)^2), shape (B,)."""
        d = self.forward(s, s_next)
        return self.style_reward_weight * torch.clamp(1.0 - 0.25 * (d - 1.0) ** 2, min=0.0)

    def gradient_penalty(self, x_ref: torch.Tensor) -> torch.Tensor:
        """(alpha / 2) E ||grad_x D(x)||^2 on normalized reference inputs (eq. 3)."""
        x_ref = x_ref.detach().requires_grad_(True)
        d = self.score(x_ref)
        # create_graph so the penalty itself is differentiable w.r.t. the weights
        (grad,) = torch.autograd.grad(d.sum(), x_ref, create_graph=True)
        return 0.5 * self.grad_penalty_coef * grad.pow(2).sum(dim=-1).mean()

    def compute_loss(
        self, ref_s: torch.Tensor, ref_next: torch.Tensor, pol_s: torch.Tensor, pol_next: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Least-squares loss with targets +1 (reference) / -1 (policy) plus the gradient penalty."""
        x_ref = self.normalize(ref_s, ref_next)
        x_pol = self.normalize(pol_s, pol_next)
        d_ref = self.score(x_ref)
        d_pol = self.score(x_pol)
        lsq = (d_ref - 1.0).pow(2).mean() + (d_pol + 1.0).pow(2).mean()
        gp = self.gradient_penalty(x_ref)
        info = {
            "lsq": lsq.detach(),
            "grad_penalty": gp.detach(),
            "acc_ref": (d_ref > 0).float().mean().detach(),
            "acc_policy": (d_pol < 0).float().mean().detach(),
        }
        return lsq + gp, info

    def update_normalization(self, *states: torch.Tensor) -> None:
        # Multi-process runs: rsl-rl's EmpiricalNormalization.update all-reduces the batch count, mean and variance
        # whenever torch.distributed is initialised, so this is collective (every rank calls it once per
        # discriminator mini-batch, with equal batch sizes) and all ranks keep the statistics of the union
        self.normalizer.update(torch.cat([s.reshape(-1, self.obs_dim) for s in states], dim=0))


def _stored_obs_groups(obs_groups: dict[str, list[str]]) -> list[str]:
    """Union of the groups that some model reads, in first-seen order."""
    return list(dict.fromkeys(g for groups in obs_groups.values() for g in groups))


class AMPPPO(PPO):
    """PPO with an AMP style reward.

    At ``act`` the AMP state s_t is kept from ``obs[amp_cfg["obs_group"]]``; at ``process_env_step`` s_t+1 is taken
    from ``extras[amp_cfg["next_obs_key"]]`` (the pre-reset state, so terminal transitions are right and no pair
    spans a reset), the style reward is added to the rewards before PPO stores them, and the pair goes into the
    replay buffer. ``update`` runs PPO's update and then the discriminator's.

    ``amp_cfg`` keys (all optional except a source of reference motion):
        motion_files (list[str]) or motion_library (MotionLibrary): reference clips.
        obs_group ("amp"), next_obs_key ("amp_obs_next"), dt (0.02): AMP state source and policy step.
        style_reward_weight (1.0), grad_penalty_coef (10.0), hidden_dims ([1024, 512]), activation ("relu").
        learning_rate (1e-4), weight_decay (0.0), num_mini_batches (4), mini_batch_size (1024),
        replay_buffer_size (100000), max_grad_norm (None).
        reference_noise_std (0.0): Gaussian noise on the reference pairs the discriminator trains on, in its
        normalised units (:class:`ReferenceNoise`); 0 is off.

    Logs: ``update`` returns the losses (PPO's, the discriminator's ``amp_loss``, ``amp_lsq``, ``amp_grad_penalty``);
    the accuracies, the style reward per step and its share of the total reward go to the training log as
    ``AMP/...`` tags (``warp_biped.learning.logs.route_metrics``) and are kept in ``amp_logs``.

    ``adaptation_cfg`` (None): keyword arguments of :class:`warp_biped.adaptation.LatentAdaptation` (regularized
    online adaptation of the teacher latent); the rollout storage then keeps the history group too, and the module
    trains after each PPO update on the same rollout.

    ``critic_warmup_updates`` (0): for that many first updates the actor is frozen (no gradient; the KL is then 0,
    which leaves the adaptive learning rate alone) while the critic and discriminator learn. The finetune stage uses
    it: the teacher's critic first learns the student's values, so the first policy steps follow right advantages.

    Checkpoints (``save``/``load``, called by OnPolicyRunner) add ``discriminator_state_dict`` (MLP and normalizer)
    and ``discriminator_optimizer_state_dict``. With an explicit ``load_cfg``, set ``"discriminator": True`` to load
    them (and ``"optimizer": True`` for its optimizer); with ``load_cfg=None`` everything is loaded.
    """

    #: latent adaptation: PPO's mini-batches get l_hat computed once per stored sample (False: each mini-batch
    #: estimates it from its histories, the slower path the cached one is tested against)
    roa_cached_targets = True

    def __init__(
        self,
        actor,
        critic,
        storage,
        amp_cfg: dict | None = None,
        critic_warmup_updates: int = 0,
        adaptation_cfg: dict | None = None,
        **kwargs,
    ) -> None:
        super().__init__(actor, critic, storage, **kwargs)
        self.adaptation: LatentAdaptation | None = None
        self._roa_targets: torch.Tensor | None = None  # l_hat per stored sample, refilled before each PPO update
        if not isinstance(critic_warmup_updates, int) or critic_warmup_updates < 0:
            raise ValueError(f"critic_warmup_updates must be an integer >= 0, got {critic_warmup_updates!r}")
        if adaptation_cfg:
            # the ramp begins once the actor trains: a warm-up's frozen updates train the module only
            self.adaptation = LatentAdaptation(self._raw_actor, device=self.device,
                                               **{"ramp_start": critic_warmup_updates, **adaptation_cfg})
        self.critic_warmup_updates = critic_warmup_updates
        self.updates_done = 0  # saved in checkpoints, so a resumed warm-up does not start over
        cfg = dict(amp_cfg or {})
        self.amp_obs_group = cfg.pop("obs_group", "amp")
        self.amp_next_key = cfg.pop("next_obs_key", "amp_obs_next")
        obs_dim = cfg.pop("obs_dim", 31)
        dt = cfg.pop("dt", 0.02)

        # Reference motion
        library = cfg.pop("motion_library", None)
        motion_files = cfg.pop("motion_files", None)
        if library is None and motion_files:
            library = MotionLibrary.from_files(motion_files, dt=dt, device=self.device)
        if library is None:
            raise ValueError("AMPPPO needs amp_cfg['motion_files'] or amp_cfg['motion_library'].")
        if library.obs_dim != obs_dim:
            raise ValueError(f"Clips have AMP dim {library.obs_dim}, the env's '{self.amp_obs_group}' has {obs_dim}.")
        if abs(library.dt - dt) > 1e-9:
            raise ValueError(f"Motion library dt {library.dt} differs from the policy dt {dt}.")
        self.motion_library = library.to(self.device)

        # Discriminator and its optimizer
        self.discriminator = Discriminator(
            obs_dim,
            hidden_dims=cfg.pop("hidden_dims", (1024, 512)),
            activation=cfg.pop("activation", "relu"),
            style_reward_weight=cfg.pop("style_reward_weight", 1.0),
            grad_penalty_coef=cfg.pop("grad_penalty_coef", 10.0),
        ).to(self.device)
        self.disc_optimizer = torch.optim.Adam(
            self.discriminator.parameters(),
            lr=cfg.pop("learning_rate", 1e-4),
            weight_decay=cfg.pop("weight_decay", 0.0),
        )
        self.disc_num_mini_batches = cfg.pop("num_mini_batches", 4)
        self.disc_mini_batch_size = cfg.pop("mini_batch_size", 1024)
        self.disc_max_grad_norm = cfg.pop("max_grad_norm", None)
        self.replay_buffer = ReplayBuffer(obs_dim, cfg.pop("replay_buffer_size", 100000), self.device)
        noise = ReferenceNoise(cfg.pop("reference_noise_std", 0.0), self.discriminator.normalizer)
        if noise.std > 0.0:  # on a copy: the caller's library samples clean pairs as before
            self.motion_library = copy.copy(self.motion_library)
            self.motion_library.noise = noise
        if cfg:
            raise ValueError(f"Unknown amp_cfg keys: {sorted(cfg)}")

        self._amp_obs: torch.Tensor | None = None
        self._stored_groups: list[str] | None = None
        # Style reward of the last step, and the style and task reward sums over the rollout (for logging and tests)
        self.style_rewards: torch.Tensor | None = None
        self._style_sum = 0.0
        self._task_sum = 0.0
        self._style_count = 0
        self._step_log: dict | None = None  # the rollout's last step_log: where the AMP metrics go (logs.py)
        #: the last update's AMP metrics (AMP/... tags: accuracies, style reward and share), as logged
        self.amp_logs: dict[str, float] = {}

    def act(self, obs: TensorDict) -> torch.Tensor:
        # Clone: env groups may be views of simulator buffers overwritten in place by env.step()
        self._amp_obs = obs[self.amp_obs_group].clone()
        if self._stored_groups is not None:
            obs = obs.select(*self._stored_groups)
        return super().act(obs.clone())

    def process_env_step(
        self, obs: TensorDict, rewards: torch.Tensor, dones: torch.Tensor, extras: dict[str, torch.Tensor]
    ) -> None:
        amp_next = extras[self.amp_next_key].to(self.device)
        style = self.discriminator.style_reward(self._amp_obs, amp_next)
        self.style_rewards = style
        # Summed as a tensor: no host sync per step
        self._style_sum = self._style_sum + style.sum()
        self._task_sum = self._task_sum + rewards.sum()
        self._style_count += style.numel()
        self._step_log = step_log(extras)
        self.replay_buffer.insert(self._amp_obs, amp_next)
        super().process_env_step(obs, rewards + style, dones, extras)

    def update(self) -> dict[str, float]:
        frozen = self.updates_done < self.critic_warmup_updates
        if frozen:
            grads = [p.requires_grad for p in self.actor.parameters()]
            for p in self.actor.parameters():
                p.requires_grad_(False)
        stored = self.storage.observations
        if self.adaptation is not None and self.roa_cached_targets and self.adaptation.current_coef() > 0.0:
            # PPO's mini-batches carry l_hat (24 numbers a sample), not the history (2,160): see adaptation.py
            ad = self.adaptation
            self._roa_targets = ad.targets(stored[ad.history_group], self._roa_targets)
            self.storage.observations = stored.exclude(ad.history_group)
            self.storage.observations[ad.TARGET_KEY] = self._roa_targets
        try:
            loss_dict = self._ppo_update()
        finally:
            self.storage.observations = stored
            if frozen:
                for p, g in zip(self.actor.parameters(), grads):
                    p.requires_grad_(g)
        self.updates_done += 1
        if self.critic_warmup_updates:
            loss_dict["actor_frozen"] = float(frozen)
        loss_dict.update(self.update_discriminator())
        if self.adaptation is not None:  # PPO's clear() only rewound the storage: the rollout is still there
            reduce = None
            if self.is_multi_gpu:
                def reduce(params):
                    reduce_gradients_in_buckets(params, self.gpu_world_size, self.grad_reduce_bucket_mb)
            loss_dict.update(self.adaptation.update(self.storage.observations.flatten(0, 1), reduce))
        loss_dict.update(self._rollout_metrics())
        for old, new in _ACCURACY_TAGS.items():
            if old in loss_dict:
                loss_dict[new] = loss_dict.pop(old)
        # one host read for losses and metrics alike; the metrics then leave the loss dict (logs.route_metrics)
        losses, self.amp_logs = route_metrics(self._read_logs(loss_dict), self._step_log)
        return losses

    def _rollout_metrics(self) -> dict[str, torch.Tensor]:
        """The rollout's style reward per env step (as added to the rewards, w_s included; and over its maximum w_s),
        the task reward per step, and the style share sum(style) / (sum(task) + sum(style)); resets the sums."""
        style = torch.as_tensor(self._style_sum, dtype=torch.float32, device=self.device)
        task = torch.as_tensor(self._task_sum, dtype=torch.float32, device=self.device)
        n = max(self._style_count, 1)
        total = style + task
        out = {
            f"{AMP_PREFIX}style_reward": style / n,
            f"{AMP_PREFIX}task_reward": task / n,
            # NaN when the rollout's rewards sum to 0 (e.g. no step yet); a negative task sum can put it outside [0, 1]
            f"{AMP_PREFIX}style_share": torch.where(total != 0, style / total, torch.full_like(total, float("nan"))),
        }
        w = self.discriminator.style_reward_weight
        if w > 0:
            out[f"{AMP_PREFIX}style_reward_of_max"] = style / n / w
        self._style_sum, self._task_sum, self._style_count = 0.0, 0.0, 0
        return out

    def _ppo_update(self) -> dict:
        """PPO's epochs, normalizer updates and storage rewind (rsl-rl's; `warp_biped.learning.ppo_amp` has its own)."""
        return PPO.update(self)

    def _read_logs(self, logs: dict) -> dict[str, float]:
        return read_logs(logs)

    def update_discriminator(self) -> dict[str, float]:
        """A few discriminator steps on replay-buffer policy pairs against fresh reference pairs."""
        sums: dict[str, torch.Tensor] = {}
        n = min(self.disc_mini_batch_size, len(self.replay_buffer))
        if n == 0:
            return {}
        for _ in range(self.disc_num_mini_batches):
            pol_s, pol_next = self.replay_buffer.sample(n)
            ref_s, ref_next = self.motion_library.sample(n)
            loss, info = self.discriminator.compute_loss(ref_s, ref_next, pol_s, pol_next)
            self.disc_optimizer.zero_grad()
            loss.backward()
            if self.is_multi_gpu:
                reduce_gradients_in_buckets(
                    self.discriminator.parameters(), self.gpu_world_size, self.grad_reduce_bucket_mb
                )
            if self.disc_max_grad_norm:
                nn.utils.clip_grad_norm_(self.discriminator.parameters(), self.disc_max_grad_norm)
            self.disc_optimizer.step()
            # Normalizer after the step, so the loss above saw the statistics the rewards were computed with
            self.discriminator.update_normalization(pol_s, pol_next, ref_s, ref_next)
            info["loss"] = loss.detach()
            for k, v in info.items():  # summed on the device: one host read below, not one per mini-batch and key
                sums[k] = sums.get(k, 0.0) + v.detach()
        m = max(self.disc_num_mini_batches, 1)
        means = (torch.stack(list(sums.values())) / m).tolist()
        return {f"amp_{k}": v for k, v in zip(sums, means)}

    def train_mode(self) -> None:
        super().train_mode()
        self.discriminator.train()

    def eval_mode(self) -> None:
        super().eval_mode()
        self.discriminator.eval()

    def save(self) -> dict:
        saved = super().save()
        # The normalizer is a submodule, so its statistics are in the discriminator's state dict
        saved["discriminator_state_dict"] = self.discriminator.state_dict()
        saved["discriminator_optimizer_state_dict"] = self.disc_optimizer.state_dict()
        # the replay buffer too, so a resumed run trains the discriminator on the same samples
        saved["amp_replay_buffer"] = self.replay_buffer.state_dict()
        saved["ppo_updates_done"] = self.updates_done
        if self.adaptation is not None:
            saved["adaptation_state_dict"] = self.adaptation.state_dict()
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        load_iteration = super().load(loaded_dict, load_cfg, strict)
        if load_cfg is None or load_cfg.get("iteration"):
            self.updates_done = int(loaded_dict.get("ppo_updates_done", self.updates_done))
        if load_cfg is None or load_cfg.get("discriminator"):
            if "discriminator_state_dict" in loaded_dict:
                self.discriminator.load_state_dict(loaded_dict["discriminator_state_dict"], strict=strict)
                if load_cfg is None or load_cfg.get("optimizer"):
                    self.disc_optimizer.load_state_dict(loaded_dict["discriminator_optimizer_state_dict"])
                if "amp_replay_buffer" in loaded_dict:
                    self.replay_buffer.load_state_dict(loaded_dict["amp_replay_buffer"])
            else:
                warnings.warn("Checkpoint has no discriminator; it starts from scratch.", stacklevel=2)
        if self.adaptation is not None and (load_cfg is None or load_cfg.get("actor")):
            if "adaptation_state_dict" in loaded_dict:
                optim = load_cfg is None or bool(load_cfg.get("optimizer"))
                self.adaptation.load_state_dict(loaded_dict["adaptation_state_dict"], optimizers=optim)
            else:  # e.g. latent adaptation switched on when resuming a teacher trained without it
                print("[warp_biped] checkpoint has no latent-adaptation module: it starts from scratch "
                      "(the regularization ramps up from 0)", flush=True)
        return load_iteration

    def broadcast_parameters(self) -> None:
        super().broadcast_parameters()
        for tensor in self.discriminator.state_dict().values():
            torch.distributed.broadcast(tensor, src=0)
        if self.adaptation is not None:
            for tensor in self.adaptation.module.state_dict().values():
                torch.distributed.broadcast(tensor, src=0)

    @staticmethod
    def construct_algorithm(obs: TensorDict, env: VecEnv, cfg: dict, device: str) -> AMPPPO:
        """PPO's construction, with the AMP state dim filled in and a rollout storage of only the used groups.

        A ``motion_library`` object in ``amp_cfg`` is deep-copied by rsl-rl's ``resolve_class`` (cheap: a few clips).
        """
        alg_cfg = dict(cfg["algorithm"])
        amp_cfg = dict(alg_cfg.get("amp_cfg") or {})
        amp_cfg["obs_dim"] = obs[amp_cfg.get("obs_group", "amp")].shape[-1]
        amp_cfg.setdefault("dt", float(getattr(env, "step_dt", 0.02)))
        alg_cfg["amp_cfg"] = amp_cfg
        if alg_cfg.get("adaptation_cfg"):
            ad = dict(alg_cfg["adaptation_cfg"])
            group = ad.get("history_group", "history")
            if group not in obs.keys():
                raise ValueError(f"latent adaptation: the env has no observation group {group!r}")
            ad["history_shape"] = tuple(obs[group].shape[1:])
            alg_cfg["adaptation_cfg"] = ad
        default_sets = ["actor", "critic"] + (["rnd_state"] if alg_cfg.get("rnd_cfg") else [])
        with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl's construction below resolves and prints them
            cfg["obs_groups"] = resolve_obs_groups(obs, cfg["obs_groups"], default_sets)
        groups = _stored_obs_groups(cfg["obs_groups"])
        if alg_cfg.get("adaptation_cfg"):  # the adaptation module learns from the stored histories
            groups = list(dict.fromkeys([*groups, alg_cfg["adaptation_cfg"].get("history_group", "history")]))
        # The storage holds every group it is built with; PPO needs neither the AMP state nor (without latent
        # adaptation) the 45x48 history
        alg: AMPPPO = PPO.construct_algorithm(obs.select(*groups), env, dict(cfg, algorithm=alg_cfg), device)
        alg._stored_groups = groups
        return alg
