"""Environment configuration: one dataclass tree, saved as YAML beside every run.

Every reward scale, range and switch the env uses lives here under its own name; nothing is inherited silently.
`EnvCfg.to_yaml(path)` / `EnvCfg.from_yaml(path)` round-trip; unknown keys and wrong types are errors that name
the field.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING

import yaml

from warp_biped.checks import check_all_finite, check_number, check_range, is_number
from warp_biped.terrains.grid import DEFAULT_PROPORTIONS, check_difficulty, check_proportions
from warp_biped.terrains.heightfields import TERRAIN_TYPES

if TYPE_CHECKING:
    from warp_biped.sim_cfg import SimCfg

#: what EnvCfg.terrain may name: the plane, the curriculum grid of all types, or one type
ENV_TERRAINS = ("plane", "rough", *TERRAIN_TYPES)


def check_terrains(names, where: str) -> None:
    """`names` (one name, or a sequence of them) are ENV_TERRAINS entries: a ValueError naming `where` and the
    unknown ones otherwise."""
    if isinstance(names, str):
        if names not in ENV_TERRAINS:
            raise ValueError(f"{where} must be one of {', '.join(ENV_TERRAINS)}, got {names!r}")
        return
    unknown = [t for t in names if t not in ENV_TERRAINS]
    if unknown:
        raise ValueError(f"{where}: unknown terrain(s) {unknown}; known: {', '.join(ENV_TERRAINS)}")


@dataclass
class CommandsCfg:
    lin_vel_x: tuple[float, float] = (0.0, 2.0)  #: forward speed range [m/s]
    lin_vel_y: tuple[float, float] = (-0.3, 0.3)  #: lateral speed range [m/s]
    ang_vel_yaw: tuple[float, float] = (-0.5, 0.5)  #: yaw rate range [rad/s]
    resampling_time: float = 10.0  #: seconds between command resamples
    #: If set, every env gets this (v_x, v_y, yaw rate) and never resamples (evaluation).
    fixed: tuple[float, float, float] | None = None
    zero_below: float = 0.1  #: planar commands with |v| below this are set to 0 (standing is a command too)


@dataclass
class RewardsCfg:
    """Scales per second: the env multiplies each by the policy dt (0.02 s), so returns do not depend on dt.
    Task: w_v exp(-|v*_xy - v_xy|) + w_w exp(-|w*_z - w_z|) (the paper's form); the rest is regularization."""

    tracking_lin_vel: float = 1.5  #: w_v
    tracking_ang_vel: float = 0.5  #: w_omega
    upright: float = 1.0  #: exp(-5 |g_xy|^2) of gravity in the biped frame: the trunk stands (head up)
    base_height: float = -20.0  #: (h - base_height_target)^2
    lin_vel_z: float = -1.0  #: v_z^2
    ang_vel_xy: float = -0.05  #: |w_xy|^2
    torques: float = -2e-4  #: sum tau^2
    dof_acc: float = -2.5e-7  #: sum ((dq - dq_prev) / dt)^2
    action_rate: float = -0.01  #: sum (a - a_prev)^2
    joint_limits: float = -10.0  #: excursion beyond the soft limits [rad]
    collision: float = -1.0  #: number of thighs/calves/hips in contact
    feet_air_time: float = 1.0  #: sum over rear feet of (air time - 0.3 s) at touchdown, when commanded to move
    arm_pose: float = -0.5  #: sum over the front legs of (q - q_default)^2: arms held still
    termination: float = -5.0  #: on a non-timeout termination
    #: sum over rear feet in swing of max(clearance_target - sole height above the ground under it, 0)^2 x foot
    #: speed in xy: a low foot moving forward is what trips on a step's or block's edge (the rear shins end most
    #: stairs/obstacle runs, docs/design.md). 0: off, as the shipped policies were trained (docs/design.md)
    feet_clearance: float = 0.0
    base_height_target: float = 0.47  #: trunk-origin height above the terrain [m]
    soft_joint_limit: float = 0.9  #: fraction of the joint range inside which joint_limits is zero
    air_time_target: float = 0.3  #: [s]
    clearance_target: float = 0.08  #: swing sole height for feet_clearance [m] (stairs rise 0.02-0.12 m)
    #: feet_clearance measures the sole against the highest ground under the foot and up to this far ahead of it
    #: along its horizontal velocity [m], so an edge the foot is about to cross counts before the shin meets it;
    #: 0: the ground under the foot only
    clearance_lookahead: float = 0.0
    #: feet_clearance's speed weight: 0 = the foot speed in m/s (linear: a faster gait pays more at the same height,
    #: and the one teacher trained with the term walked slowly, docs/design.md); s > 0 = tanh(speed / s), which
    #: saturates above ~s m/s
    clearance_speed_scale: float = 0.0
    #: per second on every step that does not end in a termination. upright (1.0) pays every upright step, so with
    #: the task terms a robot standing still at a 1 m/s command (no yaw) earns 2.05 of perfect walking's 3.0 a second; a
    #: CPU continuation on stepping stones with upright = 0 walked (Acc 25-52 %) where the control stood
    #: (docs/design.md).
    #: alive = -upright keeps upright's tilt shaping without the bonus. 0: as the shipped pair trained
    alive: float = 0.0
    only_positive_rewards: bool = False  #: clip the total at 0 (legged_gym's option)


@dataclass
class RandomizationCfg:
    """The paper's Table I, sampled per world at each reset."""

    enabled: bool = True
    link_mass: tuple[float, float] = (0.8, 1.2)  #: factor on every link mass
    payload: tuple[float, float] = (0.0, 3.0)  #: point mass on the trunk [kg]
    payload_offset: float = 0.1  #: payload position U(-r, r) per axis in the trunk frame [m]
    friction: tuple[float, float] = (0.05, 2.75)
    restitution: tuple[float, float] = (0.0, 1.0)  #: mapped to contact damping (SolverMuJoCo ignores restitution)
    kp_factor: tuple[float, float] = (0.8, 1.2)  #: times EnvCfg.kp
    kd_factor: tuple[float, float] = (0.8, 1.2)  #: times EnvCfg.kd
    push_interval: tuple[float, float] = (8.0, 15.0)  #: seconds between random kick events
    push_vel_xy: float = 0.5  #: kick U(-v, v) added to the base xy velocity [m/s]
    #: force pushes at kick events: horizontal, random heading, magnitude U(lo, hi) [N]; (0, 0) = none. Without
    #: them the privileged external force is 0 all through training and a push is an input the teacher never saw
    #: (the shipped pair trained so; configs saved before this field load with (0, 0): EnvCfg.from_saved)
    push_force: tuple[float, float] = (0.0, 120.0)
    push_force_fraction: float = 0.5  #: share of the kick events that are force pushes (the rest: velocity kicks)
    push_force_duration: tuple[float, float] = (0.05, 0.2)  #: [s], rounded to policy steps (at least one)
    push_force_point: float = 0.1  #: application point U(-r, r) per axis in the trunk frame [m]
    #: seconds between force pushes on a timer of their own; then kick events are velocity kicks only and
    #: push_force_fraction is unused. (0, 0): force pushes are push_force_fraction of the kick events
    push_force_interval: tuple[float, float] = (0.0, 0.0)
    #: policy steps between hand-overs of randomized masses/inertia to MuJoCo (an all-world constant update)
    inertia_update_interval: int = 25


@dataclass
class NoiseCfg:
    """Uniform observation noise on the `policy` group (and so on `history`), in the observation's own units
    before scaling; `enabled=False` for evaluation."""

    enabled: bool = True
    lin_vel: float = 0.1
    ang_vel: float = 0.2
    gravity: float = 0.05
    joint_pos: float = 0.01
    joint_vel: float = 1.5
    height_scan: float = 0.05


@dataclass
class ObsScalesCfg:
    lin_vel: float = 2.0
    ang_vel: float = 0.25
    joint_pos: float = 1.0
    joint_vel: float = 0.05
    height_scan: float = 1.0
    clip: float = 100.0


@dataclass
class InitCfg:
    joint_pos_noise: float = 0.1  #: U(-r, r) added to the biped pose [rad]
    base_vel_noise: float = 0.2  #: U(-r, r) on every root velocity component [m/s, rad/s]
    random_yaw: bool = True
    #: share of resets that start from a random frame of the reference clips (reference-state initialisation)
    reference_state_init: float = 0.0


@dataclass
class TerminationCfg:
    min_base_height: float = 0.25  #: trunk origin above terrain [m]
    max_tilt: float = 1.0  #: angle between the trunk's head axis and world up [rad]
    contact_force: float = 1.0  #: a body "touches" above this force [N]
    #: the rear calves end an episode above this force [N]; None: contact_force (the paper's rule, any touch). The
    #: standing legs' shank boxes end 2 cm above the foot ball's bottom, so most falls on steps and blocks are
    #: rear-shin contacts: a diagnostic knob (`eval --set env.termination.rear_calf_force=1e9`) for how many of them
    #: are grazes a robot walks through, not a rule to train or report Table II with
    rear_calf_force: float | None = None
    #: training on the curriculum grid only: on levels below this the rear calves do not end an episode (the
    #: `collision` term still charges every second they touch), so a robot learning its first steps and blocks
    #: can graze an edge and go on; 0: the paper's rule on every level. Evaluation always keeps the rule
    rear_calf_free_levels: int = 0


@dataclass
class EnvCfg:
    num_envs: int = 64
    device: str = "cpu"
    seed: int = 0
    episode_length_s: float = 20.0
    sim_dt: float = 0.005
    decimation: int = 4
    action_scale: float = 0.25  #: target = q_default + action_scale * a
    clip_actions: float = 100.0
    kp: float = 20.0  #: the paper's Kp; the authors' code used 80 (set kp=80, kd=1.0 for that preset)
    kd: float = 0.5
    #: "plane", or a terrain name ("rough" = the curriculum grid of all types, or one type at `terrain_difficulty`)
    terrain: str = "plane"
    terrain_difficulty: float = 0.5
    terrain_curriculum: bool = True
    #: "distance": promote after half a tile, demote below half the commanded distance (legged_gym's rule, as the
    #: shipped pair trained); "command": promote only without a fall and at promote_ratio of the commanded distance,
    #: demote on a fall too (terrains/curriculum.py), so standing still on a hard tile never moves a robot up
    curriculum_mode: str = "distance"
    curriculum_promote_ratio: float = 0.8
    terrain_rows: int = 10
    terrain_cols: int = 12
    terrain_tile_size: float = 8.0
    #: "rough" only: type -> weight; the grid's columns are shared out in proportion (largest remainders), and a type
    #: left out gets none. `--set env.terrain_proportions="{stairs: 2, obstacles: 1}"` replaces the whole mapping.
    terrain_proportions: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_PROPORTIONS))
    #: the pits of `stepping_stones_gaps` reach their full 0.5 m at this difficulty and are 0.5 (d / ramp)^2 m deep
    #: below it (heightfields.pit_depth), so the first gapped levels forgive a misstep; 0 (default): 0.5 m at every
    #: d > 0. A CPU A/B with 0.45 did worse at d = 0.5 (docs/design.md)
    stone_pit_ramp: float = 0.0
    height_scan_offset: float = 0.5  #: scan = base_z - h - offset, so a standing robot sees about 0
    use_graph: bool = True  #: capture the env step as graphs (CUDA and CPU); False runs every launch eagerly
    #: constraint rows and contacts per world (mujoco_warp's buffers; rows past njmax are dropped). None: sized
    #: for `terrain_contacts`, see `constraint_budget`: "all" 128 / 32 (a fallen robot's contacts need more than
    #: 96 rows), "feet" 48 / 16 (four feet used at most 21 rows and 9 contacts in random-action soaks of the rough
    #: grid: 64 robots on its start levels, and the soak test's 8 on difficulty-1 tiles of every type; 6 / 2 walking
    #: on the plane). Many mujoco_warp solver kernels run one thread per world x row, so unused rows still cost.
    njmax: int | None = None
    nconmax: int | None = None
    solver_iterations: int = 20  #: mujoco_warp solver iterations per physics step (SimCfg)
    ls_iterations: int = 20  #: line-search iterations per solver iteration
    cone: str = "elliptic"  #: friction cone (SimCfg.cone says why not pyramidal)
    #: merge a robot shape's duplicate terrain-mesh contacts (one per triangle) into one (SimCfg.merge_mesh_contacts)
    merge_mesh_contacts: bool = True
    #: "newton" or "mujoco": who collides the robot with the plane (SimCfg.plane_contacts says why "newton")
    plane_contacts: str = "newton"
    #: substeps between Newton collision passes (SimCfg.collide_interval says what it saves and costs)
    collide_interval: int = 1
    #: contact detection distance [m] (SimCfg.contact_gap says why small)
    contact_gap: float = 0.005
    #: "feet" or "all": which robot shapes collide with the ground. "feet" (the design's lever: only the feet may
    #: touch): the trunk's, hips', thighs' and calves' contacts, each of which ends the episode, are found from the
    #: height grid instead (SimCfg.terrain_contacts, kernels/ground_overlap.py), so those bodies pass through the
    #: ground rather than rest on it. Evaluation and play judge with "all" (EvalCfg.terrain_contacts).
    terrain_contacts: str = "feet"
    #: "feet": a limb's ground contact is the deepest over every substep's pose, not the last substep's only
    #: (SimCfg.limb_contacts_every_substep; false: the last substep only, as older saved configs ran)
    limb_contacts_every_substep: bool = True
    #: height scan, base height and feet heights read the terrain mesh's top sheet, vertical walls included
    #: (kernels/heights.py); false: the height grid's own triangles, which ramp over one 0.1 m cell where the
    #: mesh stands vertical (a step looks up to a cell nearer than it is), as the shipped policies trained (configs
    #: saved before this field load with false: EnvCfg.from_saved)
    height_walls: bool = True
    commands: CommandsCfg = field(default_factory=CommandsCfg)
    rewards: RewardsCfg = field(default_factory=RewardsCfg)
    randomization: RandomizationCfg = field(default_factory=RandomizationCfg)
    noise: NoiseCfg = field(default_factory=NoiseCfg)
    obs_scales: ObsScalesCfg = field(default_factory=ObsScalesCfg)
    init: InitCfg = field(default_factory=InitCfg)
    termination: TerminationCfg = field(default_factory=TerminationCfg)
    motion_files: tuple[str, ...] = ()  #: clips for reference-state initialisation (default: shipped clips)

    @property
    def step_dt(self) -> float:
        return self.sim_dt * self.decimation

    #: (njmax, nconmax) per terrain_contacts mode when the fields are None
    CONSTRAINT_BUDGETS = {"all": (128, 32), "feet": (48, 16)}

    def sim_cfg(self, num_worlds: int, **terrain) -> SimCfg:
        """The Simulator's settings for `num_worlds` of this env: the SIM_FIELDS under their own names, the
        constraint budget, the biped pose, and `terrain` (SimCfg's terrain_mesh / terrain_grid)."""
        from warp_biped.sim_cfg import SimCfg

        njmax, nconmax = self.constraint_budget()
        shared = {name: getattr(self, name) for name in SIM_FIELDS}
        return SimCfg(num_worlds=num_worlds, device=self.device, pose="biped", njmax=njmax, nconmax=nconmax,
                      **shared, **terrain)

    def constraint_budget(self) -> tuple[int, int]:
        """(njmax, nconmax) the simulator gets: the fields, or where None the budget of `terrain_contacts`."""
        rows, contacts = self.CONSTRAINT_BUDGETS.get(self.terrain_contacts, self.CONSTRAINT_BUDGETS["all"])
        return (rows if self.njmax is None else self.njmax, contacts if self.nconmax is None else self.nconmax)

    @property
    def max_episode_length(self) -> int:
        return int(math.ceil(self.episode_length_s / self.step_dt))

    def validate(self) -> None:
        check_all_finite(self, "EnvCfg")  # NaN / inf anywhere; the bounds below are per field
        if not isinstance(self.num_envs, int) or isinstance(self.num_envs, bool) or self.num_envs <= 0:
            raise ValueError(f"EnvCfg.num_envs must be a positive integer, got {self.num_envs!r}")
        check_number(self.seed, "EnvCfg.seed", 0, integer=True)
        for name in ("episode_length_s", "sim_dt", "action_scale", "clip_actions", "kp", "terrain_tile_size",
                     "contact_gap"):
            check_number(getattr(self, name), f"EnvCfg.{name}", 0, low_open=True)
        check_number(self.kd, "EnvCfg.kd", 0)
        check_number(self.height_scan_offset, "EnvCfg.height_scan_offset")
        for name in ("decimation", "terrain_rows", "terrain_cols", "solver_iterations", "ls_iterations",
                     "collide_interval"):
            check_number(getattr(self, name), f"EnvCfg.{name}", 1, integer=True)
        for name in ("njmax", "nconmax"):
            check_number(getattr(self, name), f"EnvCfg.{name}", 1, integer=True, allow_none=True)
        check_terrains(self.terrain, "EnvCfg.terrain")
        if self.cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"EnvCfg.cone must be 'elliptic' or 'pyramidal', got {self.cone!r}")
        if self.terrain_contacts not in ("all", "feet"):
            raise ValueError(f"EnvCfg.terrain_contacts must be 'all' or 'feet', got {self.terrain_contacts!r}")
        if self.plane_contacts not in ("newton", "mujoco"):
            raise ValueError(f"EnvCfg.plane_contacts must be 'newton' or 'mujoco', got {self.plane_contacts!r}")
        for name in ("height_walls", "merge_mesh_contacts", "limb_contacts_every_substep", "use_graph",
                     "terrain_curriculum"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"EnvCfg.{name} must be true or false, got {getattr(self, name)!r}")
        for where, group, name in (("rewards", self.rewards, "only_positive_rewards"),
                                   ("randomization", self.randomization, "enabled"),
                                   ("noise", self.noise, "enabled"), ("init", self.init, "random_yaw")):
            if not isinstance(getattr(group, name), bool):
                raise ValueError(f"EnvCfg.{where}.{name} must be true or false, got {getattr(group, name)!r}")
        check_difficulty(self.terrain_difficulty, "EnvCfg.terrain_difficulty")
        check_difficulty(self.stone_pit_ramp, "EnvCfg.stone_pit_ramp")
        check_proportions(self.terrain_proportions, "EnvCfg.terrain_proportions")
        self._validate_commands()
        self._validate_rewards()
        self._validate_randomization()
        for name in ("lin_vel", "ang_vel", "gravity", "joint_pos", "joint_vel", "height_scan"):
            check_number(getattr(self.noise, name), f"EnvCfg.noise.{name}", 0)
        for f in fields(self.obs_scales):
            check_number(getattr(self.obs_scales, f.name), f"EnvCfg.obs_scales.{f.name}", 0, low_open=True)
        check_number(self.init.joint_pos_noise, "EnvCfg.init.joint_pos_noise", 0)
        check_number(self.init.base_vel_noise, "EnvCfg.init.base_vel_noise", 0)
        check_number(self.init.reference_state_init, "EnvCfg.init.reference_state_init", 0, 1)
        t = self.termination
        check_number(t.min_base_height, "EnvCfg.termination.min_base_height")
        check_number(t.max_tilt, "EnvCfg.termination.max_tilt", 0, low_open=True)  # > pi: never
        check_number(t.contact_force, "EnvCfg.termination.contact_force", 0)
        check_number(t.rear_calf_force, "EnvCfg.termination.rear_calf_force", 0, allow_none=True)
        check_number(t.rear_calf_free_levels, "EnvCfg.termination.rear_calf_free_levels", 0, integer=True)
        if self.curriculum_mode not in ("distance", "command"):
            raise ValueError(f"EnvCfg.curriculum_mode must be 'distance' or 'command', got {self.curriculum_mode!r}")
        check_number(self.curriculum_promote_ratio, "EnvCfg.curriculum_promote_ratio", 0, 1, low_open=True)

    def _validate_commands(self) -> None:
        c = self.commands
        for name in ("lin_vel_x", "lin_vel_y", "ang_vel_yaw"):
            check_range(getattr(c, name), f"EnvCfg.commands.{name}")
        check_number(c.resampling_time, "EnvCfg.commands.resampling_time", 0, low_open=True)
        check_number(c.zero_below, "EnvCfg.commands.zero_below", 0)
        if c.fixed is not None and not (isinstance(c.fixed, (tuple, list)) and len(c.fixed) == 3
                                        and all(is_number(v) for v in c.fixed)):
            raise ValueError(f"EnvCfg.commands.fixed must be None or (v_x, v_y, yaw rate), got {c.fixed!r}")

    def _validate_rewards(self) -> None:
        r = self.rewards  # the scales may take either sign (a user's choice); the targets below may not
        for f in fields(r):
            if f.type not in ("bool", bool):  # only_positive_rewards is a switch
                check_number(getattr(r, f.name), f"EnvCfg.rewards.{f.name}")
        check_number(r.base_height_target, "EnvCfg.rewards.base_height_target", 0, low_open=True)
        check_number(r.soft_joint_limit, "EnvCfg.rewards.soft_joint_limit", 0, 1, low_open=True)
        check_number(r.air_time_target, "EnvCfg.rewards.air_time_target", 0)
        check_number(r.clearance_target, "EnvCfg.rewards.clearance_target", 0)
        check_number(r.clearance_speed_scale, "EnvCfg.rewards.clearance_speed_scale", 0)  # m/s; 0: linear in speed
        check_number(r.clearance_lookahead, "EnvCfg.rewards.clearance_lookahead", 0)

    def _validate_randomization(self) -> None:
        r = self.randomization
        w = "EnvCfg.randomization"
        check_range(r.link_mass, f"{w}.link_mass", 0, low_open=True)
        check_range(r.payload, f"{w}.payload", 0)
        check_range(r.friction, f"{w}.friction", 0)
        check_range(r.restitution, f"{w}.restitution", 0, 1)
        check_range(r.kp_factor, f"{w}.kp_factor", 0, low_open=True)
        check_range(r.kd_factor, f"{w}.kd_factor", 0)
        check_range(r.push_interval, f"{w}.push_interval", 0, low_open=True)
        check_range(r.push_force, f"{w}.push_force", 0)
        check_range(r.push_force_duration, f"{w}.push_force_duration", 0, low_open=True)
        for name in ("payload_offset", "push_vel_xy", "push_force_point"):
            check_number(getattr(r, name), f"{w}.{name}", 0)
        check_number(r.push_force_fraction, f"{w}.push_force_fraction", 0, 1)
        check_number(r.inertia_update_interval, f"{w}.inertia_update_interval", 1, integer=True)
        check_range(r.push_force_interval, f"{w}.push_force_interval", 0)
        fi = r.push_force_interval
        if tuple(fi) != (0.0, 0.0) and not 0 < fi[0] <= fi[1]:
            raise ValueError("EnvCfg.randomization.push_force_interval must be (0, 0) (force pushes at kick events) "
                             f"or 0 < lo <= hi seconds, got {fi!r}")

    # ------------------------------------------------------------------ YAML
    def to_dict(self) -> dict:
        return _to_plain(self)

    @classmethod
    def from_dict(cls, d: dict) -> EnvCfg:
        cfg = _from_plain(cls, d, "EnvCfg")
        cfg.validate()
        return cfg

    @classmethod
    def from_saved(cls, d: dict, log=None) -> EnvCfg:
        """A config saved whole by `to_dict` (checkpoint meta): a field it lacks was added after it was saved, and
        takes the value that reproduces how that run behaved, where that differs from today's default; `log`, if
        given, is told of each such field."""
        d = copy.deepcopy(d)
        for (group, name), value in _BEHAVIOUR_BEFORE_FIELD.items():
            where = d if group is None else d.get(group)
            if isinstance(where, dict) and name not in where:
                where[name] = value
                if log is not None:
                    key = name if group is None else f"{group}.{name}"
                    default = getattr(cls() if group is None else getattr(cls(), group), name)
                    log(f"saved config predates env.{key}: {value} (as that run trained; the default for new "
                        f"runs is {_to_plain(default)}, --set env.{key}=... changes it)")
        return cls.from_dict(d)

    def to_yaml(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def from_yaml(cls, path: str | Path) -> EnvCfg:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"EnvCfg YAML {str(path)!r} does not exist")
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as e:
            raise ValueError(f"{path}: not valid YAML ({e})") from e
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a mapping of EnvCfg fields, got {type(data).__name__}")
        return cls.from_dict(data)


#: EnvCfg fields that are SimCfg fields of the same name and meaning, handed over by EnvCfg.sim_cfg. Their defaults
#: may differ: EnvCfg's are the env's (e.g. terrain_contacts "feet"), SimCfg's a bare Simulator's.
SIM_FIELDS = ("sim_dt", "decimation", "kp", "kd", "solver_iterations", "ls_iterations", "cone", "merge_mesh_contacts",
              "plane_contacts", "collide_interval", "contact_gap", "terrain_contacts", "limb_contacts_every_substep",
              "use_graph")

#: (group or None for EnvCfg's own fields, field) -> the value meaning "as before the field existed", for
#: EnvCfg.from_saved
_BEHAVIOUR_BEFORE_FIELD = {
    ("randomization", "push_force"): [0.0, 0.0],
    (None, "height_walls"): False,
    (None, "limb_contacts_every_substep"): False,
}


def _to_plain(obj):
    """Dataclasses, dicts, lists and tuples -> plain dicts and lists (YAML-safe)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {k: _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (tuple, list)):
        return [_to_plain(v) for v in obj]
    return obj


def _from_plain(cls, data: dict, where: str):
    """Builds dataclass `cls` from plain data, checking names and types; errors name the field path."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {sorted(unknown)}; known: {sorted(names)}")
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = _coerce(hints[name], value, f"{where}.{name}")
    return cls(**kwargs)


def _coerce(tp, value, where):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return _from_plain(tp, value, where)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(inner[0], value, where)
    if origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{where}: expected a mapping, got {value!r}")
        return {_coerce(args[0], k, where): _coerce(args[1], v, f"{where}[{k!r}]") for k, v in value.items()}
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, where) for v in value)
        if len(value) != len(args):
            raise ValueError(f"{where}: expected {len(args)} values, got {value!r}")
        return tuple(_coerce(a, v, where) for a, v in zip(args, value))
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {value!r}")
        return value
    return value
