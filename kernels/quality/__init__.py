"""Warp device code of warpdeform.quality."""
