"""Raster query (SKETCH.md 5.2, 5.4): the G-buffer kernels against a brute-force NumPy ray cast."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from meshes import sphere_mesh
from tolerances import (
    BARYCENTRIC_ATOL,
    EXACT,
    GBUFFER_DEPTH_RTOL,
    GBUFFER_EDGE_TIE,
    GBUFFER_FACE_AGREEMENT,
    GBUFFER_REPROJECTION_PX,
    KERNEL_ATOL,
    KERNEL_RTOL,
    NORMAL_ATOL,
)

from warpdeform.device import to_host
from warpdeform.errors import WarpdeformError
from warpdeform.sketch import BACKGROUND_DEPTH, RasterQuery, SketchCamera

WIDTH, HEIGHT = 64, 48


def two_spheres():
    """Two jittered UV spheres, the small one partly in front of the large one: 504 triangles with
    occlusion, silhouettes against the background and against the other sphere."""
    rng = np.random.default_rng(0)
    big_points, big_faces = sphere_mesh(center=(0.0, 0.0, 0.0), radius=1.0, rings=10, segments=14)
    small_points, small_faces = sphere_mesh(center=(0.6, 0.3, 1.1), radius=0.45, rings=10, segments=14)
    points = np.concatenate([big_points, small_points])
    points += rng.normal(scale=0.01, size=points.shape)
    faces = np.concatenate([big_faces, small_faces + len(big_points)])
    return points, faces.astype(np.int32)


def vertex_bones(points: np.ndarray) -> np.ndarray:
    """A made-up binding: bone 0 .. 3 by height band (y), bone 4 for the small sphere."""
    bones = np.digitize(points[:, 1], [-0.5, 0.0, 0.5]).astype(np.int32)
    bones[len(points) // 2 :] = 4
    return bones


def perspective_camera() -> SketchCamera:
    return SketchCamera.look_at([0.8, 0.6, 4.5], [0.1, 0.05, 0.0], (0.0, 1.0, 0.0), np.radians(40), (WIDTH, HEIGHT))


def orthographic_camera() -> SketchCamera:
    return SketchCamera.look_at([0.8, 0.6, 4.5], [0.1, 0.05, 0.0], (0.0, 1.0, 0.0), size=(WIDTH, HEIGHT),
                                projection="orthographic", ortho_height=2.6)


def reference_ray_cast(points, faces, camera: SketchCamera, pixels):
    """Moller-Trumbore over every triangle for every ray (slow, obviously correct), float64, with the
    camera's near / far clipping by view depth.

    Returns face (k,) (-1 miss), Warp barycentrics (k, 2) (p = u v0 + v v1 + (1 - u - v) v2), view depth
    (k,), world position (k, 3), unit geometric normal (k, 3) and the hit's smallest barycentric (k,)
    (near 0: the ray passes through a shared edge, where either face is a right answer).
    """
    origins, directions = camera.rays(pixels)
    v0, v1, v2 = (points[faces[:, k]] for k in range(3))
    edge1, edge2 = v1 - v0, v2 - v0
    h = np.cross(directions[:, None, :], edge2[None, :, :])
    a = np.einsum("ftk,tk->ft", h, edge1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / a
        s = origins[:, None, :] - v0[None, :, :]
        b1 = inv * np.einsum("ftk,ftk->ft", s, h)
        q = np.cross(s, edge1[None, :, :])
        b2 = inv * np.einsum("fk,ftk->ft", directions, q)
        t = inv * np.einsum("tk,ftk->ft", edge2, q)
    cosine = directions @ camera.forward
    depth = t * cosine[:, None]
    valid = (np.abs(a) > 1e-15) & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (depth >= camera.near) & (depth <= camera.far)
    t = np.where(valid, t, np.inf)
    face = np.argmin(t, axis=1)
    rows = np.arange(len(pixels))
    hit = np.isfinite(t[rows, face])
    u = 1.0 - b1[rows, face] - b2[rows, face]
    v = b1[rows, face]
    normal = np.cross(edge1, edge2)[face]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    position = origins + t[rows, face][:, None] * directions
    smallest = np.minimum(np.minimum(u, v), 1.0 - u - v)
    face = np.where(hit, face, -1)
    return face, np.stack([u, v], axis=1), np.where(hit, depth[rows, face], np.inf), position, normal, smallest


def _check_against_reference(gbuffer, points, faces, camera):
    """Face ids on >= 99.9 % of pixels (mismatches only at shared-edge ties), and on agreeing pixels the
    barycentrics, depth, normal and reprojected positions."""
    pixels = camera.pixel_centres()
    face, barycentric, depth, position, normal, smallest = reference_ray_cast(points, faces, camera, pixels)
    ours = gbuffer.pixel_face.ravel()
    agree = ours == face
    assert agree.mean() >= GBUFFER_FACE_AGREEMENT, f"{np.count_nonzero(~agree)} of {agree.size} pixels disagree"
    assert np.all(smallest[~agree] < GBUFFER_EDGE_TIE), "a disagreement away from a shared edge"
    hit = agree & (face >= 0)
    assert 0.2 < hit.mean() < 0.9  # the view shows both spheres and background
    np.testing.assert_allclose(gbuffer.pixel_barycentric.reshape(-1, 2)[hit], barycentric[hit], rtol=EXACT,
                               atol=BARYCENTRIC_ATOL)
    np.testing.assert_allclose(gbuffer.view_depth.ravel()[hit], depth[hit], rtol=GBUFFER_DEPTH_RTOL, atol=EXACT)
    np.testing.assert_allclose(gbuffer.world_position.reshape(-1, 3)[hit], position[hit], rtol=KERNEL_RTOL,
                               atol=KERNEL_ATOL)
    np.testing.assert_allclose(gbuffer.pixel_normal.reshape(-1, 3)[hit], normal[hit], rtol=EXACT, atol=NORMAL_ATOL)
    reprojected, _ = camera.project(gbuffer.world_position.reshape(-1, 3)[hit].astype(np.float64))
    np.testing.assert_allclose(reprojected, pixels[hit], rtol=EXACT, atol=GBUFFER_REPROJECTION_PX)
    miss = ours < 0
    np.testing.assert_array_equal(gbuffer.view_depth.ravel()[miss], np.float32(BACKGROUND_DEPTH))
    np.testing.assert_array_equal(gbuffer.hit_mask.ravel(), ~miss)


@pytest.mark.parametrize("make_camera", [perspective_camera, orthographic_camera], ids=["perspective", "orthographic"])
def test_gbuffer_matches_brute_force_ray_cast(device, make_camera):
    """Verify the G-buffer equals a NumPy Moller-Trumbore cast: ids, barycentrics, depth, normals, positions."""
    points, faces = two_spheres()
    camera = make_camera()
    gbuffer = RasterQuery(points, faces, device=device).render(camera)
    _check_against_reference(gbuffer, points, faces, camera)


def test_gbuffer_near_plane_clips(device):
    """Verify a near plane through the small sphere shows what lies behind its clipped front."""
    points, faces = two_spheres()
    base = perspective_camera()
    camera = SketchCamera.from_intrinsics(WIDTH, HEIGHT, base.fx, base.fy, camera_to_world=base.camera_to_world,
                                          near=3.6, far=6.0)
    gbuffer = RasterQuery(points, faces, device=device).render(camera)
    assert gbuffer.view_depth[gbuffer.hit_mask].min() >= camera.near
    _check_against_reference(gbuffer, points, faces, camera)


def _deformed(points: np.ndarray) -> np.ndarray:
    """A smooth non-rigid motion: a twist about y and a bulge, so the BVH's boxes all change."""
    angle = 0.4 * points[:, 1]
    cos, sin = np.cos(angle), np.sin(angle)
    moved = np.stack([cos * points[:, 0] + sin * points[:, 2], points[:, 1] * 1.1,
                      -sin * points[:, 0] + cos * points[:, 2]], axis=1)
    return moved + 0.1 * np.sin(3.0 * points)


def test_refit_after_deformation_equals_a_fresh_build(device):
    """Verify update() refits the same wp.Mesh in place and renders as a mesh built from the moved points."""
    points, faces = two_spheres()
    camera = perspective_camera()
    query = RasterQuery(points, faces, device=device)
    mesh_id, point_array = query.mesh.id, query.mesh.points
    before = query.render(camera)
    moved = _deformed(points)
    query.update(moved)
    assert query.mesh.id == mesh_id and query.mesh.points.ptr == point_array.ptr  # refit, not rebuilt
    assert before.stale
    refit = query.render(camera)
    fresh = RasterQuery(moved, faces, device=device).render(camera)
    assert np.count_nonzero(refit.pixel_face != before.pixel_face) > 0  # the deformation shows
    # Two BVHs over the same triangles find the same closest hit; only a ray through a shared edge may
    # pick either face.
    _check_against_reference(refit, moved, faces, camera)
    same = refit.pixel_face == fresh.pixel_face
    assert same.mean() >= GBUFFER_FACE_AGREEMENT
    np.testing.assert_allclose(refit.view_depth[same], fresh.view_depth[same], rtol=GBUFFER_DEPTH_RTOL, atol=EXACT)
    # Updating from a device array takes the same path.
    query.update(wp.array(points, dtype=wp.vec3, device=query.device))
    np.testing.assert_array_equal(query.render(camera).pixel_face, before.pixel_face)


def _stroke_samples(camera: SketchCamera, count: int = 60) -> np.ndarray:
    """Float stroke samples: a diagonal across both spheres and past their edge into the background."""
    fraction = np.linspace(0.0, 1.0, count)[:, None]
    start, end = np.array([8.3, 40.1]), np.array([58.7, 6.4])
    return start + fraction * (end - start)


@pytest.mark.parametrize("make_camera", [perspective_camera, orthographic_camera], ids=["perspective", "orthographic"])
def test_lookup_by_ray_returns_faces_vertices_and_bones(device, make_camera):
    """Verify lookup (exact sub-pixel rays) gives the reference's faces, barycentrics, depth, vertices and bones."""
    points, faces = two_spheres()
    bones = vertex_bones(points)
    camera = make_camera()
    query = RasterQuery(points, faces, device=device)
    query.render(camera)
    samples = _stroke_samples(camera)
    surface = query.lookup(samples, vertex_bone=bones)
    face, barycentric, depth, position, _, smallest = reference_ray_cast(points, faces, camera, samples)
    agree = surface.face == face
    assert np.all(smallest[~agree] < GBUFFER_EDGE_TIE)
    assert agree.mean() >= 0.95 and surface.hit.any() and not surface.hit.all()
    hit = agree & surface.hit
    np.testing.assert_array_equal(surface.hit, surface.face >= 0)
    np.testing.assert_array_equal(surface.face_vertex[hit], faces[face[hit]])
    np.testing.assert_array_equal(surface.face_vertex_bone[hit], bones[faces[face[hit]]])
    np.testing.assert_array_equal(surface.face_vertex[~surface.hit], -1)
    np.testing.assert_allclose(surface.barycentric[hit], barycentric[hit], rtol=EXACT, atol=BARYCENTRIC_ATOL)
    np.testing.assert_allclose(surface.depth[hit], depth[hit], rtol=GBUFFER_DEPTH_RTOL, atol=EXACT)
    np.testing.assert_allclose(surface.position[hit], position[hit], rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    assert set(surface.attached_bones) <= {0, 1, 2, 3, 4} and 4 in surface.attached_bones
    # Topological points follow the mesh: evaluated on the bind points they are the hit positions.
    np.testing.assert_allclose(surface.evaluate(points)[hit], position[hit], rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    assert query.lookup(samples).face_vertex_bone is None


@pytest.mark.parametrize("make_camera", [perspective_camera, orthographic_camera], ids=["perspective", "orthographic"])
def test_cast_without_a_render_equals_the_rendered_lookup(device, make_camera):
    """Verify RasterQuery.cast (exact rays for the samples only, no G-buffer) gives exactly what the
    ray lookup of a fresh render gives, also after the mesh is deformed and refit."""
    points, faces = two_spheres()
    bones = vertex_bones(points)
    camera = make_camera()
    query = RasterQuery(points, faces, device=device)
    samples = _stroke_samples(camera)
    for _ in range(2):
        cast = query.cast(camera, samples, vertex_bone=bones)
        looked = query.render(camera).lookup(samples, vertex_bone=bones)
        assert cast.hit.any()
        for name in ("face", "barycentric", "position", "depth", "face_vertex", "face_vertex_bone"):
            np.testing.assert_array_equal(getattr(cast, name), getattr(looked, name))
        query.update(_deformed(points))


def test_lookup_by_texel_reads_the_containing_pixel(device):
    """Verify texel lookup returns the G-buffer entry at floor(sample), and misses outside the image."""
    points, faces = two_spheres()
    bones = vertex_bones(points)
    camera = perspective_camera()
    gbuffer = RasterQuery(points, faces, device=device).render(camera)
    samples = np.concatenate([_stroke_samples(camera), [[-0.5, 10.0], [WIDTH + 0.1, 3.0], [10.0, HEIGHT]]])
    surface = gbuffer.lookup(samples, vertex_bone=bones, mode="texel")
    x, y = np.floor(samples).astype(int).T
    inside = (x >= 0) & (x < WIDTH) & (y >= 0) & (y < HEIGHT)
    expected_face = np.full(len(samples), -1)
    expected_face[inside] = gbuffer.pixel_face[y[inside], x[inside]]
    np.testing.assert_array_equal(surface.face, expected_face)
    hit = surface.hit
    np.testing.assert_array_equal(surface.barycentric[hit], gbuffer.pixel_barycentric[y[hit], x[hit]])
    np.testing.assert_array_equal(surface.depth[hit], gbuffer.view_depth[y[hit], x[hit]])
    np.testing.assert_array_equal(surface.position[hit], gbuffer.world_position[y[hit], x[hit]])
    np.testing.assert_array_equal(surface.face_vertex_bone[hit], bones[faces[surface.face[hit]]])
    assert not surface.hit[-3:].any()


def test_lookup_by_ray_refuses_a_stale_render(device):
    """Verify an exact lookup after update() asks for a new render (texel lookups still read the old one)."""
    points, faces = two_spheres()
    query = RasterQuery(points, faces, device=device)
    gbuffer = query.render(perspective_camera())
    query.update(_deformed(points))
    with pytest.raises(WarpdeformError, match="render again"):
        gbuffer.lookup([[30.0, 20.0]])
    assert gbuffer.lookup([[30.0, 20.0]], mode="texel").face.shape == (1,)


def reference_silhouette(face, depth, normal, camera: SketchCamera) -> np.ndarray:
    """The silhouette rule in NumPy: a hit pixel with a 4-neighbour (inside the image) that misses, or
    that shows another face turned the other way relative to the view at no smaller depth."""
    _, directions = camera.rays(camera.pixel_centres())
    front = (np.einsum("ij,ij->i", normal.reshape(-1, 3), directions) < 0).reshape(face.shape)
    mask = np.zeros(face.shape, bool)
    height, width = face.shape
    for y in range(height):
        for x in range(width):
            if face[y, x] < 0:
                continue
            for ny, nx in ((y, x - 1), (y, x + 1), (y - 1, x), (y + 1, x)):
                if not (0 <= ny < height and 0 <= nx < width):
                    continue
                if face[ny, nx] < 0 or (face[ny, nx] != face[y, x] and depth[y, x] <= depth[ny, nx]
                                        and front[y, x] != front[ny, nx]):
                    mask[y, x] = True
    return mask


@pytest.mark.parametrize("make_camera", [perspective_camera, orthographic_camera], ids=["perspective", "orthographic"])
def test_silhouette_pixels_match_the_reference_rule(device, make_camera):
    """Verify the silhouette kernel marks exactly the pixels the NumPy rule does, including a back-face contour."""
    points, faces = two_spheres()
    camera = make_camera()
    query = RasterQuery(points, faces, device=device)
    gbuffer = query.render(camera)
    expected = reference_silhouette(gbuffer.pixel_face, gbuffer.view_depth, gbuffer.pixel_normal, camera)
    np.testing.assert_array_equal(gbuffer.silhouette_mask(), expected)
    pixels = query.silhouette_pixels()
    np.testing.assert_array_equal(pixels[:, ::-1], np.argwhere(expected))
    assert len(pixels) > 40
    # An open surface seen from both sides: cut the big sphere's front cap away (near plane) and the
    # inside (back faces) meets the outside along the cut's rim: facing changes are found too.
    base = camera
    clipped = SketchCamera(WIDTH, HEIGHT, base.fx, base.fy, base.cx, base.cy, base.camera_to_world,
                           base.projection, near=4.2 if base.perspective else 3.9, far=1e3)
    clipped_buffer = query.render(clipped)
    normal = clipped_buffer.pixel_normal.reshape(-1, 3)
    _, directions = clipped.rays(clipped.pixel_centres())
    assert np.any(np.einsum("ij,ij->i", normal, directions)[clipped_buffer.hit_mask.ravel()] > 0)  # back faces seen
    np.testing.assert_array_equal(
        clipped_buffer.silhouette_mask(),
        reference_silhouette(clipped_buffer.pixel_face, clipped_buffer.view_depth, clipped_buffer.pixel_normal, clipped))


def test_face_only_render_equals_the_gbuffer_ids(device):
    """Verify the benchmark's face-only peer kernel writes the G-buffer's face ids."""
    points, faces = two_spheres()
    query = RasterQuery(points, faces, device=device)
    camera = perspective_camera()
    np.testing.assert_array_equal(to_host(query.render_faces(camera)).reshape(HEIGHT, WIDTH),
                                  query.render(camera).pixel_face)
