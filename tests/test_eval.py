"""Evaluation: metric definitions on hand-computed cases, a tiny eval run producing a well-formed table and JSON,
the push impulse, and the plots (CPU, few small envs)."""

import json
import math

import matplotlib.image as mpimg
import pytest
import torch

from warp_biped import eval as eval_cli
from warp_biped.evaluation import metrics, report
from warp_biped.evaluation import protocol as ev

DT = 0.02


class RandomPolicy:
    """Stands in for warp_biped.policies.Policy: small random actions, deterministic given the seed."""

    stage = "teacher"

    def __init__(self, scale=0.05, seed=0):
        self.scale = scale
        self.gen = torch.Generator().manual_seed(seed)

    def __call__(self, obs):
        n = obs["policy"].shape[0]
        return self.scale * torch.randn(n, 12, generator=self.gen).to(obs["policy"].device)


# ------------------------------------------------------------------------------------------------ metrics
def test_recorder_fall_at_3s_and_half_speed():
    steps = int(round(5.0 / DT))
    rec = metrics.TrackingRecorder(3)
    cmd = torch.tensor([1.0, 1.0, 2.0])
    fall_step = int(round(3.0 / DT))  # robot 1 terminates in the step that ends at t = 3 s
    for k in range(1, steps + 1):
        # robot 0 walks at half the command, robot 1 exactly until it falls, robot 2 at 3 m/s for 2 commanded
        v = torch.tensor([0.5, 1.0 if k < fall_step else 7.0, 3.0])  # 7.0: a reset robot's state, must not count
        # robot 1's fall is a tilt plus a contact; a cause on a live (not terminated) robot must be ignored
        rec.update(v, cmd, torch.tensor([0, int(k == fall_step), 0]), torch.tensor([2, 5 if k == fall_step else 0, 0]))
    half = rec.summary(slice(0, 1), 1.0, DT)
    assert half["acc"] == pytest.approx(50.0)
    assert half["succ"] == 100.0 and half["num_success"] == 1
    assert half["mean_alive_s"] == pytest.approx(5.0)
    fell = rec.summary(slice(1, 2), 1.0, DT)
    assert fell["succ"] == 0.0 and fell["num_success"] == 0
    assert fell["acc"] == pytest.approx(100.0)  # tracked perfectly while alive; the post-reset 7.0 is excluded
    assert fell["mean_fall_time_s"] == pytest.approx(3.0)
    assert fell["mean_alive_s"] == pytest.approx(3.0 - DT)
    assert fell["falls_by"] == {"contact": 1, "base_low": 0, "tilt": 1}
    assert half["falls_by"] == {"contact": 0, "base_low": 0, "tilt": 0}
    both = rec.summary(slice(0, 2), 1.0, DT)
    assert both["succ"] == 50.0 and both["num_robots"] == 2
    assert both["acc"] == pytest.approx(75.0)  # each robot weighs the same: e = (0.5 + 0) / 2
    fast = rec.summary(slice(2, 3), 2.0, DT)
    assert fast["acc"] == pytest.approx(50.0)
    assert fast["horizon_s"] == pytest.approx(5.0)
    assert fell["falls_by_body"] == {} and "falls_by_body" in half  # no body names given


def test_recorder_keeps_the_bodies_touching_at_each_fall():
    rec = metrics.TrackingRecorder(3, body_names=("trunk", "RR_calf", "RL_calf"))
    cmd = torch.ones(3)
    touch = torch.zeros(3, 3, dtype=torch.bool)
    touch[0, 1] = True  # robot 0 touches with its right calf and does not fall: not counted
    rec.update(cmd, cmd, torch.tensor([0, 0, 0]), torch.tensor([0, 0, 0]), touch)
    touch = torch.zeros(3, 3, dtype=torch.bool)
    touch[1, 1] = touch[1, 2] = True  # robot 1 falls on both calves
    touch[2, 0] = True  # robot 2 falls on its trunk
    rec.update(cmd, cmd, torch.tensor([0, 1, 1]), torch.tensor([0, 1, 1]), touch)
    touch = torch.ones(3, 3, dtype=torch.bool)  # after the falls: a reset robot's contacts must not count
    rec.update(cmd, cmd, torch.tensor([0, 0, 0]), torch.tensor([0, 0, 0]), touch)
    assert rec.summary(slice(0, 3), 1.0, DT)["falls_by_body"] == {"trunk": 1, "RR_calf": 1, "RL_calf": 1}
    assert rec.summary(slice(1, 2), 1.0, DT)["falls_by_body"] == {"RR_calf": 1, "RL_calf": 1}
    assert rec.summary(slice(0, 1), 1.0, DT)["falls_by_body"] == {}
    only_1 = rec.fall_counts(slice(None), torch.tensor([False, True, False]))  # e.g. the falls after a push
    assert only_1["falls_by_body"] == {"RR_calf": 1, "RL_calf": 1} and only_1["falls_by"]["contact"] == 1
    with pytest.raises(ValueError, match=r"touching must be \(3, 3\)"):
        rec.update(cmd, cmd, torch.zeros(3), None, torch.zeros(3, 2, dtype=torch.bool))
    assert "falls_by_ground" not in only_1  # no ground rise given


def test_ground_rise_reads_the_terrain_along_the_heading():
    """eval.ground_rise (from the height scan) equals h(0.3 m ahead) - h(0.3 m behind) on the numpy terrain,
    for robots placed on the flanks of a stair pyramid (rising and falling ground) and on its flat top."""
    import numpy as np

    from warp_biped.config import EnvCfg, InitCfg, NoiseCfg
    from warp_biped.env import BipedEnv

    env = BipedEnv(EnvCfg(num_envs=4, terrain="stairs_up", terrain_difficulty=1.0, terrain_rows=1, terrain_cols=1,
                          terrain_tile_size=4.0, use_graph=False, noise=NoiseCfg(enabled=False),
                          init=InitCfg(random_yaw=False)))
    grid = env.terrain.grid
    centre = env.terrain.curriculum.tile_origins[0, 0].clone()
    dx = torch.tensor([-1.25, 0.0, 0.95, 1.55])  # before the top (ground rises ahead), on it, past it (falls)
    origins = centre.repeat(4, 1)
    origins[:, 0] += dx
    origins[:, 2] = torch.as_tensor(grid.height_at(origins[:, 0].numpy(), origins[:, 1].numpy()))
    env.terrain._origins[:] = origins
    env.reset()
    obs = env.get_observations()
    pos = env.sim.root_pose[:, :3].numpy().astype(np.float64)
    yaw = ev.biped_heading(env.sim.root_pose[:, 3:7]).numpy().astype(np.float64)
    c, s_ = np.cos(yaw), np.sin(yaw)
    ahead = grid.height_at(pos[:, 0] + 0.3 * c, pos[:, 1] + 0.3 * s_, walls=env.cfg.height_walls)
    behind = grid.height_at(pos[:, 0] - 0.3 * c, pos[:, 1] - 0.3 * s_, walls=env.cfg.height_walls)
    got = ev.ground_rise(obs, env).numpy()
    np.testing.assert_allclose(got, ahead - behind, atol=2e-3)
    assert got[0] > 0.1 and abs(got[1]) < 1e-3 and got[2] < -0.1 and got[3] < -0.1  # 0.12 m steps, 0.3 m treads


def test_recorder_sorts_falls_by_the_ground_under_the_robot():
    """The ground rise of the step a robot fell in decides: above +RISE_M ascending, below -RISE_M descending, else
    level; the rises of later (reset) steps and of robots that do not fall do not count."""
    rec = metrics.TrackingRecorder(5)
    cmd = torch.ones(5)
    r = metrics.TrackingRecorder.RISE_M
    rec.update(cmd, cmd, torch.tensor([0, 0, 0, 0, 0]), ground_rise=torch.tensor([0.1, 0.1, 0.1, 0.1, 0.1]))
    rec.update(cmd, cmd, torch.tensor([1, 1, 1, 0, 1]), ground_rise=torch.tensor([0.14, -2 * r, 0.5 * r, -0.3, -r]))
    rec.update(cmd, cmd, torch.tensor([0, 0, 0, 0, 0]), ground_rise=torch.full((5,), -1.0))
    got = rec.summary(slice(None), 1.0, DT)["falls_by_ground"]
    assert got == {"ascending": 1, "descending": 1, "level": 2}
    assert rec.summary(slice(3, 4), 1.0, DT)["falls_by_ground"] == {"ascending": 0, "descending": 0, "level": 0}
    with pytest.raises(ValueError, match="ground_rise"):
        rec.update(cmd, cmd, torch.zeros(5))


def test_accuracy_floor_and_errors():
    assert metrics.accuracy(0.25, 0.5) == pytest.approx(50.0)
    assert metrics.accuracy(1.5, 1.0) == 0.0  # floored
    with pytest.raises(ValueError):
        metrics.accuracy(0.1, 0.0)
    rec = metrics.TrackingRecorder(1)
    rec.update(torch.tensor([0.0]), torch.tensor([1.0]), torch.tensor([1]))  # dead in its first step
    s = rec.summary(slice(0, 1), 1.0, DT)
    assert s["succ"] == 0.0 and s["acc"] == 0.0 and s["num_with_alive_time"] == 0


def test_push_summary_and_asymmetry():
    alive_at_push = torch.tensor([True, True, True, False])
    fell = torch.tensor([False, True, False, False])
    peak = torch.tensor([0.4, 1.2, 0.6, 9.0])
    p = metrics.push_summary(alive_at_push, fell, peak)
    assert p["num_pushed"] == 3 and p["num_recovered"] == 2 and p["num_fell_before_push"] == 1
    assert p["recovery_rate"] == pytest.approx(200 / 3)
    assert p["recovered_of_all"] == pytest.approx(100 * 2 / alive_at_push.numel())
    none = metrics.push_summary(torch.zeros(3, dtype=torch.bool), torch.zeros(3, dtype=torch.bool), torch.zeros(3))
    assert none["recovery_rate"] is None and none["recovered_of_all"] == 0.0  # no robot standing: no rate, not 0 %
    assert p["peak_dev_mean"] == pytest.approx(2.2 / 3) and p["peak_dev_max"] == pytest.approx(1.2)
    assert p["peak_dev_mean_recovered"] == pytest.approx(0.5)
    a = metrics.force_asymmetry(torch.tensor([110.0, 110.0]), torch.tensor([90.0, 90.0]))
    assert a["asymmetry_pct"] == pytest.approx(20.0)


def test_recorder_rear_foot_force_asymmetry_over_alive_steps():
    """Per cell, the rear feet's F_z pooled over every robot's alive steps; the step a robot fell in (its reset
    state's forces) is left out, and the asymmetry is 100 x (L - R) / ((L + R) / 2)."""
    rec = metrics.TrackingRecorder(3)
    cmd = torch.ones(3)
    for k in range(1, 5):
        fz = torch.tensor([[60.0, 40.0], [50.0, 50.0], [30.0, 10.0]])
        if k == 3:
            fz[1] = torch.tensor([900.0, 0.0])  # robot 1 falls in step 3: these forces must not count
        rec.update(torch.ones(3), cmd, torch.tensor([0, int(k == 3), 0]), rear_fz=fz)
    a = rec.summary(slice(0, 2), 1.0, DT)
    # robot 0: 4 steps of (60, 40), robot 1: 2 steps of (50, 50) -> L = 340 / 6, R = 260 / 6
    assert a["mean_fz_rl"] == pytest.approx(340 / 6) and a["mean_fz_rr"] == pytest.approx(260 / 6)
    assert a["asymmetry_pct"] == pytest.approx(100 * 80 / 300)
    assert rec.summary(slice(2, 3), 1.0, DT)["asymmetry_pct"] == pytest.approx(100.0)
    with pytest.raises(ValueError, match="rear_fz must be given on every update"):
        rec.update(torch.ones(3), cmd, torch.zeros(3))
    with pytest.raises(ValueError, match=r"rear_fz must be \(3, 2\)"):
        metrics.TrackingRecorder(3).update(torch.ones(3), cmd, torch.zeros(3), rear_fz=torch.zeros(3, 4))
    assert "asymmetry_pct" not in metrics.TrackingRecorder(1).summary(slice(None), 1.0, DT)  # none recorded


def test_paper_table_and_markdown_layout():
    assert set(metrics.PAPER_TABLE_II) == set(metrics.TABLE_TERRAINS)
    assert metrics.paper_value("stairs", 2.0, "acc") == 53.38
    assert metrics.paper_value("uniform", 0.5, "succ") == 92.3
    assert metrics.paper_value("uniform", 0.7, "acc") is None
    cell = {"acc": 12.5, "succ": 100.0}
    md = metrics.markdown_table({"uniform": {0.5: cell, 1.0: cell}, "obstacles": {0.5: cell, 1.0: cell}})
    rows = [ln for ln in md.splitlines() if ln.startswith("| ")]
    assert rows[0] == "| Speed | Metric | Uniform | Obstacles |"
    assert len(rows) == 1 + 2 * 2
    assert rows[1].startswith("| 0.5 m/s | Acc (%) | 12.50 (82.76) | 12.50 (80.88) |")
    assert rows[4].startswith("| 1 m/s | Succ (%) | 100.00 (90.00) |")
    # with the rear-foot force asymmetry: a third row per speed, ours only
    md = metrics.markdown_table({"uniform": {0.5: {**cell, "asymmetry_pct": -3.14}, 1.0: cell}})
    rows = [ln for ln in md.splitlines() if ln.startswith("| ")]
    assert len(rows) == 1 + 2 * 3
    assert rows[3] == "| 0.5 m/s | F_z RL-RR (%) | -3.1 |" and rows[6] == "| 1 m/s | F_z RL-RR (%) | – |"


# ------------------------------------------------------------------------------------------------ env runs
def test_block_commands_hold_through_the_run():
    cfg = ev.EvalCfg(num_envs=2, randomization=False)
    env = ev.make_eval_env("plane", 4, 0.2, 1.5, cfg)
    cmd = ev.block_commands(2, (0.5, 1.5), env.device)
    assert cmd[:, 0].tolist() == [0.5, 0.5, 1.5, 1.5]
    obs = ev.start(env, cmd)
    assert torch.equal(env.commands, cmd)
    before = obs["policy"].clone()
    for _ in range(5):
        obs, *_ = env.step(torch.zeros(4, 12))
    alive = ~env.terminated_buf.bool()
    assert torch.equal(env.commands[alive], cmd[alive])
    # the first observation already carried the block commands: the two blocks differ in the command entries
    assert not torch.allclose(before[0], before[2])


def _yawed_biped_quat(yaw: float) -> torch.Tensor:
    """The biped stance quaternion (xyzw) turned by `yaw` about world z."""
    from warp_biped import robot

    qs = torch.as_tensor(robot.BIPED_BASE_QUAT, dtype=torch.float64)
    qz = torch.tensor([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)], dtype=torch.float64)
    (x1, y1, z1, w1), (x2, y2, z2, w2) = qz, qs  # qz * qs
    return torch.stack([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])


def test_biped_heading_of_a_turned_stance():
    yaws = [0.0, 0.4, -1.2, 3.0]
    q = torch.stack([_yawed_biped_quat(y) for y in yaws])
    assert torch.allclose(ev.biped_heading(q), torch.tensor(yaws, dtype=torch.float64), atol=1e-9)
    # leaning forward (pitching the biped toward its belly) leaves the heading alone
    lean = torch.tensor([0.0, math.sin(0.15), 0.0, math.cos(0.15)], dtype=torch.float64)
    qs = q[1]
    x1, y1, z1, w1 = qs
    x2, y2, z2, w2 = lean  # qs * lean: a rotation about the trunk's own y axis
    leaned = torch.stack([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                          w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])
    assert abs(float(ev.biped_heading(leaned[None])[0]) - 0.4) < 1e-9


def test_eval_envs_find_contacts_every_substep_whatever_the_training_used():
    """A policy trained with reused contacts (--set env.collide_interval=2) is judged on the full physics."""
    import dataclasses

    from warp_biped.config import EnvCfg

    trained = dataclasses.replace(EnvCfg(), collide_interval=2)
    env = ev.make_eval_env("flat", 2, 1.0, 1.0, ev.EvalCfg(num_envs=2), trained)
    assert env.sim.cfg.collide_interval == 1
    kept = ev.make_eval_env("flat", 2, 1.0, 1.0, ev.EvalCfg(num_envs=2, collide_interval=None), trained)
    assert kept.sim.cfg.collide_interval == 2
    # training's random disturbances stay off in eval (the push test is the scheduled one): kicks and force pushes
    r = env.cfg.randomization
    assert r.push_vel_xy == 0.0 and r.push_force == (0.0, 0.0)
    pushed = dataclasses.replace(EnvCfg(), randomization=dataclasses.replace(EnvCfg().randomization,
                                                                             push_force=(50.0, 100.0)))
    assert ev.make_eval_env("flat", 2, 1.0, 1.0, ev.EvalCfg(num_envs=2), pushed).cfg.randomization.push_force == (0, 0)
    kicked = ev.make_eval_env("flat", 2, 1.0, 1.0, ev.EvalCfg(num_envs=2, kicks=True), pushed)
    assert kicked.cfg.randomization.push_force == (50.0, 100.0)


def test_heading_hold_steers_back_and_eval_grid_has_room_to_the_sides():
    cfg = ev.EvalCfg(num_envs=2, randomization=False)
    env = ev.make_eval_env("flat", 2, 20.0, 2.0, cfg)
    grid = env.terrain.grid
    origins = env.terrain._origins
    # 2 m/s x 20 s + 4 m margin ahead and to both sides of the starting tiles
    for axis, lo, hi in ((0, grid.origin[0], grid.origin[0] + grid.heights.shape[0] * grid.horizontal_scale),
                         (1, grid.origin[1], grid.origin[1] + grid.heights.shape[1] * grid.horizontal_scale)):
        ahead = hi - origins[:, axis].max().item()
        assert ahead >= 44.0, f"axis {axis}: {ahead:.1f} m of terrain ahead"
    assert origins[:, 1].min().item() - grid.origin[1] >= 44.0, "no room to the right"
    cmd = ev.block_commands(2, (1.0,), env.device)
    ev.start(env, cmd)
    env.sim.root_pose[0, 3:7] = _yawed_biped_quat(0.3).float()
    env.sim.root_pose[1, 3:7] = _yawed_biped_quat(-2.0).float()
    ev.hold_heading(env, cmd, cfg)
    assert env.commands[0, 2].item() == pytest.approx(-0.15, abs=1e-5)  # 0.5 x -0.3
    assert env.commands[1, 2].item() == pytest.approx(0.5)  # clipped to the training yaw range
    assert env.commands[:, 0].tolist() == [1.0, 1.0]


def test_eval_run_two_cells_table_json_push_plots(tmp_path):
    cfg = ev.EvalCfg(num_envs=3, seconds=0.6, terrains=("uniform",), speeds=(0.5, 1.0),
                     push_terrains=("plane",), push_time=0.2, recover_s=0.3,
                     plot_terrains=("plane", "uniform"), plot_envs=2, plot_seconds=0.4)
    lines = []
    res = report.run(RandomPolicy(), cfg, tmp_path, checkpoint="dummy.pt", log=lines.append)
    md = (tmp_path / "table.md").read_text()
    assert "| Speed | Metric | Uniform |" in md and "(82.76)" in md
    # Acc, Succ and the rear-foot force asymmetry per speed
    assert len([ln for ln in md.splitlines() if ln.startswith("| ") and "m/s" in ln]) == 6
    assert "| 0.5 m/s | F_z RL-RR (%) |" in md
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["checkpoint"] == "dummy.pt" and data["stage"] == "teacher"
    assert data["eval_cfg"]["difficulty"] == 0.5 and data["eval_cfg"]["noise"] is False
    assert data["paper_table_ii"]["stairs"]["2.0"]["acc"] == 53.38
    cells = data["table"]["uniform"]
    assert set(cells) == {"0.5", "1.0"}
    for s, c in cells.items():
        assert c["speed"] == float(s)
        assert c["num_robots"] == 3 and 0 <= c["num_success"] <= 3
        assert c["succ"] == pytest.approx(100.0 * c["num_success"] / 3)
        assert 0.0 <= c["acc"] <= 100.0
        assert c["horizon_s"] == pytest.approx(0.6)
        assert 0.0 <= c["mean_alive_s"] <= 0.6 + 1e-9
        assert c["mean_fz_rl"] >= 0 and c["mean_fz_rr"] >= 0 and math.isfinite(c["asymmetry_pct"])
    p = data["push"]["plane"]
    assert p["num_robots"] == 3 and p["num_pushed"] + p["num_fell_before_push"] == 3
    assert 0 <= p["num_recovered"] <= p["num_pushed"]
    assert p["impulse_ns"] == pytest.approx(10.0)
    for key in ("velocity", "contact"):
        img = mpimg.imread(data["plots"][key])
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
        assert img.std() > 0.01  # not a blank canvas
    for a in data["asymmetry"].values():
        assert math.isfinite(a["asymmetry_pct"])
    assert res["table"]["uniform"]["0.5"]["num_robots"] == 3
    for c in cells.values():  # every contact fall names a body that touched, never a rear foot (they may touch)
        assert sum(c["falls_by_body"].values()) >= c["falls_by"]["contact"]
        assert not {"RR_foot", "RL_foot"} & set(c["falls_by_body"])
        assert sum(c["falls_by_ground"].values()) == 3 - c["num_success"]
    assert any(ln.startswith("[push] plane") for ln in lines)
    assert any(ln.startswith("[eval] uniform: rear-foot F_z asymmetry") for ln in lines)
    # the last line says where everything went, and names only files that are there
    assert lines[-1].startswith(f"[eval] wrote {tmp_path}: ")
    written = lines[-1].split(": ", 1)[1].split(", ")
    assert sorted(written) == sorted(p.name for p in tmp_path.iterdir())


def test_push_applies_documented_impulse():
    """Two identical robots in free fall (lifted 2 m, nothing but gravity and their own PD acting), one pushed:
    the difference of their total linear momentum over the push is the push's impulse, 100 N x 0.1 s."""
    cfg = ev.EvalCfg(randomization=False)
    env = ev.make_eval_env("plane", 2, 1.0, 1.0, cfg)
    ev.start(env, torch.zeros(2, 3))
    sim = env.sim
    pose = sim.root_pose.clone()
    pose[:, 2] = 2.0
    pose[:, :2] = 0.0
    pose[:, 3:] = pose[0, 3:]  # the same orientation; joints and velocities default (the biped pose at rest)
    sim.reset(torch.ones(2, dtype=torch.bool), root_pose=pose)

    def momentum():
        return (sim.body_mass.unsqueeze(-1) * sim.body_qd[..., :3]).sum(1).double()

    p0 = momentum()
    assert torch.allclose(p0, torch.zeros_like(p0), atol=1e-6)
    env.push([0], (100.0, 0.0, 0.0), 0.1)
    for _ in range(int(round(0.1 / env.step_dt))):
        env.step(torch.zeros(2, 12))
    assert not env.terminated_buf.any()
    dp = momentum() - p0
    diff = dp[0] - dp[1]
    assert diff[0].item() == pytest.approx(10.0, rel=0.02)
    assert abs(diff[1].item()) < 0.05 and abs(diff[2].item()) < 0.05
    # the unpushed robot only fell: its momentum change is gravity's, -M g t along z
    m = float(sim.body_mass[1].sum())
    assert dp[1, 2].item() == pytest.approx(-m * 9.81 * 0.1, rel=0.03)
    # the push is over: the next step applies no force
    env.step(torch.zeros(2, 12))
    assert torch.all(sim.ext_wrench == 0)


def test_shipped_policies_load_by_name_and_act():
    """eval/play/export accept `teacher` / `student`: the policies in assets/a1/policies work right after install."""
    from warp_biped.paths import POLICIES_DIR
    from warp_biped.policies import dummy_obs, load_policy, resolve_checkpoint

    for name in ("teacher", "student"):
        path = resolve_checkpoint(name)
        assert path == POLICIES_DIR / f"{name}_policy.pt"
        policy = load_policy(name)
        assert policy.stage == name
        obs = dummy_obs(3)
        obs["policy"] = torch.randn(3, 48)
        actions = policy(obs)
        assert actions.shape == (3, 12) and torch.isfinite(actions).all()
    with pytest.raises(FileNotFoundError, match="no shipped policy of that name.*student"):
        resolve_checkpoint("nosuchpolicy")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_policy("runs/missing/model_1.pt")


def test_push_falls_name_their_cause_and_body():
    """The shipped student walking on the plane, pushed far beyond the protocol (60 N s instead of 10): every fall
    after the push is counted under a cause, its contact falls under the bodies that touched, never a rear foot."""
    from warp_biped.policies import load_policy

    cfg = ev.EvalCfg(num_envs=4, push_terrains=("plane",), push_force=600.0, push_time=1.0, recover_s=1.5)
    lines = []
    policy = load_policy("student")
    p = report.run(policy, cfg, parts=("push",), base=policy.env_cfg, log=lines.append)["push"]["plane"]
    fell = p["num_pushed"] - p["num_recovered"]
    assert p["num_pushed"] == 4 and fell >= 1, p
    assert sum(p["falls_by"].values()) >= fell  # one fall can have several causes; none has no cause
    assert sum(p["falls_by_body"].values()) >= p["falls_by"]["contact"]
    assert not {"RR_foot", "RL_foot"} & set(p["falls_by_body"])
    assert any(ln.startswith("[push] plane: falls after the push by cause") for ln in lines)


class PrivilegedSpy(RandomPolicy):
    """Stands still (zero actions) and keeps the largest external force its privileged observation reported."""

    def __init__(self):
        super().__init__(scale=0.0)
        self.seen = 0.0

    def __call__(self, obs):
        self.seen = max(self.seen, float(obs["privileged"][:, 14:20].abs().max()))
        return super().__call__(obs)


@pytest.mark.parametrize("shown", [True, False])
def test_push_in_privileged_shows_or_hides_the_test_push(shown):
    """The teacher's privileged observation reports the 100 N push (0.01 x 100 = 1.0), or, with
    push_in_privileged False, zeros there as in a training without force pushes."""
    cfg = ev.EvalCfg(num_envs=2, push_terrains=("plane",), push_time=0.1, recover_s=0.1, push_in_privileged=shown)
    spy = PrivilegedSpy()
    report.run(spy, cfg, parts=("push",), log=lambda _: None)
    assert spy.seen == (pytest.approx(1.0, abs=1e-4) if shown else 0.0)


def test_eval_set_changes_the_checkpoint_env_config(monkeypatch, capsys):
    """`eval --set env.FIELD=VALUE` edits the env config the eval starts from (the checkpoint's), leaving the
    policy's own untouched; bad fields and values are errors naming them."""
    got = {}
    monkeypatch.setattr(eval_cli, "run", lambda policy, cfg, out, parts, base, checkpoint: got.update(policy=policy,
                                                                                                base=base))
    from warp_biped.policies import load_policy

    walls = not load_policy("teacher").env_cfg.height_walls  # the other value than the shipped teacher's
    eval_cli.main(["--checkpoint", "teacher", "--device", "cpu", "--set", f"env.height_walls={str(walls).lower()}",
                   "--set", "env.rewards.torques=-0.5"])
    assert got["base"].height_walls is walls and got["base"].rewards.torques == -0.5
    assert got["policy"].env_cfg.height_walls is not walls  # the policy's own config is untouched
    assert got["base"].kp == got["policy"].env_cfg.kp
    for bad, name in (("env.height_walls=maybe", "height_walls"), ("env.nothing=1", "nothing"),
                      ("train.seed=1", "env.<field>=VALUE")):
        with pytest.raises(SystemExit):
            eval_cli.main(["--checkpoint", "teacher", "--device", "cpu", "--set", bad])
        assert name in capsys.readouterr().err


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--num_envs", "0"], "--num_envs must be an integer >= 1"),
        (["--seconds", "nan"], "--seconds must be a finite number > 0, got nan"),
        (["--speeds", "1.0,0"], "--speeds entry must be a finite number > 0, got 0.0"),
        (["--difficulty", "1.5"], r"--difficulty must be a difficulty in \[0, 1\], got 1.5"),
        (["--terrains", "uniform,stair"], r"--terrains: unknown terrain\(s\) \['stair'\]"),
        (["--seed", "-1"], "--seed must be an integer >= 0"),
    ],
)
def test_bad_eval_flags_are_refused_before_the_policy_loads(flags, message, monkeypatch, capsys):
    """A typo costs nothing: the flags are checked before the checkpoint loads or any env builds (a bad terrain
    name used to surface only when its env was built, after the earlier terrains' cells had run)."""
    import re

    monkeypatch.setattr("warp_biped.policies.load_policy", lambda *a, **k: pytest.fail("the policy was loaded"))
    with pytest.raises(SystemExit):
        eval_cli.main(["--checkpoint", "teacher", "--device", "cpu", *flags])
    assert re.search(message, capsys.readouterr().err)
    with pytest.raises(ValueError, match="EvalCfg.push_duration"):  # the API checks too
        report.run(None, ev.EvalCfg(push_duration=0.0))


def test_bad_env_cfg_file_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("kp: [1\n")
    for path, message in ((tmp_path / "none.yaml", "--env_cfg: EnvCfg YAML .*none.yaml' does not exist"),
                          (bad, "--env_cfg: .*bad.yaml: not valid YAML")):
        with pytest.raises(SystemExit):
            eval_cli.main(["--checkpoint", "student", "--device", "cpu", "--env_cfg", str(path)])
        import re

        assert re.search(message, capsys.readouterr().err)


def test_eval_flags_name_bad_values_and_old_spellings(monkeypatch, capsys):
    """A bad entry of --speeds is named as given; the dashed --no-noise still works beside --no_noise; --env_set
    names the one --set spelling; --help shows the device-dependent defaults."""
    monkeypatch.setattr("warp_biped.policies.load_policy", lambda *a, **k: pytest.fail("the policy was loaded"))
    with pytest.raises(SystemExit):
        eval_cli.main(["--checkpoint", "teacher", "--device", "cpu", "--speeds", "0.5,abc"])
    assert "argument --speeds: expected comma-separated numbers (e.g. 0.5,1.0), got 'abc' in '0.5,abc'" in \
        capsys.readouterr().err
    parser = eval_cli._parser()
    for flags, noise in (([], False), (["--noise"], True), (["--no_noise"], False), (["--noise", "--no-noise"], False),
                         (["--no_noise", "--noise"], True)):  # the last one given wins
        assert parser.parse_args(["--checkpoint", "teacher", *flags]).noise is noise, flags
    assert parser.parse_args(["--checkpoint", "t", "--no_push_in_privileged"]).push_in_privileged is False
    with pytest.raises(SystemExit):
        parser.parse_args(["--checkpoint", "teacher", "--env_set", "kp=80"])
    assert "--env_set is now --set env.FIELD=VALUE" in capsys.readouterr().err
    text = parser.format_help()
    assert "--no-" not in text and "default: cuda:0 where torch sees a CUDA device, else cpu" in " ".join(text.split())
    cpu, cuda = ev.EvalCfg(device="cpu").robots_per_cell(), ev.EvalCfg(device="cuda").robots_per_cell()
    assert f"(default: {cuda} on CUDA, {cpu} on the CPU)" in " ".join(text.split())
