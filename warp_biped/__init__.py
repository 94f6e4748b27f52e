"""warp_biped: a Unitree A1 walking on its rear legs, simulated with Warp + Newton (mujoco_warp) and trained
with PPO + AMP (rsl-rl-lib).

    from warp_biped import BipedEnv, EnvCfg
    env = BipedEnv(EnvCfg(num_envs=64, device="cpu"))
"""

__version__ = "0.1.0"
__all__ = ["BipedEnv", "EnvCfg", "Simulator", "SimCfg"]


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
