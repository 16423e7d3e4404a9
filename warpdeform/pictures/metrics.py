"""Per-vertex metrics for heat maps (``--color metric:NAME``), computed by the Warp kernels of
``warpdeform.kernels.pictures.metrics``.

Each metric compares a posed mesh with its rest shape, both in skeleton space (scene units):

- ``edge-strain``: per vertex, the mean over its mesh edges of posed length / rest length, minus 1;
  shown in percent (0 %: edges keep their length; +10 %: stretched by a tenth on average).
- ``distance-to-lbs``: |p_method - p_lbs|, the distance of the vertex from where linear blend skinning of
  the asset's own weights puts it, in scene units (skeleton space).
- ``bulge``: distance from the posed vertex to the posed skeleton's bone segments (parent joint to child
  joint) divided by the rest vertex's distance to the rest skeleton, minus 1; in percent (> 0 swells
  away from the bones, < 0 collapses towards them; the per-vertex form of compare's zone bulge / dip).
- ``volume``: the local volume change of the vertex's triangle fan: the signed volume of the tetrahedra
  joining its incident triangles to its anchor (the closest point of the rest skeleton, carried to the
  same bone and parameter in the pose), posed / rest - 1; in percent (< 0 loses volume, as a collapsing
  elbow does).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from warpdeform.binding import mesh_edges
from warpdeform.device import resolve_device, to_device, to_host
from warpdeform.kernels.pictures.metrics import (
    measure_edge_strain_kernel,
    measure_fan_volume_change_kernel,
    measure_point_distance_kernel,
    measure_skeleton_bulge_kernel,
)

__all__ = ["METRICS", "MetricSpec", "VertexMetrics", "skeleton_segments", "vertex_neighbours",
           "vertex_triangle_fans"]


@dataclass(frozen=True)
class MetricSpec:
    """How one metric is shown: its colour bar title (name and units), the factor from the kernel's
    value to the shown one (100: a ratio shown in percent), whether it is signed (a diverging colour map
    centred on 0) and whether it needs the LBS reference."""

    title: str
    scale: float
    signed: bool
    needs_lbs: bool = False
    needs_skeleton: bool = False


METRICS: dict[str, MetricSpec] = {
    "edge-strain": MetricSpec("edge strain (%)", 100.0, signed=True),
    "distance-to-lbs": MetricSpec("distance to LBS (scene units)", 1.0, signed=False, needs_lbs=True),
    "bulge": MetricSpec("bulge (%)", 100.0, signed=True, needs_skeleton=True),
    "volume": MetricSpec("local volume change (%)", 100.0, signed=True, needs_skeleton=True),
}
"""The metrics ``--color metric:NAME`` knows, by NAME (module docstring for definitions)."""


def vertex_neighbours(triangles: np.ndarray, vertex_count: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR adjacency of the mesh's unique edges: ``(offsets (vertex_count + 1,), neighbours)`` int32,
    vertex i's neighbours being ``neighbours[offsets[i]:offsets[i + 1]]`` (each edge listed from both
    ends, once)."""
    edges = mesh_edges(triangles)  # unique undirected edges, sorted, u <= v
    edges = edges[edges[:, 0] != edges[:, 1]]
    edges = np.concatenate([edges, edges[:, ::-1]])
    count = np.int64(max(vertex_count, 1))
    key = np.sort(edges[:, 0] * count + edges[:, 1])  # by (from, to): one int64 key a directed edge
    edges = np.stack([key // count, key % count], axis=1)
    counts = np.bincount(edges[:, 0], minlength=vertex_count)
    offsets = np.concatenate(([0], np.cumsum(counts))).astype(np.int32)
    return offsets, edges[:, 1].astype(np.int32)


def vertex_triangle_fans(triangles: np.ndarray, vertex_count: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists of each vertex's incident triangles: ``(offsets (vertex_count + 1,), triangle indices)``
    int32."""
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    corner_vertex = triangles.ravel()
    corner_triangle = np.repeat(np.arange(len(triangles)), 3)
    order = np.argsort(corner_vertex, kind="stable")
    counts = np.bincount(corner_vertex, minlength=vertex_count)
    offsets = np.concatenate(([0], np.cumsum(counts))).astype(np.int32)
    return offsets, corner_triangle[order].astype(np.int32)


def skeleton_segments(joint_positions: np.ndarray, joint_parent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(heads, tails) (k, 3) float64 of the bone segments parent joint -> joint; a skeleton of one joint
    gives one zero-length segment at it, so distances stay defined."""
    joint_positions = np.asarray(joint_positions, dtype=np.float64).reshape(-1, 3)
    children = np.flatnonzero(np.asarray(joint_parent) >= 0)
    if len(children) == 0:
        return joint_positions[:1].copy(), joint_positions[:1].copy()
    return joint_positions[np.asarray(joint_parent)[children]], joint_positions[children]


class VertexMetrics:
    """The per-vertex metrics of one mesh against its rest shape; topology is uploaded once.

    rest_points: (n, 3) skeleton-space rest positions; triangles: (m, 3) int; rest_joints: (j, 3) rest
    joint positions and joint_parent (j,) int, for the skeleton metrics. ``device``: a Warp device name,
    None = Warp's default.
    """

    def __init__(self, rest_points, triangles, rest_joints=None, joint_parent=None, *, device=None):
        self.device = resolve_device(device)
        self.rest = np.asarray(rest_points, dtype=np.float64).reshape(-1, 3)
        self.vertex_count = len(self.rest)
        self.triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        self.joint_parent = None if joint_parent is None else np.asarray(joint_parent)
        self._rest_device = to_device(self.rest, wp.vec3, self.device)
        self._rest_segments = (skeleton_segments(rest_joints, self.joint_parent)
                               if rest_joints is not None else None)
        self._neighbours = None
        self._fans = None

    def _out(self) -> wp.array:
        return wp.empty(self.vertex_count, dtype=float, device=self.device)

    def edge_strain(self, posed_points) -> np.ndarray:
        """(n,) float64: mean posed / rest length of the vertex's edges, minus 1 (a ratio, not percent)."""
        if self._neighbours is None:
            offsets, neighbours = vertex_neighbours(self.triangles, self.vertex_count)
            self._neighbours = (to_device(offsets, wp.int32, self.device), to_device(neighbours, wp.int32, self.device))
        out = self._out()
        wp.launch(measure_edge_strain_kernel, dim=self.vertex_count,
                  inputs=[self._rest_device, to_device(posed_points, wp.vec3, self.device), *self._neighbours],
                  outputs=[out], device=self.device)
        return to_host(out, np.float64)

    def distance(self, posed_points, reference_points) -> np.ndarray:
        """(n,) float64: |posed - reference| per vertex, scene units."""
        out = self._out()
        wp.launch(measure_point_distance_kernel, dim=self.vertex_count,
                  inputs=[to_device(posed_points, wp.vec3, self.device),
                          to_device(reference_points, wp.vec3, self.device)],
                  outputs=[out], device=self.device)
        return to_host(out, np.float64)

    def _segments(self, posed_joints):
        if self._rest_segments is None:
            raise ValueError("VertexMetrics: skeleton metrics need rest_joints and joint_parent")
        rest_heads, rest_tails = self._rest_segments
        posed_heads, posed_tails = skeleton_segments(posed_joints, self.joint_parent)
        return [to_device(v, wp.vec3, self.device) for v in (rest_heads, rest_tails, posed_heads, posed_tails)]

    def bulge(self, posed_points, posed_joints) -> np.ndarray:
        """(n,) float64: posed / rest distance to the skeleton's segments, minus 1 (a ratio).
        posed_joints: (j, 3) posed joint positions, the same space as the points."""
        out = self._out()
        wp.launch(measure_skeleton_bulge_kernel, dim=self.vertex_count,
                  inputs=[self._rest_device, to_device(posed_points, wp.vec3, self.device),
                          *self._segments(posed_joints)],
                  outputs=[out], device=self.device)
        return to_host(out, np.float64)

    def volume_change(self, posed_points, posed_joints) -> np.ndarray:
        """(n,) float64: the vertex fan's anchored volume, posed / rest - 1 (a ratio)."""
        if self._fans is None:
            offsets, fans = vertex_triangle_fans(self.triangles, self.vertex_count)
            self._fans = (to_device(self.triangles.astype(np.int32), wp.vec3i, self.device),
                          to_device(offsets, wp.int32, self.device), to_device(fans, wp.int32, self.device))
        out = self._out()
        wp.launch(measure_fan_volume_change_kernel, dim=self.vertex_count,
                  inputs=[self._rest_device, to_device(posed_points, wp.vec3, self.device), *self._fans,
                          *self._segments(posed_joints)],
                  outputs=[out], device=self.device)
        return to_host(out, np.float64)

    def metric(self, name: str, posed_points, *, posed_joints=None, lbs_points=None) -> np.ndarray:
        """Metric ``name`` (a key of :data:`METRICS`) in its shown units (percent for ratios), (n,)."""
        spec = METRICS[name]
        if name == "edge-strain":
            values = self.edge_strain(posed_points)
        elif name == "distance-to-lbs":
            values = self.distance(posed_points, lbs_points)
        elif name == "bulge":
            values = self.bulge(posed_points, posed_joints)
        else:
            values = self.volume_change(posed_points, posed_joints)
        return values * spec.scale
