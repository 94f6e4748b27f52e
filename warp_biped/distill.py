"""Teacher -> student distillation on top of rsl-rl's Distillation.

Select with ``"class_name": "warp_biped.distill:StudentDistillation"``. Rollouts are driven by the student
(rsl-rl's ``Distillation.act``: DAgger-style), labels come from the frozen teacher. The loss is

    imitation (student action vs teacher action) + reconstruction_coef * reconstruction (student vs teacher latent)

with rsl-rl's ``loss_type`` ("mse" or "huber") for both. Loading an RL checkpoint (one with ``actor_state_dict``,
e.g. from AMPPPO) fills the teacher and, with ``init_student_from_teacher``, copies the teacher's low-level network
and proprio normalizer into the student, and its latent-adaptation module (if it trained one) into the memory
encoder.
"""

from __future__ import annotations

import contextlib
import io

import torch
import torch.nn as nn
from rsl_rl.algorithms import Distillation
from rsl_rl.env import VecEnv
from rsl_rl.utils import resolve_obs_groups
from tensordict import TensorDict

from warp_biped.models import StudentModel, TeacherModel


class StudentDistillation(Distillation):
    """Distillation with an extra latent-reconstruction loss."""

    student: StudentModel
    teacher: TeacherModel

    def __init__(
        self,
        student: StudentModel,
        teacher: TeacherModel,
        storage,
        reconstruction_coef: float = 1.0,
        init_student_from_teacher: bool = True,
        **kwargs,
    ) -> None:
        super().__init__(student, teacher, storage, **kwargs)
        self.reconstruction_coef = reconstruction_coef
        self.init_student_from_teacher = init_student_from_teacher
        self._stored_groups: list[str] | None = None
        # The teacher is frozen: no gradients, no normalizer updates
        for p in self.teacher.parameters():
            p.requires_grad_(False)

    def act(self, obs: TensorDict) -> torch.Tensor:
        # Clone: env groups may be views of simulator buffers overwritten in place by env.step()
        if self._stored_groups is not None:
            obs = obs.select(*self._stored_groups)
        return super().act(obs.clone())

    def update(self) -> dict[str, float]:
        self.num_updates += 1
        sum_imitation = 0.0
        sum_reconstruction = 0.0
        loss = 0.0
        cnt = 0
        for _ in range(self.num_learning_epochs):
            for batch in self.storage.generator():
                with torch.amp.autocast(  # type: ignore
                    device_type=torch.device(self.device).type, enabled=self.use_mixed_precision, dtype=torch.bfloat16
                ):
                    actions, latent = self.student.forward_with_latent(batch.observations)
                    with torch.no_grad():
                        teacher_latent = self.teacher.latent(batch.observations)
                    imitation = self.loss_fn(actions, batch.privileged_actions)
                    reconstruction = self.loss_fn(latent, teacher_latent)
                loss = loss + imitation + self.reconstruction_coef * reconstruction
                sum_imitation += imitation.item()
                sum_reconstruction += reconstruction.item()
                cnt += 1
                if cnt % self.gradient_length == 0:
                    self.optimizer.zero_grad()
                    loss.backward()
                    if self.is_multi_gpu:
                        self.reduce_parameters()
                    if self.max_grad_norm:
                        nn.utils.clip_grad_norm_(self.student.parameters(), self.max_grad_norm)
                    self.optimizer.step()
                    loss = 0.0

        self.student.update_normalization(self.storage.observations.flatten(0, 1))
        self.storage.clear()
        # "behavior" keeps rsl-rl's name for the imitation loss
        return {"behavior": sum_imitation / cnt, "reconstruction": sum_reconstruction / cnt}

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        from_rl = load_cfg is None and "actor_state_dict" in loaded_dict
        load_iteration = super().load(loaded_dict, load_cfg, strict)
        if from_rl and self.init_student_from_teacher:
            adaptation = loaded_dict.get("adaptation_state_dict")  # a teacher trained with latent adaptation
            self._raw_student.init_from_teacher(self._raw_teacher, adaptation["module"] if adaptation else None)
            if adaptation:
                print("[warp_biped] student memory encoder starts from the teacher's latent-adaptation module",
                      flush=True)
        return load_iteration

    @staticmethod
    def construct_algorithm(obs: TensorDict, env: VecEnv, cfg: dict, device: str) -> StudentDistillation:
        """rsl-rl's construction with a rollout storage of only the groups student and teacher read."""
        with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl's construction below resolves and prints them
            cfg["obs_groups"] = resolve_obs_groups(obs, cfg["obs_groups"], ["student", "teacher"])
        groups = list(dict.fromkeys(g for gs in cfg["obs_groups"].values() for g in gs))
        alg: StudentDistillation = Distillation.construct_algorithm(obs.select(*groups), env, cfg, device)
        alg._stored_groups = groups
        return alg
