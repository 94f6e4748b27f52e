"""AMP pieces: discriminator, reference sampler, gradient penalty, replay buffer, checkpoints."""

import copy

import numpy as np
import pytest
import torch

torch.set_num_threads(1)

from rsl_rl.runners import OnPolicyRunner  # noqa: E402
from toy_env import AMP_DIM, ToyBipedEnv, synthetic_clips  # noqa: E402

from warp_biped.amp import AMPPPO, Discriminator  # noqa: E402
from warp_biped.amp_data import MotionLibrary, ReplayBuffer  # noqa: E402


def test_discriminator_separates_reference_from_random():
    torch.manual_seed(0)
    clips, fps = synthetic_clips()
    lib = MotionLibrary(clips, fps, dt=0.02)
    ref_s, ref_next = lib.sample(256)
    pol_s, pol_next = 1.5 * torch.randn(256, AMP_DIM), 1.5 * torch.randn(256, AMP_DIM)
    # Small hidden layers keep the test fast; the architecture is the same code path as [1024, 512]
    disc = Discriminator(AMP_DIM, hidden_dims=(128, 64), style_reward_weight=1.0, grad_penalty_coef=10.0)
    disc.update_normalization(ref_s, ref_next, pol_s, pol_next)
    opt = torch.optim.Adam(disc.parameters(), lr=1e-3)
    for _ in range(300):
        loss, info = disc.compute_loss(ref_s, ref_next, pol_s, pol_next)
        opt.zero_grad()
        loss.backward()
        opt.step()
    _, info = disc.compute_loss(ref_s, ref_next, pol_s, pol_next)
    assert info["acc_ref"] > 0.9 and info["acc_policy"] > 0.9
    assert disc.style_reward(ref_s, ref_next).mean() > 0.8
    assert disc.style_reward(pol_s, pol_next).mean() < 0.3
    # The weight scales the reward and the reward is never negative
    disc.style_reward_weight = 0.5
    r = disc.style_reward(pol_s, pol_next)
    assert r.min() >= 0.0 and r.max() <= 0.5


def test_default_discriminator_architecture():
    disc = Discriminator(31)
    linears = [m for m in disc.mlp if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(62, 1024), (1024, 512), (512, 1)]
    assert disc(torch.zeros(5, 31), torch.zeros(5, 31)).shape == (5,)


def test_reference_interpolation_matches_hand_computation():
    rng = np.random.default_rng(0)
    frames = rng.normal(size=(12, AMP_DIM)).astype(np.float32)
    fps, dt = 30.0, 0.02
    lib = MotionLibrary([frames], [fps], dt=dt)
    torch.manual_seed(3)
    s, s_next = lib.sample(500)
    torch.manual_seed(3)
    _, times = lib.sample_times(500)

    def interp(t):
        f = t * fps
        i = min(int(np.floor(f)), frames.shape[0] - 2)
        a = f - i
        return (1 - a) * frames[i] + a * frames[i + 1]

    t_np = times.double().numpy()
    assert t_np.min() >= 0.0 and t_np.max() <= (frames.shape[0] - 1) / fps - dt + 1e-6
    exp_s = np.stack([interp(t) for t in t_np])
    exp_next = np.stack([interp(t + dt) for t in t_np])
    np.testing.assert_allclose(s.numpy(), exp_s, atol=1e-5)
    np.testing.assert_allclose(s_next.numpy(), exp_next, atol=1e-5)


def test_reference_time_in_float_seconds():
    # A clip moving at 1 unit/s: a pair is exactly dt apart in time (no whole-second rounding, no slow motion)
    fps, dt = 50.0, 0.02
    t = np.arange(121, dtype=np.float32) / fps  # 2.4 s
    frames = np.repeat(t[:, None], AMP_DIM, axis=1)
    lib = MotionLibrary([frames], [fps], dt=dt)
    s, s_next = lib.sample(1000)
    np.testing.assert_allclose((s_next - s).numpy(), dt, atol=1e-5)
    assert s.max() > 2.0  # the whole 2.4 s clip is visited
    assert abs(lib.durations.item() - 2.4) < 1e-6


def test_reference_pairs_never_cross_clip_ends():
    fps, dt = 30.0, 0.02
    short = np.repeat(np.arange(3, dtype=np.float32)[:, None], AMP_DIM, axis=1)  # values 0..2, 3 frames
    other = 100.0 + short
    lib = MotionLibrary([short, other], [fps, fps], dt=dt)
    s, s_next = lib.sample(20000)
    in_a = (s <= 2.0).all(-1)
    assert torch.equal(in_a, (s_next <= 2.0).all(-1))  # both frames in the same clip
    assert ((s >= 0) & (s_next <= 102.0)).all() and ((s <= 2.0) | (s >= 100.0)).all()
    # Frame value grows 1 per frame: the pair spans exactly dt * fps frames, never wraps past the end
    np.testing.assert_allclose((s_next - s).numpy(), dt * fps, atol=1e-4)
    assert (s_next[in_a] <= 2.0 + 1e-6).all() and (s_next[~in_a] <= 102.0 + 1e-6).all()


def test_reference_uses_all_clips_weighted_by_duration():
    fps = 50.0
    clips = [np.full((n, AMP_DIM), float(i), dtype=np.float32) for i, n in enumerate([51, 101, 151])]  # 1, 2, 3 s
    lib = MotionLibrary(clips, [fps] * 3, dt=0.02)
    torch.manual_seed(0)
    s, _ = lib.sample(30000)
    frac = torch.bincount(s[:, 0].round().long(), minlength=3).float() / 30000
    np.testing.assert_allclose(frac.numpy(), [1 / 6, 2 / 6, 3 / 6], atol=0.015)


def test_gradient_penalty_matches_finite_differences():
    torch.manual_seed(0)
    disc = Discriminator(2, hidden_dims=(5,), activation="elu", grad_penalty_coef=10.0).double()
    x = torch.randn(7, 4, dtype=torch.float64)
    gp = disc.gradient_penalty(x)
    eps = 1e-6
    grads = torch.zeros_like(x)
    with torch.no_grad():
        for j in range(x.shape[1]):
            dx = torch.zeros_like(x)
            dx[:, j] = eps
            grads[:, j] = (disc.score(x + dx) - disc.score(x - dx)) / (2 * eps)
    expected = 0.5 * 10.0 * grads.pow(2).sum(-1).mean()
    assert torch.allclose(gp, expected, rtol=1e-6, atol=1e-9)
    # Linear discriminator: grad = w, penalty = alpha / 2 * ||w||^2
    lin = Discriminator(2, hidden_dims=(3,), activation="identity").double()
    w = lin.mlp[2].weight @ lin.mlp[0].weight
    assert torch.allclose(lin.gradient_penalty(x), 5.0 * w.pow(2).sum())
    # The penalty is differentiable w.r.t. the weights (double backprop)
    gp.backward()
    assert disc.mlp[0].weight.grad.abs().sum() > 0


def test_replay_buffer_ring_wraps():
    buf = ReplayBuffer(1, capacity=5)
    buf.insert(torch.arange(3.0)[:, None], -torch.arange(3.0)[:, None])
    assert len(buf) == 3 and buf.ptr == 3
    buf.insert(torch.arange(3.0, 7.0)[:, None], -torch.arange(3.0, 7.0)[:, None])
    assert len(buf) == 5 and buf.ptr == 2
    assert buf.states.flatten().tolist() == [5.0, 6.0, 2.0, 3.0, 4.0]
    assert torch.equal(buf.next_states, -buf.states)
    buf.insert(torch.arange(10.0, 17.0)[:, None], torch.zeros(7, 1))  # more than capacity: newest 5 survive
    assert sorted(buf.states.flatten().tolist()) == [12.0, 13.0, 14.0, 15.0, 16.0] and len(buf) == 5
    s, s_next = buf.sample(50)
    assert s.shape == (50, 1) and set(s.flatten().tolist()) <= {12.0, 13.0, 14.0, 15.0, 16.0}


def test_replay_buffer_state_holds_only_filled_rows(tmp_path):
    """A part-filled buffer saves its filled rows only (not the whole capacity) and round-trips, also through
    torch.save; a state larger than the capacity is a clear error."""
    buf = ReplayBuffer(2, capacity=1000)
    buf.insert(torch.randn(30, 2), torch.randn(30, 2))
    torch.save(buf.state_dict(), tmp_path / "buf.pt")
    assert (tmp_path / "buf.pt").stat().st_size < 30 * 2 * 2 * 4 + 2000, "a view would save all 1000 rows"
    back = ReplayBuffer(2, capacity=1000)
    back.load_state_dict(torch.load(tmp_path / "buf.pt"))
    assert len(back) == 30 and back.ptr == 30 and torch.equal(back.states, buf.states)
    assert torch.equal(back.next_states, buf.next_states)
    buf.insert(torch.randn(2000, 2), torch.randn(2000, 2))  # full: every row
    assert buf.state_dict()["states"].shape == (1000, 2)
    with pytest.raises(ValueError, match="1000 rows.*capacity 10 "):
        ReplayBuffer(2, capacity=10).load_state_dict(buf.state_dict())


def _amp_cfg(lib):
    return {
        "num_steps_per_env": 8,
        "save_interval": 100,
        "obs_groups": {"actor": ["policy"], "critic": ["policy", "privileged"]},
        "algorithm": {
            "class_name": "warp_biped.amp:AMPPPO",
            "num_learning_epochs": 1,
            "num_mini_batches": 2,
            "amp_cfg": {
                "motion_library": lib,
                "hidden_dims": [64, 32],
                "mini_batch_size": 64,
                "num_mini_batches": 2,
                "learning_rate": 1e-3,
            },
        },
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": [32],
            "distribution_cfg": {"class_name": "GaussianDistribution"},
        },
        "critic": {"class_name": "MLPModel", "hidden_dims": [32]},
    }


def _flat(sd, prefix=""):
    out = {}
    for k, v in sd.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        elif isinstance(v, (list, tuple)):
            out.update(_flat(dict(enumerate(v)), f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _assert_same(a, b):
    fa, fb = _flat(a), _flat(b)
    assert fa.keys() == fb.keys()
    for k in fa:
        if isinstance(fa[k], torch.Tensor):
            assert torch.equal(fa[k], fb[k]), k
        else:
            assert fa[k] == fb[k], k


def test_checkpoint_round_trip_restores_discriminator(tmp_path):
    torch.manual_seed(0)
    clips, fps = synthetic_clips()
    lib = MotionLibrary(clips, fps)
    runner = OnPolicyRunner(ToyBipedEnv(num_envs=8), _amp_cfg(lib), log_dir=None, device="cpu")
    runner.learn(2)
    alg: AMPPPO = runner.alg
    assert alg.discriminator.normalizer.count > 0 and len(alg.disc_optimizer.state) > 0
    path = tmp_path / "model.pt"
    runner.save(str(path))

    torch.manual_seed(1)
    fresh = OnPolicyRunner(ToyBipedEnv(num_envs=8, seed=1), _amp_cfg(lib), log_dir=None, device="cpu")
    assert not torch.equal(fresh.alg.discriminator.mlp[0].weight, alg.discriminator.mlp[0].weight)
    fresh.load(str(path))
    _assert_same(fresh.alg.discriminator.state_dict(), alg.discriminator.state_dict())
    _assert_same(fresh.alg.disc_optimizer.state_dict(), alg.disc_optimizer.state_dict())
    assert torch.equal(fresh.alg.discriminator.normalizer.mean, alg.discriminator.normalizer.mean)
    assert fresh.current_learning_iteration == runner.current_learning_iteration

    # Resumed training continues identically: same batch, same step, same weights
    ref = lib.sample(64)
    pol = (torch.randn(64, AMP_DIM), torch.randn(64, AMP_DIM))
    for a in (alg, fresh.alg):
        loss, _ = a.discriminator.compute_loss(*ref, *pol)
        a.disc_optimizer.zero_grad()
        loss.backward()
        a.disc_optimizer.step()
    _assert_same(fresh.alg.discriminator.state_dict(), alg.discriminator.state_dict())


def test_ampppo_rejects_missing_motion():
    cfg = _amp_cfg(None)
    cfg["algorithm"]["amp_cfg"].pop("motion_library")
    with pytest.raises(ValueError, match="motion"):
        OnPolicyRunner(ToyBipedEnv(num_envs=4), copy.deepcopy(cfg), log_dir=None, device="cpu")


def test_motion_library_from_files_uses_refgen_loader(monkeypatch):
    # refgen's loader is imported lazily; a stand-in module checks the contract (.amp_frames, .fps)
    import sys
    import types

    clips, fps = synthetic_clips(num_clips=2)
    fake = types.ModuleType("warp_biped.refgen.clips")
    fake.load_clip = lambda path: types.SimpleNamespace(amp_frames=clips[int(path)], fps=fps[int(path)])
    monkeypatch.setitem(sys.modules, "warp_biped.refgen", types.ModuleType("warp_biped.refgen"))
    monkeypatch.setitem(sys.modules, "warp_biped.refgen.clips", fake)
    lib = MotionLibrary.from_files(["0", "1"], dt=0.02)
    assert lib.num_clips == 2 and lib.obs_dim == AMP_DIM
    assert torch.equal(lib.frames[: len(clips[0])], torch.as_tensor(clips[0]))
