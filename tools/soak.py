"""Soak: many env steps under full randomization, kicks and force pushes, counting what must never happen.

For each configuration (terrain x policy x contact mode) it steps N envs for S steps and reports:
  - non-finite values per field (observation groups, rewards, AMP next state, joint state): how many rows, in
    which worlds (the first few), at which first step;
  - mujoco_warp's overflow bits per world (constraint rows past njmax, narrow/broad phase, solver iteration limits),
    the most constraint rows and contacts any world used against njmax / nconmax, and Newton's contact buffer
    (contacts found against rigid_contact_max);
  - the deepest ground penetration of any contact (m), and resets per terrain type.
Everything is accumulated on the device; the host reads it once at the end of each configuration.

python tools/soak.py --device cuda --num_envs 16384 --steps 610 --terrains rough plane --policies random teacher \
    --contacts feet all --out soak.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

FIELDS = ("policy", "privileged", "height_scan", "amp", "history", "reward", "amp_obs_next", "joint_q", "joint_qd")


class NonFinite:
    """Per-field counts of rows (worlds) holding a NaN or inf, the worlds involved and the first step seen."""

    def __init__(self, num_envs: int, device):
        import torch

        self.rows = {f: torch.zeros((), dtype=torch.long, device=device) for f in FIELDS}
        self.worlds = {f: torch.zeros(num_envs, dtype=torch.bool, device=device) for f in FIELDS}
        self.first = {f: torch.full((), -1, dtype=torch.long, device=device) for f in FIELDS}

    def update(self, step: int, values: dict) -> None:
        import torch

        for f, v in values.items():
            bad = ~torch.isfinite(v.reshape(v.shape[0], -1)).all(dim=1)
            self.rows[f] += bad.sum()
            self.worlds[f] |= bad
            self.first[f] = torch.where((self.first[f] < 0) & bad.any(), torch.full_like(self.first[f], step),
                                        self.first[f])

    def report(self) -> dict:
        out = {}
        for f in FIELDS:
            worlds = self.worlds[f].nonzero().flatten().tolist()
            out[f] = {"rows": int(self.rows[f]), "worlds": len(worlds), "first_worlds": worlds[:8],
                      "first_step": int(self.first[f])}
        return out


def make_env(terrain: str, contacts: str, num_envs: int, device: str, seed: int):
    from warp_biped.config import EnvCfg, RandomizationCfg
    from warp_biped.env import BipedEnv

    cfg = EnvCfg(num_envs=num_envs, device=device, seed=seed, terrain=terrain, terrain_contacts=contacts,
                 # kicks or force pushes (up to 150 N) every 2-4 s: several per episode, not one in 8-15 s
                 randomization=RandomizationCfg(push_interval=(2.0, 4.0), push_force=(20.0, 150.0)))
    if terrain == "rough":  # the whole grid, hardest levels included, not just where the curriculum starts
        cfg.terrain_curriculum = True
    return BipedEnv(cfg)


def make_policy(name: str, env):
    import torch

    if name == "random":
        gen = torch.Generator(device=env.device).manual_seed(0)
        return lambda obs: torch.randn(env.num_envs, env.num_actions, generator=gen, device=env.device) * 1.5
    from warp_biped import policies

    policy = policies.load_policy(name, device=env.device)
    return lambda obs: policy(obs)


def _spread_over_levels(env) -> None:
    """Robots on every level of the grid in turn (the curriculum would start them on the low ones)."""
    import torch

    cur = env.terrain.curriculum
    env.terrain.set_levels(torch.arange(env.num_envs, device=cur.levels.device) % cur.num_rows)


def soak(terrain: str, policy_name: str, contacts: str, num_envs: int, steps: int, device: str, seed: int = 0) -> dict:
    import torch
    import warp as wp

    t0 = time.perf_counter()
    env = make_env(terrain, contacts, num_envs, device, seed)
    if terrain == "rough":
        _spread_over_levels(env)
    act = make_policy(policy_name, env)
    obs = env.reset()
    build_s = time.perf_counter() - t0
    dev = env.rew_buf.device
    nonfinite = NonFinite(num_envs, dev)
    data = env.sim.solver.mjw_data
    njmax, nconmax = env.cfg.constraint_budget()
    overflow = torch.zeros(num_envs, dtype=torch.int32, device=dev)
    max_rows = torch.zeros((), dtype=torch.int32, device=dev)
    max_contacts = torch.zeros((), dtype=torch.long, device=dev)
    contacts_found = torch.zeros((), dtype=torch.int32, device=dev)
    deepest = torch.zeros((), device=dev)
    resets = torch.zeros(num_envs, device=dev)
    newton_contacts = getattr(env.sim, "contacts", None)
    rigid_max = int(newton_contacts.rigid_contact_max) if newton_contacts is not None else 0
    nefc = wp.to_torch(data.nefc)
    ovf = wp.to_torch(data.overflow) if hasattr(data, "overflow") else None
    nacon = wp.to_torch(data.nacon)
    con_world = wp.to_torch(data.contact.worldid)
    con_dist = wp.to_torch(data.contact.dist)
    pool = con_world.shape[0]
    slots = torch.arange(pool, device=dev)
    rigid_count = wp.to_torch(newton_contacts.rigid_contact_count) if newton_contacts is not None else None
    t1 = time.perf_counter()
    with torch.inference_mode():
        for k in range(steps):
            obs, rew, done, extras = env.step(act(obs))
            vals = {g: obs[g] for g in ("policy", "privileged", "height_scan", "amp", "history")}
            vals.update(reward=rew, amp_obs_next=extras["amp_obs_next"], joint_q=env.sim.joint_q,
                        joint_qd=env.sim.joint_qd)
            nonfinite.update(k, vals)
            resets += done.float()
            if ovf is not None:
                overflow |= ovf
            max_rows = torch.maximum(max_rows, nefc.max())
            n = nacon[0].clamp(max=pool)
            live = slots < n
            counts = torch.bincount(torch.where(live, con_world, 0), weights=live.float(), minlength=num_envs)
            max_contacts = torch.maximum(max_contacts, counts.max().long())
            deepest = torch.minimum(deepest, torch.where(live, con_dist, torch.zeros_like(con_dist)).min())
            if rigid_count is not None:
                contacts_found = torch.maximum(contacts_found, rigid_count[0])
    if dev.type == "cuda":
        torch.cuda.synchronize()
    step_s = time.perf_counter() - t1
    report = {
        "terrain": terrain, "policy": policy_name, "contacts": contacts, "num_envs": num_envs, "steps": steps,
        "env_steps": num_envs * steps, "build_s": round(build_s, 1), "step_s": round(step_s, 1),
        "nonfinite": nonfinite.report(),
        "nonfinite_rows_total": int(sum(int(v) for v in nonfinite.rows.values())),
        "njmax": njmax, "nconmax": nconmax, "max_constraint_rows": int(max_rows),
        "max_contacts_per_world": int(max_contacts), "mujoco_contact_pool": pool,
        "newton_contacts_max_found": int(contacts_found), "newton_rigid_contact_max": rigid_max,
        "newton_contact_overflow": bool(rigid_max and int(contacts_found) > rigid_max),
        "deepest_penetration_m": round(-float(deepest), 4),
        "resets": int(resets.sum()),
    }
    if ovf is not None:
        import mujoco_warp as mjw

        report["overflow_worlds"] = {flag.name: int(((overflow & int(flag)) != 0).sum())
                                     for flag in mjw.OverflowType if flag.name not in ("NONE", "ALL") and flag.value}
    if env.terrain is not None:
        types = env.terrain.grid.col_types
        cur = env.terrain.curriculum
        by_type: dict[str, int] = {}
        for c, name in enumerate(types):
            by_type[name] = by_type.get(name, 0) + int(resets[cur.types == c].sum())
        report["resets_by_type"] = by_type
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--num_envs", type=int, default=16)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--terrains", nargs="+", default=["rough", "plane"], choices=["rough", "plane"])
    ap.add_argument("--policies", nargs="+", default=["random", "teacher"],
                    help="random, or a policy eval/play read (teacher, student, a path)")
    ap.add_argument("--contacts", nargs="+", default=["feet", "all"], choices=["feet", "all"],
                    help="feet: training's ground contacts; all: every shape collides, as eval judges")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="JSON report (written after every configuration)")
    a = ap.parse_args(argv)
    for name in ("num_envs", "steps"):
        if getattr(a, name) <= 0:
            ap.error(f"--{name} must be a positive integer, got {getattr(a, name)}")
    from warp_biped.checks import check_device

    try:
        check_device(a.device)
    except ValueError as e:
        ap.error(str(e))
    import torch
    import warp as wp

    torch.set_num_threads(1)
    wp.config.log_level = wp.LOG_WARNING
    reports = []
    for terrain in a.terrains:
        for contacts in a.contacts:
            for policy in a.policies:
                r = soak(terrain, policy, contacts, a.num_envs, a.steps, a.device, a.seed)
                reports.append(r)
                bad = r["nonfinite_rows_total"]
                print(f"{terrain:6s} {contacts:4s} {policy:8s}: {r['env_steps']:,} env steps in {r['step_s']} s, "
                      f"non-finite rows {bad}, rows {r['max_constraint_rows']}/{r['njmax']}, contacts "
                      f"{r['max_contacts_per_world']}/{r['nconmax']}, overflow worlds "
                      f"{ {k: v for k, v in r.get('overflow_worlds', {}).items() if v} }, deepest "
                      f"{r['deepest_penetration_m']} m, resets {r['resets']}", flush=True)
                if a.out:
                    a.out.write_text(json.dumps({"device": str(a.device), "reports": reports}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
