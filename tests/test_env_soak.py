"""BipedEnv on a terrain of every type: the height scan against a numpy reference, then a 10k-env-step
random-action soak with full randomization, noise, frequent kicks and pushes: no NaN/Inf anywhere."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import warp as wp
from test_env import np_state, ref_amp
from warp_biped.kernels.heights import scan_points_xy
from warp_biped.terrains.heightfields import TERRAIN_TYPES

from warp_biped import rollout_checks
from warp_biped.config import EnvCfg, RandomizationCfg
from warp_biped.env import BipedEnv

torch.set_num_threads(1)
wp.config.quiet = True

N = 8


@pytest.fixture(scope="module")
def env():
    cfg = EnvCfg(
        num_envs=N,
        seed=2,
        terrain="rough",
        terrain_rows=2,
        terrain_cols=8,
        terrain_tile_size=3.0,
        # kicks or force pushes (up to 150 N) every 1-2 s
        randomization=RandomizationCfg(push_interval=(1.0, 2.0), push_force=(20.0, 150.0)),
    )
    return BipedEnv(cfg)


def test_terrain_covers_every_type(env):
    cur = env.terrain.curriculum
    assert len(set(cur.types.tolist())) == N
    # 2 levels: robots start on level 0; neither construction nor reset() counts as a finished episode
    assert cur.levels.tolist() == [0] * N
    env.reset()
    assert cur.levels.tolist() == [0] * N
    names = set(env.terrain.grid.cfg.proportions)
    assert {"flat", "uniform", "wave", "stepping_stones", "slope", "stairs", "obstacles"} <= names
    assert all(n in TERRAIN_TYPES or n in ("slope", "stairs") for n in names)


def test_height_scan_on_terrain_matches_numpy(env):
    grid = env.terrain.grid
    # the top level (difficulty 1): level 0 of every type is flat or nearly, so no scan would see relief there
    cur = env.terrain.curriculum
    cur.levels[:] = 1
    cur.env_origins[:] = cur.tile_origins[cur.levels, cur.types]
    env.terrain._origins.copy_(cur.env_origins)  # origins_wp views this tensor: the next reset starts there
    env.reset()
    for _ in range(2):
        st = np_state(env)
        p, q = st["pos"], st["quat"]
        yaw = 2 * np.arctan2(q[:, 2], q[:, 3])  # heading: the twist about world z
        off = scan_points_xy().astype(np.float64)
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        x = p[:, :1] + c * off[None, :, 0] - s * off[None, :, 1]
        y = p[:, 1:2] + s * off[None, :, 0] + c * off[None, :, 1]
        h = grid.height_at(x, y)  # the mesh's top sheet, walls included (EnvCfg.height_walls)
        # some scan points lie next to walls, where the grid's own triangles would read otherwise
        assert (np.abs(h - grid.height_at(x, y, walls=False)) > 0.01).any()
        clean = np.clip(p[:, 2:3] - h - env.cfg.height_scan_offset, -1, 1)
        scan = env.obs_buf["height_scan"].numpy()
        # noise is on in this env: U(-level, level) around the clean scan
        lvl = env.cfg.noise.height_scan
        assert np.all(np.abs(scan - clean) <= lvl + 1e-4)
        assert np.abs(scan - clean).max() > 0.5 * lvl
        assert clean.std(axis=1).max() > 0.05, "some robot stands on uneven ground"
        # base height above the terrain under the base (privileged and AMP)
        hb = grid.height_at(p[:, 0], p[:, 1])
        np.testing.assert_allclose(env.obs_buf["privileged"][:, 44].numpy(), p[:, 2] - hb, atol=1e-4)
        np.testing.assert_allclose(env.obs_buf["amp"].numpy(), ref_amp(env, hb), atol=5e-4, rtol=1e-4)
        # the biped heading equals the scan's yaw for an upright robot
        heading = np.arctan2(st["Rb"][:, 1, 0], st["Rb"][:, 0, 0])
        up = st["Rb"][:, 2, 2] > 0.99
        np.testing.assert_allclose(np.cos(heading[up] - yaw[up]), 1.0, atol=1e-3)
        env.step(torch.zeros(N, 12))


def test_soak_10k_random_steps_every_terrain_no_nan(env):
    gen = torch.Generator().manual_seed(0)
    steps = 10_000 // N
    bad = torch.zeros((), dtype=torch.bool)
    max_abs = torch.zeros(())
    resets = torch.zeros(N)
    data = env.sim.solver.mjw_data
    njmax, nconmax = env.cfg.constraint_budget()
    assert (njmax, nconmax) == EnvCfg.CONSTRAINT_BUDGETS["feet"]  # the env's default contact mode
    rows = contacts = 0
    for k in range(steps):
        if k % 97 == 0:
            env.push(torch.arange(0, N, 3), force=(60.0, -40.0, 20.0), duration=0.2, point=(0.05, 0.0, 0.1))
        a = torch.randn(N, 12, generator=gen) * 1.5
        obs, rew, done, extras = env.step(a)
        vals = [obs[g] for g in ("policy", "privileged", "height_scan", "amp", "history")]
        vals += [rew, extras["amp_obs_next"], env.reward_terms, env.sim.joint_q, env.sim.joint_qd]
        for v in vals:
            bad |= ~torch.isfinite(v).all()
        max_abs = torch.maximum(max_abs, env.sim.joint_qd[:, :6].abs().max())
        resets += done.float()
        # the feet-only constraint budget holds on every terrain, falls included (mujoco_warp drops rows past njmax;
        # its contact pool is n x nconmax for all worlds together, so a per-world count under nconmax is a margin)
        rows = max(rows, int(data.nefc.numpy().max()))
        ncon = int(data.nacon.numpy()[0])
        contacts = max(contacts, int(np.bincount(data.contact.worldid.numpy()[:ncon], minlength=N).max()))
        for v in extras["episode"].values():
            bad |= ~torch.isfinite(v).all()
        if k % 250 == 249:
            assert not bad, f"non-finite values by step {k}"
    assert not bad
    assert 0 < rows < njmax, f"constraint rows per world reached {rows} of njmax {njmax}"
    assert 0 < contacts <= nconmax, f"contacts in one world reached {contacts} (nconmax {nconmax})"
    assert float(max_abs) < 100.0, f"root velocity blew up: {float(max_abs)}"
    assert resets.sum() > 0 and (resets > 0).sum() >= N // 2, "random actions make robots fall and reset"
    assert math.isfinite(float(env.terrain.mean_level()))
    assert float(extras["episode"]["terrain_level"]) == float(env.terrain.mean_level())  # logged per iteration
    # and per terrain type: the mean level of the envs whose column has that type
    cur, cols = env.terrain.curriculum, np.array(env.terrain.grid.col_types)
    types = cols[cur.types.numpy()]
    for name in set(cols):
        want = cur.levels.numpy()[types == name].mean()
        np.testing.assert_allclose(float(extras["episode"][f"terrain_level/{name}"]), want, rtol=1e-6)


def test_steps_with_falls_resets_kicks_and_inertia_updates_make_no_host_sync():
    """No host sync inside `step` (issue 4's speed rules) over 2 s of random actions: falls and their resets in the
    kernels, the curriculum, kicks and force pushes every 0.1-0.3 s of an episode, and the inertial hand-over every
    25 steps. The counter sees each read (`.item()`, `.numpy()`, `bool(tensor)`, a Warp synchronize) as one that
    would sync on CUDA."""
    cfg = EnvCfg(num_envs=N, seed=3, terrain="rough", terrain_rows=2, terrain_cols=8, terrain_tile_size=3.0,
                 randomization=RandomizationCfg(push_interval=(0.1, 0.3), push_force=(20.0, 150.0)))
    env = BipedEnv(cfg)
    gen = torch.Generator().manual_seed(1)
    steps = int(2.0 / env.step_dt)
    next_kick = wp.to_torch(env.next_kick_wp)  # a view: reading it in the loop would be a sync
    resets, kicks = torch.zeros(N), torch.zeros(N)
    with rollout_checks.count_host_syncs() as syncs:
        for _ in range(steps):
            before = next_kick.clone()
            _, _, done, _ = env.step(torch.randn(N, 12, generator=gen) * 1.5)
            resets += done.float()
            kicks += ((next_kick != before) & ~done).float()  # a kick draws the step of the next one
    assert sum(syncs.values()) == 0, f"host syncs in {steps} env steps: {dict(syncs)}"
    assert resets.sum() > 0, "random actions make robots fall and reset"
    assert kicks.sum() > 0, "kicks or pushes every 0.1-0.3 s"
    assert env._host_steps >= 25, "the inertial hand-over ran"
