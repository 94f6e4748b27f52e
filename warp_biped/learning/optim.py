"""Optimizers that step without reading anything on the host, and their checkpoints in plain form.

rsl-rl's PPO sets the adaptive learning rate as a Python float (so the KL behind it is read on the host every
mini-batch), and a plain Adam keeps its step counters on the CPU and reads them with `.item()` every step. Here the
learning rate is a one-element tensor on the parameters' device, which the update writes, and Adam runs its fused
kernels with the step counters beside the parameters (on CPU and CUDA alike); `capturable` lets a CUDA graph
capture the step. Checkpoints are written as a plain Adam writes them, so either update can resume them.
"""

from __future__ import annotations

import torch

FUSABLE = (torch.optim.Adam, torch.optim.AdamW)


def make_device_side(optimizer: torch.optim.Optimizer, lr: torch.Tensor | None, capturable: bool, where: str) -> None:
    """Sets `optimizer` to step on the device alone: fused kernels, step counters on the parameters' device,
    `capturable` as asked and, with `lr` given, that tensor as every group's learning rate (taking the group's
    value first). Idempotent and cheap, so it runs before every update: a state loaded since (a checkpoint's float
    learning rate and CPU counters) is converted then."""
    if type(optimizer) not in FUSABLE:
        raise ValueError(f"{where}: the fused update steps Adam or AdamW, got {type(optimizer).__name__}")
    for group in optimizer.param_groups:
        if lr is not None and group["lr"] is not lr:
            value = group["lr"]
            if isinstance(value, torch.Tensor):
                lr.copy_(value.reshape(lr.shape))
            else:
                lr.fill_(float(value))
            group["lr"] = lr
        group["fused"], group["foreach"], group["capturable"] = True, None, capturable
    for p, state in optimizer.state.items():
        step = state.get("step")
        if step is None:
            continue
        if not isinstance(step, torch.Tensor):
            state["step"] = torch.tensor(float(step), dtype=torch.float32, device=p.device)
        elif step.device != p.device or step.dtype != torch.float32:
            state["step"] = step.to(device=p.device, dtype=torch.float32)


def plain_state_dict(optimizer: torch.optim.Optimizer) -> dict:
    """`optimizer.state_dict()` as rsl-rl's plain Adam writes it: float learning rates, step counters as CPU
    tensors, neither fused nor capturable. Copies what it changes; the optimizer's own state is untouched."""
    sd = optimizer.state_dict()
    groups = []
    for g in sd["param_groups"]:
        lr = g["lr"]
        groups.append({**g, "lr": float(lr) if isinstance(lr, torch.Tensor) else lr, "fused": None,
                       "foreach": None, "capturable": False})
    state = {}
    for k, v in sd["state"].items():
        v = dict(v)
        if isinstance(v.get("step"), torch.Tensor):
            v["step"] = v["step"].detach().to("cpu", torch.float32)
        state[k] = v
    return {"state": state, "param_groups": groups}
