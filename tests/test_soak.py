"""tools/soak.py: the non-finite counter sees what it must, and a short soak reports clean physics."""

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import soak  # noqa: E402


def test_nonfinite_counter_names_field_world_and_step():
    nf = soak.NonFinite(4, "cpu")
    clean = {f: torch.zeros(4, 3) for f in soak.FIELDS}
    nf.update(0, clean)
    dirty = dict(clean, reward=torch.tensor([0.0, float("nan"), 0.0, float("inf")]))
    dirty["history"] = torch.zeros(4, 2, 3)
    dirty["history"][2, 1, 0] = float("nan")
    nf.update(1, dirty)
    nf.update(2, dirty)
    r = nf.report()
    assert r["reward"] == {"rows": 4, "worlds": 2, "first_worlds": [1, 3], "first_step": 1}
    assert r["history"]["first_worlds"] == [2] and r["history"]["rows"] == 2
    assert r["policy"]["rows"] == 0 and r["policy"]["first_step"] == -1


def test_short_soak_on_the_grid_is_clean():
    r = soak.soak("rough", "random", "feet", num_envs=8, steps=40, device="cpu")
    assert r["nonfinite_rows_total"] == 0, r["nonfinite"]
    assert 0 < r["max_constraint_rows"] < r["njmax"]
    assert 0 < r["max_contacts_per_world"] <= r["nconmax"]
    assert not r["newton_contact_overflow"] and not any(r["overflow_worlds"].values())
    assert 0.0 <= r["deepest_penetration_m"] < 0.05
    assert r["resets"] > 0 and sum(r["resets_by_type"].values()) == r["resets"]
