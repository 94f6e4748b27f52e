"""The checkpoint format (warp_biped.checkpoints): which file is the newest complete checkpoint, what a foreign,
old or broken file tells eval, play, export and train (one line naming the path and what was expected), and the
slim "campaign state" files that `train --resume --checkpoint` continues for the teacher and the student."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

torch.set_num_threads(1)

from warp_biped import checkpoints, train  # noqa: E402
from warp_biped.learning.optim import plain_state_dict  # noqa: E402
from warp_biped.learning.runner import build  # noqa: E402
from warp_biped.paths import POLICIES_DIR  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--num_envs", "8", "--num_steps_per_env", "8", "--max_iterations", "1"]  # (cut short a wrong success)


@pytest.fixture(scope="module")
def teacher_run(tmp_path_factory):
    """A 2-iteration teacher run folder (model_0.pt, model_1.pt; the resume state of the newest)."""
    root = tmp_path_factory.mktemp("teacher")
    train.train(train.parse_args(["--log_root", str(root), *TINY, "--max_iterations", "2", "--save_interval", "1"]))
    return next((root / "a1_biped").iterdir())


# ---------------------------------------------------------------------------- newest complete checkpoint
def _fake_model(run: Path, it: int, state: str | None = None) -> Path:
    """A minimal model_<it>.pt; state "own": with its resume state, "other": with a state file of another write of
    that iteration, "stale": with one of another iteration, None: none (pruned)."""
    meta = {"format": 1, "stage": "teacher", "env_cfg": {}, "train_cfg": {}}
    ck = {"warp_biped": meta, "actor_state_dict": {}, "iter": it}
    if state is not None:
        ck.update(resume_state=f"resume_state_{it}.pt", resume_state_id=f"token-{it}")
        torch.save({"env_state": {}, "iter": it - (state == "stale"), "id": f"token-{it}" if state != "other" else "x"},
                   run / f"resume_state_{it}.pt")
    torch.save(ck, run / f"model_{it}.pt")
    return run / f"model_{it}.pt"


def test_newest_checkpoint_skips_what_a_cut_off_write_left(tmp_path):
    """The highest iteration wins (by number), unless its model does not read or its resume state is another
    write's (a later run rewrote it and was killed before its model); temporaries and other names are ignored."""
    run = tmp_path
    _fake_model(run, 75, "own")
    _fake_model(run, 80)  # resume state pruned: still usable, with fresh episodes
    assert checkpoints.newest_checkpoint(run).name == "model_80.pt"
    _fake_model(run, 525, "own")
    assert checkpoints.newest_checkpoint(run).name == "model_525.pt", "by number, not by name"
    _fake_model(run, 600, "other")
    _fake_model(run, 601, "stale")
    data = (run / "model_525.pt").read_bytes()
    (run / "model_700.pt").write_bytes(data[: len(data) // 2])  # e.g. a copy cut off
    (run / "model_800.pt.tmp.4194305").write_bytes(data[:100])  # a killed writer's temporary
    torch.save({"x": 1}, run / "model_best.pt")
    said = []
    assert checkpoints.newest_checkpoint(run, log=said.append).name == "model_525.pt"
    assert len(said) == 1, said
    for skipped in ("model_700.pt (", "model_601.pt (its resume_state_601.pt is another write's)",
                    "model_600.pt (its resume_state_600.pt is another write's)"):
        assert skipped in said[0], said
    with pytest.raises(ValueError, match="resume_state_600.pt' is another write of iteration 600"):
        checkpoints.read_checkpoint(run / "model_600.pt", resume_state=True)
    with pytest.raises(ValueError, match="resume_state_601.pt' is from iteration 600, not 601"):
        checkpoints.read_checkpoint(run / "model_601.pt", resume_state=True)
    with pytest.raises(FileNotFoundError, match="no model_<it>.pt in"):
        checkpoints.newest_checkpoint(tmp_path / "empty")


def test_stale_temporaries_are_removed_but_a_live_writers_stay(tmp_path):
    dead, live = tmp_path / "model_3.pt.tmp.4194305", tmp_path / f"model_3.pt.tmp.{os.getppid()}"
    for p in (dead, live, tmp_path / "model_2.pt", tmp_path / "notes.tmp"):
        p.write_bytes(b"x")
    assert checkpoints.remove_stale_temporaries(tmp_path) == [dead]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["model_2.pt", "notes.tmp", live.name])


def test_only_a_checkpoint_with_env_states_is_tied_to_its_number_of_processes():
    """A slim (or pruned) checkpoint of a 2-process run has no per-rank env state: one process may resume it."""
    from warp_biped import distributed

    ck = {"warp_biped": {"distributed": {"world_size": 2}}, "actor_state_dict": {}}
    distributed.check_world_size(ck, "slim.pt", distributed.SINGLE)
    with pytest.raises(ValueError, match="written by 2 process"):
        distributed.check_world_size({**ck, "env_state": {}, "rank_states": [{}, {}]}, "full.pt", distributed.SINGLE)


# ---------------------------------------------------------------------------- foreign, old and broken files
def _bad_files(tmp: Path, teacher_ck: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, what its one-line error must say)."""
    good = torch.load(teacher_ck, weights_only=False)
    out = {}

    def put(name, obj, says):
        p = tmp / f"{name}.pt"
        torch.save(obj, p)
        out[name] = (p, says)

    out["missing"] = (tmp / "nope" / "model_9.pt", "does not exist; expected a warp_biped checkpoint")
    (tmp / "a_folder").mkdir()
    out["folder"] = (tmp / "a_folder", "is a folder; expected a checkpoint file")
    (tmp / "notes.pt").write_text("not a checkpoint\n")
    out["text"] = (tmp / "notes.pt", "could not be read: not a torch file")
    data = teacher_ck.read_bytes()
    (tmp / "cut.pt").write_bytes(data[: len(data) // 2])
    out["truncated"] = (tmp / "cut.pt", "could not be read: a damaged or truncated torch file")
    w = {"a.weight": torch.zeros(2, 2)}
    put("rsl_rl_plain", {"model_state_dict": w, "optimizer_state_dict": {}, "iter": 5, "infos": None},
        "is a plain rsl-rl checkpoint (model_state_dict, optimizer_state_dict, iter, infos)")
    put("rsl_rl_5", {"actor_state_dict": w, "critic_state_dict": w, "optimizer_state_dict": {}, "iter": 5,
                     "infos": None}, "an rsl-rl checkpoint without the env and training configs")
    old = {**good, "warp_biped": {k: v for k, v in good["warp_biped"].items() if k != "format"}}
    put("no_format", old, "has checkpoint format None, an older or foreign layout; this version reads format 1")
    put("newer", {**good, "warp_biped": {**good["warp_biped"], "format": 99}},
        "written by a newer warp_biped (checkpoint format 99")
    tc = {**good["warp_biped"]["train_cfg"], "a_field_of_another_version": 1}
    put("other_version", {**good, "warp_biped": {**good["warp_biped"], "train_cfg": tc}},
        "its training config does not fit this version (TrainCfg: unknown field(s) ['a_field_of_another_version']")
    state = teacher_ck.with_name(good["resume_state"])
    out["resume_state"] = (state, "a resume state (env state, RNG, replay buffer), not a checkpoint; its model is "
                                  "model_1.pt beside it")
    torch.jit.script(torch.nn.Linear(2, 2)).save(str(tmp / "exported.pt"))
    out["torchscript"] = (tmp / "exported.pt", "a TorchScript module (an exported policy")
    return out


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one line, got:\n{err}"
    return lines[0]


def test_eval_play_export_and_train_name_a_bad_checkpoint_in_one_line(tmp_path, teacher_run, capsys, monkeypatch):
    from warp_biped import eval as ev
    from warp_biped import export, play

    monkeypatch.chdir(tmp_path)  # export's default output folder, play's video
    clis = {
        "eval": lambda p: ev.main(["--checkpoint", str(p), "--device", "cpu"]),
        "play": lambda p: play.main(["--checkpoint", str(p), "--device", "cpu"]),
        "export": lambda p: export.main(["--checkpoint", str(p)]),
        "train --resume": lambda p: train.main(["--log_root", str(tmp_path / "logs"), "--resume", "--checkpoint",
                                                str(p)]),
        "train --init_from": lambda p: train.main(["--log_root", str(tmp_path / "logs"), *TINY, "--init_from",
                                                   str(p)]),
        "train --teacher": lambda p: train.main(["--log_root", str(tmp_path / "logs"), *TINY, "--stage", "student",
                                                 "--teacher", str(p)]),
        "train --student": lambda p: train.main(["--log_root", str(tmp_path / "logs"), *TINY, "--stage", "finetune",
                                                 "--teacher", str(teacher_run / "model_1.pt"), "--student", str(p)]),
    }
    for name, (path, says) in _bad_files(tmp_path, teacher_run / "model_1.pt").items():
        for cli, call in clis.items():
            if name == "other_version" and cli == "train --init_from":
                continue  # it takes the weights alone, not the training config
            if name == "folder" and cli == "train --resume":
                says_here = "is a folder; pass a model_<it>.pt file, or the run folder as --load_run"
            elif name == "other_version" and cli == "train --student":  # (a teacher's file, refused for that first)
                says_here = "is a teacher checkpoint, not a student's"
            else:
                says_here = says
            try:
                code = call(path)
            except SystemExit as e:
                code = e.code
            assert code == 2, f"{cli} {name}: exit code {code}"
            line = _one_line(capsys.readouterr().err)
            assert str(path) in line and says_here in line, f"{cli} {name}: {line}"
    assert not (tmp_path / "logs").exists(), "no run folder was made"
    assert not (tmp_path / "logs" / "exported").exists()


def test_train_refuses_a_checkpoint_of_another_stage_or_without_what_it_needs(tmp_path, teacher_run, capsys):
    """--resume needs every network and optimizer of the checkpoint's stage; --teacher, --init_from and
    --student name a stage; a flag that contradicts the checkpoint's stage is refused."""
    import sys as _sys

    _sys.path.insert(0, str(ROOT / "tools"))
    from slim_checkpoint import slim

    model = teacher_run / "model_1.pt"
    ck = torch.load(model, weights_only=False)
    student = tmp_path / "student.pt"
    torch.save({**ck, "warp_biped": {**ck["warp_biped"], "stage": "student"}}, student)
    weights = tmp_path / "weights.pt"
    slim(model, weights, weights_only=True)
    logs = ["--log_root", str(tmp_path / "logs")]
    cases = [
        (logs + ["--resume", "--checkpoint", str(POLICIES_DIR / "teacher_policy.pt")],
         "lacks critic_state_dict, optimizer_state_dict, discriminator_state_dict, discriminator_optimizer_state_dict: "
         "it is a policy-only file (a shipped policy, or slim --policy)"),
        (logs + ["--resume", "--checkpoint", str(weights)],
         "lacks optimizer_state_dict, discriminator_optimizer_state_dict: it is weights without optimizer states"),
        (logs + TINY + ["--init_from", str(student)], f"--init_from {str(student)!r} is a student checkpoint, not a "
                                                      "teacher's"),
        (logs + TINY + ["--stage", "student", "--teacher", str(student)], "is a student checkpoint, not a teacher's"),
        (logs + TINY + ["--stage", "finetune", "--teacher", str(model), "--student", str(model)],
         f"--student {str(model)!r} is a teacher checkpoint, not a student's"),
        (logs + ["--resume", "--checkpoint", str(tmp_path / "runs" / "model_3.pt")], "does not exist"),
        (logs + ["--resume", "--load_run", str(tmp_path / "no_run")], "--load_run"),
    ]
    for argv, says in cases:
        assert train.main(argv) == 2, argv
        line = _one_line(capsys.readouterr().err)
        assert says in line, line
    with pytest.raises(SystemExit, match=r"--stage student \(the run is a teacher run\)"):
        train.main(logs + ["--resume", "--stage", "student", "--checkpoint", str(model)])
    assert not (tmp_path / "logs").exists()


def test_eval_speeds_error_names_the_flag_and_value(capsys):
    from warp_biped import eval as ev

    with pytest.raises(SystemExit):
        ev.main(["--checkpoint", "teacher", "--speeds", "abc"])
    line = _one_line(capsys.readouterr().err.splitlines()[-1])
    assert "argument --speeds: expected comma-separated numbers (e.g. 0.5,1.0), got 'abc'" in line


def test_eval_and_play_missing_checkpoint_is_one_line_without_traceback(tmp_path):
    """The CLIs as a user runs them: exit code 2, one line on stderr."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    missing = tmp_path / "runs" / "model_5.pt"
    for module in ("warp_biped.eval", "warp_biped.play"):
        r = subprocess.run([sys.executable, "-m", module, "--checkpoint", str(missing), "--device", "cpu"],
                           capture_output=True, text=True, env=env, cwd=tmp_path)
        assert r.returncode == 2, r.stderr
        line = _one_line(r.stderr)
        assert line.startswith(f"python -m {module}: error: --checkpoint {str(missing)!r} does not exist"), line


# ---------------------------------------------------------------------------- campaign state (slim, resumable)
def _as_if_saved_on_cuda(monkeypatch):
    """torch.save tags every storage cuda:0, as a GPU machine's file is: loading it needs map_location on a CPU."""
    import torch.serialization as ser

    monkeypatch.setattr(ser, "location_tag", lambda storage: "cuda:0")


def _assert_equal_state(got, want, where: str) -> None:
    if isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want), where
        for k in want:
            _assert_equal_state(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, (list, tuple)):
        assert len(got) == len(want), where
        for i, (a, b) in enumerate(zip(got, want)):
            _assert_equal_state(a, b, f"{where}[{i}]")
    elif torch.is_tensor(want):  # (a slim file's bfloat16 Adam moments load as float32: the cast is exact)
        assert torch.equal(got.cpu(), want.cpu().to(got.dtype)), where
    else:
        assert got == want, where


@pytest.mark.parametrize("stage", ["teacher", "student"])
def test_campaign_state_resumes_from_a_slim_file_outside_any_run(stage, tmp_path, teacher_run, monkeypatch):
    """tools/slim_checkpoint.py SRC DST of a 2-iteration run, written as on a GPU machine, then
    `train --resume --checkpoint DST` (no --stage: the file's): a new run folder continues at iteration 2 with the
    file's weights, normalizers and optimizers and its env config, and trains a third iteration."""
    sys.path.insert(0, str(ROOT / "tools"))
    from slim_checkpoint import slim

    logs = tmp_path / "logs"
    if stage == "teacher":
        src = teacher_run / "model_1.pt"
    else:
        train.train(train.parse_args(["--log_root", str(logs), *TINY, "--stage", "student", "--teacher",
                                      str(teacher_run / "model_0.pt"), "--max_iterations", "2",
                                      "--save_interval", "1"]))
        src = next((logs / "a1_biped").iterdir()) / "model_1.pt"
    dst = tmp_path / "assets" / "campaign" / f"{stage}.pt"
    with monkeypatch.context() as m:
        _as_if_saved_on_cuda(m)
        kept = slim(src, dst)
    assert dst.stat().st_size <= 15e6, "a campaign state is committed: 15 MB at most"
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="CUDA"):
            torch.load(dst, weights_only=False)  # the file really is a GPU machine's
    assert not any(k in kept for k in checkpoints.RESUME_ENTRIES + checkpoints.STATE_LINK)
    args = train.parse_args(["--log_root", str(logs), "--resume", "--checkpoint", str(dst), "--max_iterations", "3"])
    env, runner, tc, log_dir = build(args)
    assert tc.stage == stage and runner.current_learning_iteration == 2
    assert log_dir.parent == logs / "a1_biped" and log_dir != src.parent and not (dst.parent / "train.yaml").exists()
    saved_env = dict(kept["warp_biped"]["env_cfg"], device="cpu")
    assert env.cfg.to_dict() == saved_env, "the env config is the checkpoint's"
    alg = runner.alg
    if stage == "teacher":
        nets = {"actor_state_dict": alg.actor, "critic_state_dict": alg.critic,
                "discriminator_state_dict": alg.discriminator}
        optims = {"optimizer_state_dict": alg.optimizer, "discriminator_optimizer_state_dict": alg.disc_optimizer}
        assert alg.updates_done == kept["ppo_updates_done"] == 2
        assert alg.learning_rate == kept["optimizer_state_dict"]["param_groups"][0]["lr"]
    else:
        nets = {"student_state_dict": alg.student, "teacher_state_dict": alg.teacher}
        optims = {"optimizer_state_dict": alg.optimizer}
    for key, net in nets.items():  # normalizers included: they are in the state dicts
        _assert_equal_state(net.state_dict(), kept[key], key)
    for key, opt in optims.items():
        # the fused update steps its optimizers fused and on the device; they save in plain Adam's form
        _assert_equal_state(plain_state_dict(opt), kept[key], key)
    runner.learn(1)
    assert (log_dir / "model_2.pt").is_file()
    meta = checkpoints.read_checkpoint(log_dir / "model_2.pt")["warp_biped"]
    assert meta["resumed_from"] == str(dst) and meta["stage"] == stage
    assert sorted(p.name for p in dst.parent.iterdir()) == [dst.name], "nothing written beside the campaign file"


def test_a_slim_rough_state_carries_the_curriculum_levels(tmp_path):
    """A rough run's checkpoint carries its terrain levels per column (not per env); a resume from the slim file
    (no env state) draws its levels from them and starts every robot on its new tile."""
    sys.path.insert(0, str(ROOT / "tools"))
    from slim_checkpoint import slim

    logs = tmp_path / "logs"
    train.train(train.parse_args(["--log_root", str(logs), *TINY, "--terrain", "rough"]))
    src = next((logs / "a1_biped").iterdir()) / "model_0.pt"
    ck = checkpoints.read_checkpoint(src)
    counts = np.asarray(ck["curriculum_counts"])
    assert counts.sum() == 8 and counts.shape[1] == 10, "8 envs over the 10 rows of each column"
    kept = slim(src, tmp_path / "teacher.pt")
    assert "curriculum_counts" in kept and "env_state" not in kept
    kept["curriculum_counts"] = np.zeros_like(counts)
    kept["curriculum_counts"][:, 6] = 1  # every column's robots on level 6
    torch.save(kept, tmp_path / "teacher.pt")
    args = train.parse_args(["--log_root", str(logs), "--resume", "--checkpoint", str(tmp_path / "teacher.pt"),
                             "--max_iterations", "2"])
    env, runner, tc, log_dir = build(args)
    cur = env.terrain.curriculum
    assert cur.levels.tolist() == [6] * 8
    origins = cur.tile_origins[6, cur.types]
    torch.testing.assert_close(cur.env_origins, origins)
    xy = env.sim.root_pose[:, :2].cpu()
    assert (torch.linalg.norm(xy - origins[:, :2].cpu(), dim=1) < 2.0).all(), "robots reset onto their new tiles"
