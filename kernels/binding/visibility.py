"""Visibility of a vertex from a point (METHOD.md 5.2, 5.5): rays against the bind mesh's own
connected component (``SurfaceQuery``, one BVH per component)."""

import warp as wp

from warpdeform.kernels.records import SurfaceQuery

wp.set_module_options({"enable_backward": False})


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


@wp.func
def sees_vertex_from_bone(
    surface: SurfaceQuery,
    origin: wp.vec3,
    target: wp.vec3,
    target_vertex: int,
    epsilon: float,
    bone: int,
    seen_cache: wp.array2d[wp.int32],
) -> int:
    """:func:`sees_vertex` for the ray from ``bone``'s attachment ``origin`` of the vertex, remembered in the
    vertex's row of ``seen_cache`` (entries ``2 * bone + seen``, -1 empty, filled from the left): the ray
    depends only on the vertex and the bone, so later projections of one bind (new envelopes, same bones
    and surface) reuse it instead of casting it again. A full row casts without remembering. Only the
    vertex's own thread touches its row."""
    slot = int(-1)
    for k in range(seen_cache.shape[1]):
        entry = seen_cache[target_vertex, k]
        if entry < 0:
            slot = k
            break
        if entry // 2 == bone:
            return entry - 2 * bone
    seen = sees_vertex(surface, origin, target, target_vertex, epsilon)
    if slot >= 0:
        seen_cache[target_vertex, slot] = 2 * bone + seen
    return seen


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
def count_ray_crossings_kernel(
    surface: SurfaceQuery,
    query_vertex: wp.array[wp.int32],
    query_origin: wp.array[wp.vec3],
    query_direction: wp.array[wp.vec3],
    step: float,
    max_crossings: int,
    # outputs
    query_crossings: wp.array[wp.int32],
    query_first: wp.array[float],
):
    # Faces of the vertex's component that the ray origin + s direction (s > 0, unit direction) crosses,
    # counted up to max_crossings (the parity says whether the origin is inside a closed component), and
    # the distance to the first (-1 when none). Each hit is stepped past by ``step``.
    k = wp.tid()
    component = surface.vertex_component[query_vertex[k]]
    query_crossings[k] = 0
    query_first[k] = -1.0
    if component < 0:
        return
    direction = query_direction[k]
    origin = query_origin[k]
    count = int(0)
    for _ in range(max_crossings):
        query = wp.mesh_query_ray(surface.component_mesh[component], origin, direction, 1.0e30)
        if not query.result:
            break
        if count == 0:
            query_first[k] = query.t
        count += 1
        origin = origin + (query.t + step) * direction
    query_crossings[k] = count
