"""Regularized online adaptation of the teacher latent (warp_biped/adaptation.py) on the toy env."""

import pytest
import torch

torch.set_num_threads(1)

from rsl_rl.runners import DistillationRunner, OnPolicyRunner  # noqa: E402
from test_models import fill_history, make_student, make_teacher, student_train_cfg, teacher_train_cfg  # noqa: E402
from toy_env import ToyBipedEnv, synthetic_clips  # noqa: E402

from warp_biped.adaptation import LatentAdaptation  # noqa: E402
from warp_biped.amp_data import MotionLibrary  # noqa: E402
from warp_biped.learning.config import TrainCfg  # noqa: E402
from warp_biped.learning.rsl_cfg import runner_cfg  # noqa: E402


def _teacher_and_obs(n=32, seed=0):
    torch.manual_seed(seed)
    env = ToyBipedEnv(num_envs=n, seed=seed)
    obs = fill_history(env)
    teacher = make_teacher(obs)
    teacher.update_normalization(obs)
    teacher.update_normalization(fill_history(env, 5))  # a normalizer that is not the identity
    return teacher, obs


def _grads(model):
    return {k: p.grad.clone() for k, p in model.named_parameters() if p.grad is not None}


def test_regularization_gradient_is_that_of_the_loss_term():
    """PPO's backward through the hooked latent gets exactly d(coef mean|l - sg(l_hat)|^2)/dl on top."""
    teacher, obs = _teacher_and_obs()
    ad = LatentAdaptation(teacher, obs["history"].shape[1:], "cpu", coef=0.7, ramp_updates=0)
    teacher(obs).pow(2).sum().backward()  # the hook adds the regularization
    hooked = _grads(teacher)
    teacher.zero_grad(set_to_none=True)
    teacher.latent_regularizer = None
    with torch.no_grad():
        target = ad.estimate(obs["history"])
    loss = teacher(obs).pow(2).sum() + 0.7 * (teacher.latent(obs) - target).pow(2).mean()
    loss.backward()
    explicit = _grads(teacher)
    assert hooked.keys() == explicit.keys()
    for k in explicit:
        torch.testing.assert_close(hooked[k], explicit[k], rtol=1e-5, atol=1e-7, msg=k)
    enc = [k for k in explicit if k.startswith(("terrain_encoder", "privileged_encoder"))]
    teacher.zero_grad(set_to_none=True)
    teacher(obs).pow(2).sum().backward()  # no regularizer: the encoders' gradients differ, so the term acted
    assert any(not torch.allclose(_grads(teacher)[k], explicit[k]) for k in enc)


def test_match_scale_pulls_toward_the_estimate_rescaled_to_the_latent():
    """match_scale: the hooked gradient is that of coef |l - sg(r(l_hat))|^2, where r moves l_hat to l's per-dimension
    batch mean and spread; r's output has exactly those statistics."""
    teacher, obs = _teacher_and_obs()
    ad = LatentAdaptation(teacher, obs["history"].shape[1:], "cpu", coef=0.7, ramp_updates=0, match_scale=True)
    teacher(obs).pow(2).sum().backward()
    hooked = _grads(teacher)
    teacher.zero_grad(set_to_none=True)
    teacher.latent_regularizer = None
    with torch.no_grad():
        z0 = teacher.latent(obs)
        raw = ad.estimate(obs["history"])
        target = 2.0 * raw + 3.0  # r forgets any affine change of the estimate
        r = LatentAdaptation.rescaled(target, z0)
        torch.testing.assert_close(r, LatentAdaptation.rescaled(raw, z0), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(r.mean(0), z0.mean(0), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(r.std(0), z0.std(0), rtol=1e-4, atol=1e-5)
    loss = teacher(obs).pow(2).sum() + 0.7 * (teacher.latent(obs) - r).pow(2).mean()
    loss.backward()
    explicit = _grads(teacher)
    for k in explicit:
        torch.testing.assert_close(hooked[k], explicit[k], rtol=1e-5, atol=1e-7, msg=k)
    teacher.zero_grad(set_to_none=True)
    (teacher(obs).pow(2).sum() + 0.7 * (teacher.latent(obs) - raw).pow(2).mean()).backward()
    assert any(not torch.allclose(_grads(teacher)[k], explicit[k]) for k in explicit), "differs from the plain pull"


def test_no_regularization_before_the_ramp_or_outside_training():
    teacher, obs = _teacher_and_obs()
    teacher(obs).pow(2).sum().backward()
    plain = _grads(teacher)
    teacher.zero_grad(set_to_none=True)
    ad = LatentAdaptation(teacher, obs["history"].shape[1:], "cpu", coef=2.0, ramp_updates=10)
    assert ad.current_coef() == 0.0
    teacher(obs).pow(2).sum().backward()
    for k, g in _grads(teacher).items():
        assert torch.equal(g, plain[k]), k
    ad.updates_done = 5
    assert ad.current_coef() == pytest.approx(1.0)
    ad.updates_done = 50
    assert ad.current_coef() == pytest.approx(2.0)
    # after a warm-up with the actor frozen, the ramp starts from 0 when the encoders first train
    ad.ramp_start = 30
    assert [ad.current_coef() for ad.updates_done in (0, 29, 30, 35, 40, 99)] == pytest.approx(
        [0.0, 0.0, 0.0, 1.0, 2.0, 2.0])
    with torch.inference_mode():  # the rollout: nothing to hook, acts as before
        assert teacher(obs).shape == (obs.batch_size[0], 12)
    assert set(teacher.state_dict()) == set(make_teacher(obs).state_dict()), "the regularizer is not a submodule"


def test_adaptation_module_learns_the_latent_and_the_student_starts_from_it():
    teacher, obs = _teacher_and_obs(n=64)
    ad = LatentAdaptation(teacher, obs["history"].shape[1:], "cpu", coef=0.0, num_mini_batches=2, learning_rate=1e-3)
    first = ad.update(obs)
    for _ in range(150):
        last = ad.update(obs)
    assert last["roa_latent_mse"] < 0.2 * first["roa_latent_mse"], (first, last)
    assert 0.0 <= last["roa_terrain_unexplained"] < first["roa_terrain_unexplained"]
    assert last["roa_action_gap"] < first["roa_action_gap"]
    assert ad.updates_done == 151 and last["roa_coef"] == 0.0
    student = make_student(obs)
    student.init_from_teacher(teacher, ad.module.state_dict())
    with torch.no_grad():  # same weights and the same normalized input: the student's estimate is the module's
        torch.testing.assert_close(student.latent(obs), ad.estimate(obs["history"]), rtol=1e-5, atol=1e-6)
    small = LatentAdaptation(make_teacher(obs), obs["history"].shape[1:], "cpu", hidden_dims=(64,))
    with pytest.raises(ValueError, match="memory_encoder_dims"):
        make_student(obs).init_from_teacher(teacher, small.module.state_dict())


def test_bad_adaptation_arguments_are_named():
    teacher, obs = _teacher_and_obs(n=4)
    for kw, word in [({"coef": -1.0}, "coef"), ({"ramp_updates": 1.5}, "ramp_updates"),
                     ({"num_mini_batches": 0}, "num_mini_batches")]:
        with pytest.raises(ValueError, match=word):
            LatentAdaptation(teacher, obs["history"].shape[1:], "cpu", **kw)
    with pytest.raises(ValueError, match="history"):
        LatentAdaptation(teacher, (45, 40), "cpu")
    with pytest.raises(TypeError, match="TeacherModel"):
        LatentAdaptation(make_student(obs), obs["history"].shape[1:], "cpu")
    tc = TrainCfg()
    tc.adaptation.coef = -0.5
    with pytest.raises(ValueError, match="adaptation"):
        tc.validate()
    tc = TrainCfg(amp_enabled=False)
    tc.adaptation.enabled = True
    with pytest.raises(ValueError, match="amp_enabled"):
        tc.validate()


def test_ampppo_trains_saves_and_resumes_the_module_and_a_student_starts_from_it(tmp_path):
    torch.manual_seed(0)
    clips, fps = synthetic_clips()
    cfg = teacher_train_cfg(MotionLibrary(clips, fps, dt=0.02))
    cfg["algorithm"]["adaptation_cfg"] = {"coef": 0.5, "ramp_updates": 1}
    runner = OnPolicyRunner(ToyBipedEnv(num_envs=16), cfg, log_dir=None, device="cpu")
    alg = runner.alg
    assert "history" in alg.storage.observations.keys()
    losses = []
    update = alg.update
    alg.update = lambda: losses.append(update()) or losses[-1]
    runner.learn(3)
    assert [d["roa_coef"] for d in losses] == [0.0, 0.5, 0.5]  # the weight each PPO update used
    assert alg.adaptation.ramp_start == 0
    assert all(d["roa_latent_mse"] > 0 for d in losses)
    path = tmp_path / "model_2.pt"
    runner.save(str(path))
    ck = torch.load(path, weights_only=False)
    assert ck["adaptation_state_dict"]["updates_done"] == 3

    again = OnPolicyRunner(ToyBipedEnv(num_envs=16), cfg, log_dir=None, device="cpu")
    again.load(str(path))
    assert again.alg.adaptation.updates_done == 3
    for k, v in again.alg.adaptation.module.state_dict().items():
        assert torch.equal(v, alg.adaptation.module.state_dict()[k]), k

    student = DistillationRunner(ToyBipedEnv(num_envs=8, seed=1), student_train_cfg(), log_dir=None, device="cpu")
    student.load(str(path))
    for k, v in student.alg.student.memory_encoder.state_dict().items():
        assert torch.equal(v, ck["adaptation_state_dict"]["module"][k]), k


def test_adaptation_ramp_waits_for_the_critic_warmup():
    """With the actor frozen for a fresh critic's warm-up, the module trains but the pull on the teacher's latent
    ramps from 0 only once the actor trains (the first GPU try entered its first actor update at 0.25 of coef)."""
    torch.manual_seed(0)
    clips, fps = synthetic_clips()
    cfg = teacher_train_cfg(MotionLibrary(clips, fps, dt=0.02))
    cfg["algorithm"]["adaptation_cfg"] = {"coef": 0.5, "ramp_updates": 1}
    cfg["algorithm"]["critic_warmup_updates"] = 2
    runner = OnPolicyRunner(ToyBipedEnv(num_envs=16), cfg, log_dir=None, device="cpu")
    losses = []
    update = runner.alg.update
    runner.alg.update = lambda: losses.append(update()) or losses[-1]
    runner.learn(4)
    assert [d["actor_frozen"] for d in losses] == [1.0, 1.0, 0.0, 0.0]
    assert [d["roa_coef"] for d in losses] == [0.0, 0.0, 0.0, 0.5]
    assert all(d["roa_latent_mse"] > 0 for d in losses)  # the module trains through the warm-up


def test_cached_targets_give_the_update_of_per_mini_batch_estimates(monkeypatch):
    """PPO's mini-batches carry l_hat computed once per stored sample instead of the histories: the same update as
    estimating it in every mini-batch from the histories, and no history gathered into them."""
    clips, fps = synthetic_clips()

    def run(cached):
        torch.manual_seed(0)
        cfg = teacher_train_cfg(MotionLibrary(clips, fps, dt=0.02))
        cfg["algorithm"]["adaptation_cfg"] = {"coef": 0.5, "ramp_updates": 1}
        runner = OnPolicyRunner(ToyBipedEnv(num_envs=16), cfg, log_dir=None, device="cpu")
        runner.alg.roa_cached_targets = cached
        seen = []
        ad = runner.alg.adaptation
        regularize = ad.regularize

        def spy(z, obs):  # the mini-batches of updates with the term on (the first one has coef 0: no cache)
            if ad.current_coef() > 0:
                seen.append(sorted(obs.keys()))
            return regularize(z, obs)

        monkeypatch.setattr(ad, "regularize", spy)
        runner.learn(3)
        return runner.alg, seen

    cached, seen_cached = run(True)
    plain, seen_plain = run(False)
    assert seen_cached and all("roa_target" in k and "history" not in k for k in seen_cached)
    assert seen_plain and all("history" in k and "roa_target" not in k for k in seen_plain)
    assert "history" in cached.storage.observations.keys()  # restored for the adaptation module's own pass
    assert cached.adaptation.updates_done == 3
    for k, v in plain.actor.state_dict().items():
        torch.testing.assert_close(cached.actor.state_dict()[k], v, rtol=1e-5, atol=1e-6, msg=k)
    for k, v in plain.adaptation.module.state_dict().items():
        torch.testing.assert_close(cached.adaptation.module.state_dict()[k], v, rtol=1e-5, atol=1e-6, msg=k)


def test_runner_cfg_passes_adaptation_to_the_teacher_stage_only():
    tc = TrainCfg()
    from warp_biped.config import EnvCfg

    assert "adaptation_cfg" not in runner_cfg(tc, EnvCfg())["algorithm"]
    tc.adaptation.enabled = True
    alg = runner_cfg(tc, EnvCfg())["algorithm"]
    assert alg["adaptation_cfg"]["hidden_dims"] == list(tc.memory_encoder_dims)
    assert alg["adaptation_cfg"]["ramp_updates"] == tc.adaptation.ramp_iterations
    tc.stage = "student"  # a student of an adaptation teacher: distillation, no module of its own
    assert "adaptation_cfg" not in runner_cfg(tc, EnvCfg())["algorithm"]
