"""Distributed training on the CPU: 2 processes (torchrun, gloo backend, Warp's CPU device), 4 envs each.

The ranks end with identical policy, critic and discriminator weights and normalizer statistics (the normalizers
counted both ranks' samples) while their envs and AMP replay buffers differ (seeds seed + rank); rank 1 writes no
files; a checkpoint carries both ranks' states, resuming it with 2 processes continues exactly, and with 1 process
it is refused.

Run as a script (by torchrun) this file is the worker: it trains through ``warp_biped.train.train`` and rank 0
saves every rank's final state to ``<out>/ranks.pt``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import torch

pytestmark = pytest.mark.skipif(
    not (torch.distributed.is_available() and torch.distributed.is_gloo_available()), reason="needs torch's gloo"
)

NPROC = 2
ENVS_PER_RANK = 4
STEPS = 8
ITERS = 3


# ---------------------------------------------------------------------------- worker (runs under torchrun)
def _record_writes(log: list):
    """Audit hook that records every file this process opens for writing, creates, renames or removes."""
    write_flags = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_TRUNC

    def hook(event, args):
        if event == "open":
            path, mode, flags = args
            writing = (isinstance(mode, str) and any(c in mode for c in "wax+")) or (
                isinstance(flags, int) and flags & write_flags
            )
            if writing and isinstance(path, (str, bytes, os.PathLike)):
                log.append(("open", os.fsdecode(path)))
        elif event in ("os.mkdir", "os.rename", "os.remove", "os.rmdir", "os.symlink", "os.link"):
            log.append((event, os.fsdecode(args[0]) if isinstance(args[0], (str, bytes, os.PathLike)) else "?"))

    return hook


def _worker(out_dir: str, argv: list[str]) -> None:
    rank = int(os.environ["RANK"])
    writes: list = []
    if rank != 0:
        sys.addaudithook(_record_writes(writes))
    torch.set_num_threads(1)
    from warp_biped import distributed, train

    runner = train.train(train.parse_args(argv))
    alg = runner.alg

    def host(d):
        return {k: v.detach().cpu().clone() if torch.is_tensor(v) else v for k, v in d.items()}

    state = {
        "iter": runner.current_learning_iteration,
        "actor": host(alg.actor.state_dict()),
        "critic": host(alg.critic.state_dict()),
        "discriminator": host(alg.discriminator.state_dict()),
        "learning_rate": alg.learning_rate,
        "replay": host(alg.replay_buffer.state_dict()),
        "env_state": runner.env.state_dict(),
        "num_envs": runner.env.num_envs,
        "torch_threads": torch.get_num_threads(),
    }
    import warp as wp

    state["writes"] = [w for w in writes if not _ignorable(w[1], str(wp.config.kernel_cache_dir))]
    info = distributed.DistInfo(int(os.environ["WORLD_SIZE"]), rank, int(os.environ["LOCAL_RANK"]))
    gathered = distributed.gather_to_main(state, info)
    if rank == 0:
        torch.save(gathered, Path(out_dir) / "ranks.pt")
    distributed.shutdown()


def _ignorable(path: str, kernel_cache: str) -> bool:
    """Not files at all, or caches: bytecode, Warp's kernel cache (a cold cache compiles)."""
    return (
        "__pycache__" in path
        or path.endswith(".pyc")
        or path.startswith(kernel_cache)
        or path.startswith(("/dev/", "/proc/"))
    )


# ---------------------------------------------------------------------------- tests
def _launch(out: Path, log_root: Path, *extra: str) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    argv = [
        "--device", "cpu", "--distributed", "--log_root", str(log_root),
        "--num_envs", str(NPROC * ENVS_PER_RANK), "--num_steps_per_env", str(STEPS),
        "--max_iterations", str(ITERS), "--save_interval", "1", *extra,
    ]  # fmt: skip
    if "--resume" not in extra:  # every checkpoint keeps its resume state: the resume test starts from model_1
        argv += ["--set", "train.keep_resume_states=0"]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={NPROC}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("WORLD_SIZE", None)
    p = subprocess.run([*cmd, __file__, str(out), *argv], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, f"torchrun failed ({p.returncode}):\n{p.stdout[-4000:]}\n{p.stderr[-4000:]}"
    ranks = torch.load(out / "ranks.pt", weights_only=False)
    assert len(ranks) == NPROC
    return {"ranks": ranks, "stdout": p.stdout}


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    base = tmp_path_factory.mktemp("dist")
    log_root = base / "logs"
    run = _launch(base / "out_fresh", log_root)
    runs = list((log_root / "a1_biped").iterdir())
    assert len(runs) == 1, f"one run folder, got {runs}"
    return {**run, "log_root": log_root, "run_dir": runs[0], "base": base}


def _assert_same(a: dict, b: dict, what: str) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), f"{what} {k} differs between the ranks"


def test_ranks_end_with_identical_models_and_normalizers(fresh):
    r0, r1 = fresh["ranks"]
    assert r0["iter"] == r1["iter"] == ITERS - 1
    assert r0["num_envs"] == r1["num_envs"] == ENVS_PER_RANK  # --num_envs is the total
    assert r0["torch_threads"] == r1["torch_threads"] == 1
    for part in ("actor", "critic", "discriminator"):
        _assert_same(r0[part], r1[part], part)
    assert r0["learning_rate"] == r1["learning_rate"]
    # they are trained, not merely broadcast at the start: the final weights are those of the last checkpoint
    ck = torch.load(fresh["run_dir"] / f"model_{ITERS - 1}.pt", weights_only=False)
    _assert_same(ck["actor_state_dict"], r0["actor"], "checkpoint vs rank 0 actor")

    # the normalizers counted both ranks' samples (all-reduced statistics), not each rank's own
    total = ITERS * STEPS * ENVS_PER_RANK * NPROC
    assert int(r0["actor"]["obs_normalizer.count"]) == total
    assert int(r0["critic"]["obs_normalizer.count"]) == total
    amp = ck["warp_biped"]["train_cfg"]["amp"]
    per_rank = sum(
        amp["num_mini_batches"] * 4 * min(amp["mini_batch_size"], ENVS_PER_RANK * STEPS * (it + 1))
        for it in range(ITERS)
    )  # each discriminator mini-batch updates the normalizer with policy + reference (s, s') pairs
    assert int(r0["discriminator"]["normalizer.count"]) == NPROC * per_rank

    # each rank simulated its own envs (seed + rank) and keeps its own replay buffer
    assert not torch.equal(r0["replay"]["states"], r1["replay"]["states"])
    e0, e1 = r0["env_state"], r1["env_state"]
    assert any(not (e0[k] == e1[k]).all() for k in e0 if k.startswith("sim.")), "both ranks simulated the same"


def test_only_rank0_writes(fresh):
    r0, r1 = fresh["ranks"]
    # libraries' scratch (tempfile probing the temp dir, torch's inductor cache dir) is all rank 1 may touch
    log_root = str(fresh["log_root"].resolve())
    scratch = tempfile.gettempdir()
    ours = [w for w in r1["writes"] if os.path.realpath(w[1]).startswith(log_root)]
    assert ours == [], f"rank 1 wrote into the run folder: {ours[:10]}"
    # Warp's kernel cache is shared library state too: on a cold cache every rank compiles (and cleans up) there
    warp_cache = os.path.realpath(os.environ.get("WARP_CACHE_PATH", os.path.expanduser("~/.cache/warp")))

    def library_scratch(path: str) -> bool:
        real = os.path.realpath(path)
        return real.startswith(scratch) or real.startswith(warp_cache) or os.path.basename(path).startswith("wp_")

    elsewhere = [w for w in r1["writes"] if not library_scratch(w[1])]
    assert elsewhere == [], f"rank 1 wrote outside the temp dir: {elsewhere[:10]}"
    run = fresh["run_dir"]
    names = {p.name for p in run.iterdir()}
    assert {"env.yaml", "train.yaml", "runner.yaml", "distributed.yaml", "model_0.pt", f"model_{ITERS - 1}.pt"} <= names
    assert not [n for n in names if ".tmp." in n]
    assert len(list(run.glob("events.out.tfevents.*"))) == 1, "one tensorboard writer (rank 0)"

    from warp_biped import checkpoints

    ck = checkpoints.read_checkpoint(run / "model_1.pt", resume_state=True)
    meta = ck["warp_biped"]
    assert meta["distributed"]["world_size"] == NPROC
    assert meta["distributed"]["num_envs_per_rank"] == ENVS_PER_RANK
    assert meta["distributed"]["rank_seeds"] == [0, 1]
    assert meta["env_cfg"]["num_envs"] == NPROC * ENVS_PER_RANK and meta["env_cfg"]["seed"] == 0
    assert len(ck["rank_states"]) == NPROC
    assert ck["env_state"] is ck["rank_states"][0]["env_state"] or set(ck["env_state"]) == set(
        ck["rank_states"][0]["env_state"]
    )


def test_resume_with_same_world_size_continues_exactly(fresh):
    """Resume model_1.pt with 2 processes: iteration 2 reproduces the uninterrupted run on both ranks."""
    resumed = _launch(
        fresh["base"] / "out_resumed",
        fresh["log_root"],
        "--resume", "--load_run", fresh["run_dir"].name, "--checkpoint", "model_1.pt",
    )["ranks"]  # fmt: skip
    for r, (a, b) in enumerate(zip(resumed, fresh["ranks"], strict=True)):
        assert a["iter"] == b["iter"] == ITERS - 1
        for part in ("actor", "critic", "discriminator"):
            for k in a[part]:
                torch.testing.assert_close(a[part][k], b[part][k], rtol=0, atol=1e-6, msg=f"rank {r} {part} {k}")
        torch.testing.assert_close(a["replay"]["states"], b["replay"]["states"], rtol=0, atol=0)
        for k, v in a["env_state"].items():
            if k.startswith(("sim.", "env.")):
                assert (v == b["env_state"][k]).all(), f"rank {r} env state {k} differs after resume"


def test_resume_with_other_world_size_is_refused(fresh):
    from warp_biped import train
    from warp_biped.learning.runner import build

    args = train.parse_args(
        ["--device", "cpu", "--log_root", str(fresh["log_root"]), "--resume", "--load_run", fresh["run_dir"].name]
    )
    with pytest.raises(ValueError, match=r"written by 2 process\(es\), this run has 1.*--nproc_per_node=2"):
        build(args)


def test_distributed_cli_errors(tmp_path, monkeypatch, capsys):
    from warp_biped import distributed, train

    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(k, raising=False)
    assert train.main(["--device", "cpu", "--distributed", "--log_root", str(tmp_path)]) == 2
    assert "torchrun --nproc_per_node=K" in capsys.readouterr().err
    monkeypatch.setenv("WORLD_SIZE", "2")
    assert train.main(["--device", "cpu", "--log_root", str(tmp_path)]) == 2
    assert "--distributed is not set" in capsys.readouterr().err
    with pytest.raises(ValueError, match="not divisible by the 2 processes"):
        distributed.split_envs(9, distributed.DistInfo(2, 0, 0))
    with pytest.raises(ValueError, match="pass --device cuda"):
        distributed.rank_device("cuda:1", distributed.DistInfo(2, 0, 0))
    assert not list(tmp_path.iterdir())


if __name__ == "__main__":
    _worker(sys.argv[1], sys.argv[2:])
