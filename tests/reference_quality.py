"""Slow NumPy references for the quality stage (warpdeform.quality, kernels/quality): distances to
segments, brute-force triangle-pair intersections and first ray hits."""

from __future__ import annotations

import numpy as np


def segment_distance(points, heads, tails):
    """Distance from each point to the union of segments (loops over segments)."""
    best = np.full(len(points), np.inf)
    for h, t in zip(np.asarray(heads, float), np.asarray(tails, float), strict=True):
        axis = t - h
        lsq = axis @ axis
        s = np.zeros(len(points)) if lsq == 0 else np.clip((points - h) @ axis / lsq, 0, 1)
        best = np.minimum(best, np.linalg.norm(points - (h + s[:, None] * axis), axis=1))
    return best


def _segment_hits(o, e, v0, v1, v2):
    e1, e2 = v1 - v0, v2 - v0
    h = np.cross(e, e2)
    det = e1 @ h
    if abs(det) <= 1e-6 * np.linalg.norm(e) * np.linalg.norm(e1) * np.linalg.norm(e2):
        return False
    s = o - v0
    u = s @ h / det
    q = np.cross(s, e1)
    w = e @ q / det
    t = e2 @ q / det
    return u >= 0 and w >= 0 and u + w <= 1 and 0 <= t <= 1


def intersecting_pairs(points, triangles):
    """Every non-adjacent intersecting triangle pair by brute force (i < j)."""
    p = np.asarray(points, float)
    found = []
    for i in range(len(triangles)):
        for j in range(i + 1, len(triangles)):
            a, b = triangles[i], triangles[j]
            if set(a) & set(b):
                continue
            A, B = p[a], p[b]
            if any(_segment_hits(A[k], A[(k + 1) % 3] - A[k], *B) for k in range(3)) or any(
                    _segment_hits(B[k], B[(k + 1) % 3] - B[k], *A) for k in range(3)):
                found.append((i, j))
    return np.array(found, dtype=np.int64).reshape(-1, 2)


def first_hit(points, triangles, origin, direction):
    """Distance along a ray to the nearest triangle (either side), or -1."""
    p = np.asarray(points, float)
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    best = np.inf
    for tri in triangles:
        v0, v1, v2 = p[tri]
        e1, e2 = v1 - v0, v2 - v0
        h = np.cross(d, e2)
        det = e1 @ h
        if abs(det) < 1e-12:
            continue
        s = origin - v0
        u = s @ h / det
        q = np.cross(s, e1)
        w = d @ q / det
        t = e2 @ q / det
        if u >= 0 and w >= 0 and u + w <= 1 and t > 0:
            best = min(best, t)
    return best if np.isfinite(best) else -1.0

