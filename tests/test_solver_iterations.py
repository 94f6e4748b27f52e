"""tools/solver_iterations.py: it reads every substep's solver counts (not only the last substep's) and a cap bounds
them; its summary takes the batch's loop count as the slowest world's, as mujoco_warp's solver loop runs."""

import numpy as np
import pytest


def test_summary_against_numpy(load_tool):
    tool = load_tool("solver_iterations")
    counts = np.array([[1, 2, 4], [1, 1, 1], [3, 4, 2]])
    s = tool.summarize(counts, cap=4)
    assert s["substeps"] == 3 and s["worlds"] == 3
    assert s["mean"] == pytest.approx(19 / 9)
    assert s["batch_loop_mean"] == pytest.approx((4 + 1 + 4) / 3) and s["batch_loop_max"] == 4
    assert s["at_cap_share"] == pytest.approx(2 / 9)
    assert s["batch_over_mean"] == pytest.approx(3.0 / (19 / 9))
    assert s["histogram"] == [0, 4, 2, 1, 2]


@pytest.mark.parametrize("cap", [20, 2])
def test_counts_every_substep_and_the_cap_bounds_them(load_tool, cap):
    tool = load_tool("solver_iterations")
    steps, n = 4, 8
    r = tool.main(["--num_envs", str(n), "--steps", str(steps), "--terrains", "plane",
                   "--set", f"solver_iterations={cap}"])["plane"]
    assert r["worlds"] == n and r["substeps"] == steps * 4  # decimation 4: every substep, not one a step
    assert r["cap"] == cap and 1 <= r["mean"] <= cap and r["batch_loop_max"] <= cap
    if cap == 2:  # the biped settling from its start pose needs more than two iterations somewhere
        assert r["at_cap_share"] > 0
    else:
        assert r["at_cap_share"] == 0


def test_bad_flags_are_refused_by_name(load_tool, capsys):
    tool = load_tool("solver_iterations")
    for argv, word in ((["--terrains", "lava"], "lava"), (["--num_envs", "0"], "--num_envs"),
                       (["--set", "solver_iterations"], "FIELD=VALUE")):
        with pytest.raises(SystemExit):
            tool.parse_args(argv)
        assert word in capsys.readouterr().err
    with pytest.raises(SystemExit, match="solver_iterations"):
        tool.main(["--num_envs", "2", "--steps", "1", "--terrains", "plane", "--set", "solver_iterations=0"])
