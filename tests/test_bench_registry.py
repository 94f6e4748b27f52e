"""tools/bench_kernels.py: every registered name runs a benchmark function (a misplaced decorator once registered
a config helper as "env_profile", which only failed on the GPU machine)."""

import inspect


def test_every_registered_benchmark_takes_n_and_opts(load_tool):
    bench = load_tool("bench_kernels")
    assert {"sim", "env_step", "env_profile", "terrain_options", "mujoco_c"} <= set(bench.BENCHMARKS)
    for name, fn in bench.BENCHMARKS.items():
        assert fn.__name__.startswith("bench_"), f"{name!r} is registered to {fn.__name__}"
        assert list(inspect.signature(fn).parameters) == ["n", "opts"], f"{name!r}: {inspect.signature(fn)}"


def test_profile_sorts_cuda_kernel_records_into_ours_and_physics(load_tool):
    """Names as the activity timer reported them on an H200: the env's kernels count as ours, mujoco_warp's not
    (a prefix mismatch once put every kernel under physics and the env at 0.000 ms)."""
    bench = load_tool("bench_kernels")
    own = bench._own_kernel_names()
    assert {"push_history", "policy_obs", "pd_torques", "find_deepest"} <= own
    assert bench.is_own_kernel("forward kernel push_history_8abf7738", own)
    assert bench.is_own_kernel("forward kernel reward_terms_bea55f23", own)
    assert bench.is_own_kernel("policy_obs_b86a7603", own)
    assert not bench.is_own_kernel("forward kernel _tile_cholesky_solve_block__locals__kernel_3b5b000c", own)
    assert not bench.is_own_kernel("forward kernel update_geom_properties_kernel_004f626e", own)


def test_bad_bench_flags_are_clear_errors(load_tool, capsys):
    import pytest

    bench = load_tool("bench_kernels")
    for flags, message in ((["--seconds", "nan"], "--seconds must be a finite number > 0, got nan"),
                           (["--num_worlds", "64", "0"], "--num_worlds entry must be an integer >= 1, got 0"),
                           (["--env_terrains", "stair"], "--env_terrains: unknown terrain(s) ['stair']"),
                           (["--collide_intervals", "0"], "--collide_intervals entry")):
        with pytest.raises(SystemExit):
            bench.parse_args(flags)
        assert message in capsys.readouterr().err
    assert bench.parse_args(["--quick"]).num_worlds == [16, 64]


def test_update_bench_times_both_updates_and_sees_their_host_reads(load_tool):
    """The learning-phase benchmark on a tiny flat teacher: rsl-rl's update and the fused one timed in one run, and
    the host reads inside each: rsl-rl's three loss reads in each of the epochs x mini-batches, the fused update's
    one read of all its logs."""
    bench = load_tool("bench_kernels")
    opts = bench.parse_args(["--bench", "update", "--num_worlds", "8", "--env_terrains", "plane", "--repeat", "1",
                             "--warmup", "0"])
    assert opts.update_impls == ["rsl_rl", "fused"]
    r = bench.BENCHMARKS["update"](8, opts)["terrains"]["plane"]
    for impl in ("rsl_rl", "fused"):
        u = r["updates"][impl]
        assert u["update_s"]["best"] > 0 and u["env_steps_per_update"] == 8 * 24
        assert u["gpu_busy_s"] is None  # CPU: no profiler pass
    # PPO 5 epochs x 4 mini-batches (TrainCfg defaults), 3 reads each, plus Adam's host-side step counters
    assert r["updates"]["rsl_rl"]["host_syncs"]["torch.item"] >= 3 * 5 * 4, r["updates"]["rsl_rl"]["host_syncs"]
    assert r["updates"]["fused"]["host_syncs"] == {"torch.tolist": 1}, r["updates"]["fused"]["host_syncs"]
    assert r["speedup_over_rsl_rl"]["fused"] > 0 and r["host_cpu_over_rsl_rl"]["fused"] > 0
    assert r["updates"]["fused"]["host_cpu_s"]["best"] > 0


def test_rollout_bench_splits_a_step_and_finds_only_the_iterations_reads(load_tool):
    bench = load_tool("bench_kernels")
    opts = bench.parse_args(["--bench", "rollout", "--num_worlds", "4", "--env_terrains", "plane", "--repeat", "1",
                             "--seconds", "0.2", "--warmup", "1"])
    r = bench.BENCHMARKS["rollout"](4, opts)["terrains"]["plane"]
    ms = r["serial_ms_per_step"]
    assert all(ms[k] > 0 for k in ("act", "env", "book"))
    assert abs(ms["sum"] - (ms["act"] + ms["env"] + ms["book"])) < 1e-9
    # one iteration (24 steps) of a sync-free rollout: its NaN read and its episode copy, nothing per step
    assert r["steps_counted"] == 24
    assert sum(r["host_syncs_per_iteration"].values()) <= 4, r["host_syncs_per_iteration"]


def test_launch_count_bench_sees_every_package_and_no_idle_mujoco_parts(load_tool):
    """The launch counter sees the env's, Newton's and mujoco_warp's kernels of one env step (4 substeps: the PD
    kernel 4 times), and none of the MuJoCo parts the Simulator leaves out (motors, root weld, joint passives)."""
    bench = load_tool("bench_kernels")
    opts = bench.parse_args(["--bench", "launches", "--num_worlds", "4", "--env_terrains", "plane", "--warmup", "2"])
    r = bench.BENCHMARKS["launches"](4, opts)["terrains"]["plane"]
    assert set(r["by_package"]) >= {"warp_biped", "newton", "mujoco_warp"}, r["by_package"]
    assert r["total"] == sum(r["by_package"].values()) == sum(r["kernels"].values())
    assert r["kernels"]["pd_torques"] == 4 and r["kernels"]["reward_terms"] == 1, r["kernels"]
    idle = [k for k in r["kernels"] if k.startswith(("_actuator_", "_transmission", "_equality_weld",
                                                     "_spring_damper_dof_passive", "_friction_dof"))]
    assert not idle, idle
