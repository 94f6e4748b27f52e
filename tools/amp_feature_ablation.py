"""Offline: which AMP feature groups let a discriminator tell a policy's transitions from the reference clips.

Rolls out a checkpoint (default: the shipped teacher) on the plane, samples as many reference pairs from the
shipped clips, prints each group's standard deviation in both, then trains a fresh least-squares discriminator
(warp_biped.amp.Discriminator, gradient penalty 10) on all 31 features, on all but one group at a time, and on the
base angular velocity alone; prints its held-out accuracy on reference / policy pairs and the policy's mean style
reward (of 1). Run: python tools/amp_feature_ablation.py [--checkpoint teacher] [--num_envs 64] [--steps 250]
"""

from __future__ import annotations

import argparse

GROUPS = {"joint pos": range(0, 6), "joint vel": range(6, 12), "foot pos": range(12, 18), "foot vel": range(18, 24),
          "base lin vel": range(24, 27), "base ang vel": range(27, 30), "base height": range(30, 31)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default="teacher")
    p.add_argument("--num_envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=250)
    p.add_argument("--updates", type=int, default=600, help="discriminator updates per feature set")
    a = p.parse_args()

    import torch
    import warp as wp

    from warp_biped import BipedEnv
    from warp_biped.amp import Discriminator, MotionLibrary
    from warp_biped.paths import default_motion_files
    from warp_biped.policies import load_policy

    wp.config.log_level = wp.LOG_WARNING
    torch.set_num_threads(1)
    torch.manual_seed(0)
    policy = load_policy(a.checkpoint)
    cfg = policy.env_cfg
    cfg.num_envs, cfg.device, cfg.terrain = a.num_envs, "cpu", "plane"
    env = BipedEnv(cfg)
    obs = env.get_observations()
    s_list, n_list = [], []
    with torch.inference_mode():
        for k in range(a.steps):
            s = obs["amp"].clone()
            obs, _, done, extras = env.step(policy(obs))
            if k >= 50:  # past the first episodes' start-up
                keep = ~done.bool()
                s_list.append(s[keep])
                n_list.append(extras["amp_obs_next"][keep].clone())
    pol_s, pol_n = torch.cat(s_list), torch.cat(n_list)
    ref_s, ref_n = MotionLibrary.from_files(default_motion_files(), dt=env.step_dt).sample(len(pol_s))
    print(f"{len(pol_s)} policy pairs, as many reference pairs; std per group (policy | reference):")
    for g, idx in GROUPS.items():
        cols = list(idx)
        print(f"  {g:13s} {pol_s[:, cols].std(0).numpy().round(3)} | {ref_s[:, cols].std(0).numpy().round(3)}")
    n = len(pol_s)
    perm = torch.randperm(n)
    train_ids, test_ids = perm[: n * 3 // 4], perm[n * 3 // 4:]

    def fit(cols: list[int]) -> tuple[float, float, float]:
        disc = Discriminator(len(cols), hidden_dims=(256, 128), grad_penalty_coef=10.0)
        opt = torch.optim.Adam(disc.parameters(), 1e-3)
        disc.update_normalization(ref_s[:, cols], pol_s[:, cols])
        for _ in range(a.updates):
            b = train_ids[torch.randint(len(train_ids), (512,))]
            loss, _ = disc.compute_loss(ref_s[b][:, cols], ref_n[b][:, cols], pol_s[b][:, cols], pol_n[b][:, cols])
            opt.zero_grad()
            loss.backward()
            opt.step()
        t = test_ids
        with torch.no_grad():
            d_ref = disc(ref_s[t][:, cols], ref_n[t][:, cols])
            d_pol = disc(pol_s[t][:, cols], pol_n[t][:, cols])
            style = disc.style_reward(pol_s[t][:, cols], pol_n[t][:, cols]).mean()
        return float((d_ref > 0).float().mean()), float((d_pol < 0).float().mean()), float(style)

    print("held-out accuracy on reference / policy pairs, policy's mean style reward:")
    sets = {"all 31": list(range(31))}
    sets.update({f"without {g}": [c for c in range(31) if c not in set(idx)] for g, idx in GROUPS.items()})
    sets["base ang vel only"] = list(GROUPS["base ang vel"])
    for name, cols in sets.items():
        ref_acc, pol_acc, style = fit(cols)
        print(f"  {name:22s} {100 * ref_acc:5.1f} % / {100 * pol_acc:5.1f} %   style {style:.2f}")


if __name__ == "__main__":
    main()
