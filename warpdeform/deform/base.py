"""The deformer interface every method shares, and the per-frame joint inputs on the device.

A deformer is built once per mesh (all device buffers allocated and its launches recorded up front)
and called every frame with the skeleton's pose; ``deform`` writes into a preallocated output and
allocates no device memory per frame. Built with ``frames`` > 1 it also deforms a block of up to that
many frames in one set of launches (``deform_block``: 2-D launches over frames x vertices, after the
per-joint state that carries from frame to frame is stepped through the block's frames in order), which
a bake uses to pay the launch and host costs once per block instead of once per frame. CPU and CUDA run
the same kernels; the device is chosen at construction.

A deformer may also deform a *group* of meshes at once (a bake's meshes that share a method): built
with one skeleton per mesh and the meshes (or bindings) as sequences, it holds every mesh's vertices one
after another and a copy of each mesh's skeleton's joints one after another (:class:`MeshRanges`), so a
block of frames costs the same few launches, one upload and one download for any number of meshes, and
each mesh's points come out as its own deformer would give them. Its poses are the meshes' joint
transforms concatenated in that order, and one skeleton -> mesh transform per mesh.

The pose is given as joint-to-skeleton-space transforms (what ``UsdSkel.SkeletonQuery.
ComputeJointSkelTransforms`` returns) plus the skeleton-space -> mesh-space transform of the frame,
so the output is in the mesh's own space, ready to author as its ``points``. Per frame the host only
uploads the joint transforms; bone ends, rotations and dual quaternions are computed by kernels
(``kernels/rig/pose.py``).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdeform.device import (
    RangeLaunch,
    Readback,
    Staging,
    column_matrices,
    resolve_device,
    to_device,
    warp_mat44,
)
from warpdeform.types import JointControls, Skeleton

__all__ = ["IDENTITY", "Deformer", "JointPoseInputs", "MeshRanges", "as_members"]

IDENTITY = np.eye(4)
"""The identity row-vector transform (a frame's default skeleton -> mesh transform)."""


class MeshRanges:
    """Where each mesh of a group lies in rows concatenated mesh after mesh (vertices, joints, bones,
    faces, ...): mesh m's rows are ``starts[m]`` to ``starts[m + 1]``."""

    def __init__(self, counts):
        self.starts = np.concatenate(([0], np.cumsum(np.asarray(counts, np.int64)))).astype(np.int64)
        """(mesh_count + 1,) int64."""

    @property
    def mesh_count(self) -> int:
        return len(self.starts) - 1

    @property
    def total(self) -> int:
        return int(self.starts[-1])

    def rows(self, m: int) -> slice:
        """Mesh m's rows."""
        return slice(int(self.starts[m]), int(self.starts[m + 1]))

    def owner(self) -> np.ndarray:
        """The mesh of every row, (total,) int32."""
        return np.repeat(np.arange(self.mesh_count, dtype=np.int32), np.diff(self.starts))

    def offset(self, m: int, indices: np.ndarray) -> np.ndarray:
        """Mesh m's own row ``indices`` as rows of the concatenation; negative entries (none: -1) stay."""
        indices = np.asarray(indices)
        return np.where(indices >= 0, indices + self.starts[m], indices).astype(indices.dtype)


def as_members(skeleton, items) -> tuple[list[Skeleton], list]:
    """A deformer's meshes (or bindings) and one skeleton each, as lists: one mesh with its skeleton, or
    a group (sequences of equal length)."""
    if isinstance(skeleton, Skeleton):
        return [skeleton], [items]
    skeletons, items = list(skeleton), list(items)
    if not skeletons or len(skeletons) != len(items):
        raise ValueError(f"a group needs one skeleton per mesh, got {len(skeletons)} for {len(items)}")
    return skeletons, items


class Deformer:
    """Common interface: ``deform(joint_skel, skel_to_mesh) -> wp.array`` and ``download()``."""

    method: str = ""

    def __init__(self, skeletons: list[Skeleton], vertex_counts: list[int], *, device=None, frames: int = 1):
        self.skeletons = skeletons
        """One per mesh of the group (one for a one-mesh deformer)."""
        self.skeleton = skeletons[0]
        """The (first) mesh's skeleton."""
        self.device = resolve_device(device)
        self.vertices = MeshRanges(vertex_counts)
        """Each mesh's vertices in the output's rows."""
        self.joints = MeshRanges([s.joint_count for s in skeletons])
        """Each mesh's copy of its skeleton's joints in the pose's rows."""
        self.mesh_count = self.vertices.mesh_count
        self.vertex_count = self.vertices.total
        self.joint_count = self.joints.total
        """Rows of a pose: every mesh's skeleton's joints, mesh after mesh."""
        if int(frames) < 1:
            raise ValueError(f"frames must be at least 1, got {frames}")
        self.block_frames = int(frames)
        """Most frames one :meth:`deform_block` call deforms."""
        # The one-frame (1-D) kernels take one mesh's transform as a launch parameter; a group always
        # launches the block (2-D) form, one frame included, in its grouped variant (which reads each
        # vertex's mesh; one mesh's kernels read none).
        self._grouped = self.mesh_count > 1
        self._block_kernels = self.block_frames > 1 or self._grouped
        self._vertex_mesh = to_device(self.vertices.owner() if self._grouped else np.zeros(0, np.int32), wp.int32,
                                      self.device)
        """The mesh of each vertex, (vertex_count,) wp.int32, for a group; empty for one mesh."""
        self._joint_bind_inverse = np.concatenate([s.joint_bind_inverse for s in skeletons])
        """(joint_count, 4, 4) float64 row-vector inverse bind transforms, mesh after mesh."""
        self._output = Readback(self.block_frames * self.vertex_count, wp.vec3, self.device)
        self._points = self._output.array[: self.vertex_count]
        self._output_transform = Staging(self.block_frames * self.mesh_count, wp.mat44, self.device)
        self._command: RangeLaunch | None = None

    @property
    def points(self) -> wp.array:
        """The output array of a one-frame :meth:`deform` (the block output's first frame),
        (vertex_count,) wp.vec3 on the deformer's device, mesh space."""
        return self._points

    @property
    def block_points(self) -> wp.array:
        """The output of :meth:`deform_block`, (block_frames * vertex_count,) wp.vec3 on the device: frame
        k's points are entries k * vertex_count onwards (frame 0's are :attr:`points`)."""
        return self._output.array

    def deform(
        self, joint_skel: np.ndarray, skel_to_mesh: np.ndarray | None = None, controls: JointControls | None = None
    ) -> wp.array:
        """Pose the mesh.

        Args:
            joint_skel: joint-to-skeleton-space transforms, (joint_count, 4, 4) float64 row-vector.
            skel_to_mesh: skeleton space -> mesh space at this frame, (4, 4) row-vector, or (mesh_count, 4, 4)
                for a group; None = identity.
            controls: per-joint shape controls for this frame (attachment deformation only; None keeps
                the last ones, neutral at first).

        Returns:
            The deformer's output array (reused every call), (vertex_count,) wp.vec3, mesh space.
        """
        joint_skel = np.asarray(joint_skel, dtype=np.float64)
        if joint_skel.shape != (self.joint_count, 4, 4):
            raise ValueError(f"joint_skel must have shape ({self.joint_count}, 4, 4), got {joint_skel.shape}")
        self._launch_block(joint_skel[None], None if skel_to_mesh is None else self._transforms(skel_to_mesh, 1, 0),
                           [controls])
        return self._points

    def deform_block(
        self, joint_skel: np.ndarray, skel_to_mesh: np.ndarray | None = None, controls=None
    ) -> wp.array:
        """Pose the mesh at a block of consecutive frames, as that many :meth:`deform` calls would.

        Args:
            joint_skel: (frames, joint_count, 4, 4) float64 row-vector joint-to-skeleton transforms, with
                1 <= frames <= :attr:`block_frames`.
            skel_to_mesh: (frames, 4, 4) row-vector skeleton -> mesh transforms, or (frames, mesh_count, 4, 4)
                for a group; None = identity.
            controls: a sequence of ``frames`` :class:`JointControls` or None entries (None keeps the
                frame before's), or None for all.

        Returns:
            :attr:`block_points` (reused every call): frame k's points from entry k * vertex_count.
        """
        joint_skel = np.asarray(joint_skel, dtype=np.float64)
        joint_count = self.joint_count
        if joint_skel.ndim != 4 or joint_skel.shape[1:] != (joint_count, 4, 4) or not 1 <= len(joint_skel) <= self.block_frames:
            raise ValueError(f"joint_skel must have shape (1..{self.block_frames}, {joint_count}, 4, 4), "
                             f"got {joint_skel.shape}")
        frames = len(joint_skel)
        if skel_to_mesh is not None:
            skel_to_mesh = self._transforms(skel_to_mesh, frames, 1)
        controls = [None] * frames if controls is None else list(controls)
        if len(controls) != frames:
            raise ValueError(f"controls: expected {frames} entries, got {len(controls)}")
        self._launch_block(joint_skel, skel_to_mesh, controls)
        return self._output.array

    def _transforms(self, skel_to_mesh, frames: int, frame_axes: int) -> np.ndarray:
        """``skel_to_mesh`` as (frames, mesh_count, 4, 4) float64: it holds ``frame_axes`` (0 or 1) leading
        frame axes, then a (4, 4) transform (one mesh) or (mesh_count, 4, 4)."""
        skel_to_mesh = np.asarray(skel_to_mesh, dtype=np.float64)
        one_mesh = (frames,) * frame_axes + (4, 4)
        if self.mesh_count == 1 and skel_to_mesh.shape == one_mesh:
            return skel_to_mesh.reshape(frames, 1, 4, 4)
        group = (frames,) * frame_axes + (self.mesh_count, 4, 4)
        if skel_to_mesh.shape != group:
            raise ValueError(f"skel_to_mesh must have shape {group if self.mesh_count > 1 else one_mesh}, "
                             f"got {skel_to_mesh.shape}")
        return skel_to_mesh.reshape(frames, self.mesh_count, 4, 4)

    def _launch_block(self, joint_skel: np.ndarray, skel_to_mesh: np.ndarray | None, controls: list) -> None:
        """``skel_to_mesh``: (frames, mesh_count, 4, 4) or None (identity)."""
        frames = len(joint_skel)
        self._stage(joint_skel, controls)
        count = frames * self.mesh_count
        if not self._block_kernels:  # the one-frame kernels take the transform as a launch parameter
            self._command.set_param("output_transform", warp_mat44(IDENTITY if skel_to_mesh is None else skel_to_mesh[0, 0]))
        elif skel_to_mesh is None:
            self._output_transform.upload(np.eye(4, dtype=np.float32)[None], count=count)
        else:  # frame f's mesh m at entry f * mesh_count + m, as column vectors
            self._output_transform.upload(np.swapaxes(skel_to_mesh.reshape(count, 4, 4), -1, -2), count=count)
        self._command.set_frames(frames)
        self._command.launch()

    def advance(self, joint_skel: np.ndarray, controls: JointControls | None = None) -> None:
        """Pose the joints only: the per-joint state that carries from frame to frame (the attachment
        deformer's twist unwrapping and quaternion hemispheres) moves on as :meth:`deform` of this pose
        would move it; no vertex is deformed and :attr:`points` keeps the last output. A bake that
        starts mid-animation replays the frames before it this way (``warpdeform batch`` chunks)."""
        joint_skel = np.asarray(joint_skel, dtype=np.float64)
        if joint_skel.shape != (self.joint_count, 4, 4):
            raise ValueError(f"joint_skel must have shape ({self.joint_count}, 4, 4), got {joint_skel.shape}")
        self._stage(joint_skel[None], [controls])

    def download(self) -> np.ndarray:
        """Host view (vertex_count, 3) float32 of the last :meth:`deform` output; reused by the next frame."""
        return self._output.download(self.vertex_count)

    def download_block(self, frames: int, *, wait: bool = True) -> np.ndarray:
        """Host view (frames, vertex_count, 3) float32 of the last :meth:`deform_block` output's first
        ``frames`` frames; reused by the next call. With ``wait`` False (CUDA) it is filled only once the
        device is next synchronised."""
        frames = int(frames)
        return self._output.download(frames * self.vertex_count, wait=wait).reshape(frames, self.vertex_count, 3)

    def _stage(self, joint_skel: np.ndarray, controls: list) -> None:
        """Refresh the device inputs of the recorded launch ``self._command`` for a block of poses:
        ``joint_skel`` (frames, joint_count, 4, 4), ``controls`` one entry (or None) per frame."""
        raise NotImplementedError


class JointPoseInputs:
    """Device copies of inverse bind transforms and, per frame of a block, the posed joints (frame k's
    ``slots`` entries from k * slots)."""

    def __init__(self, joint_bind_inverse: np.ndarray, device, *, slots: int, frames: int = 1):
        """``joint_bind_inverse``: (joint_count, 4, 4) float64 row-vector, a skeleton's or a group's."""
        self.joint_count = len(joint_bind_inverse)
        self.slots = slots
        self.joint_skel = Staging(slots * frames, wp.mat44, device)
        self.joint_skel.host_view[...] = np.eye(4, dtype=np.float32)  # extra slots stay the identity
        self._rows = self.joint_skel.host_view.reshape(frames, slots, 4, 4)
        inverse = np.repeat(np.eye(4)[None], slots, axis=0)
        inverse[: self.joint_count] = joint_bind_inverse
        self.joint_bind_inverse = to_device(column_matrices(inverse), wp.mat44, device)

    def upload(self, joint_skel: np.ndarray) -> None:
        """``joint_skel``: (frames, joint_count, 4, 4) row-vector transforms of a block's frames."""
        frames = len(joint_skel)
        self.joint_skel.wait()
        self._rows[:frames, : self.joint_count] = np.swapaxes(joint_skel, -1, -2)  # to column vectors
        self.joint_skel.upload_prefix(frames * self.slots)
