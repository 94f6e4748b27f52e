"""The rollout's NaN check and episode statistics without a host sync per step (warp_biped.rollout_checks)."""

import pytest
import torch
from rsl_rl.utils.logger import Logger
from tensordict import TensorDict

from warp_biped import rollout_checks, train
from warp_biped.learning.runner import build

torch.set_num_threads(1)


class _Writer:  # stands in for tensorboard: process_env_step only asks whether there is one
    pass


def _logger(n):
    lg = Logger(None, {"algorithm": {}, "num_steps_per_env": 4}, {}, n, False, 1, 0, "cpu")
    lg.writer = _Writer()
    return lg


def test_deferred_logger_keeps_rsl_rl_episode_statistics():
    n, g = 37, torch.Generator().manual_seed(3)
    ours, theirs = _logger(n), _logger(n)
    rollout_checks.defer_logger(ours)
    for it in range(4):
        for _ in range(24):
            rewards = torch.randn(n, generator=g)
            dones = (torch.rand(n, generator=g) < 0.15).float()
            extras = {"episode": {"x": torch.tensor(float(it))}}
            ours.process_env_step(rewards, dones, extras)
            theirs.process_env_step(rewards, dones, extras)
        if it == 0:
            assert len(ours.rewbuffer) == 0 < len(theirs.rewbuffer), "nothing reaches the host before the flush"
        ours.flush_episodes()
        assert list(ours.rewbuffer) == pytest.approx(list(theirs.rewbuffer), abs=1e-6)
        assert list(ours.lenbuffer) == list(theirs.lenbuffer)
        torch.testing.assert_close(ours.cur_reward_sum, theirs.cur_reward_sum)
        torch.testing.assert_close(ours.cur_episode_length, theirs.cur_episode_length)
    assert len(theirs.rewbuffer) == 100 and len(ours.ep_extras) == len(theirs.ep_extras) == 96


def test_deferred_nan_check_names_the_group_once_per_rollout():
    check = rollout_checks.DeferredNaNCheck()
    obs = TensorDict({"policy": torch.zeros(4, 3), "history": torch.zeros(4, 2, 3)}, batch_size=[4])
    for _ in range(3):
        check.record(obs, torch.zeros(4), torch.zeros(4))
    check.raise_if_nan()  # clean rollout: nothing
    bad = obs.clone()
    bad["history"][2, 1, 0] = float("nan")
    check.record(obs, torch.zeros(4), torch.zeros(4))
    check.record(bad, torch.zeros(4), torch.zeros(4))  # one bad step ...
    check.record(obs, torch.zeros(4), torch.zeros(4))  # ... is not forgotten by a clean one after it
    with pytest.raises(ValueError, match="observation group 'history'") as e:
        check.raise_if_nan()
    assert "policy" not in str(e.value) and "rewards" not in str(e.value)
    check.raise_if_nan()  # the flags were consumed with the report
    check.record(obs, torch.tensor([0.0, float("nan"), 0.0, 0.0]), torch.zeros(4))
    with pytest.raises(ValueError, match="in rewards"):
        check.raise_if_nan()


def _count_syncs(fn, *args):
    """What makes the host wait for the device while fn(*args) runs (rollout_checks.count_host_syncs)."""
    with rollout_checks.count_host_syncs() as counts:
        fn(*args)
    return counts


def _rollout_steps(runner, env, steps):
    obs = env.get_observations()
    for _ in range(steps):
        obs = rollout_checks.rollout_step(runner, env, obs)


@pytest.mark.parametrize("stage", ["teacher", "student"])
def test_training_rollout_steps_make_no_host_sync(tmp_path, stage):
    argv = ["--log_root", str(tmp_path), "--num_envs", "4", "--num_steps_per_env", "8", "--max_iterations", "1",
            "--terrain", "rough"]  # with the curriculum and the height scan, on a small grid:
    argv += ["--set", "env.terrain_rows=2", "--set", "env.terrain_cols=6", "--set", "env.terrain_tile_size=4.0"]
    if stage == "student":
        teacher = train.train(train.parse_args(argv + ["--run_name", "t"]))
        argv += ["--stage", "student", "--teacher", str(next((tmp_path / "a1_biped").glob("*_t")) / "model_0.pt")]
        del teacher
    counts = {}
    for sync_free in (False, True):
        env, runner, tc, _ = build(train.parse_args(argv + ["--set", f"train.sync_free_rollout={sync_free}"]))
        runner.logger.init_logging_writer()
        _rollout_steps(runner, env, 1)  # first step: Warp's graph capture and lazy initialisation
        counts[sync_free] = _count_syncs(_rollout_steps, runner, env, 3)  # steps 2-4 of 8
        runner.logger.stop_logging_writer()
    assert sum(counts[False].values()) >= 3 * 8, f"the counter sees rsl-rl's per-step syncs: {counts[False]}"
    assert sum(counts[True].values()) == 0, f"host syncs in a sync-free rollout: {dict(counts[True])}"


def test_sync_counter_sees_torch_and_warp_reads_and_restores_them():
    import warp as wp

    orig = torch.Tensor.item, wp.array.numpy, wp.synchronize
    x, a = torch.ones(3), wp.zeros(3, dtype=float, device="cpu")
    with rollout_checks.count_host_syncs() as counts:
        x.sum().item()
        bool(x.any())
        a.numpy()
        wp.synchronize()
        x.mul_(2.0)  # no read
    assert counts["torch.item"] == 1 and counts["torch.__bool__"] == 1, dict(counts)
    assert counts["warp.numpy"] == 1 and counts["warp.synchronize"] == 1, dict(counts)
    assert sum(counts.values()) == 4, dict(counts)
    assert (torch.Tensor.item, wp.array.numpy, wp.synchronize) == orig
