"""Warp device code of warpdeform.binding."""
