"""Per-frame mesh geometry for baked layers: recomputed normals and extent, as Warp kernels.

Normals are recomputed from the deformed polygons (area-weighted, Newell's method) in the
interpolation the source authored, so no stale rest normals survive a bake:

- ``vertex``/``varying``: one normal per point, summed over the faces around it;
- ``faceVarying``: one normal per face corner, summed over the faces of the corner's *smoothing group*:
  the corners around the same point whose authored rest normals agree (to 1e-4), so authored hard
  edges stay hard (summed once per group, then copied to its corners). Where the mesh authors them as
  ``primvars:normals`` (:func:`indexes_normals`), a bake writes them *indexed* instead: one value per
  smoothing group each frame and the corners' group indices once (:func:`normal_indices`), the values a
  consumer reads through ``UsdGeom.Primvar.ComputeFlattened`` being the per-corner normals;
- ``uniform``: one normal per face.
"""

from __future__ import annotations

import hashlib
import itertools
from collections.abc import Sequence

import numpy as np
import warp as wp

from warpdeform.arrays import lexicographic_groups
from warpdeform.deform.base import MeshRanges
from warpdeform.device import RangeLaunch, Readback, to_device
from warpdeform.kernels.deform.geometry import (
    make_compute_extent_part_kernel,
    make_compute_face_normal_kernel,
    make_expand_normal_kernel,
    make_gather_normal_kernel,
)
from warpdeform.types import SkinnedMesh

__all__ = ["INDEXED_NORMALS", "MeshGeometry", "geometry_key", "indexes_normals", "normal_groups",
           "normal_indices"]

_EXTENT_CHUNK = 4096
_EXTENT_CHUNK_CUDA = 256


def _csr(element_of_entry: np.ndarray, face_of_entry: np.ndarray, element_count: int):
    """CSR (start, face) of the entries by element, and the entries' stable order by element (so
    ``order[start[e]]`` is element e's first entry)."""
    order = np.argsort(element_of_entry, kind="stable")
    counts = np.bincount(element_of_entry, minlength=element_count)
    start = np.concatenate(([0], np.cumsum(counts))).astype(np.int32)
    return start, face_of_entry[order].astype(np.int32), order


def normal_groups(mesh: SkinnedMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The faces each normal sums, as CSR over *groups* (group_face_start, group_face), and each normal
    element's group (None where every element is its own group).

    Elements follow ``mesh.normals.interpolation`` (points when the mesh authors no normals): for
    ``vertex``/``varying`` a group is a point, for ``uniform`` a face, for ``faceVarying`` a smoothing
    group (the corners around one point whose authored rest normals agree to 1e-4), whose corners share
    one sum. Identical meshes (a crowd's references to one character) are grouped once.
    """
    return _groups(mesh)[:3]


def _groups(mesh: SkinnedMesh) -> tuple:
    """:func:`normal_groups` and, for faceVarying normals, each smoothing group's first corner (the lowest
    corner index in it, int64; None otherwise), from the cache of identical meshes."""
    interpolation = mesh.normals.interpolation if mesh.normals is not None else "vertex"
    if interpolation not in ("uniform", "vertex", "varying", "faceVarying"):
        raise ValueError(f"unsupported normals interpolation {interpolation!r}")
    digest = hashlib.sha256(interpolation.encode())  # hardware-accelerated: 1.3 GB/s here, blake2b 0.4
    digest.update(np.int64(mesh.point_count).tobytes())
    for values in (mesh.face_vertex_counts, mesh.face_vertex_indices):
        digest.update(np.ascontiguousarray(values, np.int64).reshape(-1).view(np.uint8))
    if interpolation == "faceVarying":
        digest.update(np.ascontiguousarray(mesh.normals.rest_normals, np.float32).reshape(-1).view(np.uint8))
    return _normal_groups(digest.digest(), mesh, interpolation)


_GROUP_CACHE: dict[bytes, tuple] = {}
_GROUP_CACHE_SIZE = 64


def _normal_groups(key: bytes, mesh: SkinnedMesh, interpolation: str):
    """(group_face_start, group_face, element_group or None, each group's first element or None)."""
    cached = _GROUP_CACHE.get(key)
    if cached is not None:
        return cached
    counts = mesh.face_vertex_counts.astype(np.int64)
    face_count = len(counts)
    face_of_corner = np.repeat(np.arange(face_count), counts)
    point_of_corner = mesh.face_vertex_indices.astype(np.int64)
    if interpolation == "uniform":
        result = (np.arange(face_count + 1, dtype=np.int32), np.arange(face_count, dtype=np.int32), None, None)
    elif interpolation in ("vertex", "varying"):
        result = (*_csr(point_of_corner, face_of_corner, mesh.point_count)[:2], None, None)
    else:
        # Smoothing group of a corner: same point, same authored normal (quantised to 1e-4).
        key_normal = np.round(mesh.normals.rest_normals.astype(np.float64) * 1e4).astype(np.int64)
        group = lexicographic_groups(np.concatenate([point_of_corner[:, None], key_normal], axis=1))
        group_count = int(group.max()) + 1 if len(group) else 0
        start, face, order = _csr(group, face_of_corner, group_count)
        result = (start, face, group.astype(np.int32), order[start[:-1]])
    if len(_GROUP_CACHE) >= _GROUP_CACHE_SIZE:
        _GROUP_CACHE.pop(next(iter(_GROUP_CACHE)))
    _GROUP_CACHE[key] = result
    return result


def _fold(parts: np.ndarray, mesh_first_part: np.ndarray, reduce) -> np.ndarray:
    """The bounds per frame and mesh, (frames, meshes, 3), from per-part bounds ``parts`` (frames, P, 3)
    as ``compute_extent_part_kernel`` leaves them (never NaN: +-inf for a part without a number), mesh k's
    parts from ``mesh_first_part[k]`` (increasing, each mesh at least one part) to the next's. Equal to
    one sequential pass over each mesh's points: the value of ``reduce`` (np.minimum / np.maximum) with,
    where it is zero, the sign of the mesh's first part holding a zero (an equal value keeps the earlier
    one)."""
    # Reduced along a contiguous last axis: NumPy's reduction over the middle axis of (F, P, 3) runs an
    # inner loop of 3 and is ~300x slower (2.8 ms against 8 us for 8 x 3906 parts).
    by_axis = np.ascontiguousarray(parts.transpose(0, 2, 1))
    value = reduce.reduceat(by_axis, mesh_first_part, axis=2)
    zero = value == 0.0
    if zero.any():
        part_count = by_axis.shape[2]
        zero_part = np.where(by_axis == 0.0, np.arange(part_count), part_count)
        first = np.minimum(np.minimum.reduceat(zero_part, mesh_first_part, axis=2), part_count - 1)
        value = np.where(zero, np.take_along_axis(by_axis, first, axis=2), value)
    return value.transpose(0, 2, 1)


INDEXED_NORMALS = True
"""Bake faceVarying ``primvars:normals`` indexed (:func:`indexes_normals`). The packaged arm's 7 536
corners share 1 944 smoothing groups, so each frame writes a quarter of the normals, and no kernel copies
group sums to corners. Off: one flat value per corner every frame, the source's indices blocked."""


def indexes_normals(mesh: SkinnedMesh) -> bool:
    """Whether a bake writes ``mesh``'s normals as an indexed primvar (:data:`INDEXED_NORMALS`): faceVarying
    normals authored as ``primvars:normals`` (a plain ``normals`` attribute cannot be indexed) and usable as
    authored (not rewritten as vertex normals)."""
    normals = mesh.normals
    return (INDEXED_NORMALS and normals is not None and normals.attribute == "primvars:normals"
            and normals.interpolation == "faceVarying" and len(normals.rest_normals) > 0)


def normal_indices(mesh: SkinnedMesh) -> np.ndarray | None:
    """Each face corner's smoothing group (:func:`normal_groups`), int32 (corner count,), the
    ``primvars:normals:indices`` a bake authors where it writes the normals indexed
    (:func:`indexes_normals`); None where it writes them flat."""
    return normal_groups(mesh)[2] if indexes_normals(mesh) else None


def geometry_key(mesh: SkinnedMesh) -> tuple[bool, bool, bool, bool]:
    """Meshes with equal keys can share one :class:`MeshGeometry` of a bake (``with_normals`` where the
    mesh authors normals): whether it authors normals, whether they are faceVarying (summed per smoothing
    group), whether they are written indexed (one value per group) and whether it is left-handed."""
    with_normals = mesh.normals is not None
    return (with_normals, with_normals and mesh.normals.interpolation == "faceVarying", indexes_normals(mesh),
            bool(mesh.left_handed))


def _fallback_normals(mesh: SkinnedMesh, element_count: int) -> np.ndarray:
    """Each normal element's normal where its faces' sum is zero: the authored rest normal, else +z."""
    if mesh.normals is not None and len(mesh.normals.rest_normals) == element_count:
        return mesh.normals.rest_normals
    return np.tile(np.array([[0.0, 0.0, 1.0]], np.float32), (element_count, 1))


class MeshGeometry:
    """Preallocated normals and extent computation on one device, of one frame's points or of a block of
    up to ``frames`` frames' (one frame after another, as ``Deformer.deform_block`` writes them), for one
    mesh or a group (``mesh`` a sequence): the meshes' points, faces and normal elements one after
    another, as a group's deformer lays out its points (:class:`~warpdeform.deform.MeshRanges`). A
    group's meshes all author normals in one way or none (``with_normals``, and their normals all
    faceVarying or none, all indexed or none) and have one orientation.

    ``indexed`` (None: :func:`indexes_normals` of the meshes) makes the normals of faceVarying meshes
    one per smoothing group (:attr:`indexed`; each mesh's corners' groups :meth:`normal_indices`), each
    group falling back to its first corner's authored normal where its faces cancel; False: one per
    corner, each falling back to its own."""

    def __init__(self, mesh: SkinnedMesh | Sequence[SkinnedMesh], device, *, with_normals: bool, frames: int = 1,
                 indexed: bool | None = None):
        meshes = [mesh] if isinstance(mesh, SkinnedMesh) else list(mesh)
        if len({geometry_key(m)[1:] for m in meshes}) != 1:
            raise ValueError("a group's meshes must share their orientation and whether their normals are faceVarying "
                             "and indexed")
        self.device = device
        self.with_normals = with_normals
        self.points = MeshRanges([m.point_count for m in meshes])
        """Each mesh's points in a frame's rows."""
        self.mesh_count = self.points.mesh_count
        self.point_count = point_count = self.points.total
        self.block_frames = frames = int(frames)
        block = frames > 1 or self.mesh_count > 1  # else the one-frame (1-D) kernels
        launch_frames = frames if block else None
        counts = np.concatenate([m.face_vertex_counts for m in meshes]).astype(np.int64)
        # Launches are recorded against this placeholder; each call passes the frame's points instead.
        self._points_in = wp.empty(point_count, dtype=wp.vec3, device=device)
        self.face_count = len(counts)
        self._orientation_sign = -1.0 if meshes[0].left_handed else 1.0
        self.elements = MeshRanges([0] * self.mesh_count)
        """Each mesh's normal elements in a frame's rows (none without normals): its points, faces, corners
        or, where :attr:`indexed`, smoothing groups."""
        self.indexed = False
        """Whether the normals are one per smoothing group, indexed by :meth:`normal_indices`."""
        self._normal_indices = None
        if with_normals:
            # Each mesh's normal_groups, their faces, groups and elements offset into the group's rows.
            full = [_groups(m) for m in meshes]
            each = [groups[:3] for groups in full]
            faces = MeshRanges([len(m.face_vertex_counts) for m in meshes])
            group_rows = MeshRanges([len(start) - 1 for start, _, _ in each])
            entries = MeshRanges([len(face) for _, face, _ in each])
            start = np.concatenate([start[:-1] + entries.starts[m] for m, (start, _, _) in enumerate(each)]
                                   + [[entries.total]]).astype(np.int32)
            faces_of_groups = np.concatenate([face + faces.starts[m] for m, (_, face, _) in enumerate(each)])
            group_count = group_rows.total
            expands = each[0][2] is not None
            self.indexed = expands and (indexes_normals(meshes[0]) if indexed is None else bool(indexed))
            self._normal_indices = [element for _, _, element in each] if self.indexed else None
            element_group = (np.concatenate([element + group_rows.starts[m] for m, (_, _, element) in enumerate(each)])
                             if expands and not self.indexed else None)
            self.elements = MeshRanges([len(element) if element_group is not None else len(start) - 1
                                        for start, _, element in each])
            self.element_count = self.elements.total
            corner_points = np.concatenate([m.face_vertex_indices + self.points.starts[k] for k, m in enumerate(meshes)])
            self._face_start = to_device(np.concatenate(([0], np.cumsum(counts))).astype(np.int32), wp.int32, device)
            self._face_vertex_indices = to_device(corner_points.astype(np.int32), wp.int32, device)
            self._element_face_start = to_device(start, wp.int32, device)
            self._element_face = to_device(faces_of_groups.astype(np.int32), wp.int32, device)
            if self.indexed:
                # A group's fallback: its first corner's authored normal (its corners' agree to 1e-4).
                fallback = [m.normals.rest_normals[groups[3]] for m, groups in zip(meshes, full, strict=True)]
            else:
                fallback = [_fallback_normals(m, count) for m, count in zip(meshes, np.diff(self.elements.starts), strict=True)]
            self._fallback = to_device(np.concatenate(fallback), wp.vec3, device)
            self._face_normal = wp.empty(self.face_count * frames, dtype=wp.vec3, device=device)
            self._normals = Readback(self.element_count * frames, wp.vec3, device)
            self._expand_command = None
            if element_group is not None:
                # Corners of a smoothing group share one sum: summed once per group (a zero normal where
                # the faces cancel), then copied to the corners, each falling back to its own rest normal.
                group_normal = wp.empty(group_count * frames, dtype=wp.vec3, device=device)
                self._expand_command = RangeLaunch(
                    make_expand_normal_kernel(block),
                    self.element_count,
                    inputs=[group_normal, group_count, to_device(element_group.astype(np.int32), wp.int32, device),
                            self._fallback],
                    outputs=[self._normals.array],
                    device=device,
                    frames=launch_frames,
                )
            # On the CPU, meshes of triangles only or quads only take the unrolled form and mixed meshes'
            # quads an unrolled branch (the same bits, 1.3-1.5x faster); CUDA keeps the loop (bound by memory
            # there: no gain measured on an H200).
            arity = (int(counts[0]) if not device.is_cuda and len(counts) and int(counts[0]) in (3, 4)
                     and (counts == counts[0]).all() else 0)
            self._face_command = RangeLaunch(
                make_compute_face_normal_kernel(block, arity, quad_branch=not device.is_cuda),
                self.face_count,
                inputs=[self._points_in, point_count, self._face_start, self._face_vertex_indices,
                        self._orientation_sign],
                outputs=[self._face_normal],
                device=device,
                frames=launch_frames,
            )
            self._gather_command = RangeLaunch(
                make_gather_normal_kernel(block),
                group_count,
                inputs=[self._face_normal, self.face_count, self._element_face_start, self._element_face,
                        self._fallback if element_group is None else wp.zeros(group_count, dtype=wp.vec3, device=device)],
                outputs=[self._normals.array if element_group is None else group_normal],
                device=device,
                frames=launch_frames,
            )
        # Extents: per-part bounds of _EXTENT_CHUNK points (CPU: parts on every core; CUDA: more, smaller
        # parts, so the threads cover the card), each mesh's parts from its first point, folded per mesh on
        # the host (see _fold): no reset copies, no atomics, and the same bits on every device and for any
        # split or group.
        chunk = _EXTENT_CHUNK_CUDA if device.is_cuda else _EXTENT_CHUNK
        part_start = [np.arange(first, end, chunk) for first, end in itertools.pairwise(self.points.starts)]
        self._parts = MeshRanges([len(starts) for starts in part_start])
        """Each mesh's extent parts (none for a mesh without points)."""
        self._part_count = part_count = self._parts.total
        self._part_min = Readback(part_count * frames, wp.vec3, device)
        self._part_max = Readback(part_count * frames, wp.vec3, device)
        self._part_command = RangeLaunch(
            make_compute_extent_part_kernel(block), part_count,
            inputs=[self._points_in, point_count,
                    to_device(np.concatenate([*part_start, [point_count]]).astype(np.int32), wp.int32, device)],
            outputs=[self._part_min.array, self._part_max.array], device=device, min_per_thread=2, frames=launch_frames,
        )
        self._parted_meshes = np.flatnonzero(np.diff(self._parts.starts) > 0)
        """The meshes with points (and so extent parts)."""

    def normal_indices(self, k: int) -> np.ndarray | None:
        """Mesh ``k``'s face corners' normal elements (its smoothing groups, from 0), int32 (corner count,),
        where :attr:`indexed`; else None."""
        return self._normal_indices[k] if self._normal_indices is not None else None

    def _check(self, points: wp.array, frames: int) -> None:
        if not 1 <= frames <= self.block_frames:
            raise ValueError(f"frames must lie in 1..{self.block_frames}, got {frames}")
        if points.shape[0] < frames * self.point_count:
            raise ValueError(f"expected {frames} x {self.point_count} points, got {points.shape[0]}")

    def normals(self, points: wp.array) -> np.ndarray:
        """Normals of the posed ``points`` (mesh space), host view (element_count, 3), reused per call."""
        if points.shape[0] != self.point_count:
            raise ValueError(f"expected {self.point_count} points, got {points.shape[0]}")
        return self.block_normals(points, 1)[0]

    def compute_block_normals(self, points: wp.array, frames: int) -> wp.array:
        """Launch the normals of ``frames`` frames of posed points without reading them back: the device
        array (block_frames * element_count,) wp.vec3, frame k's from entry k * element_count."""
        self._check(points, frames)
        commands = [self._face_command, self._gather_command]
        if self._expand_command is not None:
            commands.append(self._expand_command)
        self._face_command.set_param("points", points)
        for command in commands:
            command.set_frames(frames)
            command.launch()
        return self._normals.array

    def block_normals(self, points: wp.array, frames: int, *, wait: bool = True) -> np.ndarray:
        """Normals of ``frames`` frames of posed points (frame k's from entry k * point_count), host view
        (frames, element_count, 3), reused per call. With ``wait`` False (CUDA), the view is filled only
        once the device is next synchronised (a later download's wait)."""
        self.compute_block_normals(points, frames)
        return self._normals.download(frames * self.element_count, wait=wait).reshape(frames, self.element_count, 3)

    def extent(self, points: wp.array) -> np.ndarray:
        """Axis-aligned bounds [[min], [max]] of ``points``, (2, 3) float32 (a new small array)."""
        if points.shape[0] != self.point_count:
            raise ValueError(f"expected {self.point_count} points, got {points.shape[0]}")
        return self.block_extents(points, 1)[0]

    def block_extents(self, points: wp.array, frames: int) -> np.ndarray:
        """Bounds of each of ``frames`` frames of one mesh's points (laid out as for :meth:`block_normals`),
        (frames, 2, 3) float32 (a new array)."""
        if self.mesh_count != 1:
            raise ValueError(f"block_extents: this geometry holds {self.mesh_count} meshes (use block_mesh_extents)")
        return self.block_mesh_extents(points, frames)[:, 0]

    def block_mesh_extents(self, points: wp.array, frames: int) -> np.ndarray:
        """Bounds of each mesh in each of ``frames`` frames of points (laid out as for
        :meth:`block_normals`), (frames, mesh_count, 2, 3) float32 (a new array; zeros for a mesh without
        points)."""
        self._check(points, frames)
        extents = np.zeros((frames, self.mesh_count, 2, 3), np.float32)
        if self._part_count == 0:
            return extents
        self._part_command.set_frames(frames)
        self._part_command.set_param("points", points)
        self._part_command.launch()
        count = frames * self._part_count
        part_min = self._part_min.download(count, wait=False).reshape(frames, self._part_count, 3)
        part_max = self._part_max.download(count).reshape(frames, self._part_count, 3)  # waits for both
        first_part = self._parts.starts[self._parted_meshes]
        extents[:, self._parted_meshes] = np.stack([_fold(part_min, first_part, np.minimum),
                                                    _fold(part_max, first_part, np.maximum)], axis=2)
        return extents
