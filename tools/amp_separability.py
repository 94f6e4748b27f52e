"""Per-feature separability of policy vs reference AMP transitions (issue 40, item 1: the measurement).

Rolls out a policy on the plane (CPU by default), collects its AMP transitions (s_t, s_t+1) as training does
(s_t from the "amp" observation group before the step, s_t+1 from ``extras["amp_obs_next"]``, the pre-reset state),
samples as many reference transitions from the MotionLibrary of the training clips, and reports per AMP feature:

- mean and std in the policy and the reference sets (s_t);
- the AUC of that feature alone, for s_t, for s_t+1, and for the pair (the larger of the two one-feature AUCs
  is a lower bound on the pair's; the pair's AUC here is that of the pair's mean, (s_t + s_t+1) / 2, plus the AUC
  of the difference s_t+1 - s_t, the feature's per-step change), and the AUC of |s_t - median_ref|, which sees a
  difference of spread where the means agree; AUCs are folded to >= 0.5 (0.5: inseparable, 1.0: a threshold on
  that feature alone separates the sets);
- the standardized mean difference under the discriminator's own normalizer, (mean_pol - mean_ref) / sigma_norm,
  and under the reference's own spread, (mean_pol - mean_ref) / std_ref;
- the trained discriminator's input-gradient magnitude by feature: mean |dD/dx| with x the normalized input
  (both halves, s_t and s_t+1), over the policy set, the reference set, and both.

Also the discriminator's accuracy on each set (d > 0 on reference, d < 0 on policy) and the style reward
max(0, 1 - 0.25 (d - 1)^2) (unweighted, max 1) on the policy set.

``--levers`` retrains fresh discriminators offline on the collected sets (a CPU proxy for what the discriminator
can learn, not a training run): the campaign's architecture and optimizer, a few hundred steps, held-out accuracy,
for feature drops, reference noise, normalizer statistics, weight decay and gradient penalty.

Run: PYTHONPATH=. python tools/amp_separability.py [--checkpoint assets/a1/campaign/teacher.pt]
     [--policy PATH] [--num_envs 32] [--steps 300] [--warmup 50] [--speeds 0.5,1.5 | train] [--stochastic]
     [--levers] [--out JSON] [--md MD]
The markdown's "## Findings" section (hand-written) is kept when the tables are regenerated.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import subprocess
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CHECKPOINT = "assets/a1/campaign/teacher.pt"
FINDINGS = "## Findings"  #: a section of the markdown from this heading on is kept when the tables are rewritten

_JOINTS = ("RR_hip", "RR_thigh", "RR_calf", "RL_hip", "RL_thigh", "RL_calf")
#: names of the 31 AMP dims in kernels/amp_frames.py's layout
FEATURE_NAMES = (
    [f"q_{j}" for j in _JOINTS]
    + [f"qd_{j}" for j in _JOINTS]
    + [f"foot_{f}_{a}" for f in ("RR", "RL") for a in "xyz"]
    + [f"footvel_{f}_{a}" for f in ("RR", "RL") for a in "xyz"]
    + [f"base_linvel_{a}" for a in "xyz"]
    + [f"base_angvel_{a}" for a in "xyz"]
    + ["base_height"]
)
assert len(FEATURE_NAMES) == 31


def _group_of(i: int) -> str:
    from warp_biped.kernels.amp_frames import AMP_SLICES

    for name, s in AMP_SLICES.items():
        if s.start <= i < s.stop:
            return name
    raise IndexError(i)


# ------------------------------------------------------------------------------------------------------- statistics
def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """P(pos > neg) + 0.5 P(pos == neg) by ranks (Mann-Whitney U), ties given their mean rank."""
    pos = np.asarray(pos, dtype=np.float64).ravel()
    neg = np.asarray(neg, dtype=np.float64).ravel()
    x = np.concatenate([pos, neg])
    order = np.argsort(x, kind="mergesort")
    xs = x[order]
    ranks = np.empty(len(x), dtype=np.float64)
    # mean rank (1-based) over each run of ties
    starts = np.r_[0, np.flatnonzero(np.diff(xs)) + 1]
    ends = np.r_[starts[1:], len(xs)]
    mean_rank = 0.5 * (starts + ends - 1) + 1.0
    ranks[order] = np.repeat(mean_rank, ends - starts)
    n1, n0 = len(pos), len(neg)
    u = ranks[:n1].sum() - n1 * (n1 + 1) / 2.0
    return float(u / (n1 * n0))


def folded_auc(a: np.ndarray, b: np.ndarray) -> float:
    v = auc(a, b)
    return max(v, 1.0 - v)


# ------------------------------------------------------------------------------------------------------- collection
def _commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                             check=True)
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def collect_policy(policy, env_cfg, num_envs: int, steps: int, speeds: tuple[float, float] | None, seed: int,
                   warmup: int = 0):
    """(s_t, s_t+1) of every env and step after the first `warmup` steps, each (steps * num_envs, 31), and the env's
    step dt. (Every env starts from a reset at step 0; training's rollouts hold few such first steps.)"""
    from warp_biped.env import BipedEnv

    commands = env_cfg.commands
    if speeds is not None:  # forward speed in [lo, hi], no lateral or yaw command
        commands = dataclasses.replace(commands, lin_vel_x=tuple(speeds), lin_vel_y=(0.0, 0.0),
                                       ang_vel_yaw=(0.0, 0.0))
    cfg = dataclasses.replace(env_cfg, num_envs=num_envs, device="cpu", seed=seed, terrain="plane",
                              terrain_curriculum=False, commands=commands)
    env = BipedEnv(cfg)
    obs = env.reset()
    states, nexts = [], []
    with torch.inference_mode():
        for k in range(warmup + steps):
            s = obs["amp"].clone()
            obs, _, _, extras = env.step(policy(obs))
            if k < warmup:
                continue
            states.append(s)
            nexts.append(extras["amp_obs_next"].clone())
    return torch.cat(states).float(), torch.cat(nexts).float(), float(env.step_dt)


def load_discriminator(ck: dict, tc):
    from warp_biped.amp import Discriminator

    disc = Discriminator(31, hidden_dims=tuple(tc.amp.hidden_dims), style_reward_weight=1.0,
                         grad_penalty_coef=tc.amp.grad_penalty_coef)
    disc.load_state_dict(ck["discriminator_state_dict"])
    return disc.eval()


def disc_stats(disc, s, sn) -> dict:
    """Scores, input gradients (normalized input, (B, 62)) and style rewards of one set."""
    x = disc.normalize(s, sn).detach().requires_grad_(True)
    d = disc.score(x)
    (g,) = torch.autograd.grad(d.sum(), x)
    d = d.detach()
    style = torch.clamp(1.0 - 0.25 * (d - 1.0) ** 2, min=0.0)
    return {"d": d, "grad": g.abs(), "style": style}


# ------------------------------------------------------------------------------------------------------- levers
def train_fresh(pol_s, pol_n, ref_s, ref_n, *, steps=300, batch=512, hidden=(1024, 512), lr=1e-4, wd=0.0,
                gp=10.0, keep=None, ref_noise=None, shared_noise=False, norm="pooled", seed=0) -> dict:
    """A fresh discriminator trained `steps` Adam steps on the first half of each set (as AMPPPO trains it: least
    squares, gradient penalty on reference, normalizer updated from both sets after each step), evaluated on the
    second half. keep: feature indices kept; ref_noise: (31,) std of Gaussian noise on reference samples (train and
    test); shared_noise: one draw offsets s_t and s_t+1 alike; norm: "pooled" (training's: both sets), "reference"
    (reference samples only), "clip" (pooled, each std clamped at >= 0.25 x the median std over features)."""
    from warp_biped.amp import Discriminator

    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    keep = list(range(31)) if keep is None else list(keep)
    sets = [t[:, keep] for t in (pol_s, pol_n, ref_s, ref_n)]
    half = pol_s.shape[0] // 2
    tr = [t[:half] for t in sets]
    te = [t[half:] for t in sets]
    noise = None if ref_noise is None else torch.as_tensor(ref_noise, dtype=torch.float32)[keep]

    def noisy_pair(rs, rn):
        if noise is None:
            return rs, rn
        e = noise * torch.randn(rs.shape, generator=g)
        # shared: one draw offsets s_t and s_t+1 alike (the pair's change stays the clip's)
        return rs + e, rn + (e if shared_noise else noise * torch.randn(rn.shape, generator=g))

    disc = Discriminator(len(keep), hidden_dims=hidden, grad_penalty_coef=gp)
    opt = torch.optim.Adam(disc.parameters(), lr=lr, weight_decay=wd)
    n = tr[0].shape[0]
    for _ in range(steps):
        i = torch.randint(0, n, (batch,), generator=g)
        j = torch.randint(0, tr[2].shape[0], (batch,), generator=g)
        ps, pn = tr[0][i], tr[1][i]
        rs, rn = noisy_pair(tr[2][j], tr[3][j])
        loss, _ = disc.compute_loss(rs, rn, ps, pn)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if norm == "reference":
            disc.update_normalization(rs, rn)
        else:
            disc.update_normalization(ps, pn, rs, rn)
        if norm == "clip":  # no normalized unit finer than 0.25 of the pooled spread's median over features
            st = disc.normalizer._std
            st.clamp_(min=float(st.median()) * 0.25)
    with torch.no_grad():
        d_pol = disc(te[0], te[1])
        d_ref = disc(*noisy_pair(te[2], te[3]))
    return {
        "acc_policy": float((d_pol < 0).float().mean()),
        "acc_reference": float((d_ref > 0).float().mean()),
        "style_reward_policy": float(torch.clamp(1 - 0.25 * (d_pol - 1) ** 2, min=0).mean()),
    }


def run_levers(pol_s, pol_n, ref_s, ref_n, ranked: list[int], steps: int, hidden, narrow: list[int]) -> list[dict]:
    names = FEATURE_NAMES
    pol_std = pol_s.std(0)
    ref_std = ref_s.std(0)
    # noise that widens each reference feature to the policy's spread (zero where the reference is already wider)
    fill = (pol_std.pow(2) - ref_std.pow(2)).clamp(min=0).sqrt()
    ang = [27, 28, 29]
    height = [30]
    top = ranked[:5]
    all_i = list(range(31))
    base = {"steps": steps, "hidden": hidden}
    variants = [
        ("baseline: all 31 features, campaign discriminator settings", {}),
        ("drop base_angvel_xyz", {"keep": [i for i in all_i if i not in ang]}),
        ("drop base_height", {"keep": [i for i in all_i if i not in height]}),
        ("drop base_angvel_xyz + base_height", {"keep": [i for i in all_i if i not in ang + height]}),
        (f"drop the top-5 single-feature AUC features ({', '.join(names[i] for i in top)})",
         {"keep": [i for i in all_i if i not in top]}),
        ("reference noise: 0.5 x policy std per feature", {"ref_noise": 0.5 * pol_std}),
        ("reference noise: 1.0 x policy std per feature", {"ref_noise": 1.0 * pol_std}),
        ("reference noise: 0.5 x policy std, one draw for s_t and s_t+1", {"ref_noise": 0.5 * pol_std,
                                                                          "shared_noise": True}),
        ("reference noise: sqrt(std_pol^2 - std_ref^2), one draw for s_t and s_t+1",
         {"ref_noise": fill, "shared_noise": True}),
        (f"drop the narrow-reference features ({', '.join(names[i] for i in narrow)})",
         {"keep": [i for i in all_i if i not in narrow]}),
        ("drop the narrow-reference features + base_height",
         {"keep": [i for i in all_i if i not in narrow + height]}),
        ("normalizer: reference samples only", {"norm": "reference"}),
        ("normalizer: pooled, std clamped >= 0.25 x median std", {"norm": "clip"}),
        ("weight decay 1e-2", {"wd": 1e-2}),
        ("gradient penalty 100 (x10)", {"gp": 100.0}),
        ("discriminator 64x64", {"hidden": (64, 64)}),
        ("discriminator 64x64 + gradient penalty 100 + widening noise",
         {"hidden": (64, 64), "gp": 100.0, "ref_noise": fill, "shared_noise": True}),
    ]
    out = []
    for label, kw in variants:
        t0 = time.time()
        r = train_fresh(pol_s, pol_n, ref_s, ref_n, **{**base, **kw})
        r["lever"] = label
        r["seconds"] = round(time.time() - t0, 1)
        print(f"[levers] {label}: acc_pol {r['acc_policy']:.3f} acc_ref {r['acc_reference']:.3f} "
              f"style {r['style_reward_policy']:.3f} ({r['seconds']} s)", flush=True)
        out.append(r)
    return out


# ------------------------------------------------------------------------------------------------------- analysis
def analyse(pol_s, pol_n, ref_s, ref_n, disc) -> dict:
    P, Pn, R, Rn = (t.numpy().astype(np.float64) for t in (pol_s, pol_n, ref_s, ref_n))
    sig = disc.normalizer._std.detach().numpy().reshape(-1).astype(np.float64)
    mu_norm = disc.normalizer._mean.detach().numpy().reshape(-1).astype(np.float64)
    sp, sr = disc_stats(disc, pol_s, pol_n), disc_stats(disc, ref_s, ref_n)
    gp, gr = sp["grad"].numpy(), sr["grad"].numpy()
    feats = []
    for i, name in enumerate(FEATURE_NAMES):
        mp, mr = P[:, i].mean(), R[:, i].mean()
        stdp, stdr = P[:, i].std(), R[:, i].std()
        g_pol = 0.5 * (gp[:, i].mean() + gp[:, 31 + i].mean())
        g_ref = 0.5 * (gr[:, i].mean() + gr[:, 31 + i].mean())
        feats.append({
            "index": i,
            "name": name,
            "group": _group_of(i),
            "mean_policy": mp, "std_policy": stdp, "mean_reference": mr, "std_reference": stdr,
            "auc_s": folded_auc(P[:, i], R[:, i]),
            "auc_s_next": folded_auc(Pn[:, i], Rn[:, i]),
            "auc_pair_mean": folded_auc(0.5 * (P[:, i] + Pn[:, i]), 0.5 * (R[:, i] + Rn[:, i])),
            "auc_delta": folded_auc(Pn[:, i] - P[:, i], Rn[:, i] - R[:, i]),
            # spread, not location: |x - median_ref| alone (a reference narrower than the policy separates here)
            "auc_abs_dev": folded_auc(np.abs(P[:, i] - np.median(R[:, i])), np.abs(R[:, i] - np.median(R[:, i]))),
            "std_ratio_policy_reference": stdp / max(stdr, 1e-12),
            "auc_single": 0.0,  # filled below: max of the location and spread AUCs
            "normalizer_mean": mu_norm[i], "normalizer_std": sig[i],
            "smd_normalizer": (mp - mr) / sig[i],
            "std_ratio_normalized": (stdp / sig[i], stdr / sig[i]),
            "smd_reference_std": (mp - mr) / max(stdr, 1e-12),
            "grad_abs_policy": float(g_pol), "grad_abs_reference": float(g_ref),
            "grad_abs_both": float(0.5 * (g_pol + g_ref)),
        })
    for f in feats:
        f["auc_single"] = max(f["auc_s"], f["auc_abs_dev"])
    # share of the total input-gradient magnitude
    tot = sum(f["grad_abs_both"] for f in feats)
    for f in feats:
        f["grad_share"] = f["grad_abs_both"] / tot
    d_pol, d_ref = sp["d"], sr["d"]
    return {
        "features": feats,
        "discriminator": {
            "acc_policy": float((d_pol < 0).float().mean()),
            "acc_reference": float((d_ref > 0).float().mean()),
            "d_policy_mean": float(d_pol.mean()), "d_reference_mean": float(d_ref.mean()),
            "style_reward_policy_mean": float(sp["style"].mean()),
            "style_reward_reference_mean": float(sr["style"].mean()),
            "frac_policy_style_positive": float((sp["style"] > 0).float().mean()),
            "normalizer_count": float(disc.normalizer.count),
        },
    }


def narrow_features(feats: list[dict], ratio: float = 2.5) -> list[int]:
    """Features whose policy std is more than `ratio` times the reference's."""
    return [f["index"] for f in feats if f["std_ratio_policy_reference"] > ratio]


def _f(v, nd=3):
    if abs(v) >= 1e4 or (v != 0 and abs(v) < 10 ** -nd):
        return f"{v:.2e}"
    return f"{v:.{nd}f}"


def markdown(res: dict) -> str:
    m = res["meta"]
    d = res["discriminator"]
    lines = [
        "# AMP separability: policy vs reference transitions, per feature",
        "",
        f"Generated by `tools/amp_separability.py` (JSON: `{m['json']}`). Device {m['device']}, {m['date']}, "
        f"commit {m['commit']}. Policy `{m['policy']}`, discriminator of `{m['checkpoint']}` (its normalizer "
        f"included). N = {m['n_policy']} policy transitions ({m['num_envs']} envs x {m['steps']} steps on the "
        f"plane after {m['warmup']} uncollected steps from the reset, {m.get('actions', 'mean')} actions, "
        f"commands {m['commands']}) and N = {m['n_reference']} reference transitions from "
        f"{', '.join(Path(p).name for p in m['motion_files'])} at dt = {m['dt']} s.",
        "",
        "## Discriminator on both sets",
        "",
        "| accuracy, reference | accuracy, policy | mean d, reference | mean d, policy | style reward, policy "
        "(unweighted, max 1) | policy pairs with style > 0 |",
        "|---|---|---|---|---|---|",
        f"| {d['acc_reference']:.4f} | {d['acc_policy']:.4f} | {d['d_reference_mean']:.3f} | "
        f"{d['d_policy_mean']:.3f} | {d['style_reward_policy_mean']:.4f} | {d['frac_policy_style_positive']:.4f} |",
        "",
        "## Per feature, sorted by the larger of AUC s_t and AUC |x - med_ref|",
        "",
        "AUC: of that feature alone, folded to >= 0.5. SMD_norm: (mean_pol - mean_ref) / the discriminator "
        "normalizer's std. AUC |x - med_ref|: of the distance to the reference's median (spread, not location). "
        "SMD_ref: the same over the reference's own std. |dD/dx|: mean over both sets of the "
        "trained discriminator's input gradient with respect to the normalized input (mean of the s_t and s_t+1 "
        "halves); share: of the sum over features. AUC delta: of s_t+1 - s_t.",
        "",
        "| # | feature | mean pol | std pol | mean ref | std ref | AUC s_t | AUC s_t+1 | AUC pair mean | "
        "AUC delta | AUC \\|x - med_ref\\| | std pol / std ref | norm std | SMD_norm | SMD_ref | \\|dD/dx\\| | share |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for f in sorted(res["features"], key=lambda f: -f["auc_single"]):
        lines.append(
            f"| {f['index']} | {f['name']} | {_f(f['mean_policy'])} | {_f(f['std_policy'])} | "
            f"{_f(f['mean_reference'])} | {_f(f['std_reference'])} | {f['auc_s']:.3f} | {f['auc_s_next']:.3f} | "
            f"{f['auc_pair_mean']:.3f} | {f['auc_delta']:.3f} | {f['auc_abs_dev']:.3f} | "
            f"{_f(f['std_ratio_policy_reference'], 1)} | {_f(f['normalizer_std'])} | "
            f"{_f(f['smd_normalizer'], 2)} | {_f(f['smd_reference_std'], 1)} | {_f(f['grad_abs_both'])} | "
            f"{f['grad_share']:.3f} |")
    if res.get("levers"):
        lv = res["levers"]
        lines += [
            "",
            "## Levers, offline proxy",
            "",
            f"A fresh discriminator per row, trained {m['lever_steps']} Adam steps (batch 512, lr 1e-4 unless "
            "stated, gradient penalty 10, the campaign's 1024x512 unless stated) on the first half of each "
            "collected set and scored on the second half. This is a CPU proxy for how easily a discriminator "
            "separates these fixed sets, not a training run: the policy does not adapt.",
            "",
            "| lever | accuracy, policy (held out) | accuracy, reference (held out) | style reward, policy |",
            "|---|---|---|---|",
        ]
        for r in lv:
            lines.append(f"| {r['lever']} | {r['acc_policy']:.3f} | {r['acc_reference']:.3f} | "
                         f"{r['style_reward_policy']:.3f} |")
    return "\n".join(lines) + "\n"


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT, help="training state with discriminator_state_dict")
    ap.add_argument("--policy", default=None, help="policy to roll out (default: the checkpoint's actor)")
    ap.add_argument("--num_envs", type=int, default=32)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--speeds", default="0.5,1.5",
                    help="forward-speed range lo,hi with no lateral/yaw command; 'train': the checkpoint's commands")
    ap.add_argument("--warmup", type=int, default=50, help="steps after the reset that are not collected")
    ap.add_argument("--stochastic", action="store_true",
                    help="sample actions from the policy's distribution, as training's rollouts do (default: mean)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--levers", action="store_true", help="offline lever proxies (fresh discriminators)")
    ap.add_argument("--lever_steps", type=int, default=300)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="docs/data/amp_separability.json")
    ap.add_argument("--md", default="docs/amp_separability.md", help="markdown table ('' for none)")
    return ap


def main(argv=None) -> dict:
    a = _parser().parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)

    from warp_biped import checkpoints
    from warp_biped.amp_data import MotionLibrary
    from warp_biped.paths import default_motion_files
    from warp_biped.policies import load_policy

    ck = checkpoints.read_checkpoint(a.checkpoint, map_location="cpu", what="--checkpoint")
    if "discriminator_state_dict" not in ck:
        raise SystemExit(f"--checkpoint {a.checkpoint!r} has no discriminator_state_dict")
    env_cfg, tc = checkpoints.saved_configs(ck, a.checkpoint, "--checkpoint")
    policy_path = a.policy or a.checkpoint
    policy = load_policy(policy_path, device="cpu", what="--policy")
    if a.stochastic:
        model = policy.model

        def policy(obs):  # noqa: F811 - training's exploration noise
            with torch.inference_mode():
                return model(obs, stochastic_output=True)
    speeds = None if a.speeds == "train" else tuple(float(v) for v in a.speeds.split(","))
    t0 = time.time()
    pol_s, pol_n, dt = collect_policy(policy, env_cfg, a.num_envs, a.steps, speeds, a.seed, a.warmup)
    print(f"[amp_separability] {pol_s.shape[0]} policy transitions in {time.time() - t0:.0f} s", flush=True)
    files = list(tc.amp.motion_files) or default_motion_files()
    lib = MotionLibrary.from_files(files, dt=dt)
    ref_s, ref_n = lib.sample(pol_s.shape[0])
    disc = load_discriminator(ck, tc)
    res = analyse(pol_s, pol_n, ref_s, ref_n, disc)
    ranked = [f["index"] for f in sorted(res["features"], key=lambda f: -f["auc_single"])]
    if a.levers:
        res["levers"] = run_levers(pol_s, pol_n, ref_s, ref_n, ranked, a.lever_steps, tuple(tc.amp.hidden_dims),
                                   narrow_features(res["features"]))
    c = env_cfg.commands
    res["meta"] = {
        "device": "CPU", "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
        "commit": _commit(), "checkpoint": a.checkpoint, "policy": policy_path,
        "num_envs": a.num_envs, "steps": a.steps, "warmup": a.warmup,
        "n_policy": int(pol_s.shape[0]), "n_reference": int(ref_s.shape[0]),
        "commands": (f"v_x U({speeds[0]}, {speeds[1]}) m/s, no lateral or yaw" if speeds else
                     f"as in training: v_x {c.lin_vel_x}, v_y {c.lin_vel_y}, yaw {c.ang_vel_yaw}"),
        "motion_files": [str(Path(p).relative_to(ROOT)) if Path(p).is_absolute() and ROOT in Path(p).parents
                         else str(p) for p in files],
        "dt": dt, "style_reward_weight_trained": tc.amp.style_reward_weight, "seed": a.seed,
        "lever_steps": a.lever_steps if a.levers else None, "actions": "sampled" if a.stochastic else "mean",
        "json": a.out,
    }
    res = _jsonable(res)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(res, indent=1) + "\n")
    if a.md:
        text = markdown(res)
        old = Path(a.md).read_text() if Path(a.md).is_file() else ""
        if FINDINGS in old:  # the hand-written reading of the numbers stays below the regenerated tables
            text += "\n" + old[old.index(FINDINGS):]
        Path(a.md).write_text(text)
    for f in sorted(res["features"], key=lambda f: -f["auc_single"])[:8]:
        print(f"  {f['name']:>18}: AUC {f['auc_s']:.3f}  SMD_norm {f['smd_normalizer']:+.2f}  "
              f"grad share {f['grad_share']:.3f}", flush=True)
    d = res["discriminator"]
    print(f"  acc_ref {d['acc_reference']:.4f} acc_pol {d['acc_policy']:.4f} style {d['style_reward_policy_mean']:.4f}")
    return res


if __name__ == "__main__":
    main()
