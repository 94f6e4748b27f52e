"""Shared fixtures. SolverMuJoCo's first compile takes minutes on a cold cache, so the tests share one Simulator
(built once per session) and reset it to a known state before each use."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch
import warp as wp

wp.config.quiet = True  # Warp < 1.19; in 1.19 `quiet` is gone and log_level does it
wp.config.log_level = getattr(wp, "LOG_WARNING", 30)
torch.set_num_threads(1)  # the test machines have 2 shared cores; torch's pool would fight Warp's kernels

SHARED_WORLDS = 8


@pytest.fixture(scope="session")
def _shared_sim():
    from warp_biped.sim import SimCfg, Simulator

    sim = Simulator(SimCfg(num_worlds=SHARED_WORLDS, device="cpu", pose="quadruped"))
    # model arrays tests may change; restored before every test
    sim._test_defaults = {"body_mass": sim.body_mass.clone()}
    return sim


def restore_defaults(sim) -> None:
    """All worlds at rest in the configured pose, default gains/targets, no wrench, original masses."""
    d = sim._test_defaults
    if not torch.equal(sim.body_mass, d["body_mass"]):
        sim.body_mass.copy_(d["body_mass"])
        sim.notify_model_changed("body")
    sim.kp.fill_(sim.cfg.kp)
    sim.kd.fill_(sim.cfg.kd)
    sim.ext_wrench.zero_()
    from warp_biped import robot

    sim.set_targets(np.tile(robot.default_joint_pos(sim.cfg.pose), (sim.num_worlds, 1)))
    sim.reset(torch.ones(sim.num_worlds, dtype=torch.bool))


@pytest.fixture
def sim(_shared_sim):
    """The shared 8-world CPU simulator (quadruped pose), reset before and after the test."""
    restore_defaults(_shared_sim)
    yield _shared_sim
    restore_defaults(_shared_sim)


@pytest.fixture(scope="session")
def load_tool():
    """`load_tool("bench_kernels")`: tools/<name>.py as a module (the tools are scripts, not installed)."""

    def load(name: str):
        path = Path(__file__).resolve().parents[1] / "tools" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load
