"""The export CLI: by default it writes under logs/exported, a folder git ignores, not an untracked one in cwd."""

import shutil
import subprocess
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]


def test_export_writes_into_an_ignored_folder_by_default(tmp_path, monkeypatch, capsys):
    from warp_biped import export

    monkeypatch.chdir(tmp_path)
    assert export.main(["--checkpoint", "student"]) == 0
    written = Path(export.DEFAULT_OUT) / "student_policy.pt"
    assert (tmp_path / written).is_file() and sorted(p.name for p in tmp_path.iterdir()) == ["logs"]
    assert f"wrote {written}" in capsys.readouterr().out
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: cannot ask git what it ignores")
    r = subprocess.run(["git", "-C", str(ROOT), "check-ignore", "-q", str(written)], capture_output=True)
    assert r.returncode == 0, f"{written} is not ignored by the repository's .gitignore"
