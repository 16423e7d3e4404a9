"""Binding-quality metrics (METHOD.md 5.5): per mesh edge, gap ratio, adjacency violation and t flip;
per vertex, the flags of a doubtful binding (issue 9 item 4)."""

import warp as wp

from warpdeform.kernels.binding.envelope import envelope_radius
from warpdeform.kernels.math import closest_t_on_segment, distance_to_segment, segment_overshoot
from warpdeform.kernels.records import DeviceBones, MeshAdjacency, VertexBinding

wp.set_module_options({"enable_backward": False})

DOUBTFUL_CLAMPED = wp.constant(1)
"""Flag bit: t clamped at an inner end of the bone (a joint that another candidate bone continues)."""
DOUBTFUL_RUNNER_UP = wp.constant(2)
"""Flag bit: a candidate bone not adjacent to the bound one scores nearly as well (envelope score)."""
DOUBTFUL_NEIGHBOUR = wp.constant(4)
"""Flag bit: a mesh neighbour is bound to a bone neither equal nor adjacent (a violation endpoint)."""
DOUBTFUL_SEAM = wp.constant(8)
"""Flag bit: the vertex or a mesh neighbour lies in a joint's smoothing zone and the other is bound to a
bone that joint does not touch (a seam the joint's blend cannot cross: the edge tears when it turns)."""
INNER_HEAD = wp.constant(1)
"""``bone_inner_end`` bit: another candidate bone ends at the bone's head joint."""
INNER_TAIL = wp.constant(2)
"""``bone_inner_end`` bit: another candidate bone starts at the bone's tail joint."""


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


@wp.func
def smoothing_zone_joint(bones: DeviceBones, joint_parent_bone: wp.array[wp.int32], b: int, t: float, tail: int) -> int:
    """The joint at bone ``b``'s head (``tail`` 0) or tail (1) whose smoothing zone holds an attachment at
    ``t`` (rho+ / rho- of the bone, as the deformer reads them; a head joint without a parent bone
    blends nothing), or -1."""
    if tail == 0:
        j = bones.bone_joint[b]
        if joint_parent_bone[j] >= 0 and t < bones.bone_rho_plus[b]:
            return j
        return -1
    c = bones.bone_child[b]
    if c >= 0 and 1.0 - t < bones.bone_rho_minus[b]:
        return c
    return -1


@wp.func
def bone_touches_joint(bones: DeviceBones, b: int, j: int) -> int:
    """1 when joint ``j`` is bone ``b``'s head or tail joint."""
    if bones.bone_joint[b] == j or bones.bone_child[b] == j:
        return 1
    return 0


@wp.kernel
def flag_doubtful_vertices_kernel(
    vertex_position: wp.array[wp.vec3],
    mesh: MeshAdjacency,
    binding: VertexBinding,
    bones: DeviceBones,
    bone_inner_end: wp.array[wp.int32],
    joint_parent_bone: wp.array[wp.int32],
    clamp_overshoot: float,
    runner_up_margin: float,
    # outputs
    vertex_flags: wp.array[wp.int32],
):
    # Per vertex, the bits of a doubtful binding: (1) t clamped at an inner end of its bone and the vertex
    # past that end by more than clamp_overshoot |v - a| along the axis; (2) a candidate bone not adjacent
    # to the bound one whose envelope score d - r(t) (bones.bone_radius, 0: plain distance) is within
    # runner_up_margin |v - a| of the bound bone's, or better; (3) a neighbour on a non-adjacent bone;
    # (4) a seam: the vertex, or a neighbour, is attached inside a joint's smoothing zone (the bones'
    # rho+ / rho-) and the other's bone does not touch that joint.
    i = wp.tid()
    b = binding.vertex_bone[i]
    flags = int(0)
    if b >= 0:
        v = vertex_position[i]
        head = bones.bone_rest_head[b]
        tail = bones.bone_rest_tail[b]
        bound = wp.length(v - binding.vertex_attach[i])
        t = binding.vertex_t[i]
        inner = bone_inner_end[b]
        at_inner_head = t <= 0.0 and (inner & INNER_HEAD) != 0
        at_inner_tail = t >= 1.0 and (inner & INNER_TAIL) != 0
        if (at_inner_head or at_inner_tail) and segment_overshoot(v, head, tail) > clamp_overshoot * bound:
            flags = flags | DOUBTFUL_CLAMPED
        reach = bound - envelope_radius(bones.bone_radius, bones.bone_open_end, b, t) + runner_up_margin * bound
        for c in range(bones.bone_candidate.shape[0]):
            if bones.bone_candidate[c] != 0 and bones.bone_adjacent[b, c] == 0:
                c_head = bones.bone_rest_head[c]
                c_tail = bones.bone_rest_tail[c]
                c_t = closest_t_on_segment(v, c_head, c_tail)
                score = distance_to_segment(v, c_head, c_tail) - envelope_radius(bones.bone_radius, bones.bone_open_end, c, c_t)
                if score <= reach:
                    flags = flags | DOUBTFUL_RUNNER_UP
        own_head = smoothing_zone_joint(bones, joint_parent_bone, b, t, 0)
        own_tail = smoothing_zone_joint(bones, joint_parent_bone, b, t, 1)
        for k in range(mesh.neighbour_start[i], mesh.neighbour_start[i + 1]):
            n = mesh.neighbour[k]
            other = binding.vertex_bone[n]
            if other >= 0 and bones.bone_adjacent[b, other] == 0:
                flags = flags | DOUBTFUL_NEIGHBOUR
            if other >= 0:
                seam = False
                if own_head >= 0 and bone_touches_joint(bones, other, own_head) == 0:
                    seam = True
                if own_tail >= 0 and bone_touches_joint(bones, other, own_tail) == 0:
                    seam = True
                their_head = smoothing_zone_joint(bones, joint_parent_bone, other, binding.vertex_t[n], 0)
                their_tail = smoothing_zone_joint(bones, joint_parent_bone, other, binding.vertex_t[n], 1)
                if their_head >= 0 and bone_touches_joint(bones, b, their_head) == 0:
                    seam = True
                if their_tail >= 0 and bone_touches_joint(bones, b, their_tail) == 0:
                    seam = True
                if seam:
                    flags = flags | DOUBTFUL_SEAM
    vertex_flags[i] = flags
