"""Model files and generated data shipped with warp_biped."""
