"""Better bindings than closest projection (METHOD.md 5.2-5.4), and how to measure one (5.5).

Modes (:data:`~warpdeform.types.BIND_MODES`), each building on the one before up to ``smooth``:

- ``closest``: the nearest bone (Toothman & Neff);
- ``visibility``: the nearest bone whose attachment sees the vertex: the segment between them crosses no
  face of the vertex's own connected component (libigl's ``bone_visible`` semantics, per component so a
  sleeve or an eyeball neither hides nor is hidden), among the four nearest bones;
- ``envelope``: bones are scored by distance minus the limb radius fitted along each bone, so a thin
  limb whose axis is nearer does not take the side of a thick torso; visibility decides between limbs
  but not across one joint (a hidden nearest bone beside the chosen one is kept: the zone blends them);
- ``repair`` (the default): envelope, then every vertex on an adjacency violation moves to a bone that
  connects its neighbours' bones, so each seam between limbs runs through the bones that join them;
- ``smooth``: repair, then METHOD.md's B1: interleaved Laplacian smoothing of the attachment field and
  reprojection (visible, adding no violation), then repair again;
- ``smooth-mesh``: B2 on top of envelope: smooth the mesh, reproject, keep it while the gaps fall;
- ``contract``: Au et al.'s mesh contraction; the contracted point chooses the bone, the vertex gives t.

docs/BINDING.md has the measurements that chose the default. Every per-vertex step is a Warp kernel
(``kernels/binding.py``) over CSR connectivity built on the device (``kernels/topology.py``); the
contraction solves its sparse systems with SciPy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpdeform.device import RangeLaunch, launch_range, resolve_device, to_device, to_host
from warpdeform.kernels.binding.projection import (
    RADIUS_BINS,
    BindingBones,
    MeshAdjacency,
    SurfaceQuery,
    VertexBinding,
    apply_adjacency_repair_kernel,
    check_visibility_kernel,
    emit_radius_groups_kernel,
    emit_radius_keys_kernel,
    measure_binding_edges_kernel,
    measure_envelope_samples_kernel,
    pick_group_quantile_kernel,
    project_visible_bone_kernel,
    propose_adjacency_repair_kernel,
    reproject_attachments_kernel,
    smooth_attachments_kernel,
)
from warpdeform.kernels.binding.topology import (
    compact_edges_kernel,
    compact_half_edges_kernel,
    emit_corner_keys_kernel,
    emit_half_edge_keys_kernel,
    mark_distinct_half_edges_kernel,
)
from warpdeform.types import (
    BIND_MODES,
    DEFAULT_BIND_MODE,
    AttachmentBinding,
    BindMode,
    Bones,
    Skeleton,
    SkinnedMesh,
)

from .projection import bind_closest, build_bones, driving_joints, finish_binding, project_closest

__all__ = [
    "BIND_MODES",
    "DEFAULT_BIND_MODE",
    "GAP_RATIO",
    "RADIUS_QUANTILE",
    "VISIBILITY_EPSILON",
    "BindingReport",
    "MeshTopology",
    "bind",
    "bind_mesh",
    "bind_mesh_with_report",
    "binding_report",
    "bone_adjacency",
    "bone_hops",
    "bone_open_ends",
    "bone_radius_profile",
    "check_mode",
    "contract_mesh",
]


VISIBILITY_EPSILON = 1e-4
"""Relative slack of a visibility ray: hits within this fraction of the target are ignored (METHOD.md 5.2)."""
CANDIDATE_BONES = 4
"""Bones tried per vertex by visible projection, best envelope score first."""
ENVELOPE_ROUNDS = 2
"""Envelope refits after the first (plain) visible projection."""
RADIUS_QUANTILE = 0.25
"""Quantile of a bone's vertex distances taken as its radius (low: vertices of thicker neighbours that
the previous round put on it inflate the upper quantiles)."""
PIN_MARGIN = 0.5
"""B1 pins a vertex whose runner-up visible bone scores worse by this fraction of its distance
(METHOD.md's "1.5x farther" when envelopes are 0)."""
SMOOTH_ROUNDS = 10
SMOOTH_SUBSTEPS = 50
"""B1 schedule: reprojections, and Laplacian steps (lambda 0.5) of the attachment field before each."""
SMOOTH_SWITCHES_BONES = False
"""Whether B1's reprojection may move a vertex to another bone of C. Off: measured on the shared assets,
switching lets attachments drift across joints (RiggedSimple's agreement with its artist weights falls
from 100 % to 80 %); bones change only in the adjacency repair, which uses C."""
REPAIR_ROUNDS = 256
"""Upper bound on adjacency-repair rounds (each removes violations; seams need a few rounds per ring)."""
GAP_RATIO = 3.0
"""An edge is a gap when its attachments are this many times farther apart than its vertices (5.5)."""


@dataclass
class MeshTopology:
    """Connectivity of a triangle mesh for binding, as CSR arrays on the host: vertex -> faces (each row
    in increasing face order), vertex -> neighbours (increasing) and the undirected edges (u < v, sorted).
    Built on the device by the kernels of ``kernels/topology.py``."""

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
        """The vertex -> neighbours CSR on ``device``, as the binding kernels read it."""
        adjacency = MeshAdjacency()
        adjacency.neighbour_start = self.on_device("neighbour_start", device)
        adjacency.neighbour = self.on_device("neighbour", device)
        return adjacency

    @classmethod
    def build(cls, vertex_count: int, triangles: np.ndarray, device=None) -> MeshTopology:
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
        wp.utils.radix_sort_pairs(keys, wp.zeros(12 * m, dtype=wp.int32, device=device), 6 * m)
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


class _Visibility:
    """The rest mesh for visibility rays (kernels.binding.SurfaceQuery): one Warp BVH per connected
    component, so a separate shell (a sleeve, an eyeball, an interior sphere) never hides a vertex of
    another, plus the vertex -> faces CSR."""

    def __init__(self, points, topology: MeshTopology, device):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        self.device = device
        n = len(points)
        tris = topology.triangles
        self.points = to_device(points, wp.vec3, device)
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
            vertex_face = to_device(rank[topology.face].astype(np.int32), wp.int32, device)
        self.meshes = [
            wp.Mesh(points=self.points, indices=to_device(sorted_tris[start[c]:start[c + 1]].ravel(), wp.int32, device))
            for c in range(len(owners))
        ]
        surface = SurfaceQuery()
        surface.component_mesh = to_device(np.array([m.id for m in self.meshes] or [0], np.uint64), wp.uint64, device)
        surface.component_face_start = to_device(start, wp.int32, device)
        surface.vertex_component = to_device(vertex_component.astype(np.int32), wp.int32, device)
        surface.vertex_face_start = topology.on_device("face_start", device)
        surface.vertex_face = vertex_face
        self.surface = surface

    def sees(self, origins: np.ndarray, vertices: np.ndarray) -> np.ndarray:
        """Whether each origin (k, 3) sees its vertex (k,) (kernels.binding.sees_vertex), (k,) bool."""
        k = len(vertices)
        if k == 0:
            return np.zeros(0, bool)
        result = wp.empty(k, dtype=wp.int32, device=self.device)
        wp.launch(check_visibility_kernel, dim=k,
                  inputs=[self.surface, self.points, to_device(np.asarray(vertices, np.int32), wp.int32, self.device),
                          to_device(origins, wp.vec3, self.device), VISIBILITY_EPSILON],
                  outputs=[result], device=self.device)
        return to_host(result) == 1


def bone_open_ends(bones: Bones, skeleton: Skeleton) -> np.ndarray:
    """Per bone, bit 1: its head is a root joint (nothing continues below it); bit 2: it is a leaf
    extension (nothing continues past its tail). Envelopes extend past open ends only."""
    head_open = skeleton.joint_parent[bones.bone_joint] < 0
    tail_open = bones.bone_child < 0
    return (head_open.astype(np.int32) | (tail_open.astype(np.int32) << 1)).astype(np.int32)


def bone_radius_profile(bones: Bones, vertex_bone, vertex_t, vertex_distance, *, device=None) -> np.ndarray:
    """Limb radius along each bone from a binding, (bone_count, RADIUS_BINS) float64: per bin of t the
    :data:`RADIUS_QUANTILE` of the distances of the bone's vertices in it (at least 8, else of all the
    bone's vertices); bones with no vertices take the mean of their skeleton neighbours'.

    Args:
        vertex_bone, vertex_t, vertex_distance: per vertex its bone (-1: not sampled), t and distance
            |v - a| from its attachment (scene units); host arrays or Warp arrays on ``device``.
    """
    device = resolve_device(device)
    vertex_bone = vertex_bone if isinstance(vertex_bone, wp.array) else to_device(np.asarray(vertex_bone, np.int32), wp.int32, device)
    vertex_t = vertex_t if isinstance(vertex_t, wp.array) else to_device(vertex_t, float, device)
    vertex_distance = (vertex_distance if isinstance(vertex_distance, wp.array)
                       else to_device(vertex_distance, float, device))
    # One extra group, after the bones, collects the vertices that are not sampled.
    bins, n, groups = int(RADIUS_BINS), len(vertex_bone), bones.bone_count + 1
    bin_count = wp.zeros(groups * bins, dtype=wp.int32, device=device)
    bone_count = wp.zeros(groups, dtype=wp.int32, device=device)
    bin_radius = wp.zeros(groups * bins, dtype=float, device=device)
    bone_radius = wp.zeros(groups, dtype=float, device=device)
    if n:
        # Sort by distance, then stably by group: each group's distances end up contiguous and ascending.
        distance_key = wp.empty(2 * n, dtype=float, device=device)
        distance_vertex = wp.empty(2 * n, dtype=wp.int32, device=device)
        wp.launch(emit_radius_keys_kernel, dim=n, inputs=[vertex_bone, vertex_t, vertex_distance, bones.bone_count],
                  outputs=[distance_key, distance_vertex, bin_count, bone_count], device=device)
        wp.utils.radix_sort_pairs(distance_key, distance_vertex, n)
        bin_key, bone_key = (wp.empty(2 * n, dtype=wp.int32, device=device) for _ in range(2))
        bin_value, bone_value = (wp.empty(2 * n, dtype=float, device=device) for _ in range(2))
        wp.launch(emit_radius_groups_kernel, dim=n, inputs=[distance_key, distance_vertex, vertex_bone, vertex_t, bones.bone_count],
                  outputs=[bin_key, bin_value, bone_key, bone_value], device=device)
        for key, value, count, radius in ((bin_key, bin_value, bin_count, bin_radius),
                                          (bone_key, bone_value, bone_count, bone_radius)):
            wp.utils.radix_sort_pairs(key, value, n)
            start = wp.empty_like(count)
            wp.utils.array_scan(count, start, inclusive=False)
            wp.launch(pick_group_quantile_kernel, dim=len(count), inputs=[start, count, value, RADIUS_QUANTILE],
                      outputs=[radius], device=device)
    # The fallbacks work on bone_count x RADIUS_BINS numbers: on the host.
    bin_count, bone_count = to_host(bin_count).reshape(-1, bins)[:-1], to_host(bone_count)[:-1]
    profile = np.where(bin_count >= 8, to_host(bin_radius, np.float64).reshape(-1, bins)[:-1],
                       to_host(bone_radius, np.float64)[:-1, None])
    profile[bone_count == 0] = np.nan
    adjacent = bone_adjacency(bones)
    for _ in range(bones.bone_count):
        missing = np.isnan(profile[:, 0])
        if not missing.any():
            break
        for b in np.nonzero(missing)[0]:
            known = adjacent[b] & ~missing
            if known.any():
                profile[b] = profile[known].mean(axis=0)
    return np.nan_to_num(profile, nan=0.0)


class _LaplacianSteps:
    """Two recorded launches that alternate; ``run(count)`` launches them ``count`` times. On a CUDA
    device each count is captured once as a CUDA graph and replayed (one launch instead of ``count``:
    B1 runs 50 steps per round, each a ~0.1 ms kernel on 100 k vertices that Python would launch)."""

    def __init__(self, launches: list[RangeLaunch], device):
        self.launches = launches
        self.device = device
        self.graphs = {}

    def _launch(self, count: int) -> None:
        for k in range(count):
            self.launches[k % 2].launch()

    def run(self, count: int) -> None:
        if not self.device.is_cuda or count < 2:
            self._launch(count)
            return
        graph = self.graphs.get(count)
        if graph is None:
            with wp.ScopedCapture(device=self.device) as capture:
                self._launch(count)
            graph = self.graphs[count] = capture.graph
        wp.capture_launch(graph)


def _vertex_binding(n: int, device) -> VertexBinding:
    binding = VertexBinding()
    binding.bone = wp.zeros(n, dtype=wp.int32, device=device)
    binding.t = wp.zeros(n, dtype=float, device=device)
    binding.attach = wp.zeros(n, dtype=wp.vec3, device=device)
    return binding


def _upload_binding(bones: Bones, vertex_bone, vertex_t, device) -> tuple[VertexBinding, np.ndarray]:
    """(bone, t) per vertex on the device with their attachments a = p + t (c - p), and those on the host."""
    vertex_bone = np.asarray(vertex_bone, np.int32)
    vertex_t = np.asarray(vertex_t, np.float64)
    head = bones.bone_head[vertex_bone]
    attach = head + vertex_t[:, None] * (bones.bone_tail[vertex_bone] - head)
    binding = VertexBinding()
    binding.bone = to_device(vertex_bone, wp.int32, device)
    binding.t = to_device(vertex_t, float, device)
    binding.attach = to_device(attach, wp.vec3, device)
    return binding, attach


def _bones_table(bones: Bones, device, open_end: np.ndarray | None = None) -> BindingBones:
    """The bones as the refinement kernels read them (kernels.binding.BindingBones), envelopes 0;
    ``open_end`` as :func:`bone_open_ends` (default: no open end)."""
    adjacent = bone_adjacency(bones)
    rows, cols = np.nonzero(adjacent & ~np.eye(bones.bone_count, dtype=bool))
    table = BindingBones()
    table.head = to_device(bones.bone_head, wp.vec3, device)
    table.tail = to_device(bones.bone_tail, wp.vec3, device)
    table.candidate = to_device(bones.bone_candidate, wp.int32, device)
    table.open_end = to_device(np.zeros(bones.bone_count, np.int32) if open_end is None else open_end, wp.int32, device)
    table.adjacent = to_device(adjacent.astype(np.int32), wp.int32, device)
    table.hops = to_device(bone_hops(bones), wp.int32, device)
    table.neighbour_start = to_device(
        np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=bones.bone_count))]).astype(np.int32), wp.int32, device)
    table.neighbour = to_device(cols.astype(np.int32), wp.int32, device)
    table.radius = to_device(np.zeros((bones.bone_count, int(RADIUS_BINS))), float, device)
    return table


class _BindingState:
    """Device copies of everything the per-vertex binding kernels read: the surface for visibility rays,
    mesh adjacency (kernels.binding.MeshAdjacency), the bones with their envelopes and skeleton adjacency
    (BindingBones), and the current binding (VertexBinding; ``vertex_bone``, ``vertex_t`` and ``attach``
    are its arrays)."""

    def __init__(self, points, skeleton: Skeleton, bones: Bones, tolerance: float, topology: MeshTopology,
                 visibility: _Visibility):
        device = visibility.device
        self.device = device
        self.points = points
        self.bones = bones
        self.tolerance = float(tolerance)
        self.topology = topology
        self.visibility = visibility
        self.vertex_count = n = len(points)
        self.mesh = topology.adjacency(device)
        self.open_end_host = bone_open_ends(bones, skeleton)
        self.table = _bones_table(bones, device, self.open_end_host)
        self.radius_host = np.zeros((bones.bone_count, int(RADIUS_BINS)))
        # The current binding and a second one the kernels write into (swapped after each pass).
        self.current, self._next, self._proposal = (_vertex_binding(n, device) for _ in range(3))
        self.vertex_visible = wp.zeros(n, dtype=wp.int32, device=device)
        self.vertex_margin = wp.zeros(n, dtype=float, device=device)
        self._flag = wp.empty(n, dtype=wp.int32, device=device)
        self._gain = wp.empty(n, dtype=wp.int32, device=device)
        self._moved = wp.empty(n, dtype=float, device=device)
        self._smoothed = wp.empty(n, dtype=wp.vec3, device=device)
        self._smoothed_b = wp.empty(n, dtype=wp.vec3, device=device)
        self._plain_bone = None

    @property
    def vertex_bone(self) -> wp.array:
        return self.current.bone

    @property
    def vertex_t(self) -> wp.array:
        return self.current.t

    @property
    def attach(self) -> wp.array:
        return self.current.attach

    def set_radius(self, radius: np.ndarray) -> None:
        self.radius_host = np.asarray(radius, np.float64)
        self.table.radius = to_device(self.radius_host, float, self.device)

    def set_binding(self, vertex_bone, vertex_t) -> None:
        self.current, _ = _upload_binding(self.bones, vertex_bone, vertex_t, self.device)

    def host(self):
        """(vertex_bone, vertex_t, vertex_offset) on the host."""
        attach = to_host(self.attach, np.float64)
        return to_host(self.vertex_bone), to_host(self.vertex_t), self.points - attach

    def _swap(self) -> None:
        self.current, self._next = self._next, self.current

    def project(self, keep_across_joint: bool = False) -> None:
        """Visible projection with the current envelopes (METHOD.md 5.2; radius 0 = plain)."""
        launch_range(
            project_visible_bone_kernel, self.vertex_count,
            inputs=[self.visibility.surface, self.visibility.points, self.table, int(keep_across_joint), CANDIDATE_BONES,
                    self.tolerance, VISIBILITY_EPSILON],
            outputs=[self.current, self.vertex_visible, self.vertex_margin],
            device=self.device,
        )

    def fit_envelopes(self) -> None:
        """Envelope radii (:func:`bone_radius_profile`, on the device) from the vertices that are still on
        the bone the plain visible projection gave them; the first call takes the current binding as that
        projection. Measured: refitting from every vertex let the vertices an envelope had moved inflate
        their new bone (CesiumMan's right clavicle went from radius 0.052 to 0.118 and took 41 neck
        vertices in the next projection)."""
        if self._plain_bone is None:
            self._plain_bone = wp.clone(self.vertex_bone)
        distance = wp.empty(self.vertex_count, dtype=float, device=self.device)
        sample_bone = wp.empty(self.vertex_count, dtype=wp.int32, device=self.device)
        wp.launch(measure_envelope_samples_kernel, dim=self.vertex_count,
                  inputs=[self.visibility.points, self.attach, self.vertex_bone, self._plain_bone],
                  outputs=[distance, sample_bone], device=self.device)
        self.set_radius(bone_radius_profile(self.bones, sample_bone, self.vertex_t, distance, device=self.device))

    def repair_adjacency(self, max_rounds: int = REPAIR_ROUNDS) -> int:
        """Move vertices off adjacency violations onto connecting bones (propose, then take the proposals
        no neighbour beats) until nothing moves; returns the rounds used."""
        n = self.vertex_count
        propose = RangeLaunch(
            propose_adjacency_repair_kernel, n,
            [self.visibility.surface, self.visibility.points, self.mesh, self.table, VISIBILITY_EPSILON, self.current],
            [self._proposal, self._gain], self.device)
        for round_index in range(max_rounds):
            propose.set_param("current", self.current)
            propose.launch()
            launch_range(apply_adjacency_repair_kernel, n,
                         inputs=[self.mesh, self._gain, self._proposal, self.current],
                         outputs=[self._next, self._flag], device=self.device)
            self._swap()
            if not to_host(self._flag).any():
                return round_index
        return max_rounds

    def laplacian_steps(self, pinned: wp.array, step: float = 0.5) -> _LaplacianSteps:
        """Uniform Laplacian steps (kernels.binding.smooth_attachments_kernel) that ping-pong the field
        between ``_smoothed`` and ``_smoothed_b``; :meth:`relax` runs them."""
        n = self.vertex_count
        return _LaplacianSteps([RangeLaunch(smooth_attachments_kernel, n, [a, pinned, self.mesh, step], [b], self.device)
                                for a, b in ((self._smoothed, self._smoothed_b), (self._smoothed_b, self._smoothed))],
                               self.device)

    def relax(self, steps: _LaplacianSteps, count: int) -> wp.array:
        """``count`` Laplacian steps of the field in ``_smoothed``; returns the buffer that holds the result."""
        steps.run(count)
        return self._smoothed_b if count % 2 else self._smoothed

    def smooth(self, pinned: np.ndarray, *, rounds: int, substeps: int, step: float = 0.5) -> int:
        """B1 (METHOD.md 5.3): ``substeps`` Laplacian steps of the attachment field between reprojections,
        ``rounds`` times, stopping when no attachment moves by 1e-4 of the mesh diagonal."""
        pinned_a = to_device(np.asarray(pinned, np.int32), wp.int32, self.device)
        limit = 1e-4 * float(np.linalg.norm(self.points.max(0) - self.points.min(0)))
        steps = self.laplacian_steps(pinned_a, step)
        for round_index in range(rounds):
            wp.copy(self._smoothed, self.attach)
            self.reproject(self.relax(steps, substeps), pinned_a, SMOOTH_SWITCHES_BONES)
            if float(to_host(self._moved).max(initial=0.0)) < limit:
                return round_index + 1
        return rounds

    def smooth_mesh(self, *, rounds: int = 10, substeps: int = 3):
        """B2 (METHOD.md 5.3): smooth the mesh ``substeps`` Laplacian steps, project the smoothed points
        onto their closest bones and reproject the attachments towards them (visibility from the original
        vertex); repeat while the gap fraction falls, at most ``rounds`` times. Returns the best binding as
        :meth:`host` gives it."""
        nobody = wp.zeros(self.vertex_count, dtype=wp.int32, device=self.device)
        steps = self.laplacian_steps(nobody)
        edges = _EdgeMeasure(self.visibility.points, self.topology.edges, self.table, self.device)
        wp.copy(self._smoothed, self.visibility.points)
        best, best_gaps = self.host(), edges.gap_fraction(self.current)
        for _ in range(rounds):
            smoothed = self.relax(steps, substeps)
            if smoothed is not self._smoothed:
                wp.copy(self._smoothed, smoothed)
            bone_s, t_s, _ = project_closest(to_host(self._smoothed, np.float64), self.bones.bone_head, self.bones.bone_tail,
                                             self.bones.bone_candidate, tie_tolerance=self.tolerance, device=self.device)
            target = self.bones.bone_head[bone_s] + t_s[:, None] * (self.bones.bone_tail[bone_s] - self.bones.bone_head[bone_s])
            self.reproject(to_device(target, wp.vec3, self.device), nobody)
            gaps = edges.gap_fraction(self.current)
            if gaps >= best_gaps:
                break
            best, best_gaps = self.host(), gaps
        return best

    def reproject(self, target: wp.array, pinned: wp.array, switch_bones: bool = True) -> None:
        launch_range(
            reproject_attachments_kernel, self.vertex_count,
            inputs=[self.visibility.surface, self.visibility.points, target, pinned, self.mesh, self.table,
                    int(switch_bones), VISIBILITY_EPSILON, self.current],
            outputs=[self._next, self._moved], device=self.device,
        )
        self._swap()

    def confident(self) -> np.ndarray:
        """B1's pinned vertices: visible, and the runner-up visible bone scoring clearly worse (METHOD.md's
        "1.5x farther", :data:`PIN_MARGIN`). METHOD.md also unpins t outside [0.1, 0.9]; measured
        (docs/BINDING.md), that only lets unambiguous caps and bone ends drift, so it is not done."""
        return (to_host(self.vertex_visible) == 1) & (to_host(self.vertex_margin) >= PIN_MARGIN)


def contract_mesh(points, triangles, *, max_iterations: int = 60, area_ratio: float = 1e-6) -> np.ndarray:
    """Au et al.'s mesh contraction (METHOD.md 5.4).

    Each iteration solves, in least squares, [W_L L; W_H] X = [0; W_H X_prev] through its normal
    equations with SciPy's sparse LU, L the cotangent Laplacian of the current mesh (weights capped for
    collapsing triangles); W_L starts at 1e-3 sqrt(mean face area) and doubles, W_H_i = sqrt(A_i^0 / A_i).
    Iterations whose step would move no vertex by more than 1e-4 of the mesh diagonal are skipped without
    a solve (the unnormalised Laplacian makes the first ~20 doublings idle on typical meshes). Stops when
    the area falls below ``area_ratio`` of the original, or when it grows (keeping the previous iterate).

    Returns:
        The contracted positions, (n, 3) float64.
    """
    import scipy.sparse as sparse
    import scipy.sparse.linalg as linalg

    x = np.asarray(points, np.float64).copy()
    tris = np.asarray(triangles, np.int64).reshape(-1, 3)
    n = len(x)
    if len(tris) == 0:
        return x

    def areas(p):
        cross = np.cross(p[tris[:, 1]] - p[tris[:, 0]], p[tris[:, 2]] - p[tris[:, 0]])
        face = 0.5 * np.linalg.norm(cross, axis=1)
        ring = np.bincount(tris.ravel(), weights=np.repeat(face, 3), minlength=n) / 3.0
        return face, ring

    def cotangent_laplacian(p):
        rows, cols, values = [], [], []
        for k in range(3):
            i, j, o = tris[:, (k + 1) % 3], tris[:, (k + 2) % 3], tris[:, k]
            u, v = p[i] - p[o], p[j] - p[o]
            cot = np.einsum("ij,ij->i", u, v) / np.maximum(np.linalg.norm(np.cross(u, v), axis=1), 1e-12)
            cot = np.clip(cot, -1e4, 1e4)  # collapsing triangles: cap the weights (METHOD.md 5.4 numerics)
            rows += [i, j]
            cols += [j, i]
            values += [0.5 * cot, 0.5 * cot]
        w = sparse.coo_matrix((np.concatenate(values), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
        return w - sparse.diags(np.asarray(w.sum(axis=1)).ravel())

    face0, ring0 = areas(x)
    total0 = previous_total = face0.sum()
    diagonal = float(np.linalg.norm(x.max(0) - x.min(0)))
    w_l = 1e-3 * np.sqrt(face0.mean())
    w_h = np.ones(n)
    for _ in range(max_iterations):
        lap = cotangent_laplacian(x)
        normal = lap.T @ lap
        # First-order size of this step: W_L^2 L^T L X / W_H^2; skip it while it would not move the mesh.
        if (w_l * w_l) * np.abs(normal @ x).max() / max(w_h.min() ** 2, 1e-30) < 1e-4 * diagonal:
            w_l *= 2.0
            continue
        solve = linalg.factorized(((w_l * w_l) * normal + sparse.diags(w_h * w_h)).tocsc())
        rhs = (w_h * w_h)[:, None] * x
        candidate = np.stack([solve(rhs[:, k]) for k in range(3)], axis=1)
        face, ring = areas(candidate)
        total = face.sum()
        if not np.all(np.isfinite(candidate)) or total > previous_total:
            break
        x, previous_total = candidate, total
        if total < area_ratio * total0:
            break
        w_l *= 2.0
        w_h = np.sqrt(ring0 / np.maximum(ring, 1e-30))
    return x


def check_mode(mode: str, option: str = "--mode") -> None:
    """Raise InputError, naming ``option``, unless ``mode`` is one of :class:`~warpdeform.types.BindMode`."""
    BindMode.parse(mode, option)


def bind(
    points_skel: np.ndarray,
    triangles: np.ndarray,
    skeleton: Skeleton,
    *,
    mode: str = DEFAULT_BIND_MODE,
    driving_joints: np.ndarray | None = None,
    device=None,
) -> AttachmentBinding:
    """Bind a mesh to a skeleton with ``mode`` (one of :data:`BIND_MODES`; default :data:`DEFAULT_BIND_MODE`).

    Args:
        points_skel: bind-pose vertex positions in skeleton space, (vertex_count, 3).
        triangles: triangles of the mesh (its polygons fanned), (face_count, 3), for visibility rays and
            mesh adjacency. Open, non-manifold and multi-component meshes are fine.
        skeleton: the skeleton.
        driving_joints: joints allowed to drive the vertices (see :func:`~warpdeform.binding.build_bones`).
        device: Warp device.

    Returns:
        The binding with default influences, skeleton space.
    """
    check_mode(mode)
    device = resolve_device(device)
    points = np.asarray(points_skel, np.float64).reshape(-1, 3)
    if mode == "closest":
        return bind_closest(points, skeleton, driving_joints=driving_joints, device=device)
    return _bind(points, skeleton, mode, driving_joints, _Surface(points, triangles, device))


class _Surface:
    """A mesh's connectivity and its visibility BVHs, built once for a bind and its report."""

    def __init__(self, points: np.ndarray, triangles, device):
        self.device = device
        self.topology = MeshTopology.build(len(points), triangles, device)
        self.visibility = _Visibility(points, self.topology, device)


def _bind(points: np.ndarray, skeleton: Skeleton, mode: str, driving_joints, surface: _Surface) -> AttachmentBinding:
    """:func:`bind` for every mode but ``closest``, on a prebuilt surface."""
    device, topology, visibility = surface.device, surface.topology, surface.visibility
    bones, tolerance = build_bones(points, skeleton, driving_joints=driving_joints, sees=visibility.sees, device=device)
    state = _BindingState(points, skeleton, bones, tolerance, topology, visibility)
    state.project(keep_across_joint=mode != "visibility")
    if mode == "visibility":
        return finish_binding(skeleton, bones, *state.host())
    if mode == "contract":
        # The contracted point picks the bone, the original vertex gives t (METHOD.md 5.4 hybrid).
        contracted = contract_mesh(points, topology.triangles)
        vertex_bone, _, _ = project_closest(contracted, bones.bone_head, bones.bone_tail, bones.bone_candidate,
                                            tie_tolerance=tolerance, device=device)
        state.set_binding(vertex_bone, _project_t(points, bones, vertex_bone))
        edges = topology.edges
        disagree = np.zeros(len(points), bool)
        split = vertex_bone[edges[:, 0]] != vertex_bone[edges[:, 1]]
        disagree[edges[split].ravel()] = True
        state.smooth(~disagree, rounds=2, substeps=1)
        return finish_binding(skeleton, bones, *state.host())
    for _ in range(ENVELOPE_ROUNDS):
        state.fit_envelopes()
        state.project(keep_across_joint=True)
    if mode == "envelope":
        return finish_binding(skeleton, bones, *state.host())
    if mode == "repair":
        state.repair_adjacency()
        return finish_binding(skeleton, bones, *state.host())
    if mode == "smooth":
        pinned = state.confident()
        state.repair_adjacency()
        state.smooth(pinned, rounds=SMOOTH_ROUNDS, substeps=SMOOTH_SUBSTEPS)
        state.repair_adjacency()
        return finish_binding(skeleton, bones, *state.host())
    return finish_binding(skeleton, bones, *state.smooth_mesh())  # smooth-mesh (B2)


def bind_mesh(mesh: SkinnedMesh, skeleton: Skeleton, *, mode: str | None = None, device=None) -> AttachmentBinding:
    """Bind a skinned mesh with ``mode`` (default :data:`DEFAULT_BIND_MODE`) to the bones of the joints
    that carry skin weight on it, using its own (fanned) faces for visibility and adjacency."""
    return bind(mesh.points_skel, mesh.triangles(), skeleton, mode=mode or DEFAULT_BIND_MODE,
                driving_joints=driving_joints(mesh, skeleton.joint_count), device=device)


def bind_mesh_with_report(mesh: SkinnedMesh, skeleton: Skeleton, *, mode: str | None = None,
                          device=None) -> tuple[AttachmentBinding, BindingReport]:
    """:func:`bind_mesh` and its :func:`binding_report`, building the mesh's connectivity and visibility
    BVHs once for both."""
    mode = mode or DEFAULT_BIND_MODE
    check_mode(mode)
    device = resolve_device(device)
    points = np.asarray(mesh.points_skel, np.float64).reshape(-1, 3)
    surface = _Surface(points, mesh.triangles(), device)
    joints = driving_joints(mesh, skeleton.joint_count)
    binding = (bind_closest(points, skeleton, driving_joints=joints, device=device) if mode == "closest"
               else _bind(points, skeleton, mode, joints, surface))
    return binding, _report(binding, points, surface)


def _project_t(points, bones: Bones, vertex_bone) -> np.ndarray:
    head, tail = bones.bone_head[vertex_bone], bones.bone_tail[vertex_bone]
    axis = tail - head
    length_sq = np.einsum("ij,ij->i", axis, axis)
    t = np.einsum("ij,ij->i", points - head, axis) / np.maximum(length_sq, 1e-300)
    return np.where(length_sq > 0, np.clip(t, 0.0, 1.0), 0.0)


class _EdgeMeasure:
    """Per-edge binding metrics of METHOD.md 5.5 (kernels.binding.measure_binding_edges_kernel) on one mesh:
    the report's and B2's stopping rule's single implementation."""

    def __init__(self, points: wp.array, edges: np.ndarray, table: BindingBones, device):
        self.device = device
        self.points = points
        self.table = table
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
            wp.launch(measure_binding_edges_kernel, dim=k, inputs=[self.edges, self.points, binding, self.table],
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
    return _report(binding, points, _Surface(points, triangles, device))


def _report(binding: AttachmentBinding, points: np.ndarray, surface: _Surface) -> BindingReport:
    device, topology, visibility = surface.device, surface.topology, surface.visibility
    bones = binding.bones
    on_device, attach = _upload_binding(bones, binding.vertex_bone, binding.vertex_t, device)
    edges = _EdgeMeasure(visibility.points, topology.edges, _bones_table(bones, device), device)
    gaps, violation, flip = edges.measure(on_device)
    k = edges.edge_count
    visible = visibility.sees(attach, np.arange(len(points)))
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
