"""tools/campaign_log.py: the training log parser, the eval summary and the generated docs/training.md."""

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import campaign_log as cl  # noqa: E402

LOG = """\x1b[1m                          Learning iteration 120/1000000                          \x1b[0m
                       Steps per second: 400000
                        Collection time: 0.400s
                          Learning time: 0.300s
             Mean episode terrain_level: 2.5000
\x1b[1m                          Learning iteration 121/1000000                          \x1b[0m
                       Steps per second: 500000
                        Collection time: 0.300s
                          Learning time: 0.200s
             Mean episode terrain_level: 2.7500
\x1b[1m                          Learning iteration 122/1000000                          \x1b[0m
                       Steps per second: 450000
                        Collection time: 0.350s
                          Learning time: 0.250s
             Mean episode terrain_level: 3.0000
"""


def test_parse_train_log():
    p = cl.parse_train_log(LOG)
    assert (p["first_iteration"], p["last_iteration"], p["iterations"]) == (120, 122, 3)
    assert p["env_steps_per_s_median"] == 450000
    assert p["train_minutes"] == pytest.approx((1.05 + 0.75) / 60, abs=0.005)
    assert p["learning_s_median"] == 0.25 and p["terrain_level_last"] == 3.0
    with pytest.raises(ValueError, match="Learning iteration"):
        cl.parse_train_log("Steps per second: 5\n")


def test_eval_summary_counts_cells_against_the_paper():
    res = {"paper_table_ii": {"stairs": {"1.0": {"succ": 80.0, "acc": 70.0}, "2.0": {"succ": 60.0, "acc": 50.0}}},
           "table": {"stairs": {"1.0": {"succ": 90.0, "acc": 60.0}, "2.0": {"succ": 50.0, "acc": 40.0}}},
           "robots_per_cell": 256, "push": {"plane": {"recovery_rate": 95.0}}}
    s = cl.eval_summary(res)
    assert s["succ_cells_at_or_above_paper"] == 1 and s["cells"] == 2
    assert s["mean_succ"] == 70.0 and s["mean_acc"] == 50.0 and s["push_plane"] == 95.0


def test_committed_training_page_is_what_the_json_renders():
    entries = cl.load()
    page = cl.render(entries)
    assert (ROOT / "docs" / "training.md").read_text() == page
    for e in entries:  # every row names where and when it ran
        assert e["device"] and e["date"] and e["commit"]


def test_add_appends_and_renders(tmp_path, monkeypatch):
    monkeypatch.setattr(cl, "DATA", tmp_path / "campaign.json")
    monkeypatch.setattr(cl, "PAGE", tmp_path / "training.md")
    log = tmp_path / "t.log"
    log.write_text(LOG)
    ev = tmp_path / "e.json"
    ev.write_text(json.dumps({"table": {"uniform": {"1.0": {"succ": 100.0, "acc": 80.0}}}, "push": {}}))
    assert cl.main(["add", "--stage", "teacher", "--device", "NVIDIA H100", "--train_log", str(log),
                    "--eval_json", str(ev), "--commit", "abc1234", "--date", "2026-01-01"]) == 0
    rows = [r for r in (tmp_path / "training.md").read_text().splitlines() if r.startswith("| teacher")]
    assert rows == ["| teacher | 120-122 | NVIDIA H100 | 2026-01-01 | abc1234 | - | 0.0 | 450,000 | "
                    "100.0 / 80.0 %, 0 of 1 |  |"]
    assert cl.main(["check"]) == 0
    (tmp_path / "training.md").write_text("edited")
    assert cl.main(["check"]) == 1
    with pytest.raises(SystemExit):
        cl.main(["add", "--stage", "teacher", "--device", "x", "--train_log", str(tmp_path / "missing.log")])
