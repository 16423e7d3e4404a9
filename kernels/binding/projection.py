"""Binding by projection onto the bones (METHOD.md sections 5.1-5.2).

Closest projection: for every vertex v and candidate bone b = (head, tail): t_b = clamp((v - head).(tail -
head) / l_b^2, 0, 1), a_b = head + t_b (tail - head), d_b = |v - a_b|. The vertex takes the bone of
smallest d_b. Visible projection: the best-scoring bone among the nearest few whose attachment sees the
vertex (``kernels/binding/visibility.py``), scored by distance minus the envelope radius
(``kernels/binding/envelope.py``).

Tie-breaking is deterministic: distances within ``tie_tolerance`` count as equal; among equal distances
the bone the vertex overshoots least along its axis wins (this splits the wedge behind a joint at the
bisector instead of by bone order); remaining ties go to the lowest bone index.
"""

import warp as wp

from warpdeform.kernels.binding.envelope import envelope_score
from warpdeform.kernels.binding.visibility import sees_vertex_from_bone
from warpdeform.kernels.math import beats, closest_t_on_segment, distance_to_segment, segment_overshoot
from warpdeform.kernels.records import DeviceBones, SurfaceQuery, VertexBinding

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


@wp.func
def towards_shared_joint(bones: DeviceBones, b: int, other: int, t: float) -> int:
    """1 when the attachment at ``t`` on bone ``b`` lies in the half of ``b`` at a joint it shares with
    bone ``other`` (t >= 0.5 for a joint at b's tail, t <= 0.5 at its head), else 0."""
    child = bones.bone_child[b]
    head = bones.bone_joint[b]
    if child >= 0 and (child == bones.bone_joint[other] or child == bones.bone_child[other]) and t >= 0.5:
        return 1
    if (head == bones.bone_joint[other] or head == bones.bone_child[other]) and t <= 0.5:
        return 1
    return 0


_RANKED = 8
RANKED_BONES = wp.constant(_RANKED)
"""Candidate bones project_visible_bone_kernel ranks in its first pass over the bones (each bone's score
computed once; the binding's CANDIDATE_BONES is 4)."""
RankedScores = wp.types.vector(length=_RANKED, dtype=wp.float32)
RankedBones = wp.types.vector(length=_RANKED, dtype=wp.int32)


@wp.kernel
def project_visible_bone_kernel(
    first_vertex: int,
    surface: SurfaceQuery,
    vertex_position: wp.array[wp.vec3],
    bones: DeviceBones,
    bone_reach: wp.array[float],
    keep_across_joint: int,
    runner_up: int,
    candidate_count: int,
    tie_tolerance: float,
    epsilon: float,
    far_ratio: float,
    # outputs
    result: VertexBinding,
    vertex_visible: wp.array[wp.int32],
    vertex_margin: wp.array[float],
    seen_cache: wp.array2d[wp.int32],
):
    # METHOD.md 5.2: among the ``candidate_count`` best bones, the best whose attachment sees the vertex
    # (ties as in closest projection); none visible: the best, flagged. A bone's score is its distance
    # minus its limb radius there (the envelope distance, see envelope_radius; radius 0 gives plain
    # closest projection), so the side of a thick torso is not taken by a thin arm whose axis happens to
    # be nearer. ``vertex_margin``: how much worse the runner-up visible bone scores, over the chosen
    # distance (0.5 is METHOD.md's "1.5x farther" when radii are 0; inf when only one is visible).
    # With ``keep_across_joint``, visibility decides between limbs, not across one joint: when the nearest
    # bone (plain distance) is hidden and the chosen one shares a joint with it, the vertex keeps the
    # nearest (flagged) if the chosen attachment lies in the chosen bone's half at that joint; the joint's
    # zone blends the two anyway, and occluders there are the limb's own folds and layers (fingers, lips,
    # a belt over a shirt). An attachment at the chosen bone's other end is not beside that joint: issue
    # 9's crotch, where the bottom of the torso's cap is hidden from the thigh it is nearest to and sees
    # the pelvis -> hip connector at the pelvis (t ~ 0), stays on the connector.
    # ``bone_reach``: how far below |v - a| a bone's envelope score can go (its largest radius, at least 0,
    # plus its largest centre offset). ``runner_up`` 0: the ranks stop once no later candidate can beat the
    # best, without casting a ray for the runner-up (``vertex_margin`` is then not measured; the binding is
    # the same). ``seen_cache`` (in and out): the rays this vertex's earlier projections cast
    # (sees_vertex_from_bone).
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
    # The RANKED_BONES best candidates by (score, index), from one pass over the bones: a rank past them
    # (candidate_count larger) scans the bones again for the next after the last one ranked.
    ranked_score = RankedScores()
    ranked_bone = RankedBones()
    ranked = int(0)
    bone_count = bones.bone_head.shape[0]
    for b in range(bone_count):
        if bones.bone_candidate[b] != 0:
            found_b = attachment_on_bone(v, bones.bone_head[b], bones.bone_tail[b])
            a_b = wp.vec3(found_b[0], found_b[1], found_b[2])
            if ranked == RANKED_BONES:
                # No envelope scores below |v - a| - reach (less a margin for rounding): a bone that cannot
                # beat the last one ranked is not scored.
                distance_b = wp.length(v - a_b)
                reach = bone_reach[b]
                if distance_b - reach - 1.0e-5 * (distance_b + reach) >= ranked_score[RANKED_BONES - 1]:
                    continue
            s = envelope_score(bones.bone_radius, bones.bone_centre, bones.bone_open_end, b, v, a_b, found_b[3])
            # Bones arrive in index order, so a score tied with a ranked one goes after it.
            if ranked < RANKED_BONES or s < ranked_score[RANKED_BONES - 1]:
                k = wp.min(ranked, RANKED_BONES - 1)
                shifting = int(1)
                while shifting != 0 and k > 0:
                    if s < ranked_score[k - 1]:
                        ranked_score[k] = ranked_score[k - 1]
                        ranked_bone[k] = ranked_bone[k - 1]
                        k -= 1
                    else:
                        shifting = 0
                ranked_score[k] = s
                ranked_bone[k] = b
                ranked = wp.min(ranked + 1, RANKED_BONES)
    for rank in range(candidate_count):
        # The next-best candidate, ordered by (score, index).
        pick = int(-1)
        pick_score = float(3.0e38)
        if rank < ranked:
            pick = ranked_bone[rank]
            pick_score = ranked_score[rank]
        elif ranked == RANKED_BONES:
            for b in range(bone_count):
                if bones.bone_candidate[b] != 0:
                    found_b = attachment_on_bone(v, bones.bone_head[b], bones.bone_tail[b])
                    s = envelope_score(bones.bone_radius, bones.bone_centre, bones.bone_open_end, b, v,
                                       wp.vec3(found_b[0], found_b[1], found_b[2]), found_b[3])
                    later = s > previous_score or (s == previous_score and b > previous_bone)
                    if later and (s < pick_score or (s == pick_score and b < pick)):
                        pick = b
                        pick_score = s
        if pick < 0:
            break  # every candidate bone ranked
        if best_bone >= 0 and (runner_up == 0 or second_score < 3.0e38) and pick_score > best_score + tie_tolerance:
            # Ranks ascend: no later candidate can beat the best (not even on the tie rule) or lower the
            # runner-up, so the remaining ranks (and their rays) would change nothing.
            break
        if pick >= 0:
            previous_score = pick_score
            previous_bone = pick
            found = attachment_on_bone(v, bones.bone_head[pick], bones.bone_tail[pick])
            attach = wp.vec3(found[0], found[1], found[2])
            if nearest_bone < 0:
                nearest_bone = pick
                nearest_t = found[3]
                nearest_attach = attach
            if sees_vertex_from_bone(surface, attach, v, i, epsilon, pick, seen_cache) != 0:
                overshoot = segment_overshoot(v, bones.bone_head[pick], bones.bone_tail[pick])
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
    if keep_across_joint != 0 and best_bone >= 0 and best_bone != nearest_bone:
        # A visible bone far_ratio times as far as the best-scoring hidden one is no choice between near
        # limbs: the hidden one is kept (a fingertip hidden from its forearm by the gap between fingers
        # sees the chest's bone through the inside of a T-pose arm).
        if best_distance > far_ratio * wp.length(v - nearest_attach):
            best_bone = -1
    if keep_across_joint != 0 and best_bone >= 0:
        plain = closest_bone(v, bones.bone_head, bones.bone_tail, bones.bone_candidate, tie_tolerance)  # as closest projection
        if (plain != best_bone and bones.bone_adjacent[best_bone, plain] != 0
                and towards_shared_joint(bones, best_bone, plain, best_t) != 0):
            found = attachment_on_bone(v, bones.bone_head[plain], bones.bone_tail[plain])
            attach = wp.vec3(found[0], found[1], found[2])
            # Both attachments beside the shared joint (a fold across it), not one at the far end of its bone.
            if (towards_shared_joint(bones, plain, best_bone, found[3]) != 0
                    and sees_vertex_from_bone(surface, attach, v, i, epsilon, plain, seen_cache) == 0):
                best_bone = -1
                nearest_bone = plain
                nearest_t = found[3]
                nearest_attach = attach
    if best_bone >= 0:
        result.vertex_bone[i] = best_bone
        result.vertex_t[i] = best_t
        result.vertex_attach[i] = best_attach
        vertex_visible[i] = 1
        vertex_margin[i] = (second_score - best_score) / wp.max(best_distance, 1.0e-20)
    else:
        result.vertex_bone[i] = nearest_bone
        result.vertex_t[i] = nearest_t
        result.vertex_attach[i] = nearest_attach
        vertex_visible[i] = 0
        vertex_margin[i] = 0.0
