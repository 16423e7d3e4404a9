"""Per-joint quantities derived from a binding: influence lengths, twist split and distal partners.

Owns: :func:`joint_parent_bones`, :func:`twist_split_joints` (METHOD.md 3.4), :func:`default_influence`
and :func:`joint_radius` (METHOD.md 3.3), :func:`bone_influence_fractions` (the share of each bone a
joint's smoothing zone covers, which the deformer and the binding report use), :func:`smoothing_zone_mask`
(which vertices those zones hold), :func:`distal_partners`,
and :func:`partition_median`, the window median they use. Host NumPy only; imports ``types`` and
:mod:`warpdeform.binding.envelope` (which bones are side branches).
"""

from __future__ import annotations

import numpy as np

from warpdeform.binding.envelope import side_branch_children
from warpdeform.types import AttachmentBinding, Bones, Skeleton

__all__ = [
    "INFLUENCE_PER_RADIUS",
    "TWIST_SPLIT_MAX_ANGLE",
    "bone_influence_fractions",
    "default_influence",
    "distal_partners",
    "joint_parent_bones",
    "joint_radius",
    "partition_median",
    "smoothing_zone_mask",
    "twist_split_joints",
]


def joint_parent_bones(bones: Bones, skeleton: Skeleton) -> np.ndarray:
    """Per joint, the candidate pair bone ending at it (its parent bone), or -1 (root, or zero length)."""
    parent_bone = np.full(skeleton.joint_count, -1, dtype=np.int32)
    for b in np.flatnonzero((bones.bone_child >= 0) & (bones.bone_candidate != 0)):
        parent_bone[bones.bone_child[b]] = b
    return parent_bone


TWIST_SPLIT_MAX_ANGLE = 45.0
"""Degrees: a joint's twist is spread along its parent bone only when one of its own bones continues
the parent bone within this angle at rest (a forearm into the hand, a thigh into the shin), or when it
has none."""


def twist_split_joints(bones: Bones, skeleton: Skeleton) -> np.ndarray:
    """Per joint, whether its twist about the parent bone is spread along that bone (METHOD.md 3.4's
    forearm-style twist), (joint_count,) bool.

    The swing/twist split measures twist about the parent bone's axis, which is the child's own twist
    only when the child continues along that axis. Where the child leaves at an angle (a clavicle into
    an A-pose arm, a pelvis → hip connector into the thigh), a plain swing of the child (flexing the arm
    forward) has a large component about the parent's axis, and spreading it would twist the parent's
    vertices (the torso's top, the pelvis): so a joint with a parent bone splits unless it has bones of
    its own and none of them is within :data:`TWIST_SPLIT_MAX_ANGLE` of the parent bone. A joint with no
    bone of its own (nothing of this mesh beyond it: a sleeve's wrist) splits, as a forearm should.
    A joint whose parent bone is a side branch
    (:func:`~warpdeform.binding.envelope.side_branch_children`: the shoulder at the end of a clavicle
    that leaves the chest beside the neck) does not split: the clavicle's head lies in the torso, and a
    T-pose arm's raise, whose twist about a sloping clavicle was spread down to the chest, turned issue 9's
    body 43's torso vertex bound at t 0.08 by 0.004 of the height (joint-local smoothing still blends the
    twist inside the shoulder's zone).
    """
    parent_bone = joint_parent_bones(bones, skeleton)
    axis = bones.bone_tail - bones.bone_head
    length = np.linalg.norm(axis, axis=1)
    unit = np.divide(axis, length[:, None], out=np.zeros_like(axis), where=length[:, None] > 0)
    threshold = np.cos(np.radians(TWIST_SPLIT_MAX_ANGLE))
    splits = np.zeros(skeleton.joint_count, bool)
    for j in np.flatnonzero(parent_bone >= 0):
        own = (bones.bone_joint == j) & (bones.bone_candidate != 0) & (length > 0)
        splits[j] = bool(not own.any() or (unit[own] @ unit[parent_bone[j]]).max() >= threshold)
    side_child = bones.bone_child[list(side_branch_children(bones))]
    splits[side_child[side_child >= 0]] = False
    return splits


INFLUENCE_PER_RADIUS = 1.5
"""Default influence length in limb radii (METHOD.md 3.3: L >= r theta / 2 avoids inner folds to ~170 deg)."""


def default_influence(binding: AttachmentBinding, skeleton: Skeleton) -> np.ndarray:
    """Default influence length per joint: L_j = 1.5 r_j, r_j the local limb radius (:func:`joint_radius`).

    A joint with no vertex nearby gets a quarter of its mean adjacent bone length.

    Returns:
        (joint_count,) float64, scene units.
    """
    radius, fallback = _joint_radius(binding, skeleton)
    return np.where(radius > 0, INFLUENCE_PER_RADIUS * radius, fallback)


def joint_radius(binding: AttachmentBinding, skeleton: Skeleton) -> np.ndarray:
    """Local limb radius r_j per joint (0 where no vertex is near the joint), scene units.

    r_j is the median rest distance |s| of the vertices attached within 0.5 r_j of joint j on its
    adjacent bones, found by fixed-point iteration from a window of a quarter of the longest adjacent
    bone (METHOD.md 3.3).
    """
    return _joint_radius(binding, skeleton)[0]


def partition_median(values: np.ndarray) -> float:
    """``np.median`` of a non-empty 1-D array by one partition, equal to it bit for bit (no NaN checks:
    2-4x faster on the per-joint windows of :func:`joint_radius`)."""
    n = len(values)
    half = n // 2
    if n % 2:
        return float(np.partition(values, half)[half])
    part = np.partition(values, [half - 1, half])
    return 0.5 * float(part[half - 1] + part[half])


def _joint_radius(binding: AttachmentBinding, skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    bones = binding.bones
    bone_length = bones.bone_length  # a property: computed once here
    length = bone_length[binding.vertex_bone]
    l0 = np.linalg.norm(binding.vertex_offset.astype(np.float64), axis=1)
    t = binding.vertex_t.astype(np.float64)
    from_head = t * length
    from_tail = (1.0 - t) * length
    order = np.argsort(binding.vertex_bone, kind="stable")
    starts = np.searchsorted(binding.vertex_bone[order], np.arange(bones.bone_count + 1))
    members = [order[starts[b]:starts[b + 1]] for b in range(bones.bone_count)]
    parent_bone = joint_parent_bones(bones, skeleton)
    radii = np.zeros(skeleton.joint_count)
    fallback = np.zeros(skeleton.joint_count)
    for j in range(skeleton.joint_count):
        outgoing = [b for b in np.flatnonzero(bones.bone_joint == j) if bones.bone_candidate[b]]
        incoming = [parent_bone[j]] if parent_bone[j] >= 0 else []
        lengths = [bone_length[b] for b in outgoing + incoming]
        if not lengths:
            continue
        distance = np.concatenate([from_head[members[b]] for b in outgoing] + [from_tail[members[b]] for b in incoming])
        radius = np.concatenate([l0[members[b]] for b in outgoing] + [l0[members[b]] for b in incoming])
        fallback[j] = 0.25 * float(np.mean(lengths))
        window = 0.25 * max(lengths)
        for _ in range(4):
            near = radius[distance <= window]
            if len(near) == 0:
                break
            radii[j] = partition_median(near)
            window = 0.5 * radii[j]
    return radii, fallback


def distal_partners(binding: AttachmentBinding, skeleton: Skeleton) -> np.ndarray:
    """Per vertex, the bone leaving its bone's distal joint c that is nearest to the rest vertex (-1 if none).

    This is the partner the joint's smoothing, length adjustment and crease pair it with on the parent
    side of c (a branching joint has several child bones to choose from).
    """
    bones = binding.bones
    child = bones.bone_child[binding.vertex_bone]
    partner = np.full(binding.vertex_count, -1, dtype=np.int32)
    rest = binding.rest_points()
    for c in np.unique(child[child >= 0]):
        leaving = [b for b in np.flatnonzero(bones.bone_joint == c) if bones.bone_candidate[b] or bones.bone_child[b] < 0]
        if not leaving:
            continue
        vertices = np.flatnonzero(child == c)
        if len(leaving) == 1:
            partner[vertices] = leaving[0]
            continue
        best = np.full(len(vertices), np.inf)
        for b in leaving:
            head, tail = bones.bone_head[b], bones.bone_tail[b]
            axis = tail - head
            length_sq = axis @ axis
            s = np.zeros(len(vertices)) if length_sq == 0 else np.clip((rest[vertices] - head) @ axis / length_sq, 0, 1)
            distance = np.linalg.norm(rest[vertices] - (head + s[:, None] * axis), axis=1)
            closer = distance < best
            partner[vertices[closer]] = b
            best[closer] = distance[closer]
    return partner


def bone_influence_fractions(bones, joint_influence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """rho+ and rho- per bone: the fraction of the bone each end joint's smoothing covers, in [0.05, 0.5].

    rho+ = L_p / l_b from the proximal joint, rho- = L_c / l_b from the distal one; a point bone gets 0.5.
    """
    length = bones.bone_length
    with np.errstate(divide="ignore", invalid="ignore"):
        plus = np.where(length > 0, joint_influence[bones.bone_joint] / length, np.inf)
        child_influence = joint_influence[np.maximum(bones.bone_child, 0)]
        minus = np.where(length > 0, child_influence / length, np.inf)
    plus = np.clip(np.nan_to_num(plus, nan=0.5, posinf=0.5), 0.05, 0.5)
    minus = np.clip(np.nan_to_num(minus, nan=0.5, posinf=0.5), 0.05, 0.5)
    return plus.astype(np.float32), minus.astype(np.float32)


def smoothing_zone_mask(binding: AttachmentBinding, joints) -> np.ndarray:
    """(vertex_count,) bool: vertices within the influence length of any of ``joints`` along a bone that
    starts or ends there (the joints' smoothing zones, before the kernel's clamp to half a bone: a
    superset, so "outside" is conservative for leak measurements)."""
    bones = binding.bones
    t = binding.vertex_t.astype(np.float64)
    length = bones.bone_length[binding.vertex_bone]
    zone = np.zeros(len(t), bool)
    for j in joints:
        influence = binding.joint_influence[j]
        outgoing = bones.bone_joint[binding.vertex_bone] == j
        incoming = bones.bone_child[binding.vertex_bone] == j
        zone |= (outgoing & (t * length < influence)) | (incoming & ((1 - t) * length < influence))
    return zone
