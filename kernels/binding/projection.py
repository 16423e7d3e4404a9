"""Attachment binding by closest projection (METHOD.md section 5.1).

For every vertex v and candidate bone b = (head, tail): t_b = clamp((v - head).(tail - head) / l_b^2, 0, 1),
a_b = head + t_b (tail - head), d_b = |v - a_b|. The vertex takes the bone of smallest d_b.

Tie-breaking is deterministic: distances within ``tie_tolerance`` count as equal; among equal distances
the bone the vertex overshoots least along its axis wins (this splits the wedge behind a joint at the
bisector instead of by bone order); remaining ties go to the lowest bone index.
"""

import warp as wp

from warpdeform.kernels.math import beats, closest_t_on_segment, distance_to_segment, segment_overshoot

wp.set_module_options({"enable_backward": False})


@wp.func
def closest_bone(
    v: wp.vec3,
    bone_head: wp.array[wp.vec3],
    bone_tail: wp.array[wp.vec3],
    bone_candidate: wp.array[wp.int32],
    tie_tolerance: float,
) -> int:
    """The candidate bone nearest to ``v`` (ties as in the module docstring), or -1 if there is none."""
    best_bone = int(-1)
    best_distance = float(0.0)
    best_overshoot = float(0.0)
    for b in range(bone_head.shape[0]):
        if bone_candidate[b] != 0:
            distance = distance_to_segment(v, bone_head[b], bone_tail[b])
            overshoot = segment_overshoot(v, bone_head[b], bone_tail[b])
            if best_bone < 0 or beats(distance, overshoot, best_distance, best_overshoot, tie_tolerance):
                best_bone = b
                best_distance = distance
                best_overshoot = overshoot
    return best_bone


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
    b = closest_bone(v, bone_head, bone_tail, bone_candidate, tie_tolerance)
    vertex_bone[i] = b
    if b >= 0:
        t = closest_t_on_segment(v, bone_head[b], bone_tail[b])
        vertex_t[i] = t
        vertex_offset[i] = v - (bone_head[b] + t * (bone_tail[b] - bone_head[b]))
    else:
        vertex_t[i] = 0.0
        vertex_offset[i] = v


@wp.func
def attachment_on_bone(v: wp.vec3, head: wp.vec3, tail: wp.vec3) -> wp.vec4:
    """(attachment point, t) of v's closest point on segment head -> tail."""
    t = closest_t_on_segment(v, head, tail)
    a = head + t * (tail - head)
    return wp.vec4(a[0], a[1], a[2], t)


@wp.struct
class SurfaceQuery:
    """The bind mesh for visibility rays: one BVH per connected component (``component_mesh``; its faces
    are the global faces ``component_face_start[c]`` onwards, in order), each vertex's component and its
    incident faces as CSR."""

    component_mesh: wp.array[wp.uint64]
    component_face_start: wp.array[wp.int32]
    vertex_component: wp.array[wp.int32]
    vertex_face_start: wp.array[wp.int32]
    vertex_face: wp.array[wp.int32]


@wp.struct
class BindingBones:
    """The bones as the refinement kernels read them: segments, which may bind, envelopes
    (RADIUS_BINS radii per bone, see envelope_radius) and open ends, and the skeleton adjacency as a
    matrix (bones sharing a joint, each bone adjacent to itself), as hop counts and as CSR (without the
    bone itself)."""

    head: wp.array[wp.vec3]
    tail: wp.array[wp.vec3]
    candidate: wp.array[wp.int32]
    radius: wp.array2d[float]
    open_end: wp.array[wp.int32]
    adjacent: wp.array2d[wp.int32]
    hops: wp.array2d[wp.int32]
    neighbour_start: wp.array[wp.int32]
    neighbour: wp.array[wp.int32]


@wp.struct
class MeshAdjacency:
    """Each vertex's mesh neighbours as CSR: ``neighbour[neighbour_start[i]:neighbour_start[i + 1]]``."""

    neighbour_start: wp.array[wp.int32]
    neighbour: wp.array[wp.int32]


@wp.struct
class VertexBinding:
    """A binding being refined: per vertex its bone, t and attachment point a."""

    bone: wp.array[wp.int32]
    t: wp.array[float]
    attach: wp.array[wp.vec3]


@wp.func
def sees_vertex(surface: SurfaceQuery, origin: wp.vec3, target: wp.vec3, target_vertex: int, epsilon: float) -> int:
    """1 if the open segment origin -> target crosses no face of the target's own component except faces
    incident to ``target_vertex`` (libigl's bone_visible semantics: both face sides count, hits within
    ``epsilon`` of the target are ignored). Other components (a sleeve, an eyeball) neither hide nor are
    hidden by it."""
    offset = target - origin
    distance = wp.length(offset)
    if distance <= 0.0:
        return 1
    component = surface.vertex_component[target_vertex]
    if component < 0:
        return 1  # a vertex on no face: nothing can hide it
    query = wp.mesh_query_ray(surface.component_mesh[component], origin, offset / distance, distance * (1.0 - epsilon))
    if not query.result:
        return 1
    face = surface.component_face_start[component] + query.face
    for k in range(surface.vertex_face_start[target_vertex], surface.vertex_face_start[target_vertex + 1]):
        if surface.vertex_face[k] == face:
            return 1
    return 0


RADIUS_BINS = wp.constant(4)


@wp.func
def envelope_radius(bone_radius: wp.array2d[float], bone_open_end: wp.array[wp.int32], b: int, t: float) -> float:
    """Limb radius of bone ``b`` at ``t``: linear between the centres of its RADIUS_BINS bins. Beyond an
    end that another bone continues (t clamped to 0 below a parent bone, to 1 above a child) it is 0:
    the region past a joint belongs to the bones on the far side, not to this bone's envelope."""
    if t <= 0.0 and (bone_open_end[b] & 1) == 0:
        return 0.0
    if t >= 1.0 and (bone_open_end[b] & 2) == 0:
        return 0.0
    x = wp.clamp(t * float(RADIUS_BINS) - 0.5, 0.0, float(RADIUS_BINS - 1))
    k = wp.min(int(x), RADIUS_BINS - 2)
    f = x - float(k)
    return bone_radius[b, k] * (1.0 - f) + bone_radius[b, k + 1] * f


@wp.kernel
def project_visible_bone_kernel(
    first_vertex: int,
    surface: SurfaceQuery,
    vertex_position: wp.array[wp.vec3],
    bones: BindingBones,
    keep_across_joint: int,
    candidate_count: int,
    tie_tolerance: float,
    epsilon: float,
    # outputs
    result: VertexBinding,
    vertex_visible: wp.array[wp.int32],
    vertex_margin: wp.array[float],
):
    # METHOD.md 5.2: among the ``candidate_count`` best bones, the best whose attachment sees the vertex
    # (ties as in closest projection); none visible: the best, flagged. A bone's score is its distance
    # minus its limb radius there (the envelope distance, see envelope_radius; radius 0 gives plain
    # closest projection), so the side of a thick torso is not taken by a thin arm whose axis happens to
    # be nearer. ``vertex_margin``: how much worse the runner-up visible bone scores, over the chosen
    # distance (0.5 is METHOD.md's "1.5x farther" when radii are 0; inf when only one is visible).
    # With ``keep_across_joint``, visibility decides between limbs, not across one joint: when the nearest
    # bone (plain distance) is hidden and the chosen one shares a joint with it, the vertex keeps the
    # nearest (flagged); the joint's zone blends the two anyway, and occluders there are the limb's own
    # folds and layers (fingers, lips, a belt over a shirt).
    i = first_vertex + wp.tid()
    v = vertex_position[i]
    previous_score = float(-3.0e38)
    previous_bone = int(-1)
    best_bone = int(-1)
    best_score = float(0.0)
    best_distance = float(0.0)
    best_overshoot = float(0.0)
    best_t = float(0.0)
    best_attach = wp.vec3(0.0, 0.0, 0.0)
    nearest_bone = int(-1)
    nearest_t = float(0.0)
    nearest_attach = wp.vec3(0.0, 0.0, 0.0)
    second_score = float(3.0e38)
    for _rank in range(candidate_count):
        # The next-best candidate, ordered by (score, index).
        pick = int(-1)
        pick_score = float(3.0e38)
        for b in range(bones.head.shape[0]):
            if bones.candidate[b] != 0:
                found_b = attachment_on_bone(v, bones.head[b], bones.tail[b])
                s = wp.length(v - wp.vec3(found_b[0], found_b[1], found_b[2])) - envelope_radius(
                    bones.radius, bones.open_end, b, found_b[3])
                later = s > previous_score or (s == previous_score and b > previous_bone)
                if later and (s < pick_score or (s == pick_score and b < pick)):
                    pick = b
                    pick_score = s
        if pick < 0:
            break  # every candidate bone ranked
        if best_bone >= 0 and second_score < 3.0e38 and pick_score > best_score + tie_tolerance:
            # Ranks ascend: no later candidate can beat the best (not even on the tie rule) or lower the
            # runner-up, so the remaining ranks (and their rays) would change nothing.
            break
        if pick >= 0:
            previous_score = pick_score
            previous_bone = pick
            found = attachment_on_bone(v, bones.head[pick], bones.tail[pick])
            attach = wp.vec3(found[0], found[1], found[2])
            if nearest_bone < 0:
                nearest_bone = pick
                nearest_t = found[3]
                nearest_attach = attach
            if sees_vertex(surface, attach, v, i, epsilon) != 0:
                overshoot = segment_overshoot(v, bones.head[pick], bones.tail[pick])
                if best_bone < 0 or beats(pick_score, overshoot, best_score, best_overshoot, tie_tolerance):
                    if best_bone >= 0:
                        second_score = wp.min(second_score, best_score)
                    best_bone = pick
                    best_score = pick_score
                    best_distance = wp.length(v - attach)
                    best_overshoot = overshoot
                    best_t = found[3]
                    best_attach = attach
                else:
                    second_score = wp.min(second_score, pick_score)
    if keep_across_joint != 0 and best_bone >= 0:
        plain = closest_bone(v, bones.head, bones.tail, bones.candidate, tie_tolerance)  # as closest projection
        if plain != best_bone and bones.adjacent[best_bone, plain] != 0:
            found = attachment_on_bone(v, bones.head[plain], bones.tail[plain])
            attach = wp.vec3(found[0], found[1], found[2])
            if sees_vertex(surface, attach, v, i, epsilon) == 0:
                best_bone = -1
                nearest_bone = plain
                nearest_t = found[3]
                nearest_attach = attach
    if best_bone >= 0:
        result.bone[i] = best_bone
        result.t[i] = best_t
        result.attach[i] = best_attach
        vertex_visible[i] = 1
        vertex_margin[i] = (second_score - best_score) / wp.max(best_distance, 1.0e-20)
    else:
        result.bone[i] = nearest_bone
        result.t[i] = nearest_t
        result.attach[i] = nearest_attach
        vertex_visible[i] = 0
        vertex_margin[i] = 0.0


@wp.func
def count_violations(
    bone: int,
    i: int,
    vertex_bone: wp.array[wp.int32],
    mesh: MeshAdjacency,
    bones: BindingBones,
) -> int:
    """How many of vertex i's mesh neighbours would sit on a bone neither equal nor adjacent to ``bone``."""
    count = int(0)
    for k in range(mesh.neighbour_start[i], mesh.neighbour_start[i + 1]):
        if bones.adjacent[bone, vertex_bone[mesh.neighbour[k]]] == 0:
            count += 1
    return count


@wp.func
def count_excess_hops(
    bone: int,
    i: int,
    vertex_bone: wp.array[wp.int32],
    mesh: MeshAdjacency,
    bones: BindingBones,
) -> int:
    """Over vertex i's mesh neighbours, the skeleton hops beyond one between ``bone`` and theirs (0 when
    every neighbour's bone is this bone or shares a joint with it)."""
    count = int(0)
    for k in range(mesh.neighbour_start[i], mesh.neighbour_start[i + 1]):
        count += wp.max(bones.hops[bone, vertex_bone[mesh.neighbour[k]]] - 1, 0)
    return count


@wp.func
def candidate_bone(
    k: int,
    bone: int,
    i: int,
    vertex_bone: wp.array[wp.int32],
    mesh: MeshAdjacency,
    bones: BindingBones,
) -> int:
    """The k-th bone of METHOD.md 5.3's candidate set C: the vertex's bone, then its skeleton
    neighbours, then the bones of the vertex's mesh neighbours."""
    count = bones.neighbour_start[bone + 1] - bones.neighbour_start[bone]
    if k == 0:
        return bone
    if k <= count:
        return bones.neighbour[bones.neighbour_start[bone] + k - 1]
    return vertex_bone[mesh.neighbour[mesh.neighbour_start[i] + k - 1 - count]]


@wp.func
def candidate_count(i: int, bone: int, mesh: MeshAdjacency, bones: BindingBones) -> int:
    """Size of vertex i's candidate set C on ``bone`` (see candidate_bone; repeats included)."""
    return (1 + bones.neighbour_start[bone + 1] - bones.neighbour_start[bone]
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
    bones: BindingBones,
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
    bone = current.bone[i]
    t = current.t[i]
    attach = current.attach[i]
    if vertex_pinned[i] == 0:
        target = smoothed[i]
        allowed = count_violations(bone, i, current.bone, mesh, bones)
        pick = int(-1)
        pick_distance = float(3.0e38)
        pick_found = wp.vec4(0.0, 0.0, 0.0, 0.0)
        total = 1
        if switch_bones != 0:
            total = candidate_count(i, bone, mesh, bones)
        for k in range(total):
            c = candidate_bone(k, bone, i, current.bone, mesh, bones)
            if bones.candidate[c] != 0:
                if count_violations(c, i, current.bone, mesh, bones) <= allowed:
                    found = attachment_on_bone(target, bones.head[c], bones.tail[c])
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
    result.bone[i] = bone
    result.t[i] = t
    result.attach[i] = attach
    moved_out[i] = wp.length(attach - current.attach[i])


@wp.kernel
def propose_adjacency_repair_kernel(
    first_vertex: int,
    surface: SurfaceQuery,
    vertex_position: wp.array[wp.vec3],
    mesh: MeshAdjacency,
    bones: BindingBones,
    epsilon: float,
    current: VertexBinding,
    # outputs
    proposal: VertexBinding,
    gain_out: wp.array[wp.int32],
):
    # A vertex with a neighbour on a bone that is not adjacent to its own (METHOD.md 5.5's adjacency
    # violation) proposes the candidate bone of C that leaves the fewest excess skeleton hops to its
    # neighbours' bones, best envelope score first, if that is fewer than now and its attachment sees the
    # vertex: a torso vertex beside a thigh vertex proposes the pelvis -> hip bone between them; between
    # two fingers, whose bones are three hops apart, each side steps one connector towards the other.
    # ``gain_out``: hops the move removes (0: no proposal); apply_adjacency_repair_kernel decides which
    # proposals are taken.
    i = first_vertex + wp.tid()
    bone = current.bone[i]
    t = current.t[i]
    attach = current.attach[i]
    gain = int(0)
    excess = count_excess_hops(bone, i, current.bone, mesh, bones)
    if excess > 0:
        v = vertex_position[i]
        pick = int(-1)
        pick_violations = excess
        pick_score = float(3.0e38)
        pick_found = wp.vec4(0.0, 0.0, 0.0, 0.0)
        for k in range(1, candidate_count(i, bone, mesh, bones)):
            c = candidate_bone(k, bone, i, current.bone, mesh, bones)
            if bones.candidate[c] != 0 and c != bone:
                n = count_excess_hops(c, i, current.bone, mesh, bones)
                found = attachment_on_bone(v, bones.head[c], bones.tail[c])
                s = wp.length(v - wp.vec3(found[0], found[1], found[2])) - envelope_radius(bones.radius, bones.open_end, c, found[3])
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
    proposal.bone[i] = bone
    proposal.t[i] = t
    proposal.attach[i] = attach
    gain_out[i] = gain


@wp.kernel
def apply_adjacency_repair_kernel(
    first_vertex: int,
    mesh: MeshAdjacency,
    gain: wp.array[wp.int32],
    proposal: VertexBinding,
    current: VertexBinding,
    # outputs
    result: VertexBinding,
    moved_out: wp.array[wp.int32],
):
    # A proposal is taken only if no mesh neighbour has a better one (larger gain, then lower index): no
    # two neighbours move at once, so each round removes violations and the repair cannot oscillate.
    i = first_vertex + wp.tid()
    g = gain[i]
    take = g > 0
    if take:
        for k in range(mesh.neighbour_start[i], mesh.neighbour_start[i + 1]):
            j = mesh.neighbour[k]
            if gain[j] > g or (gain[j] == g and j < i):
                take = False
    if take:
        result.bone[i] = proposal.bone[i]
        result.t[i] = proposal.t[i]
        result.attach[i] = proposal.attach[i]
        moved_out[i] = 1
    else:
        result.bone[i] = current.bone[i]
        result.t[i] = current.t[i]
        result.attach[i] = current.attach[i]
        moved_out[i] = 0


@wp.kernel
def check_visibility_kernel(
    surface: SurfaceQuery,
    vertex_position: wp.array[wp.vec3],
    query_vertex: wp.array[wp.int32],
    query_origin: wp.array[wp.vec3],
    epsilon: float,
    # outputs
    query_visible: wp.array[wp.int32],
):
    # Whether each origin sees its vertex (METHOD.md 5.5's invisible attachments; leaf extents).
    k = wp.tid()
    i = query_vertex[k]
    query_visible[k] = sees_vertex(surface, query_origin[k], vertex_position[i], i, epsilon)


@wp.kernel
def measure_binding_edges_kernel(
    edge_vertex: wp.array[wp.vec2i],
    vertex_position: wp.array[wp.vec3],
    binding: VertexBinding,
    bones: BindingBones,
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
    edge_gap[e] = wp.length(binding.attach[j] - binding.attach[i]) / wp.max(length, 1.0e-20)
    bi = binding.bone[i]
    bj = binding.bone[j]
    edge_violation[e] = 0
    if bi != bj and bones.adjacent[bi, bj] == 0:
        edge_violation[e] = 1
    edge_flip[e] = 0
    if bi == bj:
        axis = bones.tail[bi] - bones.head[bi]
        axis_length = wp.length(axis)
        if axis_length > 0.0:
            along = wp.dot(span, axis / axis_length)
            dt = binding.t[j] - binding.t[i]
            if wp.abs(along) > 0.5 * length and dt * along < 0.0:
                edge_flip[e] = 1


# Envelope fit (refine.bone_radius_profile): per (bone, t bin) and per bone, a quantile of the vertices'
# distances from their attachments. Sorting by distance, then stably by group, leaves every group's
# distances contiguous and ascending, so each quantile is one lookup.


@wp.func
def group_bone(b: int, unused_bone: int) -> int:
    """The envelope-fit group of a vertex on bone ``b``: ``unused_bone`` when it is on none (-1)."""
    if b < 0:
        return unused_bone
    return b


@wp.func
def radius_bin(t: float) -> int:
    """The RADIUS_BINS bin of t in [0, 1]."""
    return wp.min(int(t * float(RADIUS_BINS)), RADIUS_BINS - 1)


@wp.kernel
def measure_envelope_samples_kernel(
    vertex_position: wp.array[wp.vec3],
    attach: wp.array[wp.vec3],
    vertex_bone: wp.array[wp.int32],
    plain_bone: wp.array[wp.int32],
    # outputs
    vertex_distance: wp.array[float],
    sample_bone: wp.array[wp.int32],
):
    # What an envelope fit samples: |v - a| of the vertices still on the bone the plain visible projection
    # gave them (-1 for the others: a vertex an envelope moved must not inflate its new bone's radius).
    i = wp.tid()
    vertex_distance[i] = wp.length(vertex_position[i] - attach[i])
    b = vertex_bone[i]
    if b != plain_bone[i]:
        b = -1
    sample_bone[i] = b


@wp.kernel
def emit_radius_keys_kernel(
    vertex_bone: wp.array[wp.int32],
    vertex_t: wp.array[float],
    vertex_distance: wp.array[float],
    unused_bone: int,
    # outputs
    distance_key: wp.array[float],
    distance_vertex: wp.array[wp.int32],
    bin_count: wp.array[wp.int32],
    bone_count: wp.array[wp.int32],
):
    # Sort keys (distance, vertex) and the group sizes: bin b * RADIUS_BINS + k, bone b; vertices on no
    # bone (-1) go to the last group, ``unused_bone``, which sorts last and is not read.
    i = wp.tid()
    b = group_bone(vertex_bone[i], unused_bone)
    distance_key[i] = vertex_distance[i]
    distance_vertex[i] = i
    wp.atomic_add(bin_count, b * RADIUS_BINS + radius_bin(vertex_t[i]), 1)
    wp.atomic_add(bone_count, b, 1)


@wp.kernel
def emit_radius_groups_kernel(
    distance_key: wp.array[float],
    distance_vertex: wp.array[wp.int32],
    vertex_bone: wp.array[wp.int32],
    vertex_t: wp.array[float],
    unused_bone: int,
    # outputs
    bin_key: wp.array[wp.int32],
    bin_value: wp.array[float],
    bone_key: wp.array[wp.int32],
    bone_value: wp.array[float],
):
    # In ascending distance order: each distance keyed by its bin and by its bone, for the stable group sorts.
    k = wp.tid()
    i = distance_vertex[k]
    b = group_bone(vertex_bone[i], unused_bone)
    bin_key[k] = b * RADIUS_BINS + radius_bin(vertex_t[i])
    bin_value[k] = distance_key[k]
    bone_key[k] = b
    bone_value[k] = distance_key[k]


@wp.kernel
def pick_group_quantile_kernel(
    group_start: wp.array[wp.int32],
    group_count: wp.array[wp.int32],
    sorted_value: wp.array[float],
    quantile: float,
    # outputs
    group_value: wp.array[float],
):
    # Linear-interpolated quantile of each group's ascending values (numpy's default method); 0 when empty.
    g = wp.tid()
    count = group_count[g]
    group_value[g] = 0.0
    if count > 0:
        position = quantile * float(count - 1)
        low = wp.min(int(position), count - 1)
        high = wp.min(low + 1, count - 1)
        f = position - float(low)
        start = group_start[g]
        group_value[g] = sorted_value[start + low] * (1.0 - f) + sorted_value[start + high] * f
