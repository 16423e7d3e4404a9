"""Measurement primitives (one Warp kernel each, ``kernels/quality/metrics.py``): distances to bones,
signed volumes, dihedral angles, self-intersecting triangle pairs and ray casts.

Every function takes host arrays or Warp arrays already on ``device`` (:func:`warpdeform.device.as_device`),
so a caller measuring many frames keeps the rest-pose data on the device and uploads only the posed
points. ``device=None`` is Warp's default device, as everywhere in warpdeform.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdeform.device import as_device, resolve_device, to_host
from warpdeform.kernels.quality.metrics import (
    cast_rays_kernel,
    compute_dihedral_angle_kernel,
    compute_triangle_volume_kernel,
    find_intersecting_triangles_kernel,
    measure_bone_axis_distance_kernel,
    measure_segment_distance_kernel,
)

__all__ = [
    "SurfaceMesh",
    "cast_rays",
    "dihedral_angles",
    "distance_to_bone_axis",
    "distance_to_segments",
    "interior_edges",
    "self_intersections",
    "signed_volume",
    "triangle_volumes",
    "turning_angles",
]


def distance_to_segments(points, heads, tails, *, device=None) -> np.ndarray:
    """Distance of each point (n, 3) to the union of segments heads[k] -> tails[k]; (n,) float64."""
    device = resolve_device(device)
    out = wp.empty(len(points), dtype=float, device=device)
    wp.launch(measure_segment_distance_kernel, dim=len(points),
              inputs=[as_device(points, wp.vec3, device), as_device(heads, wp.vec3, device), as_device(tails, wp.vec3, device)],
              outputs=[out], device=device)
    return to_host(out, np.float64)


def distance_to_bone_axis(points, vertex_bone, heads, tails, *, device=None) -> np.ndarray:
    """Distance of each point to the infinite line of its own bone; (n,) float64."""
    device = resolve_device(device)
    out = wp.empty(len(points), dtype=float, device=device)
    wp.launch(measure_bone_axis_distance_kernel, dim=len(points),
              inputs=[as_device(points, wp.vec3, device), as_device(vertex_bone, wp.int32, device),
                      as_device(heads, wp.vec3, device), as_device(tails, wp.vec3, device)],
              outputs=[out], device=device)
    return to_host(out, np.float64)


def triangle_volumes(points, triangles, reference=None, *, device=None) -> np.ndarray:
    """Signed tetrahedron volume (reference, a, b, c) per triangle (m, 3); reference (m, 3) or None
    (the origin). Returns (m,) float64."""
    device = resolve_device(device)
    if reference is None:
        reference = np.zeros((len(triangles), 3))
    out = wp.empty(len(triangles), dtype=float, device=device)
    tris = triangles if isinstance(triangles, wp.array) else np.asarray(triangles, np.int32)
    wp.launch(compute_triangle_volume_kernel, dim=len(triangles),
              inputs=[as_device(points, wp.vec3, device), as_device(tris, wp.vec3i, device),
                      as_device(reference, wp.vec3, device)],
              outputs=[out], device=device)
    return to_host(out, np.float64)


def signed_volume(points, triangles, *, device=None) -> float:
    """Enclosed volume of a closed, consistently oriented triangle mesh (divergence theorem)."""
    return float(np.sum(triangle_volumes(points, triangles, device=device)))


class SurfaceMesh:
    """A triangle mesh on the device with its Warp BVH, for intersection and ray queries; :meth:`update`
    moves its points and refits the BVH instead of rebuilding it (per-frame measurements).

    Args:
        points: (n, 3) positions.
        triangles: (m, 3) vertex indices.
    """

    def __init__(self, points, triangles, *, device=None):
        self.device = device = resolve_device(device)
        tris = np.asarray(triangles, np.int32).reshape(-1, 3)
        self.triangle_count = len(tris)
        self.points = as_device(points, wp.vec3, device)
        self.triangles = as_device(tris, wp.vec3i, device)
        self.mesh = wp.Mesh(points=self.points, indices=as_device(tris.ravel(), wp.int32, device))

    def update(self, points) -> None:
        """Set new positions (n, 3) and refit the BVH."""
        wp.copy(self.points, as_device(points, wp.vec3, self.device))
        self.mesh.refit()

    def intersecting_pairs(self, max_pairs: int = 1_000_000) -> np.ndarray:
        """Pairs (i, j), i < j, of non-adjacent triangles that intersect; (k, 2) int64, sorted."""
        count = wp.zeros(1, dtype=wp.int32, device=self.device)
        pairs = wp.empty(max_pairs, dtype=wp.vec2i, device=self.device)
        wp.launch(find_intersecting_triangles_kernel, dim=self.triangle_count,
                  inputs=[self.mesh.id, self.points, self.triangles, max_pairs], outputs=[count, pairs],
                  device=self.device)
        found = int(to_host(count)[0])
        if found > max_pairs:
            raise RuntimeError(f"more than {max_pairs} intersecting triangle pairs")
        result = to_host(pairs)[:found].astype(np.int64)
        return result[np.lexsort((result[:, 1], result[:, 0]))] if found else np.zeros((0, 2), np.int64)

    def cast_rays(self, origins, directions, *, max_distance: float = 1e6) -> np.ndarray:
        """Distance to the first surface hit along each ray (k,), -1 where none; float64."""
        out = wp.empty(len(origins), dtype=float, device=self.device)
        wp.launch(cast_rays_kernel, dim=len(origins),
                  inputs=[self.mesh.id, as_device(origins, wp.vec3, self.device),
                          as_device(directions, wp.vec3, self.device), float(max_distance)],
                  outputs=[out], device=self.device)
        return to_host(out, np.float64)


def self_intersections(points, triangles, *, device=None, max_pairs: int = 1_000_000) -> np.ndarray:
    """Pairs (i, j), i < j, of non-adjacent triangles that intersect; (k, 2) int64, sorted."""
    return SurfaceMesh(points, triangles, device=device).intersecting_pairs(max_pairs)


def cast_rays(points, triangles, origins, directions, *, device=None, max_distance: float = 1e6) -> np.ndarray:
    """Distance to the first surface hit along each ray (-1: no hit)."""
    return SurfaceMesh(points, triangles, device=device).cast_rays(origins, directions, max_distance=max_distance)


def interior_edges(triangles) -> tuple[np.ndarray, np.ndarray]:
    """Edges shared by exactly two triangles: (edges (k, 2) vertex ids, faces (k, 2) triangle ids)."""
    tris = np.asarray(triangles, np.int64)
    edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    faces = np.tile(np.arange(len(tris)), 3)
    key = np.sort(edges, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, faces = key[order], faces[order]
    same = np.all(key[1:] == key[:-1], axis=1)
    first = np.flatnonzero(same)
    # keep only edges that occur exactly twice
    twice = first[(np.r_[first[1:], -10] != first + 1) & (np.r_[-10, first[:-1]] != first - 1)]
    return key[twice], np.stack([faces[twice], faces[twice + 1]], axis=1)


def dihedral_angles(points, triangles, edge_faces, *, device=None) -> np.ndarray:
    """Angle between the face normals across each edge of ``edge_faces`` (k, 2), in degrees."""
    device = resolve_device(device)
    out = wp.empty(len(edge_faces), dtype=float, device=device)
    tris = triangles if isinstance(triangles, wp.array) else np.asarray(triangles, np.int32)
    faces = edge_faces if isinstance(edge_faces, wp.array) else np.asarray(edge_faces, np.int32)
    wp.launch(compute_dihedral_angle_kernel, dim=len(edge_faces),
              inputs=[as_device(points, wp.vec3, device), as_device(tris, wp.vec3i, device),
                      as_device(faces, wp.vec2i, device)],
              outputs=[out], device=device)
    return np.degrees(to_host(out, np.float64))


def turning_angles(polyline) -> np.ndarray:
    """Turning angle (degrees) at each interior vertex of a polyline (k, 3): 0 where it runs straight."""
    e = np.diff(np.asarray(polyline, np.float64), axis=0)
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", e[:-1], e[1:]), -1.0, 1.0)))
