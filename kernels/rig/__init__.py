"""Warp device code of warpdeform.rig."""
