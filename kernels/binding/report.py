"""Binding-quality metrics per mesh edge (METHOD.md 5.5): gap ratio, adjacency violation, t flip."""

import warp as wp

from warpdeform.kernels.records import DeviceBones, VertexBinding

wp.set_module_options({"enable_backward": False})


@wp.kernel
def measure_binding_edges_kernel(
    edge_vertex: wp.array[wp.vec2i],
    vertex_position: wp.array[wp.vec3],
    binding: VertexBinding,
    bones: DeviceBones,
    # outputs
    edge_gap: wp.array[float],
    edge_violation: wp.array[wp.int32],
    edge_flip: wp.array[wp.int32],
):
    # METHOD.md 5.5 per edge: gap ratio |a_i - a_j| / |v_i - v_j|; adjacency violation (bones neither equal
    # nor skeleton neighbours); t-ordering flip on a shared bone along its axis.
    e = wp.tid()
    i = edge_vertex[e][0]
    j = edge_vertex[e][1]
    span = vertex_position[j] - vertex_position[i]
    length = wp.length(span)
    edge_gap[e] = wp.length(binding.vertex_attach[j] - binding.vertex_attach[i]) / wp.max(length, 1.0e-20)
    bi = binding.vertex_bone[i]
    bj = binding.vertex_bone[j]
    edge_violation[e] = 0
    if bi != bj and bones.bone_adjacent[bi, bj] == 0:
        edge_violation[e] = 1
    edge_flip[e] = 0
    if bi == bj:
        axis = bones.bone_tail[bi] - bones.bone_head[bi]
        axis_length = wp.length(axis)
        if axis_length > 0.0:
            along = wp.dot(span, axis / axis_length)
            dt = binding.vertex_t[j] - binding.vertex_t[i]
            if wp.abs(along) > 0.5 * length and dt * along < 0.0:
                edge_flip[e] = 1
