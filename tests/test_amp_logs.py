"""AMP's training log: accuracies and the style reward under AMP/ tags (not rsl-rl's losses), the style share
against a hand computation from the rollout; the reference-noise lever."""

import math
import sys
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

from rsl_rl.runners import OnPolicyRunner  # noqa: E402
from toy_env import AMP_DIM, ToyBipedEnv, synthetic_clips  # noqa: E402

from warp_biped.amp_data import MotionLibrary  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from tb_to_csv import scalars  # noqa: E402

CLASSES = {"rsl_rl": "warp_biped.amp:AMPPPO", "fused": "warp_biped.learning.ppo_amp:FusedAMPPPO"}
AMP_TAGS = ("AMP/accuracy_reference", "AMP/accuracy_policy", "AMP/style_reward", "AMP/style_share",
            "AMP/style_reward_of_max", "AMP/task_reward")


def _cfg(lib, class_name, **amp):
    return {
        "num_steps_per_env": 8,
        "save_interval": 100,
        "obs_groups": {"actor": ["policy"], "critic": ["policy", "privileged"]},
        "algorithm": {
            "class_name": class_name,
            "num_learning_epochs": 1,
            "num_mini_batches": 2,
            "amp_cfg": {"motion_library": lib, "hidden_dims": [32, 32], "mini_batch_size": 64,
                        "num_mini_batches": 2, "learning_rate": 1e-3, "style_reward_weight": 0.5, **amp},
        },
        "actor": {"class_name": "MLPModel", "hidden_dims": [32],
                  "distribution_cfg": {"class_name": "GaussianDistribution"}},
        "critic": {"class_name": "MLPModel", "hidden_dims": [32]},
    }


@pytest.mark.parametrize("which", list(CLASSES))
def test_amp_metrics_logged_by_name_and_style_share_matches_rollout(which, tmp_path, capsys):
    torch.manual_seed(0)
    clips, fps = synthetic_clips()
    runner = OnPolicyRunner(ToyBipedEnv(num_envs=8), _cfg(MotionLibrary(clips, fps), CLASSES[which]),
                            log_dir=str(tmp_path), device="cpu")
    alg = runner.alg
    rollout = {"task": [], "style": []}
    per_iter, returned = [], []
    step, update = alg.process_env_step, alg.update

    def rec_step(obs, rewards, dones, extras):
        rollout["task"].append(rewards.clone())
        step(obs, rewards, dones, extras)
        rollout["style"].append(alg.style_rewards.clone())

    def rec_update():
        out = update()
        task, style = torch.cat(rollout["task"]).double(), torch.cat(rollout["style"]).double()
        per_iter.append({"share": float(style.sum() / (task.sum() + style.sum())), "style": float(style.mean()),
                         "task": float(task.mean()), "logged": dict(alg.amp_logs)})
        returned.append(out)
        rollout["task"].clear()
        rollout["style"].clear()
        return out

    alg.process_env_step, alg.update = rec_step, rec_update
    runner.learn(2)
    runner.logger.writer.flush()  # rsl-rl closes only its own LogWriter kinds, not tensorboard's SummaryWriter
    console = capsys.readouterr().out

    # update() hands rsl-rl losses only; the metrics are not among them
    for out in returned:
        assert not any(k.startswith("AMP/") for k in out)
        assert {"amp_loss", "amp_grad_penalty", "surrogate"} <= out.keys()
        assert not {"amp_acc_ref", "amp_acc_policy", "style_reward"} & out.keys()
    tags = scalars(tmp_path)
    for tag in AMP_TAGS:
        assert set(tags[tag]) == {0, 1}, tag
        assert f"{tag}:" in console, tag
    for gone in ("Loss/amp_acc_ref", "Loss/amp_acc_policy", "Loss/style_reward", "Loss/AMP/style_share"):
        assert gone not in tags, gone
    assert "Episode/AMP/style_share" not in tags and "acc_ref loss" not in console
    assert "Loss/amp_loss" in tags  # the discriminator's loss is a loss
    for it, rec in enumerate(per_iter):
        assert rec["share"] > 0.0 and rec["style"] > 0.0  # a real rollout, not an empty sum
        logged = tags["AMP/style_share"][it]
        assert logged == pytest.approx(rec["share"], rel=1e-5)
        assert rec["logged"]["AMP/style_share"] == pytest.approx(rec["share"], rel=1e-5)
        assert tags["AMP/style_reward"][it] == pytest.approx(rec["style"], rel=1e-5)
        assert tags["AMP/style_reward_of_max"][it] == pytest.approx(rec["style"] / 0.5, rel=1e-5)
        assert tags["AMP/task_reward"][it] == pytest.approx(rec["task"], rel=1e-5, abs=1e-6)
        for acc in ("AMP/accuracy_reference", "AMP/accuracy_policy"):
            assert 0.0 <= tags[acc][it] <= 1.0
            assert tags[acc][it] == pytest.approx(rec["logged"][acc], abs=1e-6)
    assert not math.isnan(per_iter[-1]["logged"]["AMP/accuracy_policy"])


def _known_normalizer(alg, std):
    """The discriminator normalizer fed samples of per-feature spread `std` (AMP_DIM,)."""
    g = torch.Generator().manual_seed(5)
    x = torch.randn(4096, AMP_DIM, generator=g) * std
    alg.discriminator.update_normalization(x)
    return alg.discriminator.normalizer.std


@pytest.mark.parametrize("which", list(CLASSES))
def test_reference_noise_changes_expert_batch_with_configured_spread(which):
    torch.manual_seed(0)
    clips, fps = synthetic_clips()
    lib = MotionLibrary(clips, fps)
    clean_runner = OnPolicyRunner(ToyBipedEnv(num_envs=4), _cfg(lib, CLASSES[which]), log_dir=None, device="cpu")
    noisy_runner = OnPolicyRunner(ToyBipedEnv(num_envs=4), _cfg(lib, CLASSES[which], reference_noise_std=0.5),
                                  log_dir=None, device="cpu")
    spread = torch.logspace(-2, 0.5, AMP_DIM)  # 0.01 .. 3.2: features of very different units
    n = 20000
    # off by default: the expert batch is the clips' interpolated frames, bit for bit
    clean = clean_runner.alg
    assert clean.motion_library.noise is None
    _known_normalizer(clean, spread)
    torch.manual_seed(1)
    s, s_next = clean.motion_library.sample(n)
    torch.manual_seed(1)
    ids, t = clean.motion_library.sample_times(n)
    assert torch.equal(s, lib.frame_at(ids, t)) and torch.equal(s_next, lib.frame_at(ids, t + lib.dt))

    alg = noisy_runner.alg
    assert lib.noise is None  # the caller's library stays clean
    # before the normalizer has seen data its std is a placeholder: no noise yet
    torch.manual_seed(2)
    s0, _ = alg.motion_library.sample(64)
    torch.manual_seed(2)
    ids0, t0 = alg.motion_library.sample_times(64)
    assert torch.equal(s0, lib.frame_at(ids0, t0))
    norm_std = _known_normalizer(alg, spread)
    torch.manual_seed(3)
    s, s_next = alg.motion_library.sample(n)
    torch.manual_seed(3)
    ids, t = alg.motion_library.sample_times(n)
    eps, eps_next = s - lib.frame_at(ids, t), s_next - lib.frame_at(ids, t + lib.dt)
    torch.testing.assert_close(eps_next, eps, rtol=0, atol=1e-5)  # one draw per pair: the transition is kept
    ratio = eps.double().std(0) / (0.5 * norm_std.double())
    assert ratio.min() > 0.97 and ratio.max() < 1.03, ratio
    assert (eps.double().mean(0).abs() < 4 * 0.5 * norm_std.double() / n**0.5).all()
    # and the discriminator's own steps train on the noisy batch
    seen = []
    disc_loss = alg.discriminator.compute_loss
    if which == "rsl_rl":
        alg.discriminator.compute_loss = lambda *a: (seen.append(a[0].clone()), disc_loss(*a))[1]
    else:
        step = alg._disc_step
        alg._disc_step = lambda: (seen.append(alg._disc_batch[0].clone()), step())[1]
        alg._disc_step_run = alg._disc_step
    alg.replay_buffer.insert(torch.randn(64, AMP_DIM), torch.randn(64, AMP_DIM))
    torch.manual_seed(4)
    alg.update_discriminator()
    assert len(seen) == 2
    lo, hi = torch.stack([torch.as_tensor(c).min(0).values for c in clips]), \
        torch.stack([torch.as_tensor(c).max(0).values for c in clips])
    outside = (seen[0] < lo.min(0).values) | (seen[0] > hi.max(0).values)
    assert outside.any()  # clean reference frames never leave the clips' range


def test_reference_noise_config_default_and_bounds():
    from warp_biped.amp_data import ReferenceNoise
    from warp_biped.config import EnvCfg
    from warp_biped.learning.config import TrainCfg
    from warp_biped.learning.rsl_cfg import runner_cfg

    tc = TrainCfg()
    assert tc.amp.reference_noise_std == 0.0
    tc.amp.motion_files = ("walk.npz",)
    assert runner_cfg(tc, EnvCfg())["algorithm"]["amp_cfg"]["reference_noise_std"] == 0.0
    tc.amp.reference_noise_std = 0.3
    assert runner_cfg(tc, EnvCfg())["algorithm"]["amp_cfg"]["reference_noise_std"] == 0.3
    for bad in (-0.1, 1.5, float("nan")):
        tc.amp.reference_noise_std = bad
        with pytest.raises(ValueError, match="TrainCfg.amp.reference_noise_std"):
            tc.validate()
        with pytest.raises(ValueError, match="reference_noise_std"):
            ReferenceNoise(bad, None)
