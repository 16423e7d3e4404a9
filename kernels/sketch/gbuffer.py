"""G-buffer by ray casting and its surface queries (SKETCH.md sections 5.2 and 5.4).

One camera ray per pixel centre (or per stroke sample) against a ``wp.Mesh`` with ``wp.mesh_query_ray``.
Pixel buffers are flat, ``height * width`` entries in row-major order (pixel (x, y) at ``y * width + x``),
so the per-pixel kernels launch over a 1-D range with a ``first_pixel`` offset and split over CPU threads
(``warpdeform.device.RangeLaunch``). Conventions (SKETCH.md section 1): pixel origin top-left, y down;
camera looks down its local -Z; column-vector ``camera_to_world``; view depth ``-z_cam``; barycentrics
in Warp's convention ``p = u v0 + v v1 + (1 - u - v) v2``.

Clipping: a ray starts on the near plane (view depth ``near``) and stops at the far plane, so a surface
nearer than ``near`` is skipped and what lies behind it is seen, as a rasterizer's clip would.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

BACKGROUND_DEPTH = wp.constant(1.0e30)
"""View depth written where a ray misses (SKETCH.md 5.2)."""


@wp.struct
class DeviceCamera:
    """A ``warpdeform.sketch.camera.SketchCamera`` on the device (float32)."""

    width: int
    """Image width in pixels."""
    height: int
    """Image height in pixels."""
    fx: float
    """Focal length x: pixels (perspective) or pixels per scene unit (orthographic)."""
    fy: float
    """Focal length y, as fx."""
    cx: float
    """Principal point x, pixels."""
    cy: float
    """Principal point y, pixels down from the top."""
    camera_to_world: wp.mat44
    """Column-vector camera-to-world matrix (rigid)."""
    orthographic: int
    """1 for an orthographic camera, 0 for perspective."""
    near: float
    """Near clipping plane, view depth."""
    far: float
    """Far clipping plane, view depth."""


@wp.func
def camera_ray_origin(camera: DeviceCamera, u: float, v: float) -> wp.vec3:
    """World origin of the ray through pixel position (u, v): the camera position (perspective) or the
    pixel's point on the camera's z = 0 plane (orthographic)."""
    local = wp.vec3(0.0, 0.0, 0.0)
    if camera.orthographic != 0:
        local = wp.vec3((u - camera.cx) / camera.fx, -(v - camera.cy) / camera.fy, 0.0)
    return wp.transform_point(camera.camera_to_world, local)


@wp.func
def camera_ray_direction(camera: DeviceCamera, u: float, v: float) -> wp.vec3:
    """Unit world direction of the ray through pixel position (u, v) (SKETCH.md section 1)."""
    local = wp.vec3(0.0, 0.0, -1.0)
    if camera.orthographic == 0:
        local = wp.vec3((u - camera.cx) / camera.fx, -(v - camera.cy) / camera.fy, -1.0)
    return wp.normalize(wp.transform_vector(camera.camera_to_world, local))


@wp.func
def camera_forward(camera: DeviceCamera) -> wp.vec3:
    """Unit world viewing direction (the camera's -Z axis)."""
    return wp.normalize(wp.transform_vector(camera.camera_to_world, wp.vec3(0.0, 0.0, -1.0)))


@wp.func
def near_plane_t(camera: DeviceCamera, direction: wp.vec3) -> float:
    """The ``t`` (scene units along the unit ``direction``) at which a camera ray reaches the near plane."""
    # View depth grows as t * cos(angle to the axis), for perspective and orthographic rays alike.
    return camera.near / wp.dot(direction, camera_forward(camera))


@wp.func
def cast_camera_ray(mesh: wp.uint64, camera: DeviceCamera, u: float, v: float) -> wp.MeshQueryRay:
    """The closest hit between the near and far planes of the ray through (u, v). Its ``t`` is measured
    from the near plane: the hit is ``origin + (near_plane_t + t) * direction``."""
    origin = camera_ray_origin(camera, u, v)
    direction = camera_ray_direction(camera, u, v)
    t_near = near_plane_t(camera, direction)
    t_far = camera.far / wp.dot(direction, camera_forward(camera))
    return wp.mesh_query_ray(mesh, origin + direction * t_near, direction, t_far - t_near)


@wp.kernel
def render_gbuffer_kernel(
    first_pixel: int,
    mesh: wp.uint64,
    camera: DeviceCamera,
    # outputs
    pixel_face: wp.array[wp.int32],
    pixel_barycentric: wp.array[wp.vec2],
    view_depth: wp.array[float],
    world_position: wp.array[wp.vec3],
    pixel_normal: wp.array[wp.vec3],
):
    # One ray through each pixel centre; a miss writes face -1, depth BACKGROUND_DEPTH and zeros.
    pixel = first_pixel + wp.tid()
    u = float(pixel % camera.width) + 0.5
    v = float(pixel / camera.width) + 0.5
    query = cast_camera_ray(mesh, camera, u, v)
    if query.result:
        direction = camera_ray_direction(camera, u, v)
        t = near_plane_t(camera, direction) + query.t
        pixel_face[pixel] = query.face
        pixel_barycentric[pixel] = wp.vec2(query.u, query.v)
        view_depth[pixel] = t * wp.dot(direction, camera_forward(camera))
        # The ray's point, not mesh_eval_position: it lies on the pixel's ray, so it projects back
        # onto the pixel centre to float32 round-off.
        world_position[pixel] = camera_ray_origin(camera, u, v) + direction * t
        # Geometric normal in the face's winding order (not flipped towards the viewer), so the
        # silhouette pass can tell front faces from back faces.
        pixel_normal[pixel] = wp.normalize(query.normal)
    else:
        pixel_face[pixel] = -1
        pixel_barycentric[pixel] = wp.vec2(0.0, 0.0)
        view_depth[pixel] = BACKGROUND_DEPTH
        world_position[pixel] = wp.vec3(0.0, 0.0, 0.0)
        pixel_normal[pixel] = wp.vec3(0.0, 0.0, 0.0)


@wp.kernel
def render_pixel_face_kernel(
    first_pixel: int,
    mesh: wp.uint64,
    camera: DeviceCamera,
    # outputs
    pixel_face: wp.array[wp.int32],
):
    # The G-buffer's ray cast with only the face id written: the benchmark's peer for the cost of the
    # extra outputs.
    pixel = first_pixel + wp.tid()
    query = cast_camera_ray(mesh, camera, float(pixel % camera.width) + 0.5, float(pixel / camera.width) + 0.5)
    face = int(-1)
    if query.result:
        face = query.face
    pixel_face[pixel] = face


@wp.func
def write_face_vertices(
    mesh: wp.uint64,
    face: int,
    vertex_bone: wp.array[wp.int32],
    sample: int,
    sample_vertex: wp.array2d[wp.int32],
    sample_bone: wp.array2d[wp.int32],
):
    """The face's three vertex ids (index order) and, when ``vertex_bone`` is not empty, their bones;
    -1 for a miss (face < 0) or without a binding."""
    for k in range(3):
        vertex = int(-1)
        bone = int(-1)
        if face >= 0:
            vertex = wp.mesh_get_index(mesh, face * 3 + k)
            if vertex_bone.shape[0] > 0:
                bone = vertex_bone[vertex]
        sample_vertex[sample, k] = vertex
        sample_bone[sample, k] = bone


@wp.kernel
def query_surface_kernel(
    mesh: wp.uint64,
    camera: DeviceCamera,
    sample_pixel: wp.array[wp.vec2],
    vertex_bone: wp.array[wp.int32],
    # outputs
    sample_face: wp.array[wp.int32],
    sample_barycentric: wp.array[wp.vec2],
    sample_position: wp.array[wp.vec3],
    sample_depth: wp.array[float],
    sample_vertex: wp.array2d[wp.int32],
    sample_bone: wp.array2d[wp.int32],
):
    # SKETCH.md 5.4's query_surface: the exact sub-pixel ray through each float sample position (no
    # quantisation to the pixel grid), against the mesh as it is now.
    k = wp.tid()
    u = sample_pixel[k][0]
    v = sample_pixel[k][1]
    query = cast_camera_ray(mesh, camera, u, v)
    face = int(-1)
    if query.result:
        face = query.face
        direction = camera_ray_direction(camera, u, v)
        t = near_plane_t(camera, direction) + query.t
        sample_barycentric[k] = wp.vec2(query.u, query.v)
        sample_position[k] = camera_ray_origin(camera, u, v) + direction * t
        sample_depth[k] = t * wp.dot(direction, camera_forward(camera))
    else:
        sample_barycentric[k] = wp.vec2(0.0, 0.0)
        sample_position[k] = wp.vec3(0.0, 0.0, 0.0)
        sample_depth[k] = BACKGROUND_DEPTH
    sample_face[k] = face
    write_face_vertices(mesh, face, vertex_bone, k, sample_vertex, sample_bone)


@wp.kernel
def sample_gbuffer_kernel(
    mesh: wp.uint64,
    width: int,
    height: int,
    pixel_face: wp.array[wp.int32],
    pixel_barycentric: wp.array[wp.vec2],
    view_depth: wp.array[float],
    world_position: wp.array[wp.vec3],
    sample_pixel: wp.array[wp.vec2],
    vertex_bone: wp.array[wp.int32],
    # outputs
    sample_face: wp.array[wp.int32],
    sample_barycentric: wp.array[wp.vec2],
    sample_position: wp.array[wp.vec3],
    sample_depth: wp.array[float],
    sample_vertex: wp.array2d[wp.int32],
    sample_bone: wp.array2d[wp.int32],
):
    # SKETCH.md 5.4's texture lookup: the G-buffer entry of the pixel containing each sample,
    # floor(u), floor(v); a sample outside the image is a miss.
    k = wp.tid()
    x = int(wp.floor(sample_pixel[k][0]))
    y = int(wp.floor(sample_pixel[k][1]))
    face = int(-1)
    if x >= 0 and x < width and y >= 0 and y < height:
        pixel = y * width + x
        face = pixel_face[pixel]
    if face >= 0:
        pixel = y * width + x
        sample_barycentric[k] = pixel_barycentric[pixel]
        sample_position[k] = world_position[pixel]
        sample_depth[k] = view_depth[pixel]
    else:
        sample_barycentric[k] = wp.vec2(0.0, 0.0)
        sample_position[k] = wp.vec3(0.0, 0.0, 0.0)
        sample_depth[k] = BACKGROUND_DEPTH
    sample_face[k] = face
    write_face_vertices(mesh, face, vertex_bone, k, sample_vertex, sample_bone)


@wp.func
def faces_viewer(camera: DeviceCamera, pixel: int, pixel_normal: wp.array[wp.vec3]) -> int:
    """1 where the pixel's geometric normal points back along its ray (a front face), else 0."""
    u = float(pixel % camera.width) + 0.5
    v = float(pixel / camera.width) + 0.5
    if wp.dot(pixel_normal[pixel], camera_ray_direction(camera, u, v)) < 0.0:
        return 1
    return 0


@wp.func
def is_silhouette_edge(
    camera: DeviceCamera,
    pixel: int,
    neighbour: int,
    pixel_face: wp.array[wp.int32],
    view_depth: wp.array[float],
    pixel_normal: wp.array[wp.vec3],
) -> int:
    """1 if the edge between a hit ``pixel`` and its ``neighbour`` is a silhouette seen from ``pixel``:
    the neighbour misses, or it shows another face that faces the other way and lies no nearer."""
    other = pixel_face[neighbour]
    if other < 0:
        return 1
    if other != pixel_face[pixel] and view_depth[pixel] <= view_depth[neighbour]:
        if faces_viewer(camera, pixel, pixel_normal) != faces_viewer(camera, neighbour, pixel_normal):
            return 1
    return 0


@wp.kernel
def find_silhouette_kernel(
    first_pixel: int,
    camera: DeviceCamera,
    pixel_face: wp.array[wp.int32],
    view_depth: wp.array[float],
    pixel_normal: wp.array[wp.vec3],
    # outputs
    pixel_silhouette: wp.array[wp.int32],
):
    # A hit pixel is on the silhouette when one of its 4 neighbours inside the image misses, or shows
    # a face turned the other way relative to the view at no smaller depth (the occluding side of a
    # contour is marked, once). The image border is not a silhouette.
    pixel = first_pixel + wp.tid()
    x = pixel % camera.width
    y = pixel / camera.width
    found = int(0)
    if pixel_face[pixel] >= 0:
        if x > 0:
            found = found | is_silhouette_edge(camera, pixel, pixel - 1, pixel_face, view_depth, pixel_normal)
        if x + 1 < camera.width:
            found = found | is_silhouette_edge(camera, pixel, pixel + 1, pixel_face, view_depth, pixel_normal)
        if y > 0:
            found = found | is_silhouette_edge(camera, pixel, pixel - camera.width, pixel_face, view_depth,
                                               pixel_normal)
        if y + 1 < camera.height:
            found = found | is_silhouette_edge(camera, pixel, pixel + camera.width, pixel_face, view_depth,
                                               pixel_normal)
    pixel_silhouette[pixel] = found
