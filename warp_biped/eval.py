"""Evaluation: the paper's Table II (Succ/Acc per terrain x speed), the push test and the Fig. 3/4 traces.

    python -m warp_biped.eval --checkpoint runs/x/model.pt [--device cuda:0] [--num_envs 256] [--seconds 20]
        [--out eval_out] [--terrains uniform,wave] [--speeds 0.5,1.0] [--parts table,push,plots]
        [--set env.height_walls=true ...]

Protocol (fixed, written into results.json):
  * one env per terrain, every tile at `difficulty` (default 0.5), seed 0; the env's robots are split into one
    block of `num_envs` per speed, each block with its own fixed command (v*, 0, 0) for the whole horizon;
  * robots face +x (no random yaw) and start at the centres of the first `start_rows` tiles of the middle column of
    a grid that reaches speed x horizon ahead and to both sides (rows run along +x), so they walk on the terrain the
    whole time, even when their heading drifts;
  * the yaw-rate command holds each robot's heading at +x: 0.5 x (0 - heading), clipped to the training range
    (`heading_gain`; legged_gym's heading commands), so robots do not drift off the side of the strip;
  * the env config is the checkpoint's training one (Policy.env_cfg; EnvCfg() if it has none) with these changes:
  * observation noise OFF (NoiseCfg: "enabled=False for evaluation"); property randomization ON with the
    training ranges (the paper's Table I: masses, payload, friction, restitution, gains); the random velocity
    kicks and force pushes of training OFF (the push test is the scheduled disturbance); initial-state noise as in
    training;
  * the episode limit is set past the horizon, so only terminations end a robot's run;
  * Newton's contacts are found every substep (`collide_interval` 1), whatever the training used: reusing them
    (`--set env.collide_interval=2`) is a training speed knob, not the physics a policy is judged on; likewise every
    robot shape collides with the ground (`terrain_contacts` "all"), whatever the training used.
  Metric definitions: `warp_biped.metrics`. Contact forces are the Simulator's per-step ones (its class docstring):
  falls by body read each body's peak over the step's substeps, as the termination does; the rear-foot force
  asymmetry of each cell (a row of table.md) and the Fig. 4 traces read the mean over the substeps.
Push test: 100 N along world +x for 0.1 s at t = 2 s, at 1.0 m/s, on flat ground (the MuJoCo plane,
terrain "plane") and uniform terrain (the mesh); a robot recovers if it is not terminated within the following 5 s.
A teacher's privileged observation reports the push as the env does (`push_in_privileged`); its falls after the push
are counted by cause and body.
Terrain "flat" is a flat tile of the terrain mesh instead; both grounds' contacts come from Newton's collision
pipeline (SimCfg.plane_contacts).
Plots: see `warp_biped.plots`.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from warp_biped import metrics
from warp_biped.checks import check_device, check_number
from warp_biped.config import EnvCfg, check_terrains
from warp_biped.robot import BODY_NAMES, RL_CALF, RL_FOOT, RR_CALF, RR_FOOT
from warp_biped.terrains.grid import check_difficulty


@dataclass
class EvalCfg:
    device: str = "cpu"
    num_envs: int | None = None  #: robots per cell; None: 256 on CUDA, 16 on the CPU
    seconds: float = 20.0  #: horizon (the paper's 1000 steps at 50 Hz)
    terrains: tuple[str, ...] = metrics.TABLE_TERRAINS
    speeds: tuple[float, ...] = metrics.TABLE_SPEEDS
    difficulty: float = 0.5
    seed: int = 0
    noise: bool = False
    randomization: bool = True
    kicks: bool = False
    start_rows: int = 2  #: robots start spread over this many tiles (terrain variety), all facing +x
    margin_m: float = 4.0  #: spare terrain beyond where the fastest robot would get
    #: yaw-rate command = gain x (0 - heading), clipped to the training yaw range, every step (legged_gym's heading
    #: commands), against a drifting heading (a GPU teacher turned ~0.7 rad in 9 s at yaw command 0; it follows
    #: yaw commands loosely, so the grid is also wide enough for drift). 0 turns it off (yaw command 0).
    heading_gain: float = 0.5
    #: substeps between collision passes (EnvCfg.collide_interval) in every eval env; None keeps the checkpoint's
    collide_interval: int | None = 1
    #: which robot shapes collide with the ground (EnvCfg.terrain_contacts) in every eval env
    terrain_contacts: str = "all"
    # push test
    push_terrains: tuple[str, ...] = ("plane", "uniform")
    push_speed: float = 1.0
    push_force: float = 100.0
    push_duration: float = 0.1
    push_time: float = 2.0
    recover_s: float = 5.0
    pre_push_window_s: float = 0.5  #: v_x before the push = its mean over this window
    #: the teacher's privileged observation reports the test push (external force and point), as the env does.
    #: False shows it zeros there instead: what a teacher trained without force pushes
    #: (EnvCfg.randomization.push_force) saw all through training, where a push of 100 N reads as an input never seen
    push_in_privileged: bool = True
    # plots (Fig. 3 / Fig. 4)
    plot_terrains: tuple[str, ...] = ("uniform", "obstacles")
    plot_envs: int = 4
    plot_seconds: float = 8.0

    def validate(self, prefix: str = "EvalCfg.") -> None:
        """A ValueError naming the field (`prefix` + name: the CLI passes "--") and the bad value."""
        check_number(self.num_envs, f"{prefix}num_envs", 1, integer=True, allow_none=True)
        check_number(self.seed, f"{prefix}seed", 0, integer=True)
        check_difficulty(self.difficulty, f"{prefix}difficulty")
        for name in ("seconds", "push_duration", "recover_s", "pre_push_window_s", "plot_seconds"):
            check_number(getattr(self, name), f"{prefix}{name}", 0, low_open=True)
        for name in ("push_force", "push_time", "margin_m", "heading_gain", "push_speed"):
            check_number(getattr(self, name), f"{prefix}{name}", 0)
        for name in ("start_rows", "plot_envs"):
            check_number(getattr(self, name), f"{prefix}{name}", 1, integer=True)
        check_number(self.collide_interval, f"{prefix}collide_interval", 1, integer=True, allow_none=True)
        if self.terrain_contacts not in ("all", "feet"):
            raise ValueError(f"{prefix}terrain_contacts must be 'all' or 'feet', got {self.terrain_contacts!r}")
        if not self.speeds:
            raise ValueError(f"{prefix}speeds must name at least one speed")
        for v in self.speeds:
            check_number(v, f"{prefix}speeds entry", 0, low_open=True)  # Acc is relative to it
        for name in ("terrains", "push_terrains", "plot_terrains"):
            check_terrains(getattr(self, name), f"{prefix}{name}")

    def robots_per_cell(self) -> int:
        if self.num_envs is not None:
            return int(self.num_envs)
        return 256 if self.device.startswith("cuda") else 16


# ---------------------------------------------------------------------------------------------------- env setup
def make_eval_env(terrain: str, num_envs: int, horizon_s: float, max_speed: float, cfg: EvalCfg,
                  base: EnvCfg | None = None):
    """A BipedEnv for evaluation on one terrain (see the module docstring for the protocol)."""
    from warp_biped.env import BipedEnv

    base = base or EnvCfg()
    rows = cols = 1
    if terrain != "plane":
        tile = base.terrain_tile_size
        reach = max_speed * horizon_s + cfg.margin_m
        # the last starting robot sits at the centre of row start_rows - 1 and must not run off the far end
        rows = max(1, math.ceil(cfg.start_rows - 0.5 + reach / tile))
        # robots start in the middle column; one whose heading drifts (policies track yaw commands loosely) must not
        # walk off the side either: a one-column strip lost 12 of 32 fast walkers off its edge on flat ground
        cols = 2 * math.ceil(max(reach / tile - 0.5, 0.0)) + 1
    env_cfg = dataclasses.replace(
        base,
        num_envs=num_envs,
        device=cfg.device,
        seed=cfg.seed,
        terrain=terrain,
        terrain_difficulty=cfg.difficulty,
        terrain_curriculum=False,
        terrain_rows=rows,
        terrain_cols=cols,
        episode_length_s=horizon_s + 10.0,  # no time-outs inside the horizon
        # commands are set per env after reset; never resampled inside the horizon
        commands=dataclasses.replace(base.commands, fixed=None, resampling_time=max(1e4, 10 * horizon_s)),
        noise=dataclasses.replace(base.noise, enabled=cfg.noise),
        randomization=dataclasses.replace(
            base.randomization,
            enabled=cfg.randomization,
            push_vel_xy=base.randomization.push_vel_xy if cfg.kicks else 0.0,
            push_force=base.randomization.push_force if cfg.kicks else (0.0, 0.0),
        ),
        # every robot starts from the biped pose (no reference-state init), facing +x
        init=dataclasses.replace(base.init, random_yaw=False, reference_state_init=0.0),
        collide_interval=base.collide_interval if cfg.collide_interval is None else cfg.collide_interval,
        terrain_contacts=cfg.terrain_contacts,
    )
    env = BipedEnv(env_cfg)
    if env.terrain is not None:
        # single-type scenes spread robots over all rows; evaluation wants them on the first rows only, with room
        # ahead (origins_wp is a zero-copy view of this tensor, so the next reset uses it)
        tiles = env.terrain.curriculum.tile_origins
        start = torch.arange(num_envs, device=tiles.device) % min(cfg.start_rows, tiles.shape[0])
        env.terrain.curriculum.levels[:] = start
        env.terrain._origins[:] = tiles[start, tiles.shape[1] // 2]
    return env


def block_commands(num_envs_per_block: int, speeds, device) -> torch.Tensor:
    """(B * n, 3) commands: block b has (speeds[b], 0, 0)."""
    v = torch.tensor([float(s) for s in speeds], dtype=torch.float32, device=device)
    cmd = torch.zeros(len(speeds) * num_envs_per_block, 3, device=device)
    cmd[:, 0] = v.repeat_interleave(num_envs_per_block)
    return cmd


def biped_heading(root_quat: torch.Tensor) -> torch.Tensor:
    """(N,) yaw [rad] of the biped frame's forward axis in the world: the trunk's -z axis (its belly, forward in the
    biped stance), from (N, 4) trunk quaternions xyzw."""
    u, w = root_quat[:, :3], root_quat[:, 3:4]
    v = torch.zeros_like(u)
    v[:, 2] = -1.0
    t = 2.0 * torch.cross(u, v, dim=1)
    f = v + w * t + torch.cross(u, t, dim=1)
    return torch.atan2(f[:, 1], f[:, 0])


def hold_heading(env, commands: torch.Tensor, cfg: EvalCfg) -> None:
    """Steers every robot back to heading 0 (+x) through its yaw-rate command (EvalCfg.heading_gain)."""
    if cfg.heading_gain <= 0.0:
        return
    lo, hi = env.cfg.commands.ang_vel_yaw
    err = -biped_heading(env.sim.root_pose[:, 3:7])
    err = torch.atan2(torch.sin(err), torch.cos(err))
    commands[:, 2] = torch.clamp(cfg.heading_gain * err, lo, hi)
    env.set_commands(commands)


def start(env, commands: torch.Tensor):
    """Resets every robot and gives it `commands`, so that the first observation (and the history it fills)
    already carries them: reset() samples commands itself, so they are set after it and the observations are
    recomputed as a reset does (reset mask up, so the history is refilled rather than shifted)."""
    env.reset()
    env.set_commands(commands)
    env.reset_buf.fill_(True)
    env._compute_observations()  # no public "recompute observations" on BipedEnv yet
    env.reset_buf.fill_(False)
    return env.get_observations()


def forbidden_contacts(env):
    """(names, fn): the bodies whose contact ends an episode (all but the rear feet) and a function returning which
    of them touched in the last step, (N, len(names)) bool, from each body's peak force over the step's substeps
    (what the termination kernel reads) and the termination threshold."""
    import warp as wp

    keep = [i for i, b in enumerate(BODY_NAMES) if b not in ("RR_foot", "RL_foot")]
    forces = wp.to_torch(env.sim.contact_force_peak_wp).view(env.num_envs, len(BODY_NAMES), 3)
    idx = torch.tensor(keep, device=forces.device)
    # each body's own threshold, as the termination kernel applies them (the rear calves may have their own)
    term = env.cfg.termination
    calf = term.contact_force if term.rear_calf_force is None else term.rear_calf_force
    thr = torch.tensor([calf if i in (RR_CALF, RL_CALF) else term.contact_force for i in keep], device=forces.device)
    return tuple(BODY_NAMES[i] for i in keep), lambda: forces.index_select(1, idx).norm(dim=-1) > thr


def _push_entries() -> slice:
    """The privileged observation's external force and its point (adjacent in PRIVILEGED_LAYOUT)."""
    from warp_biped.kernels.observations import PRIVILEGED_LAYOUT

    lay = {name: (i, k) for name, i, k in PRIVILEGED_LAYOUT}
    return slice(lay["external_force"][0], sum(lay["external_force_point"]))


def _push_hidden(obs, cfg: EvalCfg):
    """obs for the policy: as is, or with the privileged external force and its point zeroed
    (cfg.push_in_privileged False); the env's buffers are not touched."""
    if cfg.push_in_privileged or "privileged" not in obs.keys():
        return obs
    priv = obs["privileged"].clone()
    priv[:, _PUSH_ENTRIES] = 0.0
    obs = obs.copy()  # shallow: only the privileged group is replaced
    obs["privileged"] = priv
    return obs


_PUSH_ENTRIES = _push_entries()


def _scan_index(x: float, y: float) -> int:
    from warp_biped.kernels.heights import scan_points_xy

    pts = scan_points_xy()
    k = int(((pts[:, 0] - x) ** 2 + (pts[:, 1] - y) ** 2).argmin())
    if abs(pts[k, 0] - x) > 1e-4 or abs(pts[k, 1] - y) > 1e-4:
        raise RuntimeError(f"the height scan has no point at ({x}, {y})")
    return k


#: height-scan points 0.3 m behind and ahead of the base on its heading line (the scan is in the heading frame)
_SCAN_BEHIND, _SCAN_AHEAD = _scan_index(-0.3, 0.0), _scan_index(0.3, 0.0)


def ground_rise(obs, env) -> torch.Tensor:
    """(N,) h(0.3 m ahead) - h(0.3 m behind) [m] on each robot's heading line, from the height scan
    (scan = base_z - h - offset, times its observation scale; eval keeps its noise off)."""
    scan = obs["height_scan"]
    return (scan[:, _SCAN_BEHIND] - scan[:, _SCAN_AHEAD]) / env.cfg.obs_scales.height_scan


# ---------------------------------------------------------------------------------------------------- parts
@torch.inference_mode()
def evaluate_terrain(policy, terrain: str, cfg: EvalCfg, base: EnvCfg | None = None) -> dict[float, dict]:
    """Table II cells of one terrain: {speed: metrics.TrackingRecorder.summary}."""
    n = cfg.robots_per_cell()
    speeds = tuple(float(s) for s in cfg.speeds)
    env = make_eval_env(terrain, n * len(speeds), cfg.seconds, max(speeds), cfg, base)
    cmd = block_commands(n, speeds, env.device)
    obs = start(env, cmd)
    names, touching = forbidden_contacts(env)
    rec = metrics.TrackingRecorder(env.num_envs, env.device, names)
    steps = int(round(cfg.seconds / env.step_dt))
    for _ in range(steps):
        hold_heading(env, cmd, cfg)
        rise = ground_rise(obs, env)  # where this step starts: a robot that falls in it is reset by its end
        obs, _, _, _ = env.step(policy(obs))
        fz = env.sim.contact_forces[:, [RL_FOOT, RR_FOOT], 2]  # the step's mean over its substeps
        rec.update(env.base_lin_vel[:, 0], cmd[:, 0], env.terminated_buf, env.termination_cause, touching(), rise, fz)
    return {s: rec.summary(slice(b * n, (b + 1) * n), s, env.step_dt) for b, s in enumerate(speeds)}


@torch.inference_mode()
def push_test(policy, terrain: str, cfg: EvalCfg, base: EnvCfg | None = None, num_envs: int | None = None) -> dict:
    """Pushes every robot with push_force along world +x for push_duration at push_time, walking at push_speed;
    returns metrics.push_summary plus the protocol."""
    n = num_envs or cfg.robots_per_cell()
    horizon = cfg.push_time + cfg.push_duration + cfg.recover_s
    env = make_eval_env(terrain, n, horizon, cfg.push_speed, cfg, base)
    cmd = block_commands(n, [cfg.push_speed], env.device)
    obs = start(env, cmd)
    dt = env.step_dt
    push_step = int(round(cfg.push_time / dt))
    pre = max(1, int(round(cfg.pre_push_window_s / dt)))
    total = int(round(horizon / dt))
    names, touching = forbidden_contacts(env)
    rec = metrics.TrackingRecorder(n, env.device, names)  # who is alive, who fell, why and on which body
    vx_sum = torch.zeros(n, device=env.device)
    peak = torch.zeros(n, device=env.device)
    alive_at_push = None
    for k in range(total):
        if k == push_step:
            alive_at_push = rec.alive.clone()
            v_before = vx_sum / pre
            env.push(torch.arange(n, device=env.device), (cfg.push_force, 0.0, 0.0), cfg.push_duration)
        hold_heading(env, cmd, cfg)
        obs, _, _, _ = env.step(policy(_push_hidden(obs, cfg)))
        vx = env.base_lin_vel[:, 0]
        rec.update(vx, cmd[:, 0], env.terminated_buf, env.termination_cause, touching())
        alive = rec.alive
        if push_step - pre <= k < push_step:
            vx_sum += torch.where(alive, vx, torch.zeros_like(vx))
        if k >= push_step:
            peak = torch.where(alive, torch.maximum(peak, (vx - v_before).abs()), peak)
    fell = alive_at_push & ~alive
    out = metrics.push_summary(alive_at_push, fell, peak)
    out.update(rec.fall_counts(slice(None), fell))  # the falls after the push: tripped or tipped over
    out.update(terrain=terrain, speed=cfg.push_speed, force_n=cfg.push_force, duration_s=cfg.push_duration,
               impulse_ns=cfg.push_force * max(1, round(cfg.push_duration / dt)) * dt, push_time_s=push_step * dt,
               recover_s=cfg.recover_s)
    return out


@torch.inference_mode()
def record_traces(policy, terrain: str, cfg: EvalCfg, base: EnvCfg | None = None, push: bool = True) -> dict:
    """Per-step traces of `plot_envs` robots walking at push_speed (pushed at push_time if `push`): time, v_x,
    yaw rate, commands, rear-foot Fz (each step's mean over its substeps) (numpy arrays, (T, N)); `alive` masks
    the steps before each robot's fall."""
    n = cfg.plot_envs
    env = make_eval_env(terrain, n, cfg.plot_seconds, cfg.push_speed, cfg, base)
    cmd = block_commands(n, [cfg.push_speed], env.device)
    obs = start(env, cmd)
    dt = env.step_dt
    push_step = int(round(cfg.push_time / dt)) if push else -1
    alive = torch.ones(n, dtype=torch.bool, device=env.device)
    keys = ("vx", "vx_cmd", "yaw_rate", "yaw_cmd", "fz_rr", "fz_rl", "alive")
    tr = {k: [] for k in keys}
    for k in range(int(round(cfg.plot_seconds / dt))):
        if k == push_step:
            env.push(torch.arange(n, device=env.device), (cfg.push_force, 0.0, 0.0), cfg.push_duration)
        hold_heading(env, cmd, cfg)
        obs, _, _, _ = env.step(policy(_push_hidden(obs, cfg)))
        alive &= ~env.terminated_buf.bool()
        f = env.sim.contact_forces
        for name, v in (("vx", env.base_lin_vel[:, 0]), ("vx_cmd", env.commands[:, 0]),
                        ("yaw_rate", env.base_ang_vel[:, 2]), ("yaw_cmd", env.commands[:, 2]),
                        ("fz_rr", f[:, RR_FOOT, 2]), ("fz_rl", f[:, RL_FOOT, 2]), ("alive", alive)):
            tr[name].append(v.detach().clone())
    out = {k: torch.stack(v).cpu().numpy() for k, v in tr.items()}
    out["t"] = (np.arange(out["vx"].shape[0]) + 1) * dt
    out["push"] = (push_step * dt, push_step * dt + max(1, round(cfg.push_duration / dt)) * dt) if push else None
    out["terrain"] = terrain
    return out


# ---------------------------------------------------------------------------------------------------- driver
def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def run(policy, cfg: EvalCfg, out: str | Path | None = None, parts=("table", "push", "plots"),
        base: EnvCfg | None = None, checkpoint: str | None = None, log=print) -> dict:
    """Runs the requested parts; writes table.md, results.json (and plots) under `out` if given."""
    cfg.validate()
    torch.manual_seed(cfg.seed)
    if base is None:
        base = getattr(policy, "env_cfg", None)  # the checkpoint's training env config (gains, scales, ...)
    out = Path(out) if out is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    res = {
        "checkpoint": checkpoint,
        "stage": getattr(policy, "stage", None),
        "eval_cfg": _jsonable(dataclasses.asdict(cfg)),
        "robots_per_cell": cfg.robots_per_cell(),
        "env_cfg_base": _jsonable((base or EnvCfg()).to_dict()),
        "paper_table_ii": {t: {str(s): {"acc": a, "succ": p} for s, (a, p) in row.items()}
                           for t, row in metrics.PAPER_TABLE_II.items()},
    }
    if "table" in parts:
        cells = {}
        for terrain in cfg.terrains:
            t0 = time.time()
            cells[terrain] = evaluate_terrain(policy, terrain, cfg, base)
            log(f"[eval] {terrain}: " + ", ".join(
                f"{s:g} m/s acc {c['acc']:.1f} succ {c['succ']:.1f}" for s, c in cells[terrain].items())
                + f" ({time.time() - t0:.0f} s)")
            falls = {k: sum(c["falls_by"][k] for c in cells[terrain].values()) for k in metrics.CAUSE_NAMES.values()}
            log(f"[eval] {terrain}: falls by cause " + ", ".join(f"{k} {v}" for k, v in falls.items()))
            log(f"[eval] {terrain}: rear-foot F_z asymmetry (RL-RR)/mean " + ", ".join(
                f"{s:g} m/s {metrics._signed(c['asymmetry_pct'])} %" for s, c in cells[terrain].items()))
            bodies = sum((Counter(c["falls_by_body"]) for c in cells[terrain].values()), Counter())
            if bodies:
                by_body = ", ".join(f"{k} {v}" for k, v in bodies.most_common())
                log(f"[eval] {terrain}: contact falls by body {by_body}")
            ground = sum((Counter(c.get("falls_by_ground", {})) for c in cells[terrain].values()), Counter())
            if ground and terrain != "plane":
                log(f"[eval] {terrain}: falls where the ground " + ", ".join(
                    f"{k} {ground[k]}" for k in ("ascending", "descending", "level")))
        table = metrics.markdown_table(cells)
        log(table)
        res["table"] = {t: {str(s): c for s, c in row.items()} for t, row in cells.items()}
        res["table_md"] = table
        if out is not None:
            (out / "table.md").write_text(table + "\n")
    if "push" in parts:
        res["push"] = {}
        for terrain in cfg.push_terrains:
            p = push_test(policy, terrain, cfg, base)
            res["push"][terrain] = p
            rate = "no robot was standing at the push" if p["recovery_rate"] is None else f"{p['recovery_rate']:.1f} %"
            log(f"[push] {terrain}: recovered {p['num_recovered']}/{p['num_pushed']} standing ({rate}; "
                f"{p['recovered_of_all']:.1f} % of all {p['num_robots']}), "
                f"peak |dv_x| mean {metrics._fmt(p['peak_dev_mean'])} m/s max {metrics._fmt(p['peak_dev_max'])} m/s")
            if p["num_pushed"] > p["num_recovered"]:
                why = ", ".join(f"{k} {v}" for k, v in p["falls_by"].items())
                by_body = ", ".join(f"{k} {v}" for k, v in Counter(p["falls_by_body"]).most_common())
                log(f"[push] {terrain}: falls after the push by cause {why}"
                    + (f"; by body {by_body}" if by_body else ""))
    if "plots" in parts and out is not None:
        from warp_biped import plots

        traces = [record_traces(policy, t, cfg, base) for t in cfg.plot_terrains]
        res["plots"] = {
            "velocity": str(plots.plot_velocity_tracking(traces, out / "velocity_tracking.png")),
            "contact": str(plots.plot_contact_forces(traces, out / "contact_forces.png")),
        }
        res["asymmetry"] = {tr["terrain"]: plots.asymmetry(tr) for tr in traces}
        for t, a in res["asymmetry"].items():
            log(f"[fz] {t}: mean Fz RL {a['mean_fz_rl']:.1f} N, RR {a['mean_fz_rr']:.1f} N, "
                f"asymmetry (RL-RR)/mean {a['asymmetry_pct']:+.1f} %")
    if out is not None:
        (out / "results.json").write_text(json.dumps(_jsonable(res), indent=2))
    return res


def _floats(s: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in s.split(",") if x.strip())
    except ValueError:  # argparse then names the flag: "argument --speeds: expected ..."
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers (e.g. 0.5,1.0), got {s!r}") from None


def _names(s: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in s.split(",") if x.strip())


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m warp_biped.eval", description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a checkpoint, or teacher / student: the shipped policies")
    ap.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--num_envs", type=int, default=None, help="robots per cell (default 256 on CUDA, 16 on CPU)")
    ap.add_argument("--seconds", type=float, default=EvalCfg.seconds)
    ap.add_argument("--out", default="eval_out")
    ap.add_argument("--terrains", type=_names, default=EvalCfg.terrains)
    ap.add_argument("--speeds", type=_floats, default=EvalCfg.speeds)
    ap.add_argument("--difficulty", type=float, default=EvalCfg.difficulty)
    ap.add_argument("--seed", type=int, default=EvalCfg.seed)
    ap.add_argument("--parts", type=_names, default=("table", "push", "plots"), help="any of table,push,plots")
    ap.add_argument("--noise", action=argparse.BooleanOptionalAction, default=EvalCfg.noise)
    ap.add_argument("--randomization", action=argparse.BooleanOptionalAction, default=EvalCfg.randomization)
    ap.add_argument("--env_cfg", default=None, help="EnvCfg YAML to start from (default: the checkpoint's)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="env.FIELD=VALUE",
                    help="change a field of the env config the eval starts from, as train --set does (repeatable; "
                         "e.g. env.height_walls=true); the protocol's own settings still apply on top")
    ap.add_argument("--push_in_privileged", action=argparse.BooleanOptionalAction, default=EvalCfg.push_in_privileged,
                    help="the teacher's privileged observation reports the test push (default); "
                         "--no-push_in_privileged shows zeros there, as training without force pushes did")
    ap.add_argument("--collide_interval", type=int, default=EvalCfg.collide_interval,
                    help="substeps between contact passes (default 1, whatever the training used; 0 keeps the "
                         "checkpoint's)")
    ap.add_argument("--terrain_contacts", choices=["all", "feet"], default=EvalCfg.terrain_contacts,
                    help="robot shapes colliding with the ground (default all; feet: the others' contacts found "
                         "from the height grid, EnvCfg.terrain_contacts)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # not a line per loaded kernel module
    bad = set(a.parts) - {"table", "push", "plots"}
    if bad:
        ap.error(f"--parts: unknown {sorted(bad)}")
    cfg = EvalCfg(device=a.device, num_envs=a.num_envs, seconds=a.seconds, terrains=a.terrains, speeds=a.speeds,
                  difficulty=a.difficulty, seed=a.seed, noise=a.noise, randomization=a.randomization,
                  collide_interval=a.collide_interval or None, push_in_privileged=a.push_in_privileged,
                  terrain_contacts=a.terrain_contacts)
    if a.collide_interval is not None and a.collide_interval < 0:
        ap.error(f"--collide_interval must be >= 0, got {a.collide_interval}")
    try:
        check_device(a.device)
        cfg.validate(prefix="--")  # before the policy loads: a typo costs nothing
    except ValueError as e:
        ap.error(str(e))
    from warp_biped.policies import load_policy

    try:
        policy = load_policy(a.checkpoint, a.device, what="--checkpoint")
    except (ValueError, FileNotFoundError) as e:  # one line naming the path and what was expected, no traceback
        ap.exit(2, f"{ap.prog}: error: {e}\n")
    try:
        base = EnvCfg.from_yaml(a.env_cfg) if a.env_cfg else None
    except (OSError, ValueError) as e:
        ap.error(f"--env_cfg: {e}")
    if a.overrides:
        from warp_biped.learning.overrides import apply_overrides

        for o in a.overrides:
            if not o.startswith("env.") or "=" not in o:
                ap.error(f"--set expects env.<field>=VALUE, got {o!r}")
        base = copy.deepcopy(base or getattr(policy, "env_cfg", None) or EnvCfg())  # not the policy's own
        try:
            apply_overrides(base, None, a.overrides)
            base.validate()
        except ValueError as e:
            ap.error(str(e))
    return run(policy, cfg, a.out, a.parts, base, checkpoint=str(a.checkpoint))


if __name__ == "__main__":
    main()
