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
