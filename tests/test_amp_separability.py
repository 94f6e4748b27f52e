"""tools/amp_separability.py: the rank AUC against the closed form, and a tiny run that names every feature."""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("amp_separability", ROOT / "tools" / "amp_separability.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _phi(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


def _auc_pairs(pos, neg) -> float:
    """O(n m) definition: P(pos > neg) + 0.5 P(pos == neg)."""
    pos, neg = np.asarray(pos)[:, None], np.asarray(neg)[None, :]
    return float((pos > neg).mean() + 0.5 * (pos == neg).mean())


@pytest.mark.parametrize("d", [0.0, 0.5, 1.0, 2.0, 4.0])
def test_auc_two_gaussians(d):
    """Unit-variance Gaussians d apart: AUC = Phi(d / sqrt(2)); the standard error at n = 20,000 is < 0.003."""
    tool = _tool()
    rng = np.random.default_rng(0)
    pos, neg = rng.normal(d, 1.0, 20000), rng.normal(0.0, 1.0, 20000)
    assert tool.auc(pos, neg) == pytest.approx(_phi(d / math.sqrt(2.0)), abs=0.01)
    assert tool.folded_auc(neg, pos) == pytest.approx(max(_phi(d / math.sqrt(2.0)), 1 - _phi(d / math.sqrt(2.0))),
                                                      abs=0.01)


def test_auc_ties_match_the_pairwise_definition():
    tool = _tool()
    rng = np.random.default_rng(1)
    pos, neg = rng.integers(0, 5, 300).astype(float), rng.integers(1, 6, 200).astype(float)
    assert tool.auc(pos, neg) == pytest.approx(_auc_pairs(pos, neg), abs=1e-12)
    assert tool.auc(np.ones(10), np.ones(7)) == pytest.approx(0.5)
    assert tool.auc([3.0, 4.0], [1.0, 2.0]) == 1.0 and tool.auc([1.0], [2.0]) == 0.0


def test_fresh_discriminator_separates_only_what_differs():
    """The lever proxy: sets equal in distribution stay near chance; one shifted feature is found."""
    tool = _tool()
    torch.manual_seed(0)
    n = 2000
    pol = torch.randn(n, 31)
    ref = torch.randn(n, 31)
    same = tool.train_fresh(pol, pol + 0.01 * torch.randn(n, 31), ref, ref + 0.01 * torch.randn(n, 31),
                            steps=60, batch=256, hidden=(32, 32))
    pol[:, 30] += 3.0
    shifted = tool.train_fresh(pol, pol + 0.01 * torch.randn(n, 31), ref, ref + 0.01 * torch.randn(n, 31),
                               steps=60, batch=256, hidden=(32, 32), lr=1e-3)
    acc = lambda r: 0.5 * (r["acc_policy"] + r["acc_reference"])  # noqa: E731
    assert acc(same) < 0.6 and acc(shifted) > 0.8


def test_tiny_run_reports_every_feature(tmp_path):
    tool = _tool()
    out, md = tmp_path / "s.json", tmp_path / "s.md"
    res = tool.main(["--num_envs", "2", "--steps", "6", "--warmup", "2", "--out", str(out), "--md", str(md)])
    saved = json.loads(out.read_text())
    assert saved["meta"]["n_policy"] == 12 and saved["meta"]["n_reference"] == 12
    names = [f["name"] for f in saved["features"]]
    assert names == list(tool.FEATURE_NAMES) and len(names) == 31
    keys = ("mean_policy", "std_policy", "mean_reference", "std_reference", "auc_s", "auc_s_next", "auc_pair_mean",
            "smd_normalizer", "grad_abs_both")
    for f in saved["features"]:
        for k in keys:
            assert f[k] is not None, (f["name"], k)
        assert 0.5 <= f["auc_s"] <= 1.0
    d = saved["discriminator"]
    assert 0.0 <= d["acc_policy"] <= 1.0 and 0.0 <= d["style_reward_policy_mean"] <= 1.0
    text = md.read_text()
    for name in names:
        assert f"| {name} |" in text
    assert res["meta"]["device"] == "CPU"
