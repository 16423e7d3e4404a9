"""Warp device code of warpdeform.deform."""
