"""kernels/, terrains/, refgen/ and assets/ are top-level folders of the checkout that become warp_biped.kernels
etc. through pyproject's package-dir mapping alone: a wheel carries them inside warp_biped/, an editable install's
finder maps them to the checkout's folders. A checkout used without an install (or beside another checkout's
editable install) fails at `import warp_biped` with what to do, not deep inside a later import."""

import os
import re
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ("kernels", "terrains", "refgen", "assets")
#: the import every entry point needs, and a package-data file
PROBE = ("import warp_biped, warp_biped.kernels.rewards, warp_biped.terrains.grid, warp_biped.refgen;"
         "from warp_biped.paths import ASSETS_DIR; assert (ASSETS_DIR / 'a1' / 'a1.xml').is_file();"
         "print(warp_biped.__file__); print(warp_biped.kernels.__file__); print(ASSETS_DIR)")


def _python(code: str, cwd: Path, *paths) -> subprocess.CompletedProcess:
    """`python -S -c code`: no site processing, so no installed editable finder; `paths` (and site-packages, for
    warp and numpy) as plain sys.path entries. `site.addsitedir` in `code` processes a folder's .pth files."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([*map(str, paths), *site.getsitepackages()]))
    env.pop("PYTHONSAFEPATH", None)
    return subprocess.run([sys.executable, "-S", "-c", code], cwd=cwd, env=env, capture_output=True, text=True)


@pytest.fixture(scope="module")
def checkout_copy(tmp_path_factory):
    """What a build reads of this checkout (its build writes build/ and *.egg-info into the copy, not here)."""
    dst = tmp_path_factory.mktemp("checkout") / "warp_biped_src"
    dst.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, dst / name)
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "campaign")  # campaign/: no package data
    for name in ("warp_biped", *SUBPACKAGES):
        shutil.copytree(ROOT / name, dst / name, ignore=skip)
    return dst


def _same(a, b) -> bool:
    return Path(a).resolve() == Path(b).resolve()


def _build(src: Path, hook: str, out: Path) -> Path:
    code = f"from setuptools import build_meta; print(build_meta.{hook}({str(out)!r}))"
    r = subprocess.run([sys.executable, "-c", code], cwd=src, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    return out / r.stdout.strip().splitlines()[-1]


def test_the_wheel_carries_the_subpackages_inside_warp_biped(checkout_copy, tmp_path):
    wheel = _build(checkout_copy, "build_wheel", tmp_path / "dist")
    names = zipfile.ZipFile(wheel).namelist()
    for sub in SUBPACKAGES:
        assert f"warp_biped/{sub}/__init__.py" in names, sub
    assert "warp_biped/kernels/rng.py" in names and "warp_biped/assets/a1/a1.xml" in names
    assert any(n.startswith("warp_biped/assets/a1/policies/") for n in names)
    top = {n.split("/", 1)[0] for n in names}
    assert not top & {"kernels", "terrains", "refgen", "assets"}, f"top-level folders in the wheel: {sorted(top)}"
    # installed (unpacked into a site folder), it imports from there, wherever python runs
    site_dir = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site_dir)
    r = _python(PROBE, tmp_path, site_dir)
    assert r.returncode == 0, r.stderr[-3000:]
    pkg, kernels, assets = r.stdout.split()
    assert _same(pkg, site_dir / "warp_biped" / "__init__.py")
    assert _same(kernels, site_dir / "warp_biped" / "kernels" / "__init__.py")
    assert _same(assets, site_dir / "warp_biped" / "assets")


def test_an_editable_install_maps_the_subpackages_to_the_checkout_folders(checkout_copy, tmp_path):
    wheel = _build(checkout_copy, "build_editable", tmp_path / "dist")
    site_dir = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site_dir)
    finder = next(site_dir.glob("__editable__*finder.py")).read_text()
    mapping = eval(re.search(r"MAPPING[^=]*=\s*(\{.*?\})\n", finder).group(1))  # the finder's literal dict
    for sub in SUBPACKAGES:
        assert _same(mapping[f"warp_biped.{sub}"], checkout_copy / sub), mapping
    # through the finder (the .pth processed as site would), from a folder that is not the checkout; site_dir first
    # on the path, so its .pth imports its own finder module (an installed one has the same name)
    r = _python(f"import site; site.addsitedir({str(site_dir)!r}); {PROBE}", tmp_path, site_dir)
    assert r.returncode == 0, r.stderr[-3000:]
    pkg, kernels, assets = r.stdout.split()
    assert _same(pkg, checkout_copy / "warp_biped" / "__init__.py")
    assert _same(kernels, checkout_copy / "kernels" / "__init__.py")
    assert _same(assets, checkout_copy / "assets")
    # and from the checkout's root, where warp_biped/ is found first on sys.path ('' = the working directory)
    code = f"import site, sys; sys.path.insert(0, ''); site.addsitedir({str(site_dir)!r}); {PROBE}"
    r = _python(code, checkout_copy, site_dir)
    assert r.returncode == 0, r.stderr[-3000:]
    assert _same(r.stdout.split()[1], checkout_copy / "kernels" / "__init__.py")

    # another checkout (this one) first on sys.path beside that install: refused, naming both, not mixed
    r = _python(code, ROOT, site_dir)
    assert r.returncode != 0
    assert "ImportError" in r.stderr and str(checkout_copy / "kernels") in r.stderr and str(ROOT) in r.stderr
    assert "pip install --no-deps -e" in r.stderr


def test_a_checkout_without_an_install_says_to_install_it():
    r = _python(f"import sys; sys.path.insert(0, ''); {PROBE}", ROOT)
    assert r.returncode != 0
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError") and f"pip install --no-deps -e {ROOT}" in last, r.stderr[-2000:]
