"""Mesh geometry kernels: polygon normals (Newell), gathered normals per vertex/corner/face, extent."""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def compute_face_normal_kernel(
    first_face: int,
    points: wp.array[wp.vec3],
    face_start: wp.array[wp.int32],
    face_vertex_indices: wp.array[wp.int32],
    orientation_sign: float,
    # outputs
    face_normal: wp.array[wp.vec3],
):
    # Newell's method about the first corner: an area-weighted normal of any planar or non-planar polygon.
    f = first_face + wp.tid()
    start = face_start[f]
    end = face_start[f + 1]
    origin = points[face_vertex_indices[start]]
    normal = wp.vec3(0.0, 0.0, 0.0)
    for c in range(start + 1, end - 1):
        normal += wp.cross(points[face_vertex_indices[c]] - origin, points[face_vertex_indices[c + 1]] - origin)
    face_normal[f] = (0.5 * orientation_sign) * normal


@wp.kernel
def gather_normal_kernel(
    first_element: int,
    face_normal: wp.array[wp.vec3],
    element_face_start: wp.array[wp.int32],
    element_face: wp.array[wp.int32],
    fallback_normal: wp.array[wp.vec3],
    # outputs
    element_normal: wp.array[wp.vec3],
):
    # One thread per normal element (point, face corner or face) sums the faces of its smoothing group.
    e = first_element + wp.tid()
    normal = wp.vec3(0.0, 0.0, 0.0)
    for k in range(element_face_start[e], element_face_start[e + 1]):
        normal += face_normal[element_face[k]]
    length = wp.length(normal)
    if length > 0.0:
        element_normal[e] = normal / length
    else:
        element_normal[e] = fallback_normal[e]


@wp.kernel
def compute_extent_kernel(
    points: wp.array[wp.vec3],
    chunk_size: int,
    # outputs
    extent_min: wp.array[wp.vec3],
    extent_max: wp.array[wp.vec3],
):
    # Each thread reduces a chunk, then one atomic per chunk: few atomics on CUDA, exact on every device.
    chunk = wp.tid()
    start = chunk * chunk_size
    end = wp.min(start + chunk_size, points.shape[0])
    low = points[start]
    high = points[start]
    for i in range(start + 1, end):
        low = wp.min(low, points[i])
        high = wp.max(high, points[i])
    wp.atomic_min(extent_min, 0, low)
    wp.atomic_max(extent_max, 0, high)


@wp.kernel
def compute_extent_part_kernel(
    first_part: int,
    points: wp.array[wp.vec3],
    part_size: int,
    # outputs
    part_min: wp.array[wp.vec3],
    part_max: wp.array[wp.vec3],
):
    # compute_extent_kernel's chunk loop, each part's bounds stored instead of combined by atomics, so the
    # parts can run on several CPU threads; the host folds them in order (MeshGeometry.extent). wp.min and
    # wp.max keep the earlier operand on ties and skip NaN, so any split in order gives the same bits.
    part = first_part + wp.tid()
    start = part * part_size
    end = wp.min(start + part_size, points.shape[0])
    low = points[start]
    high = points[start]
    for i in range(start + 1, end):
        low = wp.min(low, points[i])
        high = wp.max(high, points[i])
    part_min[part] = low
    part_max[part] = high
