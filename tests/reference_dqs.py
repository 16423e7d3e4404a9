"""Slow NumPy reference of UsdSkel's dual quaternion skinning (OpenUSD ``pxr/usd/usdSkel/utils.cpp``:
``_ConvertToDualQuaternions``, ``_GetPivotJointIndex`` and ``_SkinPointsDQS``), written from UsdSkel's
source and not from ``warpdeform.rig``: quaternions here are (w, x, y, z) and matrices USD row-vector.

Per joint, ``GfMatrix4d::Factor`` splits the upper 3x3 A of the skinning transform as A = P U (row
vectors: a point is stretched by P, then rotated by U) with P = sign(det A) sqrt(A A^T) from the
eigenvectors of A A^T and U = P^-1 A; U is orthonormalised, turned into a quaternion q and, with the
transform's translation t, into the dual quaternion (q, 0.5 (0, t) q). The joint's scale matrix is what
the rigid part leaves, A U^-1 (a GfMatrix3f). A singular A (|det| < 1e-10, Factor fails) gets a zero dual
quaternion and an identity scale. If any scale matrix differs from the identity by 1e-6 or more
(``GfIsClose``), each point is first moved to sum_k w_k (p P_k) (float32, weights as authored); the
dual quaternions are summed in float64 with weights negated where a joint's real part lies opposite the
pivot's (the largest weight's), normalised by the real part's length (identity below 1e-10) and applied
to that point; the result is a GfVec3f.
"""

from __future__ import annotations

import numpy as np

__all__ = ["usdskel_joint_dual_quaternions", "usdskel_skin_points_dqs"]

_FACTOR_EPS = 1e-10  # GfMatrix4d::Factor's default eps (singular below it)
_SCALE_TOLERANCE = 1e-6  # _ConvertToDualQuaternions: GfIsClose(jointScales[ji], identity, 1e-6)
_NORMALIZE_EPS = 1e-10  # GfDualQuatd::Normalize's default eps (GF_MIN_VECTOR_LENGTH)


def _hamilton(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Products a * b of (..., 4) quaternions stored (w, x, y, z)."""
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([w, v], axis=-1)


def _quaternion_of(rotation_row: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a row-vector rotation matrix (p' = p R), by the largest of 4 w^2, 4 x^2, ..."""
    r = rotation_row.T  # column-vector form
    trace = np.trace(r)
    squares = np.array([1.0 + trace, 1.0 + 2 * r[0, 0] - trace, 1.0 + 2 * r[1, 1] - trace, 1.0 + 2 * r[2, 2] - trace])
    k = int(np.argmax(squares))
    s = 0.5 * np.sqrt(squares[k])
    if k == 0:
        q = [s, (r[2, 1] - r[1, 2]) / (4 * s), (r[0, 2] - r[2, 0]) / (4 * s), (r[1, 0] - r[0, 1]) / (4 * s)]
    elif k == 1:
        q = [(r[2, 1] - r[1, 2]) / (4 * s), s, (r[0, 1] + r[1, 0]) / (4 * s), (r[0, 2] + r[2, 0]) / (4 * s)]
    elif k == 2:
        q = [(r[0, 2] - r[2, 0]) / (4 * s), (r[0, 1] + r[1, 0]) / (4 * s), s, (r[1, 2] + r[2, 1]) / (4 * s)]
    else:
        q = [(r[1, 0] - r[0, 1]) / (4 * s), (r[0, 2] + r[2, 0]) / (4 * s), (r[1, 2] + r[2, 1]) / (4 * s), s]
    q = np.array(q)
    return q / np.linalg.norm(q)


def usdskel_joint_dual_quaternions(xforms: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """UsdSkel's per-joint split of skinning transforms, as ``_ConvertToDualQuaternions``.

    Args:
        xforms: skinning transforms inv(bind) * skel, (n, 4, 4) float64 row-vector.

    Returns:
        real (n, 4) and dual (n, 4) quaternions (w, x, y, z), float64; scale matrices (n, 3, 3) float32
        row-vector; whether any scale matrix is not the identity (``hasJointScale``).
    """
    xforms = np.asarray(xforms, dtype=np.float64)
    n = len(xforms)
    real = np.zeros((n, 4))
    dual = np.zeros((n, 4))
    scale = np.repeat(np.eye(3, dtype=np.float32)[None], n, axis=0)
    for j, matrix in enumerate(xforms):
        a = matrix[:3, :3]
        det = np.linalg.det(a)
        if abs(det) < _FACTOR_EPS:
            continue  # Factor failed: zero dual quaternion, identity scale
        sign = -1.0 if det < 0 else 1.0
        eigenvalues, eigenvectors = np.linalg.eigh(a @ a.T)
        s = sign * np.sqrt(np.maximum(eigenvalues, _FACTOR_EPS))
        u = eigenvectors @ np.diag(1.0 / s) @ eigenvectors.T @ a
        for _ in range(3):  # Orthonormalize (a no-op to rounding for Factor's U)
            u = 1.5 * u - 0.5 * u @ u.T @ u
        q = _quaternion_of(u)
        t = matrix[3, :3]
        real[j] = q
        dual[j] = _hamilton(np.array([0.0, *(0.5 * t)]), q)
        rigid = np.eye(4)
        rigid[:3, :3] = u
        rigid[3, :3] = t
        scale[j] = (matrix @ np.linalg.inv(rigid))[:3, :3].astype(np.float32)
    has_scale = bool(np.any(np.abs(scale.astype(np.float64) - np.eye(3)) >= _SCALE_TOLERANCE))
    return real, dual, scale, has_scale


def usdskel_skin_points_dqs(points: np.ndarray, xforms: np.ndarray, joint_indices: np.ndarray,
                            joint_weights: np.ndarray) -> np.ndarray:
    """``UsdSkelSkinPoints(dualQuaternion, identity geomBind, ...)`` of skeleton-space points.

    Args:
        points: (m, 3) rest points in skeleton space (rounded to float32, as UsdSkel holds them).
        xforms: (n, 4, 4) float64 row-vector skinning transforms.
        joint_indices, joint_weights: (m, k) influences (weights used as authored, float32).

    Returns:
        (m, 3) float32 skinned points.
    """
    real, dual, scale, has_scale = usdskel_joint_dual_quaternions(xforms)
    p = np.asarray(points, dtype=np.float32)
    ji = np.asarray(joint_indices)
    jw = np.asarray(joint_weights, dtype=np.float32)
    m, k = ji.shape
    # _GetPivotJointIndex: the first influence of the largest weight.
    pivot = ji[np.arange(m), np.argmax(jw, axis=1)]
    pivot_real = real[pivot]
    scaled = np.zeros((m, 3), dtype=np.float32)
    real_sum = np.zeros((m, 4))
    dual_sum = np.zeros((m, 4))
    for slot in range(k):
        w = jw[:, slot]
        j = ji[:, slot]
        live = w != 0.0
        if has_scale:
            term = (np.einsum("mi,mij->mj", p, scale[j]) * w[:, None]).astype(np.float32)
            scaled = np.where(live[:, None], scaled + term, scaled)
        w64 = np.where(np.sum(real[j] * pivot_real, axis=1) < 0.0, -1.0, 1.0) * w.astype(np.float64)
        w64 = np.where(live, w64, 0.0)
        real_sum += w64[:, None] * real[j]
        dual_sum += w64[:, None] * dual[j]
    if not has_scale:
        scaled = p
    length = np.linalg.norm(real_sum, axis=1)
    identity = length < _NORMALIZE_EPS
    length = np.where(identity, 1.0, length)
    q = np.where(identity[:, None], [1.0, 0.0, 0.0, 0.0], real_sum / length[:, None])
    d = np.where(identity[:, None], 0.0, dual_sum / length[:, None])
    conjugate = q * np.array([1.0, -1.0, -1.0, -1.0])
    translation = 2.0 * _hamilton(d, conjugate)[:, 1:]
    pure = np.concatenate([np.zeros((m, 1)), scaled.astype(np.float64)], axis=1)
    rotated = _hamilton(_hamilton(q, pure), conjugate)[:, 1:]
    return (rotated + translation).astype(np.float32)
