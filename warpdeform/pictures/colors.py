"""Colours for pictures: a stable per-bone palette.

The palette is a pure function of the bone count, so the same bone index gets the same colour in every
picture of a rig (stills, animations, comparison sheets, binding pictures).
"""

from __future__ import annotations

import colorsys

import numpy as np

# The golden-ratio conjugate: stepping the hue by it spreads any number of hues around the colour wheel
# with no two neighbours (in index order) close, and adding bones never changes earlier bones' colours.
_GOLDEN_RATIO_CONJUGATE = 0.6180339887498949

# Saturation / value cycle: after every full turn of hues the next turn uses a different saturation and
# value, so bones whose hues land close (index i and i + 13, i + 21, ...) still differ in brightness.
_SATURATION_VALUE_CYCLE = ((0.80, 0.95), (0.55, 0.80), (0.95, 0.65))


def bone_palette(count: int) -> np.ndarray:
    """(count, 3) uint8 sRGB colours, one per bone index; colour i depends only on i, not on ``count``.

    Hues step by the golden-ratio conjugate from an orange start; saturation and value cycle in three
    levels per 8 bones so that close hues still differ in brightness. Every colour is distinct for any
    count up to several thousand (tests check 256).
    """
    count = int(count)
    if count < 0:
        raise ValueError(f"bone_palette: count must be >= 0, got {count}")
    colors = np.empty((count, 3), dtype=np.uint8)
    for index in range(count):
        hue = (0.08 + index * _GOLDEN_RATIO_CONJUGATE) % 1.0
        saturation, value = _SATURATION_VALUE_CYCLE[(index // 8) % len(_SATURATION_VALUE_CYCLE)]
        red, green, blue = colorsys.hsv_to_rgb(hue, saturation, value)
        colors[index] = np.round(np.array([red, green, blue]) * 255.0).astype(np.uint8)
    return colors
