"""Per-frame posing kernels: bone ends and rotations for attachment deformation, joint dual quaternions.

Inputs are column-vector joint-to-skeleton transforms at the pose and inverse bind transforms; the
skinning transform of joint j is M_j = S_j * inv(B_j) (column vectors; USD's row-vector inv(B) * S).
Host references: ``warpdeform.rig.pose_bones`` and ``warpdeform.rig.dual_quaternion_pose``.
"""

import warp as wp

from warpdeform.kernels.math import polar_rotation, translation_of, upper_left

wp.set_module_options({"enable_backward": False})


@wp.kernel
def pose_bones_kernel(
    joint_skel: wp.array[wp.mat44],
    joint_bind_inverse: wp.array[wp.mat44],
    bone_joint: wp.array[wp.int32],
    bone_child: wp.array[wp.int32],
    bone_tail_rest: wp.array[wp.vec3],
    # outputs
    bone_head_out: wp.array[wp.vec3],
    bone_tail_out: wp.array[wp.vec3],
    bone_rotation_out: wp.array[wp.quat],
):
    # A joint pair ends at the posed joints; a leaf extension's tail rides on its joint's skinning
    # transform; the rotation Q_b is the polar (rotation) factor of the driving joint's skinning transform.
    b = wp.tid()
    j = bone_joint[b]
    posed = joint_skel[j]
    skinning = posed * joint_bind_inverse[j]
    bone_head_out[b] = translation_of(posed)
    child = bone_child[b]
    if child >= 0:
        bone_tail_out[b] = translation_of(joint_skel[child])
    else:
        bone_tail_out[b] = wp.transform_point(skinning, bone_tail_rest[b])
    bone_rotation_out[b] = wp.quat_from_matrix(polar_rotation(upper_left(skinning)))


@wp.kernel
def pose_dual_quaternion_kernel(
    joint_skel: wp.array[wp.mat44],
    joint_bind_inverse: wp.array[wp.mat44],
    stretch_tolerance: float,
    # outputs
    joint_real_out: wp.array[wp.quat],
    joint_dual_out: wp.array[wp.quat],
    joint_stretch_out: wp.array[wp.mat33],
    any_stretch_out: wp.array[wp.int32],
):
    # As UsdSkel's dualQuaternion skinning: M3 = U P (rotation U, stretch P); (U, T) -> unit dual quaternion.
    j = wp.tid()
    skinning = joint_skel[j] * joint_bind_inverse[j]
    linear = upper_left(skinning)
    rotation = polar_rotation(linear)
    stretch = wp.transpose(rotation) * linear
    real = wp.quat_from_matrix(rotation)
    translation = translation_of(skinning)
    joint_real_out[j] = real
    joint_dual_out[j] = 0.5 * (wp.quat(translation[0], translation[1], translation[2], 0.0) * real)
    joint_stretch_out[j] = stretch
    deviation = float(0.0)
    for r in range(3):
        for c in range(3):
            target = float(0.0)
            if r == c:
                target = 1.0
            deviation = wp.max(deviation, wp.abs(stretch[r, c] - target))
    if deviation > stretch_tolerance:
        wp.atomic_max(any_stretch_out, 0, 1)
