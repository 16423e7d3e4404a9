"""Per-vertex metric kernels for heat maps (``warpdeform render --color metric:NAME``).

Every kernel runs one thread per vertex. Adjacency comes as CSR arrays: ``offsets`` (vertex_count + 1,)
int32 and a flat index array, vertex i's entries being ``[offsets[i], offsets[i + 1])``. Points are
float32 vec3 in one space (skeleton space in the render job); results are float32.
"""

import warp as wp

from warpdeform.kernels.math import closest_t_on_segment

wp.set_module_options({"enable_backward": False})


@wp.kernel
def measure_edge_strain_kernel(
    rest_points: wp.array[wp.vec3],
    posed_points: wp.array[wp.vec3],
    neighbour_offsets: wp.array[wp.int32],
    neighbours: wp.array[wp.int32],
    # outputs
    strain_out: wp.array[float],
):
    # Mean over the vertex's edges of posed length / rest length, minus 1 (0: no stretch). Edges of
    # zero rest length carry no strain and are skipped; a vertex with none gets 0.
    i = wp.tid()
    total = float(0.0)
    count = int(0)
    for k in range(neighbour_offsets[i], neighbour_offsets[i + 1]):
        j = neighbours[k]
        rest_length = wp.length(rest_points[j] - rest_points[i])
        if rest_length > 0.0:
            total += wp.length(posed_points[j] - posed_points[i]) / rest_length
            count += 1
    strain = float(0.0)
    if count > 0:
        strain = total / float(count) - 1.0
    strain_out[i] = strain


@wp.kernel
def measure_point_distance_kernel(
    points_a: wp.array[wp.vec3],
    points_b: wp.array[wp.vec3],
    # outputs
    distance_out: wp.array[float],
):
    # |a_i - b_i|: how far one method's vertex lies from another's (distance to LBS).
    i = wp.tid()
    distance_out[i] = wp.length(points_a[i] - points_b[i])


@wp.func
def closest_segment(point: wp.vec3, heads: wp.array[wp.vec3], tails: wp.array[wp.vec3]) -> wp.vec2:
    """(segment index, t) of the segment point heads[s] + t (tails[s] - heads[s]) closest to ``point``,
    the index stored as a float (exact below 2^24 segments)."""
    best = float(3.0e38)
    best_segment = float(0.0)
    best_t = float(0.0)
    for s in range(heads.shape[0]):
        t = closest_t_on_segment(point, heads[s], tails[s])
        distance = wp.length(point - (heads[s] + t * (tails[s] - heads[s])))
        if distance < best:
            best = distance
            best_segment = float(s)
            best_t = t
    return wp.vec2(best_segment, best_t)


@wp.kernel
def measure_skeleton_bulge_kernel(
    rest_points: wp.array[wp.vec3],
    posed_points: wp.array[wp.vec3],
    rest_heads: wp.array[wp.vec3],
    rest_tails: wp.array[wp.vec3],
    posed_heads: wp.array[wp.vec3],
    posed_tails: wp.array[wp.vec3],
    # outputs
    bulge_out: wp.array[float],
):
    # Distance to the posed skeleton / distance to the rest skeleton, minus 1: > 0 where the surface
    # swells away from the bones, < 0 where it collapses towards them (the per-vertex form of the zone
    # bulge and dip of warpdeform.quality). A vertex on the rest skeleton gets 0.
    i = wp.tid()
    rest_best = float(3.0e38)
    posed_best = float(3.0e38)
    for s in range(rest_heads.shape[0]):
        t_rest = closest_t_on_segment(rest_points[i], rest_heads[s], rest_tails[s])
        rest_best = wp.min(rest_best, wp.length(rest_points[i] - (rest_heads[s] + t_rest * (rest_tails[s] - rest_heads[s]))))
        t_posed = closest_t_on_segment(posed_points[i], posed_heads[s], posed_tails[s])
        posed_best = wp.min(posed_best, wp.length(posed_points[i] - (posed_heads[s] + t_posed * (posed_tails[s] - posed_heads[s]))))
    bulge = float(0.0)
    if rest_best > 0.0:
        bulge = posed_best / rest_best - 1.0
    bulge_out[i] = bulge


@wp.kernel
def measure_fan_volume_change_kernel(
    rest_points: wp.array[wp.vec3],
    posed_points: wp.array[wp.vec3],
    triangles: wp.array[wp.vec3i],
    triangle_offsets: wp.array[wp.int32],
    vertex_triangles: wp.array[wp.int32],
    rest_heads: wp.array[wp.vec3],
    rest_tails: wp.array[wp.vec3],
    posed_heads: wp.array[wp.vec3],
    posed_tails: wp.array[wp.vec3],
    # outputs
    change_out: wp.array[float],
):
    # Local volume change of vertex i: the signed volume of the tetrahedra joining its incident
    # triangles to its anchor, the closest point of the skeleton at rest (segment s, parameter t),
    # posed / rest - 1. The posed anchor is the same (s, t) on the posed segment, so rigid motion of a
    # bone's region changes nothing. A fan of (near) zero rest volume, |V| <= 1e-12, gets 0.
    i = wp.tid()
    found = closest_segment(rest_points[i], rest_heads, rest_tails)
    s = int(found[0])
    t = found[1]
    rest_anchor = rest_heads[s] + t * (rest_tails[s] - rest_heads[s])
    posed_anchor = posed_heads[s] + t * (posed_tails[s] - posed_heads[s])
    rest_volume = float(0.0)
    posed_volume = float(0.0)
    for k in range(triangle_offsets[i], triangle_offsets[i + 1]):
        tri = triangles[vertex_triangles[k]]
        a = rest_points[tri[0]] - rest_anchor
        b = rest_points[tri[1]] - rest_anchor
        c = rest_points[tri[2]] - rest_anchor
        rest_volume += wp.dot(a, wp.cross(b, c)) / 6.0
        a = posed_points[tri[0]] - posed_anchor
        b = posed_points[tri[1]] - posed_anchor
        c = posed_points[tri[2]] - posed_anchor
        posed_volume += wp.dot(a, wp.cross(b, c)) / 6.0
    change = float(0.0)
    if wp.abs(rest_volume) > 1.0e-12:
        change = posed_volume / rest_volume - 1.0
    change_out[i] = change
