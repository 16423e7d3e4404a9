"""The deformer interface every method shares, and the per-frame joint inputs on the device.

A deformer is built once per mesh (all device buffers allocated and its launches recorded up front)
and called every frame with the skeleton's pose; ``deform`` writes into a preallocated output and
allocates no device memory per frame. CPU and CUDA run the same kernels; the device is chosen at
construction.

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

__all__ = ["IDENTITY", "Deformer", "JointPoseInputs"]

IDENTITY = np.eye(4)
"""The identity row-vector transform (a frame's default skeleton -> mesh transform)."""


class Deformer:
    """Common interface: ``deform(joint_skel, skel_to_mesh) -> wp.array`` and ``download()``."""

    method: str = ""

    def __init__(self, skeleton: Skeleton, vertex_count: int, *, device=None):
        self.skeleton = skeleton
        self.device = resolve_device(device)
        self.vertex_count = int(vertex_count)
        self._output = Readback(self.vertex_count, wp.vec3, self.device)
        self._command: RangeLaunch | None = None

    @property
    def points(self) -> wp.array:
        """The output array, (vertex_count,) wp.vec3 on the deformer's device, mesh space."""
        return self._output.array

    def deform(
        self, joint_skel: np.ndarray, skel_to_mesh: np.ndarray | None = None, controls: JointControls | None = None
    ) -> wp.array:
        """Pose the mesh.

        Args:
            joint_skel: joint-to-skeleton-space transforms, (joint_count, 4, 4) float64 row-vector.
            skel_to_mesh: skeleton space -> mesh space at this frame, (4, 4) row-vector; None = identity.
            controls: per-joint shape controls for this frame (attachment deformation only; None keeps
                the last ones, neutral at first).

        Returns:
            The deformer's output array (reused every call), (vertex_count,) wp.vec3, mesh space.
        """
        joint_skel = np.asarray(joint_skel, dtype=np.float64)
        if joint_skel.shape != (self.skeleton.joint_count, 4, 4):
            raise ValueError(f"joint_skel must have shape ({self.skeleton.joint_count}, 4, 4), got {joint_skel.shape}")
        self._stage(joint_skel, controls)
        self._command.set_param("output_transform", warp_mat44(IDENTITY if skel_to_mesh is None else skel_to_mesh))
        self._command.launch()
        return self._output.array

    def advance(self, joint_skel: np.ndarray, controls: JointControls | None = None) -> None:
        """Pose the joints only: the per-joint state that carries from frame to frame (the attachment
        deformer's twist unwrapping and quaternion hemispheres) moves on as :meth:`deform` of this pose
        would move it; no vertex is deformed and :attr:`points` keeps the last output. A bake that
        starts mid-animation replays the frames before it this way (``warpdeform batch`` chunks)."""
        joint_skel = np.asarray(joint_skel, dtype=np.float64)
        if joint_skel.shape != (self.skeleton.joint_count, 4, 4):
            raise ValueError(f"joint_skel must have shape ({self.skeleton.joint_count}, 4, 4), got {joint_skel.shape}")
        self._stage(joint_skel, controls)

    def download(self) -> np.ndarray:
        """Host view (vertex_count, 3) float32 of the last output; reused by the next frame."""
        return self._output.download()

    def _stage(self, joint_skel: np.ndarray, controls: JointControls | None) -> None:
        """Refresh the device inputs of the recorded launch ``self._command`` for this pose."""
        raise NotImplementedError


class JointPoseInputs:
    """Device copies of a skeleton's inverse bind transforms and, per frame, its posed joints."""

    def __init__(self, skeleton: Skeleton, device, *, slots: int):
        self.joint_count = skeleton.joint_count
        self.joint_skel = Staging(slots, wp.mat44, device)
        self.joint_skel.host_view[...] = np.eye(4, dtype=np.float32)  # extra slots stay the identity
        inverse = np.repeat(np.eye(4)[None], slots, axis=0)
        inverse[: self.joint_count] = skeleton.joint_bind_inverse
        self.joint_bind_inverse = to_device(column_matrices(inverse), wp.mat44, device)

    def upload(self, joint_skel: np.ndarray) -> None:
        self.joint_skel.upload(np.swapaxes(joint_skel, -1, -2), count=self.joint_count)  # to column vectors
