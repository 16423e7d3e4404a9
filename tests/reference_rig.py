"""Slow NumPy/SciPy references for the rig stage (warpdeform.rig, kernels/rig): quaternions, polar
factors, the joints' rotations, swing and twist, the posed bone ends and the joints' dual quaternions.

Independent of ``warpdeform.rig``: rotations come from ``scipy.linalg.polar`` and
``scipy.spatial.transform.Rotation``, and everything per bone or per joint is an explicit loop, so the
tests can check ``rig.pose`` and the pose kernels against it.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import polar
from scipy.spatial.transform import Rotation

STRETCH_TOLERANCE = 1e-6
"""A polar stretch factor farther than this from the identity (any entry) counts as stretch, as in
UsdSkel's dual-quaternion skinning."""


def quat_rotate(q, v):
    """Rotate v by unit quaternion q = (x, y, z, w): v + 2w (r x v) + 2 r x (r x v)."""
    r = np.asarray(q[:3], float)
    w = float(q[3])
    v = np.asarray(v, float)
    return v + 2.0 * w * np.cross(r, v) + 2.0 * np.cross(r, np.cross(r, v))


def qmul(a, b):
    """Hamilton product a * b of quaternions (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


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


def axis_angle_quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([np.sin(angle / 2) * axis, [np.cos(angle / 2)]])


def polar_factors(row_matrix3):
    """(rotation U, stretch P) of one row-vector 3x3 matrix M = P U (``scipy.linalg.polar``, left side),
    a reflection folded into P so that U is a proper rotation."""
    rotation, stretch = polar(np.asarray(row_matrix3, float), side="left")
    if np.linalg.det(rotation) < 0:
        rotation, stretch = -rotation, -stretch
    return rotation, stretch


def rotation_quat(row_matrix3):
    """Unit quaternion (x, y, z, w), w >= 0, of the rotation polar factor of a row-vector 3x3 matrix."""
    rotation, _ = polar_factors(row_matrix3)
    return Rotation.from_matrix(rotation.T).as_quat(canonical=True)  # scipy takes column-vector matrices


def skinning_matrices(joint_bind, joint_skel):
    """inv(bind_j) * skel_j per joint (row-vector), one matrix at a time."""
    return np.array([np.linalg.inv(bind) @ skel for bind, skel in zip(joint_bind, joint_skel, strict=True)])


def pose_bone_ends(bone_joint, bone_child, bone_rest_tail, joint_bind, joint_skel):
    """Per bone, (posed head, posed tail, rotation quaternion): the head is the driving joint's posed
    position; the tail the child joint's, or for a leaf bone the rest tail moved by the driving joint's
    skinning matrix; the rotation that of the driving joint's skinning matrix."""
    skinning = skinning_matrices(joint_bind, joint_skel)
    count = len(bone_joint)
    head, tail, rotation = np.zeros((count, 3)), np.zeros((count, 3)), np.zeros((count, 4))
    for b in range(count):
        joint, child = bone_joint[b], bone_child[b]
        m = skinning[joint]
        head[b] = joint_skel[joint, 3, :3]
        tail[b] = joint_skel[child, 3, :3] if child >= 0 else np.asarray(bone_rest_tail[b], float) @ m[:3, :3] + m[3, :3]
        rotation[b] = rotation_quat(m[:3, :3])
    return head, tail, rotation


def joint_dual_quaternions(skinning):
    """Per joint, UsdSkel's dual-quaternion skinning inputs from its skinning matrix (row-vector, see
    :func:`skinning_matrices`): M = [P U; T] gives the unit dual quaternion (real q of U, dual
    0.5 (T, 0) q) and P, returned as (real (n, 4), dual (n, 4), stretch as column-vector (n, 3, 3)
    matrices, whether any stretch is not the identity)."""
    count = len(skinning)
    real, dual, stretch = np.zeros((count, 4)), np.zeros((count, 4)), np.zeros((count, 3, 3))
    for j, m in enumerate(skinning):
        _, p = polar_factors(m[:3, :3])
        real[j] = rotation_quat(m[:3, :3])
        dual[j] = 0.5 * qmul(np.array([*m[3, :3], 0.0]), real[j])
        stretch[j] = p.T
    has_stretch = bool(np.any(np.abs(stretch - np.eye(3)) > STRETCH_TOLERANCE))
    return real, dual, stretch, has_stretch


def joint_frames(skeleton, joint_skel, splits, split_twist, previous=None):
    """Per joint: Q_j, D_j = Q_j Q_parent^-1, and D_j = Sw_j Tw_j, the twist a signed angle about the
    posed parent bone axis (for the joints where ``splits``, see
    :func:`reference_binding.twist_split_joints`).

    Signs of D and Sw follow ``previous`` (a dict from the last frame) when given, else w >= 0; the twist
    angle is unwrapped (period 4 pi) towards the previous one.
    """
    count = skeleton.joint_count
    skinning = skinning_matrices(skeleton.joint_bind, joint_skel)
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
    return {"rotation": rotation, "relative": relative, "swing": swing, "twist_angle": twist_angle}
