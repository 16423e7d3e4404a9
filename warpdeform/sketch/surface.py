"""Silhouette over-sketching (SKETCH.md section 6): silhouettes from the G-buffer, stroke matching, a
geodesic region of interest and an ARAP or Laplacian surface solve restricted to it.

Pipeline of :func:`surface_edit`:

1. :func:`extract_silhouettes`: the G-buffer's silhouette pixels (:meth:`GBuffer.silhouette_mask`) get the
   mesh vertex of their hit face nearest to the pixel's world position, are split into parts (pixel
   8-connectivity, cut where the view depth jumps by more than ``tau_d``, SKETCH.md 6.1.2) and each part
   is traced into an ordered pixel polyline (:class:`SilhouettePart`).
2. :func:`match_stroke`: the part that best matches the stroke by distance and direction (SKETCH.md 6.2,
   SilSketch); a mean stroke-to-part distance above ``max_distance_px`` (40 px) matches nothing.
3. :func:`handles_and_targets`: the matched span's vertices; each moves by the screen offset between the
   stroke and the span at its arc-length parameter (SKETCH.md 6.3.3) at constant view depth
   (``camera.unproject(target_px, depth)``).
4. :func:`geodesic_roi`: vertices within geodesic distance ``radius`` of the handles (Dijkstra over edge
   lengths), the falloff ``w(d) = (1 - (d/r)^2)^2`` and the anchor ring (ROI vertices with a neighbour
   outside, fixed). Default radius (SKETCH.md 6.4): ``3 * max |target - handle|``, at least twice the
   mean edge length.
5. :class:`RoiSolver`: ARAP (libigl's ``arap_precomputation`` / ``arap_solve``, cotangent "spokes"
   energy, SKETCH.md 6.5) or translation-only Laplacian editing (``igl.cotmatrix``, bi-Laplacian
   least squares ``min |L d|^2`` factorised by ``scipy.sparse.linalg.splu``) on the ROI submesh, the
   handles and anchors as hard constraints (soft handles optional for the Laplacian). The system is
   factorised once per ROI; :meth:`RoiSolver.solve` reuses it.

Only ROI vertices move: the displacement outside the ROI is exactly 0 by construction. Everything after
the G-buffer is host-side NumPy / SciPy / libigl; SciPy and igl are imported lazily (``import warpdeform``
loads neither).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from warpdeform.arrays import difference_sorted, intersection_sorted, union_sorted, unique_sorted
from warpdeform.binding.topology import mesh_edges
from warpdeform.device import to_host
from warpdeform.errors import InputError
from warpdeform.sketch.camera import SketchCamera
from warpdeform.sketch.strokes import Stroke, arc_length, resample_polyline

__all__ = [
    "MAX_MATCH_DISTANCE_PX",
    "SURFACE_METHODS",
    "RoiSolver",
    "SilhouettePart",
    "StrokeMapping",
    "SurfaceEdit",
    "extract_silhouettes",
    "geodesic_roi",
    "handles_and_targets",
    "match_stroke",
    "stroke_silhouette_distance",
    "surface_edit",
    "weld_vertices",
]

SURFACE_METHODS = ("arap", "laplacian")
""":func:`surface_edit` solvers."""

MAX_MATCH_DISTANCE_PX = 40.0
"""A stroke whose mean distance to every silhouette part exceeds this (pixels) matches no silhouette."""

MAX_ENDPOINT_DISTANCE_PX = 50.0
"""SKETCH.md 6.2.2 ``D_max``: a stroke endpoint this far (pixels) from its part rejects the candidate."""

DIRECTION_WEIGHT_PX = 20.0
"""SKETCH.md 6.2.3 ``w_theta``: pixels of cost per unit of mean tangent misalignment ``1 - |T.T'|``."""

ROI_RADIUS_FACTOR = 3.0
"""SKETCH.md 6.4: default ROI radius = this times the largest handle displacement (scene units)."""

ROI_MIN_EDGES = 2.0
"""SKETCH.md 6.4: the default ROI radius is at least this many mean edge lengths."""

_NEIGHBOURS_4 = ((1, 0), (-1, 0), (0, 1), (0, -1))
_NEIGHBOURS_8 = (*_NEIGHBOURS_4, (1, 1), (1, -1), (-1, 1), (-1, -1))


# ---------------------------------------------------------------------------------------------- silhouettes


@dataclass(frozen=True)
class SilhouettePart:
    """One connected silhouette part, traced into a pixel polyline.

    Attributes:
        pixels: (k, 2) float64 ordered pixel centres (x + 0.5, y + 0.5) along the part.
        vertices: (k,) int32 the mesh vertex of each pixel (the hit face's vertex nearest to the
            pixel's world position).
        depth: (k,) float32 view depth of each pixel.
        closed: whether the polyline is a loop (its ends are 8-neighbours).
    """

    pixels: np.ndarray
    vertices: np.ndarray
    depth: np.ndarray
    closed: bool

    @property
    def unique_vertices(self) -> np.ndarray:
        """(j,) int32 sorted distinct vertices of the part."""
        return unique_sorted(self.vertices).astype(np.int32)


def _depth_threshold(camera: SketchCamera, depth: np.ndarray, extent: float) -> np.ndarray:
    """The depth jump (per pixel, scene units) that splits silhouette parts: SKETCH.md 6.1.2's ``tau_d``
    (ten pixel footprints, or 1 % of the depth range), raised to ``2 sqrt(footprint * extent)``.

    Why the raise: near a smooth contour the rays graze the surface, so neighbouring contour pixels hit
    at depths up to ``sqrt(2 R footprint)`` apart (R: the curvature radius, at most the silhouette's
    extent); at 1080p a unit sphere's contour pixels differ by ~0.07 while ten footprints are 0.026."""
    footprint = depth / camera.fx if camera.perspective else np.full_like(depth, 1.0 / camera.fx)
    span = float(depth.max() - depth.min()) if len(depth) else 0.0
    return np.maximum.reduce([10.0 * footprint, np.full_like(depth, 0.01 * span), 2.0 * np.sqrt(footprint * extent)])


def _trace(start: int, lookup: dict, xy: np.ndarray, visited: np.ndarray) -> list[int]:
    """Walk from ``start`` through unvisited 8-neighbours, 4-neighbours first (so the corner pixels of a
    staircase are not skipped and left behind), ties broken by the straightest continuation."""
    chain = [start]
    visited[start] = True
    direction = np.zeros(2)
    current = start
    while True:
        best, best_key = -1, None
        x, y = xy[current]
        for rank, offsets in enumerate((_NEIGHBOURS_4, _NEIGHBOURS_8[4:])):
            for dx, dy in offsets:
                other = lookup.get((x + dx, y + dy))
                if other is None or visited[other]:
                    continue
                key = (rank, -(dx * direction[0] + dy * direction[1]))
                if best_key is None or key < best_key:
                    best, best_key = other, key
            if best >= 0:
                break
        if best < 0:
            return chain
        direction = (xy[best] - xy[current]).astype(np.float64)
        visited[best] = True
        chain.append(best)
        current = best


def _order_component(xy: np.ndarray, min_pixels: int) -> list[tuple[np.ndarray, bool]]:
    """Ordered pixel chains ((indices, closed) pairs) covering one 8-connected component ``xy`` (k, 2) int."""
    lookup = {(int(x), int(y)): i for i, (x, y) in enumerate(xy)}
    visited = np.zeros(len(xy), bool)
    neighbour_count = np.array([sum((x + dx, y + dy) in lookup for dx, dy in _NEIGHBOURS_8) for x, y in xy])
    chains = []
    while not visited.all():
        # Start at an end of an open curve (the fewest neighbours) so one walk covers it.
        candidates = np.flatnonzero(~visited)
        start = int(candidates[np.argmin(neighbour_count[candidates])])
        forward = _trace(start, lookup, xy, visited)
        backward = _trace(start, lookup, xy, visited)  # the other side, when the start was not an end
        chain = backward[::-1] + forward[1:]
        if len(chain) < min_pixels:
            continue
        ends = np.abs(xy[chain[0]] - xy[chain[-1]]).max()
        chains.append((np.asarray(chain), bool(ends <= 1 and len(chain) > 8)))
    return chains


def extract_silhouettes(gbuffer, faces, *, min_pixels: int = 5, depth_threshold: float | None = None
                        ) -> list[SilhouettePart]:
    """Silhouette parts of a G-buffer (SKETCH.md 6.1).

    Args:
        gbuffer: a :class:`warpdeform.sketch.GBuffer` (its silhouette mask, faces, depth, positions).
        faces: (m, 3) int triangles of the rendered mesh.
        min_pixels: parts (traced chains) with fewer pixels are dropped.
        depth_threshold: scene units; neighbouring silhouette pixels whose view depths differ by more are
            in different parts (None: :func:`_depth_threshold`, SKETCH.md 6.1.2's ``tau_d`` allowing for
            grazing rays at smooth contours).

    Returns:
        The parts, longest first.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(faces)
    mask = gbuffer.silhouette_mask()
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return []
    face = gbuffer.pixel_face[ys, xs]
    depth = gbuffer.view_depth[ys, xs]
    position = gbuffer.world_position[ys, xs].astype(np.float64)
    corners = faces[face]  # (s, 3)
    corner_points = to_host(gbuffer.query.mesh.points).reshape(-1, 3)[corners].astype(np.float64)
    nearest = np.argmin(np.linalg.norm(corner_points - position[:, None, :], axis=2), axis=1)
    vertex = corners[np.arange(len(face)), nearest].astype(np.int32)

    # Pixel graph: 8-neighbours joined unless the depth jumps (an arm's contour in front of the torso's).
    index = np.full(mask.shape, -1, np.int64)
    index[ys, xs] = np.arange(len(xs))
    if depth_threshold is None:
        extent = float(np.linalg.norm(position.max(axis=0) - position.min(axis=0)))
        tau = _depth_threshold(gbuffer.camera, depth, extent)
    else:
        tau = np.full(len(xs), float(depth_threshold))
    rows, cols = [], []
    height, width = mask.shape
    for dx, dy in _NEIGHBOURS_8[::2]:  # one of each opposite pair
        nx, ny = xs + dx, ys + dy
        inside = (nx >= 0) & (nx < width) & (ny >= 0) & (ny < height)
        other = np.full(len(xs), -1, np.int64)
        other[inside] = index[ny[inside], nx[inside]]
        ok = other >= 0
        ok[ok] &= np.abs(depth[ok] - depth[other[ok]]) <= np.maximum(tau[ok], tau[other[ok]])
        rows.append(np.flatnonzero(ok))
        cols.append(other[ok])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(xs), len(xs)))
    count, label = connected_components(graph, directed=False)

    xy = np.stack([xs, ys], axis=1).astype(np.int64)
    parts = []
    for component in range(count):
        members = np.flatnonzero(label == component)
        if len(members) < min_pixels:
            continue
        for chain, closed in _order_component(xy[members], min_pixels):
            chosen = members[chain]
            parts.append(SilhouettePart(pixels=xy[chosen].astype(np.float64) + 0.5, vertices=vertex[chosen],
                                        depth=depth[chosen], closed=closed))
    parts.sort(key=lambda part: -len(part.pixels))
    return parts


# ---------------------------------------------------------------------------------------------- matching


@dataclass(frozen=True)
class StrokeMapping:
    """How a stroke maps onto its matched part (SKETCH.md 6.2).

    Attributes:
        span: (k, 2) float64 the matched stretch ``gamma[a, b]`` of the part's polyline, pixels, oriented
            like ``stroke``.
        span_vertices: (k,) int32 the mesh vertex of each span pixel.
        stroke: (m, 2) float64 the stroke resampled at 1 px, oriented from ``span[0]`` to ``span[-1]``.
        sample_distance_px: (m,) float64 each stroke sample's distance to the span polyline, pixels.
        cost: SKETCH.md 6.2.3's cost (mean correspondence distance + direction term), pixels.
    """

    span: np.ndarray
    span_vertices: np.ndarray
    stroke: np.ndarray
    sample_distance_px: np.ndarray
    cost: float

    def stroke_at(self, sigma) -> np.ndarray:
        """(j, 2) stroke positions at normalised arc lengths ``sigma`` (j,) in [0, 1]."""
        return _at_arc_length(self.stroke, sigma)

    def span_at(self, sigma) -> np.ndarray:
        """(j, 2) span positions at normalised arc lengths ``sigma`` (j,) in [0, 1]."""
        return _at_arc_length(self.span, sigma)


def _at_arc_length(polyline: np.ndarray, sigma) -> np.ndarray:
    s = arc_length(polyline)
    total = s[-1] if s[-1] > 0 else 1.0
    t = np.clip(np.asarray(sigma, np.float64), 0.0, 1.0) * total
    return np.stack([np.interp(t, s, polyline[:, k]) for k in range(2)], axis=1)


def _closest_on_polyline(points: np.ndarray, polyline: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (j,) from each point (j, 2) to a polyline (k, 2) and the normalised arc length (j,) of its
    closest point."""
    if len(polyline) == 1:
        return np.linalg.norm(points - polyline[0], axis=1), np.zeros(len(points))
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30)
    t = np.clip(np.einsum("pij,ij->pi", points[:, None, :] - a[None], ab) / length2, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    distance = np.linalg.norm(points[:, None, :] - closest, axis=2)
    segment = np.argmin(distance, axis=1)
    s = arc_length(polyline)
    rows = np.arange(len(points))
    along = s[segment] + t[rows, segment] * np.sqrt(length2[segment])
    return distance[rows, segment], along / max(s[-1], 1e-30)


def _tangents(polyline: np.ndarray) -> np.ndarray:
    tangent = np.gradient(polyline, axis=0)
    return tangent / np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)


def _stroke_samples(stroke_px) -> np.ndarray:
    points = stroke_px.curve() if isinstance(stroke_px, Stroke) else np.asarray(stroke_px, np.float64)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2 or not np.all(np.isfinite(points)):
        raise InputError(f"stroke: expected at least 2 finite (x, y) pixel samples, got shape {np.shape(points)}")
    samples, _ = resample_polyline(points, spacing=1.0)
    if arc_length(samples)[-1] < 2.0:
        raise InputError("stroke: shorter than 2 px, nothing to match a silhouette against")
    return samples


def match_stroke(parts: list[SilhouettePart], stroke_px, *, max_distance_px: float = MAX_MATCH_DISTANCE_PX
                 ) -> tuple[SilhouettePart, StrokeMapping, float]:
    """The silhouette part a stroke over-sketches (SKETCH.md 6.2, in the spirit of SilSketch).

    For each part: the span ``gamma[a, b]`` between the part points nearest to the stroke's ends (a
    closed part is cut opposite the stroke first, so a span may cross its start); a span whose length is
    not within 0.5-2 times the stroke's, or whose ends are more than 50 px from the stroke's, is no
    candidate. Cost = mean distance between stroke and span resampled to the same count + 20 px x mean
    ``1 - |T_span . T_stroke|``; the lowest cost wins.

    Args:
        parts: from :func:`extract_silhouettes`.
        stroke_px: (m, 2) pixel samples or a :class:`Stroke` (its curve), resampled at 1 px.
        max_distance_px: a candidate whose mean stroke-sample-to-span distance exceeds it is rejected.

    Returns:
        (part, mapping, distance_px): the part, the :class:`StrokeMapping` and the mean stroke-to-span
        distance in pixels.

    Raises:
        InputError: "the stroke matches no silhouette ..." when no part is a candidate.
    """
    stroke = _stroke_samples(stroke_px)
    stroke_length = arc_length(stroke)[-1]
    best = None
    nearest_seen = np.inf
    for part in parts:
        polyline, vertices = part.pixels, part.vertices
        if part.closed:
            # Cut the loop opposite the stroke's middle so the span is one contiguous stretch.
            middle = np.argmin(np.linalg.norm(polyline - stroke[len(stroke) // 2], axis=1))
            shift = middle - len(polyline) // 2
            polyline, vertices = np.roll(polyline, -shift, axis=0), np.roll(vertices, -shift)
        a = int(np.argmin(np.linalg.norm(polyline - stroke[0], axis=1)))
        b = int(np.argmin(np.linalg.norm(polyline - stroke[-1], axis=1)))
        oriented = stroke
        if a > b:
            a, b, oriented = b, a, stroke[::-1]
        distance, _ = _closest_on_polyline(oriented, polyline[a : b + 1])
        nearest_seen = min(nearest_seen, float(distance.mean()))
        if b - a < 1:
            continue
        span = polyline[a : b + 1]
        ratio = arc_length(span)[-1] / stroke_length
        ends = max(np.linalg.norm(span[0] - oriented[0]), np.linalg.norm(span[-1] - oriented[-1]))
        if not 0.5 <= ratio <= 2.0 or ends > MAX_ENDPOINT_DISTANCE_PX or distance.mean() > max_distance_px:
            continue
        count = len(oriented)
        span_samples, _ = resample_polyline(span, count=count)
        cost = float(np.linalg.norm(span_samples - oriented, axis=1).mean()
                     + DIRECTION_WEIGHT_PX * np.mean(1.0 - np.abs(np.einsum(
                         "ij,ij->i", _tangents(span_samples), _tangents(oriented)))))
        if best is None or cost < best[1].cost:
            mapping = StrokeMapping(span=span, span_vertices=vertices[a : b + 1], stroke=oriented.copy(),
                                    sample_distance_px=distance, cost=cost)
            best = (part, mapping, float(distance.mean()))
    if best is None:
        nearest = f"{nearest_seen:.1f} px" if np.isfinite(nearest_seen) else "no silhouette in view"
        raise InputError(f"the stroke matches no silhouette (nearest part: {nearest}; limit "
                         f"{max_distance_px:g} px, length ratio 0.5-2, ends within {MAX_ENDPOINT_DISTANCE_PX:g} px)")
    return best


DEGENERATE_AREA = 1.0e-10
"""A face whose doubled area is below this times the squared mean edge length has no shape to keep."""


def _faceless(roi, faces, constrained) -> np.ndarray:
    """ROI vertices on none of ``faces`` and not constrained (they sit on zero-area faces only)."""
    on_face = np.zeros(int(max(roi.max(initial=0), faces.max(initial=0))) + 1, bool)
    on_face[faces.ravel()] = True
    free = roi[~on_face[roi]]
    return difference_sorted(free, constrained)


def _follow_neighbours(displacement, edges, vertices, passes: int = 20) -> None:
    """Give ``vertices`` the mean displacement of their edge neighbours (Jacobi passes, in place)."""
    if not len(vertices):
        return
    chosen = np.zeros(len(displacement), bool)
    chosen[vertices] = True
    links = np.concatenate([edges, edges[:, ::-1]])
    links = links[chosen[links[:, 0]]]
    count = np.bincount(links[:, 0], minlength=len(displacement)).astype(np.float64)
    for _ in range(passes):
        total = np.zeros_like(displacement)
        np.add.at(total, links[:, 0], displacement[links[:, 1]])
        displacement[vertices] = total[vertices] / np.maximum(count[vertices], 1.0)[:, None]


WELD_TOLERANCE = 1.0e-6
"""Vertices closer than this fraction of the mesh's bounding-box diagonal are one vertex for the surface
solve (:func:`weld_vertices`)."""


def weld_vertices(points, tolerance: float = WELD_TOLERANCE) -> np.ndarray:
    """(n,) int64: for each vertex, the lowest id of the vertices coincident with it (closer than
    ``tolerance`` times the bounding-box diagonal, chained), itself when it has none."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    points = np.asarray(points, np.float64)
    n = len(points)
    if n == 0:
        return np.zeros(0, np.int64)
    limit = tolerance * float(np.linalg.norm(np.ptp(points, axis=0)))
    pairs = cKDTree(points).query_pairs(limit, output_type="ndarray") if limit > 0 else np.zeros((0, 2), np.int64)
    if not len(pairs):
        return np.arange(n, dtype=np.int64)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    lowest = np.full(label.max() + 1, n, np.int64)
    np.minimum.at(lowest, label, np.arange(n))
    return lowest[label]


def stroke_silhouette_distance(gbuffer, stroke_px) -> tuple[float, float]:
    """Mean and largest distance (pixels) from the stroke, resampled every pixel, to the nearest silhouette
    pixel centre of ``gbuffer`` (any part): how far the drawn line is from the contour it asked for.

    Unlike :func:`match_stroke`'s per-part mapping this does not depend on how the contour is segmented,
    which an edit can change (a gap narrowed, a part split at a new depth jump).

    Raises:
        InputError: the stroke is shorter than 2 px, or the G-buffer has no silhouette.
    """
    from scipy.spatial import cKDTree

    samples = _stroke_samples(stroke_px)
    rows, columns = np.nonzero(gbuffer.silhouette_mask())
    if not len(rows):
        raise InputError("the G-buffer shows no silhouette to measure the stroke against")
    distance, _ = cKDTree(np.stack([columns + 0.5, rows + 0.5], axis=1)).query(samples)
    return float(distance.mean()), float(distance.max())


def handles_and_targets(points, camera: SketchCamera, mapping: StrokeMapping
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Handle vertices and their 3-D targets (SKETCH.md 6.3).

    Each distinct span vertex v projects to ``pi(v)``; its parameter ``sigma_v`` is the normalised arc
    length of the closest span point; it moves on screen by ``stroke(sigma_v) - span(sigma_v)`` and is
    lifted back at its own view depth (``camera.unproject``), so only the image-plane position changes.

    Returns:
        handles (h,) int32, targets (h, 3) float64 world positions, target_px (h, 2) float64 pixels.
    """
    points = np.asarray(points, np.float64)
    handles = unique_sorted(mapping.span_vertices).astype(np.int32)
    pixels, depth = camera.project(points[handles])
    _, sigma = _closest_on_polyline(pixels, mapping.span)
    target_px = pixels + mapping.stroke_at(sigma) - mapping.span_at(sigma)
    return handles, camera.unproject(target_px, depth), target_px


# ---------------------------------------------------------------------------------------------- ROI


@dataclass(frozen=True)
class RegionOfInterest:
    """A geodesic ROI (SKETCH.md 5.5, 6.4).

    Attributes:
        vertices: (k,) int32 sorted ROI vertex ids (geodesic distance <= radius from a handle).
        distance: (k,) float64 their geodesic distance to the nearest handle, scene units.
        weight: (k,) float64 falloff ``(1 - (d / r)^2)^2`` (1 at the handles, 0 at the radius).
        anchors: (a,) int32 the ROI vertices with a mesh neighbour outside the ROI (the fixed ring),
            handles excepted.
        radius: scene units.
    """

    vertices: np.ndarray
    distance: np.ndarray
    weight: np.ndarray
    anchors: np.ndarray
    radius: float


def geodesic_roi(points, faces, handles, radius: float) -> RegionOfInterest:
    """Vertices within geodesic distance ``radius`` (scene units) of the ``handles`` (h,) along mesh edges
    (multi-source Dijkstra, ``scipy.sparse.csgraph.dijkstra``), their falloff and the anchor ring."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    points = np.asarray(points, np.float64)
    if not radius > 0:
        raise InputError(f"roi_radius: {radius} must be > 0")
    edges = mesh_edges(faces)
    length = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
    n = len(points)
    # Zero-length edges would vanish from a sparse graph; a tiny length keeps them connected.
    graph = coo_matrix((np.maximum(length, 1e-30), (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    distance = dijkstra(graph, directed=False, indices=np.asarray(handles), min_only=True, limit=radius)
    inside = np.isfinite(distance) & (distance <= radius)
    inside[handles] = True
    vertices = np.flatnonzero(inside).astype(np.int32)
    boundary = inside[edges[:, 0]] != inside[edges[:, 1]]
    ring = unique_sorted(np.where(inside[edges[boundary, 0]], edges[boundary, 0], edges[boundary, 1]))
    anchors = difference_sorted(ring, handles).astype(np.int32)
    d = distance[vertices]
    weight = np.clip(1.0 - (d / radius) ** 2, 0.0, 1.0) ** 2
    return RegionOfInterest(vertices=vertices, distance=d, weight=weight, anchors=anchors, radius=float(radius))


def default_roi_radius(points, faces, handles, targets, factor: float = ROI_RADIUS_FACTOR) -> float:
    """SKETCH.md 6.4's default: ``factor * max |target - handle|`` (3 by default), at least twice the mean
    edge length."""
    points = np.asarray(points, np.float64)
    edges = mesh_edges(faces)
    mean_edge = float(np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1).mean())
    largest = float(np.linalg.norm(targets - points[handles], axis=1).max()) if len(handles) else 0.0
    return max(factor * largest, ROI_MIN_EDGES * mean_edge)


# ---------------------------------------------------------------------------------------------- solve


class RoiSolver:
    """ARAP or Laplacian editing of the ROI submesh, factorised once (SKETCH.md 6.5).

    Args:
        points: (n, 3) rest positions of the whole mesh (the solve's reference shape).
        faces: (m, 3) triangles.
        roi: (k,) ROI vertex ids; the submesh is the faces with all three vertices in it.
        constrained: (c,) vertex ids (a subset of ``roi``) held at given positions: handles and anchors.
            ROI vertices on no submesh face are constrained too (nothing else would pin them).
        method: ``"arap"`` (libigl, cotangent spokes energy, local/global iterations) or ``"laplacian"``
            (one bi-Laplacian least-squares solve of the displacement, ``min |L d|^2``: differential
            coordinates kept, rotations not, so large edits shear).
        iterations: ARAP local/global iterations per :meth:`solve` (the most, with ``tol``).
        tol: ARAP only: stop early once an iteration moves no vertex by more than ``tol`` times the ROI's
            bounding-box diagonal (None: always ``iterations``); :attr:`iterations_run` says how many ran.
        soft_handles: Laplacian only: ids (subset of ``constrained``) turned into soft constraints of
            weight ``soft_weight`` (the rest stay hard).
    """

    def __init__(self, points, faces, roi, constrained, *, method: str = "arap", iterations: int = 10,
                 tol: float | None = None, soft_handles=None, soft_weight: float = 1.0e3):
        if method not in SURFACE_METHODS:
            raise InputError(f"method: {method!r} is not one of {', '.join(SURFACE_METHODS)}")
        if int(iterations) < 1:
            raise InputError(f"iterations: {iterations} must be >= 1")
        if tol is not None and not (np.isfinite(tol) and tol > 0):
            raise InputError(f"tol: {tol} must be a positive number")
        self.tol = None if tol is None else float(tol)
        self.iterations_run = 0
        points = np.asarray(points, np.float64)
        faces = np.asarray(faces, np.int64)
        self.method, self.iterations = method, int(iterations)
        self.roi = np.asarray(roi, np.int64)
        local = np.full(len(points), -1, np.int64)
        local[self.roi] = np.arange(len(self.roi))
        sub = local[faces]
        self.faces = np.ascontiguousarray(sub[(sub >= 0).all(axis=1)])
        self.rest = np.ascontiguousarray(points[self.roi])
        on_face = np.zeros(len(self.roi), bool)
        on_face[self.faces.ravel()] = True
        pinned = local[np.asarray(constrained, np.int64)]
        if (pinned < 0).any():
            raise InputError("constrained vertices must lie in the ROI")
        self.pinned = union_sorted(pinned, np.flatnonzero(~on_face)).astype(np.int32)  # local ids
        self.soft = np.zeros(0, np.int64)
        if soft_handles is not None and method == "laplacian":
            self.soft = intersection_sorted(local[np.asarray(soft_handles, np.int64)], self.pinned)
        self.soft_weight = float(soft_weight)
        started = time.perf_counter()
        self._factor()
        self.factor_seconds = time.perf_counter() - started

    def _factor(self) -> None:
        import igl

        if self.method == "arap":
            self._data = igl.ARAPData()
            # Classic Sorkine-Alexa spokes energy (per-vertex rotations), as SKETCH.md 6.5 writes it;
            # libigl's default for triangles would be spokes-and-rims.
            self._data.energy = igl.ARAP_ENERGY_TYPE_SPOKES
            self._data.max_iter = self.iterations
            igl.arap_precomputation(self.rest, self.faces, 3, self.pinned, self._data)
            return
        from scipy.sparse import diags
        from scipy.sparse.linalg import splu

        laplacian = igl.cotmatrix(self.rest, self.faces).tocsc()
        system = (laplacian.T @ laplacian).tocsc()
        hard = difference_sorted(self.pinned, self.soft)
        free = difference_sorted(np.arange(len(self.rest)), hard)
        penalty = np.zeros(len(self.rest))
        penalty[self.soft] = self.soft_weight
        self._free, self._hard = free, hard
        self._coupling = system[free][:, hard]
        self._penalty = penalty[free]
        self._lu = splu((system[free][:, free] + diags(self._penalty)).tocsc())

    def solve(self, positions) -> np.ndarray:
        """(k, 3) new ROI positions (ROI order) with the constrained vertices at ``positions`` (c', 3),
        given in the order of :attr:`pinned_vertices`."""
        positions = np.asarray(positions, np.float64)
        if positions.shape != (len(self.pinned), 3):
            raise InputError(f"positions: expected shape ({len(self.pinned)}, 3), got {positions.shape}")
        if self.method == "arap":
            import igl

            guess = self.rest.copy()
            guess[self.pinned] = positions
            if self.tol is None:
                self.iterations_run = self.iterations
                return igl.arap_solve(positions, self._data, guess)
            # One local/global iteration per call (equal to one call of max_iter n: libigl keeps no state
            # between iterations but the positions), so the change can be checked after each.
            self._data.max_iter = 1
            limit = self.tol * float(np.linalg.norm(np.ptp(self.rest, axis=0)))
            try:
                for step in range(1, self.iterations + 1):
                    solved = igl.arap_solve(positions, self._data, guess)
                    change = float(np.abs(solved - guess).max())
                    guess, self.iterations_run = solved, step
                    if change <= limit:
                        break
            finally:
                self._data.max_iter = self.iterations
            return guess
        displacement = np.zeros_like(self.rest)
        displacement[self.pinned] = positions - self.rest[self.pinned]
        rhs = -(self._coupling @ displacement[self._hard]) + self._penalty[:, None] * displacement[self._free]
        displacement[self._free] = self._lu.solve(rhs)
        self.iterations_run = 1
        return self.rest + displacement

    @property
    def pinned_vertices(self) -> np.ndarray:
        """(c',) int64 global ids of the constrained vertices, in the order :meth:`solve` takes them."""
        return self.roi[self.pinned]


# ---------------------------------------------------------------------------------------------- edit


@dataclass(frozen=True)
class SurfaceEdit:
    """Result of :func:`surface_edit`.

    Attributes:
        displacement: (n, 3) float64 per-vertex offset, scene units; exactly 0 outside ``roi``.
        roi: (k,) int32 ROI vertex ids (coincident twins of region vertices included).
        weight: (k,) float64 the ROI's falloff (1 at the handles, 0 at the radius).
        anchors: (a,) int32 fixed ring (twins included).
        handles: (h,) int32 handle vertex ids (one per group of coincident vertices: its lowest id).
        targets: (h, 3) float64 handle targets (world).
        target_px: (h, 2) float64 handle targets on screen.
        part: the matched :class:`SilhouettePart`.
        mapping: the :class:`StrokeMapping`.
        distance_px: mean stroke-to-silhouette distance before the edit, pixels.
        radius: ROI radius, scene units.
        method: ``"arap"`` or ``"laplacian"``.
        iterations: ARAP local/global iterations run (1 for the Laplacian's single solve).
        factor_seconds: precomputation / factorisation time.
        seconds: whole edit (silhouettes, match, ROI, factorisation, solve).
    """

    displacement: np.ndarray
    roi: np.ndarray
    weight: np.ndarray
    anchors: np.ndarray
    handles: np.ndarray
    targets: np.ndarray
    target_px: np.ndarray
    part: SilhouettePart
    mapping: StrokeMapping
    distance_px: float
    radius: float
    method: str
    iterations: int
    factor_seconds: float
    seconds: float


def surface_edit(points, faces, camera: SketchCamera, stroke_px, *, gbuffer=None, device=None,
                 method: str = "arap", roi_radius: float | None = None, radius_factor: float = ROI_RADIUS_FACTOR,
                 iterations: int = 10, tol: float | None = None,
                 max_distance_px: float = MAX_MATCH_DISTANCE_PX) -> SurfaceEdit:
    """Over-sketch a silhouette: deform the mesh so the matched silhouette part follows the stroke.

    Args:
        points: (n, 3) current (deformed) vertex positions, scene units.
        faces: (m, 3) int triangles.
        camera: the view the stroke was drawn in.
        stroke_px: (s, 2) pixel samples or a :class:`Stroke`.
        gbuffer: a G-buffer of ``points`` under ``camera`` (None: rendered here on ``device``).
        device: Warp device for the G-buffer render (None: Warp's default).
        method: ``"arap"`` (default) or ``"laplacian"``.
        roi_radius: geodesic ROI radius, scene units (None: :func:`default_roi_radius` with
            ``radius_factor``).
        radius_factor: the default radius's multiple of the largest handle displacement.
        iterations: ARAP local/global iterations (the most, with ``tol``).
        tol: ARAP early stop (:class:`RoiSolver`); None runs every iteration.
        max_distance_px: :func:`match_stroke`'s rejection distance.

    Raises:
        InputError: bad shapes or options, or a stroke that matches no silhouette.
    """
    started = time.perf_counter()
    if method not in SURFACE_METHODS:
        raise InputError(f"method: {method!r} is not one of {', '.join(SURFACE_METHODS)}")
    points = np.asarray(points, np.float64)
    faces = np.asarray(faces)
    if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise InputError(f"points: expected finite shape (n, 3), got {points.shape}")
    if gbuffer is None:
        from warpdeform.sketch.gbuffer import RasterQuery

        gbuffer = RasterQuery(points, faces, device=device).render(camera)
    elif gbuffer.query.point_count != len(points):
        raise InputError(f"gbuffer: rendered from {gbuffer.query.point_count} points, got {len(points)}")
    if not (np.isfinite(radius_factor) and radius_factor > 0):
        raise InputError(f"radius_factor: {radius_factor} must be a positive number")
    parts = extract_silhouettes(gbuffer, faces)
    part, mapping, distance_px = match_stroke(parts, stroke_px, max_distance_px=max_distance_px)
    handles, targets, target_px = handles_and_targets(points, camera, mapping)
    # The solve runs on the mesh with coincident vertices welded (seams of split normals or UVs, as glTF
    # and most DCC exports have): otherwise the region stops at a seam and one side tears away.
    representative = weld_vertices(points)
    welded = representative[np.asarray(faces, np.int64)]
    welded = welded[(welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2]) & (welded[:, 0] != welded[:, 2])]
    handles, first = np.unique(representative[handles], return_index=True)
    handles = handles.astype(np.int32)
    targets, target_px = targets[first], target_px[first]
    radius = (default_roi_radius(points, welded, handles, targets, radius_factor) if roi_radius is None
              else float(roi_radius))
    roi = geodesic_roi(points, welded, handles, radius)
    constrained = np.concatenate([handles, roi.anchors])
    # Zero-area faces have no cotangent weights (libigl's are infinite): they connect the region but
    # stay out of the solve; a vertex on no other face follows its neighbours below.
    corners = points[welded]
    doubled_area = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    edges = mesh_edges(welded)
    mean_edge = float(np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1).mean()) if len(edges) else 0.0
    solid = welded[doubled_area > DEGENERATE_AREA * mean_edge * mean_edge]
    solver = RoiSolver(points, solid, roi.vertices, constrained, method=method, iterations=iterations, tol=tol)
    fixed = points[solver.pinned_vertices].copy()
    where = {int(v): i for i, v in enumerate(solver.pinned_vertices)}
    fixed[[where[int(v)] for v in handles]] = targets
    solved = solver.solve(fixed)
    displacement = np.zeros_like(points)
    displacement[solver.roi] = solved - points[solver.roi]
    # The anchors and unconstrained-by-faces ROI vertices come back from the solver as given; make
    # "fixed" exact (no round-off from the solver's copy).
    displacement[roi.anchors] = 0.0
    _follow_neighbours(displacement, edges, _faceless(roi.vertices, solid, constrained))
    # Every vertex moves with its representative; the region, its weights and the ring gain the twins.
    displacement = displacement[representative]
    slot = np.full(len(points), -1, np.int64)
    slot[roi.vertices] = np.arange(len(roi.vertices))
    region = np.flatnonzero(slot[representative] >= 0).astype(np.int32)
    weight = roi.weight[slot[representative[region]]]
    anchors = np.flatnonzero(np.isin(representative, roi.anchors)).astype(np.int32)
    return SurfaceEdit(displacement=displacement, roi=region, weight=weight, anchors=anchors,
                       handles=handles, targets=targets, target_px=target_px, part=part, mapping=mapping,
                       distance_px=distance_px, radius=radius, method=method,
                       iterations=solver.iterations_run, factor_seconds=solver.factor_seconds,
                       seconds=time.perf_counter() - started)
