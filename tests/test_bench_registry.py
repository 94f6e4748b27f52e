"""tools/bench_kernels.py: every registered name runs a benchmark function (a misplaced decorator once registered
a config helper as "env_profile", which only failed on the GPU machine)."""

import importlib.util
import inspect
from pathlib import Path


def _load_bench():
    path = Path(__file__).resolve().parents[1] / "tools" / "bench_kernels.py"
    spec = importlib.util.spec_from_file_location("bench_kernels", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_registered_benchmark_takes_n_and_opts():
    bench = _load_bench()
    assert {"sim", "env_step", "env_profile", "terrain_options", "mujoco_c"} <= set(bench.BENCHMARKS)
    for name, fn in bench.BENCHMARKS.items():
        assert fn.__name__.startswith("bench_"), f"{name!r} is registered to {fn.__name__}"
        assert list(inspect.signature(fn).parameters) == ["n", "opts"], f"{name!r}: {inspect.signature(fn)}"
