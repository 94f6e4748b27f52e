"""Loss logs kept on the device during an update and read to the host once at its end."""

from __future__ import annotations

import torch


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
