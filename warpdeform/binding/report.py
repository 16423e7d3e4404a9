"""How good a binding is (METHOD.md 5.5): per-edge gap ratio, adjacency violations, t flips, and
attachments that do not see their vertex.

Owns: :class:`EdgeMeasure` (the per-edge kernel of ``kernels/binding/report.py``, shared by the report
and B2's stopping rule), :class:`BindingReport`, :func:`binding_report`, :func:`surface_report` and
:data:`GAP_RATIO`. Imports ``device``, ``device_model``, ``types``, :mod:`warpdeform.binding.topology`,
:mod:`warpdeform.binding.visibility` and the kernels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpdeform.binding.topology import MeshTopology, bone_adjacency
from warpdeform.binding.visibility import Visibility
from warpdeform.device import resolve_device, to_device, to_host
from warpdeform.device_model import put_binding, put_bones
from warpdeform.kernels.binding.report import measure_binding_edges_kernel
from warpdeform.kernels.records import DeviceBones, VertexBinding
from warpdeform.types import AttachmentBinding

__all__ = ["GAP_RATIO", "BindingReport", "EdgeMeasure", "binding_report", "surface_report"]

GAP_RATIO = 3.0
"""An edge is a gap when its attachments are this many times farther apart than its vertices (5.5)."""


class EdgeMeasure:
    """Per-edge binding metrics of METHOD.md 5.5 (``measure_binding_edges_kernel``) on one mesh: the
    report's and B2's stopping rule's single implementation.

    Args:
        points: the mesh's rest positions on the device, (vertex_count,) vec3.
        edges: (k, 2) int undirected edges (:attr:`MeshTopology.edges`).
        bones: the bones with their skeleton adjacency (:func:`~warpdeform.device_model.put_bones` with
            ``adjacent``).
        device: Warp device.
    """

    def __init__(self, points: wp.array, edges: np.ndarray, bones: DeviceBones, device):
        self.device = device
        self.points = points
        self.bones = bones
        self.edge_count = len(edges)
        self.edges = to_device(np.asarray(edges, np.int32).reshape(-1, 2), wp.vec2i, device)
        k = max(self.edge_count, 1)
        self.gap = wp.zeros(k, dtype=float, device=device)
        self.violation = wp.zeros(k, dtype=wp.int32, device=device)
        self.flip = wp.zeros(k, dtype=wp.int32, device=device)

    def measure(self, binding: VertexBinding):
        """(gap ratio (k,) float, violation (k,) bool, t flip (k,) bool) per edge, on the host."""
        k = self.edge_count
        if k:
            wp.launch(measure_binding_edges_kernel, dim=k, inputs=[self.edges, self.points, binding, self.bones],
                      outputs=[self.gap, self.violation, self.flip], device=self.device)
        return to_host(self.gap)[:k], to_host(self.violation)[:k] == 1, to_host(self.flip)[:k] == 1

    def gap_fraction(self, binding: VertexBinding) -> float:
        """Fraction of edges whose attachments are more than :data:`GAP_RATIO` times farther apart than their vertices."""
        gap = self.measure(binding)[0]
        return float(np.mean(gap > GAP_RATIO)) if len(gap) else 0.0


@dataclass
class BindingReport:
    """METHOD.md 5.5 binding-quality metrics of one mesh's binding."""

    vertex_count: int
    edge_count: int
    gap_fraction: float
    """Fraction of edges whose attachments are more than 3x farther apart than their vertices."""
    gap_max: float
    gap_threshold: float
    """The gap ratio above which an edge counts as a gap (METHOD.md 5.5: 3)."""
    adjacency_violations: int
    """Edges whose two bones are neither equal nor share a joint."""
    t_flips: int
    """Same-bone edges along the bone whose t runs backwards."""
    invisible: int
    """Vertices whose attachment does not see them (the segment crosses the mesh)."""
    vertices_per_bone: dict[str, int] = field(default_factory=dict)


def binding_report(binding: AttachmentBinding, points_skel, triangles, *, device=None) -> BindingReport:
    """Measure a binding (METHOD.md 5.5) on its bind-pose mesh (skeleton space)."""
    device = resolve_device(device)
    points = np.asarray(points_skel, np.float64)
    topology = MeshTopology.build(len(points), triangles, device)
    return surface_report(binding, points, topology, Visibility(points, topology, device))


def surface_report(binding: AttachmentBinding, points: np.ndarray, topology: MeshTopology,
                   visibility: Visibility) -> BindingReport:
    """:func:`binding_report` on a mesh whose connectivity and visibility BVHs are already built
    (``points`` (vertex_count, 3) skeleton space, as ``visibility`` was built from)."""
    device = visibility.device
    bones = binding.bones
    on_device = put_binding(bones, binding.vertex_bone, binding.vertex_t, device)
    edges = EdgeMeasure(visibility.points, topology.edges, put_bones(bones, device, adjacent=bone_adjacency(bones)), device)
    gaps, violation, flip = edges.measure(on_device)
    k = edges.edge_count
    visible = visibility.sees(on_device.vertex_attach, np.arange(len(points)))
    counts = np.bincount(binding.vertex_bone, minlength=bones.bone_count)
    return BindingReport(
        vertex_count=len(points),
        edge_count=k,
        gap_fraction=float(np.mean(gaps > GAP_RATIO)) if k else 0.0,
        gap_max=float(gaps.max(initial=0.0)),
        gap_threshold=GAP_RATIO,
        adjacency_violations=int(violation.sum()),
        t_flips=int(flip.sum()),
        invisible=int((~visible).sum()),
        vertices_per_bone={bones.bone_name[b]: int(counts[b]) for b in range(bones.bone_count) if counts[b]},
    )
