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


# -- attachment deformation with smoothing, twist split, length adjustment, crease, controls --------


def qmul(a, b):
    return _qmul(a, b)


def qconj(q):
    return np.array([-q[0], -q[1], -q[2], q[3]])


def qpow(q, exponent):
    """Same axis, ``exponent`` times the angle, the angle read from q's own hemisphere."""
    v = np.asarray(q[:3], float)
    n = np.linalg.norm(v)
    if n < 1e-9:
        return np.array([0.0, 0.0, 0.0, 1.0])
    half = np.arctan2(n, q[3]) * exponent
    return np.concatenate([np.sin(half) * v / n, [np.cos(half)]])


def rotation_quat(row_matrix3):
    """Quaternion of the orthogonal polar factor of a row-vector 3x3 matrix (via SVD)."""
    w, _, vt = np.linalg.svd(row_matrix3)
    r = w @ vt
    if np.linalg.det(r) < 0:
        r = -r
    c = r.T  # column-vector form
    tr = np.trace(c)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = np.array([(c[2, 1] - c[1, 2]) / s, (c[0, 2] - c[2, 0]) / s, (c[1, 0] - c[0, 1]) / s, 0.25 * s])
    else:
        k = int(np.argmax(np.diag(c)))
        i, j, m = k, (k + 1) % 3, (k + 2) % 3
        s = np.sqrt(1.0 + c[i, i] - c[j, j] - c[m, m]) * 2
        q = np.zeros(4)
        q[i] = 0.25 * s
        q[j] = (c[j, i] + c[i, j]) / s
        q[m] = (c[m, i] + c[i, m]) / s
        q[3] = (c[m, j] - c[j, m]) / s
    return q / np.linalg.norm(q)


def axis_angle_quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([np.sin(angle / 2) * axis, [np.cos(angle / 2)]])


def twist_split_joints(bones, skeleton, max_angle_degrees=45.0):
    """Joints whose twist is spread along their parent bone: they have a parent bone (a candidate pair
    bone ending at them), and either no candidate bone of their own of positive length or one within
    ``max_angle_degrees`` of the parent bone at rest."""
    splits = np.zeros(skeleton.joint_count, bool)
    for j in range(skeleton.joint_count):
        parents = [b for b in range(bones.bone_count) if bones.bone_child[b] == j and bones.bone_candidate[b]]
        if not parents:
            continue
        p = parents[-1]
        parent_axis = bones.bone_tail[p] - bones.bone_head[p]
        own = 0
        for b in range(bones.bone_count):
            axis = bones.bone_tail[b] - bones.bone_head[b]
            if bones.bone_joint[b] == j and bones.bone_candidate[b] and np.linalg.norm(axis) > 0:
                own += 1
                cos = axis @ parent_axis / (np.linalg.norm(axis) * np.linalg.norm(parent_axis))
                if cos >= np.cos(np.radians(max_angle_degrees)):
                    splits[j] = True
        if own == 0:
            splits[j] = True
    return splits


def joint_frames(skeleton, joint_skel, splits, split_twist, previous=None):
    """Per joint: Q_j, D_j = Q_j Q_parent^-1, and D_j = Sw_j Tw_j, the twist a signed angle about the
    posed parent bone axis (for the joints where ``splits``, see :func:`twist_split_joints`).

    Signs of D and Sw follow ``previous`` (a dict from the last frame) when given, else w >= 0; the twist
    angle is unwrapped (period 4 pi) towards the previous one.
    """
    count = skeleton.joint_count
    skinning = np.linalg.inv(skeleton.joint_bind) @ joint_skel
    rotation = np.array([rotation_quat(m[:3, :3]) for m in skinning])
    relative = np.tile([0.0, 0.0, 0.0, 1.0], (count, 1))
    swing = relative.copy()
    twist_angle = np.zeros(count)
    for j in range(count):
        p = skeleton.joint_parent[j]
        d = qmul(rotation[j], qconj(rotation[p])) if p >= 0 else np.array([0.0, 0.0, 0.0, 1.0])
        if previous is not None:
            d = d if d @ previous["relative"][j] >= 0 else -d
        elif d[3] < 0:
            d = -d
        sw = d
        angle = 0.0
        if split_twist and splits[j]:
            axis = joint_skel[j, 3, :3] - joint_skel[p, 3, :3]
            axis = axis / np.linalg.norm(axis)
            angle = 2 * np.arctan2(d[:3] @ axis, d[3])
            if previous is not None:
                angle += 4 * np.pi * np.round((previous["twist_angle"][j] - angle) / (4 * np.pi))
            sw = qmul(d, qconj(axis_angle_quat(axis, angle)))
        if previous is not None:
            sw = sw if sw @ previous["swing"][j] >= 0 else -sw
        elif sw[3] < 0:
            sw = -sw
        relative[j], swing[j], twist_angle[j] = d, sw, angle
    return {"rotation": rotation, "relative": relative, "swing": swing, "twist_angle": twist_angle,
            "skinning": skinning}


def _profile(x, smooth):
    x = min(max(x, 0.0), 1.0)
    return x * x * (3 - 2 * x) if smooth else x


def _smoothstep(x):
    return _profile(x, True)


def attachment_full(skeleton, binding, joint_skel, settings, influence, partner, parent_bone, controls=None,
                    output=None, previous=None):
    """Slow per-vertex NumPy version of the attachment model of kernels/skinning.py (float64).

    Returns (points in mesh space, joint frames for the next call's ``previous``).
    """
    bones = binding.bones
    output = np.eye(4) if output is None else output
    frames = joint_frames(skeleton, joint_skel, twist_split_joints(binding.bones, skeleton), settings.split_twist,
                          previous)
    head = joint_skel[bones.bone_joint, 3, :3].copy()
    tail = np.empty_like(head)
    for b in range(bones.bone_count):
        if bones.bone_child[b] >= 0:
            tail[b] = joint_skel[bones.bone_child[b], 3, :3]
        else:
            m = frames["skinning"][bones.bone_joint[b]]
            tail[b] = bones.bone_tail[b] @ m[:3, :3] + m[3, :3]
    length = bones.bone_length
    rho_plus = np.clip(np.where(length > 0, influence[bones.bone_joint] / np.where(length > 0, length, 1), 0.5), 0.05, 0.5)
    rho_minus = np.clip(np.where(length > 0, influence[np.maximum(bones.bone_child, 0)] / np.where(length > 0, length, 1), 0.5),
                        0.05, 0.5)
    count = skeleton.joint_count
    if controls is None:
        controls = {"thickness": np.ones(count), "bulge": np.zeros(count), "bulge_center": np.full(count, 0.5),
                    "bulge_width": np.zeros(count)}
    else:
        controls = {k: np.asarray(getattr(controls, k), float) for k in ("thickness", "bulge", "bulge_center", "bulge_width")}
    smoothing = {"none": 0, "s1": 1, "s2": 2}[settings.smoothing]
    smooth = settings.profile == "smoothstep"

    def axis_of(b, fallback):
        a = tail[b] - head[b]
        n = np.linalg.norm(a)
        return a / n if n > 0 else quat_rotate(frames["relative"][bones.bone_joint[b]], fallback)

    def scale_of(b):
        s = max(controls["thickness"][bones.bone_joint[b]], 1e-3)
        if settings.squash and length[b] > 0:
            s /= np.sqrt(max(np.linalg.norm(tail[b] - head[b]) / length[b], 1e-3))
        return s

    out = np.zeros((binding.vertex_count, 3))
    for i in range(binding.vertex_count):
        b = binding.vertex_bone[i]
        t = float(binding.vertex_t[i])
        p, c = bones.bone_joint[b], bones.bone_child[b]
        attach = head[b] + t * (tail[b] - head[b])
        pb, other_child = parent_bone[p], partner[i]
        near_p = near_c = 0.0
        if smoothing:
            if pb >= 0:
                near_p = 1 - _profile(t / rho_plus[b], smooth)
            if c >= 0:
                near_c = 1 - _profile((1 - t) / rho_minus[b], smooth)
        log_s = np.log(scale_of(b))
        if near_p > 0:
            log_s += 0.5 * near_p * (np.log(scale_of(pb)) - log_s)
        if near_c > 0 and other_child >= 0:
            log_s += 0.5 * near_c * (np.log(scale_of(other_child)) - log_s)
        scale = np.exp(log_s)
        centre = controls["bulge_center"][p]
        width = min(controls["bulge_width"][p], centre, 1 - centre)
        if width > 0:
            scale *= 1 + controls["bulge"][p] * _smoothstep(1 - abs(t - centre) / width)
        offset = binding.vertex_offset[i].astype(float) * scale
        base = frames["rotation"][p]
        if settings.split_twist and c >= 0:
            base = qmul(axis_angle_quat(axis_of(b, np.array([1.0, 0, 0])), t * frames["twist_angle"][c]), base)
        q = base
        if smoothing == 2:
            key = "swing" if settings.split_twist else "relative"
            if near_p > 0:
                q = qmul(qpow(frames[key][p], -0.5 * near_p), q)
            if near_c > 0:
                q = qmul(qpow(frames[key][c], 0.5 * near_c), q)
        elif smoothing == 1 and near_p > 0:
            q = qmul(qpow(frames["relative"][p], -near_p), q)
        turned = quat_rotate(q, offset)
        posed = attach + turned
        weight = max(near_p, near_c)
        if weight > 0:
            child_side = near_p >= near_c
            joint = head[b] if child_side else tail[b]
            other = pb if child_side else other_child
            if other >= 0:
                rest_len = np.linalg.norm(offset)
                fallback = axis_of(other, np.array([1.0, 0, 0])) if child_side else np.array([1.0, 0, 0])
                own = axis_of(b, fallback)
                oth = axis_of(other, own)
                u_parent, u_child = (oth, own) if child_side else (own, oth)
                diff = u_parent - u_child
                if np.linalg.norm(diff) > 1e-6 and np.linalg.norm(turned) > 0:
                    outward = diff / np.linalg.norm(diff)
                    direction = turned / np.linalg.norm(turned)
                    side = direction @ outward
                    if settings.length_adjust and side > 0:
                        # Rest distances of the vertex itself: across its bone's rest axis, and from the joint.
                        rest_axis = (bones.bone_tail[b] - bones.bone_head[b]) / max(bones.bone_length[b], 1e-300)
                        rest_across = np.linalg.norm(offset - (offset @ rest_axis) * rest_axis)
                        across = direction - (direction @ own) * own
                        reach = np.linalg.norm(turned)
                        if np.linalg.norm(across) > 1e-3:
                            reach = rest_across / np.linalg.norm(across)
                        probe = attach + reach * direction
                        along = (probe - head[b]) @ (tail[b] - head[b])
                        lsq = (tail[b] - head[b]) @ (tail[b] - head[b])
                        past = along < 0 if child_side else (lsq > 0 and along > lsq)
                        if past:
                            to_joint = (t if child_side else t - 1.0) * bones.bone_length[b]
                            axial = offset @ rest_axis
                            past_at_rest = to_joint + axial < 0 if child_side else to_joint + axial > 0
                            rest_len = np.linalg.norm(offset + to_joint * rest_axis) if past_at_rest else rest_across
                            w = attach - joint
                            sw = direction @ w
                            reach = -sw + np.sqrt(max(sw * sw - w @ w + rest_len ** 2, 0.0))
                        posed = attach + reach * direction
                    if settings.crease_width > 0 and side < 0:
                        band = settings.crease_width
                        rigid = (1 - _smoothstep((weight - (1 - band)) / band)) * _smoothstep(-2 * side)
                        posed = posed + rigid * (quat_rotate(base, offset) - turned)
                    if settings.concave_clamp:
                        normal = (u_parent + u_child) / np.linalg.norm(u_parent + u_child)
                        reach_out = posed - attach
                        crossing = normal @ (posed - joint)
                        crosses = crossing < 0 if child_side else crossing > 0
                        den = normal @ reach_out
                        if crosses and abs(den) > 1e-9:
                            keep = min(max(-(normal @ (attach - joint)) / den, 0.0), 1.0)
                            posed = attach + keep * reach_out
        out[i] = transform_point(output, posed)
    return out, frames


# -- metrics -------------------------------------------------------------------------------------------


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


# -- binding refinement (kernels/binding.py, METHOD.md 5.2-5.5) ----------------------------------------


def ray_hits(points, triangles, origin, direction):
    """(distance, face, edge margin) of every triangle (either side) a ray crosses at distance >= 0,
    vectorised Moller-Trumbore; the margin is the smallest barycentric coordinate (near 0: the ray grazes
    an edge, where float32 and float64 may disagree)."""
    p = np.asarray(points, float)
    tri = np.asarray(triangles, np.int64).reshape(-1, 3)
    v0, v1, v2 = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    e1, e2 = v1 - v0, v2 - v0
    h = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > 1e-12
    det = np.where(ok, det, 1.0)
    s = origin - v0
    u = np.einsum("ij,ij->i", s, h) / det
    q = np.cross(s, e1)
    w = q @ direction / det
    t = np.einsum("ij,ij->i", e2, q) / det
    margin = np.minimum(np.minimum(u, w), 1 - u - w)
    hit = ok & (margin >= -1e-4) & (t >= 0)
    return t[hit], np.nonzero(hit)[0], margin[hit]


def components(vertex_count, triangles):
    """(face component, vertex component) by union-find over face corners; -1 for vertices on no face."""
    parent = list(range(vertex_count))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b, c in triangles:
        for x, y in ((a, b), (b, c)):
            rx, ry = find(int(x)), find(int(y))
            if rx != ry:
                parent[max(rx, ry)] = min(rx, ry)
    roots = {}
    face = np.array([roots.setdefault(find(int(t[0])), len(roots)) for t in triangles], np.int64)
    used = np.zeros(vertex_count, bool)
    used[np.asarray(triangles).ravel()] = True
    vertex = np.array([roots[find(i)] if used[i] else -1 for i in range(vertex_count)], np.int64)
    return face, vertex


def sees_vertex(points, triangles, face_component, vertex_component, origin, vertex, epsilon):
    """METHOD.md 5.2 with per-component occlusion: (visible, ambiguous). Visible when the first face of
    the vertex's own component that the segment origin -> vertex crosses before (1 - epsilon) of its
    length is incident to it, or there is none. Ambiguous when a crossing grazes an edge or the cut-off,
    where float32 may decide either way."""
    target = np.asarray(points[vertex], float)
    offset = target - np.asarray(origin, float)
    distance = np.linalg.norm(offset)
    component = vertex_component[vertex]
    if distance <= 0 or component < 0:
        return 1, False
    mine = np.nonzero(face_component == component)[0]
    t, face, margin = ray_hits(points, np.asarray(triangles)[mine], np.asarray(origin, float), offset / distance)
    cut = distance * (1 - epsilon)
    faces = mine[face]
    incident = np.array([vertex in triangles[f] for f in faces], bool)
    band = 1e-5 * distance
    grazing = np.abs(margin) < 1e-5
    clear = ~grazing & (t <= cut - band)
    first_clear = t[clear].min() if clear.any() else cut
    # Only a doubtful crossing before the first certain one can change the answer.
    ambiguous = bool(np.any(~incident & (t <= first_clear + band) & (grazing | (np.abs(t - cut) < band))))
    keep = (t <= cut) & (margin >= 0)
    if not keep.any():
        return 1, ambiguous
    first = mine[face[keep][np.argmin(t[keep])]]
    return int(vertex in triangles[first]), ambiguous


def _on_segment(v, head, tail):
    axis = tail - head
    lsq = axis @ axis
    t = 0.0 if lsq == 0 else min(max((v - head) @ axis / lsq, 0.0), 1.0)
    return head + t * axis, t


def _overshoot(v, head, tail):
    axis = tail - head
    length = np.sqrt(axis @ axis)
    if length == 0:
        return 0.0
    along = (v - head) @ axis / length
    return max(-along, along - length, 0.0)


def envelope_radius(radius, open_end, b, t):
    """Linear between bin centres; 0 past an end that another bone continues."""
    if t <= 0 and not open_end[b] & 1:
        return 0.0
    if t >= 1 and not open_end[b] & 2:
        return 0.0
    bins = radius.shape[1]
    return float(np.interp(t, (np.arange(bins) + 0.5) / bins, radius[b]))


def project_visible(points, head, tail, radius, open_end, candidate, candidate_count, tie_tolerance, sees,
                    adjacent=None):
    """Per vertex (bone, t, attachment, visible, margin, ambiguous): the best-scoring visible bone among the
    ``candidate_count`` best by envelope score (ties: within the tolerance, least overshoot); none
    visible: the best-scoring one, flagged. ``sees(attachment, k)`` -> (visible, ambiguous) for vertex k.
    With ``adjacent`` (bone adjacency), a chosen bone that shares a joint with a hidden nearest bone (plain
    distance, lowest index on ties) gives way to it, flagged."""
    n = len(points)
    out_bone = np.zeros(n, np.int64)
    out_t, out_margin = np.zeros(n), np.zeros(n)
    out_attach = np.zeros((n, 3))
    out_visible = np.zeros(n, np.int64)
    out_ambiguous = np.zeros(n, bool)
    for i in range(n):
        v = np.asarray(points[i], float)
        ranked = []
        for b in range(len(head)):
            if candidate[b]:
                a, t = _on_segment(v, head[b], tail[b])
                ranked.append((np.linalg.norm(v - a) - envelope_radius(radius, open_end, b, t), b, a, t))
        ranked.sort(key=lambda item: (item[0], item[1]))
        # Scores this close at the edge of the candidate set may fall either side of it in float32.
        if len(ranked) > candidate_count:
            out_ambiguous[i] |= abs(ranked[candidate_count][0] - ranked[candidate_count - 1][0]) < 1e-5
        best, second = None, np.inf
        seen_keys = []
        for score, b, a, t in ranked[:candidate_count]:
            seen, unsure = sees(a, i)
            out_ambiguous[i] |= unsure
            if not seen:
                continue
            overshoot = _overshoot(v, head[b], tail[b])
            seen_keys.append((score, overshoot, b))
            better = best is None or score < best[0] - tie_tolerance or (
                score <= best[0] + tie_tolerance and overshoot < best[1] - tie_tolerance)
            if better:
                if best is not None:
                    second = min(second, best[0])
                best = (score, overshoot, b, a, t)
            else:
                second = min(second, score)
        if best is not None and adjacent is not None:
            # The nearest bone as closest projection picks it: ties within the tolerance by overshoot.
            plain, plain_key = None, None
            for b in range(len(head)):
                if not candidate[b]:
                    continue
                d, o = np.linalg.norm(v - _on_segment(v, head[b], tail[b])[0]), _overshoot(v, head[b], tail[b])
                if plain is None or d < plain_key[0] - tie_tolerance or (
                        d <= plain_key[0] + tie_tolerance and o < plain_key[1] - tie_tolerance):
                    if plain is not None:
                        # Decisions this close to the tolerance can go either way in float32.
                        out_ambiguous[i] |= abs(abs(d - plain_key[0]) - tie_tolerance) < 1e-6
                    plain, plain_key = b, (d, o)
            if plain != best[2] and adjacent[best[2], plain]:
                a, t = _on_segment(v, head[plain], tail[plain])
                seen, unsure = sees(a, i)
                out_ambiguous[i] |= unsure
                if not seen:
                    best = None
                    ranked = [(0.0, plain, a, t)]
        if best is not None:
            # Two visible bones equal in score and overshoot within the tolerance: rank order decides.
            out_ambiguous[i] |= any(other != best[2] and abs(sc - best[0]) < tie_tolerance + 1e-5
                                    and abs(ov - best[1]) < tie_tolerance + 1e-5 for sc, ov, other in seen_keys)
        if best is None:
            # Nothing visible: the best-ranked bone, which a float32 near-tie may swap.
            out_ambiguous[i] |= len(ranked) > 1 and abs(ranked[1][0] - ranked[0][0]) < 1e-5
            _, b, a, t = ranked[0]
            out_bone[i], out_t[i], out_attach[i], out_visible[i], out_margin[i] = b, t, a, 0, 0.0
        else:
            score, _, b, a, t = best
            out_bone[i], out_t[i], out_attach[i], out_visible[i] = b, t, a, 1
            out_margin[i] = (second - score) / max(np.linalg.norm(v - a), 1e-20)
    return out_bone, out_t, out_attach, out_visible, out_margin, out_ambiguous


def bone_adjacency(bone_joint, bone_child):
    """Bones sharing a joint (a bone is adjacent to itself)."""
    ends = [{bone_joint[b]} | ({bone_child[b]} if bone_child[b] >= 0 else set()) for b in range(len(bone_joint))]
    return np.array([[bool(ea & eb) for eb in ends] for ea in ends])


def _candidates(i, bone, vertex_bone, neighbours, adjacent):
    skeleton = [c for c in range(len(adjacent)) if adjacent[bone, c] and c != bone]
    return [bone] + skeleton + [vertex_bone[j] for j in neighbours[i]]


def _violations(bone, i, vertex_bone, neighbours, adjacent):
    return sum(1 for j in neighbours[i] if not adjacent[bone, vertex_bone[j]])


def smooth_attachments(attach, pinned, neighbours, step):
    """One uniform Laplacian step; pinned vertices and isolated ones keep theirs."""
    out = np.array(attach, float)
    for i, ring in enumerate(neighbours):
        if not pinned[i] and ring:
            out[i] = attach[i] + step * (np.mean([attach[j] for j in ring], axis=0) - attach[i])
    return out


def reproject_attachments(points, triangles, face_component, vertex_component, smoothed, pinned, neighbours, adjacent,
                          head, tail, candidate, switch_bones, epsilon, vertex_bone, vertex_t, attach):
    """B1's reprojection: the nearest bone of C (only the own bone unless ``switch_bones``) to the smoothed
    point that adds no adjacency violation, taken when it sees the vertex."""
    n = len(points)
    bone_out, t_out, attach_out = np.array(vertex_bone), np.array(vertex_t, float), np.array(attach, float)
    for i in range(n):
        if pinned[i]:
            continue
        bone = vertex_bone[i]
        allowed = _violations(bone, i, vertex_bone, neighbours, adjacent)
        options = _candidates(i, bone, vertex_bone, neighbours, adjacent) if switch_bones else [bone]
        pick = None
        for c in options:
            if candidate[c] and _violations(c, i, vertex_bone, neighbours, adjacent) <= allowed:
                a, t = _on_segment(np.asarray(smoothed[i], float), head[c], tail[c])
                key = (np.linalg.norm(smoothed[i] - a), c)
                if pick is None or key < pick[0]:
                    pick = (key, c, a, t)
        if pick is not None and sees_vertex(points, triangles, face_component, vertex_component, pick[2], i, epsilon)[0]:
            bone_out[i], attach_out[i], t_out[i] = pick[1], pick[2], pick[3]
    return bone_out, t_out, attach_out


def bone_hops(adjacent):
    """Fewest steps between bones through shared joints (Floyd-Warshall); len(adjacent) if unreachable."""
    count = len(adjacent)
    hops = np.where(adjacent, 1, count).astype(np.int64)
    np.fill_diagonal(hops, 0)
    for k in range(count):
        hops = np.minimum(hops, hops[:, k:k + 1] + hops[k:k + 1, :])
    return np.minimum(hops, count)


def _excess_hops(bone, i, vertex_bone, neighbours, hops):
    return sum(max(int(hops[bone, vertex_bone[j]]) - 1, 0) for j in neighbours[i])


def repair_adjacency(points, triangles, face_component, vertex_component, neighbours, adjacent, head, tail, radius,
                     open_end, candidate, epsilon, vertex_bone, vertex_t, attach):
    """One repair round. Proposal: a vertex on a violation picks the bone of C leaving the fewest excess
    skeleton hops to its neighbours' bones (best envelope score, then lowest index, among equals) if fewer
    than now and visible; its gain is the hops removed. A proposal is taken when no neighbour has a larger gain, or an equal
    one and a lower index. Returns (bone, t, attachment, taken)."""
    n = len(points)
    hops = bone_hops(adjacent)
    proposal = {}
    gain = np.zeros(n, np.int64)
    for i in range(n):
        bone = vertex_bone[i]
        current = _excess_hops(bone, i, vertex_bone, neighbours, hops)
        if current == 0:
            continue
        v = np.asarray(points[i], float)
        pick = None
        for c in _candidates(i, bone, vertex_bone, neighbours, adjacent)[1:]:
            if not candidate[c] or c == bone:
                continue
            count = _excess_hops(c, i, vertex_bone, neighbours, hops)
            a, t = _on_segment(v, head[c], tail[c])
            score = np.linalg.norm(v - a) - envelope_radius(radius, open_end, c, t)
            key = (count, score, c)
            if count < current and (pick is None or key < pick[0]) and sees_vertex(
                    points, triangles, face_component, vertex_component, a, i, epsilon)[0]:
                pick = (key, c, a, t)
        if pick is not None:
            proposal[i] = pick
            gain[i] = current - pick[0][0]
    bone_out, t_out, attach_out = np.array(vertex_bone), np.array(vertex_t, float), np.array(attach, float)
    taken = np.zeros(n, np.int64)
    for i, pick in proposal.items():
        if all(not (gain[j] > gain[i] or (gain[j] == gain[i] and j < i)) for j in neighbours[i]):
            bone_out[i], attach_out[i], t_out[i], taken[i] = pick[1], pick[2], pick[3], 1
    return bone_out, t_out, attach_out, taken


def binding_edges(edges, points, attach, vertex_bone, vertex_t, adjacent, head, tail):
    """METHOD.md 5.5 per edge: (gap ratio, adjacency violation, t-ordering flip)."""
    gap, violation, flip = [], [], []
    for i, j in edges:
        span = points[j] - points[i]
        length = np.linalg.norm(span)
        gap.append(np.linalg.norm(attach[j] - attach[i]) / max(length, 1e-20))
        bi, bj = vertex_bone[i], vertex_bone[j]
        violation.append(int(bi != bj and not adjacent[bi, bj]))
        flipped = 0
        if bi == bj and np.linalg.norm(tail[bi] - head[bi]) > 0:
            along = span @ (tail[bi] - head[bi]) / np.linalg.norm(tail[bi] - head[bi])
            if abs(along) > 0.5 * length and (vertex_t[j] - vertex_t[i]) * along < 0:
                flipped = 1
        flip.append(flipped)
    return np.array(gap), np.array(violation), np.array(flip)


def mesh_topology(vertex_count, triangles):
    """(face_start, face, neighbour_start, neighbour, edges): vertex -> faces in face order, vertex ->
    distinct neighbours in increasing order (no self loops), sorted unique edges u < v."""
    tris = np.asarray(triangles, np.int64).reshape(-1, 3)
    faces = [[] for _ in range(vertex_count)]
    neighbours = [set() for _ in range(vertex_count)]
    for f, tri in enumerate(tris):
        for k in range(3):
            faces[tri[k]].append(f)
            u, v = tri[k], tri[(k + 1) % 3]
            if u != v:
                neighbours[u].add(v)
                neighbours[v].add(u)
    face_start = np.concatenate([[0], np.cumsum([len(f) for f in faces])])
    rows = [sorted(s) for s in neighbours]
    neighbour_start = np.concatenate([[0], np.cumsum([len(r) for r in rows])])
    edges = sorted((u, v) for u, row in enumerate(rows) for v in row if u < v)
    return (face_start, np.array([f for row in faces for f in row], np.int64), neighbour_start,
            np.array([v for row in rows for v in row], np.int64), np.array(edges, np.int64).reshape(-1, 2))


def capsule_union(points, capsules, blend):
    """Signed distance of capsule 0 smooth-unioned (polynomial smooth min, width ``blend``) with each
    further (head, tail, radius) capsule in order, point by point."""
    out = np.empty(len(points))
    for i, p in enumerate(np.asarray(points, float)):
        value = None
        for head, tail, radius in capsules:
            a, _ = _on_segment(p, np.asarray(head, float), np.asarray(tail, float))
            d = np.linalg.norm(p - a) - radius
            if value is None:
                value = d
            else:
                h = max(blend - abs(value - d), 0.0) / blend
                value = min(value, d) - h * h * blend * 0.25
        out[i] = value
    return out
