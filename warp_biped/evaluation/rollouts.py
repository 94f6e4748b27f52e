"""The evaluation's rollouts: the Table II cells of a terrain, the push test and the Fig. 3/4 traces, each on an
env of `warp_biped.evaluation.protocol`."""

from __future__ import annotations

import numpy as np
import torch

from warp_biped.config import EnvCfg
from warp_biped.evaluation import metrics
from warp_biped.evaluation.protocol import (
    EvalCfg,
    block_commands,
    forbidden_contacts,
    ground_rise,
    hold_heading,
    make_eval_env,
    push_hidden,
    start,
)
from warp_biped.robot import RL_FOOT, RR_FOOT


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
        obs, _, _, _ = env.step(policy(push_hidden(obs, cfg)))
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
        obs, _, _, _ = env.step(policy(push_hidden(obs, cfg)))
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
