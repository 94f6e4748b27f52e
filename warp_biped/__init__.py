"""warp_biped: a Unitree A1 walking on its rear legs, simulated with Warp + Newton (mujoco_warp) and trained
with PPO + AMP (rsl-rl-lib).

    from warp_biped import BipedEnv, EnvCfg
    env = BipedEnv(EnvCfg(num_envs=64, device="cpu"))
"""

import os as _os

__version__ = "0.1.0"

# kernels/, terrains/, refgen/ and assets/ sit beside this folder in a source checkout and are mapped into the package
# only when it is installed. Run from a checkout (cwd first on sys.path, e.g. `python -m warp_biped.eval` in the repo
# root with a non-editable install), this folder shadows the installed package: let it find them next door.
_here = _os.path.dirname(_os.path.abspath(__file__))
_root = _os.path.dirname(_here)
_source_checkout = _os.path.isfile(_os.path.join(_root, "kernels", "__init__.py"))
if not _os.path.isdir(_os.path.join(_here, "kernels")) and _source_checkout:
    __path__.append(_root)
__all__ = ["BipedEnv", "EnvCfg", "Simulator", "SimCfg"]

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
