"""Skeleton math on the host (NumPy, float64): bones from joints, bone poses, joint dual quaternions.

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

from .errors import InputError
from .types import BonePose, Bones, Skeleton

__all__ = [
    "dual_quaternion_pose",
    "joint_pair_bones",
    "leaf_extension",
    "polar_decompose",
    "pose_bones",
    "quat_from_rotation",
    "quat_multiply",
    "rig_scale",
    "skinning_transforms",
]

# Relative size (of the rig's bounding-box diagonal) below which a bone counts as zero length.
ZERO_LENGTH_TOLERANCE = 1e-6

# A leaf extension points at the centroid of the vertices beyond the leaf only when that centroid is at
# least this fraction of their mean distance away from the joint (else the direction is noise).
LEAF_CENTROID_FRACTION = 0.1


def rig_scale(skeleton: Skeleton, points_skel: np.ndarray | None = None) -> float:
    """Bounding-box diagonal of the bind-pose joints and points, skeleton space (>= 1e-12)."""
    parts = [np.asarray(c, np.float64).reshape(-1, 3) for c in (skeleton.joint_position, points_skel) if c is not None and len(c)]
    if not parts:
        return 1.0
    low = np.min([part.min(axis=0) for part in parts], axis=0)
    high = np.max([part.max(axis=0) for part in parts], axis=0)
    return float(max(np.linalg.norm(high - low), 1e-12))


def skinning_transforms(joint_bind: np.ndarray, joint_skel: np.ndarray) -> np.ndarray:
    """UsdSkel skinning transforms inv(bind_j) * skel_j(t), (joint_count, 4, 4) float64, row-vector."""
    return np.linalg.inv(joint_bind) @ joint_skel


def polar_decompose(linear: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split row-vector 3x3 matrices M = P U into a rotation U and a symmetric stretch P.

    This is the factorisation GfMatrix4d::Factor performs (U is the orthogonal polar factor, which is
    unique); a reflection is turned into a rotation by negating it, leaving the sign in P.

    Args:
        linear: shape (n, 3, 3), float64, row-vector convention.

    Returns:
        (rotation, stretch), each (n, 3, 3) row-vector, with linear = stretch @ rotation.
    """
    linear = np.asarray(linear, dtype=np.float64)
    gram = linear @ np.swapaxes(linear, -1, -2)
    if np.all(np.abs(gram - np.eye(3)) <= 1e-5) and np.all(np.linalg.det(linear) > 0):
        # Rotations up to float32 animation noise (the common case: no joint scale): skip the SVD.
        return linear.copy(), np.broadcast_to(np.eye(3), linear.shape).copy()
    w, _, vt = np.linalg.svd(linear)
    rotation = w @ vt
    flip = np.linalg.det(rotation) < 0
    rotation[flip] *= -1.0
    stretch = linear @ np.swapaxes(rotation, -1, -2)
    return rotation, stretch


def quat_from_rotation(rotation_row: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w), w >= 0, of row-vector rotation matrices (n, 3, 3)."""
    r = np.swapaxes(np.asarray(rotation_row, dtype=np.float64), -1, -2)  # column-vector form
    n = r.shape[0]
    q = np.empty((n, 4), dtype=np.float64)
    trace = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    # Shepperd's method: pick the largest of w, x, y, z to divide by.
    candidates = np.stack([trace, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1)
    case = np.argmax(candidates, axis=1)
    for k in range(4):
        m = case == k
        if not np.any(m):
            continue
        rm = r[m]
        if k == 0:
            s = np.sqrt(1.0 + trace[m]) * 2.0
            q[m] = np.stack([(rm[:, 2, 1] - rm[:, 1, 2]) / s, (rm[:, 0, 2] - rm[:, 2, 0]) / s,
                             (rm[:, 1, 0] - rm[:, 0, 1]) / s, 0.25 * s], axis=1)
        elif k == 1:
            s = np.sqrt(1.0 + rm[:, 0, 0] - rm[:, 1, 1] - rm[:, 2, 2]) * 2.0
            q[m] = np.stack([0.25 * s, (rm[:, 0, 1] + rm[:, 1, 0]) / s, (rm[:, 0, 2] + rm[:, 2, 0]) / s,
                             (rm[:, 2, 1] - rm[:, 1, 2]) / s], axis=1)
        elif k == 2:
            s = np.sqrt(1.0 + rm[:, 1, 1] - rm[:, 0, 0] - rm[:, 2, 2]) * 2.0
            q[m] = np.stack([(rm[:, 0, 1] + rm[:, 1, 0]) / s, 0.25 * s, (rm[:, 1, 2] + rm[:, 2, 1]) / s,
                             (rm[:, 0, 2] - rm[:, 2, 0]) / s], axis=1)
        else:
            s = np.sqrt(1.0 + rm[:, 2, 2] - rm[:, 0, 0] - rm[:, 1, 1]) * 2.0
            q[m] = np.stack([(rm[:, 0, 2] + rm[:, 2, 0]) / s, (rm[:, 1, 2] + rm[:, 2, 1]) / s, 0.25 * s,
                             (rm[:, 1, 0] - rm[:, 0, 1]) / s], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products a * b of (n, 4) quaternions (x, y, z, w)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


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


def pose_bones(bones: Bones, skeleton: Skeleton, joint_skel: np.ndarray) -> BonePose:
    """Posed bones from joint skeleton-space transforms at one time.

    Args:
        bones: bind-pose bones.
        skeleton: the skeleton they come from.
        joint_skel: joint-to-skeleton-space transforms at the pose, (joint_count, 4, 4) float64.
    """
    driver = skeleton.joint_bind_inverse[bones.bone_joint] @ joint_skel[bones.bone_joint]
    head = joint_skel[bones.bone_joint, 3, :3]
    is_pair = bones.bone_child >= 0
    tail = np.empty_like(bones.bone_tail)
    tail[is_pair] = joint_skel[bones.bone_child[is_pair], 3, :3]
    leaf = ~is_pair
    tail[leaf] = np.einsum("ni,nij->nj", bones.bone_tail[leaf], driver[leaf, :3, :3]) + driver[leaf, 3, :3]
    rotation, _ = polar_decompose(driver[:, :3, :3])
    return BonePose(bone_head=head, bone_tail=tail, bone_rotation=quat_from_rotation(rotation))


def dual_quaternion_pose(skinning: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Per-joint dual quaternions as UsdSkel's dualQuaternion skinning builds them.

    Each skinning transform M (row-vector) is factored as M3 = P U (stretch P, rotation U) plus a
    translation T; the rigid part U, T becomes a unit dual quaternion (real q, dual 0.5 (0, T) q) and P
    is blended linearly before it.

    Returns:
        real (n, 4), dual (n, 4) quaternions (x, y, z, w); stretch as column-vector (n, 3, 3) matrices;
        and whether any stretch differs from identity by more than 1e-6.
    """
    rotation, stretch = polar_decompose(skinning[:, :3, :3])
    real = quat_from_rotation(rotation)
    translation = skinning[:, 3, :3]
    pure = np.concatenate([0.5 * translation, np.zeros((len(translation), 1))], axis=1)
    dual = quat_multiply(pure, real)
    has_stretch = bool(np.any(np.abs(stretch - np.eye(3)) > 1e-6))
    return real, dual, np.swapaxes(stretch, -1, -2), has_stretch
