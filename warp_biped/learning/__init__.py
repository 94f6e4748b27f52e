"""Training as a library under the train CLI: its config (`config`), the rsl-rl runner config (`rsl_cfg`), `--set`
overrides and resume checks (`overrides`), the runner subclass and `build` (`runner`); and the training update on the
device: PPO + AMP without host reads inside its loops (`ppo_amp`) and the pieces it is built from (log reads,
in-place normalizers, device-side optimizers, step capture)."""
