"""The device data model: one upload function per shared device record (issue 8, item 2).

In the manner of mujoco_warp's ``put_model``, each record of ``kernels/records.py`` is built in one place,
here, at the NumPy <-> Warp boundary, and binding, deformation and metrics all take theirs from it:

- :func:`put_bones`: the bones (:class:`~warpdeform.types.Bones`) as ``DeviceBones``, for the binding
  kernels (rest ends, candidates, envelopes, skeleton adjacency) and the attachment deformer (posed ends
  written per frame, influence fractions);
- :func:`put_binding` / :func:`alloc_binding`: a per-vertex binding as ``VertexBinding``;
- :func:`put_adjacency`: mesh connectivity (vertex -> neighbours CSR) as ``MeshAdjacency``;
- :func:`put_surface`: the bind mesh for visibility rays (one BVH per connected component) as
  ``SurfaceQuery``, with the Warp meshes that keep its BVHs alive (:class:`DeviceSurface`).

Every copy goes through :mod:`warpdeform.device` (``to_device`` / ``as_device``); what the records hold
is computed by their stage (``warpdeform.binding``, ``warpdeform.deform``) and passed in. Imports only
``device``, ``types`` and ``warpdeform.kernels.records``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from warpdeform.device import as_device, to_device
from warpdeform.kernels.records import RADIUS_BINS, DeviceBones, MeshAdjacency, SurfaceQuery, VertexBinding
from warpdeform.types import Bones

__all__ = [
    "DeviceSurface",
    "alloc_binding",
    "put_adjacency",
    "put_binding",
    "put_bones",
    "put_surface",
]


def _empty(dtype, device, ndim: int = 1) -> wp.array:
    """A zero-length array: a record field its consumer does not read."""
    return wp.zeros((0,) * ndim, dtype=dtype, device=device)


def put_bones(
    bones: Bones,
    device,
    *,
    adjacent: np.ndarray | None = None,
    hops: np.ndarray | None = None,
    open_end: np.ndarray | None = None,
    influence_fractions: tuple[np.ndarray, np.ndarray] | None = None,
    posed: bool = False,
    frames: int = 1,
) -> DeviceBones:
    """The bones on ``device`` as the kernels read them (``kernels.records.DeviceBones``).

    Always filled: the joints, candidates, rest ends, rest lengths and unit rest axes (x for a
    zero-length bone), and the envelopes (``bone_radius``, all 0: plain distance; set by the binding's
    envelope fit).

    Args:
        bones: the bones, skeleton space.
        device: Warp device.
        adjacent: (bone_count, bone_count) bool, bones sharing a joint, each adjacent to itself
            (:func:`~warpdeform.binding.bone_adjacency`); gives ``bone_adjacent`` and its CSR without the
            diagonal (``bone_neighbour_start``, ``bone_neighbour``). None: those stay empty.
        hops: (bone_count, bone_count) int, :func:`~warpdeform.binding.bone_hops`. None: empty.
        open_end: (bone_count,) int, :func:`~warpdeform.binding.bone_open_ends`. None: 0 (no open end).
        influence_fractions: (rho+, rho-) per bone (deformation). None: empty.
        posed: False (binding): ``bone_head`` / ``bone_tail`` / ``bone_axis`` are the rest arrays
            themselves. True (deformation): they are fresh buffers for the per-frame bone kernel.
        frames: with ``posed``, the frames of a block the posed buffers hold (bone_count entries each,
            one frame after another).
    """
    count = bones.bone_count
    record = DeviceBones()
    record.bone_joint = to_device(bones.bone_joint, wp.int32, device)
    record.bone_child = to_device(bones.bone_child, wp.int32, device)
    record.bone_candidate = to_device(bones.bone_candidate, wp.int32, device)
    record.bone_rest_head = to_device(bones.bone_head, wp.vec3, device)
    record.bone_rest_tail = to_device(bones.bone_tail, wp.vec3, device)
    record.bone_rest_length = to_device(bones.bone_length, float, device)
    rest_axis = bones.bone_tail - bones.bone_head
    rest_length = np.linalg.norm(rest_axis, axis=1, keepdims=True)
    rest_axis = np.where(rest_length > 0, rest_axis / np.maximum(rest_length, 1e-300), [1.0, 0.0, 0.0])
    record.bone_rest_axis = to_device(rest_axis, wp.vec3, device)
    if posed:
        record.bone_head = wp.empty(count * frames, dtype=wp.vec3, device=device)
        record.bone_tail = wp.empty(count * frames, dtype=wp.vec3, device=device)
        record.bone_axis = wp.empty(count * frames, dtype=wp.vec3, device=device)
    else:
        record.bone_head = record.bone_rest_head
        record.bone_tail = record.bone_rest_tail
        record.bone_axis = record.bone_rest_axis
    if influence_fractions is None:
        record.bone_rho_plus = _empty(float, device)
        record.bone_rho_minus = _empty(float, device)
    else:
        record.bone_rho_plus = to_device(influence_fractions[0], float, device)
        record.bone_rho_minus = to_device(influence_fractions[1], float, device)
    record.bone_radius = to_device(np.zeros((count, int(RADIUS_BINS))), float, device)
    record.bone_centre = to_device(np.zeros((count, int(RADIUS_BINS), 3)), wp.vec3, device)
    record.bone_open_end = to_device(np.zeros(count, np.int32) if open_end is None else open_end, wp.int32, device)
    if adjacent is None:
        record.bone_adjacent = _empty(wp.int32, device, 2)
        record.bone_neighbour_start = _empty(wp.int32, device)
        record.bone_neighbour = _empty(wp.int32, device)
    else:
        adjacent = np.asarray(adjacent, bool)
        rows, cols = np.nonzero(adjacent & ~np.eye(count, dtype=bool))
        record.bone_adjacent = to_device(adjacent.astype(np.int32), wp.int32, device)
        record.bone_neighbour_start = to_device(
            np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=count))]).astype(np.int32), wp.int32, device)
        record.bone_neighbour = to_device(cols.astype(np.int32), wp.int32, device)
    record.bone_hops = _empty(wp.int32, device, 2) if hops is None else to_device(hops, wp.int32, device)
    return record


def put_binding(
    bones: Bones,
    vertex_bone,
    vertex_t,
    device,
    *,
    vertex_offset=None,
    vertex_partner=None,
    attach: bool = True,
) -> VertexBinding:
    """A per-vertex binding on ``device`` (``kernels.records.VertexBinding``).

    Args:
        bones: the bones ``vertex_bone`` refers to.
        vertex_bone: (vertex_count,) int, bone per vertex.
        vertex_t: (vertex_count,) float, t per vertex.
        device: Warp device.
        vertex_offset: (vertex_count, 3) scale vectors s (the deformer reads them). None: empty.
        vertex_partner: (vertex_count,) int, distal partner bones (:func:`~warpdeform.binding.distal_partners`).
            None: empty.
        attach: whether to fill ``vertex_attach`` with a = p + t (c - p)
            (:meth:`~warpdeform.types.Bones.attachment_points`; the binding kernels read it).
    """
    vertex_bone = np.asarray(vertex_bone, np.int32)
    vertex_t = np.asarray(vertex_t, np.float64)
    record = VertexBinding()
    record.vertex_bone = to_device(vertex_bone, wp.int32, device)
    record.vertex_t = to_device(vertex_t, float, device)
    record.vertex_attach = (to_device(bones.attachment_points(vertex_bone, vertex_t), wp.vec3, device) if attach
                            else _empty(wp.vec3, device))
    record.vertex_offset = (_empty(wp.vec3, device) if vertex_offset is None
                            else to_device(vertex_offset, wp.vec3, device))
    record.vertex_partner = (_empty(wp.int32, device) if vertex_partner is None
                             else to_device(np.asarray(vertex_partner, np.int32), wp.int32, device))
    return record


def alloc_binding(vertex_count: int, device) -> VertexBinding:
    """A ``VertexBinding`` of zeros (bone, t, attachment) for kernels to write; no offsets or partners."""
    record = VertexBinding()
    record.vertex_bone = wp.zeros(vertex_count, dtype=wp.int32, device=device)
    record.vertex_t = wp.zeros(vertex_count, dtype=float, device=device)
    record.vertex_attach = wp.zeros(vertex_count, dtype=wp.vec3, device=device)
    record.vertex_offset = _empty(wp.vec3, device)
    record.vertex_partner = _empty(wp.int32, device)
    return record


def put_adjacency(neighbour_start, neighbour, device) -> MeshAdjacency:
    """Mesh connectivity as ``kernels.records.MeshAdjacency``: vertex i's neighbours are
    ``neighbour[neighbour_start[i]:neighbour_start[i + 1]]``; host arrays are uploaded, Warp int32 arrays
    already on ``device`` (the CSR as :class:`~warpdeform.binding.MeshTopology` built it) are used as they are."""
    adjacency = MeshAdjacency()
    adjacency.neighbour_start = as_device(neighbour_start, wp.int32, device)
    adjacency.neighbour = as_device(neighbour, wp.int32, device)
    return adjacency


@dataclass
class DeviceSurface:
    """The bind mesh on the device for visibility rays (:func:`put_surface`)."""

    points: wp.array
    """Vertex positions, (vertex_count,) vec3."""
    meshes: list
    """One ``wp.Mesh`` per connected component that owns faces: ``query`` holds only their ids, so these
    keep the BVHs alive."""
    query: SurfaceQuery
    """The record the visibility kernels read."""


def put_surface(
    points,
    triangles: np.ndarray,
    component_face_start: np.ndarray,
    vertex_component: np.ndarray,
    vertex_face_start,
    vertex_face,
    device,
) -> DeviceSurface:
    """The bind mesh for visibility rays on ``device``: one Warp BVH per connected component.

    Args:
        points: (vertex_count, 3) positions.
        triangles: (face_count, 3) int, the faces grouped by component, each group in face order.
        component_face_start: (component_count + 1,) int: component c's faces are
            ``triangles[component_face_start[c]:component_face_start[c + 1]]``.
        vertex_component: (vertex_count,) int, each vertex's component, -1 for a vertex on no face.
        vertex_face_start, vertex_face: vertex -> faces CSR, face indices into ``triangles``; host arrays or
            Warp int32 arrays on ``device``.
        device: Warp device.
    """
    start = np.asarray(component_face_start, np.int32)
    positions = to_device(points, wp.vec3, device)
    meshes = [
        wp.Mesh(points=positions, indices=to_device(triangles[start[c]:start[c + 1]].ravel(), wp.int32, device))
        for c in range(len(start) - 1)
    ]
    query = SurfaceQuery()
    query.component_mesh = to_device(np.array([m.id for m in meshes] or [0], np.uint64), wp.uint64, device)
    query.component_face_start = to_device(start, wp.int32, device)
    query.vertex_component = to_device(np.asarray(vertex_component).astype(np.int32), wp.int32, device)
    query.vertex_face_start = as_device(vertex_face_start, wp.int32, device)
    query.vertex_face = as_device(vertex_face, wp.int32, device)
    return DeviceSurface(points=positions, meshes=meshes, query=query)
