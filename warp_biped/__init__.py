"""warp_biped: a Unitree A1 walking on its rear legs, simulated with Warp + Newton (mujoco_warp) and trained
with PPO + AMP (rsl-rl-lib).

    from warp_biped import BipedEnv, EnvCfg
    env = BipedEnv(EnvCfg(num_envs=64, device="cpu"))
"""

import os as _os

__version__ = "0.1.0"
__all__ = ["BipedEnv", "EnvCfg", "Simulator", "SimCfg"]

#: top-level folders of a source checkout that pyproject's package-dir maps to warp_biped.<name>
_MAPPED = ("kernels", "terrains", "refgen", "assets")


def _check_checkout_mapping() -> None:
    """In a source checkout the mapped folders sit beside warp_biped/ and are its subpackages only when the checkout
    is installed (`pip install -e .` maps them; a wheel carries them inside). Imported from a checkout that is not
    installed, or beside another checkout's editable install, fail here with what to do, rather than later on a
    missing module or, worse, on the other checkout's kernels."""
    here = _os.path.dirname(_os.path.abspath(__file__))
    root = _os.path.dirname(here)
    if _os.path.isdir(_os.path.join(here, "kernels")) or not _os.path.isfile(_os.path.join(root, "pyproject.toml")):
        return  # installed from a wheel, or not a checkout
    import importlib.util

    fix = f"install this checkout: pip install --no-deps -e {root}"
    for name in _MAPPED:
        want = _os.path.join(root, name)
        spec = importlib.util.find_spec(f"{__name__}.{name}")
        got = list(spec.submodule_search_locations or []) if spec is not None else []
        if not got:
            raise ImportError(f"warp_biped.{name} is not mapped: {root} is a source checkout, whose {name}/ becomes "
                              f"warp_biped.{name} only when installed; {fix} (or, with a non-editable install, run "
                              f"`python -P`, so the checkout in the working directory does not shadow it)")
        if _os.path.realpath(got[0]) != _os.path.realpath(want):
            raise ImportError(f"warp_biped is imported from {here} but warp_biped.{name} maps to {got[0]} (another "
                              f"checkout's editable install); {fix} (in a virtual environment of its own if several "
                              f"checkouts share one), or work in {_os.path.dirname(got[0])}")


_check_checkout_mapping()

if _os.environ.get("MUJOCO_GL", "").strip():
    # `import mujoco` (Newton's solver does it) dies on a MUJOCO_GL it cannot set up (egl without libEGL raises
    # AttributeError): import it with GL off first; warp_biped.evaluation.render sets up the context, with a fallback
    from warp_biped.evaluation.render import _import_mujoco_gl_off

    _import_mujoco_gl_off()


def __getattr__(name):
    # lazy: importing warp_biped must not initialise Warp or build anything
    if name in ("BipedEnv",):
        from warp_biped.env import BipedEnv

        return BipedEnv
    if name == "EnvCfg":
        from warp_biped.config import EnvCfg

        return EnvCfg
    if name in ("Simulator", "SimCfg"):
        from warp_biped import sim

        return getattr(sim, name)
    raise AttributeError(f"module 'warp_biped' has no attribute {name!r}")
