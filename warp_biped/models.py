"""Teacher and student models for rsl-rl (selected by ``class_name``).

Teacher (``"warp_biped.models:TeacherModel"``): terrain encoder 187 -> [256, 128] -> 16 and privileged encoder
45 -> [64, 32] -> 8 make a 24-dim latent l = [z_terrain, z_privileged]; the low-level network maps
[o^p (48), l (24)] -> [256, 128, 64] -> 12 with rsl-rl's Gaussian distribution.

Student (``"warp_biped.models:StudentModel"``): a memory encoder on the flattened 45 x 48 history (2160) -> MLP ->
24 estimates l; the low-level network has the teacher's structure and is initialised from the teacher's weights.

Both subclass rsl-rl's :class:`MLPModel`, so the runner, PPO and Distillation drive them unchanged: ``self.mlp`` is the
low-level network, ``self.obs_normalizer`` the observation normalizer and ``self.distribution`` the action
distribution. Export wrappers hold copies of the normalizer, encoders and low-level network and are TorchScript-able.

Critic choice: the recommended critic is rsl-rl's plain ``MLPModel`` on the normalized raw concatenation
policy + privileged + height_scan -> [512, 256, 128] -> 1. The value function gets the full information without the
actor's 24-dim bottleneck, and the value loss does not shape the actor's encoders. ``TeacherModel`` also works as a
critic (own encoders, no distribution) if the bottleneck is wanted there.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
import torch.nn as nn
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP, GaussianDistribution, HiddenState
from tensordict import TensorDict


class SyncFreeGaussian(GaussianDistribution):
    """rsl-rl's Gaussian action distribution whose `sample` never reads the device from the host. torch's
    `Normal.sample` calls `torch.normal(mean, std)`, which first checks `std >= 0` with two host reads (a sync per
    rollout step on CUDA, an error inside a graph capture). This draws the same numbers the same way
    (`normal_(0, 1)` on the output, times std, plus mean); std is already clamped positive by `update`."""

    def sample(self) -> torch.Tensor:
        d = self._distribution
        with torch.no_grad():
            return torch.empty_like(d.mean).normal_().mul_(d.stddev).add_(d.mean)


def _normalizer_affine(model: MLPModel, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean, scale) with normalized = (x - mean) / scale, matching EmpiricalNormalization; identity if off."""
    if model.obs_normalization:
        norm = model.obs_normalizer
        return norm._mean.detach().clone().view(-1), (norm._std + norm.eps).detach().clone().view(-1)
    return torch.zeros(dim), torch.ones(dim)


def _deterministic_head(model: MLPModel) -> nn.Module:
    return model.distribution.as_deterministic_output_module() if model.distribution is not None else nn.Identity()


class TeacherModel(MLPModel):
    """Teacher policy with terrain and privileged encoders in front of rsl-rl's MLP head.

    The model's observation set must contain exactly the three groups named by ``proprio_group``,
    ``privileged_group`` and ``terrain_group``. The normalizer (rsl-rl's) runs on their concatenation, in the order
    of the observation set, before the split into encoder inputs.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: Sequence[int] = (256, 128, 64),
        activation: str = "elu",
        obs_normalization: bool = True,
        distribution_cfg: dict | None = None,
        proprio_group: str = "policy",
        privileged_group: str = "privileged",
        terrain_group: str = "height_scan",
        terrain_encoder_dims: Sequence[int] = (256, 128),
        terrain_latent_dim: int = 16,
        privileged_encoder_dims: Sequence[int] = (64, 32),
        privileged_latent_dim: int = 8,
        encoder_activation: str = "elu",
    ) -> None:
        # Plain attributes needed by _get_obs_dim/_get_latent_dim during MLPModel.__init__
        self.proprio_group = proprio_group
        self.privileged_group = privileged_group
        self.terrain_group = terrain_group
        self.terrain_latent_dim = terrain_latent_dim
        self.privileged_latent_dim = privileged_latent_dim
        #: set by warp_biped.adaptation.LatentAdaptation: pulls the latent toward the history's estimate in training
        self.latent_regularizer = None
        super().__init__(
            obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization, distribution_cfg
        )
        self.terrain_encoder = MLP(
            self.group_dims[terrain_group], terrain_latent_dim, list(terrain_encoder_dims), encoder_activation
        )
        self.privileged_encoder = MLP(
            self.group_dims[privileged_group], privileged_latent_dim, list(privileged_encoder_dims), encoder_activation
        )

    @property
    def latent_dim(self) -> int:
        return self.terrain_latent_dim + self.privileged_latent_dim

    def _get_obs_dim(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str) -> tuple[list[str], int]:
        groups, obs_dim = super()._get_obs_dim(obs, obs_groups, obs_set)
        needed = {self.proprio_group, self.privileged_group, self.terrain_group}
        if set(groups) != needed or len(groups) != 3:
            raise ValueError(f"TeacherModel's '{obs_set}' set must be exactly {sorted(needed)}, got {groups}.")
        self.group_dims = {g: obs[g].shape[-1] for g in groups}
        # Column slices of each group inside the normalized concatenation
        self.group_slices: dict[str, tuple[int, int]] = {}
        start = 0
        for g in groups:
            self.group_slices[g] = (start, start + self.group_dims[g])
            start += self.group_dims[g]
        return groups, obs_dim

    def _get_latent_dim(self) -> int:
        return self.group_dims[self.proprio_group] + self.latent_dim

    def _split(self, obs: TensorDict) -> dict[str, torch.Tensor]:
        x = self.obs_normalizer(torch.cat([obs[g] for g in self.obs_groups], dim=-1))
        return {g: x[..., a:b] for g, (a, b) in self.group_slices.items()}

    def _encode(self, parts: dict[str, torch.Tensor]) -> torch.Tensor:
        z_terrain = self.terrain_encoder(parts[self.terrain_group])
        z_privileged = self.privileged_encoder(parts[self.privileged_group])
        return torch.cat([z_terrain, z_privileged], dim=-1)

    def latent(self, obs: TensorDict) -> torch.Tensor:
        """The teacher latent l = [z_terrain (16), z_privileged (8)], shape (N, 24)."""
        return self._encode(self._split(obs))

    def get_latent(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        """Input of the low-level network (rsl-rl's name): [normalized o^p, l]."""
        parts = self._split(obs)
        z = self._encode(parts)
        if self.latent_regularizer is not None and z.requires_grad:  # PPO's update, not the rollout
            self.latent_regularizer.regularize(z, obs)
        return torch.cat([parts[self.proprio_group], z], dim=-1)

    def act_on_latent(self, obs: TensorDict, z: torch.Tensor) -> torch.Tensor:
        """Deterministic action of the low-level network on the proprioception and a given latent (N, 24)."""
        out = self.mlp(torch.cat([self._split(obs)[self.proprio_group], z], dim=-1))
        return self.distribution.deterministic_output(out) if self.distribution is not None else out

    def as_jit(self) -> nn.Module:
        return TeacherPolicyExport(self)

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        return _TeacherOnnxExport(self)


class TeacherPolicyExport(nn.Module):
    """Deterministic teacher policy: forward(policy_obs, privileged, height_scan) -> action."""

    def __init__(self, model: TeacherModel) -> None:
        super().__init__()
        mean, scale = _normalizer_affine(model, model.obs_dim)
        # Per-group normalizer slices, so inputs need no particular concatenation order
        for name, group in (("p", model.proprio_group), ("priv", model.privileged_group), ("hs", model.terrain_group)):
            a, b = model.group_slices[group]
            self.register_buffer(f"{name}_mean", mean[a:b].clone())
            self.register_buffer(f"{name}_scale", scale[a:b].clone())
        self.terrain_encoder = copy.deepcopy(model.terrain_encoder)
        self.privileged_encoder = copy.deepcopy(model.privileged_encoder)
        self.mlp = copy.deepcopy(model.mlp)
        self.deterministic_output = _deterministic_head(model)
        self.dims = [
            model.group_dims[model.proprio_group],
            model.group_dims[model.privileged_group],
            model.group_dims[model.terrain_group],
        ]

    def forward(self, policy_obs: torch.Tensor, privileged: torch.Tensor, height_scan: torch.Tensor) -> torch.Tensor:
        p = (policy_obs - self.p_mean) / self.p_scale
        priv = (privileged - self.priv_mean) / self.priv_scale
        hs = (height_scan - self.hs_mean) / self.hs_scale
        z = torch.cat([self.terrain_encoder(hs), self.privileged_encoder(priv)], dim=-1)
        return self.deterministic_output(self.mlp(torch.cat([p, z], dim=-1)))

    @torch.jit.export
    def reset(self) -> None:
        pass


class _TeacherOnnxExport(TeacherPolicyExport):
    is_recurrent: bool = False

    def get_dummy_inputs(self) -> tuple[torch.Tensor, ...]:
        return tuple(torch.zeros(1, d) for d in self.dims)

    @property
    def input_names(self) -> list[str]:
        return ["policy", "privileged", "height_scan"]

    @property
    def output_names(self) -> list[str]:
        return ["actions"]


class StudentModel(MLPModel):
    """Student policy: memory encoder on the observation history estimates the teacher latent.

    The observation set must be exactly ``[proprio_group, history_group]``, with history (N, H, D) made of past
    proprio observations (D = proprio dim). One normalizer (rsl-rl's, on the proprio dim) serves both the current
    observation and every history frame, so it can be copied from the teacher's proprio slice.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: Sequence[int] = (256, 128, 64),
        activation: str = "elu",
        obs_normalization: bool = True,
        distribution_cfg: dict | None = None,
        proprio_group: str = "policy",
        history_group: str = "history",
        memory_encoder_dims: Sequence[int] = (512, 256),
        latent_dim: int = 24,
        encoder_activation: str = "elu",
    ) -> None:
        self.proprio_group = proprio_group
        self.history_group = history_group
        self.latent_dim = latent_dim
        super().__init__(
            obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization, distribution_cfg
        )
        self.memory_encoder = MLP(
            self.history_len * self.obs_dim, latent_dim, list(memory_encoder_dims), encoder_activation
        )

    def _get_obs_dim(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str) -> tuple[list[str], int]:
        groups = list(obs_groups[obs_set])
        if set(groups) != {self.proprio_group, self.history_group} or len(groups) != 2:
            raise ValueError(
                f"StudentModel's '{obs_set}' set must be exactly [{self.proprio_group}, {self.history_group}], "
                f"got {groups}."
            )
        proprio_dim = obs[self.proprio_group].shape[-1]
        history = obs[self.history_group]
        if history.ndim != 3 or history.shape[-1] != proprio_dim:
            raise ValueError(f"History must be (N, H, {proprio_dim}), got {tuple(history.shape)}.")
        self.history_len = history.shape[1]
        # obs_dim is what the (shared) normalizer sees
        return groups, proprio_dim

    def _get_latent_dim(self) -> int:
        return self.obs_dim + self.latent_dim

    def latent(self, obs: TensorDict) -> torch.Tensor:
        """Estimated teacher latent, shape (N, 24)."""
        history = self.obs_normalizer(obs[self.history_group])
        return self.memory_encoder(history.flatten(-2))

    def get_latent(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        return torch.cat([self.obs_normalizer(obs[self.proprio_group]), self.latent(obs)], dim=-1)

    def forward_with_latent(self, obs: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
        """Deterministic action and estimated latent in one pass (for the distillation losses)."""
        z = self.latent(obs)
        return self.act_on_latent(obs, z), z

    def act_on_latent(self, obs: TensorDict, z: torch.Tensor) -> torch.Tensor:
        """Deterministic action of the low-level network on the proprioception and a given latent (N, 24)."""
        out = self.mlp(torch.cat([self.obs_normalizer(obs[self.proprio_group]), z], dim=-1))
        if self.distribution is not None:
            out = self.distribution.deterministic_output(out)
        return out

    def update_normalization(self, obs: TensorDict) -> None:
        # History frames are past proprio observations: the current ones carry the same statistics
        if self.obs_normalization:
            self.obs_normalizer.update(obs[self.proprio_group])  # type: ignore

    @torch.no_grad()
    def init_from_teacher(self, teacher: TeacherModel, adaptation: dict | None = None) -> None:
        """Copy the teacher's low-level network and the proprio slice of its normalizer; with ``adaptation`` (the
        state dict of a latent-adaptation module trained beside the teacher, `warp_biped/adaptation.py`), start the
        memory encoder from it too: same shape, same normalized input."""
        if teacher.latent_dim != self.latent_dim:
            raise ValueError(f"Teacher latent {teacher.latent_dim} != student latent {self.latent_dim}.")
        if adaptation is not None:
            try:
                self.memory_encoder.load_state_dict(adaptation)
            except RuntimeError as e:
                raise ValueError(f"the teacher's latent-adaptation module does not fit the student's memory encoder "
                                 f"(TrainCfg.memory_encoder_dims): {e}") from e
        self.mlp.load_state_dict(teacher.mlp.state_dict())
        if self.obs_normalization and teacher.obs_normalization:
            a, b = teacher.group_slices[teacher.proprio_group]
            src, dst = teacher.obs_normalizer, self.obs_normalizer
            dst._mean.copy_(src._mean[:, a:b])
            dst._var.copy_(src._var[:, a:b])
            dst._std.copy_(src._std[:, a:b])
            dst.count.copy_(src.count)

    def as_jit(self) -> nn.Module:
        return StudentPolicyExport(self)

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        return _StudentOnnxExport(self)


class StudentPolicyExport(nn.Module):
    """Deterministic student policy: forward(policy_obs, history) -> action."""

    def __init__(self, model: StudentModel) -> None:
        super().__init__()
        mean, scale = _normalizer_affine(model, model.obs_dim)
        self.register_buffer("mean", mean)
        self.register_buffer("scale", scale)
        self.memory_encoder = copy.deepcopy(model.memory_encoder)
        self.mlp = copy.deepcopy(model.mlp)
        self.deterministic_output = _deterministic_head(model)
        self.dims = [model.obs_dim, model.history_len]

    def forward(self, policy_obs: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        p = (policy_obs - self.mean) / self.scale
        h = ((history - self.mean) / self.scale).flatten(-2)
        z = self.memory_encoder(h)
        return self.deterministic_output(self.mlp(torch.cat([p, z], dim=-1)))

    @torch.jit.export
    def reset(self) -> None:
        pass


class _StudentOnnxExport(StudentPolicyExport):
    is_recurrent: bool = False

    def get_dummy_inputs(self) -> tuple[torch.Tensor, ...]:
        return torch.zeros(1, self.dims[0]), torch.zeros(1, self.dims[1], self.dims[0])

    @property
    def input_names(self) -> list[str]:
        return ["policy", "history"]

    @property
    def output_names(self) -> list[str]:
        return ["actions"]
