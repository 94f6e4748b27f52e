"""Teacher/student models, TorchScript export, AMPPPO runner and student distillation on the toy env."""

import io

import pytest
import torch

torch.set_num_threads(1)

from rsl_rl.models import MLPModel  # noqa: E402
from rsl_rl.runners import DistillationRunner, OnPolicyRunner  # noqa: E402
from toy_env import ToyBipedEnv, synthetic_clips  # noqa: E402

from warp_biped.amp_data import MotionLibrary  # noqa: E402
from warp_biped.distill import StudentDistillation  # noqa: E402
from warp_biped.models import StudentModel, TeacherModel  # noqa: E402

TEACHER_GROUPS = ["policy", "privileged", "height_scan"]
GAUSS = {"class_name": "GaussianDistribution", "init_std": 1.0}


def teacher_train_cfg(lib):
    return {
        "num_steps_per_env": 16,
        "save_interval": 100,
        "obs_groups": {"actor": list(TEACHER_GROUPS), "critic": list(TEACHER_GROUPS)},
        "algorithm": {
            "class_name": "warp_biped.amp:AMPPPO",
            "num_learning_epochs": 2,
            "num_mini_batches": 2,
            "learning_rate": 1e-3,
            "amp_cfg": {
                "motion_library": lib,
                "style_reward_weight": 0.5,
                "mini_batch_size": 128,
                "num_mini_batches": 2,
                "learning_rate": 1e-4,
                "replay_buffer_size": 10000,
            },
        },
        "actor": {"class_name": "warp_biped.models:TeacherModel", "obs_normalization": True, "distribution_cfg": GAUSS},
        "critic": {"class_name": "MLPModel", "hidden_dims": [512, 256, 128], "obs_normalization": True},
    }


def student_train_cfg():
    return {
        "num_steps_per_env": 24,
        "save_interval": 100,
        "obs_groups": {"student": ["policy", "history"], "teacher": list(TEACHER_GROUPS)},
        "algorithm": {
            "class_name": "warp_biped.distill:StudentDistillation",
            "learning_rate": 1e-3,
            "gradient_length": 1,
            "reconstruction_coef": 1.0,
        },
        "student": {
            "class_name": "warp_biped.models:StudentModel",
            "obs_normalization": True,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.1},
        },
        "teacher": {
            "class_name": "warp_biped.models:TeacherModel",
            "obs_normalization": True,
            "distribution_cfg": GAUSS,
        },
    }


def make_teacher(obs, groups=TEACHER_GROUPS):
    return TeacherModel(obs, {"actor": list(groups)}, "actor", 12, distribution_cfg=GAUSS)


def make_student(obs):
    return StudentModel(obs, {"student": ["policy", "history"]}, "student", 12, distribution_cfg=GAUSS)


def fill_history(env, steps=30):
    for _ in range(steps):
        env.step(torch.randn(env.num_envs, 12))
    return env.get_observations().clone()


def test_shapes():
    obs = ToyBipedEnv(num_envs=5).get_observations()
    teacher = make_teacher(obs)
    assert teacher(obs).shape == (5, 12) and teacher(obs, stochastic_output=True).shape == (5, 12)
    assert teacher.latent(obs).shape == (5, 24)
    assert teacher.get_latent(obs).shape == (5, 72)
    lin = lambda m: [(x.in_features, x.out_features) for x in m if isinstance(x, torch.nn.Linear)]  # noqa: E731
    assert lin(teacher.terrain_encoder) == [(187, 256), (256, 128), (128, 16)]
    assert lin(teacher.privileged_encoder) == [(45, 64), (64, 32), (32, 8)]
    assert lin(teacher.mlp) == [(72, 256), (256, 128), (128, 64), (64, 12)]
    critic = MLPModel(obs, {"critic": list(TEACHER_GROUPS)}, "critic", 1, hidden_dims=[512, 256, 128])
    assert critic(obs).shape == (5, 1)
    student = make_student(obs)
    assert student(obs).shape == (5, 12) and student.latent(obs).shape == (5, 24)
    assert lin(student.memory_encoder)[0] == (45 * 48, 512) and lin(student.memory_encoder)[-1][1] == 24
    assert lin(student.mlp) == lin(teacher.mlp)
    with pytest.raises(ValueError):
        TeacherModel(obs, {"actor": ["policy", "privileged"]}, "actor", 12)


def test_student_initialised_from_teacher():
    env = ToyBipedEnv(num_envs=6)
    obs = fill_history(env)
    teacher, student = make_teacher(obs), make_student(obs)
    teacher.update_normalization(obs)
    teacher.update_normalization(fill_history(env, 3))
    student.init_from_teacher(teacher)
    for (k, a), (_, b) in zip(teacher.mlp.state_dict().items(), student.mlp.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    # With the teacher's latent in place of its own estimate, the student acts exactly as the teacher
    with torch.no_grad():
        p = student.obs_normalizer(obs["policy"])
        a_student = student.mlp(torch.cat([p, teacher.latent(obs)], dim=-1))
        assert torch.allclose(a_student, teacher(obs), atol=1e-6)
        assert torch.allclose(teacher.act_on_latent(obs, teacher.latent(obs)), teacher(obs), atol=1e-6)
        assert torch.allclose(student.act_on_latent(obs, teacher.latent(obs)), teacher(obs), atol=1e-6)


@pytest.mark.parametrize("groups", [TEACHER_GROUPS, ["height_scan", "policy", "privileged"]])
def test_teacher_torchscript_export_matches(groups):
    env = ToyBipedEnv(num_envs=7)
    obs = fill_history(env, 5)
    teacher = make_teacher(obs, groups)
    teacher.update_normalization(obs)
    teacher.update_normalization(fill_history(env, 2))
    scripted = torch.jit.script(teacher.as_jit())
    buf = io.BytesIO()
    torch.jit.save(scripted, buf)
    buf.seek(0)
    loaded = torch.jit.load(buf)
    with torch.no_grad():
        ref = teacher(obs)
        for m in (scripted, loaded):
            out = m(obs["policy"], obs["privileged"], obs["height_scan"])
            assert torch.allclose(out, ref, atol=1e-6)


def test_student_torchscript_export_matches():
    env = ToyBipedEnv(num_envs=7)
    obs = fill_history(env, 20)
    student = make_student(obs)
    student.update_normalization(obs)
    scripted = torch.jit.script(student.as_jit())
    with torch.no_grad():
        assert torch.allclose(scripted(obs["policy"], obs["history"]), student(obs), atol=1e-6)


@pytest.fixture(scope="module")
def teacher_run(tmp_path_factory):
    """An AMPPPO + TeacherModel runner trained 3 iterations on the toy env, with per-step records."""
    torch.manual_seed(0)
    clips, fps = synthetic_clips()
    lib = MotionLibrary(clips, fps, dt=0.02)
    env = ToyBipedEnv(num_envs=16)
    runner = OnPolicyRunner(env, teacher_train_cfg(lib), log_dir=None, device="cpu")
    alg = runner.alg
    rec = {
        "policy_at_act": [],
        "env_rewards": [],
        "time_outs": [],
        "style": [],
        "stored": [],
        "values": [],
        "amp_pairs": [],
        "losses": [],
    }
    act, step, update = alg.act, alg.process_env_step, alg.update

    def rec_act(obs):
        rec["policy_at_act"].append(obs["policy"].clone())
        return act(obs)

    def rec_step(obs, rewards, dones, extras):
        rec["env_rewards"].append(rewards.clone())
        rec["time_outs"].append(extras["time_outs"].clone())
        rec["amp_pairs"].append((alg._amp_obs.clone(), extras["amp_obs_next"].clone()))
        i = alg.storage.step
        step(obs, rewards, dones, extras)
        rec["style"].append(alg.style_rewards.clone())
        rec["stored"].append(alg.storage.rewards[i, :, 0].clone())
        rec["values"].append(alg.storage.values[i, :, 0].clone())

    def rec_update():
        out = update()
        rec["losses"].append({**out, **alg.amp_logs})  # losses, and the AMP/ metrics the log gets beside them
        return out

    alg.act, alg.process_env_step, alg.update = rec_act, rec_step, rec_update
    runner.learn(3)
    path = tmp_path_factory.mktemp("teacher") / "model_2.pt"
    runner.save(str(path))
    return runner, rec, path


def test_ampppo_runner_mixes_style_reward_into_stored_rewards(teacher_run):
    runner, rec, _ = teacher_run
    alg = runner.alg
    assert len(rec["losses"]) == 3
    gamma = alg.gamma
    steps = zip(rec["env_rewards"], rec["style"], rec["time_outs"], rec["stored"], rec["values"], strict=True)
    for r, s, to, stored, v in steps:
        assert (s >= 0).all() and (s <= 0.5).all()
        expected = r + s + gamma * v * to.float()  # PPO's time-out bootstrap on top
        assert torch.allclose(stored, expected, atol=1e-5)
    assert torch.cat(rec["style"]).abs().sum() > 0
    for key in ("AMP/style_reward", "amp_loss", "AMP/accuracy_reference", "AMP/accuracy_policy", "amp_grad_penalty",
                "value", "surrogate"):
        assert key in rec["losses"][-1]
    style_mean = torch.cat(rec["style"][-16:]).mean().item()
    assert abs(rec["losses"][-1]["AMP/style_reward"] - style_mean) < 1e-5


def test_ampppo_pairs_and_stored_observations(teacher_run):
    runner, rec, _ = teacher_run
    alg = runner.alg
    # Toy dynamics move at most dt * 1.5 per step; a pair spanning a reset would jump by ~1
    for s, s_next in rec["amp_pairs"]:
        assert (s_next - s).abs().max() <= 0.02 * 1.5 + 1e-5
    buf = alg.replay_buffer
    assert len(buf) == 3 * 16 * 16
    assert (buf.next_states[: len(buf)] - buf.states[: len(buf)]).abs().max() <= 0.03 + 1e-5
    # Storage holds the obs as they were at act time (the env writes its buffers in place), and only used groups
    last = rec["policy_at_act"][-16:]
    for t in range(16):
        assert torch.equal(alg.storage.observations["policy"][t], last[t])
    assert set(alg.storage.observations.keys()) == set(TEACHER_GROUPS)


def test_teacher_runner_jit_export(teacher_run, tmp_path):
    runner, _, _ = teacher_run
    runner.export_policy_to_jit(str(tmp_path), "policy.pt")
    policy = torch.jit.load(str(tmp_path / "policy.pt"))
    obs = runner.env.get_observations()
    actor = runner.alg.get_policy()
    with torch.no_grad():
        assert torch.allclose(policy(obs["policy"], obs["privileged"], obs["height_scan"]), actor(obs), atol=1e-5)


def test_distillation_losses_fall(teacher_run):
    _, _, path = teacher_run
    torch.manual_seed(0)
    runner = DistillationRunner(ToyBipedEnv(num_envs=32, seed=1), student_train_cfg(), log_dir=None, device="cpu")
    alg: StudentDistillation = runner.alg
    assert not alg.teacher_loaded
    runner.load(str(path))
    assert alg.teacher_loaded
    teacher_ckpt = torch.load(str(path), weights_only=False)
    for k, v in alg.teacher.state_dict().items():
        assert torch.equal(v, teacher_ckpt["actor_state_dict"][k]), k
    for (k, a), (_, b) in zip(alg.teacher.mlp.state_dict().items(), alg.student.mlp.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    assert set(alg.storage.observations.keys()) == {"policy", "history", "privileged", "height_scan"}

    losses = []
    update = alg.update
    alg.update = lambda: losses.append(update()) or losses[-1]
    runner.learn(12)
    first = {k: sum(d[k] for d in losses[:2]) / 2 for k in ("behavior", "reconstruction")}
    last = {k: sum(d[k] for d in losses[-3:]) / 3 for k in ("behavior", "reconstruction")}
    assert last["behavior"] < 0.7 * first["behavior"], (first, last)
    assert last["reconstruction"] < 0.85 * first["reconstruction"], (first, last)
    # The teacher stays frozen
    for k, v in alg.teacher.state_dict().items():
        assert torch.equal(v, teacher_ckpt["actor_state_dict"][k]), k


def test_sync_free_gaussian_samples_what_rsl_rl_samples_without_host_reads():
    """The actors' distribution draws the numbers rsl-rl's Gaussian draws (same seed, bit for bit), without the two
    host reads of `torch.normal`'s std check (a sync per rollout step on CUDA)."""
    from rsl_rl.modules import GaussianDistribution

    from warp_biped.learning.capture import host_reads
    from warp_biped.models import SyncFreeGaussian

    mean = torch.randn(64, 12)
    ours, theirs = SyncFreeGaussian(12, init_std=0.7), GaussianDistribution(12, init_std=0.7)
    for d in (ours, theirs):
        d.std_param.data.uniform_(0.1, 2.0, generator=torch.Generator().manual_seed(3))
        d.update(mean)
    torch.manual_seed(5)
    want = theirs.sample()
    torch.manual_seed(5)
    got = ours.sample()
    assert torch.equal(got, want) and not got.requires_grad
    assert sum(host_reads(theirs.sample).values()) >= 1, "the check this avoids (if torch drops it, so can we)"
    assert sum(host_reads(ours.sample).values()) == 0
