"""Per-frame posing kernels: joint rotations (with their joint-relative, swing and twist parts), bone
ends and rotations for attachment deformation, and joint dual quaternions for DQS.

Inputs are column-vector joint-to-skeleton transforms at the pose and inverse bind transforms; the
skinning transform of joint j is M_j = S_j * inv(B_j) (column vectors; USD's row-vector inv(B) * S).
Host references: ``warpdeform.rig.pose_bones``, ``warpdeform.rig.pose_joint_rotations`` and
``warpdeform.rig.dual_quaternion_pose``.
"""

import warp as wp

from warpdeform.kernels.math import (
    FloatMat44,
    FloatQuat,
    align_sign,
    axis_half_angle,
    polar_rotation,
    polar_rotation64,
    translation_of,
    upper_left,
    upper_left64,
)

wp.set_module_options({"enable_backward": False})


@wp.kernel
def pose_dual_quaternion_kernel(
    joint_skel: wp.array(dtype=FloatMat44),
    joint_bind_inverse: wp.array(dtype=FloatMat44),
    joint_mesh: wp.array[wp.int32],
    mesh_count: int,
    stretch_tolerance: float,
    # outputs
    joint_real_out: wp.array(dtype=FloatQuat),
    joint_dual_out: wp.array(dtype=FloatQuat),
    joint_stretch_out: wp.array[wp.mat33],
    any_stretch_out: wp.array[wp.int32],
):
    # As UsdSkel's _ConvertToDualQuaternions (usdSkel/utils.cpp): GfMatrix4d::Factor splits the skinning
    # transform's 3x3 as M3 = U P (column vectors): U the orthogonal polar factor, P = U^T M3 = sqrt(M3^T M3)
    # the scale/shear (a reflection's sign stays in P). (U, T) becomes a unit dual quaternion; P is blended
    # linearly per point before it (skin_dqs_kernel). Computed in float64 like UsdSkel (joint inputs
    # wp.mat44d, or wp.mat44 widened); real/dual are written in their arrays' precision (wp.quatd for the
    # deformer), P in float32 as UsdSkel's GfMatrix3f. A singular M3 (|det| < 1e-10, where Factor fails)
    # gets UsdSkel's zero dual quaternion and identity scale. A 2-D launch over (frames, joints): frame f's
    # joint j is entry f * slot_count + j (slot_count = len(joint_bind_inverse)). The joints may be several
    # meshes' (a bake's group, joint j of mesh joint_mesh[j]): any_stretch_out holds one flag per frame and
    # mesh, entry f * mesh_count + mesh, since UsdSkel decides the scale blend per mesh.
    f, joint = wp.tid()
    j = f * joint_bind_inverse.shape[0] + joint
    skinning = wp.mat44d(joint_skel[j]) * wp.mat44d(joint_bind_inverse[joint])
    linear = upper_left64(skinning)
    zero = wp.float64(0.0)
    if wp.abs(wp.determinant(linear)) < wp.float64(1.0e-10):
        joint_real_out[j] = joint_real_out.dtype(wp.quatd(zero, zero, zero, zero))
        joint_dual_out[j] = joint_dual_out.dtype(wp.quatd(zero, zero, zero, zero))
        joint_stretch_out[j] = wp.identity(n=3, dtype=float)
        return
    rotation = polar_rotation64(linear)
    stretch = wp.mat33(wp.transpose(rotation) * linear)
    real = wp.quat_from_matrix(rotation)
    translation = wp.quatd(skinning[0, 3], skinning[1, 3], skinning[2, 3], zero)
    joint_real_out[j] = joint_real_out.dtype(real)
    joint_dual_out[j] = joint_dual_out.dtype(wp.float64(0.5) * (translation * real))
    joint_stretch_out[j] = stretch
    # UsdSkel's !GfIsClose(jointScale, identity, 1e-6) on the float32 scale matrix, compared in float64:
    # some |P - I| >= the tolerance.
    deviation = wp.float64(0.0)
    for r in range(3):
        for c in range(3):
            target = float(0.0)
            if r == c:
                target = 1.0
            deviation = wp.max(deviation, wp.abs(wp.float64(stretch[r, c]) - wp.float64(target)))
    if deviation >= wp.float64(stretch_tolerance):
        wp.atomic_max(any_stretch_out, f * mesh_count + joint_mesh[joint], 1)


@wp.func
def joint_rotation(joint_skel: wp.array[wp.mat44], joint_bind_inverse: wp.array[wp.mat44], row: int, j: int) -> wp.quat:
    """Joint j's rotation in the frame whose joints start at entry ``row`` of ``joint_skel``."""
    return wp.quat_from_matrix(polar_rotation(upper_left(joint_skel[row + j] * joint_bind_inverse[j])))


@wp.func
def keep_turning(q: wp.quat, previous: wp.quat) -> wp.quat:
    """A full turn (vector part ~0, w < 0) keeps last frame's axis, so its fractions stay defined."""
    v = wp.vec3(q[0], q[1], q[2])
    if q[3] < 0.0 and wp.length(v) < 1.0e-6:
        axis = wp.vec3(previous[0], previous[1], previous[2])
        if wp.length(axis) > 0.0:
            v = 1.0e-6 * wp.normalize(axis)
            return wp.normalize(wp.quat(v[0], v[1], v[2], q[3]))
    return q


@wp.kernel
def pose_joint_rotations_kernel(
    joint_skel: wp.array[wp.mat44],
    joint_bind_inverse: wp.array[wp.mat44],
    joint_parent: wp.array[wp.int32],
    joint_splits_twist: wp.array[wp.int32],
    split_twist: int,
    coherent: int,
    frame_count: int,
    # state in: last frame's values, read for continuity (the same arrays as the history outputs)
    joint_relative_history_in: wp.array[wp.quat],
    joint_swing_history_in: wp.array[wp.quat],
    joint_twist_angle_history_in: wp.array[float],
    # outputs
    joint_rotation_out: wp.array[wp.quat],
    joint_relative_out: wp.array[wp.quat],
    joint_swing_out: wp.array[wp.quat],
    joint_twist_angle_out: wp.array[float],
    joint_relative_power_out: wp.array[wp.vec4],
    joint_swing_power_out: wp.array[wp.vec4],
    # state out: the last frame's values for the next call (each thread reads and writes only its own joint)
    joint_relative_history_out: wp.array[wp.quat],
    joint_swing_history_out: wp.array[wp.quat],
    joint_twist_angle_history_out: wp.array[float],
):
    # Q_j: the rotation part of joint j's skinning transform (its rest-to-posed frame delta).
    # D_j = Q_j Q_parent^-1 (world frame); split as D_j = Sw_j Tw_j with Tw_j the twist about the posed
    # parent bone's axis (METHOD.md 3.4), kept as a signed angle. Signs follow last frame's (w >= 0 and
    # angles in (-pi, pi] on the first frame) and the twist angle is unwrapped over time, so fractional
    # rotations stay continuous through half and full turns, multi-turn twists included.
    # A block of frame_count frames: frame f's joint j is entry f * joint_count + j of joint_skel and the
    # outputs; the frames run in order in this thread, each continuing from the one before.
    j = wp.tid()
    joint_count = joint_parent.shape[0]
    parent = joint_parent[j]
    identity = wp.quat_identity()
    previous_relative = joint_relative_history_in[j]
    previous_swing = joint_swing_history_in[j]
    previous_angle = joint_twist_angle_history_in[j]
    continuing = coherent
    for f in range(frame_count):
        row = f * joint_count
        rotation = joint_rotation(joint_skel, joint_bind_inverse, row, j)
        joint_rotation_out[row + j] = rotation
        relative = identity
        if parent >= 0:
            relative = rotation * wp.quat_inverse(joint_rotation(joint_skel, joint_bind_inverse, row, parent))
        if continuing != 0:
            relative = keep_turning(align_sign(relative, previous_relative), previous_relative)
        elif relative[3] < 0.0:
            relative = -relative
        swing = relative
        angle = float(0.0)
        if split_twist != 0 and joint_splits_twist[j] != 0:
            axis = translation_of(joint_skel[row + j]) - translation_of(joint_skel[row + parent])
            length = wp.length(axis)
            if length > 0.0:
                axis = axis / length
                along = wp.dot(wp.vec3(relative[0], relative[1], relative[2]), axis)
                if wp.abs(along) > 0.0 or relative[3] != 0.0:
                    angle = 2.0 * wp.atan2(along, relative[3])
                    if continuing != 0:
                        # Unwrap by the quaternion's 4 pi period towards last frame's angle.
                        turns = wp.round((previous_angle - angle) / (4.0 * wp.pi))
                        angle = angle + 4.0 * wp.pi * turns
                    swing = relative * wp.quat_inverse(wp.quat_from_axis_angle(axis, angle))
        if continuing != 0:
            swing = keep_turning(align_sign(swing, previous_swing), previous_swing)
        elif swing[3] < 0.0:
            swing = -swing
        joint_relative_out[row + j] = relative
        joint_swing_out[row + j] = swing
        joint_twist_angle_out[row + j] = angle
        # Axis and half angle, so a vertex raises these to a power with one sine and one cosine.
        joint_relative_power_out[row + j] = axis_half_angle(relative)
        joint_swing_power_out[row + j] = axis_half_angle(swing)
        previous_relative = relative
        previous_swing = swing
        previous_angle = angle
        continuing = 1
    if frame_count > 0:
        joint_relative_history_out[j] = previous_relative
        joint_swing_history_out[j] = previous_swing
        joint_twist_angle_history_out[j] = previous_angle


@wp.kernel
def pose_bone_ends_kernel(
    joint_skel: wp.array[wp.mat44],
    joint_bind_inverse: wp.array[wp.mat44],
    joint_parent: wp.array[wp.int32],
    joint_relative: wp.array[wp.quat],
    bone_joint: wp.array[wp.int32],
    bone_child: wp.array[wp.int32],
    bone_tail_rest: wp.array[wp.vec3],
    # outputs
    bone_head_out: wp.array[wp.vec3],
    bone_tail_out: wp.array[wp.vec3],
    bone_axis_out: wp.array[wp.vec3],
):
    # Pair bones end at the posed joints (so they stretch with the pose); a leaf extension's tail rides
    # on its joint's skinning transform. A point bone's direction is its parent bone's, turned by the
    # joint's relative rotation (joint_relative must be posed first). A 2-D launch over (frames, bones):
    # frame f's joints start at entry f * joint_count, its bones at f * bone_count.
    f, b = wp.tid()
    row = f * joint_parent.shape[0]
    j = bone_joint[b]
    posed = joint_skel[row + j]
    head = translation_of(posed)
    tail = head
    child = bone_child[b]
    if child >= 0:
        tail = translation_of(joint_skel[row + child])
    else:
        tail = wp.transform_point(posed * joint_bind_inverse[j], bone_tail_rest[b])
    out = f * bone_joint.shape[0] + b
    bone_head_out[out] = head
    bone_tail_out[out] = tail
    axis = tail - head
    if wp.length(axis) > 0.0:
        axis = wp.normalize(axis)
    else:
        axis = wp.vec3(1.0, 0.0, 0.0)
        parent = joint_parent[j]
        if parent >= 0:
            incoming = head - translation_of(joint_skel[row + parent])
            if wp.length(incoming) > 0.0:
                axis = wp.normalize(incoming)
        axis = wp.quat_rotate(joint_relative[row + j], axis)
    bone_axis_out[out] = axis
