"""Silhouette over-sketching (SKETCH.md 6): silhouette extraction + stroke match on a 1080p G-buffer, and
an ARAP edit of a ~10 k-vertex ROI on a ~100 k-vertex mesh, on the CPU (issue 13's performance items).

Mesh: a UV sphere built in NumPy (``--rings`` x ``--segments``, 99 602 vertices by default). Camera:
perspective, 1920x1080, the sphere filling most of the image height. Stroke: an 8 px bump over about a
radian of the sphere's right-hand silhouette.

Timed (median [min-max] of ``--repeats`` rounds, one call each):

- ``silhouettes_match``: :func:`extract_silhouettes` (the Warp silhouette-mask kernel, read-back, vertex
  assignment, segmentation, tracing) + :func:`match_stroke`. The G-buffer is re-rendered (untimed) before
  each round so the mask is not cached; the render itself is reported once as ``render_1080p``;
- ``roi``: handles, targets and the geodesic ROI (Dijkstra) for a radius chosen to hold ``--roi`` vertices;
- ``arap_factor`` / ``arap_solve``: :class:`RoiSolver` precomputation (libigl ``arap_precomputation``) and
  one edit after it (``arap_solve``, ``--iterations`` local/global iterations): the issue's
  "<= 0.2 s per edit on the CPU after factorisation";
- ``laplacian_factor`` / ``laplacian_solve``: the Laplacian-editing option's peer numbers.

    python bench/bench_sculpt.py [--rings 250 --segments 400] [--roi 10000] [--iterations 10] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import machine

from warpdeform.device import init_warp
from warpdeform.sketch import RasterQuery, SketchCamera
from warpdeform.sketch.surface import (
    RoiSolver,
    extract_silhouettes,
    geodesic_roi,
    handles_and_targets,
    match_stroke,
)


def uv_sphere(rings: int, segments: int):
    """(points (n, 3) float64, faces (m, 3) int32) of a closed unit UV sphere."""
    polar = np.linspace(0.0, np.pi, rings + 1)[1:-1]
    azimuth = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack(np.broadcast_arrays(np.sin(polar)[:, None] * np.cos(azimuth), np.cos(polar)[:, None],
                                        np.sin(polar)[:, None] * np.sin(azimuth)), axis=-1).reshape(-1, 3)
    points = np.concatenate([[[0.0, 1.0, 0.0]], ring, [[0.0, -1.0, 0.0]]])
    last = len(points) - 1
    b = np.arange(segments)
    top = np.stack([np.zeros(segments, int), 1 + (b + 1) % segments, 1 + b], 1)
    base = 1 + (rings - 2) * segments
    bottom = np.stack([np.full(segments, last), base + b, base + (b + 1) % segments], 1)
    r = np.arange(rings - 2)[:, None]
    a0 = 1 + r * segments + b
    a1 = 1 + r * segments + (b + 1) % segments
    quads = np.stack([np.stack([a0, a1, a1 + segments], -1), np.stack([a0, a1 + segments, a0 + segments], -1)], 2)
    return points, np.concatenate([top, bottom, quads.reshape(-1, 3)]).astype(np.int32)


def timed(fn, repeats: int, setup=None):
    samples, result = [], None
    for _ in range(repeats):
        if setup is not None:
            setup()
        started = time.perf_counter()
        result = fn()
        samples.append(time.perf_counter() - started)
    return {"median": statistics.median(samples), "min": min(samples), "max": max(samples)}, result


def show(name: str, stats: dict) -> None:
    print(f"{name}.seconds {stats['median']:.4f} [{stats['min']:.4f}-{stats['max']:.4f}]", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--rings", type=int, default=250)
    parser.add_argument("--segments", type=int, default=400)
    parser.add_argument("--width", type=int, default=1920)
    parser.add_argument("--height", type=int, default=1080)
    parser.add_argument("--roi", type=int, default=10000)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    init_warp()
    print(f"# {machine()}", flush=True)
    points, faces = uv_sphere(args.rings, args.segments)
    camera = SketchCamera.look_at([0.3, 0.4, 4.0], [0.0, 0.0, 0.0], (0.0, 1.0, 0.0), np.radians(40),
                                  (args.width, args.height))
    query = RasterQuery(points, faces, device=args.device)
    started = time.perf_counter()
    gbuffer = query.render(camera)
    gbuffer.pixel_face  # noqa: B018 - read back inside the render's time
    print(f"# mesh {len(points)} points, {len(faces)} triangles; {args.width}x{args.height}; "
          f"device {args.device}", flush=True)
    print(f"render_1080p.seconds {time.perf_counter() - started:.4f} (first render, with module load)", flush=True)

    parts = extract_silhouettes(gbuffer, faces)
    outline = parts[0].pixels
    centre = outline.mean(axis=0)
    radius = np.linalg.norm(outline - centre, axis=1).mean() + 0.5
    angle = np.linspace(-0.5, 0.5, 400)
    offset = 8.0 * np.sin(np.pi * (angle + 0.5))
    stroke = np.stack([centre[0] + (radius + offset) * np.cos(angle), centre[1] + (radius + offset) * np.sin(angle)], 1)

    stats, (_part, mapping, distance) = timed(lambda: match_stroke(extract_silhouettes(gbuffer, faces), stroke),
                                             args.repeats, setup=lambda: query.render(camera, out=gbuffer))
    show("silhouettes_match", stats)
    print(f"# {len(parts)} parts, {gbuffer.silhouette_mask().sum()} silhouette pixels, matched span "
          f"{len(mapping.span)} px, stroke {len(mapping.stroke)} samples, distance {distance:.2f} px", flush=True)

    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    from warpdeform.binding import mesh_edges

    handles, targets, _ = handles_and_targets(points, camera, mapping)
    edges = mesh_edges(faces)
    graph = coo_matrix((np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1), (edges[:, 0], edges[:, 1])),
                       shape=(len(points),) * 2).tocsr()
    everywhere = np.sort(dijkstra(graph, directed=False, indices=handles, min_only=True))
    roi_radius = float(everywhere[min(args.roi, len(points)) - 1])

    def roi():
        found_handles, found_targets, _ = handles_and_targets(points, camera, mapping)
        return found_handles, found_targets, geodesic_roi(points, faces, found_handles, roi_radius)

    stats, (handles, targets, region) = timed(roi, args.repeats)
    show("roi", stats)
    print(f"# ROI {len(region.vertices)} vertices (radius {roi_radius:.4f}), {len(handles)} handles, "
          f"{len(region.anchors)} anchors", flush=True)
    constrained = np.concatenate([handles, region.anchors])
    for method in ("arap", "laplacian"):
        stats, solver = timed(lambda m=method: RoiSolver(points, faces, region.vertices, constrained, method=m,
                                                         iterations=args.iterations), args.repeats)
        show(f"{method}_factor", stats)
        fixed = points[solver.pinned_vertices].copy()
        where = {int(v): i for i, v in enumerate(solver.pinned_vertices)}
        fixed[[where[int(v)] for v in handles]] = targets
        stats, _ = timed(lambda s=solver, f=fixed: s.solve(f), args.repeats)
        show(f"{method}_solve", stats)
    print(f"# arap_solve runs {args.iterations} local/global iterations", flush=True)


if __name__ == "__main__":
    main()
