"""Training CLI on the CPU: a short teacher run learns, resume reproduces an uninterrupted run, bad input."""

import functools
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

from warp_biped import checkpoints, train  # noqa: E402
from warp_biped.config import _from_plain, _to_plain  # noqa: E402
from warp_biped.learning.config import POLICY_ONLY_CRITIC_WARMUP, TrainCfg  # noqa: E402
from warp_biped.learning.overrides import apply_overrides  # noqa: E402
from warp_biped.learning.runner import build, set_matmul_precision  # noqa: E402


def _args(tmp_path, **kw):
    a = train.parse_args(["--log_root", str(tmp_path), "--num_envs", "8", "--num_steps_per_env", "8"])
    for k, v in kw.items():
        setattr(a, k, v)
    return a


def _actor_weights(runner):
    return {k: v.detach().clone() for k, v in runner.alg.actor.state_dict().items()}


def test_resume_reproduces_uninterrupted_run(tmp_path):
    full = train.train(_args(tmp_path / "a", max_iterations=3, save_interval=1, run_name="full"))
    w_full = _actor_weights(full)
    d_full = {k: v.clone() for k, v in full.alg.discriminator.state_dict().items()}
    part = train.train(_args(tmp_path / "b", max_iterations=2, save_interval=1, run_name="part"))
    assert part.current_learning_iteration == 1
    run = next((tmp_path / "b" / "a1_biped").iterdir())
    assert (run / "model_1.pt").is_file() and (run / "env.yaml").is_file() and (run / "train.yaml").is_file()
    assert not list(run.glob("*.tmp.*")), "checkpoints are written to a temporary file, then renamed"
    # the env state lives beside the newest checkpoint only (TrainCfg.keep_resume_states = 1)
    assert sorted(p.name for p in run.glob("resume_state_*.pt")) == ["resume_state_1.pt"]
    model_1 = torch.load(run / "model_1.pt", weights_only=False)
    assert "env_state" not in model_1 and "amp_replay_buffer" not in model_1
    resumed = train.train(
        _args(tmp_path / "b", max_iterations=3, resume=True, load_run=run.name, checkpoint="model_1.pt")
    )
    assert resumed.current_learning_iteration == 2
    for k, v in _actor_weights(resumed).items():
        torch.testing.assert_close(v, w_full[k], rtol=0, atol=1e-6, msg=f"actor {k} differs after resume")
    for k, v in resumed.alg.discriminator.state_dict().items():
        torch.testing.assert_close(v, d_full[k], rtol=0, atol=1e-6, msg=f"discriminator {k} differs after resume")


def test_short_teacher_run_task_reward_rises(tmp_path):
    """40 iterations on flat ground: robots learn to stay up longer, so the per-episode task reward grows."""
    args = _args(tmp_path, max_iterations=40, save_interval=100)
    args.num_envs = 48
    args.num_steps_per_env = 24
    env, runner, tc, _ = build(args)
    seen = []
    orig = runner.logger.log

    def log(**kw):  # record the task terms the env reported over this iteration
        ep = runner.logger.ep_extras
        if ep:
            seen.append(float(sum(e["tracking_lin_vel"] + e["tracking_ang_vel"] for e in ep) / len(ep)))
        return orig(**kw)

    runner.logger.log = log
    runner.learn(tc.max_iterations, init_at_random_ep_len=False)
    first, last = sum(seen[:5]) / 5, sum(seen[-5:]) / 5
    assert last > 1.3 * first, f"task reward per episode did not rise: first {first:.4f}, last {last:.4f}"


def test_bad_cli_values_are_clear_errors(tmp_path, capsys):
    with pytest.raises(SystemExit):
        train.parse_args(["--num_envs", "0"])
    assert "--num_envs must be a positive integer" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.parse_args(["--device", "tpu"])
    with pytest.raises(SystemExit):
        train.parse_args(["--stage", "student"])  # needs --teacher
    missing = tmp_path / "nope.pt"
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        checkpoints.read_checkpoint(missing)
    junk = tmp_path / "junk.pt"
    torch.save({"hello": 1}, junk)
    with pytest.raises(ValueError, match="not a warp_biped training checkpoint"):
        checkpoints.read_checkpoint(junk)
    assert train.main(["--log_root", str(tmp_path), "--resume", "--load_run", "nothing"]) == 2


@pytest.mark.parametrize(
    "path, value, match",
    [
        ("ppo.learning_rate", float("nan"), "TrainCfg.ppo.learning_rate must be a finite number, got nan"),
        ("ppo.learning_rate", -1e-3, "TrainCfg.ppo.learning_rate must be a finite number > 0"),
        ("ppo.gamma", 1.5, r"TrainCfg.ppo.gamma must be a finite number in \[0, 1\]"),
        ("ppo.num_mini_batches", 0, "TrainCfg.ppo.num_mini_batches must be an integer >= 1"),
        ("ppo.schedule", "cosine", "TrainCfg.ppo.schedule"),
        ("ppo.entropy_coef", -0.01, "TrainCfg.ppo.entropy_coef"),
        ("amp.mini_batch_size", 0, "TrainCfg.amp.mini_batch_size"),
        ("amp.grad_penalty_coef", float("inf"), "TrainCfg.amp.grad_penalty_coef"),
        ("amp.hidden_dims", (), "TrainCfg.amp.hidden_dims must be a non-empty list of positive integers"),
        ("actor_hidden_dims", (256, 0), "TrainCfg.actor_hidden_dims"),
        ("init_noise_std", 0.0, "TrainCfg.init_noise_std"),
        ("student_learning_rate", -1.0, "TrainCfg.student_learning_rate"),
        ("reconstruction_coef", -1.0, "TrainCfg.reconstruction_coef"),
        ("adaptation.learning_rate", float("nan"), "TrainCfg.adaptation.learning_rate"),
        ("seed", -2, "TrainCfg.seed"),
        ("run_name", "../../elsewhere", r"TrainCfg.run_name \(a folder name\) may hold only"),
        ("run_name", "a b", "TrainCfg.run_name"),
        ("experiment", "", "TrainCfg.experiment .* must not be empty"),
        ("adaptation.enabled", "yes", "TrainCfg.adaptation.enabled must be true or false"),
        ("save_interval", True, "TrainCfg.save_interval must be an integer >= 1, got True"),
        ("keep_resume_states", -1, "TrainCfg.keep_resume_states must be an integer >= 0"),
        ("adaptation.coef", -0.5, "TrainCfg.adaptation.coef must be a finite number >= 0"),
        ("adaptation.num_epochs", 0, "TrainCfg.adaptation.num_epochs must be an integer >= 1"),
    ],
)
def test_bad_train_config_values_raise_naming_the_field(path, value, match):
    """Every TrainCfg number is checked before the env builds (these were accepted before 2026-12-18: a NaN or
    negative learning rate surfaced only as NaN weights or a diverging run)."""
    tc = TrainCfg()
    *groups, name = path.split(".")
    setattr(functools.reduce(getattr, groups, tc), name, value)
    with pytest.raises(ValueError, match=match):
        tc.validate()
    TrainCfg().validate()  # the defaults pass


def test_bad_train_override_is_refused_before_the_env_builds(tmp_path):
    with pytest.raises(ValueError, match="TrainCfg.ppo.learning_rate must be a finite number > 0, got -0.001"):
        build(_args(tmp_path / "a", max_iterations=1, overrides=["train.ppo.learning_rate=-0.001"]))
    assert not (tmp_path / "a").exists() or not any((tmp_path / "a").rglob("*.pt")), "nothing written"


def test_missing_cuda_device_is_a_clear_error_in_every_cli(monkeypatch, capsys):
    """--device cuda on a machine without one names the flag and the way out, before anything loads (it used to
    surface as Warp's "Invalid device identifier" in train and as a checkpoint that "could not be read" in eval)."""
    from warp_biped import eval as ev
    from warp_biped import play

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr("warp_biped.policies.load_policy", lambda *a, **k: pytest.fail("the policy was loaded"))
    for main, extra in ((train.parse_args, []), (ev.main, ["--checkpoint", "student"]),
                        (play.main, ["--checkpoint", "student"])):
        with pytest.raises(SystemExit):
            main(["--device", "cuda:0", *extra])
        assert "--device cuda:0: torch sees no CUDA device on this machine; use --device cpu" in capsys.readouterr().err
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    with pytest.raises(SystemExit):
        train.parse_args(["--device", "cuda:2"])
    assert "this machine has 2 CUDA device(s), cuda:0 to cuda:1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.parse_args(["--device", "gpu"])
    assert "--device must be cpu, cuda or cuda:<index>, got 'gpu'" in capsys.readouterr().err


def test_interrupt_mid_save_keeps_the_last_checkpoint_and_says_how_to_resume(tmp_path, capsys, monkeypatch):
    """Ctrl-C (or a time limit's SIGINT) during the third checkpoint write: exit code 130, no half-written file, and
    the message names the newest complete checkpoint and a resume command that, pasted, continues the run."""
    import shlex

    from warp_biped import checkpoints

    real_save, saves = checkpoints.atomic_save, []

    class Interrupt:  # pickling it raises, as a SIGINT does halfway through torch.save
        def __reduce__(self):
            raise KeyboardInterrupt

    def save(obj, path):
        saves.append(path)
        # resume_state_0, model_0, resume_state_1, model_1, then resume_state_2: interrupted mid-write
        real_save({**obj, "cut": Interrupt()} if len(saves) == 5 else obj, path)

    monkeypatch.setattr(checkpoints, "atomic_save", save)
    monkeypatch.chdir(tmp_path)  # a relative log root, as a user's logs/ is
    argv = ["--log_root", "logs", "--num_envs", "8", "--num_steps_per_env", "8", "--max_iterations", "4",
            "--save_interval", "1", "--run_name", "cut"]
    assert train.main(argv) == 130
    run = next((tmp_path / "logs" / "a1_biped").iterdir())
    out = capsys.readouterr().out
    assert "interrupted at iteration" in out
    line = next(ln for ln in out.splitlines() if "newest checkpoint" in ln)
    assert "newest checkpoint model_1.pt; continue with: " in line
    cmd = shlex.split(line.split("continue with: ", 1)[1])
    assert cmd[:3] == ["python", "-m", "warp_biped.train"] and "--load_run" in cmd
    assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_0.pt", "model_1.pt"]
    assert not list(run.glob("*.tmp.*")), "the interrupted write leaves no partial file"
    monkeypatch.setattr(checkpoints, "atomic_save", real_save)
    resumed = train.train(train.parse_args(cmd[3:] + ["--max_iterations", "3"]))  # the printed command, pasted
    assert resumed.current_learning_iteration == 2
    assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_0.pt", "model_1.pt", "model_2.pt"]
    done = capsys.readouterr().out.splitlines()[-1]
    assert f"done: checkpoints in {Path('logs') / 'a1_biped' / run.name}; train further with: " in done
    cmd = shlex.split(done.split("train further with: ", 1)[1])
    assert cmd[cmd.index("--max_iterations") + 1] == "4"  # as many iterations again as this call ran


def test_resume_states_are_pruned_and_checked(tmp_path, capsys):
    """keep_resume_states = 2 keeps the two newest; a checkpoint whose state was pruned resumes with fresh episodes
    and says so; a state file from another iteration is a clear error."""
    a = _args(tmp_path, max_iterations=4, save_interval=1, run_name="keep2")
    a.overrides = ["train.keep_resume_states=2"]
    train.train(a)
    run = next((tmp_path / "a1_biped").iterdir())
    assert sorted(p.name for p in run.glob("resume_state_*.pt")) == ["resume_state_2.pt", "resume_state_3.pt"]
    st = checkpoints.read_checkpoint(run / "model_3.pt", resume_state=True)
    assert st["env_state"] and st["torch_rng"] and st["amp_replay_buffer"]["size"] > 0
    assert "env_state" not in checkpoints.read_checkpoint(run / "model_3.pt"), "eval and export skip the state file"
    resumed = train.train(_args(tmp_path, max_iterations=2, resume=True, load_run=run.name, checkpoint="model_0.pt"))
    assert resumed.current_learning_iteration == 1
    assert "resume_state_0.pt was removed" in capsys.readouterr().out
    # pruned by write time: the continuation's model_1 and the abandoned model_3 keep theirs
    assert sorted(p.name for p in run.glob("resume_state_*.pt")) == ["resume_state_1.pt", "resume_state_3.pt"]
    (run / "resume_state_1.pt").replace(run / "resume_state_3.pt")  # the wrong iteration under model_3's name
    with pytest.raises(ValueError, match="resume_state_3.pt.*from iteration 1, not 3"):
        checkpoints.read_checkpoint(run / "model_3.pt", resume_state=True)
    bad = _args(tmp_path / "bad", max_iterations=1)
    bad.overrides = ["train.keep_resume_states=-1"]
    with pytest.raises(ValueError, match="keep_resume_states.*-1"):
        train.train(bad)


def test_resume_from_a_slimmed_checkpoint(tmp_path):
    """tools/slim_checkpoint.py drops the env state and replay buffer (what makes a GPU checkpoint large); resuming
    from it continues the iteration count from the saved weights and optimizer state."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    from slim_checkpoint import DROPPED, slim

    part = train.train(_args(tmp_path / "a", max_iterations=2, save_interval=1, run_name="part"))
    run = next((tmp_path / "a" / "a1_biped").iterdir())
    out = slim(run / "model_1.pt", tmp_path / "slim" / "teacher.pt")
    assert not any(k in out for k in DROPPED) and "optimizer_state_dict" in out
    assert (tmp_path / "slim" / "teacher.pt").stat().st_size < (run / "model_1.pt").stat().st_size
    saved = _actor_weights(part)
    resumed = train.train(
        _args(tmp_path / "a", max_iterations=3, resume=True, checkpoint=str(tmp_path / "slim" / "teacher.pt"))
    )
    assert resumed.current_learning_iteration == 2
    moved = [not torch.equal(v, saved[k]) for k, v in _actor_weights(resumed).items()]
    assert any(moved), "the resumed run trained further"
    # a loose file is not a run folder: the continuation gets a folder of its own under the log root
    assert sorted(p.name for p in (tmp_path / "slim").iterdir()) == ["teacher.pt"], "nothing written beside it"
    cont = max((tmp_path / "a" / "a1_biped").iterdir(), key=lambda d: d.stat().st_mtime_ns)
    assert cont != run and (cont / "train.yaml").is_file() and (cont / "model_2.pt").is_file()
    meta = checkpoints.read_checkpoint(cont / "model_2.pt")["warp_biped"]
    assert meta["resumed_from"] == str(tmp_path / "slim" / "teacher.pt")
    # --policy: only what eval/play need; it acts like the full checkpoint
    from warp_biped.policies import dummy_obs, load_policy

    small = slim(run / "model_1.pt", tmp_path / "slim" / "policy.pt", policy_only=True)
    assert set(small) <= {"warp_biped", "iter", "actor_state_dict"} and "optimizer_state_dict" not in small
    obs = dummy_obs(4)
    obs["policy"] = torch.randn(4, 48)
    torch.testing.assert_close(load_policy(tmp_path / "slim" / "policy.pt")(obs), load_policy(run / "model_1.pt")(obs))


def test_set_overrides_config_fields_with_clear_errors(tmp_path, capsys):
    from warp_biped.config import EnvCfg

    env_cfg, tc = EnvCfg(), TrainCfg()
    apply_overrides(
        env_cfg,
        tc,
        ["env.init.reference_state_init=0.5", "env.commands.lin_vel_x=[0, 1]", "train.ppo.learning_rate=3e-4",
         "env.kp=80"],
    )
    assert env_cfg.init.reference_state_init == 0.5
    assert env_cfg.commands.lin_vel_x == (0.0, 1.0) and all(isinstance(x, float) for x in env_cfg.commands.lin_vel_x)
    assert tc.ppo.learning_rate == 3e-4 and env_cfg.kp == 80.0 and isinstance(env_cfg.kp, float)
    apply_overrides(env_cfg, tc, ["env.terrain_proportions={stairs: 2, obstacles: 1}"])
    assert env_cfg.terrain_proportions == {"stairs": 2.0, "obstacles": 1.0}
    with pytest.raises(ValueError, match="terrain_proportions: expected a mapping"):
        apply_overrides(EnvCfg(), TrainCfg(), ["env.terrain_proportions=3"])
    with pytest.raises(ValueError, match="env.init has no field 'rsi'"):
        apply_overrides(EnvCfg(), TrainCfg(), ["env.init.rsi=0.5"])
    with pytest.raises(ValueError, match="env.kp: expected a number"):
        apply_overrides(EnvCfg(), TrainCfg(), ["env.kp=high"])
    with pytest.raises(ValueError, match="group of fields"):
        apply_overrides(EnvCfg(), TrainCfg(), ["env.rewards=1"])
    with pytest.raises(SystemExit):
        train.parse_args(["--set", "kp=80"])
    assert "env.<field>=VALUE" in capsys.readouterr().err
    # a value of the right type but out of range is refused by the config's own validation, by name
    code = train.main(["--log_root", str(tmp_path), "--num_envs", "4", "--set", "env.init.reference_state_init=2.0"])
    assert code == 2 and "reference_state_init" in capsys.readouterr().err


def test_init_from_starts_a_new_rough_run_from_flat_weights(tmp_path, capsys):
    """The paper's order (flat teacher, then the terrain curriculum): --init_from copies the weights into a new run
    at iteration 0 with its own env config; a student checkpoint is refused."""
    flat = train.train(_args(tmp_path / "a", max_iterations=1, save_interval=1, run_name="flat"))
    ck = next((tmp_path / "a" / "a1_biped").iterdir()) / "model_0.pt"
    args = _args(tmp_path / "b", max_iterations=1, init_from=str(ck), terrain="rough")
    env, runner, tc, log_dir = build(args)
    assert env.cfg.terrain == "rough" and runner.current_learning_iteration == 0
    for k, v in _actor_weights(runner).items():
        torch.testing.assert_close(v, _actor_weights(flat)[k], rtol=0, atol=0, msg=f"actor {k} not copied")
    for k, v in runner.alg.discriminator.state_dict().items():
        torch.testing.assert_close(v, flat.alg.discriminator.state_dict()[k], rtol=0, atol=0)
    del env, runner
    # the run's tensorboard scalars as the CSV kept for every training stage (tools/tb_to_csv.py)
    import csv
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    from tb_to_csv import scalars, write_csv

    assert write_csv(scalars(ck.parent), tmp_path / "flat.csv", ["Perf/total_fps", "AMP/style_reward"]) == 1
    rows = list(csv.reader(open(tmp_path / "flat.csv")))
    assert rows[0] == ["iteration", "Perf/total_fps", "AMP/style_reward"] and rows[1][0] == "0"
    # by default every tag stepped by iteration; rsl-rl's wall-clock "/time" series would add rows at seconds
    synthetic = {"Train/mean_reward": {0: 1.0, 1: 2.0}, "Train/mean_reward/time": {57: 1.0, 113: 2.0}}
    assert write_csv(synthetic, tmp_path / "all.csv") == 2
    assert next(csv.reader(open(tmp_path / "all.csv"))) == ["iteration", "Train/mean_reward"]
    with pytest.raises(ValueError, match="none of the requested tags"):
        write_csv(scalars(ck.parent), tmp_path / "x.csv", ["no/such_tag"])
    student_like = torch.load(ck, weights_only=False)
    student_like["warp_biped"]["stage"] = "student"
    torch.save(student_like, tmp_path / "student_like.pt")
    with pytest.raises(ValueError, match="--init_from .* is a student checkpoint"):
        build(_args(tmp_path / "c", max_iterations=1, init_from=str(tmp_path / "student_like.pt")))
    with pytest.raises(SystemExit):
        train.parse_args(["--init_from", str(ck), "--resume"])
    assert "--init_from" in capsys.readouterr().err


def test_init_from_a_policy_only_checkpoint_warms_up_a_fresh_critic(tmp_path, capsys):
    """The shipped teacher holds its actor only: --init_from takes it, the critic and discriminator start fresh, and
    the actor stays frozen for train.critic_warmup iterations (recorded, so a resume keeps it) while the critic
    learns; an explicit --set value wins."""
    import sys
    from pathlib import Path

    import yaml

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    from slim_checkpoint import slim

    flat = train.train(_args(tmp_path / "a", max_iterations=1, save_interval=1, run_name="flat"))
    full = next((tmp_path / "a" / "a1_biped").iterdir()) / "model_0.pt"
    policy = tmp_path / "teacher_policy.pt"
    assert "critic_state_dict" not in slim(full, policy, policy_only=True)
    env, runner, tc, log_dir = build(_args(tmp_path / "b", max_iterations=2, init_from=str(policy)))
    assert tc.critic_warmup == POLICY_ONLY_CRITIC_WARMUP == runner.alg.critic_warmup_updates
    assert yaml.safe_load((log_dir / "train.yaml").read_text())["critic_warmup"] == POLICY_ONLY_CRITIC_WARMUP
    assert "policy-only checkpoint" in capsys.readouterr().out
    actor0 = _actor_weights(flat)
    for k, v in _actor_weights(runner).items():
        torch.testing.assert_close(v, actor0[k], rtol=0, atol=0, msg=f"actor {k} not copied")
    critic0 = {k: v.clone() for k, v in runner.alg.critic.state_dict().items()}
    assert any(not torch.equal(v, flat.alg.critic.state_dict()[k]) for k, v in critic0.items()), "critic is fresh"
    runner.learn(2)
    for k, v in _actor_weights(runner).items():
        if "normalizer" not in k:  # the observation normalizer keeps counting; the weights are frozen
            torch.testing.assert_close(v, actor0[k], rtol=0, atol=0, msg=f"actor {k} moved during the warm-up")
    learned = runner.alg.critic.state_dict()
    assert any(not torch.equal(learned[k], v) for k, v in critic0.items() if "normalizer" not in k), "critic learns"
    del env, runner
    # an explicit warm-up is kept; a full training checkpoint (with its critic) gets none
    args = _args(tmp_path / "c", max_iterations=1, init_from=str(policy), overrides=["train.critic_warmup=3"])
    assert build(args)[2].critic_warmup == 3
    assert build(_args(tmp_path / "d", max_iterations=1, init_from=str(full)))[2].critic_warmup == 0
    with pytest.raises(ValueError, match="critic_warmup"):
        build(_args(tmp_path / "e", max_iterations=1, overrides=["train.critic_warmup=-1"]))
    with pytest.raises(ValueError, match="critic_warmup needs the AMP teacher"):
        TrainCfg(amp_enabled=False, critic_warmup=5).validate()
    TrainCfg(stage="student", amp_enabled=False, critic_warmup=5).validate()  # a student ignores it


def test_init_from_weights_without_optimizers_keeps_every_network(tmp_path):
    """tools/slim_checkpoint.py --weights drops the optimizer states (what a commit beside the policies can carry):
    --init_from it continues actor, critic and discriminator with no warm-up, the optimizers start fresh."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    from slim_checkpoint import slim

    flat = train.train(_args(tmp_path / "a", max_iterations=1, save_interval=1, run_name="flat"))
    full = next((tmp_path / "a" / "a1_biped").iterdir()) / "model_0.pt"
    weights = tmp_path / "teacher_weights.pt"
    kept = slim(full, weights, weights_only=True)
    assert not [k for k in kept if "optimizer" in k] and "critic_state_dict" in kept
    assert weights.stat().st_size < 0.6 * full.stat().st_size
    env, runner, tc, log_dir = build(_args(tmp_path / "b", max_iterations=1, init_from=str(weights)))
    assert tc.critic_warmup == 0 and runner.current_learning_iteration == 0
    for name in ("critic", "discriminator"):
        mine, theirs = getattr(runner.alg, name).state_dict(), getattr(flat.alg, name).state_dict()
        for k, v in mine.items():
            torch.testing.assert_close(v, theirs[k], rtol=0, atol=0, msg=f"{name} {k} not copied")
    for k, v in _actor_weights(runner).items():
        torch.testing.assert_close(v, _actor_weights(flat)[k], rtol=0, atol=0, msg=f"actor {k} not copied")
    assert not runner.alg.optimizer.state, "the optimizer starts fresh"
    runner.learn(1)  # and trains


def test_cuda_matmul_precision_applies_on_cuda_only_and_is_validated():
    import torch

    before = torch.get_float32_matmul_precision()
    try:
        tc = TrainCfg()
        assert set_matmul_precision(tc, "cuda:0") == "high"  # TF32 for the MLP updates on GPUs
        assert set_matmul_precision(tc, "cpu") == "highest"
        tc.cuda_matmul_precision = "highest"
        assert set_matmul_precision(tc, "cuda") == "highest"
        tc.cuda_matmul_precision = "tf32"
        with pytest.raises(ValueError, match="cuda_matmul_precision.*'tf32'"):
            tc.validate()
        # checkpoints written before the field existed still load (the default fills it)
        old = _to_plain(TrainCfg())
        del old["cuda_matmul_precision"]
        assert _from_plain(TrainCfg, old, "TrainCfg").cuda_matmul_precision == "high"
    finally:
        torch.set_float32_matmul_precision(before)


def test_interrupted_checkpoint_save_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    """A SIGINT during torch.save (how a GPU call's time limit stops training) keeps the previous checkpoint and
    leaves no half-written .tmp file beside it (one was left in a GPU run's folder)."""
    path = tmp_path / "model_20.pt"
    checkpoints.atomic_save({"it": 1}, str(path))
    real_save = torch.save

    def interrupted(obj, f, *a, **k):
        real_save({"half": True}, f)
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", interrupted)
    with pytest.raises(KeyboardInterrupt):
        checkpoints.atomic_save({"it": 2}, str(path))
    monkeypatch.setattr(torch, "save", real_save)
    assert torch.load(path) == {"it": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model_20.pt"]


def test_resume_rejects_flags_that_would_redefine_the_run(tmp_path):
    """--resume keeps the run's own config: --num_envs, --terrain, --teacher ... that differ are a clear error (they
    were silently ignored), while --max_iterations and --save_interval may change."""
    train.train(_args(tmp_path, max_iterations=1, save_interval=1, run_name="r"))
    run = next((tmp_path / "a1_biped").iterdir()).name
    base = ["--log_root", str(tmp_path), "--resume", "--load_run", run, "--num_steps_per_env", "8"]
    for extra, named in ((["--num_envs", "16"], "--num_envs 16 (the run has 8)"),
                         (["--terrain", "rough"], "--terrain rough"),
                         (["--teacher", "t.pt"], "--teacher t.pt")):
        with pytest.raises(SystemExit, match=named.replace("(", r"\(").replace(")", r"\)")):
            train.train(train.parse_args(base + extra))
    assert not list((tmp_path / "a1_biped" / run).glob("model_2.pt"))  # nothing ran
    resumed = train.train(train.parse_args(base + ["--num_envs", "8", "--max_iterations", "2", "--save_interval", "5"]))
    assert resumed.current_learning_iteration == 1
    with pytest.raises(SystemExit, match=r"--set env.num_envs=16 would redefine the run"):
        train.train(train.parse_args(base + ["--set", "env.num_envs=16"]))
    with pytest.raises(SystemExit, match=r"env.terrain_proportions=\{stairs: 1\} would redefine the run"):
        train.train(train.parse_args(base + ["--set", "env.terrain_proportions={stairs: 1}"]))
    # other fields may change on resume: applied to the checkpoint's config, recorded in the YAML and checkpoints
    again = train.train(train.parse_args(base + ["--max_iterations", "3", "--set", "env.collide_interval=2",
                                                 "--set", "env.rewards.torques=-1e-3"]))
    assert again.current_learning_iteration == 2 and again.env.cfg.collide_interval == 2
    assert again.env.sim.cfg.collide_interval == 2, "the override reached the simulator"
    meta = checkpoints.read_checkpoint(checkpoints.newest_checkpoint(tmp_path / "a1_biped" / run))["warp_biped"]
    assert meta["env_cfg"]["collide_interval"] == 2 and meta["env_cfg"]["rewards"]["torques"] == -1e-3
    assert meta["resume_overrides"] == ["env.collide_interval: 1 -> 2", "env.rewards.torques: -0.0002 -> -0.001"]
    assert "collide_interval: 2" in (tmp_path / "a1_biped" / run / "env.yaml").read_text()
    with pytest.raises(ValueError, match="no field 'colide_interval'"):
        train.train(train.parse_args(base + ["--max_iterations", "4", "--set", "env.colide_interval=2"]))


def test_latent_adaptation_through_the_cli_and_into_the_student(tmp_path, capsys):
    """`--set train.adaptation.enabled=true` trains the module beside the teacher (its losses logged, its state in
    the checkpoint, the rollout storage holding the history); `--stage student --teacher` starts the student's
    memory encoder from it."""
    a = _args(tmp_path / "t", max_iterations=2, save_interval=1, run_name="roa")
    a.overrides = ["train.adaptation.enabled=true", "train.adaptation.ramp_iterations=1"]
    teacher = train.train(a)
    assert "history" in teacher.alg.storage.observations.keys() and teacher.alg.adaptation.updates_done == 2
    ck_path = next((tmp_path / "t" / "a1_biped").iterdir()) / "model_1.pt"
    ck = torch.load(ck_path, weights_only=False)
    assert ck["warp_biped"]["train_cfg"]["adaptation"]["enabled"] is True
    module = ck["adaptation_state_dict"]["module"]
    s = _args(tmp_path / "s", max_iterations=1, stage="student", teacher=str(ck_path))
    env, runner, tc, _ = build(s)
    assert tc.stage == "student" and "starts from the teacher's latent-adaptation module" in capsys.readouterr().out
    for k, v in runner.alg.student.memory_encoder.state_dict().items():
        assert torch.equal(v, module[k]), k
    assert env.cfg.height_walls is True
    # the student's env looks up heights as its teacher trained: a teacher saved before EnvCfg.height_walls, off
    del ck["warp_biped"]["env_cfg"]["height_walls"]
    old = tmp_path / "old_teacher.pt"
    torch.save(ck, old)
    env, *_ = build(_args(tmp_path / "s2", max_iterations=1, stage="student", teacher=str(old)))
    assert env.cfg.height_walls is False
    plain = train.train(_args(tmp_path / "p", max_iterations=1))  # off by default: no module, no stored history
    assert plain.alg.adaptation is None and "history" not in plain.alg.storage.observations.keys()


def test_task_flag_and_the_old_spellings(capsys):
    """--task flat | rough picks the ground; --terrain plane | rough is its old spelling in EnvCfg.terrain's names,
    and --terrain flat (the mesh tile's name elsewhere) is refused naming --task; --no-amp, --experiment still
    parse; --env_set names --set; --help gives the CPU and CUDA defaults of learning.config."""
    from warp_biped.learning.config import device_defaults

    assert train.parse_args(["--task", "rough"]).task == "rough"
    for old, task in (("plane", "flat"), ("rough", "rough")):
        a = train.parse_args(["--terrain", old])
        assert a.task == task and a.terrain == task  # (learning.runner reads args.terrain)
    assert train.parse_args([]).task is None  # the device's default, chosen in build
    with pytest.raises(SystemExit):
        train.parse_args(["--terrain", "flat"])
    err = capsys.readouterr().err
    assert "argument --terrain: 'flat': the flag is --task now: --task flat (the ground plane" in err
    assert train.parse_args(["--no-amp"]).amp is False and train.parse_args(["--no_amp"]).amp is False
    assert train.parse_args(["--experiment_name", "x"]).experiment == "x"
    assert train.parse_args(["--experiment", "y"]).experiment == "y"
    with pytest.raises(SystemExit):
        train.parse_args(["--env_set", "kp=80"])
    assert "--env_set is now --set env.FIELD=VALUE" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.parse_args(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    cpu, cuda = device_defaults("cpu"), device_defaults("cuda")
    for key in ("num_envs", "max_iterations", "terrain"):
        assert f"default: {cpu[key]} on the CPU, {cuda[key]} on CUDA" in text, key
    assert "--no-amp" not in text and "--terrain" not in text


def test_plain_stdout_when_redirected_drops_ansi_codes_off_a_terminal(monkeypatch):
    import io
    import sys

    from warp_biped.cli import plain_stdout_when_redirected

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    for stream, kept in ((io.StringIO(), False), (Terminal(), True)):
        monkeypatch.setattr("sys.stdout", stream)
        with plain_stdout_when_redirected():
            print("\033[1m Learning iteration 1/2 \033[0m done", flush=True)
        assert stream.getvalue() == ("\033[1m Learning iteration 1/2 \033[0m done\n" if kept
                                     else " Learning iteration 1/2  done\n")
        assert sys.stdout is stream, "restored after the block"


def test_a_cpu_run_from_scratch_says_what_it_shows_and_how_to_evaluate_it(tmp_path, capsys, monkeypatch):
    """The CPU default's last lines: its episodes' length, the ways to a walking policy (the shipped teacher the
    command names exists), and an eval command for the run's newest checkpoint that eval's parser takes; a
    redirected log has no ANSI codes."""
    import shlex

    from warp_biped import eval as eval_cli
    from warp_biped.paths import POLICIES_DIR

    runners, real = [], train.train
    monkeypatch.setattr(train, "train", lambda a: runners.append(real(a)) or runners[-1])
    argv = ["--log_root", str(tmp_path), "--num_envs", "8", "--num_steps_per_env", "16", "--max_iterations", "2",
            "--task", "flat", "--experiment_name", "mine"]
    assert train.main(argv) == 0
    out = capsys.readouterr().out
    assert "\x1b[" not in out, "rsl-rl's bold iteration header reached a redirected log"
    lines = [ln for ln in out.splitlines() if ln.startswith("[warp_biped] ")]
    assert lines[-1].startswith("[warp_biped] done: checkpoints in ")
    run = next((tmp_path / "mine").iterdir())
    lengths = list(runners[0].logger.lenbuffer)
    said = [ln for ln in lines if "its last episodes lasted" in ln]
    if lengths:  # the mean of rsl-rl's episode-length buffer, of the env's episode limit
        assert len(said) == 1 and f"lasted {sum(lengths) / len(lengths):.0f} policy steps on average, of " \
            f"{runners[0].env.cfg.max_episode_length}" in said[0]
    else:
        assert not said
    walk = next(ln for ln in lines if "for a walking policy" in ln)
    cmd = shlex.split(walk.split("continued here: ", 1)[1])
    shipped = cmd[cmd.index("--init_from") + 1]
    assert Path(shipped).resolve() == (POLICIES_DIR / "teacher_policy.pt").resolve()  # (from this directory)
    assert train.parse_args(cmd[3:]).task == "rough"
    ev_line = next(ln for ln in lines if "evaluate it: " in ln)
    cmd = shlex.split(ev_line.split("evaluate it: ", 1)[1])
    assert cmd[:3] == ["python", "-m", "warp_biped.eval"]
    a = eval_cli._parser().parse_args(cmd[3:])
    assert Path(a.checkpoint) == checkpoints.newest_checkpoint(run) and a.device == "cpu"


def test_observation_sets_are_printed_once(tmp_path, capsys):
    build(_args(tmp_path, max_iterations=1))
    assert capsys.readouterr().out.count("Resolved observation sets") == 1


def test_time_limit_stops_after_an_iteration_and_saves_it(tmp_path, capsys):
    """--time_limit: the first iteration that ends past the limit is logged and saved (between save_interval
    saves), the run ends cleanly, and a resume continues after it."""
    runner = train.train(_args(tmp_path, max_iterations=50, save_interval=40, time_limit=1e-6))
    run = next((tmp_path / "a1_biped").iterdir())
    assert runner.current_learning_iteration == 0
    assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_0.pt"]
    out = capsys.readouterr().out
    assert "--time_limit 1e-06 s reached, stopped at iteration 0: newest checkpoint model_0.pt" in out
    resumed = train.train(_args(tmp_path, max_iterations=2, resume=True, load_run=run.name))
    assert resumed.current_learning_iteration == 1
    for bad in ("0", "nan", "-3"):
        with pytest.raises(SystemExit):
            train.parse_args(["--time_limit", bad])
        assert f"--time_limit must be a finite number of seconds > 0, got {float(bad)}" in capsys.readouterr().err
