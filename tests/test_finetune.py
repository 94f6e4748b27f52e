"""--stage finetune: a distilled student trained further by PPO + AMP with its teacher's critic and discriminator."""

import pytest
import torch

from warp_biped import checkpoints, train
from warp_biped.amp import AMPPPO
from warp_biped.learning.runner import build


def _args(root, *extra):
    return train.parse_args(["--log_root", str(root), "--num_envs", "8", "--num_steps_per_env", "8", *extra])


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """A 2-iteration teacher and a 2-iteration student distilled from it (CPU, flat, 8 envs)."""
    root = tmp_path_factory.mktemp("pair")
    train.train(_args(root / "t", "--max_iterations", "2", "--save_interval", "1"))
    teacher = checkpoints.newest_checkpoint(next((root / "t" / "a1_biped").iterdir()))
    train.train(_args(root / "s", "--stage", "student", "--teacher", str(teacher), "--max_iterations", "2",
                      "--save_interval", "1"))
    student = checkpoints.newest_checkpoint(next((root / "s" / "a1_biped").iterdir()))
    return root, teacher, student


def test_finetune_starts_from_the_student_with_the_teachers_critic_and_trains(pair):
    root, teacher, student = pair
    tck, sck = torch.load(teacher, weights_only=False), torch.load(student, weights_only=False)
    argv = ["--log_root", str(root / "f"), "--num_envs", "8", "--num_steps_per_env", "8", "--stage", "finetune",
            "--teacher", str(teacher), "--student", str(student), "--max_iterations", "3", "--save_interval", "1"]
    env, runner, tc, log_dir = build(train.parse_args([*argv, "--run_name", "probe"]))
    alg = runner.alg
    assert isinstance(alg, AMPPPO) and type(alg.actor).__name__ == "StudentModel"  # (the fused update's subclass)
    actor = {k: v.clone() for k, v in alg.actor.state_dict().items()}  # copies: state_dict() is live
    for k, v in sck["student_state_dict"].items():
        want = tck["actor_state_dict"][k] if k == "distribution.std_param" else v
        assert torch.equal(actor[k], want), f"actor {k}: the student's weights (the teacher's action noise)"
    assert not torch.equal(sck["student_state_dict"]["distribution.std_param"],
                           tck["actor_state_dict"]["distribution.std_param"]), "the noise copy is visible"
    for k, v in tck["critic_state_dict"].items():
        assert torch.equal(alg.critic.state_dict()[k], v), f"critic {k} is the teacher's"
    for k, v in tck["discriminator_state_dict"].items():
        assert torch.equal(alg.discriminator.state_dict()[k], v), f"discriminator {k} is the teacher's"
    # the deterministic action is the distilled student's own
    from warp_biped.policies import load_policy

    obs = env.get_observations()
    with torch.no_grad():
        got = alg.actor(obs, stochastic_output=False)
        want = load_policy(student)(obs)
    assert torch.allclose(got, want, atol=1e-6)
    assert tc.stage == "finetune" and tc.amp_enabled
    lr = alg.optimizer.param_groups[0]["lr"]
    assert lr == tc.finetune_learning_rate
    # critic warm-up: the first update trains the critic only, and leaves the adaptive learning rate alone
    alg.critic_warmup_updates = 1
    critic0 = {k: v.clone() for k, v in alg.critic.state_dict().items()}
    runner.learn(1)
    assert all(torch.equal(v, actor[k]) for k, v in alg.actor.state_dict().items() if "normalizer" not in k)
    assert any(not torch.equal(v, critic0[k]) for k, v in alg.critic.state_dict().items())
    assert alg.optimizer.param_groups[0]["lr"] == lr and alg.updates_done == 1
    runner.learn(1)
    assert any(not torch.equal(v, actor[k]) for k, v in alg.actor.state_dict().items() if "normalizer" not in k)
    assert all(p.requires_grad for p in alg.actor.parameters())
    del env, runner

    before = {k: v.clone() for k, v in sck["student_state_dict"].items()}
    done = train.train(train.parse_args([*argv, "--run_name", "ft"]))
    after = done.alg.actor.state_dict()
    assert any(not torch.equal(after[k], before[k]) for k in before), "PPO moved the student's weights"
    run = next((root / "f" / "a1_biped").glob("*_finetune_ft"))
    ck = checkpoints.newest_checkpoint(run)
    meta = checkpoints.read_checkpoint(ck)["warp_biped"]
    assert meta["stage"] == "finetune" and meta["finetune_from"] == {"teacher": str(teacher), "student": str(student)}
    # eval, play and export take it as a student (it reads policy + history)
    pol = load_policy(ck)
    assert pol.stage == "student"
    with torch.no_grad():
        a = pol(obs)
        b = done.alg.actor(obs, stochastic_output=False)
    assert a.shape == (8, 12) and torch.allclose(a, b, atol=1e-6)
    from warp_biped.export import export

    (written,) = export(str(ck), str(root / "export"))  # checks TorchScript == torch itself
    assert written.name == "student_policy.pt"
    # resume continues the count
    resumed = train.train(train.parse_args(["--log_root", str(root / "f"), "--stage", "finetune", "--resume",
                                            "--load_run", run.name, "--max_iterations", "4"]))
    assert resumed.current_learning_iteration == 3
    assert resumed.alg.updates_done == 4 and resumed.alg.critic_warmup_updates == tc.finetune_critic_warmup


def test_finetune_flags_are_checked(pair, capsys):
    root, teacher, student = pair
    with pytest.raises(SystemExit):
        train.parse_args(["--stage", "finetune", "--teacher", str(teacher)])
    assert "--stage finetune needs --student PATH" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.parse_args(["--student", str(student)])
    assert "--student is for --stage finetune" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.parse_args(["--stage", "finetune", "--teacher", str(teacher), "--student", str(student), "--no-amp"])
    assert "drop --no_amp" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--student .* is a teacher checkpoint, not a student's"):
        build(_args(root / "bad", "--stage", "finetune", "--teacher", str(teacher), "--student", str(teacher)))
    with pytest.raises(ValueError, match="--teacher .* is a student checkpoint"):
        build(_args(root / "bad", "--stage", "finetune", "--teacher", str(student), "--student", str(student)))
    from warp_biped.paths import POLICIES_DIR

    with pytest.raises(ValueError, match="has no critic_state_dict or discriminator_state_dict.*: it is a policy-only"):
        build(_args(root / "bad", "--stage", "finetune", "--teacher", str(POLICIES_DIR / "teacher_policy.pt"),
                          "--student", str(student)))
    assert not (root / "bad").exists(), "nothing written for a refused start"
