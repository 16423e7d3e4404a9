"""Slow NumPy reference of seam relaxation (warpdeform.deform.seams): zone owners by a loop over vertices,
the seam divergence by a loop over edges, and the correction by a dense solve of the zones' normal
equations, all in float64."""

from __future__ import annotations

import numpy as np
from reference_rig import quat_rotate


def zone_owner(vertex_bone, vertex_t, bone_joint, bone_child, bone_length, joint_parent, influence):
    """Per vertex: the articulation joint whose (clamped) zone holds it, the nearer end winning, or -1."""
    owner = np.full(len(vertex_bone), -1)
    for v, (b, t) in enumerate(zip(vertex_bone, vertex_t, strict=True)):
        ends = []
        for joint, distance in ((bone_joint[b], t), (bone_child[b], 1.0 - t)):
            if joint < 0 or joint_parent[joint] < 0:
                continue
            fraction = 0.5 if bone_length[b] <= 0 else min(max(influence[joint] / bone_length[b], 0.05), 0.5)
            if distance < fraction:
                ends.append((distance, joint))
        if ends:
            owner[v] = min(ends, key=lambda item: item[0])[1]  # min keeps the first (proximal) on a tie
    return owner


def edge_weight(edges, rest, min_fraction):
    """w = 1 / max(|d|, min_fraction x the median |d|) per edge: a function (i, k) -> w."""
    lengths = {(int(i), int(k)): float(np.linalg.norm(rest[i] - rest[k])) for i, k in edges}
    floor = min_fraction * float(np.median(list(lengths.values())))
    return lambda i, k: 1.0 / max(lengths[(min(i, k), max(i, k))], floor)


def seam_divergence(edges, vertex_bone, owner, rest, rotation, points, linear, entry_share, weight):
    """div_i = sum over seam edges (i, k) of share_i(i, k) w_ik (L (R_i d + R_k d) / 2 - (p_i - p_k)),
    d = rest_i - rest_k, w = ``weight(i, k)``; ``entry_share(i, k)`` the row's share; row-vector ``linear``."""
    divergence = np.zeros((len(points), 3))
    for i, k in edges:
        if vertex_bone[i] == vertex_bone[k]:
            continue
        for a, b in ((i, k), (k, i)):
            if owner[a] < 0:
                continue
            d = rest[a] - rest[b]
            target = 0.5 * (quat_rotate(rotation[a], d) + quat_rotate(rotation[b], d)) @ linear
            divergence[a] += entry_share(a, b) * weight(a, b) * (target - (points[a] - points[b]))
    return divergence


def relaxed_points(edges, owner, points, divergence, weight):
    """points + c, c solving the dense normal equations of every zone vertex (edges inside one owner's
    zone coupled, every other edge to a held vertex)."""
    members = np.nonzero(owner >= 0)[0]
    row = {v: r for r, v in enumerate(members)}
    matrix = np.zeros((len(members), len(members)))
    for i, k in edges:
        w = weight(i, k)
        for a, b in ((i, k), (k, i)):
            if a in row:
                matrix[row[a], row[a]] += w
                if b in row and owner[a] == owner[b]:
                    matrix[row[a], row[b]] -= w
    out = np.array(points, np.float64)
    if len(members):
        out[members] += np.linalg.solve(matrix, divergence[members])
    return out
