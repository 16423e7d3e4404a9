"""Slow, obvious NumPy references for every kernel (float64, explicit loops where it reads clearer)."""

from __future__ import annotations

import numpy as np


def closest_projection(points, bone_head, bone_tail, bone_candidate):
    """Per vertex: (bone, t, offset) of the nearest candidate segment; ties -> least overshoot -> lowest index."""
    n = len(points)
    bones = np.full(n, -1, dtype=np.int64)
    ts = np.zeros(n)
    offsets = np.zeros((n, 3))
    for i, v in enumerate(np.asarray(points, dtype=np.float64)):
        best = None
        for b in range(len(bone_head)):
            if not bone_candidate[b]:
                continue
            p, c = np.asarray(bone_head[b], float), np.asarray(bone_tail[b], float)
            axis = c - p
            length_sq = axis @ axis
            t = 0.0 if length_sq == 0 else min(max((v - p) @ axis / length_sq, 0.0), 1.0)
            a = p + t * axis
            distance = np.linalg.norm(v - a)
            if length_sq == 0:
                overshoot = 0.0
            else:
                along = (v - p) @ axis / np.sqrt(length_sq)
                overshoot = max(-along, along - np.sqrt(length_sq), 0.0)
            key = (distance, overshoot)
            if best is None or key < best[0]:
                best = (key, b, t, v - a)
        if best is not None:
            _, bones[i], ts[i], offsets[i] = best
    return bones, ts, offsets


def quat_rotate(q, v):
    """Rotate v by unit quaternion q = (x, y, z, w): v + 2w (r x v) + 2 r x (r x v)."""
    r = np.asarray(q[:3], float)
    w = float(q[3])
    v = np.asarray(v, float)
    return v + 2.0 * w * np.cross(r, v) + 2.0 * np.cross(r, np.cross(r, v))


def transform_point(row_matrix, p):
    return np.asarray(p, float) @ row_matrix[:3, :3] + row_matrix[3, :3]


def attachment_deform(vertex_bone, vertex_t, vertex_offset, head, tail, rotation, output_row_matrix):
    """v' = p' + t (c' - p') + Q_b s, then skeleton -> mesh space."""
    out = np.zeros((len(vertex_bone), 3))
    for i, b in enumerate(vertex_bone):
        a = head[b] + vertex_t[i] * (tail[b] - head[b])
        out[i] = transform_point(output_row_matrix, a + quat_rotate(rotation[b], vertex_offset[i]))
    return out


def linear_blend(rest, joint_indices, joint_weights, skinning_rows, output_row_matrix):
    """Sum_k w_k (rest * M_jk), zero weights skipped, as UsdSkelSkinPointsLBS."""
    out = np.zeros((len(rest), 3))
    for i, p in enumerate(rest):
        acc = np.zeros(3)
        for j, w in zip(joint_indices[i], joint_weights[i], strict=True):
            if w != 0.0:
                acc += w * transform_point(skinning_rows[j], p)
        out[i] = transform_point(output_row_matrix, acc)
    return out


def _qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def dual_quaternion_blend(rest, joint_indices, joint_weights, real, dual, stretch_column, has_stretch, output_row_matrix):
    """UsdSkel's DQS: pivot = largest weight (first wins), sign-aligned blend, stretch blended linearly first."""
    out = np.zeros((len(rest), 3))
    for i, p in enumerate(rest):
        pivot = -1
        best = -1.0
        for j, w in zip(joint_indices[i], joint_weights[i], strict=True):
            if pivot < 0 or best < w:
                best, pivot = w, j
        pivot_q = real[pivot] if pivot >= 0 else np.zeros(4)
        real_sum = np.zeros(4)
        dual_sum = np.zeros(4)
        stretched = np.zeros(3)
        for j, w in zip(joint_indices[i], joint_weights[i], strict=True):
            if w == 0.0:
                continue
            if has_stretch:
                stretched += w * (stretch_column[j] @ p)
            sign = -1.0 if real[j] @ pivot_q < 0 else 1.0
            real_sum += sign * w * real[j]
            dual_sum += sign * w * dual[j]
        if not has_stretch:
            stretched = np.asarray(p, float)
        length = np.linalg.norm(real_sum)
        posed = stretched
        if length >= 1e-10:
            r = real_sum / length
            d = dual_sum / length
            conj = np.array([-r[0], -r[1], -r[2], r[3]])
            translation = 2.0 * _qmul(d, conj)[:3]
            posed = quat_rotate(r, stretched) + translation
        out[i] = transform_point(output_row_matrix, posed)
    return out


def face_normals(points, counts, indices, left_handed=False):
    """Area-weighted polygon normals by Newell's method (|n| = polygon area)."""
    out = []
    start = 0
    for c in counts:
        poly = np.asarray(points, float)[indices[start:start + c]]
        n = np.zeros(3)
        for k in range(c):
            p, q = poly[k], poly[(k + 1) % c]
            n += np.array([(p[1] - q[1]) * (p[2] + q[2]), (p[2] - q[2]) * (p[0] + q[0]), (p[0] - q[0]) * (p[1] + q[1])])
        out.append(0.5 * n * (-1.0 if left_handed else 1.0))
        start += c
    return np.array(out)


def vertex_normals(points, counts, indices, left_handed=False):
    """Normalised sum of the area-weighted normals of the faces around each point."""
    fn = face_normals(points, counts, indices, left_handed)
    acc = np.zeros((len(points), 3))
    start = 0
    for f, c in enumerate(counts):
        for p in indices[start:start + c]:
            acc[p] += fn[f]
        start += c
    return acc / np.linalg.norm(acc, axis=1, keepdims=True)


def corner_normals(points, counts, indices, rest_corner_normals, left_handed=False):
    """Per face corner: normalised sum over the faces whose corner at the same point has the same rest normal."""
    fn = face_normals(points, counts, indices, left_handed)
    face_of_corner = np.repeat(np.arange(len(counts)), counts)
    corners_at_point: dict[int, list[int]] = {}
    for c, p in enumerate(indices):
        corners_at_point.setdefault(int(p), []).append(c)
    out = np.zeros((len(indices), 3))
    for c, p in enumerate(indices):
        acc = np.zeros(3)
        for d in corners_at_point[int(p)]:
            if np.allclose(rest_corner_normals[d], rest_corner_normals[c], atol=1e-4):
                acc += fn[face_of_corner[d]]
        out[c] = acc / np.linalg.norm(acc)
    return out
