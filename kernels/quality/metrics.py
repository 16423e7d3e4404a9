"""Quality-metric kernels (METHOD.md section 7): distances to the skeleton, signed volumes,
self-intersecting triangle pairs (BVH broad phase), ray thickness probes, dihedral angles."""

import warp as wp

from warpdeform.kernels.math import distance_to_segment

wp.set_module_options({"enable_backward": False})


@wp.kernel
def measure_segment_distance_kernel(
    points: wp.array[wp.vec3],
    segment_head: wp.array[wp.vec3],
    segment_tail: wp.array[wp.vec3],
    # outputs
    distance_out: wp.array[float],
):
    # Distance from each point to the union of the segments (the posed or rest skeleton).
    i = wp.tid()
    v = points[i]
    best = float(3.0e38)
    for s in range(segment_head.shape[0]):
        best = wp.min(best, distance_to_segment(v, segment_head[s], segment_tail[s]))
    distance_out[i] = best


@wp.kernel
def measure_bone_axis_distance_kernel(
    points: wp.array[wp.vec3],
    vertex_bone: wp.array[wp.int32],
    bone_head: wp.array[wp.vec3],
    bone_tail: wp.array[wp.vec3],
    # outputs
    distance_out: wp.array[float],
):
    # Distance from each point to the infinite line of its own bone (candy-wrapper radius).
    i = wp.tid()
    b = vertex_bone[i]
    head = bone_head[b]
    axis = bone_tail[b] - head
    offset = points[i] - head
    length = wp.length(axis)
    if length > 0.0:
        axis = axis / length
        offset = offset - wp.dot(offset, axis) * axis
    distance_out[i] = wp.length(offset)


@wp.kernel
def compute_triangle_volume_kernel(
    points: wp.array[wp.vec3],
    triangles: wp.array[wp.vec3i],
    reference: wp.array[wp.vec3],
    # outputs
    volume_out: wp.array[float],
):
    # Signed volume of the tetrahedron (reference, a, b, c); summed over a closed surface it is the
    # enclosed volume (divergence theorem) whatever the reference point.
    f = wp.tid()
    tri = triangles[f]
    r = reference[f]
    a = points[tri[0]] - r
    b = points[tri[1]] - r
    c = points[tri[2]] - r
    volume_out[f] = wp.dot(a, wp.cross(b, c)) / 6.0


@wp.func
def segment_hits_triangle(o: wp.vec3, e: wp.vec3, v0: wp.vec3, v1: wp.vec3, v2: wp.vec3) -> int:
    """Moller-Trumbore: 1 if the segment o -> o + e crosses triangle (v0, v1, v2), else 0 (coplanar: 0)."""
    e1 = v1 - v0
    e2 = v2 - v0
    h = wp.cross(e, e2)
    det = wp.dot(e1, h)
    hit = int(0)
    # Scale-free parallel test: float32 rounding leaves |det| ~ 1e-9 of its scale for coplanar edges.
    if wp.abs(det) > 1.0e-6 * wp.length(e) * wp.length(e1) * wp.length(e2):
        inv = 1.0 / det
        s = o - v0
        u = wp.dot(s, h) * inv
        q = wp.cross(s, e1)
        w = wp.dot(e, q) * inv
        t = wp.dot(e2, q) * inv
        if u >= 0.0 and w >= 0.0 and u + w <= 1.0 and t >= 0.0 and t <= 1.0:
            hit = 1
    return hit


@wp.kernel
def find_intersecting_triangles_kernel(
    mesh: wp.uint64,
    points: wp.array[wp.vec3],
    triangles: wp.array[wp.vec3i],
    max_pairs: int,
    # outputs
    pair_count: wp.array[wp.int32],
    pairs: wp.array[wp.vec2i],
):
    # Broad phase: the BVH of the posed mesh returns faces whose boxes overlap this one's; narrow phase:
    # some edge of either triangle pierces the other. Pairs sharing a vertex are adjacent, not counted.
    f = wp.tid()
    tri = triangles[f]
    a = points[tri[0]]
    b = points[tri[1]]
    c = points[tri[2]]
    lower = wp.min(wp.min(a, b), c)
    upper = wp.max(wp.max(a, b), c)
    query = wp.mesh_query_aabb(mesh, lower, upper)
    g = int(0)
    while wp.mesh_query_aabb_next(query, g):
        if g > f:
            other = triangles[g]
            shared = False
            for k in range(3):
                for m in range(3):
                    if tri[k] == other[m]:
                        shared = True
            if not shared:
                p = points[other[0]]
                q = points[other[1]]
                r = points[other[2]]
                hits = segment_hits_triangle(a, b - a, p, q, r) + segment_hits_triangle(b, c - b, p, q, r)
                hits += segment_hits_triangle(c, a - c, p, q, r) + segment_hits_triangle(p, q - p, a, b, c)
                hits += segment_hits_triangle(q, r - q, a, b, c) + segment_hits_triangle(r, p - r, a, b, c)
                if hits > 0:
                    slot = wp.atomic_add(pair_count, 0, 1)
                    if slot < max_pairs:
                        pairs[slot] = wp.vec2i(f, g)


@wp.kernel
def cast_rays_kernel(
    mesh: wp.uint64,
    origins: wp.array[wp.vec3],
    directions: wp.array[wp.vec3],
    max_distance: float,
    # outputs
    distance_out: wp.array[float],
):
    # First hit along each ray (either side of a face counts); -1 when nothing is hit.
    i = wp.tid()
    query = wp.mesh_query_ray(mesh, origins[i], wp.normalize(directions[i]), max_distance)
    if query.result:
        distance_out[i] = query.t
    else:
        distance_out[i] = -1.0


@wp.kernel
def compute_dihedral_angle_kernel(
    points: wp.array[wp.vec3],
    triangles: wp.array[wp.vec3i],
    edge_faces: wp.array[wp.vec2i],
    # outputs
    angle_out: wp.array[float],
):
    # Angle between the normals of the two faces of an interior edge (0 = flat), in radians.
    e = wp.tid()
    faces = edge_faces[e]
    t0 = triangles[faces[0]]
    t1 = triangles[faces[1]]
    n0 = wp.cross(points[t0[1]] - points[t0[0]], points[t0[2]] - points[t0[0]])
    n1 = wp.cross(points[t1[1]] - points[t1[0]], points[t1[2]] - points[t1[0]])
    l0 = wp.length(n0)
    l1 = wp.length(n1)
    if l0 > 0.0 and l1 > 0.0:
        angle_out[e] = wp.acos(wp.clamp(wp.dot(n0, n1) / (l0 * l1), -1.0, 1.0))
    else:
        angle_out[e] = 0.0
