"""Connectivity: the mesh's (CSR arrays built on the device) and the bones' (shared joints).

Owns: :class:`MeshTopology` (vertex -> faces, vertex -> neighbours, undirected edges; built by the
kernels of ``kernels/binding/topology.py``), :func:`mesh_edges` (the same edges on the host, for host
code that has no topology at hand), :func:`bone_adjacency` and :func:`bone_hops`. Imports
``device``, ``device_model``, ``types`` and the kernels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpdeform.arrays import unique_sorted
from warpdeform.device import resolve_device, sort_keys, to_device, to_host
from warpdeform.device_model import put_adjacency
from warpdeform.kernels.binding.topology import (
    compact_edges_kernel,
    compact_half_edges_kernel,
    emit_corner_keys_kernel,
    emit_half_edge_keys_kernel,
    mark_distinct_half_edges_kernel,
)
from warpdeform.kernels.records import MeshAdjacency
from warpdeform.types import Bones

__all__ = ["MeshTopology", "bone_adjacency", "bone_hops", "mesh_edges"]


def mesh_edges(triangles) -> np.ndarray:
    """The sorted unique undirected edges of triangles ((m, 3) vertex indices), (e, 2) int64, the smaller
    index first (host NumPy)."""
    faces = np.asarray(triangles, np.int64).reshape(-1, 3)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    # One int64 key per edge: a 1-D unique is several times faster than np.unique(axis=0).
    count = int(faces.max()) + 1 if len(faces) else 1
    keys = unique_sorted(edges[:, 0] * count + edges[:, 1])
    return np.stack([keys // count, keys % count], axis=1)


@dataclass
class MeshTopology:
    """Connectivity of a triangle mesh for binding, as CSR arrays on the host: vertex -> faces (each row
    in increasing face order), vertex -> neighbours (increasing) and the undirected edges (u < v, sorted).
    Built on the device by the kernels of ``kernels/binding/topology.py``."""

    triangles: np.ndarray
    """(m, 3) int32."""
    edges: np.ndarray
    """Unique undirected edges (k, 2), int32, u < v, sorted."""
    face_start: np.ndarray
    face: np.ndarray
    neighbour_start: np.ndarray
    neighbour: np.ndarray
    device_copies: dict = field(default_factory=dict, repr=False, compare=False)
    """The CSR arrays above as built, by name, on the device that built them (read-only)."""

    def on_device(self, name: str, device) -> wp.array:
        """CSR array ``name`` on ``device``: the one built there, else an upload."""
        built = self.device_copies.get(name)
        if built is not None and built.device == device:
            return built
        return to_device(np.asarray(getattr(self, name), np.int32), wp.int32, device)

    def adjacency(self, device) -> MeshAdjacency:
        """The vertex -> neighbours CSR on ``device``, as the binding kernels read it
        (:func:`~warpdeform.device_model.put_adjacency`)."""
        return put_adjacency(self.on_device("neighbour_start", device), self.on_device("neighbour", device), device)

    @classmethod
    def build(cls, vertex_count: int, triangles: np.ndarray, device=None) -> MeshTopology:
        """The connectivity of ``triangles`` ((m, 3) vertex indices) over ``vertex_count`` vertices,
        built on ``device`` (sorts and scans of Warp arrays), kept there and read back."""
        device = resolve_device(device)
        tris = np.ascontiguousarray(np.asarray(triangles, np.int32).reshape(-1, 3))
        m, n = len(tris), int(vertex_count)
        if m == 0:
            empty = np.zeros(0, np.int32)
            return cls(tris, np.zeros((0, 2), np.int32), np.zeros(n + 1, np.int32), empty, np.zeros(n + 1, np.int32), empty)
        triangles_d = to_device(tris, wp.int32, device)

        # vertex -> faces: sort corners by vertex (stable: faces stay in increasing order).
        corner_vertex = wp.empty(6 * m, dtype=wp.int32, device=device)
        corner_face = wp.empty(6 * m, dtype=wp.int32, device=device)
        face_count = wp.zeros(n + 1, dtype=wp.int32, device=device)
        wp.launch(emit_corner_keys_kernel, dim=(m, 3), inputs=[triangles_d], outputs=[corner_vertex, corner_face, face_count],
                  device=device)
        wp.utils.radix_sort_pairs(corner_vertex, corner_face, 3 * m)
        face_start = wp.empty(n + 1, dtype=wp.int32, device=device)
        wp.utils.array_scan(face_count, face_start, inclusive=False)

        # vertex -> neighbours and edges: sort both directions of every side, keep the first of each run.
        keys = wp.empty(12 * m, dtype=wp.int64, device=device)
        wp.launch(emit_half_edge_keys_kernel, dim=(m, 3), inputs=[triangles_d, n], outputs=[keys], device=device)
        sort_keys(keys, 6 * m)
        keep = wp.empty(6 * m, dtype=wp.int32, device=device)
        wp.launch(mark_distinct_half_edges_kernel, dim=6 * m, inputs=[keys, n], outputs=[keep], device=device)
        position = wp.empty(6 * m, dtype=wp.int32, device=device)
        wp.utils.array_scan(keep, position, inclusive=False)
        distinct = int(to_host(position)[-1] + to_host(keep)[-1])
        neighbour = wp.empty(max(distinct, 1), dtype=wp.int32, device=device)
        neighbour_count = wp.zeros(n + 1, dtype=wp.int32, device=device)
        is_edge = wp.zeros(max(distinct, 1), dtype=wp.int32, device=device)
        wp.launch(compact_half_edges_kernel, dim=6 * m, inputs=[keys, keep, position, n],
                  outputs=[neighbour, neighbour_count, is_edge], device=device)
        neighbour_start = wp.empty(n + 1, dtype=wp.int32, device=device)
        wp.utils.array_scan(neighbour_count, neighbour_start, inclusive=False)
        edge_position = wp.empty(max(distinct, 1), dtype=wp.int32, device=device)
        wp.utils.array_scan(is_edge, edge_position, inclusive=False)
        edge_count = distinct // 2 if distinct else 0
        edges = wp.empty(max(edge_count, 1), dtype=wp.vec2i, device=device)
        wp.launch(compact_edges_kernel, dim=6 * m, inputs=[keys, keep, position, is_edge, edge_position, n],
                  outputs=[edges], device=device)
        return cls(
            triangles=tris,
            edges=to_host(edges)[:edge_count].astype(np.int32).reshape(-1, 2),
            face_start=to_host(face_start, np.int32),
            face=to_host(corner_face)[:3 * m].astype(np.int32),
            neighbour_start=to_host(neighbour_start, np.int32),
            neighbour=to_host(neighbour)[:distinct].astype(np.int32),
            device_copies={"face_start": face_start, "face": corner_face[:3 * m], "neighbour_start": neighbour_start,
                           "neighbour": neighbour[:distinct]},
        )


def bone_adjacency(bones: Bones) -> np.ndarray:
    """(bone_count, bone_count) bool: bones that share a joint (a bone is adjacent to itself)."""
    # Each bone's ends as joint indices; a leaf extension's missing tail (-1) matches nothing.
    ends = np.stack([bones.bone_joint, bones.bone_child], axis=1).astype(np.int64)
    shared = (ends[:, None, :, None] == ends[None, :, None, :]) & (ends[:, None, :, None] >= 0)
    return shared.any(axis=(2, 3))


def bone_hops(bones: Bones) -> np.ndarray:
    """(bone_count, bone_count) int32: fewest steps between bones through shared joints (0 to itself,
    1 to a bone sharing a joint; bone_count where unreachable), by breadth-first search (SciPy)."""
    from scipy.sparse.csgraph import shortest_path

    count = bones.bone_count
    steps = shortest_path(bone_adjacency(bones).astype(np.int8), unweighted=True, directed=False)
    return np.where(np.isfinite(steps), steps, count).astype(np.int32)
