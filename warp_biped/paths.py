"""Where the shipped assets live, for source checkouts and installed wheels alike."""

from pathlib import Path

ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets"
if not (ASSETS_DIR / "a1" / "a1.xml").exists():  # installed (non-editable): assets are the warp_biped.assets package
    from importlib.resources import files

    ASSETS_DIR = Path(str(files("warp_biped.assets")))

A1_XML = ASSETS_DIR / "a1" / "a1.xml"
A1_SCENE_XML = ASSETS_DIR / "a1" / "scene.xml"
MOTIONS_DIR = ASSETS_DIR / "a1" / "motions"
POLICIES_DIR = ASSETS_DIR / "a1" / "policies"


def default_motion_files() -> list[str]:
    """The shipped gait clips (walk, run, fast_run) for AMP and reference-state initialisation; the stand clip is
    left out (it would teach standing still as a style)."""
    return sorted(str(p) for p in MOTIONS_DIR.glob("*.npz") if not p.name.startswith("stand"))
