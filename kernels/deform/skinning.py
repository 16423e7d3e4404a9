"""Per-frame weight-based skinning kernels: linear blend (``UsdSkel.SkinPointsLBS``) and dual quaternion
(UsdSkel's dualQuaternion method), the baselines attachment deformation is measured against.

Both read rest points in skeleton space and write points in the mesh's own space through the frame's
``frame_output_transform`` (skeleton space -> mesh space, column-vector mat44), for a block of
``frame_count`` frames (one thread per vertex loops over them): frame f's joints are entries
``f * joint_stride`` onwards of the joint arrays and its points entries ``f * vertex_count`` onwards of
``vertex_out``. ``first_vertex``
offsets the vertex index so that a CPU launch can be split over several threads on disjoint vertex ranges.
"""

import warp as wp

from warpdeform.kernels.math import FloatQuat, dual_quat_translation

wp.set_module_options({"enable_backward": False})


@wp.kernel
def skin_lbs_kernel(
    first_vertex: int,
    frame_count: int,
    vertex_rest: wp.array[wp.vec3],
    influence_joint: wp.array2d[wp.int32],
    influence_weight: wp.array2d[float],
    joint_matrix: wp.array[wp.mat44],
    joint_stride: int,
    frame_output_transform: wp.array[wp.mat44],
    # outputs
    vertex_out: wp.array[wp.vec3],
):
    # Same sum as UsdSkelSkinPointsLBS: zero weights are skipped, weights are not renormalised.
    i = first_vertex + wp.tid()
    rest = vertex_rest[i]
    for f in range(frame_count):
        row = f * joint_stride
        posed = wp.vec3(0.0, 0.0, 0.0)
        for k in range(influence_joint.shape[1]):
            w = influence_weight[i, k]
            if w != 0.0:
                posed += w * wp.transform_point(joint_matrix[row + influence_joint[i, k]], rest)
        vertex_out[f * vertex_rest.shape[0] + i] = wp.transform_point(frame_output_transform[f], posed)


@wp.func
def dqs_pivot_joint(influence_joint: wp.array2d[wp.int32], influence_weight: wp.array2d[float], i: int) -> int:
    """The joint of vertex ``i``'s largest weight (the first on ties; -1 without influences): the pivot
    UsdSkel's DQS aligns every dual quaternion's sign to."""
    pivot = int(-1)
    pivot_weight = float(-1.0)
    for k in range(influence_joint.shape[1]):
        w = influence_weight[i, k]
        if pivot < 0 or pivot_weight < w:
            pivot_weight = w
            pivot = influence_joint[i, k]
    return pivot


@wp.kernel
def skin_dqs_kernel(
    first_vertex: int,
    frame_count: int,
    vertex_rest: wp.array[wp.vec3],
    influence_joint: wp.array2d[wp.int32],
    influence_weight: wp.array2d[float],
    joint_real: wp.array(dtype=FloatQuat),
    joint_dual: wp.array(dtype=FloatQuat),
    joint_stretch: wp.array[wp.mat33],
    any_stretch: wp.array[wp.int32],
    joint_stride: int,
    frame_output_transform: wp.array[wp.mat44],
    # outputs
    vertex_out: wp.array[wp.vec3],
):
    # UsdSkel's _SkinPointsDQS (usdSkel/utils.cpp), in its precisions: when any joint's scale matrix is not
    # the identity, the scale/shear matrices are blended linearly first (float32, the weights as authored);
    # rotation and translation are blended as dual quaternions in float64, signs aligned to the
    # largest-weight (pivot) joint, normalised by the real part's length (identity below 1e-10).
    # joint_real / joint_dual: wp.quatd (as pose_dual_quaternion_kernel writes them) or wp.quat, widened.
    # any_stretch: one flag per frame. The pivot depends on the weights only: found once for the frames.
    i = first_vertex + wp.tid()
    rest = vertex_rest[i]
    influence_count = influence_joint.shape[1]
    pivot = dqs_pivot_joint(influence_joint, influence_weight, i)
    zero = wp.float64(0.0)
    for f in range(frame_count):
        row = f * joint_stride
        stretching = any_stretch[f] != 0
        pivot_real = wp.quatd(zero, zero, zero, zero)
        if pivot >= 0:
            pivot_real = wp.quatd(joint_real[row + pivot])

        real_sum = wp.quatd(zero, zero, zero, zero)
        dual_sum = wp.quatd(zero, zero, zero, zero)
        stretched = wp.vec3(0.0, 0.0, 0.0)
        for k in range(influence_count):
            w = influence_weight[i, k]
            if w != 0.0:
                j = row + influence_joint[i, k]
                if stretching:
                    stretched += w * (joint_stretch[j] * rest)
                real = wp.quatd(joint_real[j])
                if wp.dot(real, pivot_real) < zero:
                    w = -w
                real_sum += wp.float64(w) * real
                dual_sum += wp.float64(w) * wp.quatd(joint_dual[j])
        if not stretching:
            stretched = rest

        real_length = wp.length(real_sum)
        posed = stretched
        if real_length >= wp.float64(1.0e-10):
            real = real_sum / real_length
            dual = dual_sum / real_length
            posed = wp.vec3(wp.quat_rotate(real, wp.vec3d(stretched)) + dual_quat_translation(real, dual))
        vertex_out[f * vertex_rest.shape[0] + i] = wp.transform_point(frame_output_transform[f], posed)
