"""Running from a source checkout: the repo root comes first on sys.path (`python -m warp_biped.eval` there), so the
source folder warp_biped/ shadows any installed copy, and kernels/, terrains/, refgen/, assets/ must still import."""

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_subpackages_import_from_a_checkout_without_an_editable_install():
    # -S: no site processing, so no editable-install finder; site-packages only as a plain path (warp, numpy)
    env = dict(os.environ, PYTHONPATH=sysconfig.get_paths()["purelib"])
    code = (
        "import sys; sys.path.insert(0, '');"
        "import warp_biped, warp_biped.kernels.rewards, warp_biped.terrains, warp_biped.refgen;"
        "from warp_biped.paths import ASSETS_DIR; assert (ASSETS_DIR / 'a1' / 'a1.xml').is_file();"
        "print(warp_biped.__file__)"
    )
    r = subprocess.run([sys.executable, "-S", "-c", code], cwd=ROOT, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == str(ROOT / "warp_biped" / "__init__.py")
