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

    This is the factorisation GfMatrix4d::Factor performs: U is the orthogonal polar factor (unique;
    from NumPy's batched SVD, M = W S V^T gives U = W V^T), a reflection is turned into a rotation by
    negating it, leaving the sign in P = M U^T.

    Args:
        linear: shape (n, 3, 3), float64, row-vector convention, non-singular.

    Returns:
        (rotation, stretch), each (n, 3, 3) row-vector, with linear = stretch @ rotation.
    """
    linear = np.asarray(linear, dtype=np.float64)
    w, _, vt = np.linalg.svd(linear)
    rotation = w @ vt
    rotation[np.linalg.det(rotation) < 0] *= -1.0
    return rotation, linear @ np.swapaxes(rotation, -1, -2)


def quat_from_rotation(rotation_row: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w), w >= 0, of row-vector rotation matrices (n, 3, 3) (SciPy's
    ``Rotation.from_matrix``, canonical sign)."""
    from scipy.spatial.transform import Rotation  # SciPy costs 0.2 s to import: only when asked

    column = np.swapaxes(np.asarray(rotation_row, dtype=np.float64), -1, -2)
    return Rotation.from_matrix(column).as_quat(canonical=True).reshape(-1, 4)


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
        rotation, stretch[regular] = polar_decompose(linear[regular])
        real[regular] = quat_from_rotation(rotation)
        translation = skinning[regular, 3, :3]
        pure = np.concatenate([0.5 * translation, np.zeros((len(translation), 1))], axis=1)
        dual[regular] = quat_multiply(pure, real[regular])
    deviation = np.abs(stretch.astype(np.float32).astype(np.float64) - np.eye(3))
    has_stretch = bool(np.any(deviation >= stretch_tolerance))
    return real, dual, np.swapaxes(stretch, -1, -2), has_stretch
