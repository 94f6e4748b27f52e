"""tools/results_tables.py: the committed tables of docs/results.md, docs/performance.md and the README are what the
committed data gives; a table edited by hand, or data changed without regenerating, fails here."""

import json
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def tool(load_tool):
    return load_tool("results_tables")


@pytest.fixture
def copy(tmp_path):
    """The files the generator reads and writes, copied to a scratch root."""
    for rel in ("README.md", "docs/results.md", "docs/performance.md", "docs/results", "docs/data"):
        src, dst = ROOT / rel, tmp_path / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        (shutil.copytree if src.is_dir() else shutil.copy)(src, dst)
    return tmp_path


def test_committed_tables_match_their_data(tool):
    for rel, (old, new) in tool.rendered().items():
        assert old == new, f"{rel} differs from its data: run python tools/results_tables.py"


def test_a_hand_edited_table_is_caught_and_rewritten(tool, copy):
    path = copy / "docs/results.md"
    text = path.read_text()
    row = next(line for line in text.splitlines() if line.startswith("| shipped student |"))
    succ = row.split("|")[2].strip()  # the mean Succ, e.g. "51.5 %"
    path.write_text(text.replace(row, row.replace(succ, "0.1 %", 1)))
    assert tool.main(["--check", "--root", str(copy)]) == 1
    assert tool.main(["--root", str(copy)]) == 0
    assert path.read_text() == text and tool.main(["--check", "--root", str(copy)]) == 0


def test_changed_data_changes_the_tables(tool, copy):
    """A cell below the paper's Succ raised to every robot succeeding: it turns bold and the counts of cells above
    the paper grow by one, in results.md and the README."""
    path = copy / "docs/results/student.json"
    data = json.loads(path.read_text())
    before = tool.table_stats(data)
    terrain, speed = next((t, v) for t, cells in data["table"].items() if t in tool.TERRAINS
                          for v, c in cells.items() if c["succ"] < data["paper_table_ii"][t][v]["succ"])
    cell = data["table"][terrain][speed]
    cell["num_success"], cell["succ"] = cell["num_robots"], 100.0
    path.write_text(json.dumps(data))
    assert tool.main(["--check", "--root", str(copy)]) == 1
    tool.main(["--root", str(copy)])
    results = (copy / "docs/results.md").read_text()
    assert f"**100.00** ({data['paper_table_ii'][terrain][speed]['succ']:.2f})" in results
    counts = f"{before['above_succ'] + 1} / {before['above_acc']} of 24"
    assert counts in results
    assert f"({before['above_succ'] + 1} Succ / {before['above_acc']} Acc above the paper)" in (
        copy / "README.md").read_text()


def test_a_missing_block_is_named(tool, copy):
    path = copy / "docs/performance.md"
    path.write_text(path.read_text().replace("<!-- end generated cpu -->", ""))
    with pytest.raises(ValueError, match="docs/performance.md: no generated block 'cpu'"):
        tool.rendered(copy)


def test_the_eval_outputs_agree_with_their_counts_and_the_paper():
    """Each cell's Succ is its counts' share, and every output carries the paper's Table II as
    warp_biped.evaluation.metrics holds it (the generator takes the paper's numbers from the outputs)."""
    from warp_biped.evaluation.metrics import PAPER_TABLE_II

    paper = {t: {str(v): {"acc": a, "succ": s} for v, (a, s) in row.items()} for t, row in PAPER_TABLE_II.items()}
    sources = json.loads((ROOT / "docs/results/sources.json").read_text())["files"]
    assert sources
    for s in sources:
        r = json.loads((ROOT / "docs/results" / s["file"]).read_text())
        assert r["paper_table_ii"] == paper, s["file"]
        for cells in r.get("table", {}).values():
            for c in cells.values():
                assert c["num_robots"] == r["robots_per_cell"]
                assert c["succ"] == pytest.approx(100.0 * c["num_success"] / c["num_robots"])


def test_the_summary_means_are_the_cells_means(tool):
    r = json.loads((ROOT / "docs/results/student.json").read_text())
    cells = [c for t in tool.TERRAINS for c in r["table"][t].values()]
    assert len(cells) == 24
    st = tool.table_stats({**r, "source": {}})
    assert st["succ"] == pytest.approx(sum(c["succ"] for c in cells) / 24)
    assert st["acc"] == pytest.approx(sum(c["acc"] for c in cells) / 24)


def test_a_difficulty_sweep_is_gathered_and_tabled(tool, copy, load_tool):
    """difficulty_sweep.gather of one eval output per difficulty (here the committed teacher's, with its stairs Succ
    rewritten per difficulty) becomes the sweep block: one row per terrain, a column per difficulty."""
    sweep_tool = load_tool("difficulty_sweep")
    base = json.loads((ROOT / "docs/results/teacher.json").read_text())
    outputs = {}
    for d, succ in ((0.25, 90.0), (1.0, 10.0)):
        r = json.loads(json.dumps(base))
        r["table"]["stairs"]["1.0"]["succ"] = succ
        outputs[d] = r
    sw = sweep_tool.gather(outputs, "teacher", 1.0)
    assert sw["difficulties"] == [0.25, 1.0] and sw["cells"]["stairs"]["1"]["succ"] == 10.0
    assert set(sw["cells"]) == set(base["table"])
    (copy / "docs/results/sweep_teacher.json").write_text(json.dumps(sw))
    tool.main(["--root", str(copy)])
    text = (copy / "docs/results.md").read_text()
    acc = base["table"]["stairs"]["1.0"]["acc"]
    assert "| teacher, 1 m/s | difficulty 0.25 | difficulty 1 |" in text
    assert f"| Stairs | 90.0 ({acc:.1f}) | 10.0 ({acc:.1f}) |" in text


def test_a_sweep_refuses_a_difficulty_outside_0_1(load_tool, capsys):
    sweep_tool = load_tool("difficulty_sweep")
    with pytest.raises(SystemExit):
        sweep_tool.main(["--checkpoint", "teacher", "--out", "x", "--difficulties", "0.5", "1.5"])
    assert "must be in [0, 1], got '1.5'" in capsys.readouterr().err
