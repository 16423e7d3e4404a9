"""Warp device code for warpdeform: every per-vertex, per-face and per-pixel kernel lives here.

Installed as ``warpdeform.kernels`` (see pyproject.toml). Modules here import only ``warp`` and other
``warpdeform.kernels`` modules by their full name; they never touch USD, files or argparse.
"""
