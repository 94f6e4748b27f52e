"""The evaluation protocol: its settings (`EvalCfg`) and the env, commands and heading hold every part uses.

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
  Metric definitions: `warp_biped.evaluation.metrics`. Contact forces are the Simulator's per-step ones (its class
  docstring): falls by body read each body's peak over the step's substeps, as the termination does; the rear-foot
  force asymmetry of each cell (a row of table.md) and the Fig. 4 traces read the mean over the substeps.
Push test: 100 N along world +x for 0.1 s at t = 2 s, at 1.0 m/s, on the ground plane (terrain "plane", MuJoCo's
plane) and uniform terrain (the mesh); a robot recovers if it is not terminated within the following 5 s.
A teacher's privileged observation reports the push as the env does (`push_in_privileged`); its falls after the push
are counted by cause and body.
Terrain "flat" is a flat tile of the terrain mesh instead of the plane; both grounds' contacts come from Newton's
collision pipeline (SimCfg.plane_contacts).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

from warp_biped.checks import check_number
from warp_biped.config import EnvCfg, check_terrains
from warp_biped.evaluation import metrics
from warp_biped.robot import BODY_NAMES, RL_CALF, RR_CALF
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


def push_hidden(obs, cfg: EvalCfg):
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
