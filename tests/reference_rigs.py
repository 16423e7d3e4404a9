"""Slow NumPy reference for the generated test rigs (warpdeform.rigs, kernels/rigs): the smooth union
of capsules behind the SDF binding rigs."""

from __future__ import annotations

import numpy as np
from reference_binding import closest_point_on_segment


def capsule_union(points, capsules, blend):
    """Signed distance of capsule 0 smooth-unioned (polynomial smooth min, width ``blend``) with each
    further (head, tail, radius) capsule in order, point by point."""
    out = np.empty(len(points))
    for i, p in enumerate(np.asarray(points, float)):
        value = None
        for head, tail, radius in capsules:
            a, _ = closest_point_on_segment(p, np.asarray(head, float), np.asarray(tail, float))
            d = np.linalg.norm(p - a) - radius
            if value is None:
                value = d
            else:
                h = max(blend - abs(value - d), 0.0) / blend
                value = min(value, d) - h * h * blend * 0.25
        out[i] = value
    return out

