"""Refinement of a binding over mesh adjacency (METHOD.md 5.3): B1's Laplacian smoothing of the
attachment field and its reprojection onto the candidate bones C, and the adjacency repair (propose,
then apply the proposals no neighbour beats)."""

import warp as wp

from warpdeform.kernels.binding.envelope import envelope_score
from warpdeform.kernels.binding.projection import attachment_on_bone
from warpdeform.kernels.binding.visibility import sees_vertex
from warpdeform.kernels.records import DeviceBones, MeshAdjacency, SurfaceQuery, VertexBinding

wp.set_module_options({"enable_backward": False})


@wp.func
def count_violations(
    bone: int,
    i: int,
    vertex_bone: wp.array[wp.int32],
    mesh: MeshAdjacency,
    bones: DeviceBones,
) -> int:
    """How many of vertex i's mesh neighbours would sit on a bone neither equal nor adjacent to ``bone``."""
    count = int(0)
    for k in range(mesh.neighbour_start[i], mesh.neighbour_start[i + 1]):
        if bones.bone_adjacent[bone, vertex_bone[mesh.neighbour[k]]] == 0:
            count += 1
    return count


@wp.func
def count_excess_hops(
    bone: int,
    i: int,
    vertex_bone: wp.array[wp.int32],
    mesh: MeshAdjacency,
    bones: DeviceBones,
) -> int:
    """Over vertex i's mesh neighbours, the skeleton hops beyond one between ``bone`` and theirs (0 when
    every neighbour's bone is this bone or shares a joint with it)."""
    count = int(0)
    for k in range(mesh.neighbour_start[i], mesh.neighbour_start[i + 1]):
        count += wp.max(bones.bone_hops[bone, vertex_bone[mesh.neighbour[k]]] - 1, 0)
    return count


@wp.func
def candidate_bone(
    k: int,
    bone: int,
    i: int,
    vertex_bone: wp.array[wp.int32],
    mesh: MeshAdjacency,
    bones: DeviceBones,
) -> int:
    """The k-th bone of METHOD.md 5.3's candidate set C: the vertex's bone, then its skeleton
    neighbours, then the bones of the vertex's mesh neighbours."""
    count = bones.bone_neighbour_start[bone + 1] - bones.bone_neighbour_start[bone]
    if k == 0:
        return bone
    if k <= count:
        return bones.bone_neighbour[bones.bone_neighbour_start[bone] + k - 1]
    return vertex_bone[mesh.neighbour[mesh.neighbour_start[i] + k - 1 - count]]


@wp.func
def candidate_count(i: int, bone: int, mesh: MeshAdjacency, bones: DeviceBones) -> int:
    """Size of vertex i's candidate set C on ``bone`` (see candidate_bone; repeats included)."""
    return (1 + bones.bone_neighbour_start[bone + 1] - bones.bone_neighbour_start[bone]
            + mesh.neighbour_start[i + 1] - mesh.neighbour_start[i])


@wp.kernel
def smooth_attachments_kernel(
    first_vertex: int,
    attach_in: wp.array[wp.vec3],
    vertex_pinned: wp.array[wp.int32],
    mesh: MeshAdjacency,
    step: float,
    # outputs
    attach_out: wp.array[wp.vec3],
):
    # One uniform Laplacian step of the attachment field, A + step (mean of neighbours - A); pinned
    # vertices hold theirs (they are the boundary values the field relaxes towards).
    i = first_vertex + wp.tid()
    a = attach_in[i]
    start = mesh.neighbour_start[i]
    end = mesh.neighbour_start[i + 1]
    if vertex_pinned[i] == 0 and end > start:
        mean = wp.vec3(0.0, 0.0, 0.0)
        for k in range(start, end):
            mean += attach_in[mesh.neighbour[k]]
        mean = mean / float(end - start)
        a = a + step * (mean - a)
    attach_out[i] = a


@wp.kernel
def reproject_attachments_kernel(
    first_vertex: int,
    surface: SurfaceQuery,
    vertex_position: wp.array[wp.vec3],
    smoothed: wp.array[wp.vec3],
    vertex_pinned: wp.array[wp.int32],
    mesh: MeshAdjacency,
    bones: DeviceBones,
    switch_bones: int,
    epsilon: float,
    current: VertexBinding,
    # outputs
    result: VertexBinding,
    moved_out: wp.array[float],
):
    # METHOD.md 5.3 (B1): the smoothed attachment goes back onto the skeleton, to the nearest bone of the
    # candidate set C that breaks no more skeleton adjacencies with the mesh neighbours than the current
    # bone does, if from there the vertex is visible; otherwise the vertex keeps its attachment (its
    # smoothed value is dropped). Pinned vertices keep theirs.
    i = first_vertex + wp.tid()
    bone = current.vertex_bone[i]
    t = current.vertex_t[i]
    attach = current.vertex_attach[i]
    if vertex_pinned[i] == 0:
        target = smoothed[i]
        allowed = count_violations(bone, i, current.vertex_bone, mesh, bones)
        pick = int(-1)
        pick_distance = float(3.0e38)
        pick_found = wp.vec4(0.0, 0.0, 0.0, 0.0)
        total = 1
        if switch_bones != 0:
            total = candidate_count(i, bone, mesh, bones)
        for k in range(total):
            c = candidate_bone(k, bone, i, current.vertex_bone, mesh, bones)
            if bones.bone_candidate[c] != 0:
                if count_violations(c, i, current.vertex_bone, mesh, bones) <= allowed:
                    found = attachment_on_bone(target, bones.bone_head[c], bones.bone_tail[c])
                    d = wp.length(target - wp.vec3(found[0], found[1], found[2]))
                    if d < pick_distance or (d == pick_distance and c < pick):
                        pick = c
                        pick_distance = d
                        pick_found = found
        if pick >= 0:
            point = wp.vec3(pick_found[0], pick_found[1], pick_found[2])
            if sees_vertex(surface, point, vertex_position[i], i, epsilon) != 0:
                bone = pick
                t = pick_found[3]
                attach = point
    result.vertex_bone[i] = bone
    result.vertex_t[i] = t
    result.vertex_attach[i] = attach
    moved_out[i] = wp.length(attach - current.vertex_attach[i])


@wp.kernel
def propose_adjacency_repair_kernel(
    first_vertex: int,
    surface: SurfaceQuery,
    vertex_position: wp.array[wp.vec3],
    mesh: MeshAdjacency,
    bones: DeviceBones,
    epsilon: float,
    current: VertexBinding,
    # outputs
    proposal: VertexBinding,
    gain_out: wp.array[wp.int32],
    loss_out: wp.array[float],
):
    # A vertex with a neighbour on a bone that is not adjacent to its own (METHOD.md 5.5's adjacency
    # violation) proposes the candidate bone of C that leaves the fewest excess skeleton hops to its
    # neighbours' bones, best envelope score first, if that is fewer than now and its attachment sees the
    # vertex: a torso vertex beside a thigh vertex proposes the pelvis -> hip bone between them; between
    # two fingers, whose bones are three hops apart, each side steps one connector towards the other.
    # ``gain_out``: twice the hops the move removes, plus 1 when the move keeps the vertex's driving joint
    # (0: no proposal); ``loss_out``: the picked bone's envelope score minus the current bone's (what the
    # move costs the vertex); apply_adjacency_repair_kernel decides which proposals are taken.
    i = first_vertex + wp.tid()
    bone = current.vertex_bone[i]
    t = current.vertex_t[i]
    attach = current.vertex_attach[i]
    gain = int(0)
    loss = float(0.0)
    excess = count_excess_hops(bone, i, current.vertex_bone, mesh, bones)
    if excess > 0:
        v = vertex_position[i]
        pick = int(-1)
        pick_violations = excess
        pick_score = float(3.0e38)
        pick_found = wp.vec4(0.0, 0.0, 0.0, 0.0)
        for k in range(1, candidate_count(i, bone, mesh, bones)):
            c = candidate_bone(k, bone, i, current.vertex_bone, mesh, bones)
            if bones.bone_candidate[c] != 0 and c != bone:
                n = count_excess_hops(c, i, current.vertex_bone, mesh, bones)
                found = attachment_on_bone(v, bones.bone_head[c], bones.bone_tail[c])
                s = envelope_score(bones.bone_radius, bones.bone_centre, bones.bone_open_end, c, v,
                                   wp.vec3(found[0], found[1], found[2]), found[3])
                if n < pick_violations or (n == pick_violations and pick >= 0 and (s < pick_score or (s == pick_score and c < pick))):
                    point = wp.vec3(found[0], found[1], found[2])
                    if sees_vertex(surface, point, v, i, epsilon) != 0:
                        pick = c
                        pick_violations = n
                        pick_score = s
                        pick_found = found
        if pick >= 0:
            bone = pick
            t = pick_found[3]
            attach = wp.vec3(pick_found[0], pick_found[1], pick_found[2])
            gain = excess - pick_violations
            # Among neighbouring proposals of equal gain, one that keeps the vertex's driving joint goes
            # first (gain_out carries it in its lowest bit): a torso vertex on the pelvis -> spine bone
            # stepping onto the pelvis -> hip connector (both driven by the pelvis) rather than the thigh
            # vertex beside it, which the connector would leave behind when the hip flexes.
            keeps = int(0)
            if bones.bone_joint[pick] == bones.bone_joint[current.vertex_bone[i]]:
                keeps = 1
            gain = 2 * gain + keeps
            loss = pick_score - envelope_score(bones.bone_radius, bones.bone_centre, bones.bone_open_end,
                                               current.vertex_bone[i], v, current.vertex_attach[i], current.vertex_t[i])
    proposal.vertex_bone[i] = bone
    proposal.vertex_t[i] = t
    proposal.vertex_attach[i] = attach
    gain_out[i] = gain
    loss_out[i] = loss


@wp.kernel
def apply_adjacency_repair_kernel(
    first_vertex: int,
    mesh: MeshAdjacency,
    gain: wp.array[wp.int32],
    loss: wp.array[float],
    proposal: VertexBinding,
    current: VertexBinding,
    # outputs
    result: VertexBinding,
    moved_out: wp.array[wp.int32],
):
    # A proposal is taken only if no mesh neighbour has a better one (larger gain, then smaller loss, then
    # lower index): no two neighbours move at once, so each round removes violations and the repair cannot
    # oscillate. The loss decides the armpit's seam, where a torso vertex and an arm vertex beside it
    # offer to take the clavicle between their bones with equal gains: the one the clavicle fits better
    # (the fillet's vertex, not the torso's side) moves. The index alone decided before issue 9's eighth
    # session: fifty unseen bodies (seeds 100-149, spacing 0.05) raising an arm moved 6 torso vertices, now 0.
    i = first_vertex + wp.tid()
    g = gain[i]
    take = g > 0
    if take:
        for k in range(mesh.neighbour_start[i], mesh.neighbour_start[i + 1]):
            j = mesh.neighbour[k]
            if gain[j] > g or (gain[j] == g and (loss[j] < loss[i] or (loss[j] == loss[i] and j < i))):
                take = False
    if take:
        result.vertex_bone[i] = proposal.vertex_bone[i]
        result.vertex_t[i] = proposal.vertex_t[i]
        result.vertex_attach[i] = proposal.vertex_attach[i]
        moved_out[i] = 1
    else:
        result.vertex_bone[i] = current.vertex_bone[i]
        result.vertex_t[i] = current.vertex_t[i]
        result.vertex_attach[i] = current.vertex_attach[i]
        moved_out[i] = 0
