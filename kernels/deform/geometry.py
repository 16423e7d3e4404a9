"""Mesh geometry kernels: polygon normals (Newell), gathered normals per vertex/corner/face, extent.

Each is a 2-D launch over (frames, elements) of a block of frames stored one after another (the
``make_*`` factories also build a one-frame, 1-D form): frame f's
points start at entry ``f * point_count`` of ``points``, its face normals at ``f * face_count``, its
element normals at ``f * element_count`` and its extent parts at ``f * part_count``. The elements may be
several meshes' one after another (a bake's group of meshes): their indices (corners' points, groups'
faces, corners' groups) are then offset into the concatenated arrays, and extent parts end at mesh
boundaries (``part_start``)."""

import functools

import warp as wp

wp.set_module_options({"enable_backward": False})


@functools.cache
def make_compute_face_normal_kernel(block: bool, corners: int = 0, quad_branch: bool = False):
    """``compute_face_normal_kernel`` for a block of frames (``block``: a 2-D launch over (frames, elements)) or for
    one frame (frame 0, a 1-D launch, without the 2-D index's cost). ``corners`` 3 or 4: every face has that
    many corners (face f's from entry ``corners * f``, ``face_start`` unread) and the fan is unrolled, the
    same sums in the same order as the loop over any polygon (``corners`` 0), so the same bits in fewer
    loads and branches; with ``quad_branch`` the loop takes the quads' two steps unrolled (the CPU's
    faster form; on CUDA, where the pass is bound by memory, it measured no faster)."""
    if corners not in (0, 3, 4):
        raise ValueError(f"corners must be 0, 3 or 4, got {corners}")

    @wp.kernel(module="unique", enable_backward=False)
    def compute_face_normal_kernel(
        first_face: int,
        points: wp.array[wp.vec3],
        point_count: int,
        face_start: wp.array[wp.int32],
        face_vertex_indices: wp.array[wp.int32],
        orientation_sign: float,
        # outputs
        face_normal: wp.array[wp.vec3],
    ):
        # Newell's method about the first corner: an area-weighted normal of any planar or non-planar polygon.
        if wp.static(block):
            frame, face = wp.tid()
        else:
            face = wp.tid()
            frame = 0
        f = first_face + face
        row = frame * point_count
        face_total = face_start.shape[0] - 1
        if wp.static(corners == 0):
            start = face_start[f]
            end = face_start[f + 1]
            origin = points[row + face_vertex_indices[start]]
            normal = wp.vec3(0.0, 0.0, 0.0)
            if wp.static(quad_branch) and end - start == 4:  # quads, most faces of most meshes: the loop's two steps
                edge2 = points[row + face_vertex_indices[start + 2]] - origin
                normal = normal + wp.cross(points[row + face_vertex_indices[start + 1]] - origin, edge2)
                normal = normal + wp.cross(edge2, points[row + face_vertex_indices[start + 3]] - origin)
            else:
                for c in range(start + 1, end - 1):
                    normal += wp.cross(points[row + face_vertex_indices[c]] - origin,
                                       points[row + face_vertex_indices[c + 1]] - origin)
            face_normal[frame * face_total + f] = (0.5 * orientation_sign) * normal
        else:
            start = wp.static(corners) * f
            origin = points[row + face_vertex_indices[start]]
            edge1 = points[row + face_vertex_indices[start + 1]] - origin
            edge2 = points[row + face_vertex_indices[start + 2]] - origin
            # The loop's first step adds its term to zero (which turns a -0.0 into +0.0): kept for its bits.
            normal = wp.vec3(0.0, 0.0, 0.0) + wp.cross(edge1, edge2)
            if wp.static(corners == 4):
                normal = normal + wp.cross(edge2, points[row + face_vertex_indices[start + 3]] - origin)
            face_normal[frame * face_total + f] = (0.5 * orientation_sign) * normal

    return compute_face_normal_kernel


compute_face_normal_kernel = make_compute_face_normal_kernel(True)
"""The block form (2-D launches)."""


@functools.cache
def make_gather_normal_kernel(block: bool):
    """``gather_normal_kernel`` for a block of frames (``block``: a 2-D launch over (frames, elements)) or for
    one frame (frame 0, a 1-D launch, without the 2-D index's cost)."""

    @wp.kernel(module="unique", enable_backward=False)
    def gather_normal_kernel(
        first_element: int,
        face_normal: wp.array[wp.vec3],
        face_count: int,
        element_face_start: wp.array[wp.int32],
        element_face: wp.array[wp.int32],
        fallback_normal: wp.array[wp.vec3],
        # outputs
        element_normal: wp.array[wp.vec3],
    ):
        # One thread per normal element (point, face corner or face) sums the faces of its smoothing group.
        if wp.static(block):
            frame, element = wp.tid()
        else:
            element = wp.tid()
            frame = 0
        e = first_element + element
        face_row = frame * face_count
        normal = wp.vec3(0.0, 0.0, 0.0)
        for k in range(element_face_start[e], element_face_start[e + 1]):
            normal += face_normal[face_row + element_face[k]]
        out = frame * (element_face_start.shape[0] - 1) + e
        length = wp.length(normal)
        if length > 0.0:
            element_normal[out] = normal / length
        else:
            element_normal[out] = fallback_normal[e]

    return gather_normal_kernel


gather_normal_kernel = make_gather_normal_kernel(True)
"""The block form (2-D launches)."""


@functools.cache
def make_expand_normal_kernel(block: bool):
    """``expand_normal_kernel`` for a block of frames (``block``: a 2-D launch over (frames, elements)) or for
    one frame (frame 0, a 1-D launch, without the 2-D index's cost)."""

    @wp.kernel(module="unique", enable_backward=False)
    def expand_normal_kernel(
        first_element: int,
        group_normal: wp.array[wp.vec3],
        group_count: int,
        element_group: wp.array[wp.int32],
        fallback_normal: wp.array[wp.vec3],
        # outputs
        element_normal: wp.array[wp.vec3],
    ):
        # A face corner takes its smoothing group's normal (gather_normal_kernel's, zero where the group's
        # faces cancel), else its own fallback.
        if wp.static(block):
            frame, element = wp.tid()
        else:
            element = wp.tid()
            frame = 0
        e = first_element + element
        normal = group_normal[frame * group_count + element_group[e]]
        if normal == wp.vec3(0.0, 0.0, 0.0):
            normal = fallback_normal[e]
        element_normal[frame * element_group.shape[0] + e] = normal

    return expand_normal_kernel


expand_normal_kernel = make_expand_normal_kernel(True)
"""The block form (2-D launches)."""


@functools.cache
def make_compute_extent_part_kernel(block: bool):
    """``compute_extent_part_kernel`` for a block of frames (``block``: a 2-D launch over (frames, elements)) or for
    one frame (frame 0, a 1-D launch, without the 2-D index's cost)."""

    @wp.kernel(module="unique", enable_backward=False)
    def compute_extent_part_kernel(
        first_part: int,
        points: wp.array[wp.vec3],
        point_count: int,
        part_start: wp.array[wp.int32],
        # outputs
        part_min: wp.array[wp.vec3],
        part_max: wp.array[wp.vec3],
    ):
        # Each thread reduces one part, points part_start[part] to part_start[part + 1] (of one frame's
        # point_count), in order and stores its bounds; the host folds each mesh's parts in order
        # (MeshGeometry.block_extents), so a part never spans two meshes of a group. No atomics, so parts
        # can run on several CPU threads.
        # Explicit comparisons, not wp.min / wp.max (whose signed-zero ties differ between the CPU and CUDA):
        # an equal value keeps the earlier one and NaN never compares, so every device and every split gives
        # the bits of one sequential pass from +-inf.
        if wp.static(block):
            frame, local_part = wp.tid()
        else:
            local_part = wp.tid()
            frame = 0
        part = first_part + local_part
        row = frame * point_count
        start = part_start[part]
        end = part_start[part + 1]
        inf = float(wp.inf)
        low = wp.vec3(inf, inf, inf)
        high = wp.vec3(-inf, -inf, -inf)
        for i in range(start, end):
            p = points[row + i]
            for axis in range(3):
                if p[axis] < low[axis]:
                    low[axis] = p[axis]
                if p[axis] > high[axis]:
                    high[axis] = p[axis]
        out = frame * (part_start.shape[0] - 1) + part
        part_min[out] = low
        part_max[out] = high

    return compute_extent_part_kernel


compute_extent_part_kernel = make_compute_extent_part_kernel(True)
"""The block form (2-D launches)."""
