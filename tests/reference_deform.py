"""Slow NumPy references for the deform stage (warpdeform.deform, kernels/deform): the attachment
formulas a_v, s_v, v', v'' (rigid and with smoothing, twist split, length adjustment, crease, controls),
linear and dual-quaternion blend skinning as UsdSkel does them, and the normals of a deformed mesh."""

from __future__ import annotations

import numpy as np
from reference_binding import twist_split_joints
from reference_rig import axis_angle_quat, joint_frames, pose_bone_ends, qmul, qpow, quat_rotate
from tolerances import SAME_NORMAL_ATOL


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
            translation = 2.0 * qmul(d, conj)[:3]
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
            if np.abs(np.asarray(rest_corner_normals[d]) - rest_corner_normals[c]).max() <= SAME_NORMAL_ATOL:
                acc += fn[face_of_corner[d]]
        out[c] = acc / np.linalg.norm(acc)
    return out


def _profile(x, smooth):
    x = min(max(x, 0.0), 1.0)
    return x * x * (3 - 2 * x) if smooth else x


def _smoothstep(x):
    return _profile(x, True)


def attachment_full(skeleton, binding, joint_skel, settings, influence, partner, parent_bone, controls=None,
                    output=None, previous=None):
    """Slow per-vertex NumPy version of the attachment model of kernels/deform/attach.py (float64).

    Returns (points in mesh space, joint frames for the next call's ``previous``).
    """
    bones = binding.bones
    output = np.eye(4) if output is None else output
    frames = joint_frames(skeleton, joint_skel, twist_split_joints(binding.bones, skeleton), settings.split_twist,
                          previous)
    head, tail, _ = pose_bone_ends(bones.bone_joint, bones.bone_child, bones.bone_tail, skeleton.joint_bind, joint_skel)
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

