"""Evaluation metrics (the paper's Table II made precise, see docs/design.md, "Evaluation") and the paper's
reference numbers.

Definitions, per (terrain, commanded forward speed v*) cell of N robots run for a fixed horizon:
  Succ % = 100 x (robots with no termination within the horizon) / N. A time-out is not a failure.
  Acc %  = max(0, 100 x (1 - e / v*)), e = mean over robots of each robot's mean |v_x - v*| over the policy steps
           it was alive (the step it terminated on is excluded: its state is already the reset one). Each robot
           weighs the same, however long it lived; robots that never lived a step do not enter e.
v_x is the base forward velocity in the biped frame (`BipedEnv.base_lin_vel[:, 0]`).
"""

from __future__ import annotations

import math

import torch

from warp_biped.kernels.terminations import CAUSE_NAMES

#: Column order and labels of the paper's Table II; keys are `EnvCfg.terrain` names ("slope"/"stairs" mix up/down).
TABLE_TERRAINS = ("uniform", "wave", "stepping_stones", "slope", "stairs", "obstacles")
TERRAIN_LABELS = {
    "uniform": "Uniform",
    "wave": "Wave",
    "stepping_stones": "Stepping Stones",
    "slope": "Sloped",
    "stairs": "Stairs",
    "obstacles": "Obstacles",
    "plane": "Plane",  # MuJoCo's ground plane
    "flat": "Flat tile",  # a flat tile of the terrain mesh
}
TABLE_SPEEDS = (0.5, 1.0, 1.5, 2.0)

#: REFERENCE DATA, not our results: the paper's Table II (Isaac Gym, 500 robots, their terrain difficulties),
#: as printed: PAPER_TABLE_II[terrain][speed] = (Acc %, Succ %).
PAPER_TABLE_II: dict[str, dict[float, tuple[float, float]]] = {
    "uniform": {0.5: (82.76, 92.3), 1.0: (81.29, 90.0), 1.5: (76.60, 86.96), 2.0: (63.73, 79.55)},
    "wave": {0.5: (80.84, 91.76), 1.0: (79.64, 91.59), 1.5: (77.19, 85.06), 2.0: (66.28, 84.22)},
    "stepping_stones": {0.5: (80.06, 91.6), 1.0: (77.73, 90.01), 1.5: (73.46, 88.73), 2.0: (64.69, 78.55)},
    "slope": {0.5: (81.37, 84.21), 1.0: (80.01, 82.14), 1.5: (78.43, 79.5), 2.0: (64.68, 76.23)},
    "stairs": {0.5: (77.67, 90.09), 1.0: (71.57, 86.14), 1.5: (64.57, 84.91), 2.0: (53.38, 81.53)},
    "obstacles": {0.5: (80.88, 89.55), 1.0: (73.51, 86.59), 1.5: (71.47, 84.55), 2.0: (61.52, 78.1)},
}


def paper_value(terrain: str, speed: float, which: str) -> float | None:
    """The paper's Acc ("acc") or Succ ("succ") for a cell, None where the paper has no such cell."""
    row = PAPER_TABLE_II.get(terrain, {})
    for v, pair in row.items():
        if math.isclose(v, speed):
            return pair[0 if which == "acc" else 1]
    return None


def accuracy(mean_abs_err: float, v_cmd: float) -> float:
    """Acc % from the mean |v_x - v*| and v* (> 0), floored at 0."""
    if not v_cmd > 0:
        raise ValueError(f"accuracy: the commanded speed must be > 0, got {v_cmd}")
    return max(0.0, 100.0 * (1.0 - mean_abs_err / v_cmd))


class TrackingRecorder:
    """Per-robot accumulators over a rollout, fed once per policy step (all on the env's device, no host sync).

    `update(v_x, v_cmd, terminated, cause)` after each `env.step`: `terminated` (N,) marks robots whose episode
    ended by termination in that step; their v_x is not counted (it belongs to the reset state) and they stay dead.
    `cause` (N,), optional, the env's `termination_cause` bits, is kept per robot for `summary`'s "falls_by".
    `touching` (N, B) bool, optional, the bodies in forbidden contact, is kept per robot at its fall for "falls_by_body"
    (counts per name of `body_names`; one fall can count under several bodies). `ground_rise` (N,), optional, the
    ground's rise [m] across a robot along its walking direction where the step began (eval: the height scan's
    h(+0.3 m) - h(-0.3 m)), is kept at its fall for "falls_by_ground": ascending / descending where it rises or
    falls by more than RISE_M, else level (given on every update or never). `rear_fz` (N, 2), optional, the rear-left
    and rear-right foot's vertical force of the step [N] (eval: the Simulator's per-step mean), is summed over the
    robots' alive steps for `summary`'s rear-foot force asymmetry (given on every update or never)."""

    #: ground rise [m] over the 0.6 m across a robot beyond which a fall counts as ascending or descending
    RISE_M = 0.02

    def __init__(self, num_envs: int, device="cpu", body_names: tuple[str, ...] = ()):
        self.alive = torch.ones(num_envs, dtype=torch.bool, device=device)
        self.err_sum = torch.zeros(num_envs, dtype=torch.float64, device=device)
        self.alive_steps = torch.zeros(num_envs, dtype=torch.long, device=device)
        #: step index (1-based) of each robot's termination, 0 = survived so far
        self.fall_step = torch.zeros(num_envs, dtype=torch.long, device=device)
        #: termination-cause bits at each robot's fall (0 = survived, or no cause given)
        self.fall_cause = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.body_names = tuple(body_names)
        #: bodies in forbidden contact at each robot's fall
        self.fall_touch = torch.zeros(num_envs, len(self.body_names), dtype=torch.bool, device=device)
        #: ground rise under each robot at the start of the step it fell in (NaN until it falls, or none given)
        self.fall_rise = torch.full((num_envs,), float("nan"), device=device)
        self.has_rise = None  # set by the first update: whether ground_rise is recorded
        #: rear-left, rear-right foot F_z summed over each robot's alive steps [N]
        self.fz_sum = torch.zeros(num_envs, 2, dtype=torch.float64, device=device)
        self.has_fz = None  # set by the first update: whether rear_fz is recorded
        self.steps = 0

    def update(
        self,
        v_x: torch.Tensor,
        v_cmd: torch.Tensor,
        terminated: torch.Tensor,
        cause: torch.Tensor | None = None,
        touching: torch.Tensor | None = None,
        ground_rise: torch.Tensor | None = None,
        rear_fz: torch.Tensor | None = None,
    ) -> None:
        if self.has_rise is None:
            self.has_rise = ground_rise is not None
        elif self.has_rise != (ground_rise is not None):
            raise ValueError("ground_rise must be given on every update or on none")
        if self.has_fz is None:
            self.has_fz = rear_fz is not None
        elif self.has_fz != (rear_fz is not None):
            raise ValueError("rear_fz must be given on every update or on none")
        if rear_fz is not None and tuple(rear_fz.shape) != tuple(self.fz_sum.shape):
            raise ValueError(f"rear_fz must be {tuple(self.fz_sum.shape)} (robots x [RL, RR]), "
                             f"got {tuple(rear_fz.shape)}")
        self.steps += 1
        died = self.alive & terminated.bool()
        self.fall_step[died] = self.steps
        if cause is not None:
            self.fall_cause = torch.where(died, cause.long(), self.fall_cause)
        if touching is not None:
            if touching.shape != self.fall_touch.shape:
                raise ValueError(f"touching must be {tuple(self.fall_touch.shape)} (robots x body_names), "
                                 f"got {tuple(touching.shape)}")
            self.fall_touch = torch.where(died[:, None], touching.bool(), self.fall_touch)
        if ground_rise is not None:
            self.fall_rise = torch.where(died, ground_rise.to(self.fall_rise.dtype), self.fall_rise)
        self.alive &= ~died
        a = self.alive
        self.err_sum += torch.where(a, (v_x.double() - v_cmd.double()).abs(), torch.zeros_like(self.err_sum))
        self.alive_steps += a.long()
        if rear_fz is not None:  # the step a robot fell in is its reset state's: not counted, as for v_x
            self.fz_sum += torch.where(a[:, None], rear_fz.double(), torch.zeros_like(self.fz_sum))

    def summary(self, ids: torch.Tensor | slice, v_cmd: float, dt: float) -> dict:
        """Metrics of the robots `ids` (one cell, commanded speed v_cmd)."""
        alive = self.alive[ids]
        steps = self.alive_steps[ids]
        lived = steps > 0
        n = int(alive.numel())
        per_robot = self.err_sum[ids][lived] / steps[lived].double()
        e = float(per_robot.mean()) if per_robot.numel() else float("nan")
        falls = self.fall_step[ids][~alive].double() * dt
        return {
            "speed": float(v_cmd),
            "num_robots": n,
            "num_success": int(alive.sum()),
            "succ": 100.0 * float(alive.sum()) / max(n, 1),
            "acc": accuracy(e, v_cmd) if per_robot.numel() else 0.0,
            "mean_abs_err": e,
            "num_with_alive_time": int(lived.sum()),
            "mean_alive_s": float(steps.double().mean()) * dt if n else 0.0,
            "mean_fall_time_s": float(falls.mean()) if falls.numel() else None,
            **self.fall_counts(ids, ~alive),
            **(self.fz_summary(ids) if self.has_fz else {}),
            "horizon_s": self.steps * dt,
        }

    def fz_summary(self, ids: torch.Tensor | slice) -> dict:
        """`force_asymmetry` of the robots `ids` over all their alive steps (robot-steps pooled): mean_fz_rl,
        mean_fz_rr [N], asymmetry_pct; NaN where no robot lived a step."""
        steps = float(self.alive_steps[ids].sum())
        if not steps:
            return {"mean_fz_rl": float("nan"), "mean_fz_rr": float("nan"), "asymmetry_pct": float("nan")}
        left, right = (self.fz_sum[ids].sum(0) / steps).tolist()
        return asymmetry_of_means(left, right)

    def fall_counts(self, ids: torch.Tensor | slice, fell: torch.Tensor) -> dict:
        """Among the robots `ids`, those with `fell` (bool, same length): falls per termination cause ("falls_by";
        one fall can count under several causes) and contact falls per body that touched ("falls_by_body"; only
        bodies that did; empty without body_names) and, where ground rises were recorded, falls by the ground under
        the robot ("falls_by_ground": ascending, descending, level)."""
        causes = self.fall_cause[ids][fell]
        out = {
            "falls_by": {name: int(((causes & bit) != 0).sum()) for bit, name in CAUSE_NAMES.items()},
            "falls_by_body": {
                name: k for name, k in zip(self.body_names, self.fall_touch[ids][fell].sum(0).tolist()) if k
            },
        }
        if self.has_rise:
            rise = self.fall_rise[ids][fell]
            up, down = int((rise > self.RISE_M).sum()), int((rise < -self.RISE_M).sum())
            out["falls_by_ground"] = {"ascending": up, "descending": down, "level": int(rise.numel()) - up - down}
        return out


def push_summary(alive_at_push: torch.Tensor, fell_after: torch.Tensor, peak_dev: torch.Tensor) -> dict:
    """Push-test metrics. alive_at_push (N,) robots standing when the push began; fell_after (N,) of those, the
    ones terminated within the recovery window; peak_dev (N,) max |v_x(t) - v_x before the push| while alive in
    the window [m/s]."""
    pushed = alive_at_push.bool()
    rec = pushed & ~fell_after.bool()
    n = int(pushed.sum())
    dev = peak_dev[pushed].double()
    dev_rec = peak_dev[rec].double()
    return {
        "num_robots": int(pushed.numel()),
        "num_pushed": n,
        "num_fell_before_push": int((~pushed).sum()),
        "num_recovered": int(rec.sum()),
        "recovery_rate": 100.0 * int(rec.sum()) / n if n else None,  #: of the robots standing at the push
        "recovered_of_all": 100.0 * int(rec.sum()) / max(int(pushed.numel()), 1),  #: a fall before it counts as failed
        "peak_dev_mean": float(dev.mean()) if n else None,
        "peak_dev_max": float(dev.max()) if n else None,
        "peak_dev_mean_recovered": float(dev_rec.mean()) if dev_rec.numel() else None,
    }


def force_asymmetry(fz_left: torch.Tensor, fz_right: torch.Tensor) -> dict:
    """Mean vertical force of the rear-left and rear-right foot and their asymmetry
    100 x (L - R) / ((L + R) / 2) (0 = symmetric)."""
    return asymmetry_of_means(float(fz_left.double().mean()), float(fz_right.double().mean()))


def asymmetry_of_means(left: float, right: float) -> dict:
    """`force_asymmetry` from the two mean forces [N]."""
    mid = 0.5 * (left + right)
    return {"mean_fz_rl": left, "mean_fz_rr": right, "asymmetry_pct": 100.0 * (left - right) / mid if mid else 0.0}


def _fmt(v, nd=2) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def _signed(v, nd=1) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:+.{nd}f}"


def markdown_table(cells: dict[str, dict[float, dict]], reference: bool = True) -> str:
    """The paper's layout: rows speed x {Acc, Succ}, columns terrains; with `reference`, each entry reads
    "ours (paper)". cells[terrain][speed] = a `TrackingRecorder.summary` dict. Where cells carry the rear-foot
    force asymmetry (`TrackingRecorder.fz_summary`), a third row per speed gives it (ours only: the paper has
    no such table)."""
    terrains = list(cells)
    speeds = sorted({s for t in terrains for s in cells[t]})
    head = "| Speed | Metric | " + " | ".join(TERRAIN_LABELS.get(t, t) for t in terrains) + " |"
    lines = [head, "|" + "---|" * (len(terrains) + 2)]
    asym = any("asymmetry_pct" in c for t in terrains for c in cells[t].values())
    for s in speeds:
        for key, label in (("acc", "Acc (%)"), ("succ", "Succ (%)")):
            row = []
            for t in terrains:
                c = cells[t].get(s)
                ours = _fmt(c[key]) if c else "–"
                if reference:
                    ours += f" ({_fmt(paper_value(t, s, key))})"
                row.append(ours)
            lines.append(f"| {s:g} m/s | {label} | " + " | ".join(row) + " |")
        if asym:
            row = [_signed(cells[t][s].get("asymmetry_pct")) if s in cells[t] else "–" for t in terrains]
            lines.append(f"| {s:g} m/s | F_z RL-RR (%) | " + " | ".join(row) + " |")
    if reference:
        lines.append("")
        lines.append("Entries: ours (paper's Table II, Isaac Gym; reference only, different simulator and terrains).")
    if asym:
        lines.append("")
        lines.append("F_z RL-RR: rear-left vs rear-right foot vertical force, 100 x (L - R) / ((L + R) / 2), from the "
                     "per-step mean forces over every robot's alive steps.")
    return "\n".join(lines)
