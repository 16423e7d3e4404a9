"""Seam relaxation (issue 9 (c)): the per-frame halves of a gradient-domain correction across bone seams.

A *seam edge* joins two vertices bound to different bones. Its target is its rest vector d (skeleton
space) turned by the mean of its two ends' attachment frames and mapped to mesh space,
L (R_i d + R_k d) / 2; its mismatch is that target minus the deformed edge p_i - p_k. The host solves
the weighted Laplacian of the free vertices for the correction whose right-hand side is each free
vertex's *divergence*, the weighted sum of its seam edges' mismatches (``warpdeform.deform.seams``).

``gather_seam_divergence_kernel`` computes that divergence per free seam vertex from a CSR list of its
seam edges, each thread summing its own list (deterministic, no atomics);
``add_vertex_offsets_kernel`` adds the solved correction to the listed vertices. ``first_row`` /
``first_vertex`` offset the thread index (a CPU launch split over threads, see
``warpdeform.device.RangeLaunch``).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def gather_seam_divergence_kernel(
    first_row: int,
    seam_vertex: wp.array[wp.int32],
    seam_start: wp.array[wp.int32],
    seam_other: wp.array[wp.int32],
    seam_weight: wp.array[float],
    rest_point: wp.array[wp.vec3],
    vertex_rotation: wp.array[wp.quat],
    points: wp.array[wp.vec3],
    output_transform: wp.mat44,
    # outputs
    divergence: wp.array[wp.vec3],
):
    row = first_row + wp.tid()
    i = seam_vertex[row]
    rotation_i = vertex_rotation[i]
    total = wp.vec3()
    for e in range(seam_start[row], seam_start[row + 1]):
        k = seam_other[e]
        rest_edge = rest_point[i] - rest_point[k]
        turned = 0.5 * (wp.quat_rotate(rotation_i, rest_edge) + wp.quat_rotate(vertex_rotation[k], rest_edge))
        target = wp.transform_vector(output_transform, turned)
        total += seam_weight[e] * (target - (points[i] - points[k]))
    divergence[row] = total


@wp.kernel
def add_vertex_offsets_kernel(
    first_vertex: int,
    vertex_ids: wp.array[wp.int32],
    vertex_offset: wp.array[wp.vec3],
    # outputs
    points: wp.array[wp.vec3],
):
    k = first_vertex + wp.tid()
    v = vertex_ids[k]
    points[v] = points[v] + vertex_offset[k]
