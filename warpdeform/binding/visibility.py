"""Visibility (METHOD.md 5.2): whether the segment between a point and a vertex crosses the mesh.

Owns: :class:`Visibility` (the rest mesh as one Warp BVH per connected component, uploaded by
:func:`~warpdeform.device_model.put_surface`, and its ray test) and :data:`VISIBILITY_EPSILON`. Rays test
only the vertex's own component (libigl's ``bone_visible`` semantics per component), so a sleeve or an
eyeball neither hides nor is hidden. Imports ``device``, ``device_model``, :mod:`warpdeform.binding.topology`
and the kernels.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdeform.binding.topology import MeshTopology
from warpdeform.device import as_device, to_device, to_host
from warpdeform.device_model import put_surface
from warpdeform.kernels.binding.visibility import check_visibility_kernel, count_ray_crossings_kernel

__all__ = ["VISIBILITY_EPSILON", "Visibility"]

VISIBILITY_EPSILON = 1e-4
"""Relative slack of a visibility ray: hits within this fraction of the target are ignored (METHOD.md 5.2)."""


class Visibility:
    """The rest mesh for visibility rays (``kernels.records.SurfaceQuery``): one Warp BVH per connected
    component, so a separate shell (a sleeve, an eyeball, an interior sphere) never hides a vertex of
    another, plus the vertex -> faces CSR.

    Args:
        points: (vertex_count, 3) rest positions.
        topology: the mesh's connectivity (:meth:`MeshTopology.build`).
        device: Warp device (resolved).

    Attributes:
        device: the Warp device.
        points: the positions on the device, (vertex_count,) vec3.
        surface: the ``SurfaceQuery`` record the binding kernels take.
        meshes: its Warp meshes (one per component; they keep the BVHs alive).
        component_count: connected components that own faces.
    """

    def __init__(self, points, topology: MeshTopology, device):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        self.device = device
        n = len(points)
        tris = topology.triangles
        edges = topology.edges
        graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
        _, vertex_component = connected_components(graph, directed=False)
        face_component = vertex_component[tris[:, 0]] if len(tris) else np.zeros(0, np.int64)
        # Renumber components that own faces 0..c-1; vertices on no face get -1.
        owners = np.flatnonzero(np.bincount(face_component, minlength=vertex_component.max(initial=0) + 1))
        lookup = np.full(vertex_component.max(initial=0) + 1, -1, np.int64)
        lookup[owners] = np.arange(len(owners))
        vertex_component = lookup[vertex_component]
        self.component_count = len(owners)
        if len(owners) <= 1:
            # One component (the common case): the faces keep their order.
            sorted_tris, start = tris, np.array([0, len(tris)], np.int32)[:len(owners) + 1]
            vertex_face = topology.on_device("face", device)
        else:
            face_component = lookup[face_component]
            order = np.argsort(face_component, kind="stable")
            sorted_tris = tris[order]
            start = np.searchsorted(face_component[order], np.arange(len(owners) + 1)).astype(np.int32)
            # Vertex -> faces in the sorted face order.
            rank = np.empty(len(order), np.int64)
            rank[order] = np.arange(len(order))
            vertex_face = rank[topology.face].astype(np.int32)
        uploaded = put_surface(points, sorted_tris, start, vertex_component, topology.on_device("face_start", device),
                               vertex_face, device)
        self.points, self.meshes, self.surface = uploaded.points, uploaded.meshes, uploaded.query

    def sees(self, origins, vertices) -> np.ndarray:
        """Whether each origin sees its vertex (kernels.binding.visibility.sees_vertex), (k,) bool.

        Args:
            origins: (k, 3) points, host or a Warp vec3 array on the device.
            vertices: (k,) vertex indices.
        """
        k = len(vertices)
        if k == 0:
            return np.zeros(0, bool)
        result = wp.empty(k, dtype=wp.int32, device=self.device)
        wp.launch(check_visibility_kernel, dim=k,
                  inputs=[self.surface, self.points, to_device(np.asarray(vertices, np.int32), wp.int32, self.device),
                          as_device(origins, wp.vec3, self.device), VISIBILITY_EPSILON],
                  outputs=[result], device=self.device)
        return to_host(result) == 1

    def ray_crossings(self, origins, directions, vertices, step: float, max_crossings: int = 64):
        """Crossings of the rays origin + s direction (s > 0) with the faces of each vertex's own component.

        Args:
            origins: (k, 3) ray origins.
            directions: (k, 3) unit directions.
            vertices: (k,) vertex indices naming the component each ray is cast against.
            step: distance a ray is moved past each hit before the next query (scene units).
            max_crossings: most crossings counted per ray.

        Returns:
            ``(crossings (k,) int, first (k,) float)``: the number of faces crossed (odd: the origin is
            inside a closed component) and the distance to the first, -1 where there is none.
        """
        k = len(vertices)
        if k == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        crossings = wp.empty(k, dtype=wp.int32, device=self.device)
        first = wp.empty(k, dtype=float, device=self.device)
        wp.launch(count_ray_crossings_kernel, dim=k,
                  inputs=[self.surface, to_device(np.asarray(vertices, np.int32), wp.int32, self.device),
                          to_device(np.asarray(origins, np.float64).reshape(-1, 3), wp.vec3, self.device),
                          to_device(np.asarray(directions, np.float64).reshape(-1, 3), wp.vec3, self.device),
                          float(step), int(max_crossings)],
                  outputs=[crossings, first], device=self.device)
        return to_host(crossings).astype(np.int64), to_host(first).astype(np.float64)
