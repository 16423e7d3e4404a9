"""Warp device code of warpdeform.pictures: per-vertex metrics for heat maps."""
