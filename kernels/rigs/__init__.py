"""Warp device code of warpdeform.rigs."""
