"""Loss logs kept on the device during an update and read to the host once at its end, and the AMP metrics that
are logged beside rsl-rl's losses rather than among them."""

from __future__ import annotations

import torch

#: prefix of the AMP teacher's metrics that are not losses (discriminator accuracies, style reward and its share):
#: logged as tensorboard tags and console lines of this name, not as rsl-rl's "Loss/<key>" / "Mean <key> loss"
AMP_PREFIX = "AMP/"


def read_logs(logs: dict) -> dict[str, float]:
    """`logs` with every tensor entry replaced by its float, all of a device's entries read in one copy (a read per
    entry would wait for the device once per entry). Other entries pass as they are; the order is kept."""
    by_device: dict[torch.device, list[str]] = {}
    for key, value in logs.items():
        if isinstance(value, torch.Tensor):
            by_device.setdefault(value.device, []).append(key)
    out = dict(logs)
    for keys in by_device.values():
        values = torch.stack([logs[k].detach().reshape(()).float() for k in keys]).tolist()
        out.update(zip(keys, values))
    return out


def step_log(extras: dict) -> dict:
    """The dict of one env step's extras that rsl-rl's Logger keeps until the iteration's log: extras["episode"] if
    the env gives it, else extras["log"] (created when missing). rsl-rl writes each of its keys that holds a "/"
    under that very name, to tensorboard and to the console, averaged over the iteration's steps that carry it."""
    if "episode" in extras:
        return extras["episode"]
    return extras.setdefault("log", {})


def route_metrics(logs: dict, target: dict | None, prefix: str = AMP_PREFIX) -> tuple[dict, dict]:
    """(losses, metrics): `logs` split by whether a key starts with `prefix`; the metrics also go into `target` (a
    `step_log` of the rollout's last step, which the runner's Logger reads after the update), so they reach the
    training log by name in the same iteration. rsl-rl's runner logs an algorithm's update() output as losses and
    gives it no other channel."""
    metrics = {k: v for k, v in logs.items() if k.startswith(prefix)}
    losses = {k: v for k, v in logs.items() if not k.startswith(prefix)}
    if target is not None:
        target.update(metrics)
    return losses, metrics
