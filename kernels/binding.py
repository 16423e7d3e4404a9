"""Attachment binding by closest projection (METHOD.md section 5.1).

For every vertex v and candidate bone b = (head, tail): t_b = clamp((v - head).(tail - head) / l_b^2, 0, 1),
a_b = head + t_b (tail - head), d_b = |v - a_b|. The vertex takes the bone of smallest d_b.

Tie-breaking is deterministic: distances within ``tie_tolerance`` count as equal; among equal distances
the bone the vertex overshoots least along its axis wins (this splits the wedge behind a joint at the
bisector instead of by bone order); remaining ties go to the lowest bone index.
"""

import warp as wp

from warpdeform.kernels.math import closest_t_on_segment, segment_overshoot

wp.set_module_options({"enable_backward": False})


@wp.kernel
def project_closest_bone_kernel(
    first_vertex: int,
    vertex_position: wp.array[wp.vec3],
    bone_head: wp.array[wp.vec3],
    bone_tail: wp.array[wp.vec3],
    bone_candidate: wp.array[wp.int32],
    tie_tolerance: float,
    # outputs
    vertex_bone: wp.array[wp.int32],
    vertex_t: wp.array[float],
    vertex_offset: wp.array[wp.vec3],
):
    i = first_vertex + wp.tid()
    v = vertex_position[i]
    best_bone = int(-1)
    best_distance = float(0.0)
    best_overshoot = float(0.0)
    best_t = float(0.0)
    best_attach = wp.vec3(0.0, 0.0, 0.0)
    for b in range(bone_head.shape[0]):
        if bone_candidate[b] != 0:
            head = bone_head[b]
            tail = bone_tail[b]
            t = closest_t_on_segment(v, head, tail)
            attach = head + t * (tail - head)
            distance = wp.length(v - attach)
            overshoot = segment_overshoot(v, head, tail)
            better = False
            if best_bone < 0:
                better = True
            elif distance < best_distance - tie_tolerance:
                better = True
            elif distance <= best_distance + tie_tolerance:
                if overshoot < best_overshoot - tie_tolerance:
                    better = True
            if better:
                best_bone = b
                best_distance = distance
                best_overshoot = overshoot
                best_t = t
                best_attach = attach
    vertex_bone[i] = best_bone
    vertex_t[i] = best_t
    vertex_offset[i] = v - best_attach
