"""PPO (+ AMP) whose update never waits for the device until its one log read at the end.

rsl-rl's `PPO.update` reads three losses to the host every mini-batch, and its adaptive learning rate compares the
KL on the host (another read) before setting a Python float; the project's AMP step then runs three discriminator
passes per mini-batch (policy batch, reference batch, and the reference batch again for the gradient penalty).
On a GPU those reads drain the queue each time, so the update is bound by launches and waits, not arithmetic.

Here (`FusedPPO`, and `FusedAMPPPO` for the AMP teacher; `TrainCfg.fused_update` selects them):
  * the mini-batch step is rsl-rl's loss, written out so that the KL, the learning-rate schedule (a tensor the
    fused Adam reads, `warp_biped.learning.optim`), the clip fraction and the loss sums stay on the device;
  * the discriminator scores the reference and policy batches in one pass, and the gradient penalty comes from
    that same pass (rows are independent, so the gradient of the reference scores w.r.t. the inputs is the
    penalty's);
  * the normalizers update in place without a host copy (`warp_biped.learning.normalization`);
  * each step can run as a CUDA graph or through torch.compile (`TrainCfg.update_capture`,
    `warp_biped.learning.capture`);
  * everything logged is read in one copy at the end of `update()`, the learning rate with it.

The random draws are rsl-rl's, in its order: the mini-batch permutation from `torch.randperm` first, an action
sample per mini-batch (rsl-rl's update samples the policy to refresh its distribution; the same numbers are drawn
and discarded here, without `torch.normal`'s host-side check of the std, so the random stream after PPO's epochs,
and with it the discriminator's batches, is the same), then the replay-buffer and reference draws of each
discriminator step. From the same state the parameters come out as rsl-rl's update plus
`AMPPPO.update_discriminator` gives them, to float rounding (tests/test_ppo_amp.py). A compiled step draws its
random numbers its own way, and a replayed CUDA graph's draws need not follow the eager stream, so with capture the
random numbers after an update (the discriminator's batches, the next rollout's actions) may differ from rsl-rl's
run.

Not covered: recurrent models, actors with their own forward or a non-Gaussian distribution, RND and symmetry
augmentation (NotImplementedError); optimizers other than Adam and AdamW (ValueError).
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel
from rsl_rl.modules import GaussianDistribution
from rsl_rl.utils import reduce_gradients_in_buckets
from tensordict import TensorDict

from warp_biped.amp import AMPPPO
from warp_biped.learning.capture import CapturedStep, StaticInputs, check_capture
from warp_biped.learning.logs import read_logs
from warp_biped.learning.normalization import adopt
from warp_biped.learning.optim import make_device_side, plain_state_dict

#: PPO's logs: rsl-rl's three losses, then the mean KL to the rollout's policy and the share of clipped ratios
PPO_LOGS = ("value", "surrogate", "entropy", "kl", "clip_fraction")
#: the discriminator's logs (AMPPPO's names, without the "amp_" prefix)
DISC_LOGS = ("lsq", "grad_penalty", "acc_ref", "acc_policy", "loss")
_LR = "_learning_rate"  # the device learning rate in the logs: read with them, then taken out


class FusedUpdate:
    """PPO's update on the device, for a subclass of rsl-rl's PPO (see the module docstring)."""

    def _setup_fused_update(self, update_capture: str) -> None:
        if self.rnd is not None:
            raise NotImplementedError("the fused update has no RND: set TrainCfg.fused_update false to use it")
        if self.symmetry is not None:
            raise NotImplementedError("the fused update has no symmetry augmentation: set TrainCfg.fused_update false")
        if self.actor.is_recurrent or self.critic.is_recurrent:
            raise NotImplementedError("the fused update runs feedforward models only: set TrainCfg.fused_update false")
        # _refresh_policy_distribution runs MLPModel's forward in parts and draws a Gaussian's discarded sample
        if type(self._raw_actor).forward is not MLPModel.forward:
            raise NotImplementedError(f"the fused update runs actors with rsl-rl's MLPModel forward, got "
                                      f"{type(self._raw_actor).__name__}: set TrainCfg.fused_update false")
        if not isinstance(self._raw_actor.distribution, GaussianDistribution):
            raise NotImplementedError(f"the fused update samples Gaussian policies only, got "
                                      f"{type(self._raw_actor.distribution).__name__}: set TrainCfg.fused_update false")
        self.update_capture = check_capture(update_capture, self.device, "update_capture")
        if self.is_multi_gpu and update_capture != "none":
            raise ValueError(f"update_capture={update_capture!r} runs in one process only (its gradient all-reduce "
                             "is not captured); use 'none' with several processes")
        self._capturable = update_capture == "cuda_graph"
        self._lr = torch.full((), float(self.learning_rate), dtype=torch.float32, device=self.device)
        make_device_side(self.optimizer, self._lr, self._capturable, "algorithm.optimizer")
        adopt(self._raw_actor)
        adopt(self._raw_critic)
        self._inputs = StaticInputs()
        self._rollout: dict[str, torch.Tensor] = {}
        self._obs_keys: list[str] = []
        self._mb_idx: torch.Tensor | None = None
        self._ppo_sums = torch.zeros(len(PPO_LOGS), device=self.device)
        self._ppo_step_run = CapturedStep(self._ppo_step, update_capture, key=self._ppo_step_key)

    # ------------------------------------------------------------------ PPO
    def _ppo_update(self) -> dict[str, torch.Tensor]:
        """rsl-rl's `PPO.update` without its host reads: epochs x mini-batches, then the normalizers and the storage
        rewind. Returns the mean logs as device tensors (with the learning rate under _LR)."""
        st = self.storage
        make_device_side(self.optimizer, self._lr, self._capturable, "algorithm.optimizer")
        size = st.num_envs * st.num_transitions_per_env // self.num_mini_batches
        # rsl-rl's mini_batch_generator's draw, first in the update: the same permutation from the same RNG state,
        # one for all epochs
        perm = torch.randperm(self.num_mini_batches * size, requires_grad=False, device=self.device)
        self._bind_rollout()
        if self._mb_idx is None or self._mb_idx.numel() != size:
            self._mb_idx = torch.empty(size, dtype=torch.long, device=self.device)
        self._ppo_sums.zero_()
        for _ in range(self.num_learning_epochs):
            for i in range(self.num_mini_batches):
                self._mb_idx.copy_(perm[i * size:(i + 1) * size])
                self._ppo_step_run()
        obs = st.observations.flatten(0, 1)
        self.actor.update_normalization(obs)
        self.critic.update_normalization(obs)
        st.clear()
        means = self._ppo_sums / (self.num_learning_epochs * self.num_mini_batches)
        return {**dict(zip(PPO_LOGS, means.unbind())), _LR: self._lr}

    def _bind_rollout(self) -> None:
        st = self.storage
        src = {f"obs.{k}": v for k, v in st.observations.items()}
        src.update(actions=st.actions, values=st.values, returns=st.returns, advantages=st.advantages,
                   actions_log_prob=st.actions_log_prob)
        src.update({f"dist.{i}": p for i, p in enumerate(st.distribution_params)})
        self._rollout = {k: self._inputs.bind(k, v).flatten(0, 1) for k, v in src.items()}
        self._obs_keys = list(st.observations.keys())
        self._num_dist = len(st.distribution_params)

    def _ppo_step(self) -> None:
        """One mini-batch (indices in self._mb_idx): rsl-rl's losses, KL schedule, clipping and Adam step."""
        r, idx = self._rollout, self._mb_idx
        obs = TensorDict({k: r[f"obs.{k}"][idx] for k in self._obs_keys}, batch_size=[idx.shape[0]])
        actions, old_values, returns = r["actions"][idx], r["values"][idx], r["returns"][idx]
        advantages, old_log_prob = r["advantages"][idx], r["actions_log_prob"][idx]
        old_params = tuple(r[f"dist.{i}"][idx] for i in range(self._num_dist))
        if self.normalize_advantage_per_mini_batch:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        clip = self.clip_param
        # no autocast cache under capture: its casts of the weights would be recorded once and kept (torch's
        # make_graphed_callables refuses the cache for that reason)
        with torch.amp.autocast(device_type=torch.device(self.device).type, enabled=self.use_mixed_precision,
                                dtype=torch.bfloat16, cache_enabled=not self._capturable):
            self._refresh_policy_distribution(obs)
            log_prob = self.actor.get_output_log_prob(actions)
            values = self.critic(obs)
            params = self.actor.output_distribution_params
            entropy = self.actor.output_entropy.mean()
            with torch.no_grad():
                kl = self.actor.get_kl_divergence(old_params, params).mean()
                if self.is_multi_gpu:
                    torch.distributed.all_reduce(kl, op=torch.distributed.ReduceOp.SUM)
                    kl /= self.gpu_world_size
                if self.desired_kl is not None and self.schedule == "adaptive":
                    self._adapt_learning_rate(kl)
            ratio = torch.exp(log_prob - torch.squeeze(old_log_prob))
            adv = torch.squeeze(advantages)
            surrogate = torch.max(-adv * ratio, -adv * torch.clamp(ratio, 1.0 - clip, 1.0 + clip)).mean()
            if self.use_clipped_value_loss:
                value_clipped = old_values + (values - old_values).clamp(-clip, clip)
                value_loss = torch.max((values - returns).pow(2), (value_clipped - returns).pow(2)).mean()
            else:
                value_loss = (returns - values).pow(2).mean()
            loss = surrogate + self.value_loss_coef * value_loss - self.entropy_coef * entropy
        self.optimizer.zero_grad()
        loss.backward()
        if self.is_multi_gpu:
            self.reduce_parameters()
        nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
        nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
        self.optimizer.step()
        with torch.no_grad():
            clipped = ((ratio - 1.0).abs() > clip).float().mean()
            self._ppo_sums += torch.stack([value_loss, surrogate, entropy, kl, clipped]).float()

    def _refresh_policy_distribution(self, obs: TensorDict) -> None:
        """What rsl-rl's `actor(obs, stochastic_output=True)` does in its update: the distribution from the batch, and
        a sample that is discarded. The sample is drawn as `normal_()` on its shape, which takes the same random
        numbers as the `torch.normal(mean, std)` inside `Normal.sample` (that is `normal_(0, 1)` on the output, then
        scaled), so the random stream stays rsl-rl's; `torch.normal` itself first checks `std >= 0` with two reads
        of the device (`std.min().ge(0).item()`, twice): a host sync each, and an error inside a CUDA graph capture."""
        actor = self.actor
        actor.distribution.update(actor.mlp(actor.get_latent(obs)))
        with torch.no_grad():
            torch.empty_like(actor.distribution.mean).normal_()

    def _adapt_learning_rate(self, kl: torch.Tensor) -> None:
        """rsl-rl's adaptive schedule (divide by 1.5 above twice the target KL, floor 1e-5; multiply by 1.5 below
        half of it, ceiling 1e-2) on the device learning rate."""
        lr = self._lr
        lower = torch.clamp(lr / 1.5, min=1e-5)
        higher = torch.clamp(lr * 1.5, max=1e-2)
        grow = (kl < self.desired_kl / 2.0) & (kl > 0.0)
        new = torch.where(kl > self.desired_kl * 2.0, lower, torch.where(grow, higher, lr))
        if self.is_multi_gpu:  # rsl-rl: rank 0 decides (every rank has the same reduced KL), the others follow
            torch.distributed.broadcast(new, src=0)
        lr.copy_(new)

    def _ppo_step_key(self):
        params = [*self.actor.parameters(), *self.critic.parameters()]
        # the numbers a graph records as constants: a change needs a new graph
        constants = (self.clip_param, self.value_loss_coef, self.entropy_coef, self.max_grad_norm, self.desired_kl,
                     self.schedule, self.use_clipped_value_loss, self.normalize_advantage_per_mini_batch,
                     self.use_mixed_precision)
        return _step_key(self._inputs.held() + (self._mb_idx, self._lr, self._ppo_sums),
                         (self._raw_actor, self._raw_critic), params, self.optimizer,
                         (tuple(self._obs_keys), *constants))

    # ------------------------------------------------------------------ logs and checkpoints
    def _read_logs(self, logs: dict) -> dict[str, float]:
        out = read_logs(logs)
        self.learning_rate = out.pop(_LR)
        return out

    def save(self) -> dict:
        saved = super().save()
        saved["optimizer_state_dict"] = plain_state_dict(self.optimizer)
        if "discriminator_optimizer_state_dict" in saved:
            saved["discriminator_optimizer_state_dict"] = plain_state_dict(self.disc_optimizer)
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        out = super().load(loaded_dict, load_cfg, strict)
        self.learning_rate = float(self.optimizer.param_groups[0]["lr"])
        self._restore_device_side()
        return out

    def _restore_device_side(self) -> None:
        make_device_side(self.optimizer, self._lr, self._capturable, "algorithm.optimizer")


def _step_key(tensors: tuple, modules: tuple, params: list, optimizer, flags: tuple):
    """What a captured step was recorded on: its tensors (inputs, modules' parameters and buffers, the
    optimizer's state) and the flags that shaped it."""
    held = list(tensors)
    for m in modules:
        held += m.buffers()
    held += params
    for p in params:
        state = optimizer.state.get(p)
        if state:
            held += (v for v in state.values() if isinstance(v, torch.Tensor))
    shape = tuple(p.requires_grad for p in params) + tuple(sub.training for m in modules for sub in m.modules())
    # the optimizer's settings other than tensors (a float learning rate, betas, eps, weight decay, ...) are
    # recorded as constants too
    settings = tuple(tuple((k, v) for k, v in g.items() if k != "params" and not isinstance(v, torch.Tensor))
                     for g in optimizer.param_groups)
    return tuple(held), (*flags, *shape, settings)


class FusedPPO(FusedUpdate, PPO):
    """rsl-rl's PPO with the fused update (``"class_name": "warp_biped.learning.ppo_amp:FusedPPO"``)."""

    def __init__(self, actor, critic, storage, update_capture: str = "none", **kwargs) -> None:
        super().__init__(actor, critic, storage, **kwargs)
        self._setup_fused_update(update_capture)

    def update(self) -> dict[str, float]:
        return self._read_logs(self._ppo_update())


class FusedAMPPPO(FusedUpdate, AMPPPO):
    """The project's AMPPPO with the fused PPO update and a one-pass discriminator step
    (``"class_name": "warp_biped.learning.ppo_amp:FusedAMPPPO"``). Critic warm-up and latent adaptation run as in
    AMPPPO; latent adaptation only without capture (its pull on the latent changes every update)."""

    def __init__(self, actor, critic, storage, update_capture: str = "none", **kwargs) -> None:
        super().__init__(actor, critic, storage, **kwargs)
        if self.adaptation is not None and update_capture != "none":
            raise ValueError(f"update_capture={update_capture!r} does not run latent adaptation (its coefficient "
                             "ramps every update, a captured step would keep the first); use 'none'")
        self._setup_fused_update(update_capture)
        adopt(self.discriminator)
        make_device_side(self.disc_optimizer, None, self._capturable, "amp_cfg optimizer")
        self._disc_params = list(self.discriminator.parameters())
        self._disc_batch: tuple[torch.Tensor, ...] = ()
        self._disc_sums = torch.zeros(len(DISC_LOGS), device=self.device)
        # torch.compile's autograd cannot differentiate twice, which the gradient penalty does: compiled updates run
        # this step eagerly
        disc_capture = "none" if update_capture == "compile" else update_capture
        self._disc_step_run = CapturedStep(self._disc_step, disc_capture, key=self._disc_step_key)

    def update_discriminator(self) -> dict[str, torch.Tensor]:
        """AMPPPO's discriminator steps (same draws, same order), each one pass; logs stay on the device."""
        n = min(self.disc_mini_batch_size, len(self.replay_buffer))
        if n == 0:
            return {}
        make_device_side(self.disc_optimizer, None, self._capturable, "amp_cfg optimizer")
        self._disc_sums.zero_()
        for _ in range(self.disc_num_mini_batches):
            pol_s, pol_next = self.replay_buffer.sample(n)
            ref_s, ref_next = self.motion_library.sample(n)
            batch = (ref_s, ref_next, pol_s, pol_next)
            if self._capturable:  # a graph reads fixed tensors: the draws are copied into them
                if not self._disc_batch or self._disc_batch[0].shape != ref_s.shape:
                    self._disc_batch = tuple(torch.empty_like(t) for t in batch)
                for dst, t in zip(self._disc_batch, batch):
                    dst.copy_(t)
            else:
                self._disc_batch = batch
            self._disc_step_run()
        means = self._disc_sums / self.disc_num_mini_batches
        return {f"amp_{k}": v for k, v in zip(DISC_LOGS, means.unbind())}

    def _disc_step(self) -> None:
        """One discriminator step on self._disc_batch: least squares (reference +1, policy -1) and the gradient
        penalty on the reference inputs (eq. 3), from one pass over both batches."""
        ref_s, ref_next, pol_s, pol_next = self._disc_batch
        disc = self.discriminator
        n = ref_s.shape[0]
        x = torch.cat([disc.normalize(ref_s, ref_next), disc.normalize(pol_s, pol_next)]).requires_grad_(True)
        d = disc.score(x)
        d_ref, d_pol = d[:n], d[n:]
        lsq = (d_ref - 1.0).pow(2).mean() + (d_pol + 1.0).pow(2).mean()
        (grad,) = torch.autograd.grad(d_ref.sum(), x, create_graph=True)
        gp = 0.5 * disc.grad_penalty_coef * grad[:n].pow(2).sum(dim=-1).mean()
        loss = lsq + gp
        self.disc_optimizer.zero_grad()
        torch.autograd.backward(loss, inputs=self._disc_params)  # the weights' gradients only, not x's
        if self.is_multi_gpu:
            reduce_gradients_in_buckets(self._disc_params, self.gpu_world_size, self.grad_reduce_bucket_mb)
        if self.disc_max_grad_norm:
            nn.utils.clip_grad_norm_(self._disc_params, self.disc_max_grad_norm)
        self.disc_optimizer.step()
        # after the step, as in AMPPPO: the loss above saw the statistics the style rewards were computed with
        disc.update_normalization(pol_s, pol_next, ref_s, ref_next)
        with torch.no_grad():
            acc_ref, acc_pol = (d_ref > 0).float().mean(), (d_pol < 0).float().mean()
            self._disc_sums += torch.stack([lsq, gp, acc_ref, acc_pol, loss])

    def _disc_step_key(self):
        return _step_key(self._disc_batch + (self._disc_sums,), (self.discriminator,), self._disc_params,
                         self.disc_optimizer, (self.discriminator.grad_penalty_coef, self.disc_max_grad_norm))

    def _restore_device_side(self) -> None:
        super()._restore_device_side()
        make_device_side(self.disc_optimizer, None, self._capturable, "amp_cfg optimizer")
