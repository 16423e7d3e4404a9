"""Slow NumPy references for the binding stage (warpdeform.binding, kernels/binding): closest and
visible projection, ray casting per component, envelopes, bone adjacency and hops, Laplacian smoothing,
reprojection, adjacency repair, the binding report's edge metrics, mesh topology and the twist-split rule
(METHOD.md 5.2-5.5)."""

from __future__ import annotations

import numpy as np


def closest_projection(points, bone_head, bone_tail, bone_candidate):
    """Per vertex: (bone, t, offset) of the nearest candidate segment; ties -> least overshoot -> lowest index."""
    n = len(points)
    bones = np.full(n, -1, dtype=np.int64)
    ts = np.zeros(n)
    offsets = np.zeros((n, 3))
    for i, v in enumerate(np.asarray(points, dtype=np.float64)):
        best = None
        for b in range(len(bone_head)):
            if not bone_candidate[b]:
                continue
            p, c = np.asarray(bone_head[b], float), np.asarray(bone_tail[b], float)
            a, t = closest_point_on_segment(v, p, c)
            key = (np.linalg.norm(v - a), _overshoot(v, p, c))
            if best is None or key < best[0]:
                best = (key, b, t, v - a)
        if best is not None:
            _, bones[i], ts[i], offsets[i] = best
    return bones, ts, offsets


def ray_hits(points, triangles, origin, direction):
    """(distance, face, edge margin) of every triangle (either side) a ray crosses at distance >= 0,
    vectorised Moller-Trumbore; the margin is the smallest barycentric coordinate (near 0: the ray grazes
    an edge, where float32 and float64 may disagree)."""
    p = np.asarray(points, float)
    tri = np.asarray(triangles, np.int64).reshape(-1, 3)
    v0, v1, v2 = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    e1, e2 = v1 - v0, v2 - v0
    h = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > 1e-12
    det = np.where(ok, det, 1.0)
    s = origin - v0
    u = np.einsum("ij,ij->i", s, h) / det
    q = np.cross(s, e1)
    w = q @ direction / det
    t = np.einsum("ij,ij->i", e2, q) / det
    margin = np.minimum(np.minimum(u, w), 1 - u - w)
    hit = ok & (margin >= -1e-4) & (t >= 0)
    return t[hit], np.nonzero(hit)[0], margin[hit]


def components(vertex_count, triangles):
    """(face component, vertex component) by union-find over face corners; -1 for vertices on no face."""
    parent = list(range(vertex_count))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b, c in triangles:
        for x, y in ((a, b), (b, c)):
            rx, ry = find(int(x)), find(int(y))
            if rx != ry:
                parent[max(rx, ry)] = min(rx, ry)
    roots = {}
    face = np.array([roots.setdefault(find(int(t[0])), len(roots)) for t in triangles], np.int64)
    used = np.zeros(vertex_count, bool)
    used[np.asarray(triangles).ravel()] = True
    vertex = np.array([roots[find(i)] if used[i] else -1 for i in range(vertex_count)], np.int64)
    return face, vertex


def sees_vertex(points, triangles, face_component, vertex_component, origin, vertex, epsilon):
    """METHOD.md 5.2 with per-component occlusion: (visible, ambiguous). Visible when the first face of
    the vertex's own component that the segment origin -> vertex crosses before (1 - epsilon) of its
    length is incident to it, or there is none. Ambiguous when a crossing grazes an edge or the cut-off,
    where float32 may decide either way."""
    target = np.asarray(points[vertex], float)
    offset = target - np.asarray(origin, float)
    distance = np.linalg.norm(offset)
    component = vertex_component[vertex]
    if distance <= 0 or component < 0:
        return 1, False
    mine = np.nonzero(face_component == component)[0]
    t, face, margin = ray_hits(points, np.asarray(triangles)[mine], np.asarray(origin, float), offset / distance)
    cut = distance * (1 - epsilon)
    faces = mine[face]
    incident = np.array([vertex in triangles[f] for f in faces], bool)
    band = 1e-5 * distance
    grazing = np.abs(margin) < 1e-5
    clear = ~grazing & (t <= cut - band)
    first_clear = t[clear].min() if clear.any() else cut
    # Only a doubtful crossing before the first certain one can change the answer.
    ambiguous = bool(np.any(~incident & (t <= first_clear + band) & (grazing | (np.abs(t - cut) < band))))
    keep = (t <= cut) & (margin >= 0)
    if not keep.any():
        return 1, ambiguous
    first = mine[face[keep][np.argmin(t[keep])]]
    return int(vertex in triangles[first]), ambiguous


def closest_point_on_segment(v, head, tail):
    """(closest point, clamped t) of the segment head -> tail to v (a point bone: its head, t = 0)."""
    axis = tail - head
    lsq = axis @ axis
    t = 0.0 if lsq == 0 else min(max((v - head) @ axis / lsq, 0.0), 1.0)
    return head + t * axis, t


def _overshoot(v, head, tail):
    axis = tail - head
    length = np.sqrt(axis @ axis)
    if length == 0:
        return 0.0
    along = (v - head) @ axis / length
    return max(-along, along - length, 0.0)


def envelope_radius(radius, open_end, b, t):
    """Linear between bin centres; 0 past an end that another bone continues."""
    if t <= 0 and not open_end[b] & 1:
        return 0.0
    if t >= 1 and not open_end[b] & 2:
        return 0.0
    bins = radius.shape[1]
    return float(np.interp(t, (np.arange(bins) + 0.5) / bins, radius[b]))


def envelope_centre(centre, b, t):
    """Linear between bin centres, the end bins' values past the ends (per coordinate)."""
    bins = centre.shape[1]
    return np.array([np.interp(t, (np.arange(bins) + 0.5) / bins, centre[b, :, k]) for k in range(3)])


def envelope_score(radius, centre, open_end, b, v, a, t):
    """|v - a - c_b(t)| - r_b(t); past an end another bone continues the plain |v - a|."""
    if (t <= 0 and not open_end[b] & 1) or (t >= 1 and not open_end[b] & 2):
        return float(np.linalg.norm(v - a))
    offset = envelope_centre(centre, b, t) if centre is not None else 0.0
    return float(np.linalg.norm(v - a - offset)) - envelope_radius(radius, open_end, b, t)


def circle_centres(points, head, tail, candidate, bone_joint, vertex_bone, vertex_t, attach, bins,
                   min_samples, min_octants, roundness, min_offset, sibling_angle, bone_child=None,
                   extend_sibling_angle=None, consistent=None, no_centre=()):
    """Per (bone, bin of t), the cross-section centre relative to the axis: a least-squares circle
    (x^2 + y^2 + D x + E y + F = 0, np.linalg.lstsq) through the offsets v - a of the bone's samples with
    0 < t < 1, in any orthonormal frame across the bone; zero unless no other candidate bone leaves the
    bone's head joint within ``sibling_angle`` degrees of it, there are ``min_samples`` samples in ``min_octants`` of the eight sectors around the
    centre, their RMS deviation from the circle is within ``roundness`` of its radius and the centre is
    ``min_offset`` radii or more off the axis. With ``consistent`` = (offset, bins, spread): on a bone
    where at least ``bins`` bins pass every other gate with an offset of ``offset`` radii or more and
    each of their centres is within ``spread`` of its radius from their mean, those bins' floor is
    ``offset``. Bones in ``no_centre`` (the side branches, :func:`side_branches`) fit none and take none.

    With ``bone_child`` and ``extend_sibling_angle``, then the extension: repeatedly, every group without a
    trusted centre on a bone that may fit one and leaves its head joint no nearer than
    ``extend_sibling_angle`` to a sibling takes, among its trusted neighbours (bin k - 1, bin k + 1, the
    last bin of the bone it continues, the first bin of its continuation; continuations within
    ``sibling_angle``, the only such child), the centre projected across the bone about which its
    samples' distances have the least RMS deviation, if that is within ``roundness`` of their mean
    (always, without samples; ties: the first in that order); all groups of a pass at once."""
    count = len(head)
    out = np.zeros((count, bins, 3))
    trusted = np.zeros((count, bins), bool)
    rows_of = {}
    units = np.zeros((count, 3))
    fits = np.zeros(count, bool)
    passing = {}
    for b in range(count):
        if not candidate[b] or np.linalg.norm(tail[b] - head[b]) == 0:
            continue
        u = (tail[b] - head[b]) / np.linalg.norm(tail[b] - head[b])
        units[b] = u
        if b in no_centre:
            continue
        siblings = [k for k in range(count) if k != b and candidate[k] and bone_joint[k] == bone_joint[b]]
        if any(np.degrees(np.arccos(np.clip(u @ (tail[k] - head[k]) / np.linalg.norm(tail[k] - head[k]), -1, 1)))
               <= sibling_angle for k in siblings if np.linalg.norm(tail[k] - head[k]) > 0):
            continue
        fits[b] = True
        e1 = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u, e1)
        for k in range(bins):
            rows = [i for i in range(len(points)) if vertex_bone[i] == b and 0 < vertex_t[i] < 1
                    and min(int(vertex_t[i] * bins), bins - 1) == k]
            rows_of[b, k] = rows
            if len(rows) < min_samples:
                continue
            offset = np.asarray(points, float)[rows] - np.asarray(attach, float)[rows]
            x, y = offset @ e1, offset @ e2
            (d, e, f), *_ = np.linalg.lstsq(np.c_[x, y, np.ones_like(x)], -(x * x + y * y), rcond=None)
            cx, cy = -d / 2, -e / 2
            r = np.sqrt(max(cx * cx + cy * cy - f, 0.0))
            if r <= 0:
                continue
            deviation = np.hypot(x - cx, y - cy) - r
            sectors = {min(int((np.arctan2(yy - cy, xx - cx) + np.pi) / (np.pi / 4)), 7) for xx, yy in zip(x, y, strict=True)}
            if np.sqrt(np.mean(deviation ** 2)) <= roundness * r and len(sectors) >= min_octants:
                passing[b, k] = (np.hypot(cx, cy) / r, np.array([cx, cy]), r, cx * e1 + cy * e2)
        floor = {k: min_offset for k in range(bins)}
        if consistent is not None:
            weak = {k: p for (bb, k), p in passing.items() if bb == b and p[0] >= consistent[0]}
            if len(weak) >= consistent[1]:
                mean = np.mean([p[1] for p in weak.values()], axis=0)
                if all(np.linalg.norm(p[1] - mean) <= consistent[2] * p[2] for p in weak.values()):
                    floor = {k: consistent[0] for k in range(bins)}
        for k in range(bins):
            if (b, k) in passing and passing[b, k][0] >= floor[k]:
                out[b, k] = passing[b, k][3]
                trusted[b, k] = True
    if bone_child is None or extend_sibling_angle is None:
        return out
    # Continuations and the bones the extension may enter.
    continuation = {}
    for p in range(count):
        kids = [c for c in range(count) if fits[p] and fits[c] and bone_child[p] >= 0 and bone_joint[c] == bone_child[p]
                and units[p] @ units[c] >= np.cos(np.radians(sibling_angle))]
        if len(kids) == 1:
            continuation[p] = kids[0]
    parent_of = {c: p for p, c in continuation.items()}
    eligible = fits.copy()
    for b in range(count):
        for k in range(count):
            if k != b and candidate[k] and bone_joint[k] == bone_joint[b] and np.linalg.norm(units[k]) > 0 \
                    and units[b] @ units[k] >= np.cos(np.radians(extend_sibling_angle)):
                eligible[b] = False
    while True:
        taken = {}
        for b in range(count):
            if not eligible[b]:
                continue
            for k in range(bins):
                if trusted[b, k]:
                    continue
                sources = [(b, k - 1) if k > 0 else None, (b, k + 1) if k < bins - 1 else None,
                           (parent_of[b], bins - 1) if k == 0 and b in parent_of else None,
                           (continuation[b], 0) if k == bins - 1 and b in continuation else None]
                offset = np.asarray(points, float)[rows_of[b, k]] - np.asarray(attach, float)[rows_of[b, k]]
                best = None
                for source in sources:
                    if source is None or not trusted[source]:
                        continue
                    centre = out[source] - (out[source] @ units[b]) * units[b]
                    distance = np.linalg.norm(offset - centre, axis=1)
                    mean = distance.mean() if len(distance) else 0.0
                    rms = np.sqrt(np.mean((distance - mean) ** 2)) if len(distance) else 0.0
                    if rms <= roundness * mean and (best is None or rms < best[0]):
                        best = (rms, centre)
                if best is not None:
                    taken[b, k] = best[1]
        if not taken:
            return out
        for key, centre in taken.items():
            out[key] = centre
            trusted[key] = True


def side_branches(head, tail, candidate, bone_joint, bone_child, sibling_angle):
    """The side branches: candidate bones whose head joint ends exactly one candidate bone (their parent),
    that leave it farther than ``sibling_angle`` degrees from the parent's direction, beside another
    candidate bone that continues the parent within that angle. Returns a set of bone indices."""
    count = len(head)
    length = np.linalg.norm(np.asarray(tail) - np.asarray(head), axis=1)

    def unit(b):
        return (tail[b] - head[b]) / length[b]

    def within(a, b):
        return np.degrees(np.arccos(np.clip(unit(a) @ unit(b), -1, 1))) <= sibling_angle

    out = set()
    for b in range(count):
        if not candidate[b] or length[b] == 0:
            continue
        parents = [p for p in range(count) if candidate[p] and length[p] > 0 and bone_child[p] == bone_joint[b]]
        if len(parents) != 1 or within(b, parents[0]):
            continue
        if any(within(k, parents[0]) for k in range(count)
               if k != b and candidate[k] and length[k] > 0 and bone_joint[k] == bone_joint[b]):
            out.add(b)
    return out


def cap_side_branches(head, tail, candidate, bone_joint, bone_child, radius, sibling_angle, cap_bins):
    """Per bone, its envelope with the first ``cap_bins`` bins of each side branch (:func:`side_branches`)
    capped at the largest first-bin radius of the candidate bones leaving its tail."""
    radius = np.array(radius, float)
    length = np.linalg.norm(np.asarray(tail) - np.asarray(head), axis=1)
    for b in side_branches(head, tail, candidate, bone_joint, bone_child, sibling_angle):
        children = [c for c in range(len(head)) if bone_child[b] >= 0 and candidate[c] and length[c] > 0
                    and bone_joint[c] == bone_child[b]]
        if children:
            cap = max(radius[c, 0] for c in children)
            radius[b, :cap_bins] = np.minimum(radius[b, :cap_bins], cap)
    return radius


def project_visible(points, head, tail, radius, open_end, candidate, candidate_count, tie_tolerance, sees,
                    adjacent=None, centre=None, bone_joint=None, bone_child=None, far_ratio=np.inf):
    """Per vertex (bone, t, attachment, visible, margin, ambiguous): the best-scoring visible bone among the
    ``candidate_count`` best by envelope score (ties: within the tolerance, least overshoot); none
    visible: the best-scoring one, flagged. ``sees(attachment, k)`` -> (visible, ambiguous) for vertex k.
    With ``adjacent`` (bone adjacency), a chosen bone that shares a joint with a hidden nearest bone (plain
    distance, lowest index on ties) gives way to it, flagged, when the chosen attachment lies in the
    chosen bone's half at that shared joint (``bone_joint``/``bone_child`` given with ``adjacent``), and
    the best-scoring bone is kept when the chosen one's attachment is more than ``far_ratio`` times as far."""
    n = len(points)
    out_bone = np.zeros(n, np.int64)
    out_t, out_margin = np.zeros(n), np.zeros(n)
    out_attach = np.zeros((n, 3))
    out_visible = np.zeros(n, np.int64)
    out_ambiguous = np.zeros(n, bool)
    for i in range(n):
        v = np.asarray(points[i], float)
        ranked = []
        for b in range(len(head)):
            if candidate[b]:
                a, t = closest_point_on_segment(v, head[b], tail[b])
                ranked.append((envelope_score(radius, centre, open_end, b, v, a, t), b, a, t))
        ranked.sort(key=lambda item: (item[0], item[1]))
        # Scores this close at the edge of the candidate set may fall either side of it in float32.
        if len(ranked) > candidate_count:
            out_ambiguous[i] |= abs(ranked[candidate_count][0] - ranked[candidate_count - 1][0]) < 1e-5
        best, second = None, np.inf
        seen_keys = []
        for score, b, a, t in ranked[:candidate_count]:
            seen, unsure = sees(a, i)
            out_ambiguous[i] |= unsure
            if not seen:
                continue
            overshoot = _overshoot(v, head[b], tail[b])
            seen_keys.append((score, overshoot, b))
            better = best is None or score < best[0] - tie_tolerance or (
                score <= best[0] + tie_tolerance and overshoot < best[1] - tie_tolerance)
            if better:
                if best is not None:
                    second = min(second, best[0])
                best = (score, overshoot, b, a, t)
            else:
                second = min(second, score)
        if best is not None and adjacent is not None and best[2] != ranked[0][1]:
            # A visible bone far_ratio times as far as the best-scoring (hidden) one gives way to it.
            chosen_distance = np.linalg.norm(v - best[3])
            top_distance = np.linalg.norm(v - ranked[0][2])
            out_ambiguous[i] |= abs(chosen_distance - far_ratio * top_distance) < 1e-5 * max(chosen_distance, 1.0)
            if chosen_distance > far_ratio * top_distance:
                best = None
        if best is not None and adjacent is not None:
            # The nearest bone as closest projection picks it: ties within the tolerance by overshoot.
            plain, plain_key = None, None
            for b in range(len(head)):
                if not candidate[b]:
                    continue
                d, o = np.linalg.norm(v - closest_point_on_segment(v, head[b], tail[b])[0]), _overshoot(v, head[b], tail[b])
                if plain is None or d < plain_key[0] - tie_tolerance or (
                        d <= plain_key[0] + tie_tolerance and o < plain_key[1] - tie_tolerance):
                    if plain is not None:
                        # Decisions this close to the tolerance can go either way in float32.
                        out_ambiguous[i] |= abs(abs(d - plain_key[0]) - tie_tolerance) < 1e-6
                    plain, plain_key = b, (d, o)
            chosen, chosen_t = best[2], best[4]
            shared_at_tail = bone_child[chosen] >= 0 and bone_child[chosen] in (bone_joint[plain], bone_child[plain])
            shared_at_head = bone_joint[chosen] in (bone_joint[plain], bone_child[plain])
            towards = (shared_at_tail and chosen_t >= 0.5) or (shared_at_head and chosen_t <= 0.5)
            out_ambiguous[i] |= abs(chosen_t - 0.5) < 1e-5  # the half, decided in float32
            if plain != best[2] and adjacent[best[2], plain] and towards:
                a, t = closest_point_on_segment(v, head[plain], tail[plain])
                # The hidden nearest bone's own attachment must lie in its half at the shared joint too.
                plain_at_tail = bone_child[plain] >= 0 and bone_child[plain] in (bone_joint[chosen], bone_child[chosen])
                plain_at_head = bone_joint[plain] in (bone_joint[chosen], bone_child[chosen])
                out_ambiguous[i] |= abs(t - 0.5) < 1e-5
                if (plain_at_tail and t >= 0.5) or (plain_at_head and t <= 0.5):
                    seen, unsure = sees(a, i)
                    out_ambiguous[i] |= unsure
                    if not seen:
                        best = None
                        ranked = [(0.0, plain, a, t)]
        if best is not None:
            # Two visible bones equal in score and overshoot within the tolerance: rank order decides.
            out_ambiguous[i] |= any(other != best[2] and abs(sc - best[0]) < tie_tolerance + 1e-5
                                    and abs(ov - best[1]) < tie_tolerance + 1e-5 for sc, ov, other in seen_keys)
        if best is None:
            # Nothing visible: the best-ranked bone, which a float32 near-tie may swap.
            out_ambiguous[i] |= len(ranked) > 1 and abs(ranked[1][0] - ranked[0][0]) < 1e-5
            _, b, a, t = ranked[0]
            out_bone[i], out_t[i], out_attach[i], out_visible[i], out_margin[i] = b, t, a, 0, 0.0
        else:
            score, _, b, a, t = best
            out_bone[i], out_t[i], out_attach[i], out_visible[i] = b, t, a, 1
            out_margin[i] = (second - score) / max(np.linalg.norm(v - a), 1e-20)
    return out_bone, out_t, out_attach, out_visible, out_margin, out_ambiguous


def bone_adjacency(bone_joint, bone_child):
    """Bones sharing a joint (a bone is adjacent to itself)."""
    ends = [{bone_joint[b]} | ({bone_child[b]} if bone_child[b] >= 0 else set()) for b in range(len(bone_joint))]
    return np.array([[bool(ea & eb) for eb in ends] for ea in ends])


def _candidates(i, bone, vertex_bone, neighbours, adjacent):
    skeleton = [c for c in range(len(adjacent)) if adjacent[bone, c] and c != bone]
    return [bone] + skeleton + [vertex_bone[j] for j in neighbours[i]]


def _violations(bone, i, vertex_bone, neighbours, adjacent):
    return sum(1 for j in neighbours[i] if not adjacent[bone, vertex_bone[j]])


def smooth_attachments(attach, pinned, neighbours, step):
    """One uniform Laplacian step; pinned vertices and isolated ones keep theirs."""
    out = np.array(attach, float)
    for i, ring in enumerate(neighbours):
        if not pinned[i] and ring:
            out[i] = attach[i] + step * (np.mean([attach[j] for j in ring], axis=0) - attach[i])
    return out


def reproject_attachments(points, triangles, face_component, vertex_component, smoothed, pinned, neighbours, adjacent,
                          head, tail, candidate, switch_bones, epsilon, vertex_bone, vertex_t, attach):
    """B1's reprojection: the nearest bone of C (only the own bone unless ``switch_bones``) to the smoothed
    point that adds no adjacency violation, taken when it sees the vertex."""
    n = len(points)
    bone_out, t_out, attach_out = np.array(vertex_bone), np.array(vertex_t, float), np.array(attach, float)
    for i in range(n):
        if pinned[i]:
            continue
        bone = vertex_bone[i]
        allowed = _violations(bone, i, vertex_bone, neighbours, adjacent)
        options = _candidates(i, bone, vertex_bone, neighbours, adjacent) if switch_bones else [bone]
        pick = None
        for c in options:
            if candidate[c] and _violations(c, i, vertex_bone, neighbours, adjacent) <= allowed:
                a, t = closest_point_on_segment(np.asarray(smoothed[i], float), head[c], tail[c])
                key = (np.linalg.norm(smoothed[i] - a), c)
                if pick is None or key < pick[0]:
                    pick = (key, c, a, t)
        if pick is not None and sees_vertex(points, triangles, face_component, vertex_component, pick[2], i, epsilon)[0]:
            bone_out[i], attach_out[i], t_out[i] = pick[1], pick[2], pick[3]
    return bone_out, t_out, attach_out


def bone_hops(adjacent):
    """Fewest steps between bones through shared joints (Floyd-Warshall); len(adjacent) if unreachable."""
    count = len(adjacent)
    hops = np.where(adjacent, 1, count).astype(np.int64)
    np.fill_diagonal(hops, 0)
    for k in range(count):
        hops = np.minimum(hops, hops[:, k:k + 1] + hops[k:k + 1, :])
    return np.minimum(hops, count)


def _excess_hops(bone, i, vertex_bone, neighbours, hops):
    return sum(max(int(hops[bone, vertex_bone[j]]) - 1, 0) for j in neighbours[i])


def repair_adjacency(points, triangles, face_component, vertex_component, neighbours, adjacent, head, tail, radius,
                     open_end, candidate, epsilon, vertex_bone, vertex_t, attach, centre=None, bone_joint=None):
    """One repair round. Proposal: a vertex on a violation picks the bone of C leaving the fewest excess
    skeleton hops to its neighbours' bones (best envelope score, then lowest index, among equals) if fewer
    than now and visible; its gain is twice the hops removed, plus 1 when the picked bone has the same
    driving joint (``bone_joint``) as the vertex's; its loss is the picked bone's envelope score minus the
    current bone's. A proposal is taken when no neighbour has a larger gain, or an equal one and a smaller
    loss, or equal both and a lower index. Returns (bone, t, attachment, taken)."""
    n = len(points)
    hops = bone_hops(adjacent)
    proposal = {}
    gain = np.zeros(n, np.int64)
    loss = np.zeros(n)
    for i in range(n):
        bone = vertex_bone[i]
        current = _excess_hops(bone, i, vertex_bone, neighbours, hops)
        if current == 0:
            continue
        v = np.asarray(points[i], float)
        pick = None
        for c in _candidates(i, bone, vertex_bone, neighbours, adjacent)[1:]:
            if not candidate[c] or c == bone:
                continue
            count = _excess_hops(c, i, vertex_bone, neighbours, hops)
            a, t = closest_point_on_segment(v, head[c], tail[c])
            score = envelope_score(radius, centre, open_end, c, v, a, t)
            key = (count, score, c)
            if count < current and (pick is None or key < pick[0]) and sees_vertex(
                    points, triangles, face_component, vertex_component, a, i, epsilon)[0]:
                pick = (key, c, a, t)
        if pick is not None:
            proposal[i] = pick
            # Twice the hops removed, plus 1 when the move keeps the vertex's driving joint.
            gain[i] = 2 * (current - pick[0][0]) + int(bone_joint is not None and bone_joint[pick[1]] == bone_joint[bone])
            loss[i] = pick[0][1] - envelope_score(radius, centre, open_end, bone, v, np.asarray(attach[i], float), vertex_t[i])
    bone_out, t_out, attach_out = np.array(vertex_bone), np.array(vertex_t, float), np.array(attach, float)
    taken = np.zeros(n, np.int64)
    for i, pick in proposal.items():
        if all(not (gain[j] > gain[i] or (gain[j] == gain[i] and (loss[j] < loss[i] or (loss[j] == loss[i] and j < i))))
               for j in neighbours[i]):
            bone_out[i], attach_out[i], t_out[i], taken[i] = pick[1], pick[2], pick[3], 1
    return bone_out, t_out, attach_out, taken


def binding_edges(edges, points, attach, vertex_bone, vertex_t, adjacent, head, tail):
    """METHOD.md 5.5 per edge: (gap ratio, adjacency violation, t-ordering flip)."""
    gap, violation, flip = [], [], []
    for i, j in edges:
        span = points[j] - points[i]
        length = np.linalg.norm(span)
        gap.append(np.linalg.norm(attach[j] - attach[i]) / max(length, 1e-20))
        bi, bj = vertex_bone[i], vertex_bone[j]
        violation.append(int(bi != bj and not adjacent[bi, bj]))
        flipped = 0
        if bi == bj and np.linalg.norm(tail[bi] - head[bi]) > 0:
            along = span @ (tail[bi] - head[bi]) / np.linalg.norm(tail[bi] - head[bi])
            if abs(along) > 0.5 * length and (vertex_t[j] - vertex_t[i]) * along < 0:
                flipped = 1
        flip.append(flipped)
    return np.array(gap), np.array(violation), np.array(flip)


def mesh_topology(vertex_count, triangles):
    """(face_start, face, neighbour_start, neighbour, edges): vertex -> faces in face order, vertex ->
    distinct neighbours in increasing order (no self loops), sorted unique edges u < v."""
    tris = np.asarray(triangles, np.int64).reshape(-1, 3)
    faces = [[] for _ in range(vertex_count)]
    neighbours = [set() for _ in range(vertex_count)]
    for f, tri in enumerate(tris):
        for k in range(3):
            faces[tri[k]].append(f)
            u, v = tri[k], tri[(k + 1) % 3]
            if u != v:
                neighbours[u].add(v)
                neighbours[v].add(u)
    face_start = np.concatenate([[0], np.cumsum([len(f) for f in faces])])
    rows = [sorted(s) for s in neighbours]
    neighbour_start = np.concatenate([[0], np.cumsum([len(r) for r in rows])])
    edges = sorted((u, v) for u, row in enumerate(rows) for v in row if u < v)
    return (face_start, np.array([f for row in faces for f in row], np.int64), neighbour_start,
            np.array([v for row in rows for v in row], np.int64), np.array(edges, np.int64).reshape(-1, 2))


def twist_split_joints(bones, skeleton, max_angle_degrees=45.0, side_branch_angle=45.0):
    """Joints whose twist is spread along their parent bone: they have a parent bone (a candidate pair
    bone ending at them), and either no candidate bone of their own of positive length or one within
    ``max_angle_degrees`` of the parent bone at rest, and that parent bone is not a side branch
    (:func:`side_branches` with ``side_branch_angle``)."""
    splits = np.zeros(skeleton.joint_count, bool)
    for j in range(skeleton.joint_count):
        parents = [b for b in range(bones.bone_count) if bones.bone_child[b] == j and bones.bone_candidate[b]]
        if not parents:
            continue
        p = parents[-1]
        parent_axis = bones.bone_tail[p] - bones.bone_head[p]
        own = 0
        for b in range(bones.bone_count):
            axis = bones.bone_tail[b] - bones.bone_head[b]
            if bones.bone_joint[b] == j and bones.bone_candidate[b] and np.linalg.norm(axis) > 0:
                own += 1
                cos = axis @ parent_axis / (np.linalg.norm(axis) * np.linalg.norm(parent_axis))
                if cos >= np.cos(np.radians(max_angle_degrees)):
                    splits[j] = True
        if own == 0:
            splits[j] = True
    # Not at the end of a side branch (a clavicle beside the neck).
    for b in side_branches(bones.bone_head, bones.bone_tail, bones.bone_candidate, bones.bone_joint, bones.bone_child,
                           side_branch_angle):
        if bones.bone_child[b] >= 0:
            splits[bones.bone_child[b]] = False
    return splits



def doubtful_flags(points, attach, vertex_bone, vertex_t, rings, adjacent, head, tail, candidate, inner_end, radius,
                   open_end, clamp_overshoot, runner_up_margin, zones=None):
    """Per vertex the doubtful bits of flag_doubtful_vertices_kernel, one vertex and one bone at a time:
    1 t clamped at an inner end (inner_end bit 1 at t = 0, bit 2 at t = 1) and the vertex past it by more
    than clamp_overshoot |v - a|; 2 a candidate bone not adjacent to the vertex's own with envelope score
    d - r(t) within runner_up_margin |v - a| of its own, or better; 4 a neighbour on a non-adjacent bone;
    with ``zones`` = (rho_plus, rho_minus, joint_parent_bone, bone_joint, bone_child), 8: the vertex or a
    neighbour attached in a joint's smoothing zone (t < rho+ at a head joint that has a parent bone,
    1 - t < rho- at a tail joint) and the other's bone not starting or ending at that joint."""
    def zone_joints(b, t):
        rho_plus, rho_minus, joint_parent_bone, bone_joint, bone_child = zones
        out = []
        if joint_parent_bone[bone_joint[b]] >= 0 and t < rho_plus[b]:
            out.append(bone_joint[b])
        if bone_child[b] >= 0 and 1 - t < rho_minus[b]:
            out.append(bone_child[b])
        return out

    def touches(b, j):
        return zones[3][b] == j or zones[4][b] == j

    flags = np.zeros(len(points), np.int32)
    for i, v in enumerate(points):
        b = int(vertex_bone[i])
        if b < 0:
            continue
        bound = np.linalg.norm(v - attach[i])
        t = float(vertex_t[i])
        at_inner = (t <= 0 and inner_end[b] & 1) or (t >= 1 and inner_end[b] & 2)
        if at_inner and _overshoot(v, head[b], tail[b]) > clamp_overshoot * bound:
            flags[i] |= 1
        reach = bound - envelope_radius(radius, open_end, b, t) + runner_up_margin * bound
        for c in range(len(head)):
            if candidate[c] and not adjacent[b, c]:
                a, tc = closest_point_on_segment(v, head[c], tail[c])
                if np.linalg.norm(v - a) - envelope_radius(radius, open_end, c, tc) <= reach:
                    flags[i] |= 2
        if any(vertex_bone[j] >= 0 and not adjacent[b, vertex_bone[j]] for j in rings[i]):
            flags[i] |= 4
        if zones is not None:
            for j in rings[i]:
                o = int(vertex_bone[j])
                if o < 0:
                    continue
                if any(not touches(o, z) for z in zone_joints(b, t)) or any(
                        not touches(b, z) for z in zone_joints(o, float(vertex_t[j]))):
                    flags[i] |= 8
    return flags
