"""warp_biped.terrains"""
