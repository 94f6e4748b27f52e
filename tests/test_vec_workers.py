"""WorkerVecEnv (warp_biped/vec_workers.py): K worker processes give the rollout of one and of BipedEnv, resume
through their saved state, refuse a state of another split, and report workers that fail, die or hang instead of
waiting.

The module starts its worker envs once, at the same time (each worker imports Warp and Newton and builds its env:
the slow part), on a small rough grid so the curriculum's levels and draws are covered too. The failure tests end
the envs they use, so they come last."""

from __future__ import annotations

import copy
import functools
import os
import signal
import threading
import time

import pytest
import torch
import torch.multiprocessing as mp

from warp_biped.config import EnvCfg
from warp_biped.env import BipedEnv, check_world_slice
from warp_biped.vec_workers import WorkerError, WorkerVecEnv
from warp_biped.worker_plan import check_num_workers, split_worlds

torch.set_num_threads(1)

N = 5  # split 3 + 2 by two workers: unequal shares, so the offsets matter
CFG = dict(num_envs=N, device="cpu", terrain="rough", terrain_rows=4, terrain_cols=3, terrain_tile_size=4.0)


def _start(out: dict, key, cfg: EnvCfg, k: int) -> None:
    try:
        out[key] = WorkerVecEnv(cfg, k)
    except BaseException as e:  # the test that needs it reports it
        out[key] = e


@pytest.fixture(scope="module")
def envs():
    cfg = EnvCfg(**CFG)
    out = {}
    threads = [threading.Thread(target=_start, args=(out, k, copy.deepcopy(cfg), k)) for k in (1, 2)]
    for t in threads:
        t.start()
    out[0] = BipedEnv(copy.deepcopy(cfg))  # the env in this process, built while the workers start
    for t in threads:
        t.join()
    yield out
    for e in out.values():
        if isinstance(e, WorkerVecEnv):
            e.close()
            assert not any(p.is_alive() for p in e._procs)


def _live(envs, key) -> WorkerVecEnv:
    e = envs[key]
    if isinstance(e, BaseException):
        raise e
    return e


def _outputs(step_result, env) -> dict:
    obs, rew, done, extras = step_result
    out = {f"obs.{k}": v.clone() for k, v in obs.items()}
    out.update(rew=rew.clone(), done=done.clone(), time_outs=extras["time_outs"].clone(),
               amp_obs_next=extras["amp_obs_next"].clone(), episode_length=env.episode_length_buf.clone())
    out.update({f"episode.{k}": v.clone() for k, v in extras["episode"].items()})
    return out


def _assert_same(a: dict, b: dict, where: str) -> None:
    assert a.keys() == b.keys(), where
    for k in a:
        assert torch.equal(a[k], b[k]), f"{where}: {k} differs (max |diff| {(a[k].float() - b[k].float()).abs().max()})"


def test_two_workers_give_the_rollout_of_one_and_of_the_env_in_process(envs):
    """K = 1 and K = 2 (envs 0..2 and 3..4 in two processes) and BipedEnv itself: the same observations, rewards,
    dones, time-outs, AMP states, episode logs and terrain levels, bit for bit; then the K = 2 env resumes from
    its saved state, follows config edits and resets."""
    inproc, one, two = envs[0], _live(envs, 1), _live(envs, 2)
    assert two.worlds == [(0, 3), (3, 5)] and one.worlds == [(0, 5)]
    _assert_same({"obs": one.get_observations()["policy"]}, {"obs": two.get_observations()["policy"]}, "start")
    # as rsl-rl's init_at_random_ep_len: episodes part-way, two of them about to time out
    lengths = torch.tensor([one.max_episode_length - 3, 0, 500, one.max_episode_length - 12, 7], dtype=torch.int32)
    for env in (inproc, one, two):
        env.episode_length_buf = lengths
    g = torch.Generator().manual_seed(0)
    actions = [2.0 * torch.randn(N, 12, generator=g) for _ in range(20)]
    rollout, dones, time_outs = [], 0, 0
    for i, a in enumerate(actions):
        if i == 10:
            saved = two.state_dict()
        r0 = _outputs(inproc.step(a), inproc)
        r1, r2 = _outputs(one.step(a), one), _outputs(two.step(a), two)
        _assert_same(r0, r1, f"step {i}, in process / 1 worker")
        _assert_same(r1, r2, f"step {i}, 1 worker / 2 workers")
        rollout.append(r2)
        dones += int(r1["done"].sum())
        time_outs += int(r1["time_outs"].sum())
    assert time_outs >= 2 and dones > time_outs, "the rollout should cover time-outs and terminations"
    assert "episode.terrain_level" in rollout[-1]
    # the saved state continues the same episodes
    two.load_state_dict(saved)
    for i in range(10, 20):
        _assert_same(rollout[i], _outputs(two.step(actions[i]), two), f"resumed step {i}")
    # config edits between steps reach the workers (as BipedEnv follows them), and reset() resets every env
    for env in (one, two):
        env.cfg.noise.enabled = False
        env.cfg.commands.fixed = (0.5, 0.0, 0.0)
    a = torch.zeros(N, 12)
    _assert_same(_outputs(one.step(a), one), _outputs(two.step(a), two), "after a config edit")
    obs1, obs2 = one.reset(), two.reset()
    assert torch.equal(obs1["policy"], obs2["policy"]) and not two.episode_length_buf.any()
    assert torch.equal(two.commands, torch.tensor([[0.5, 0.0, 0.0]]).expand(N, 3))


def test_a_state_of_another_split_is_refused_naming_the_flag(envs):
    one, two = _live(envs, 1), _live(envs, 2)
    with pytest.raises(ValueError, match="saved by 1 workers over 5 envs.*resume with --num_workers 1"):
        two.load_state_dict(one.state_dict())
    with pytest.raises(ValueError, match="saved by an env in one process.*--num_workers 1"):
        two.load_state_dict({"host_steps": 0, "episode_log": {}})


def test_bad_worker_counts_and_world_slices_are_clear_errors():
    assert split_worlds(7, 3) == [(0, 3), (3, 5), (5, 7)]
    assert check_num_workers(0, 4, "cpu") == 0 and check_num_workers(4, 4, "cpu") == 4
    for args, message in (((-1, 4, "cpu"), "--num_workers must be an integer >= 0 .* got -1"),
                          ((5, 4, "cpu"), "--num_workers 5 is more than the 4 envs"),
                          ((2.0, 4, "cpu"), "got 2.0"),
                          ((2, 4, "cuda:0"), "--num_workers 2 is for --device cpu")):
        with pytest.raises(ValueError, match=message):
            check_num_workers(*args)
    assert check_world_slice(None, 4) == (0, 4) and check_world_slice((1, 3), 4) == (1, 3)
    for bad in ((2, 2), (0, 5), (-1, 2), (0.5, 2), "ab", 3):
        with pytest.raises(ValueError, match="worlds must be"):
            check_world_slice(bad, 4)


def test_a_worker_that_raises_is_reported_with_its_traceback(envs):
    two = _live(envs, 2)
    state = two.state_dict()
    del state["vec_workers"]["states"][1]["env.commands_wp"]
    with pytest.raises(WorkerError) as e:
        two.load_state_dict(state)
    text = str(e.value)
    assert "load_state_dict: worker 1 of 2 (envs 3..4" in text and "Traceback (most recent call last)" in text
    assert "ValueError: env state is missing ['env.commands_wp']" in text
    assert not any(p.is_alive() for p in two._procs)  # the other worker was stopped too
    with pytest.raises(WorkerError, match="earlier failure"):
        two.step(torch.zeros(N, 12))


def test_a_killed_worker_is_reported_not_waited_for(envs):
    one = _live(envs, 1)
    os.kill(one._procs[0].pid, signal.SIGKILL)
    with pytest.raises(WorkerError, match=r"step: worker 0 of 1 \(envs 0..4.*died without a report, exit code -9"):
        one.step(torch.zeros(N, 12))


def _bare_env(proc, conn, step_timeout: float) -> WorkerVecEnv:
    """A WorkerVecEnv's waiting and shutdown around a stand-in process (no Warp in it: starts in a moment)."""
    env = WorkerVecEnv.__new__(WorkerVecEnv)
    env.num_workers, env.worlds, env.step_timeout = 1, [(0, 1)], step_timeout
    env._procs, env._conns, env._closed, env._failed = [proc], [conn], False, None
    return env


@pytest.mark.parametrize("target, args, message", [
    (time.sleep, (60,), r"step: no answer within 0.5 s from worker 0 of 1 \(envs 0..0"),  # alive, silent
    (os._exit, (3,), r"step: worker 0 of 1 \(envs 0..0.*died without a report, exit code 3"),
])
def test_a_silent_or_vanished_worker_is_an_error_not_a_wait(target, args, message):
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=target, args=args, daemon=True)
    proc.start()
    env = _bare_env(proc, parent, step_timeout=0.5)
    with pytest.raises(WorkerError, match=message):
        env._wait_done([0], env.step_timeout, "step")
    proc.join(5.0)
    assert not proc.is_alive()  # a silent one is killed


def test_train_flags_name_the_bad_worker_count(tmp_path, capsys):
    from warp_biped import train

    with pytest.raises(SystemExit):
        train.parse_args(["--num_workers", "-1"])
    assert "--num_workers must be an integer >= 0 (0 or 1: the env in this process), got -1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.parse_args(["--preset", "smoke", "--resume"])
    assert "--preset smoke sizes a new run" in capsys.readouterr().err
    assert train.main(["--log_root", str(tmp_path), "--num_envs", "4", "--num_workers", "5"]) == 2
    assert "--num_workers 5 is more than the 4 envs (--num_envs)" in capsys.readouterr().err
    assert not (tmp_path / "a1_biped").exists()  # refused before a run folder was made
    from warp_biped.learning.config import device_defaults

    smoke = device_defaults("cpu", "smoke")
    assert smoke["num_envs"] == 64 and smoke["max_iterations"] == 100
    assert device_defaults("cpu")["max_iterations"] == 500


def test_worker_count_defaults_follow_cores_envs_and_the_saved_state(monkeypatch):
    from warp_biped import worker_plan

    monkeypatch.setattr(worker_plan, "usable_cores", lambda: 8)
    cpu = lambda n: EnvCfg(num_envs=n, device="cpu")  # noqa: E731
    msgs = []
    resolve = functools.partial(worker_plan.resolve_num_workers, log=lambda m, **kw: msgs.append(m))
    assert resolve(cpu(64)) == 4 and resolve(cpu(512)) == 8 and resolve(cpu(8)) == 1  # >= 16 envs a worker
    assert resolve(cpu(64), 3) == 3 and resolve(cpu(64), 0) == 1
    assert resolve(cpu(64), distributed=True) == 1 and resolve(EnvCfg(num_envs=64, device="cuda:0")) == 1
    saved = {"vec_workers": {"num_envs": 64, "worlds": [[0, 22], [22, 43], [43, 64]], "states": []}}
    assert resolve(cpu(64), saved_state=saved) == 3
    assert resolve(cpu(64), saved_state={"host_steps": 0}) == 1 and "resumes in one process" in msgs[0]
    with pytest.raises(ValueError, match="--num_workers 2 does not combine with --distributed"):
        resolve(cpu(64), 2, distributed=True)


def test_training_with_workers_resumes_exactly(tmp_path, monkeypatch):
    """The trainer on a 2-worker env, resumed after iteration 0 (the checkpoint's worker count is the default),
    ends iteration 1 with the weights of the same runner continued without a break."""
    from warp_biped import train
    from warp_biped.learning import runner as learning_runner

    monkeypatch.setattr(learning_runner, "set_threads", lambda *a: None)  # one torch thread in both: the same sums
    part = train.train(train.parse_args(["--log_root", str(tmp_path), "--num_envs", "4", "--num_steps_per_env", "4",
                                         "--save_interval", "1", "--max_iterations", "1", "--num_workers", "2"]))
    try:
        assert isinstance(part.env, WorkerVecEnv) and part.env.num_workers == 2
        rng = torch.get_rng_state()  # the resumed run reseeds torch's global generator; the continuation needs its own
        resumed = train.train(train.parse_args(["--log_root", str(tmp_path), "--resume", "--max_iterations", "2"]))
        try:
            assert isinstance(resumed.env, WorkerVecEnv) and resumed.env.num_workers == 2
            assert resumed.current_learning_iteration == 1
            torch.set_rng_state(rng)
            part.learn(1)  # the uninterrupted continuation (it rewrites model_0.pt, read already)
            want = part.alg.actor.state_dict()
            for k, v in resumed.alg.actor.state_dict().items():
                torch.testing.assert_close(v, want[k], rtol=0, atol=0, msg=f"actor {k} differs")
        finally:
            resumed.env.close()
    finally:
        part.env.close()


def test_the_learner_runs_one_torch_thread_while_workers_step_and_its_own_in_updates():
    from types import SimpleNamespace

    from warp_biped import worker_plan

    seen = []
    runner = SimpleNamespace(alg=SimpleNamespace(update=lambda: seen.append(torch.get_num_threads()) or "losses"))
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        worker_plan.learner_threads(runner)
        assert torch.get_num_threads() == 1  # the rollout's
        assert runner.alg.update() == "losses" and seen == [2]
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
