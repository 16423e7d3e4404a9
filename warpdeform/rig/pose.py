"""Joint and bone poses on the host (NumPy, float64): skinning transforms, polar factors, quaternions,
posed bone ends and the joints' dual quaternions."""

from __future__ import annotations

import numpy as np

from warpdeform.types import BonePose, Bones, Skeleton

__all__ = [
    "dual_quaternion_pose",
    "polar_decompose",
    "pose_bones",
    "quat_from_rotation",
    "quat_multiply",
    "skinning_transforms",
]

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


def dual_quaternion_pose(
    skinning: np.ndarray, *, stretch_tolerance: float = 1e-6
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Per-joint dual quaternions and scale/shear matrices as UsdSkel's dualQuaternion skinning builds them
    (``_ConvertToDualQuaternions`` in OpenUSD ``pxr/usd/usdSkel/utils.cpp``); host reference of
    ``pose_dual_quaternion_kernel``.

    Each skinning transform (row-vector) is factored as GfMatrix4d::Factor does: its 3x3 M3 = P U, with U
    the orthogonal polar factor (exact, float64; a reflection is negated into a rotation, its sign left
    in P) and P = M3 U^T = sign(det) sqrt(M3 M3^T), so a point is stretched by P before it is rotated.
    The rigid part U, T becomes a unit dual quaternion (real q, dual 0.5 (0, T) q); P is blended linearly
    per point before it. A singular M3 (|det| < 1e-10, where Factor fails) gives a zero dual quaternion
    and an identity P, as in UsdSkel.

    Args:
        skinning: (n, 4, 4) float64 row-vector skinning transforms.
        stretch_tolerance: UsdSkel's GfIsClose tolerance: P counts as the identity when every entry of
            its float32 value is within less than this of the identity's.

    Returns:
        real (n, 4), dual (n, 4) quaternions (x, y, z, w), float64; stretch as column-vector (n, 3, 3)
        float64 matrices; and whether any stretch is not the identity (UsdSkel's hasJointScale).
    """
    skinning = np.asarray(skinning, dtype=np.float64)
    n = len(skinning)
    linear = skinning[:, :3, :3]
    real = np.zeros((n, 4))
    dual = np.zeros((n, 4))
    stretch = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    regular = np.abs(np.linalg.det(linear)) >= 1e-10
    if np.any(regular):
        w, _, vt = np.linalg.svd(linear[regular])
        rotation = w @ vt  # the orthogonal polar factor of M3 = P U
        rotation[np.linalg.det(rotation) < 0] *= -1.0
        stretch[regular] = linear[regular] @ np.swapaxes(rotation, -1, -2)
        real[regular] = quat_from_rotation(rotation)
        translation = skinning[regular, 3, :3]
        pure = np.concatenate([0.5 * translation, np.zeros((len(translation), 1))], axis=1)
        dual[regular] = quat_multiply(pure, real[regular])
    deviation = np.abs(stretch.astype(np.float32).astype(np.float64) - np.eye(3))
    has_stretch = bool(np.any(deviation >= stretch_tolerance))
    return real, dual, np.swapaxes(stretch, -1, -2), has_stretch
