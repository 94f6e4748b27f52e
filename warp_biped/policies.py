"""Load a trained teacher or student from a warp_biped checkpoint, for evaluation, playback and export.

    policy = load_policy("logs/a1_biped/<run>/model_999.pt", device="cpu")
    actions = policy(env.get_observations())      # deterministic (mean) actions, (N, 12)
    policy = load_policy("student")                 # a shipped policy: assets/a1/policies/student_policy.pt

The checkpoint carries its training and env configs (format: warp_biped.checkpoints), so the network is rebuilt
exactly; a checkpoint of another shape or kind is a one-line ValueError (FileNotFoundError for a missing file) that
names the path and says what does not fit.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict

from warp_biped.config import EnvCfg

#: The env's observation groups and their per-env shapes.
OBS_SHAPES = {"policy": (48,), "privileged": (45,), "height_scan": (187,), "amp": (31,), "history": (45, 48)}


def dummy_obs(batch: int = 1, device="cpu") -> TensorDict:
    return TensorDict(
        {k: torch.zeros((batch, *s), device=device) for k, s in OBS_SHAPES.items()}, batch_size=[batch], device=device
    )


class Policy:
    """A deterministic policy: TensorDict of observation groups -> actions."""

    def __init__(self, model: torch.nn.Module, stage: str, env_cfg: EnvCfg, train_cfg: dict, path: str):
        self.model = model.eval()
        self.stage = stage
        self.env_cfg = env_cfg
        self.train_cfg = train_cfg
        self.path = path

    @torch.inference_mode()
    def __call__(self, obs: TensorDict) -> torch.Tensor:
        return self.model(obs, stochastic_output=False)

    def export_module(self) -> torch.nn.Module:
        """A TorchScript-able module with the normalizer and encoders inside (see warp_biped.models)."""
        return self.model.as_jit()


def resolve_checkpoint(path: str | Path, what: str = "checkpoint") -> Path:
    """A file path, or the name of a policy shipped in assets/a1/policies ("teacher", "student")."""
    from warp_biped.paths import POLICIES_DIR

    p = Path(path)
    if p.exists() or p.suffix or len(p.parts) > 1:
        return p  # a path (read_checkpoint names it if it is no checkpoint file)
    shipped = POLICIES_DIR / f"{p.name}_policy.pt"
    if shipped.is_file():
        return shipped
    have = sorted(f.name.removesuffix("_policy.pt") for f in POLICIES_DIR.glob("*_policy.pt"))
    raise FileNotFoundError(f"{what} {str(path)!r}: no such file, and no shipped policy of that name "
                            f"(shipped in {POLICIES_DIR}: {', '.join(have) or 'none'})")


def load_policy(path: str | Path, device: str = "cpu", what: str = "checkpoint") -> Policy:
    """`what` names the path in errors (a CLI passes its flag, "--checkpoint")."""
    from rsl_rl.utils import resolve_class

    from warp_biped import checkpoints
    from warp_biped.learning.rsl_cfg import runner_cfg

    path = resolve_checkpoint(path, what)
    ck = checkpoints.read_checkpoint(path, map_location=device, what=what)
    meta = ck["warp_biped"]
    stage = meta["stage"]  # (read_checkpoint checked it)
    env_cfg, tc = checkpoints.saved_configs(ck, path, what)
    cfg = runner_cfg(tc, env_cfg) if stage == "student" or not tc.amp_enabled else _teacher_cfg_without_clips(tc)
    obs = dummy_obs(1, device)
    if stage in ("teacher", "finetune"):  # RL checkpoints; a finetune's actor is a student model
        groups = {"actor": cfg["obs_groups"]["actor"]}
        cls, kw = resolve_class(dict(cfg["actor"]))
        model = cls(obs, groups, "actor", 12, **kw).to(device)
        state = ck.get("actor_state_dict")
    else:
        groups = {"student": cfg["obs_groups"]["student"]}
        cls, kw = resolve_class(dict(cfg["student"]))
        model = cls(obs, groups, "student", 12, **kw).to(device)
        state = ck.get("student_state_dict")
    if state is None:
        raise ValueError(f"{what} {str(path)!r}: a {stage} checkpoint without its {stage} weights")
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise ValueError(f"{what} {str(path)!r} does not fit a {stage} network: "
                         f"{checkpoints.one_line(e, 300)}") from e
    # a finetuned student reads what a distilled one reads: eval, play and export treat it as a student
    return Policy(model, "student" if stage == "finetune" else stage, env_cfg, meta["train_cfg"], str(path))


def _teacher_cfg_without_clips(tc) -> dict:
    """The actor part of the teacher config does not need the motion clips; avoid requiring them to load."""
    from warp_biped.learning.rsl_cfg import STUDENT_GROUPS, TEACHER_GROUPS, student_model_cfg, teacher_actor_cfg

    if tc.stage == "finetune":
        return {"obs_groups": {"actor": list(STUDENT_GROUPS)}, "actor": student_model_cfg(tc)}
    return {"obs_groups": {"actor": list(TEACHER_GROUPS)}, "actor": teacher_actor_cfg(tc)}
