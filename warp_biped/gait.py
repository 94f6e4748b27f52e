"""Gait measures of the A1 walking on its rear legs, for a policy's rollout and for a reference clip alike.

A :class:`Trajectory` holds T steps of N robots at a step dt; :func:`gait_measures` turns it into numbers:

* step frequency [Hz]: touchdowns of either rear foot per second (each foot's stride frequency is
  (touchdowns - 1) / (last - first touchdown time); the step frequency is their sum);
* swing height [m]: per complete swing (lift-off to touchdown) the foot's highest point over its median height in
  stance, pooled over swings; stance and swing duration [s]: of complete phases, pooled; duty factor: time in contact;
* joint-angle range [rad] per joint: max - min over the window, per robot;
* base height [m] over the ground (the plane at z = 0);
* trunk roll and pitch oscillation: std and peak-to-peak [deg] of the biped frame's roll and pitch, and the std of
  their rates [rad/s]. The biped frame is the trunk's rotation relative to the biped stance's
  (`robot.BIPED_BASE_QUAT`): x forward, z up, as the SRBD reference's body frame;
* rear-foot vertical force: rear-left and rear-right mean F_z [N] and 100 (L - R) / ((L + R) / 2)
  (`evaluation.metrics.asymmetry_of_means`, as eval's Table II row);
* mechanical power per metre [J/m]: mean sum_j |tau_j qd_j| over the mean forward speed.

Per-robot numbers are averaged over the robots that stayed up all the window (`Trajectory.alive`); phase numbers are
pooled over their phases. A measure the data cannot give (no forces or torques in a clip, fewer than two
touchdowns) is None.

`rollout` records a policy on the plane with eval's protocol (`warp_biped.eval`: its env, commands and heading
hold); `clip_trajectory` reads a refgen clip (kinematics only: the clips carry no contact forces or torques).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from warp_biped import robot
from warp_biped.evaluation.metrics import asymmetry_of_means

#: rear feet in the order of the clips' foot_pos and of robot.REAR_LEGS
FEET = ("RR", "RL")
#: a clip's foot is in stance within this height over its lowest point [m] (the SRBD reference's stance feet do not
#: move, its swing feet leave the ground by centimetres)
CLIP_CONTACT_TOL = 2e-3

SCALAR_MEASURES = (  # (key, label with unit), in table order
    ("step_frequency_hz", "step frequency [Hz]"),
    ("swing_height_m", "swing height [m]"),
    ("stance_duration_s", "stance duration [s]"),
    ("swing_duration_s", "swing duration [s]"),
    ("duty_factor", "duty factor"),
    ("base_height_m", "base height [m]"),
    ("trunk_roll_std_deg", "trunk roll std [deg]"),
    ("trunk_pitch_std_deg", "trunk pitch std [deg]"),
    ("trunk_roll_p2p_deg", "trunk roll peak-to-peak [deg]"),
    ("trunk_pitch_p2p_deg", "trunk pitch peak-to-peak [deg]"),
    ("trunk_roll_rate_std", "trunk roll rate std [rad/s]"),
    ("trunk_pitch_rate_std", "trunk pitch rate std [rad/s]"),
    ("forward_speed_mps", "forward speed [m/s]"),
    ("fz_rl_n", "mean F_z rear-left [N]"),
    ("fz_rr_n", "mean F_z rear-right [N]"),
    ("fz_asymmetry_pct", "F_z asymmetry RL-RR [%]"),
    ("power_per_metre_jpm", "mechanical power per metre [J/m]"),
)
JOINT_LABELS = tuple(n.removesuffix("_joint") for n in robot.JOINT_NAMES)


@dataclass
class Trajectory:
    """T steps of N robots at step `dt` (numpy arrays, time first)."""

    dt: float
    foot_z: np.ndarray  #: (T, N, 2) rear foot centres' height [m], FEET order
    contact: np.ndarray  #: (T, N, 2) bool, foot in contact
    joint_pos: np.ndarray  #: (T, N, 12) [rad], robot.JOINT_NAMES order
    base_height: np.ndarray  #: (T, N) trunk origin over the ground [m]
    base_quat: np.ndarray  #: (T, N, 4) trunk orientation xyzw, world
    base_ang_vel: np.ndarray  #: (T, N, 3) trunk angular velocity, world [rad/s]
    forward_speed: np.ndarray  #: (T, N) [m/s] along the robot's heading
    foot_fz: np.ndarray | None = None  #: (T, N, 2) vertical contact force [N], FEET order; None: not measured
    power: np.ndarray | None = None  #: (T, N) sum_j |tau_j qd_j| [W]; None: no torques
    alive: np.ndarray | None = None  #: (N,) bool, robots that stayed up all the window; None: all
    contact_source: str = ""  #: how `contact` was found, for the record
    missing: dict = field(default_factory=dict)  #: measure key -> why it is None

    def __post_init__(self) -> None:
        t, n = self.base_height.shape
        shapes = {"foot_z": (t, n, 2), "contact": (t, n, 2), "joint_pos": (t, n, 12), "base_quat": (t, n, 4),
                  "base_ang_vel": (t, n, 3), "forward_speed": (t, n), "foot_fz": (t, n, 2), "power": (t, n),
                  "alive": (n,)}
        for name, shape in shapes.items():
            v = getattr(self, name)
            if v is not None and tuple(np.shape(v)) != shape:
                raise ValueError(f"Trajectory.{name} must be {shape} (T={t} steps, N={n} robots), "
                                 f"got {tuple(np.shape(v))}")
        if not (isinstance(self.dt, (int, float)) and self.dt > 0):
            raise ValueError(f"Trajectory.dt must be > 0, got {self.dt!r}")


# ---------------------------------------------------------------------------------------------------- phases
def phases(contact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(touchdowns, lift-offs): step indices where a (T,) contact sequence turns on / off (the first step is
    neither: its phase began before the window)."""
    c = np.asarray(contact, dtype=bool)
    d = np.diff(c.astype(np.int8))
    return np.flatnonzero(d == 1) + 1, np.flatnonzero(d == -1) + 1


def _complete(starts: np.ndarray, ends: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) of each phase that begins at a `starts` index and ends at the next `ends` index after it."""
    out = []
    for s in starts:
        later = ends[ends > s]
        if later.size:
            out.append((int(s), int(later[0])))
    return out


def foot_phases(foot_z: np.ndarray, contact: np.ndarray, dt: float) -> dict:
    """One foot's (T,) sequences -> stride frequency [Hz] (None below two touchdowns), lists of complete stance
    and swing durations [s] and swing heights [m] (over the foot's median height in stance), and duty factor."""
    td, lo = phases(contact)
    stance = [(e - s) * dt for s, e in _complete(td, lo)]
    swings = _complete(lo, td)
    c = np.asarray(contact, dtype=bool)
    ground = float(np.median(foot_z[c])) if c.any() else math.nan
    heights = [float(np.max(foot_z[s:e])) - ground for s, e in swings]
    freq = (td.size - 1) / ((td[-1] - td[0]) * dt) if td.size >= 2 else None
    return {"stride_frequency_hz": freq, "stance_s": stance, "swing_s": [(e - s) * dt for s, e in swings],
            "swing_height_m": heights, "duty_factor": float(c.mean())}


# ---------------------------------------------------------------------------------------------------- trunk
def quat_matrices(q_xyzw: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions xyzw -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)  # fmt: skip


def biped_frame(base_quat: np.ndarray) -> np.ndarray:
    """(..., 3, 3) the biped frame's rotation: the trunk's relative to the biped stance's."""
    nominal = quat_matrices(robot.BIPED_BASE_QUAT)
    return quat_matrices(base_quat) @ nominal.T


def roll_pitch(base_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch [rad] of the biped frame (Z-Y-X Euler angles, the SRBD reference's convention)."""
    r = biped_frame(base_quat)
    return np.arctan2(r[..., 2, 1], r[..., 2, 2]), np.arcsin(np.clip(-r[..., 2, 0], -1.0, 1.0))


def biped_rates(base_quat: np.ndarray, ang_vel_world: np.ndarray) -> np.ndarray:
    """(..., 3) angular velocity in the biped frame: [0] the roll rate, [1] the pitch rate."""
    r = biped_frame(base_quat)
    return np.einsum("...ji,...j->...i", r, np.asarray(ang_vel_world, dtype=np.float64))


# ---------------------------------------------------------------------------------------------------- measures
def _mean(values) -> float | None:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else None


def gait_measures(traj: Trajectory) -> dict:
    """The measures of the module docstring: {key: float or None} for SCALAR_MEASURES, plus "joint_range_rad"
    ({joint: float}), "robots" (robots measured), "fallen" and "missing" ({key: why None})."""
    keep = np.ones(traj.base_height.shape[1], dtype=bool) if traj.alive is None else np.asarray(traj.alive, bool)
    ids = np.flatnonzero(keep)
    out: dict = {"robots": int(ids.size), "fallen": int((~keep).sum()), "missing": dict(traj.missing)}
    if ids.size == 0:
        out.update({k: None for k, _ in SCALAR_MEASURES})
        out["joint_range_rad"] = {j: None for j in JOINT_LABELS}
        out["missing"]["all"] = "no robot stayed up through the window"
        return out
    dt = traj.dt
    freqs, stance, swing, heights, duty = [], [], [], [], []
    for i in ids:
        f = [foot_phases(traj.foot_z[:, i, k], traj.contact[:, i, k], dt) for k in range(2)]
        sf = [p["stride_frequency_hz"] for p in f]
        freqs.append(sum(sf) if all(x is not None for x in sf) else None)
        for p in f:
            stance += p["stance_s"]
            swing += p["swing_s"]
            heights += p["swing_height_m"]
            duty.append(p["duty_factor"])
    out["step_frequency_hz"] = _mean(freqs)
    out["swing_height_m"] = _mean(heights)
    out["stance_duration_s"] = _mean(stance)
    out["swing_duration_s"] = _mean(swing)
    out["duty_factor"] = _mean(duty)
    for key in ("step_frequency_hz", "swing_height_m", "stance_duration_s", "swing_duration_s"):
        if out[key] is None:
            out["missing"].setdefault(key, "no complete gait phase (or fewer than two touchdowns per foot)")

    jp = traj.joint_pos[:, ids]
    out["joint_range_rad"] = dict(zip(JOINT_LABELS, (jp.max(0) - jp.min(0)).mean(0).tolist()))
    out["base_height_m"] = float(traj.base_height[:, ids].mean())
    roll, pitch = roll_pitch(traj.base_quat[:, ids])
    rates = biped_rates(traj.base_quat[:, ids], traj.base_ang_vel[:, ids])
    for name, a, rate in (("roll", roll, rates[..., 0]), ("pitch", pitch, rates[..., 1])):
        out[f"trunk_{name}_std_deg"] = float(np.degrees(a.std(0)).mean())
        out[f"trunk_{name}_p2p_deg"] = float(np.degrees(a.max(0) - a.min(0)).mean())
        out[f"trunk_{name}_rate_std"] = float(rate.std(0).mean())
    speed = traj.forward_speed[:, ids].mean(0)
    out["forward_speed_mps"] = float(speed.mean())

    if traj.foot_fz is None:
        for key in ("fz_rl_n", "fz_rr_n", "fz_asymmetry_pct"):
            out[key] = None
            out["missing"].setdefault(key, "no contact forces")
    else:
        fz = traj.foot_fz[:, ids].astype(np.float64)
        a = asymmetry_of_means(float(fz[..., FEET.index("RL")].mean()), float(fz[..., FEET.index("RR")].mean()))
        out["fz_rl_n"], out["fz_rr_n"], out["fz_asymmetry_pct"] = a["mean_fz_rl"], a["mean_fz_rr"], a["asymmetry_pct"]
    if traj.power is None:
        out["power_per_metre_jpm"] = None
        out["missing"].setdefault("power_per_metre_jpm", "no joint torques")
    else:
        power = traj.power[:, ids].astype(np.float64).mean(0)
        moving = speed > 0.05  # per metre is meaningless for a robot standing still
        out["power_per_metre_jpm"] = _mean((power[moving] / speed[moving]).tolist())
        if out["power_per_metre_jpm"] is None:
            out["missing"]["power_per_metre_jpm"] = "no robot moved forward"
    return out


# ---------------------------------------------------------------------------------------------------- sources
def clip_trajectory(clip) -> Trajectory:
    """A refgen clip (`refgen.clips.MotionClip`) as a one-robot Trajectory at the clip's frame rate. Contact: the
    foot within CLIP_CONTACT_TOL of its lowest height; no forces or torques (the clips carry neither)."""
    foot_z = np.asarray(clip.foot_pos, dtype=np.float64)[:, :, 2]
    contact = foot_z <= foot_z.min(0, keepdims=True) + CLIP_CONTACT_TOL
    pose = np.asarray(clip.base_pose, dtype=np.float64)
    twist = np.asarray(clip.base_twist, dtype=np.float64)
    fwd = biped_rates(pose[:, 3:7], twist[:, :3])[:, 0]  # the linear velocity in the biped frame, x: forward
    why = "the reference clips carry no {}".format
    return Trajectory(
        dt=1.0 / float(clip.fps),
        foot_z=foot_z[:, None],
        contact=contact[:, None],
        joint_pos=np.asarray(clip.joint_pos, dtype=np.float64)[:, None],
        base_height=pose[:, None, 2],
        base_quat=pose[:, None, 3:7],
        base_ang_vel=twist[:, None, 3:6],
        forward_speed=fwd[:, None],
        contact_source=f"foot within {CLIP_CONTACT_TOL * 1e3:.0f} mm of its lowest height",
        missing={"fz_rl_n": why("contact forces"), "fz_rr_n": why("contact forces"),
                 "fz_asymmetry_pct": why("contact forces"), "power_per_metre_jpm": why("joint torques")},
    )


def rollout(policy, speeds, num_envs: int, seconds: float, warmup_s: float = 1.0, cfg=None, base=None) -> dict:
    """{speed: Trajectory}: `policy` walking on the plane at each commanded speed, `num_envs` robots per speed,
    with eval's protocol (`warp_biped.eval`: env, fixed commands, heading hold; `cfg` an EvalCfg, whose device,
    seed, noise and randomization apply; `base` the EnvCfg to start from, e.g. the checkpoint's). The first
    `warmup_s` seconds are run but not recorded (the start from the standing pose). Contact: a foot's per-step
    mean F_z (Simulator.contact_forces, the mean over the step's substeps) over the env's contact threshold
    (TerminationCfg.contact_force, what the air-time reward counts). Power: the last substep's PD torques times
    the joint velocities after it, once per policy step (the Simulator keeps no per-substep torques)."""
    import torch

    from warp_biped.evaluation import protocol as ev

    cfg = cfg or ev.EvalCfg()
    speeds = tuple(float(s) for s in speeds)
    env = ev.make_eval_env("plane", num_envs * len(speeds), warmup_s + seconds, max(speeds), cfg, base)
    dt = env.step_dt
    steps, skip = int(round(seconds / dt)), int(round(warmup_s / dt))
    if steps < 2:
        raise ValueError(f"seconds must cover at least two policy steps of {dt} s, got {seconds!r}")
    cmd = ev.block_commands(num_envs, speeds, env.device)
    obs = ev.start(env, cmd)
    sim = env.sim
    feet = [robot.RR_FOOT, robot.RL_FOOT]  # FEET order
    threshold = float(env.cfg.termination.contact_force)
    alive = torch.ones(env.num_envs, dtype=torch.bool, device=env.device)
    rec: dict[str, list] = {k: [] for k in ("foot_z", "fz", "joint_pos", "height", "quat", "ang_vel", "speed",
                                            "power")}
    with torch.inference_mode():
        for k in range(skip + steps):
            ev.hold_heading(env, cmd, cfg)
            obs, _, _, _ = env.step(policy(obs))
            alive &= ~env.terminated_buf.bool()
            if k < skip:
                continue
            rec["foot_z"].append(sim.body_q[:, feet, 2].clone())
            rec["fz"].append(sim.contact_forces[:, feet, 2].clone())  # the step's mean over its substeps
            rec["joint_pos"].append(sim.joint_pos.clone())
            rec["height"].append(sim.root_pose[:, 2].clone())
            rec["quat"].append(sim.root_pose[:, 3:7].clone())
            rec["ang_vel"].append(sim.root_vel[:, 3:6].clone())
            rec["speed"].append(env.base_lin_vel[:, 0].clone())
            rec["power"].append((sim.torques * sim.joint_vel).abs().sum(-1))
    arr = {k: torch.stack(v).double().cpu().numpy() for k, v in rec.items()}
    alive = alive.cpu().numpy()
    out = {}
    for b, s in enumerate(speeds):
        ids = slice(b * num_envs, (b + 1) * num_envs)
        out[s] = Trajectory(
            dt=dt, foot_z=arr["foot_z"][:, ids], contact=arr["fz"][:, ids] > threshold,
            joint_pos=arr["joint_pos"][:, ids], base_height=arr["height"][:, ids], base_quat=arr["quat"][:, ids],
            base_ang_vel=arr["ang_vel"][:, ids], forward_speed=arr["speed"][:, ids], foot_fz=arr["fz"][:, ids],
            power=arr["power"][:, ids], alive=alive[ids],
            contact_source=f"per-step mean F_z > {threshold:g} N (TerminationCfg.contact_force)")
    return out
