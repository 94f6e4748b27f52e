"""How much of the teacher's latent the student recovers from its observation history, per latent dimension.

The student acts (DAgger-style, as in distillation); at every step after a warm-up both the teacher latent
l = [z_terrain, z_privileged] and the student's estimate are recorded; R^2 = 1 - MSE / Var(teacher) per
dimension. Run: python tools/student_latent_r2.py [--teacher teacher] [--student student] [--terrain rough]
"""

from __future__ import annotations

import argparse


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--teacher", default="teacher", help="teacher checkpoint (default: the shipped one)")
    p.add_argument("--student", default="student", help="student checkpoint (default: the shipped one)")
    p.add_argument("--terrain", default="rough")
    p.add_argument("--num_envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--warmup", type=int, default=100, help="steps before recording (the history fills up)")
    p.add_argument("--device", default="cpu")
    a = p.parse_args()
    if a.steps <= a.warmup:
        p.error(f"--steps ({a.steps}) must exceed --warmup ({a.warmup})")

    import torch
    import warp as wp

    from warp_biped import BipedEnv
    from warp_biped.policies import load_policy
    from warp_biped.train import set_threads

    wp.config.log_level = wp.LOG_WARNING
    set_threads()
    teacher, student = load_policy(a.teacher, a.device), load_policy(a.student, a.device)
    cfg = student.env_cfg
    cfg.num_envs, cfg.device, cfg.terrain = a.num_envs, a.device, a.terrain
    env = BipedEnv(cfg)
    obs = env.get_observations()
    zt, zs = [], []
    with torch.inference_mode():
        for k in range(a.steps):
            if k >= a.warmup:
                zt.append(teacher.model.latent(obs).clone())
                zs.append(student.model.latent(obs).clone())
            obs, _, _, _ = env.step(student(obs))
    zt, zs = torch.cat(zt), torch.cat(zs)
    err = (zs - zt).pow(2)
    r2 = 1.0 - err.mean(0) / zt.var(0).clamp(min=1e-12)
    nt = teacher.model.terrain_latent_dim  # the latent is [z_terrain, z_privileged]
    for name, sl in (("terrain", slice(0, nt)), ("privileged", slice(nt, None))):
        vals = " ".join(f"{v:.2f}" for v in r2[sl].tolist())
        print(f"{name:10s} MSE {err[:, sl].mean():.3f}  R^2 per dimension: {vals}")


if __name__ == "__main__":
    main()
