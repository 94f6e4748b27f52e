"""The termination kernel on synthetic contact forces: which bodies end an episode, at which force."""

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from warp_biped.kernels import terminations as T

from warp_biped.config import EnvCfg

MJCF = Path(__file__).resolve().parents[1] / "assets" / "a1" / "a1.xml"


def _body_names():
    """Bodies in the MJCF's depth-first order (the order of a world's bodies in Newton and MuJoCo)."""
    root = ET.parse(MJCF).getroot().find("worldbody")
    return [b.get("name") for b in root.iter("body")]


def _run(forces, contact=1.0, rear_calf=1.0):
    n = forces.shape[0]
    out = [wp.zeros(n, dtype=int, device="cpu") for _ in range(2)]
    done = wp.zeros(n, dtype=wp.bool, device="cpu")
    cause = wp.zeros(n, dtype=int, device="cpu")
    up = np.tile([0.0, 0.0, -1.0], (n, 1)).astype(np.float32)
    wp.launch(T.terminations, dim=n, device="cpu", inputs=[
        wp.array(forces.reshape(-1, 3), dtype=wp.vec3, device="cpu"), wp.full(n, 0.5, dtype=float, device="cpu"),
        wp.array(up, dtype=wp.vec3, device="cpu"), wp.zeros(n, dtype=int, device="cpu"), 1000,
        contact, wp.full(n, rear_calf, dtype=float, device="cpu") if np.isscalar(rear_calf) else
        wp.array(np.asarray(rear_calf, np.float32), dtype=float, device="cpu"), 0.25, 1.0],
        outputs=[*out, done, cause])
    return out[0].numpy().copy()


def test_every_body_but_the_rear_feet_ends_an_episode_and_the_rear_calves_have_their_own_threshold():
    names = _body_names()
    assert len(names) == T.NUM_BODIES
    assert names.index("RR_calf") == T.RR_CALF and names.index("RL_calf") == T.RL_CALF
    forces = np.zeros((T.NUM_BODIES, T.NUM_BODIES, 3), np.float32)
    for w in range(T.NUM_BODIES):  # world w: 5 N on body w alone
        forces[w, w, 2] = 5.0
    allowed = {"RR_foot", "RL_foot"}
    expect = np.array([0 if n in allowed else 1 for n in names])
    np.testing.assert_array_equal(_run(forces), expect)  # the paper's rule: any touch above 1 N
    # a 10 N threshold for the rear calves: their 5 N touch passes, every other forbidden body still ends it
    calves = np.array([n in ("RR_calf", "RL_calf") for n in names])
    np.testing.assert_array_equal(_run(forces, rear_calf=10.0), np.where(calves, 0, expect))
    np.testing.assert_array_equal(_run(forces * 3.0, rear_calf=10.0), expect)  # 15 N: above it again


def test_rear_calf_force_is_validated():
    cfg = EnvCfg()
    cfg.termination.rear_calf_force = -1.0
    with pytest.raises(ValueError, match="rear_calf_force"):
        cfg.validate()
    cfg.termination.rear_calf_force = None
    cfg.validate()


@pytest.mark.parametrize("rear_calf", [None, 10.0])
def test_eval_forbidden_contacts_apply_the_kernels_thresholds(rear_calf):
    """eval's falls-by-body list names a body only where the termination kernel would end the run on it."""
    from types import SimpleNamespace

    from warp_biped.evaluation.protocol import forbidden_contacts

    names = _body_names()
    forces = np.zeros((T.NUM_BODIES, T.NUM_BODIES, 3), np.float32)
    for w in range(T.NUM_BODIES):
        forces[w, w, 0] = 5.0
    cfg = EnvCfg()
    cfg.termination.rear_calf_force = rear_calf
    peak = wp.array(forces.reshape(-1, 3), dtype=wp.vec3, device="cpu")  # the step's peaks, as terminations read
    env = SimpleNamespace(num_envs=T.NUM_BODIES, cfg=cfg, sim=SimpleNamespace(contact_force_peak_wp=peak))
    listed, touching = forbidden_contacts(env)
    assert "RR_foot" not in listed and "RL_foot" not in listed
    flags = touching().numpy()
    limit = cfg.termination.contact_force
    kernel = _run(forces, contact=limit, rear_calf=limit if rear_calf is None else rear_calf)
    np.testing.assert_array_equal(flags.any(axis=1).astype(int), kernel)
    for w, name in enumerate(names):  # and the body it names is the touching one
        assert list(np.array(listed)[flags[w]]) == ([name] if kernel[w] else [])


def test_rear_calf_threshold_is_per_world():
    names = _body_names()
    forces = np.zeros((4, T.NUM_BODIES, 3), np.float32)
    forces[:, names.index("RL_calf"), 2] = 5.0
    limits = np.array([1.0, np.inf, 10.0, 4.0], np.float32)
    np.testing.assert_array_equal(_run(forces, rear_calf=limits), [1, 0, 0, 1])


def _grid_env(free_levels, curriculum=True):
    from warp_biped.env import BipedEnv

    cfg = EnvCfg(num_envs=8, device="cpu", terrain="rough", terrain_rows=4, terrain_cols=2, terrain_tile_size=4.0,
                 terrain_proportions={"stairs": 1.0, "flat": 1.0}, terrain_curriculum=curriculum, use_graph=False)
    cfg.termination.rear_calf_free_levels = free_levels
    return BipedEnv(cfg)


def test_rear_calf_free_levels_follow_the_curriculum_and_never_reach_evaluation():
    import torch

    env = _grid_env(2)
    levels = env.terrain.curriculum.levels
    levels.copy_(torch.tensor([0, 1, 2, 3, 0, 1, 2, 3]))
    env._update_rear_calf_limits()
    lim = env.rear_calf_limit_wp.numpy()
    assert np.all(np.isinf(lim[levels.numpy() < 2])) and np.all(lim[levels.numpy() >= 2] == 1.0)
    # a limb pressing with 5 N: the termination kernel ends only the worlds on levels >= 2
    names = _body_names()
    forces = np.zeros((8, T.NUM_BODIES, 3), np.float32)
    forces[:, names.index("RR_calf"), 2] = 5.0
    np.testing.assert_array_equal(_run(forces, rear_calf=lim), (levels.numpy() >= 2).astype(int))
    # off the curriculum (as evaluation builds its envs) the paper's rule holds on every level
    frozen = _grid_env(2, curriculum=False)
    assert np.all(frozen.rear_calf_limit_wp.numpy() == 1.0)
    env.cfg.termination.rear_calf_free_levels = 0
    env._sync_runtime_flags()
    assert np.all(env.rear_calf_limit_wp.numpy() == 1.0)


def test_rear_calf_free_levels_is_validated():
    cfg = EnvCfg()
    cfg.termination.rear_calf_free_levels = -1
    with pytest.raises(ValueError, match="rear_calf_free_levels"):
        cfg.validate()
