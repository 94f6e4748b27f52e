"""Regularized online adaptation (ROA) of the teacher latent, trained beside the teacher's PPO.

The blind student estimates the teacher latent l = [z_terrain, z_privileged] from its 45-step history. A teacher
trained without regard for that can put into l what no history tells (the stairs ahead), and the student then
fails where the teacher relied on it (measured: docs/design.md, "What limits the policies"). ROA (Fu et al., "Deep
Whole-Body Control", 2022) trains, during the teacher's RL, an adaptation module h(history) -> l_hat and pulls the
teacher's latent toward it:

    adaptation loss     |l_hat - sg(l)|^2                  (trains h, its own optimizer, after each PPO update)
    regularization      coef * |l - sg(l_hat)|^2           (added to PPO's loss: trains the teacher's encoders)

with coef ramped linearly from 0 over ``ramp_updates`` updates (after ``ramp_start`` updates with the actor frozen,
if any), so the teacher first keeps the latent it has and
then keeps only what the history can follow. ``match_scale`` pulls l toward l_hat rescaled to l's own per-dimension
batch mean and spread instead (see ``rescaled``): a regression estimate spreads less than what it estimates, so the
plain pull keeps shrinking the latent (measured: its variance ~140x smaller after 300 CPU iterations). The term
can also be lowered by shrinking l (the low-level network scaling up to match): on the GPU run the latent's scale
fell ~16x while the history's R^2 stayed (docs/design.md).
rsl-rl's PPO builds its loss itself, so the regularization enters through a gradient hook on the latent
(``TeacherModel.latent_regularizer``): PPO's backward gets d(coef |l - sg(l_hat)|^2)/dl added, exactly as if the
term were in its loss, under its clipping and optimizer.

h has the student's memory-encoder shape and reads the history through the teacher normalizer's proprio slice,
exactly as the student will: the student stage starts its memory encoder from h
(``StudentModel.init_from_teacher(..., adaptation=...)``).

h trains in one pass per PPO update over the stored rollout (``num_epochs`` x ``num_mini_batches`` steps).
h is fixed during PPO's update, so AMPPPO computes l_hat once per stored sample before it (``targets``) and hands
PPO's mini-batches the estimates (key ``TARGET_KEY``) instead of the 45 x 48 histories: gathering those 20 times an
update moved ~8x more data than all the other groups together.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn as nn
from rsl_rl.modules import MLP

from warp_biped.models import TeacherModel


class LatentAdaptation:
    """Adaptation module h and the teacher-latent regularization; see the module docstring."""

    #: observation key of precomputed l_hat (``targets``) in PPO's mini-batches; used instead of the history
    TARGET_KEY = "roa_target"

    def __init__(
        self,
        teacher: TeacherModel,
        history_shape: Sequence[int],
        device: str | torch.device,
        coef: float = 0.5,
        ramp_updates: int = 300,
        learning_rate: float = 1e-3,
        num_epochs: int = 1,
        num_mini_batches: int = 4,
        hidden_dims: Sequence[int] = (512, 256),
        activation: str = "elu",
        history_group: str = "history",
        max_grad_norm: float | None = 1.0,
        match_scale: bool = False,
        ramp_start: int = 0,
    ) -> None:
        if not isinstance(teacher, TeacherModel):
            raise TypeError(f"latent adaptation needs a TeacherModel actor, got {type(teacher).__name__}")
        checks = {
            "coef": (coef, coef >= 0),
            "ramp_updates": (ramp_updates, isinstance(ramp_updates, int) and ramp_updates >= 0),
            "ramp_start": (ramp_start, isinstance(ramp_start, int) and ramp_start >= 0),
            "learning_rate": (learning_rate, learning_rate > 0),
            "num_epochs": (num_epochs, isinstance(num_epochs, int) and num_epochs > 0),
            "num_mini_batches": (num_mini_batches, isinstance(num_mini_batches, int) and num_mini_batches > 0),
        }
        for name, (value, ok) in checks.items():
            if not ok:
                raise ValueError(f"latent adaptation: bad {name} {value!r}")
        if len(history_shape) != 2 or history_shape[1] != teacher.group_dims[teacher.proprio_group]:
            raise ValueError(f"latent adaptation: history must be (H, {teacher.group_dims[teacher.proprio_group]}), "
                             f"got {tuple(history_shape)}")
        self.teacher = teacher
        self.history_group = history_group
        self.coef, self.ramp_updates = float(coef), ramp_updates
        #: updates before the ramp begins: those with the teacher's actor frozen (a fresh critic's warm-up), so the
        #: pull starts from 0 when the encoders first train (it once stood at 0.25 of coef by then, and that first
        #: actor update's KL cut PPO's adaptive learning rate from 1e-3 to ~0 within the update)
        self.ramp_start = ramp_start
        self.num_epochs, self.num_mini_batches = num_epochs, num_mini_batches
        self.max_grad_norm = max_grad_norm
        self.match_scale = bool(match_scale)
        self.module = MLP(history_shape[0] * history_shape[1], teacher.latent_dim, list(hidden_dims), activation)
        self.module.to(device)
        self.optimizer = torch.optim.Adam(self.module.parameters(), lr=learning_rate)
        self.updates_done = 0
        teacher.latent_regularizer = self  # a plain attribute (not a submodule): the teacher's state dict is unchanged

    def current_coef(self) -> float:
        done = self.updates_done - self.ramp_start
        if done < 0:
            return 0.0
        if self.ramp_updates == 0:
            return self.coef
        return self.coef * min(1.0, done / self.ramp_updates)

    def estimate(self, history: torch.Tensor) -> torch.Tensor:
        """l_hat from a raw history (N, H, D), normalized with the teacher's proprio statistics."""
        t = self.teacher
        a, b = t.group_slices[t.proprio_group]
        if t.obs_normalization:
            norm = t.obs_normalizer
            history = (history - norm._mean[:, a:b]) / (norm._std[:, a:b] + norm.eps)
        return self.module(history.flatten(-2))

    def regularize(self, z: torch.Tensor, obs) -> None:
        """Called by the teacher on its latent z (N, 24) when it carries gradients (PPO's update): adds
        d(coef mean|z - sg(l_hat)|^2)/dz to z's gradient in PPO's backward."""
        coef = self.current_coef()
        keys = obs.keys()
        if coef == 0.0 or (self.TARGET_KEY not in keys and self.history_group not in keys):
            return
        with torch.no_grad():
            target = obs[self.TARGET_KEY] if self.TARGET_KEY in keys else self.estimate(obs[self.history_group])
            if self.match_scale:
                target = self.rescaled(target, z.detach())
            scale = 2.0 * coef / z.numel()
            extra = scale * (z.detach() - target)
        z.register_hook(lambda g: g + extra)

    @staticmethod
    def rescaled(target: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """`target` (N, D) moved and scaled, per dimension, to z's batch mean and standard deviation."""
        spread = z.std(dim=0) / target.std(dim=0).clamp_min(1e-6)
        return z.mean(dim=0) + (target - target.mean(dim=0)) * spread

    @torch.no_grad()
    def targets(self, history: torch.Tensor, out: torch.Tensor | None = None, chunk: int = 65536) -> torch.Tensor:
        """l_hat of every row of a raw history (..., H, D), in chunks (bounded activation memory), into `out`."""
        flat = history.reshape(-1, *history.shape[-2:])
        if out is None:
            out = torch.empty(*history.shape[:-2], self.teacher.latent_dim, device=history.device)
        dst = out.view(-1, out.shape[-1])
        for i in range(0, flat.shape[0], chunk):
            dst[i:i + chunk] = self.estimate(flat[i:i + chunk])
        return out

    def update(self, observations, reduce_gradients=None) -> dict[str, float]:
        """One pass over a flat TensorDict of stored observations (T*N entries)."""
        n = observations.batch_size[0]
        size = n // self.num_mini_batches
        coef = self.current_coef()  # the weight PPO's update of this iteration used
        sums = dict.fromkeys(("latent_mse", "terrain_mse", "terrain_unexplained", "action_gap"), 0.0)  # on device
        d_terrain = self.teacher.terrain_latent_dim
        steps = 0
        for _ in range(self.num_epochs):
            order = torch.randperm(n, device=observations.device)
            for i in range(self.num_mini_batches):
                batch = observations[order[i * size:(i + 1) * size]]
                with torch.no_grad():
                    z = self.teacher.latent(batch)
                z_hat = self.estimate(batch[self.history_group])
                loss = (z_hat - z).pow(2).mean()
                self.optimizer.zero_grad()
                loss.backward()
                if reduce_gradients is not None:
                    reduce_gradients(list(self.module.parameters()))
                if self.max_grad_norm:
                    nn.utils.clip_grad_norm_(self.module.parameters(), self.max_grad_norm)
                self.optimizer.step()
                with torch.no_grad():
                    sums["latent_mse"] += loss.detach()
                    t_mse = (z_hat - z)[:, :d_terrain].pow(2).mean()
                    sums["terrain_mse"] += t_mse
                    # the share of the terrain latent's variance the history does not explain (1 - R^2)
                    sums["terrain_unexplained"] += t_mse / z[:, :d_terrain].var(dim=0).mean().clamp_min(1e-8)
                    # what the student would lose: the teacher's mean action on l_hat against on l (scale-free,
                    # unlike the latent errors, which shrink with the latent itself)
                    gap = self.teacher.act_on_latent(batch, z_hat) - self.teacher.act_on_latent(batch, z)
                    sums["action_gap"] += gap.pow(2).mean()
                steps += 1
        self.updates_done += 1
        means = (torch.stack([torch.as_tensor(v) for v in sums.values()]) / steps).tolist()  # the one host read
        out = {f"roa_{k}": v for k, v in zip(sums, means)}
        out["roa_coef"] = coef
        return out

    def state_dict(self) -> dict:
        return {
            "module": self.module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates_done": self.updates_done,
        }

    def load_state_dict(self, state: dict, optimizers: bool = True) -> None:
        self.module.load_state_dict(state["module"])
        if optimizers:
            self.optimizer.load_state_dict(state["optimizer"])
        self.updates_done = int(state["updates_done"])
