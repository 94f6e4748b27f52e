"""warp_biped.refgen"""
