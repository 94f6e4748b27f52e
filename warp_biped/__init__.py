"""warp_biped: a Unitree A1 walking on its rear legs, simulated with Warp + Newton (mujoco_warp) and trained
with PPO + AMP (rsl-rl-lib)."""

__version__ = "0.1.0"
