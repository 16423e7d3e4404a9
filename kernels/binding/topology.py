"""Mesh connectivity as CSR arrays, built on the device (vertex -> faces, vertex -> neighbours, edges).

Keys are sorted with ``warp.utils.radix_sort_pairs`` and prefix sums come from ``warp.utils.array_scan``;
the kernels here only emit keys and compact sorted runs. Rows come out sorted (faces and neighbours in
increasing index), so the result does not depend on the device or on thread scheduling.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def emit_corner_keys_kernel(
    triangles: wp.array2d[wp.int32],
    # outputs
    corner_vertex: wp.array[wp.int32],
    corner_face: wp.array[wp.int32],
    vertex_face_count: wp.array[wp.int32],
):
    # One key per triangle corner: its vertex, carrying the face (sorted stably, faces stay in order).
    f, k = wp.tid()
    v = triangles[f, k]
    corner_vertex[3 * f + k] = v
    corner_face[3 * f + k] = f
    wp.atomic_add(vertex_face_count, v, 1)


@wp.kernel
def emit_half_edge_keys_kernel(
    triangles: wp.array2d[wp.int32],
    vertex_count: int,
    # outputs
    half_edge_key: wp.array[wp.int64],
):
    # Both directions of each triangle side as u * vertex_count + v (so sorting groups by u, then v).
    f, k = wp.tid()
    u = wp.int64(triangles[f, k])
    v = wp.int64(triangles[f, (k + 1) % 3])
    n = wp.int64(vertex_count)
    half_edge_key[6 * f + 2 * k] = u * n + v
    half_edge_key[6 * f + 2 * k + 1] = v * n + u


@wp.kernel
def mark_distinct_half_edges_kernel(
    sorted_key: wp.array[wp.int64],
    vertex_count: int,
    # outputs
    keep: wp.array[wp.int32],
):
    # 1 for the first of each run of equal keys, unless it joins a vertex to itself (a degenerate side).
    i = wp.tid()
    key = sorted_key[i]
    n = wp.int64(vertex_count)
    first = i == 0
    if not first:
        first = sorted_key[i - 1] != key
    keep[i] = 0
    if first and key // n != key % n:
        keep[i] = 1


@wp.kernel
def compact_half_edges_kernel(
    sorted_key: wp.array[wp.int64],
    keep: wp.array[wp.int32],
    position: wp.array[wp.int32],
    vertex_count: int,
    # outputs
    neighbour: wp.array[wp.int32],
    neighbour_count: wp.array[wp.int32],
    is_edge: wp.array[wp.int32],
):
    # Distinct half-edges in sorted order: neighbour v of u, a count per u, and whether u < v (an edge).
    i = wp.tid()
    if keep[i] != 0:
        n = wp.int64(vertex_count)
        u = int(sorted_key[i] // n)
        v = int(sorted_key[i] % n)
        slot = position[i]
        neighbour[slot] = v
        wp.atomic_add(neighbour_count, u, 1)
        is_edge[slot] = 0
        if u < v:
            is_edge[slot] = 1


@wp.kernel
def compact_edges_kernel(
    sorted_key: wp.array[wp.int64],
    keep: wp.array[wp.int32],
    position: wp.array[wp.int32],
    is_edge: wp.array[wp.int32],
    edge_position: wp.array[wp.int32],
    vertex_count: int,
    # outputs
    edges: wp.array[wp.vec2i],
):
    # Undirected edges (u < v) in (u, v) order.
    i = wp.tid()
    if keep[i] != 0:
        slot = position[i]
        if is_edge[slot] != 0:
            n = wp.int64(vertex_count)
            edges[edge_position[slot]] = wp.vec2i(int(sorted_key[i] // n), int(sorted_key[i] % n))
