"""Slow NumPy reference for warpdeform.quality.limb_motion: one vertex, one bone, one edge at a time."""

from __future__ import annotations

import numpy as np


def _roots(rig):
    roots = {}
    for j, p in enumerate(rig.joint_parent):
        limb = int(rig.joint_limb[j])
        if limb not in roots and (p < 0 or rig.joint_limb[p] != limb):
            roots[limb] = j
    return roots


def _own_bone(rig, bones, v):
    """The nearest bone of vertex v's own limb and t on it (None for an unlabelled vertex)."""
    best = None
    for b in range(bones.bone_count):
        if rig.joint_limb[bones.bone_joint[b]] != rig.vertex_limb[v]:
            continue
        head, tail = bones.bone_head[b], bones.bone_tail[b]
        axis = tail - head
        if axis @ axis == 0:
            continue
        t = min(max((rig.points[v] - head) @ axis / (axis @ axis), 0.0), 1.0)
        d = np.linalg.norm(rig.points[v] - (head + t * axis))
        if best is None or d < best[2]:
            best = (b, t, d)
    return None if best is None else best[:2]


def _in_zone(bones, influence, bone, t, joints):
    length = np.linalg.norm(bones.bone_tail[bone] - bones.bone_head[bone])
    for j in joints:
        if bones.bone_joint[bone] == j and t * length < influence[j]:
            return True
        if bones.bone_child[bone] == j and (1 - t) * length < influence[j]:
            return True
    return False


def limb_motion_reference(rig, binding, pose, posed, influence, height, tolerance):
    """(other moved max / height, count, left behind max / height, count, worst stretch, misbound)."""
    bones = binding.bones
    skeleton = rig.skeleton()
    roots = _roots(rig)
    moved = []
    for limb, r in roots.items():
        m = np.linalg.inv(skeleton.joint_bind[r]) @ pose[r]
        if np.abs(m - np.eye(4)).max() > 1e-9:
            moved.append(limb)
    moved_joints = [roots[k] for k in moved]
    boundary_joints = [r for r in roots.values() if skeleton.joint_parent[r] >= 0]
    cut = tolerance * height
    other, behind = [0.0], [0.0]
    other_count = behind_count = 0
    outside = wrong = 0
    for v in range(len(rig.points)):
        own = _own_bone(rig, bones, v)
        if own is None:
            continue
        bone, t = own
        limb = int(rig.vertex_limb[v])
        if not _in_zone(bones, influence, bone, t, boundary_joints):
            outside += 1
            wrong += int(rig.joint_limb[bones.bone_joint[binding.vertex_bone[v]]] != limb)
        if _in_zone(bones, influence, bone, t, moved_joints):
            continue
        if limb in moved:
            m = np.linalg.inv(skeleton.joint_bind[roots[limb]]) @ pose[roots[limb]]
            rigid = (np.append(rig.points[v], 1.0) @ m)[:3]
            d = np.linalg.norm(posed[v] - rigid)
            behind.append(d)
            behind_count += int(d > cut)
        else:
            d = np.linalg.norm(posed[v] - rig.points[v])
            other.append(d)
            other_count += int(d > cut)
    stretch = 1.0
    seen = set()
    for tri in rig.triangles:
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            key = (min(a, b), max(a, b))
            if key in seen:
                continue
            seen.add(key)
            rest = np.linalg.norm(rig.points[a] - rig.points[b])
            if rest > 0:
                stretch = max(stretch, np.linalg.norm(posed[a] - posed[b]) / rest)
    return (max(other) / height, other_count, max(behind) / height, behind_count, stretch, wrong / max(outside, 1))
