"""How good a binding is (METHOD.md 5.5): per-edge gap ratio, adjacency violations, t flips,
attachments that do not see their vertex, and the vertices whose binding is doubtful (issue 9 item 4).

Owns: :class:`EdgeMeasure` (the per-edge kernel of ``kernels/binding/report.py``, shared by the report
and B2's stopping rule), :class:`BindingReport`, :func:`binding_report`, :func:`surface_report`,
:func:`doubtful_flags`, :func:`bone_inner_ends`, :func:`report_envelopes` and :data:`GAP_RATIO`, :data:`CLAMP_OVERSHOOT`,
:data:`RUNNER_UP_MARGIN`, :data:`DOUBTFUL_KINDS`. Imports ``device``, ``device_model``, ``types``, :mod:`warpdeform.binding.topology`,
:mod:`warpdeform.binding.visibility` and the kernels.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpdeform.binding.envelope import bone_radius_profile
from warpdeform.binding.influence import bone_influence_fractions
from warpdeform.binding.topology import MeshTopology, bone_adjacency
from warpdeform.binding.visibility import Visibility
from warpdeform.device import resolve_device, to_device, to_host
from warpdeform.device_model import put_binding, put_bones
from warpdeform.kernels.binding.report import (
    DOUBTFUL_CLAMPED,
    DOUBTFUL_NEIGHBOUR,
    DOUBTFUL_RUNNER_UP,
    DOUBTFUL_SEAM,
    INNER_HEAD,
    INNER_TAIL,
    flag_doubtful_vertices_kernel,
    measure_binding_edges_kernel,
)
from warpdeform.kernels.records import DeviceBones, VertexBinding
from warpdeform.types import AttachmentBinding, Bones

__all__ = [
    "CLAMP_OVERSHOOT",
    "DOUBTFUL_KINDS",
    "GAP_RATIO",
    "RUNNER_UP_MARGIN",
    "BindingReport",
    "EdgeMeasure",
    "binding_report",
    "bone_inner_ends",
    "doubtful_flags",
    "report_envelopes",
    "surface_report",
]

GAP_RATIO = 3.0
"""An edge is a gap when its attachments are this many times farther apart than its vertices (5.5)."""

CLAMP_OVERSHOOT = 0.5
"""A vertex whose t is clamped at an inner end of its bone is doubtful when it lies past that end, along
the bone's axis, by more than this fraction of its distance |v - a| to the attachment (the direction from
the joint to the vertex is within 60 degrees of the axis, i.e. more than 30 degrees past the plane
through the joint square to the bone). Vertices just past a joint, on the outside of a bent one, stay
below it: they belong to the joint and the deformation blends them across it."""

RUNNER_UP_MARGIN = 0.1
"""A vertex is doubtful when a candidate bone not adjacent to its own (sharing no joint with it: another
limb) scores within RUNNER_UP_MARGIN |v - a| of its own bone, or better. The score is the envelope
modes' (distance minus limb radius at the projection's t, 0 past an inner end), with the radii fitted
from the binding being reported (:func:`report_envelopes`), so the flag means the same for every mode.
Adjacent bones are left out: across one joint the deformation blends them, so the choice matters little."""

DOUBTFUL_KINDS = {"clamped": int(DOUBTFUL_CLAMPED), "runner_up": int(DOUBTFUL_RUNNER_UP),
                  "neighbour": int(DOUBTFUL_NEIGHBOUR), "seam": int(DOUBTFUL_SEAM)}
"""The flag bits :func:`doubtful_flags` returns, by the names the report uses."""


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
    doubtful: int = 0
    """Vertices whose binding is doubtful: any of the four flags below (:func:`doubtful_flags`)."""
    doubtful_clamped: int = 0
    """Vertices whose t is clamped at an inner end of their bone (t = 0 at a joint another candidate
    bone ends at, t = 1 at a joint another candidate bone starts from), past it by more than
    :data:`CLAMP_OVERSHOOT` of |v - a| along the axis."""
    doubtful_runner_up: int = 0
    """Vertices with a candidate bone of another limb (not adjacent to their own) within
    :data:`RUNNER_UP_MARGIN` of their distance to their own bone."""
    doubtful_neighbour: int = 0
    """Vertices with a mesh neighbour bound to a bone neither equal nor adjacent to theirs (the
    endpoints of the adjacency violations)."""
    doubtful_seam: int = 0
    """Vertices on a seam a joint's blend cannot cross: the vertex, or a mesh neighbour, is attached
    inside a joint's smoothing zone (the binding's default influence lengths) and the other is bound to
    a bone that joint does not touch, so the edge between them stretches when the joint turns (issue 9:
    the armpit's connectors beside the spine -> chest bone, the pelvis -> hip connector beside the
    pelvis -> spine bone and the thigh; 17 of the 24 vertices its randomised family still counts, an end
    of 6678 of its 8734 edges stretched past 3x, where the other three flags name 8)."""
    doubtful_per_bone: dict[str, int] = field(default_factory=dict)
    """Doubtful vertices (any flag) by the bone they are bound to, bones with none left out."""
    doubtful_vertices: dict[str, list[int]] = field(default_factory=dict)
    """Vertex indices (into the mesh's points, increasing) of each flag: keys ``clamped``,
    ``runner_up``, ``neighbour`` and ``seam`` (:data:`DOUBTFUL_KINDS`); a vertex may appear under several."""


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
    flags = doubtful_flags(binding, visibility.points, topology, device, bound=on_device, device_bones=edges.bones)
    doubtful = flags != 0
    doubtful_counts = np.bincount(binding.vertex_bone[doubtful & (binding.vertex_bone >= 0)], minlength=bones.bone_count)
    by_kind = {name: np.nonzero(flags & bit)[0] for name, bit in DOUBTFUL_KINDS.items()}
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
        doubtful=int(doubtful.sum()),
        doubtful_clamped=len(by_kind["clamped"]),
        doubtful_runner_up=len(by_kind["runner_up"]),
        doubtful_neighbour=len(by_kind["neighbour"]),
        doubtful_seam=len(by_kind["seam"]),
        doubtful_per_bone={bones.bone_name[b]: int(doubtful_counts[b]) for b in range(bones.bone_count) if doubtful_counts[b]},
        doubtful_vertices={name: index.tolist() for name, index in by_kind.items()},
    )


def _zones(binding: AttachmentBinding) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The smoothing zones the seam flag reads: rho+ and rho- per bone from the binding's influence
    lengths (:func:`bone_influence_fractions`, as the deformer reads them; all 0, no zone, when the
    binding has none) and, per joint, the candidate bone ending at it (-1: its zone blends nothing on its
    own bones, as in the deformer)."""
    bones = binding.bones
    influence = binding.joint_influence
    joint_count = len(influence) if influence is not None else int(max(bones.bone_joint.max(initial=-1),
                                                                       bones.bone_child.max(initial=-1))) + 1
    parent_bone = np.full(max(joint_count, 1), -1, np.int32)
    for b in np.flatnonzero((bones.bone_child >= 0) & (bones.bone_candidate != 0)):
        parent_bone[bones.bone_child[b]] = b
    if influence is None:
        zero = np.zeros(bones.bone_count, np.float32)
        return zero, zero, parent_bone
    rho_plus, rho_minus = bone_influence_fractions(bones, np.asarray(influence, np.float64))
    return rho_plus, rho_minus, parent_bone


def bone_inner_ends(bones: Bones) -> np.ndarray:
    """(bone_count,) int32 bits per bone: 1 where another candidate bone ends at its head joint (t = 0 is
    an inner end), 2 where another candidate bone starts at its tail joint (t = 1 is an inner end; a leaf
    joint's extension counts). Ends that nothing continues (a root, a leaf, a prop's one joint) are open."""
    candidate = np.asarray(bones.bone_candidate) != 0
    joint, child = np.asarray(bones.bone_joint, np.int64), np.asarray(bones.bone_child, np.int64)
    head = ((child[None, :] == joint[:, None]) & candidate[None, :]).any(axis=1)
    tail = ((joint[None, :] == child[:, None]) & candidate[None, :]).any(axis=1) & (child >= 0)
    return (head * int(INNER_HEAD) | tail * int(INNER_TAIL)).astype(np.int32)


def report_envelopes(bones: Bones, vertex_bone, vertex_t, vertex_distance, device) -> tuple[np.ndarray, np.ndarray]:
    """The envelopes the report scores runner-up bones with: (radius (bone_count, RADIUS_BINS) float64,
    open ends (bone_count,) int32 as ``DeviceBones.bone_open_end``). The radii are fitted from every
    vertex of the binding (:func:`~warpdeform.binding.bone_radius_profile`; ``vertex_distance`` is
    |v - a|); a bone's head is open when no bone ends at its joint (a root), its tail when it is a leaf
    extension."""
    radius = bone_radius_profile(bones, vertex_bone, vertex_t, vertex_distance, device=device)
    joint, child = np.asarray(bones.bone_joint, np.int64), np.asarray(bones.bone_child, np.int64)
    head_open = ~(child[None, :] == joint[:, None]).any(axis=1)
    return radius, (head_open.astype(np.int32) | ((child < 0).astype(np.int32) << 1)).astype(np.int32)


def doubtful_flags(binding: AttachmentBinding, points: wp.array, topology: MeshTopology, device, *,
                   bound: VertexBinding | None = None, device_bones: DeviceBones | None = None) -> np.ndarray:
    """Per vertex, the bits (:data:`DOUBTFUL_KINDS`) of a doubtful binding, (vertex_count,) int32 on the
    host (``flag_doubtful_vertices_kernel``, one thread per vertex; 0 where the binding is not doubtful).

    Args:
        binding: the binding, skeleton space.
        points: the rest positions it was made from on ``device``, (vertex_count,) vec3.
        topology: the mesh's connectivity (neighbours).
        device: Warp device.
        bound: the binding already on ``device`` with its attachments (:func:`put_binding`); None uploads it.
        device_bones: its bones on ``device`` with their adjacency (:func:`put_bones` with ``adjacent``);
            None uploads them.
    """
    bones = binding.bones
    vertex_count = len(binding.vertex_bone)
    on_device = bound if bound is not None else put_binding(bones, binding.vertex_bone, binding.vertex_t, device)
    flags = wp.zeros(max(vertex_count, 1), dtype=wp.int32, device=device)
    if vertex_count:
        distance = np.linalg.norm(to_host(points, np.float64) - to_host(on_device.vertex_attach, np.float64), axis=1)
        radius, open_end = report_envelopes(bones, binding.vertex_bone, binding.vertex_t, distance, device)
        scored = copy.copy(device_bones) if device_bones is not None else put_bones(bones, device, adjacent=bone_adjacency(bones))
        scored.bone_radius = to_device(radius, float, device)
        scored.bone_open_end = to_device(open_end, wp.int32, device)
        rho_plus, rho_minus, joint_parent_bone = _zones(binding)
        scored.bone_rho_plus = to_device(rho_plus, float, device)
        scored.bone_rho_minus = to_device(rho_minus, float, device)
        wp.launch(flag_doubtful_vertices_kernel, dim=vertex_count,
                  inputs=[points, topology.adjacency(device), on_device, scored,
                          to_device(bone_inner_ends(bones), wp.int32, device),
                          to_device(joint_parent_bone, wp.int32, device), CLAMP_OVERSHOOT, RUNNER_UP_MARGIN],
                  outputs=[flags], device=device)
    return to_host(flags)[:vertex_count].astype(np.int32)
