"""rsl-rl's observation normalizer with an update that neither waits for the device nor moves its statistics.

rsl-rl's `EmpiricalNormalization.update` builds the batch count with `torch.tensor(n, device=...)` (a blocking
host-to-device copy: on CUDA the host waits for the device's queue) and rebinds `_std` to a new tensor each time
(a captured CUDA graph would keep reading the old one). `InPlaceNormalization.update` does the same arithmetic, in
the same order, with the count filled on the device and every statistic written in place.
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.modules import EmpiricalNormalization


class InPlaceNormalization(EmpiricalNormalization):
    """EmpiricalNormalization whose update writes `_mean`, `_var`, `_std` and `count` in place. Same buffers and
    state dict; an instance of rsl-rl's class becomes one with `adopt`."""

    @torch.jit.unused
    def update(self, x: torch.Tensor) -> None:
        if not self.training:
            return
        if self.until is not None or torch.distributed.is_initialized():
            # rsl-rl's version (its stop test reads the count on the host; all ranks reduce their statistics), with
            # the new standard deviation put back into the old tensor
            std = self._std
            super().update(x)
            if self._std is not std:
                std.copy_(self._std)
                self._std = std
            return
        count_x = torch.full((), x.shape[0], dtype=self.count.dtype, device=self.count.device)
        var_x = torch.var(x, dim=0, unbiased=False, keepdim=True)
        mean_x = torch.mean(x, dim=0, keepdim=True)
        self.count += count_x
        rate = count_x / self.count
        delta_mean = mean_x - self._mean
        self._mean += rate * delta_mean
        self._var += rate * (var_x - self._var + delta_mean * (mean_x - self._mean))
        torch.sqrt(self._var, out=self._std)


def adopt(module: nn.Module) -> int:
    """Every rsl-rl `EmpiricalNormalization` inside `module` becomes an `InPlaceNormalization` (the same object and
    statistics, the update swapped); returns how many did."""
    n = 0
    for m in module.modules():
        if type(m) is EmpiricalNormalization:
            m.__class__ = InPlaceNormalization
            n += 1
    return n
