"""The training update on the device: PPO + AMP without host reads inside its loops (`ppo_amp`), and the pieces it
is built from (log reads, in-place normalizers, device-side optimizers, step capture)."""
