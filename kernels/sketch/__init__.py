"""Warp device code of warpdeform.sketch: the G-buffer ray cast and its queries (SKETCH.md section 5)."""
