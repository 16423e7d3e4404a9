"""Per-frame weight-based skinning kernels: linear blend (``UsdSkel.SkinPointsLBS``) and dual quaternion
(UsdSkel's dualQuaternion method), the baselines attachment deformation is measured against.

Both read rest points in skeleton space and write points in the mesh's own space through the frame's
``frame_output_transform`` (skeleton space -> mesh space, column-vector mat44). They run as 2-D launches
over (frames, vertices) of a block of frames (the ``make_*`` factories also build a one-frame, 1-D form): frame f's joints are entries ``f * joint_stride`` onwards
of the joint arrays and its points entries ``f * vertex_count`` onwards of ``vertex_out``. ``first_vertex``
offsets the vertex index so that a CPU launch can be split over several threads on disjoint vertex ranges.
"""

import functools

import warp as wp

from warpdeform.kernels.math import FloatQuat, dual_quat_translation

wp.set_module_options({"enable_backward": False})


@functools.cache
def make_skin_lbs_kernel(block: bool, grouped: bool = False):
    """``skin_lbs_kernel`` for a block of frames (``block``: a 2-D launch over (frames, elements)) or for
    one frame (frame 0, a 1-D launch, without the 2-D index's cost); ``grouped`` (block form only): the
    vertices of a group of meshes, each moved by its own mesh's transform (``vertex_mesh``, ``mesh_count``;
    one mesh's kernel ignores them and reads no per-vertex mesh)."""

    @wp.kernel(module="unique", enable_backward=False)
    def skin_lbs_kernel(
        first_vertex: int,
        vertex_rest: wp.array[wp.vec3],
        influence_joint: wp.array2d[wp.int32],
        influence_weight: wp.array2d[float],
        joint_matrix: wp.array[wp.mat44],
        joint_stride: int,
        vertex_mesh: wp.array[wp.int32],
        mesh_count: int,
        frame_output_transform: wp.array[wp.mat44],
        output_transform: wp.mat44,
        # outputs
        vertex_out: wp.array[wp.vec3],
    ):
        # Same sum as UsdSkelSkinPointsLBS: zero weights are skipped, weights are not renormalised.
        if wp.static(block):
            f, vertex = wp.tid()
            if wp.static(grouped):
                to_mesh = frame_output_transform[f * mesh_count + vertex_mesh[first_vertex + vertex]]
            else:
                to_mesh = frame_output_transform[f]
        else:  # one frame: the transform as a launch parameter, as in attach's kernel
            vertex = wp.tid()
            f = 0
            to_mesh = output_transform
        i = first_vertex + vertex
        row = f * joint_stride
        rest = vertex_rest[i]
        posed = wp.vec3(0.0, 0.0, 0.0)
        for k in range(influence_joint.shape[1]):
            w = influence_weight[i, k]
            if w != 0.0:
                posed += w * wp.transform_point(joint_matrix[row + influence_joint[i, k]], rest)
        vertex_out[f * vertex_rest.shape[0] + i] = wp.transform_point(to_mesh, posed)

    return skin_lbs_kernel


skin_lbs_kernel = make_skin_lbs_kernel(True)
"""The block form (2-D launches)."""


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


@functools.cache
def make_skin_dqs_kernel(block: bool, grouped: bool = False):
    """``skin_dqs_kernel`` for a block of frames (``block``: a 2-D launch over (frames, elements)) or for
    one frame (frame 0, a 1-D launch, without the 2-D index's cost); ``grouped`` (block form only): the
    vertices of a group of meshes, each moved by its own mesh's transform (``vertex_mesh``, ``mesh_count``;
    one mesh's kernel ignores them and reads no per-vertex mesh)."""

    @wp.kernel(module="unique", enable_backward=False)
    def skin_dqs_kernel(
        first_vertex: int,
        vertex_rest: wp.array[wp.vec3],
        influence_joint: wp.array2d[wp.int32],
        influence_weight: wp.array2d[float],
        joint_real: wp.array(dtype=FloatQuat),
        joint_dual: wp.array(dtype=FloatQuat),
        joint_stretch: wp.array[wp.mat33],
        any_stretch: wp.array[wp.int32],
        joint_stride: int,
        vertex_mesh: wp.array[wp.int32],
        mesh_count: int,
        frame_output_transform: wp.array[wp.mat44],
        output_transform: wp.mat44,
        # outputs
        vertex_out: wp.array[wp.vec3],
    ):
        # UsdSkel's _SkinPointsDQS (usdSkel/utils.cpp), in its precisions: when any joint's scale matrix is not
        # the identity, the scale/shear matrices are blended linearly first (float32, the weights as authored);
        # rotation and translation are blended as dual quaternions in float64, signs aligned to the
        # largest-weight (pivot) joint, normalised by the real part's length (identity below 1e-10).
        # joint_real / joint_dual: wp.quatd (as pose_dual_quaternion_kernel writes them) or wp.quat, widened.
        # any_stretch: one flag per frame, or for a group per frame and mesh (UsdSkel decides it per mesh),
        # entry f * mesh_count + mesh.
        if wp.static(block):
            f, vertex = wp.tid()
            if wp.static(grouped):
                to_mesh = frame_output_transform[f * mesh_count + vertex_mesh[first_vertex + vertex]]
            else:
                to_mesh = frame_output_transform[f]
        else:  # one frame: the transform as a launch parameter, as in attach's kernel
            vertex = wp.tid()
            f = 0
            to_mesh = output_transform
        i = first_vertex + vertex
        row = f * joint_stride
        rest = vertex_rest[i]
        influence_count = influence_joint.shape[1]
        if wp.static(grouped):
            stretching = any_stretch[f * mesh_count + vertex_mesh[i]] != 0
        else:
            stretching = any_stretch[f] != 0

        pivot = dqs_pivot_joint(influence_joint, influence_weight, i)
        zero = wp.float64(0.0)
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
        vertex_out[f * vertex_rest.shape[0] + i] = wp.transform_point(to_mesh, posed)

    return skin_dqs_kernel


skin_dqs_kernel = make_skin_dqs_kernel(True)
"""The block form (2-D launches)."""
