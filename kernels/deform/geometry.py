"""Mesh geometry kernels: polygon normals (Newell), gathered normals per vertex/corner/face, extent.

Each runs one thread per element (face, normal element, extent part) looping over a block of
``frame_count`` frames stored one after another: frame f's points start at entry ``f * point_count`` of
``points``, its face normals at ``f * face_count``, its element normals at ``f * element_count`` and its
extent parts at ``f * part_count``."""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def compute_face_normal_kernel(
    first_face: int,
    frame_count: int,
    points: wp.array[wp.vec3],
    point_count: int,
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
    face_count = face_start.shape[0] - 1
    for frame in range(frame_count):
        row = frame * point_count
        origin = points[row + face_vertex_indices[start]]
        normal = wp.vec3(0.0, 0.0, 0.0)
        for c in range(start + 1, end - 1):
            normal += wp.cross(points[row + face_vertex_indices[c]] - origin,
                               points[row + face_vertex_indices[c + 1]] - origin)
        face_normal[frame * face_count + f] = (0.5 * orientation_sign) * normal


@wp.kernel
def gather_normal_kernel(
    first_element: int,
    frame_count: int,
    face_normal: wp.array[wp.vec3],
    face_count: int,
    element_face_start: wp.array[wp.int32],
    element_face: wp.array[wp.int32],
    fallback_normal: wp.array[wp.vec3],
    # outputs
    element_normal: wp.array[wp.vec3],
):
    # One thread per normal element (point, face corner or face) sums the faces of its smoothing group.
    e = first_element + wp.tid()
    element_count = element_face_start.shape[0] - 1
    for frame in range(frame_count):
        face_row = frame * face_count
        normal = wp.vec3(0.0, 0.0, 0.0)
        for k in range(element_face_start[e], element_face_start[e + 1]):
            normal += face_normal[face_row + element_face[k]]
        out = frame * element_count + e
        length = wp.length(normal)
        if length > 0.0:
            element_normal[out] = normal / length
        else:
            element_normal[out] = fallback_normal[e]


@wp.kernel
def expand_normal_kernel(
    first_element: int,
    frame_count: int,
    group_normal: wp.array[wp.vec3],
    group_count: int,
    element_group: wp.array[wp.int32],
    fallback_normal: wp.array[wp.vec3],
    # outputs
    element_normal: wp.array[wp.vec3],
):
    # A face corner takes its smoothing group's normal (gather_normal_kernel's, zero where the group's
    # faces cancel), else its own fallback.
    e = first_element + wp.tid()
    group = element_group[e]
    for frame in range(frame_count):
        normal = group_normal[frame * group_count + group]
        if normal == wp.vec3(0.0, 0.0, 0.0):
            normal = fallback_normal[e]
        element_normal[frame * element_group.shape[0] + e] = normal


@wp.kernel
def compute_extent_part_kernel(
    first_part: int,
    frame_count: int,
    points: wp.array[wp.vec3],
    point_count: int,
    part_size: int,
    # outputs
    part_min: wp.array[wp.vec3],
    part_max: wp.array[wp.vec3],
):
    # Each thread reduces one part of part_size points in order and stores its bounds; the host folds the
    # parts in order (MeshGeometry.block_extents). No atomics, so parts can run on several CPU threads.
    # Explicit comparisons, not wp.min / wp.max (whose signed-zero ties differ between the CPU and CUDA):
    # an equal value keeps the earlier one and NaN never compares, so every device and every split gives
    # the bits of one sequential pass from +-inf.
    part = first_part + wp.tid()
    start = part * part_size
    end = wp.min(start + part_size, point_count)
    part_count = (point_count + part_size - 1) // part_size
    inf = float(wp.inf)
    for frame in range(frame_count):
        row = frame * point_count
        low = wp.vec3(inf, inf, inf)
        high = wp.vec3(-inf, -inf, -inf)
        for i in range(start, end):
            p = points[row + i]
            for axis in range(3):
                if p[axis] < low[axis]:
                    low[axis] = p[axis]
                if p[axis] > high[axis]:
                    high[axis] = p[axis]
        part_min[frame * part_count + part] = low
        part_max[frame * part_count + part] = high
