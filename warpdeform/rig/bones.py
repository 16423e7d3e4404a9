"""Bones from joints on the host (NumPy, float64).

Bones from joints (the rules, tested in tests/test_rig.py):

1. **Joint pairs.** Every (parent joint p -> child joint c) pair is a bone from x_p to x_c, driven by the
   frame of p (all child bones of p share its rotation, twist included).
2. **Zero-length bones.** A pair whose bind-pose length is at most ``1e-6`` x the rig's size has no
   direction, so it takes no vertices (``bone_candidate = 0``); joint c's own bones carry on, so c still
   moves what it drives. If *every* pair of a skeleton is zero length, the bind pose carries no joint
   positions at all (a typical broken export) and attachment binding refuses it with an InputError.
3. **Leaf joints** (no children: fingertips, head, toes) carry real vertices beyond them. Each gets an
   extension bone driven by its own frame, from x_j towards the centroid of the vertices that lie
   beyond it (those whose closest joint-pair point is x_j, i.e. t clamped at 1 on the bone into j; for
   a skeleton without joint pairs, every vertex is beyond its nearest root), long enough to reach the
   farthest of them along that direction. When those vertices surround the joint evenly (their
   centroid is within 10 % of their mean distance from it, like a flat end cap) the extension
   continues the parent bone's direction instead. With no vertex beyond it the extension is a point
   bone at x_j (t = 0), so the joint still drives vertices that bind to it.
"""

from __future__ import annotations

import numpy as np

from warpdeform.errors import InputError
from warpdeform.types import Bones, Skeleton

__all__ = ["LEAF_CENTROID_FRACTION", "ZERO_LENGTH_TOLERANCE", "joint_pair_bones", "leaf_extension", "rig_scale"]

ZERO_LENGTH_TOLERANCE = 1e-6

# A leaf extension points at the centroid of the vertices beyond the leaf only when that centroid is at
# least this fraction of their mean distance away from the joint (else the direction is noise).
LEAF_CENTROID_FRACTION = 0.1


def rig_scale(skeleton: Skeleton, points_skel: np.ndarray | None = None) -> float:
    """Bounding-box diagonal of the bind-pose joints and points, skeleton space (>= 1e-12)."""
    parts = [np.asarray(c, np.float64).reshape(-1, 3) for c in (skeleton.joint_position, points_skel) if c is not None and len(c)]
    if not parts:
        return 1.0
    # Column by column: NumPy's reduction over axis 0 of an (n, 3) array is ~15x slower (4.6 against
    # 0.3 ms at 100 k points); min and max are exact either way.
    low = np.array([np.min([part[:, k].min() for part in parts]) for k in range(3)])
    high = np.array([np.max([part[:, k].max() for part in parts]) for k in range(3)])
    return float(max(np.linalg.norm(high - low), 1e-12))


def joint_pair_bones(skeleton: Skeleton, *, scale: float) -> Bones:
    """Bones for every (parent -> child) joint pair (rule 1), zero-length ones marked non-candidate (rule 2).

    Raises:
        InputError: the skeleton has joint pairs and all of them have zero length.
    """
    position = skeleton.joint_position
    child = np.flatnonzero(skeleton.joint_parent >= 0).astype(np.int32)
    parent = skeleton.joint_parent[child].astype(np.int32)
    head = position[parent]
    tail = position[child]
    length = np.linalg.norm(tail - head, axis=1)
    candidate = (length > ZERO_LENGTH_TOLERANCE * scale).astype(np.int32)
    if len(child) and not candidate.any():
        c = int(child[0])
        raise InputError(
            f"skeleton {skeleton.path}: every bone has zero length (joint '{skeleton.joint_names[c]}' "
            f"coincides with its parent '{skeleton.joint_names[int(parent[0])]}'); attachment binding needs "
            "joint positions in the bind pose (use --method lbs or fix bindTransforms)"
        )
    names = [f"{skeleton.joint_names[p]} -> {skeleton.joint_names[c]}" for p, c in zip(parent, child, strict=True)]
    return Bones(
        bone_joint=parent,
        bone_child=child,
        bone_head=head,
        bone_tail=tail,
        bone_candidate=candidate,
        bone_name=names,
    )


def leaf_extension(skeleton: Skeleton, joint: int, beyond_points: np.ndarray) -> np.ndarray:
    """Tail of the extension bone of leaf ``joint`` (rule 3), given the points beyond it (skeleton space)."""
    origin = skeleton.joint_position[joint]
    if len(beyond_points) == 0:
        return origin.copy()
    offsets = beyond_points - origin
    toward = offsets.mean(axis=0)
    spread = float(np.mean(np.linalg.norm(offsets, axis=1)))
    direction = None
    if np.linalg.norm(toward) > LEAF_CENTROID_FRACTION * spread:
        direction = toward / np.linalg.norm(toward)
    else:  # points spread evenly around the joint (a flat end cap): continue the parent bone instead
        parent = int(skeleton.joint_parent[joint])
        if parent >= 0:
            axis = origin - skeleton.joint_position[parent]
            if np.linalg.norm(axis) > 0.0:
                direction = axis / np.linalg.norm(axis)
    if direction is None:
        return origin.copy()
    reach = float(np.max(offsets @ direction))
    return origin + max(reach, 0.0) * direction
