"""Evaluation plots (PNG, matplotlib Agg): the paper's Fig. 3 (base v_x and yaw-rate tracking, push marked) and
Fig. 4 (rear-left / rear-right foot Fz, each policy step's mean over its physics substeps). Input: trace dicts
from `warp_biped.evaluation.rollouts.record_traces`."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: no display on the eval machines
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from warp_biped.evaluation import metrics  # noqa: E402


def shown_robot(tr: dict) -> int:
    """The robot to draw: the first that lived longest (a fall truncates its curve)."""
    return int(np.argmax(tr["alive"].sum(0)))


def _alive_part(tr: dict, key: str, i: int):
    a = tr["alive"][:, i].astype(bool)
    return tr["t"][a], tr[key][a, i]


def _mark_push(ax, tr: dict) -> None:
    if tr.get("push") is not None:
        t0, t1 = tr["push"]
        ax.axvspan(t0, t1, color="tab:red", alpha=0.3, label="push")


def plot_velocity_tracking(traces: list[dict], path: str | Path) -> Path:
    """Fig. 3: one column per terrain; rows: base v_x vs command, base yaw rate vs command."""
    fig, axes = plt.subplots(2, len(traces), figsize=(5 * len(traces), 6), squeeze=False, sharex="col")
    for c, tr in enumerate(traces):
        i = shown_robot(tr)
        rows = (("vx", "vx_cmd", "v_x [m/s]"), ("yaw_rate", "yaw_cmd", "yaw rate [rad/s]"))
        for r, (key, cmd, label) in enumerate(rows):
            ax = axes[r, c]
            t, v = _alive_part(tr, key, i)
            ax.plot(t, v, lw=1.0, label="measured")
            ax.plot(*_alive_part(tr, cmd, i), "k--", lw=1.0, label="command")  # after a fall: resampled, not ours
            _mark_push(ax, tr)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(f"{metrics.TERRAIN_LABELS.get(tr['terrain'], tr['terrain'])} (robot {i})")
        axes[-1, c].set_xlabel("t [s]")
    axes[0, 0].legend(loc="lower right", fontsize=8)
    return _save(fig, path)


def asymmetry(tr: dict) -> dict:
    """metrics.force_asymmetry of the shown robot over its alive steps."""
    i = shown_robot(tr)
    a = tr["alive"][:, i].astype(bool)
    return metrics.force_asymmetry(torch.as_tensor(tr["fz_rl"][a, i]), torch.as_tensor(tr["fz_rr"][a, i]))


def plot_contact_forces(traces: list[dict], path: str | Path) -> Path:
    """Fig. 4: rear-left and rear-right foot Fz over time, one row per terrain, asymmetry in the title."""
    fig, axes = plt.subplots(len(traces), 1, figsize=(10, 3 * len(traces)), squeeze=False)
    for r, tr in enumerate(traces):
        ax = axes[r, 0]
        i = shown_robot(tr)
        for key, label in (("fz_rl", "RL"), ("fz_rr", "RR")):
            t, f = _alive_part(tr, key, i)
            ax.plot(t, f, lw=0.9, label=f"{label} F_z")
        _mark_push(ax, tr)
        a = asymmetry(tr)
        ax.set_title(f"{metrics.TERRAIN_LABELS.get(tr['terrain'], tr['terrain'])}: mean F_z RL {a['mean_fz_rl']:.1f} N,"
                     f" RR {a['mean_fz_rr']:.1f} N, asymmetry {a['asymmetry_pct']:+.1f} %")
        ax.set_ylabel("F_z [N]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, path)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
