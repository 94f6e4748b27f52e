"""warp_biped.kernels"""
