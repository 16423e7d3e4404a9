"""Surface edit layers (SKETCH.md 6.6): per-vertex offsets stored in each vertex's deformation frame and
added to the deformer's output, and the frames of the weight-based deformers.

``first_edit`` / ``first`` offset the thread index (a CPU launch split over threads, see
``warpdeform.device.RangeLaunch``). ``apply_surface_edits_kernel`` adds ``weight * L (R_v delta_v)`` to the posed points of one edit's
vertices, where R_v is the vertex's frame rotation (skeleton space) and L the linear part of the
deformer's ``output_transform`` (skeleton space -> mesh space, column-vector mat44). An edit lists each
vertex once, so every thread writes its own point; edits are launched one after another, in order.

The frame of a weight-based deformer is a blend of its joints' rotations, without their scale/shear:
for LBS the normalised weighted sum of the joints' rotation quaternions (``pose_joint_rotation_kernel``:
the polar rotation of each joint's 3x3 skinning matrix, once per joint and frame), signs aligned to the
vertex's largest-weight joint as UsdSkel's DQS aligns them (``lbs_vertex_rotation``); for DQS the
normalised real part of its dual-quaternion blend (``dqs_vertex_rotation``); the kernels that write
or apply them come from :func:`make_weighted_frame_kernels`. The LBS frame blends
quaternions rather than taking the polar rotation of each vertex's blended matrix: the same rotation for
a vertex of one joint, within a fraction of a degree of it elsewhere, at a fifth of the cost (a Newton
polar iteration per vertex cost 0.7x the LBS itself).
"""

import functools

import warp as wp

from warpdeform.kernels.deform.skinning import dqs_pivot_joint
from warpdeform.kernels.math import FloatQuat

wp.set_module_options({"enable_backward": False})


@wp.kernel
def apply_surface_edits_kernel(
    first_edit: int,
    edit_vertex: wp.array[wp.int32],
    edit_offset: wp.array[wp.vec3],
    weight: float,
    vertex_rotation: wp.array[wp.quat],
    output_transform: wp.mat44,
    # outputs
    points: wp.array[wp.vec3],
):
    k = first_edit + wp.tid()
    v = edit_vertex[k]
    turned = wp.quat_rotate(vertex_rotation[v], edit_offset[k])
    points[v] = points[v] + weight * wp.transform_vector(output_transform, turned)


POLAR_ITERATIONS = 16
"""Most Newton steps of the LBS polar rotation (well-conditioned blends converge in 4-6)."""

POLAR_STEP = 1.0e-5
"""A Newton step whose largest entry change is below this ends the iteration: the error left after it is
about its square (quadratic convergence), below float32 resolution; a float32 threshold near 1e-7 would
never be met (the steps stall at rounding) and run every iteration."""


@wp.func
def polar_rotation(blend: wp.mat33) -> wp.mat33:
    """The rotation factor R of blend = R P (P symmetric positive definite).

    Newton iteration X <- (X + X^-T) / 2 (quadratic; a skinning blend is close to a rotation, so 3-6
    steps), far cheaper than ``wp.svd3``; a blend with det <= 0 (degenerate, or a mirroring joint) takes the SVD route, with
    U's last column flipped when U V^T is a reflection.
    """
    det = wp.determinant(blend)
    if det > 1.0e-12:
        x = blend
        for _ in range(POLAR_ITERATIONS):
            nx = 0.5 * (x + wp.transpose(wp.inverse(x)))
            change = float(0.0)
            for row in range(3):
                for col in range(3):
                    change = wp.max(change, wp.abs(nx[row, col] - x[row, col]))
            x = nx
            if change < POLAR_STEP:
                break
        return x
    u = wp.mat33()
    s = wp.vec3()
    v = wp.mat33()
    wp.svd3(blend, u, s, v)
    rotation = u * wp.transpose(v)
    if wp.determinant(rotation) < 0.0:
        u = wp.mat33(u[0, 0], u[0, 1], -u[0, 2], u[1, 0], u[1, 1], -u[1, 2], u[2, 0], u[2, 1], -u[2, 2])
        rotation = u * wp.transpose(v)
    return rotation


@wp.kernel
def pose_joint_rotation_kernel(
    joint_matrix: wp.array[wp.mat44],
    # outputs
    joint_rotation: wp.array[wp.quat],
):
    # joint_matrix holds the skinning transforms as skin_lbs_kernel reads them (column-vector mat44).
    j = wp.tid()
    m = joint_matrix[j]
    linear = wp.mat33(m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2])
    joint_rotation[j] = wp.normalize(wp.quat_from_matrix(polar_rotation(linear)))


@wp.func
def lbs_vertex_rotation(
    influence_joint: wp.array2d[wp.int32],
    influence_weight: wp.array2d[float],
    joint_rotation: wp.array[wp.quat],
    i: int,
) -> wp.quat:
    """Vertex ``i``'s LBS frame (module docstring); the identity without influences (such a vertex
    stays at the origin)."""
    pivot = dqs_pivot_joint(influence_joint, influence_weight, i)
    rotation = wp.quat_identity()
    if pivot >= 0:
        pivot_rotation = joint_rotation[pivot]
        blend = wp.quat(0.0, 0.0, 0.0, 0.0)
        for k in range(influence_joint.shape[1]):
            w = influence_weight[i, k]
            if w != 0.0:
                q = joint_rotation[influence_joint[i, k]]
                if wp.dot(q, pivot_rotation) < 0.0:
                    w = -w
                blend += w * q
        length = wp.length(blend)
        if length > 1.0e-12:
            rotation = blend / length
    return rotation


@wp.func
def dqs_vertex_rotation(
    influence_joint: wp.array2d[wp.int32],
    influence_weight: wp.array2d[float],
    joint_real: wp.array(dtype=FloatQuat),
    i: int,
) -> wp.quat:
    """Vertex ``i``'s DQS frame: the real part of skin_dqs_kernel's blend, in its float64 and with its
    pivot sign alignment, normalised (the identity where it vanishes)."""
    influence_count = influence_joint.shape[1]
    pivot = dqs_pivot_joint(influence_joint, influence_weight, i)
    zero = wp.float64(0.0)
    pivot_real = wp.quatd(zero, zero, zero, zero)
    if pivot >= 0:
        pivot_real = wp.quatd(joint_real[pivot])
    real_sum = wp.quatd(zero, zero, zero, zero)
    for k in range(influence_count):
        w = influence_weight[i, k]
        if w != 0.0:
            real = wp.quatd(joint_real[influence_joint[i, k]])
            if wp.dot(real, pivot_real) < zero:
                w = -w
            real_sum += wp.float64(w) * real
    rotation = wp.quat_identity()
    real_length = wp.length(real_sum)
    if real_length >= wp.float64(1.0e-10):
        rotation = wp.quat(real_sum / real_length)
    return rotation


@functools.cache
def make_weighted_frame_kernels(method: str):
    """The two kernels of a weight-based deformer's edit frames, ``method`` ``"lbs"`` or ``"dqs"``
    (module docstring): ``weighted_vertex_rotation_kernel`` writes the frames of listed vertices;
    ``apply_weighted_surface_edits_kernel`` is ``apply_surface_edits_kernel`` with the frame blended in
    place (one pass over an edit's vertices instead of a frame pass and an apply pass: the frame costs
    about what the apply does). ``joints``: the LBS joints' rotations (wp.quat) or the DQS real parts
    (FloatQuat, as the DQS deformer keeps them). Cached: each is built once."""
    lbs = method == "lbs"

    @wp.kernel(module="unique", enable_backward=False)
    def weighted_vertex_rotation_kernel(
        first: int,
        vertex_ids: wp.array[wp.int32],
        influence_joint: wp.array2d[wp.int32],
        influence_weight: wp.array2d[float],
        joints: wp.array(dtype=FloatQuat),
        # outputs
        vertex_rotation: wp.array[wp.quat],
    ):
        i = vertex_ids[first + wp.tid()]
        if wp.static(lbs):
            vertex_rotation[i] = lbs_vertex_rotation(influence_joint, influence_weight, joints, i)
        else:
            vertex_rotation[i] = dqs_vertex_rotation(influence_joint, influence_weight, joints, i)

    @wp.kernel(module="unique", enable_backward=False)
    def apply_weighted_surface_edits_kernel(
        first_edit: int,
        edit_vertex: wp.array[wp.int32],
        edit_offset: wp.array[wp.vec3],
        weight: float,
        influence_joint: wp.array2d[wp.int32],
        influence_weight: wp.array2d[float],
        joints: wp.array(dtype=FloatQuat),
        output_transform: wp.mat44,
        # outputs
        points: wp.array[wp.vec3],
    ):
        k = first_edit + wp.tid()
        v = edit_vertex[k]
        rotation = wp.quat_identity()
        if wp.static(lbs):
            rotation = lbs_vertex_rotation(influence_joint, influence_weight, joints, v)
        else:
            rotation = dqs_vertex_rotation(influence_joint, influence_weight, joints, v)
        turned = wp.quat_rotate(rotation, edit_offset[k])
        points[v] = points[v] + weight * wp.transform_vector(output_transform, turned)

    return weighted_vertex_rotation_kernel, apply_weighted_surface_edits_kernel
