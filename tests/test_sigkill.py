"""SIGKILL-safe training: `python -m warp_biped.train --device cpu` killed (SIGKILL, no handler runs) inside a
rollout, in the middle of a checkpoint file's write and between a resume state and its model, then resumed each
time: every file left reads, each resume starts after the newest complete checkpoint, and every statistic, weight
and env state equals an uninterrupted run's.

The kill points are drawn from a seeded RNG and reached through tests/kill_points.py (the training CLI with a pause
point; the test sends SIGKILL once the child is there).
"""

from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

from warp_biped import checkpoints, train  # noqa: E402
from warp_biped.policies import load_policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STEPS, ITERS, EVERY = 4, 10, 2  # env steps per iteration, iterations, save interval
ARGS = ["--device", "cpu", "--num_envs", "8", "--num_steps_per_env", str(STEPS), "--max_iterations", str(ITERS),
        "--save_interval", str(EVERY), "--run_name", "kill"]
#: rsl-rl's per-iteration lines that measure wall time: the only ones a resumed run may print differently
TIMING = ("Steps per second", "Collection time", "Learning time", "Iteration time", "Time elapsed", "ETA")
WAIT_S = 600  # a child that never reaches its kill point fails the test instead of hanging it


def _blocks(out: str) -> dict[int, list[str]]:
    """rsl-rl's printed block per iteration, without its timing lines."""
    blocks, it = {}, None
    for line in out.splitlines():
        m = re.search(r"Learning iteration (\d+)/(\d+)", line)
        if m:
            it = int(m.group(1))
            blocks[it] = [line.strip()]
            continue
        if it is None:
            continue
        label = line.split(":", 1)[0].strip()
        if label not in TIMING:
            blocks[it].append(line.rstrip())
        if label == "ETA":
            it = None
    return blocks


def _scalars(files: list[Path]) -> dict[tuple[str, int], float]:
    """Tensorboard scalars (tag, iteration) -> value; wall-time ones left out."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    out = {}
    for f in files:
        for e in EventFileLoader(str(f)).Load():
            for v in e.summary.value:
                if v.tag.startswith("Perf/") or v.tag.endswith("/time"):
                    continue
                out[(v.tag, e.step)] = v.tensor.float_val[0] if v.tensor.float_val else v.simple_value
    return out


def _assert_same_tensors(a, b, where: str) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{where}: keys differ"
        for k in a:
            _assert_same_tensors(a[k], b[k], f"{where}.{k}")
    elif torch.is_tensor(a):
        assert torch.equal(a, b), f"{where} differs"
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), f"{where}: lengths differ"
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same_tensors(x, y, f"{where}[{i}]")
    elif hasattr(a, "shape"):  # numpy
        assert (a == b).all(), f"{where} differs"


def _run_child(argv: list[str], kill_at: str, tmp: Path, journal: Path):
    """Starts the training CLI and SIGKILLs it at `kill_at`. Returns (returncode, stdout, pid)."""
    marker = tmp / "paused"
    marker.unlink(missing_ok=True)
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "KILL_MARKER": str(marker), "KILL_JOURNAL": str(journal),
           "KILL_AT": kill_at, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    log = tmp / f"child_{len(list(tmp.glob('child_*')))}.log"
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, str(ROOT / "tests" / "kill_points.py"), *argv], stdout=f,
                                stderr=subprocess.STDOUT, env=env, cwd=tmp)
        try:
            deadline = time.monotonic() + WAIT_S
            while not marker.exists():
                if proc.poll() is not None:
                    pytest.fail(f"exited ({proc.returncode}) before {kill_at}:\n{log.read_text()[-3000:]}")
                if time.monotonic() > deadline:
                    pytest.fail(f"did not reach its kill point {kill_at} in {WAIT_S} s")
                time.sleep(0.05)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=WAIT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return proc.returncode, log.read_text(), proc.pid


def test_sigkill_at_random_moments_then_resume_continues_as_if_uninterrupted(tmp_path, capsys):
    rng = random.Random(41)
    kills = [
        f"step:{rng.randint(STEPS + 1, 4 * STEPS)}",  # in a rollout, after the first checkpoint
        f"save:{rng.randint(1, 4)}:{rng.uniform(0.05, 0.95):.3f}",  # a resume state or a model half-written
        f"replace:{2 * rng.randint(0, 1) + 1}",  # a resume state in place, its model not yet written
    ]
    ref = train.train(train.parse_args(ARGS + ["--log_root", str(tmp_path / "ref")]))  # uninterrupted
    assert ref.current_learning_iteration == ITERS - 1
    ref_blocks = _blocks(capsys.readouterr().out)
    assert sorted(ref_blocks) == list(range(ITERS))
    ref_run = next((tmp_path / "ref" / "a1_biped").iterdir())

    journal, run, chain_blocks = tmp_path / "journal", None, {}
    for kill_at in [*kills, None]:  # None: the last resume, run to the end in this process
        argv = ARGS + (["--log_root", str(tmp_path / "chain")] if run is None else ["--resume", "--load_run", str(run)])
        done = {int(m) for m in re.findall(r"^model_(\d+)\.pt$", journal.read_text() if journal.exists() else "",
                                           re.M)}
        if kill_at:
            rc, out, pid = _run_child(argv, kill_at, tmp_path, journal)
            assert rc == -signal.SIGKILL, out[-3000:]
        else:
            assert train.main(argv) == 0
            out, pid = capsys.readouterr().out, os.getpid()
        run = run or next((tmp_path / "chain" / "a1_biped").iterdir())
        start = max(done) + 1 if done else 0  # after the newest checkpoint whose model file was complete
        assert f"iterations {start}..{ITERS - 1}" in out, out[-3000:]
        blocks = _blocks(out)
        assert min(blocks, default=start) == start
        for it, lines in blocks.items():  # this process's statistics are the uninterrupted run's
            assert lines == ref_blocks[it], f"after {kill_at}: iteration {it} logged differently"
            chain_blocks[it] = lines
        if kill_at is None:
            break
        written = {int(m) for m in re.findall(r"^model_(\d+)\.pt$", journal.read_text(), re.M)}
        # what the kill left: every checkpoint file reads, the newest complete one resumes exactly
        temps = sorted(p.name for p in run.glob("*.tmp.*"))
        assert all(t.endswith(f".tmp.{pid}") for t in temps), f"a resume left a dead writer's files: {temps}"
        if kill_at.startswith("save"):
            assert temps, "the kill came mid-write: the half-written file is under a temporary name"
        for p in run.glob("*.pt"):
            if p.name.startswith("model_"):
                checkpoints.read_checkpoint(p, resume_state=True)
            else:
                assert isinstance(torch.load(p, weights_only=False)["env_state"], dict), p
        newest = checkpoints.newest_checkpoint(run)
        assert newest.name == f"model_{max(written)}.pt", f"after {kill_at}"
        assert "env_state" in set(checkpoints.read_checkpoint(newest, resume_state=True)), "its resume state is there"
        load_policy(newest)  # eval and play read it
    assert sorted(chain_blocks) == list(range(ITERS))
    assert not list(run.glob("*.tmp.*")), "the last resume removed what the kills left"
    events = sorted(p for p in run.glob("events.out.tfevents.*") if f".{pid}." in p.name)
    ref_scalars, got = _scalars(sorted(ref_run.glob("events.out.tfevents.*"))), _scalars(events)
    assert got and all(got[k] == ref_scalars[k] for k in got), "the last resume logged other values"
    for p in sorted(run.glob("model_*.pt")):  # weights, optimizers and normalizers equal, bit for bit
        a = torch.load(p, weights_only=False)
        b = torch.load(ref_run / p.name, weights_only=False)
        for k in a:
            if k.endswith("state_dict") or k == "ppo_updates_done":
                _assert_same_tensors(a[k], b[k], f"{p.name} {k}")
    final = checkpoints.read_checkpoint(run / f"model_{ITERS - 1}.pt", resume_state=True)
    ref_final = checkpoints.read_checkpoint(ref_run / f"model_{ITERS - 1}.pt", resume_state=True)
    _assert_same_tensors(final["env_state"], ref_final["env_state"], "final env state")
    _assert_same_tensors(final["amp_replay_buffer"], ref_final["amp_replay_buffer"], "final replay buffer")
