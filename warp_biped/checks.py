"""Value checks shared by the config dataclasses (EnvCfg, SimCfg, TerrainCfg, TrainCfg).

Each raises a ValueError that names the field (`where`) and the bad value, so `--set env.noise.lin_vel=nan` fails
before anything is built instead of surfacing as NaN observations a rollout later."""

from __future__ import annotations

import dataclasses
import math

import numpy as np


def is_number(v) -> bool:
    """A real number that is not a bool (True would pass as 1)."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _bounds_text(low, high, low_open: bool, high_open: bool) -> str:
    if low is not None and high is not None:
        return f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    if low is not None:
        return f"{'>' if low_open else '>='} {low:g}"
    if high is not None:
        return f"{'<' if high_open else '<='} {high:g}"
    return ""


def check_number(value, where: str, low=None, high=None, *, low_open: bool = False, high_open: bool = False,
                 integer: bool = False, allow_none: bool = False) -> None:
    """A finite number (an integer where `integer`) within the given bounds; None passes where `allow_none`."""
    if value is None and allow_none:
        return
    ok = is_number(value) and math.isfinite(value) and (not integer or isinstance(value, (int, np.integer)))
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        kind = "an integer" if integer else "a finite number"
        bounds = _bounds_text(low, high, low_open, high_open)
        none = " or None" if allow_none else ""
        raise ValueError(f"{where} must be {kind}{' ' + bounds if bounds else ''}{none}, got {value!r}")


def check_range(pair, where: str, low=None, high=None, *, low_open: bool = False) -> None:
    """A (lo, hi) pair of finite numbers with lo <= hi, both within the given bounds."""
    if not (isinstance(pair, (tuple, list)) and len(pair) == 2 and all(is_number(v) and math.isfinite(v)
                                                                       for v in pair)):
        raise ValueError(f"{where} must be a (low, high) pair of finite numbers, got {pair!r}")
    if pair[0] > pair[1]:
        raise ValueError(f"{where} range must be (low, high) with low <= high, got {pair!r}")
    for v in pair:
        check_number(v, f"{where} bounds", low, high, low_open=low_open)


def check_positive_ints(values, where: str) -> None:
    """A non-empty sequence of positive integers (layer widths)."""
    if not (isinstance(values, (tuple, list)) and values
            and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0 for v in values)):
        raise ValueError(f"{where} must be a non-empty list of positive integers, got {values!r}")


def check_all_finite(obj, where: str) -> None:
    """Every number in dataclass `obj`, its nested dataclasses and its tuples is finite (NaN and inf are refused
    wherever they appear; fields that need bounds check them on their own)."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        name = f"{where}.{f.name}"
        if dataclasses.is_dataclass(v):
            check_all_finite(v, name)
        elif is_number(v) and not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
        elif isinstance(v, (tuple, list)) and any(is_number(x) and not math.isfinite(x) for x in v):
            raise ValueError(f"{name} must hold finite numbers, got {v!r}")


def check_device(device, flag: str = "--device") -> None:
    """'cpu', 'cuda' or 'cuda:<i>' that this machine has, for torch (the policy, PPO) as for Warp (the env): a
    ValueError naming `flag` and the value otherwise, before anything loads (a missing GPU used to surface as a
    checkpoint that "could not be read" or as Warp's "Invalid device identifier")."""
    import torch

    if not isinstance(device, str) or not (device in ("cpu", "cuda") or device.startswith("cuda:")):
        raise ValueError(f"{flag} must be cpu, cuda or cuda:<index>, got {device!r}")
    if device == "cpu":
        return
    index = device.partition(":")[2] or "0"
    if not index.isdigit():
        raise ValueError(f"{flag} must be cpu, cuda or cuda:<index>, got {device!r}")
    if not torch.cuda.is_available():
        raise ValueError(f"{flag} {device}: torch sees no CUDA device on this machine; use {flag} cpu")
    count = torch.cuda.device_count()
    if int(index) >= count:
        raise ValueError(f"{flag} {device}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}")
    import warp as wp

    wp.init()
    if not wp.is_cuda_available():
        raise ValueError(f"{flag} {device}: torch sees CUDA but Warp found no CUDA driver; use {flag} cpu")
