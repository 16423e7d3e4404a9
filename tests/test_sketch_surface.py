"""Silhouette over-sketching (SKETCH.md 6): silhouettes, stroke matching, geodesic ROI, ARAP / Laplacian
solves against an independent NumPy/SciPy local-global ARAP and against the re-rendered silhouette."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from meshes import sphere_mesh
from scipy.sparse.linalg import splu
from shared_assets import asset_path
from tolerances import ARAP_REFERENCE_ATOL, EXACT, SURFACE_SILHOUETTE_MAX_PX, SURFACE_SILHOUETTE_MEAN_PX

from warpdeform.cli import example_path
from warpdeform.errors import InputError
from warpdeform.sketch import RasterQuery, SketchCamera
from warpdeform.sketch.document import SketchScene
from warpdeform.sketch.surface import (
    RoiSolver,
    extract_silhouettes,
    geodesic_roi,
    match_stroke,
    surface_edit,
    weld_vertices,
)

SIZE = (160, 120)


def camera(projection: str = "perspective") -> SketchCamera:
    return SketchCamera.look_at([0.3, 0.4, 4.0], [0.0, 0.0, 0.0], (0.0, 1.0, 0.0), np.radians(40), SIZE,
                                projection=projection, ortho_height=3.0)


def sphere():
    return sphere_mesh(rings=40, segments=60)  # 2342 vertices


def silhouette_parts(points, faces, view):
    return extract_silhouettes(RasterQuery(points, faces, device="cpu").render(view), faces)


def bump_stroke(part, height_px: float = 4.0, span=(-0.5, 0.5), samples: int = 80) -> np.ndarray:
    """A stroke over the right-hand side of a roughly circular silhouette part: it leaves and rejoins the
    silhouette, ``height_px`` outside it in the middle."""
    centre = part.pixels.mean(axis=0)
    radius = np.linalg.norm(part.pixels - centre, axis=1).mean() + 0.5  # pixel centres lie inside the contour
    angle = np.linspace(*span, samples)
    offset = height_px * np.sin(np.pi * (angle - span[0]) / (span[1] - span[0]))
    return np.stack([centre[0] + (radius + offset) * np.cos(angle), centre[1] + (radius + offset) * np.sin(angle)], 1)


@pytest.mark.parametrize("method", ["arap", "laplacian"])
@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_over_sketch_moves_the_silhouette_onto_the_stroke(method, projection):
    points, faces = sphere()
    view = camera(projection)
    stroke = bump_stroke(silhouette_parts(points, faces, view)[0])
    edit = surface_edit(points, faces, view, stroke, device="cpu", method=method)
    assert edit.distance_px > 2.0  # the stroke really is off the silhouette before
    assert len(edit.handles) > 5 and len(edit.roi) > len(edit.handles)

    _, mapping, mean_px = match_stroke(silhouette_parts(points + edit.displacement, faces, view), stroke)
    assert mean_px < SURFACE_SILHOUETTE_MEAN_PX, mean_px
    assert mapping.sample_distance_px.max() < SURFACE_SILHOUETTE_MAX_PX, mapping.sample_distance_px.max()

    outside = np.setdiff1d(np.arange(len(points)), edit.roi)
    assert np.abs(edit.displacement[outside]).max() == EXACT
    assert np.abs(edit.displacement[edit.anchors]).max() == EXACT
    np.testing.assert_allclose(points[edit.handles] + edit.displacement[edit.handles], edit.targets, atol=1e-9)
    # Targets keep each handle's view depth.
    np.testing.assert_allclose(view.project(edit.targets)[1], view.project(points[edit.handles])[1], rtol=1e-9)


@pytest.mark.parametrize("method", ["arap", "laplacian"])
def test_over_sketch_of_the_packaged_arm(method):
    # The packaged example's arm tube (1896 vertices, in its own space), seen from the front and a little
    # above; the stroke raises the middle of its upper contour by up to 5 px.
    mesh = SketchScene(example_path(), device="cpu").mesh
    points, faces = np.asarray(mesh.points, np.float64), mesh.triangles()
    view = SketchCamera.look_at([2.3, 1.5, 9.0], [2.3, 0.0, 0.0], size=(320, 180), fov=0.8)
    mask = RasterQuery(points, faces, device="cpu").render(view).silhouette_mask()
    columns = np.flatnonzero(mask.any(axis=0))
    xs = np.arange(columns.min() + 0.3 * np.ptp(columns), columns.min() + 0.6 * np.ptp(columns)).astype(int)
    top = np.array([np.flatnonzero(mask[:, x]).min() for x in xs])  # the contour runs along the pixels' top
    t = (xs - xs[0]) / (xs[-1] - xs[0])
    stroke = np.stack([xs + 0.5, top - 5.0 * np.sin(np.pi * t)], axis=1)

    edit = surface_edit(points, faces, view, stroke, device="cpu", method=method)
    assert edit.distance_px > 2.0
    _, mapping, mean_px = match_stroke(silhouette_parts(points + edit.displacement, faces, view), stroke)
    assert mean_px < SURFACE_SILHOUETTE_MEAN_PX, mean_px
    assert mapping.sample_distance_px.max() < SURFACE_SILHOUETTE_MAX_PX, mapping.sample_distance_px.max()
    outside = np.setdiff1d(np.arange(len(points)), edit.roi)
    assert np.abs(edit.displacement[outside]).max() == EXACT


def over_sketch(part, hit_mask, start: int, length: int, height_px: float) -> np.ndarray:
    """A stroke over ``length`` pixels of a silhouette part from ``start``: the smoothed polyline pushed
    out (away from the covered side) by half a pixel (pixel centres lie inside the contour) plus a
    ``height_px`` sine bump."""
    from scipy.ndimage import gaussian_filter1d

    span = gaussian_filter1d(part.pixels[start : start + length], 3.0, axis=0, mode="nearest")
    tangent = np.gradient(span, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    probe = np.clip((span + 3.0 * normal).astype(int), 0, [hit_mask.shape[1] - 1, hit_mask.shape[0] - 1])
    outward = -normal if hit_mask[probe[:, 1], probe[:, 0]].mean() > 0.5 else normal
    return span + outward * (0.5 + height_px * np.sin(np.linspace(0.0, np.pi, len(span))))[:, None]


@pytest.mark.parametrize("where", [0.0, 0.25, 0.5])
def test_over_sketch_of_cesium_man(where):
    # CesiumMan's body mesh in its rest pose (3273 vertices, mesh space, z up), seen from the front; strokes
    # over three stretches of its outer silhouette.
    mesh = SketchScene(asset_path("CesiumMan.usdz"), device="cpu").mesh
    points, faces = np.asarray(mesh.points, np.float64), mesh.triangles()
    centre = (points.min(axis=0) + points.max(axis=0)) / 2.0
    view = SketchCamera.look_at(centre + np.array([0.0, -4.5, 0.0]), centre, (0.0, 0.0, 1.0), np.radians(25), (320, 240))
    gbuffer = RasterQuery(points, faces, device="cpu").render(view)
    outline = extract_silhouettes(gbuffer, faces)[0]
    stroke = over_sketch(outline, gbuffer.hit_mask, int(where * len(outline.pixels)), 40, 4.0)

    edit = surface_edit(points, faces, view, stroke, gbuffer=gbuffer)
    assert edit.distance_px > 2.0
    _, mapping, mean_px = match_stroke(silhouette_parts(points + edit.displacement, faces, view), stroke)
    assert mean_px < SURFACE_SILHOUETTE_MEAN_PX, mean_px
    assert mapping.sample_distance_px.max() < SURFACE_SILHOUETTE_MAX_PX, mapping.sample_distance_px.max()
    outside = np.setdiff1d(np.arange(len(points)), edit.roi)
    assert np.abs(edit.displacement[outside]).max() == EXACT


def test_reversed_stroke_matches_the_same_span():
    points, faces = sphere()
    view = camera()
    parts = silhouette_parts(points, faces, view)
    stroke = bump_stroke(parts[0])
    forward, backward = surface_edit(points, faces, view, stroke), surface_edit(points, faces, view, stroke[::-1])
    np.testing.assert_array_equal(forward.handles, backward.handles)
    np.testing.assert_allclose(forward.displacement, backward.displacement, atol=1e-9)


def test_stroke_far_from_every_silhouette_is_refused():
    points, faces = sphere()
    view = camera()
    far = np.stack([np.linspace(5.0, 30.0, 20), np.full(20, 8.0)], 1)  # top-left corner, empty background
    with pytest.raises(InputError, match="the stroke matches no silhouette") as caught:
        surface_edit(points, faces, view, far)
    assert "\n" not in str(caught.value)


def test_two_separate_spheres_give_two_parts():
    left, left_faces = sphere_mesh(center=(-1.3, 0.0, 0.0), radius=0.8, rings=16, segments=24)
    right, right_faces = sphere_mesh(center=(1.3, 0.0, 0.0), radius=0.8, rings=16, segments=24)
    points = np.concatenate([left, right])
    faces = np.concatenate([left_faces, right_faces + len(left)])
    view = SketchCamera.look_at([0.0, 0.0, 5.0], [0.0, 0.0, 0.0], (0.0, 1.0, 0.0), np.radians(45), SIZE)
    parts = silhouette_parts(points, faces, view)
    assert len(parts) == 2
    owners = sorted({int(np.all(part.vertices >= len(left))) for part in parts})
    assert owners == [0, 1]  # one part per sphere, each with only that sphere's vertices
    for part in parts:
        assert part.closed
        assert np.all(part.vertices < len(left)) or np.all(part.vertices >= len(left))
        steps = np.abs(np.diff(part.pixels, axis=0)).max(axis=1)
        assert steps.max() <= 1.0  # an ordered 8-connected chain


def test_smooth_contour_is_one_part_at_high_resolution():
    # Grazing rays make neighbouring contour pixels' depths differ by more than ten pixel footprints; the
    # depth-jump split must not cut a smooth contour into pieces.
    points, faces = sphere()
    view = SketchCamera.look_at([0.3, 0.4, 4.0], [0.0, 0.0, 0.0], (0.0, 1.0, 0.0), np.radians(40), (960, 720))
    parts = silhouette_parts(points, faces, view)
    assert len(parts) == 1 and parts[0].closed


def test_geodesic_roi_radius_and_falloff():
    points, faces = sphere()
    roi = geodesic_roi(points, faces, np.array([0]), 0.5)  # the north pole
    # Along the mesh's edges the geodesic distance is at least the great-circle one.
    great_circle = np.arccos(np.clip(points[roi.vertices, 1], -1.0, 1.0))
    assert np.all(great_circle <= 0.5 + 1e-9)
    assert roi.weight[roi.vertices == 0] == 1.0 and roi.weight.min() >= 0.0
    assert len(np.intersect1d(roi.anchors, roi.vertices)) == len(roi.anchors) and 0 not in roi.anchors


def _cot_weights(points, faces):
    """Symmetric (n, n) cotangent weights 1/2 (cot alpha + cot beta), from the corner angles directly."""
    rows, cols, values = [], [], []
    for k in range(3):
        i, j, opposite = faces[:, (k + 1) % 3], faces[:, (k + 2) % 3], faces[:, k]
        a, b = points[i] - points[opposite], points[j] - points[opposite]
        cot = np.einsum("ij,ij->i", a, b) / np.linalg.norm(np.cross(a, b), axis=1)
        rows += [i, j]
        cols += [j, i]
        values += [0.5 * cot, 0.5 * cot]
    n = len(points)
    return sp.coo_matrix((np.concatenate(values), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()


def reference_arap(points, faces, fixed, positions, iterations):
    """Sorkine-Alexa ARAP (spokes, cotangent weights), local/global, NumPy SVDs and a SciPy LU."""
    weights = _cot_weights(points, faces)
    n = len(points)
    laplacian = sp.diags(np.asarray(weights.sum(axis=1)).ravel()) - weights
    free = np.setdiff1d(np.arange(n), fixed)
    lu = splu(laplacian[free][:, free].tocsc())
    x = points.copy()
    x[fixed] = positions
    entries = weights.tocoo()
    i, j, w = entries.row, entries.col, entries.data
    rest_edges = points[i] - points[j]
    for _ in range(iterations):
        covariance = np.zeros((n, 3, 3))
        np.add.at(covariance, i, w[:, None, None] * rest_edges[:, :, None] * (x[i] - x[j])[:, None, :])
        u, _, vt = np.linalg.svd(covariance)
        rotation = np.einsum("nji,nkj->nik", vt, u)  # V U^T
        u[np.linalg.det(rotation) < 0, :, 2] *= -1  # flip the smallest singular value's column
        rotation = np.einsum("nji,nkj->nik", vt, u)
        rhs = np.zeros((n, 3))
        np.add.at(rhs, i, 0.5 * w[:, None] * np.einsum("nij,nj->ni", rotation[i] + rotation[j], rest_edges))
        x[free] = lu.solve(rhs[free] - laplacian[free][:, fixed] @ positions)
    return x


@pytest.mark.parametrize("iterations", [1, 5, 20])
def test_arap_agrees_with_reference(iterations):
    points, faces = sphere_mesh(rings=8, segments=12)
    rng = np.random.default_rng(1)
    fixed = np.array([0, 5, 20, len(points) - 1])
    positions = points[fixed] + rng.normal(scale=0.2, size=(len(fixed), 3))
    solver = RoiSolver(points, faces, np.arange(len(points)), fixed, iterations=iterations)
    np.testing.assert_array_equal(solver.pinned_vertices, fixed)
    solved = solver.solve(positions)
    assert np.abs(solved - points).max() > 0.1
    np.testing.assert_allclose(solved, reference_arap(points, faces, fixed, positions, iterations),
                               atol=ARAP_REFERENCE_ATOL)


def test_roi_solver_reuses_its_factorisation():
    points, faces = sphere_mesh(rings=8, segments=12)
    fixed = np.array([0, 5, 20, len(points) - 1])
    moved = points[fixed] + np.array([[0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, -0.1], [0.05, 0.0, 0.0]])
    for method in ("arap", "laplacian"):
        solver = RoiSolver(points, faces, np.arange(len(points)), fixed, method=method)
        first = solver.solve(moved)
        # No edit, no motion (up to libigl's single-precision rotation fit), and a solve after another one
        # gives the same answer: the factorisation carries no state between solves.
        np.testing.assert_allclose(solver.solve(points[fixed]), points, atol=ARAP_REFERENCE_ATOL)
        np.testing.assert_array_equal(solver.solve(moved), first)
    # The Laplacian solve is linear in the constraints: a rigid translation of all of them moves every
    # vertex by it.
    shift = np.array([0.1, 0.0, 0.0])
    solver = RoiSolver(points, faces, np.arange(len(points)), fixed, method="laplacian")
    np.testing.assert_allclose(solver.solve(points[fixed] + shift), points + shift, atol=1e-9)


def test_bad_options_are_refused():
    points, faces = sphere()
    view = camera()
    stroke = bump_stroke(silhouette_parts(points, faces, view)[0])
    with pytest.raises(InputError, match="method"):
        surface_edit(points, faces, view, stroke, method="poisson")
    with pytest.raises(InputError, match="stroke"):
        surface_edit(points, faces, view, [[1.0, 2.0]])


def test_weld_vertices_matches_brute_force():
    rng = np.random.default_rng(4)
    base = rng.normal(size=(60, 3))
    points = np.concatenate([base, base[[3, 7, 7, 20]], base[[3]] + 1e-9])  # twins, a triple, a near-twin
    representative = weld_vertices(points)
    distance = np.linalg.norm(points[:, None] - points[None], axis=2)
    close = distance < 1e-6 * np.linalg.norm(np.ptp(points, axis=0))
    expected = np.array([np.flatnonzero(row).min() for row in close])  # no chains in this set
    np.testing.assert_array_equal(representative, expected)
    assert (representative[60:] == [3, 7, 7, 20, 3]).all()


def test_split_seams_move_together():
    """A mesh with split vertices along a seam (as glTF exports have) is edited as the welded mesh is: the
    twins of every vertex get its displacement, so the seam never opens."""
    points, faces = sphere()
    view = camera()
    stroke = bump_stroke(silhouette_parts(points, faces, view)[0])
    welded = surface_edit(points, faces, view, stroke, device="cpu")
    # Split: the faces on the viewer's side of the y = 0 plane get their own copies of their vertices.
    centroid_y = points[faces].mean(axis=1)[:, 1]
    upper = np.unique(faces[centroid_y > 0])
    copy_of = np.full(len(points), -1)
    copy_of[upper] = len(points) + np.arange(len(upper))
    split_faces = faces.copy()
    split_faces[centroid_y > 0] = copy_of[faces[centroid_y > 0]]
    split_points = np.concatenate([points, points[upper]])
    assert len(np.unique(split_faces)) > len(points)  # the seam really is split: both copies are used
    split = surface_edit(split_points, split_faces, view, stroke, device="cpu")
    np.testing.assert_allclose(split.displacement[: len(points)], welded.displacement, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(split.displacement[len(points):], welded.displacement[upper], rtol=0.0, atol=1e-9)
    assert np.abs(welded.displacement[upper]).max() > 0.01  # the edit reaches the split side


def test_zero_area_faces_stay_out_of_the_solve():
    """A zero-area face inside the region (a vertex on the midpoint of an edge, as exports leave them)
    changes nothing of the edit, and its extra vertex moves with the edge it sits on."""
    points, faces = sphere()
    view = camera()
    stroke = bump_stroke(silhouette_parts(points, faces, view)[0])
    clean = surface_edit(points, faces, view, stroke, device="cpu")
    inside = set(np.setdiff1d(clean.roi, clean.anchors).tolist())
    a, b, _ = next(face for face in faces if set(face.tolist()) <= inside)
    extra = len(points)
    edited = surface_edit(np.vstack([points, (points[a] + points[b]) / 2.0]), np.vstack([faces, [a, extra, b]]),
                          view, stroke, device="cpu")
    assert np.all(np.isfinite(edited.displacement))
    np.testing.assert_allclose(edited.displacement[:extra], clean.displacement, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(edited.displacement[extra], (clean.displacement[a] + clean.displacement[b]) / 2.0,
                               rtol=0.0, atol=1e-9)
