"""Per-frame deformers: attachment (the default), linear blend and dual quaternion skinning.

A deformer is built once per mesh (all device buffers allocated up front) and called every frame with
the skeleton's pose; ``deform`` writes into a preallocated output and allocates nothing per frame. CPU
and CUDA run the same kernels; the device is chosen at construction.

The pose is given as joint-to-skeleton-space transforms (what ``UsdSkel.SkeletonQuery.
ComputeJointSkelTransforms`` returns) plus the skeleton-space -> mesh-space transform of the frame,
so the output is in the mesh's own space, ready to author as its ``points``.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .binding import bind_closest
from .device import (
    Readback,
    Staging,
    column_matrices,
    launch_per_vertex,
    resolve_device,
    to_device,
    warp_mat44,
)
from .errors import InputError
from .kernels.skinning import deform_attachment_kernel, skin_dqs_kernel, skin_lbs_kernel
from .rig import dual_quaternion_pose, pose_bones, skinning_transforms
from .types import AttachmentBinding, Skeleton, SkinnedMesh

__all__ = [
    "METHODS",
    "AttachmentDeformer",
    "Deformer",
    "DualQuaternionDeformer",
    "LinearBlendDeformer",
    "make_deformer",
]

METHODS = ("attach", "lbs", "dqs")

_IDENTITY = np.eye(4)


class Deformer:
    """Common interface: ``deform(joint_skel, skel_to_mesh) -> wp.array`` and ``download()``."""

    method: str = ""

    def __init__(self, skeleton: Skeleton, vertex_count: int, *, device=None, threads: int | None = None):
        self.skeleton = skeleton
        self.device = resolve_device(device)
        self.vertex_count = int(vertex_count)
        self.threads = threads
        self._output = Readback(self.vertex_count, wp.vec3, self.device)

    @property
    def points(self) -> wp.array:
        """The output array, (vertex_count,) wp.vec3 on the deformer's device, mesh space."""
        return self._output.array

    def deform(self, joint_skel: np.ndarray, skel_to_mesh: np.ndarray | None = None) -> wp.array:
        """Pose the mesh.

        Args:
            joint_skel: joint-to-skeleton-space transforms, (joint_count, 4, 4) float64 row-vector.
            skel_to_mesh: skeleton space -> mesh space at this frame, (4, 4) row-vector; None = identity.

        Returns:
            The deformer's output array (reused every call), (vertex_count,) wp.vec3, mesh space.
        """
        joint_skel = np.asarray(joint_skel, dtype=np.float64)
        if joint_skel.shape != (self.skeleton.joint_count, 4, 4):
            raise ValueError(f"joint_skel must have shape ({self.skeleton.joint_count}, 4, 4), got {joint_skel.shape}")
        output_transform = warp_mat44(_IDENTITY if skel_to_mesh is None else skel_to_mesh)
        self._launch(joint_skel, output_transform)
        return self._output.array

    def download(self) -> np.ndarray:
        """Host view (vertex_count, 3) float32 of the last output; reused by the next frame."""
        return self._output.download()

    def _launch(self, joint_skel: np.ndarray, output_transform) -> None:
        raise NotImplementedError


class AttachmentDeformer(Deformer):
    """Attachment deformation v' = p' + t (c' - p') + Q_b s (Toothman & Neff; METHOD.md section 3.2)."""

    method = "attach"

    def __init__(self, skeleton: Skeleton, binding: AttachmentBinding, *, device=None, threads: int | None = None):
        super().__init__(skeleton, binding.vertex_count, device=device, threads=threads)
        self.binding = binding
        bone_count = binding.bones.bone_count
        self._vertex_bone = to_device(binding.vertex_bone, wp.int32, self.device)
        self._vertex_t = to_device(binding.vertex_t, float, self.device)
        self._vertex_offset = to_device(binding.vertex_offset, wp.vec3, self.device)
        self._bone_head = Staging(bone_count, wp.vec3, self.device)
        self._bone_tail = Staging(bone_count, wp.vec3, self.device)
        self._bone_rotation = Staging(bone_count, wp.quat, self.device)

    def _launch(self, joint_skel, output_transform):
        pose = pose_bones(self.binding.bones, self.skeleton, joint_skel)
        launch_per_vertex(
            deform_attachment_kernel,
            self.vertex_count,
            inputs=[
                self._vertex_bone,
                self._vertex_t,
                self._vertex_offset,
                self._bone_head.upload(pose.bone_head),
                self._bone_tail.upload(pose.bone_tail),
                self._bone_rotation.upload(pose.bone_rotation),
                output_transform,
            ],
            outputs=[self._output.array],
            device=self.device,
            threads=self.threads,
        )


class _WeightedDeformer(Deformer):
    """Shared set-up of the weight-based baselines: rest points in skeleton space and influences."""

    def __init__(self, skeleton: Skeleton, mesh: SkinnedMesh, *, device=None, threads: int | None = None):
        super().__init__(skeleton, mesh.point_count, device=device, threads=threads)
        if mesh.joint_indices.size == 0:
            raise InputError(f"mesh {mesh.path}: has no joint influences, so --method {self.method} cannot skin it")
        self._rest = to_device(mesh.points_skel, wp.vec3, self.device)
        self._influence_joint = to_device(mesh.joint_indices.astype(np.int32), wp.int32, self.device)
        self._influence_weight = to_device(mesh.joint_weights.astype(np.float32), float, self.device)
        # One slot past the skeleton's joints holds the identity, for mesh joints the skeleton lacks.
        self._slot_count = skeleton.joint_count + 1

    def _skinning(self, joint_skel: np.ndarray) -> np.ndarray:
        skinning = np.empty((self._slot_count, 4, 4))
        skinning[:-1] = skinning_transforms(self.skeleton.joint_bind, joint_skel)
        skinning[-1] = _IDENTITY
        return skinning


class LinearBlendDeformer(_WeightedDeformer):
    """Linear blend skinning from the asset's joint weights, matching ``UsdSkel.SkinPointsLBS``."""

    method = "lbs"

    def __init__(self, skeleton: Skeleton, mesh: SkinnedMesh, *, device=None, threads: int | None = None):
        super().__init__(skeleton, mesh, device=device, threads=threads)
        self._joint_matrix = Staging(self._slot_count, wp.mat44, self.device)

    def _launch(self, joint_skel, output_transform):
        matrices = self._joint_matrix.upload(column_matrices(self._skinning(joint_skel)))
        launch_per_vertex(
            skin_lbs_kernel,
            self.vertex_count,
            inputs=[self._rest, self._influence_joint, self._influence_weight, matrices, output_transform],
            outputs=[self._output.array],
            device=self.device,
            threads=self.threads,
        )


class DualQuaternionDeformer(_WeightedDeformer):
    """Dual quaternion skinning from the asset's joint weights, matching UsdSkel's dualQuaternion method."""

    method = "dqs"

    def __init__(self, skeleton: Skeleton, mesh: SkinnedMesh, *, device=None, threads: int | None = None):
        super().__init__(skeleton, mesh, device=device, threads=threads)
        self._joint_real = Staging(self._slot_count, wp.quat, self.device)
        self._joint_dual = Staging(self._slot_count, wp.quat, self.device)
        self._joint_stretch = Staging(self._slot_count, wp.mat33, self.device)

    def _launch(self, joint_skel, output_transform):
        real, dual, stretch, has_stretch = dual_quaternion_pose(self._skinning(joint_skel))
        launch_per_vertex(
            skin_dqs_kernel,
            self.vertex_count,
            inputs=[
                self._rest,
                self._influence_joint,
                self._influence_weight,
                self._joint_real.upload(real),
                self._joint_dual.upload(dual),
                self._joint_stretch.upload(stretch),
                int(has_stretch),
                output_transform,
            ],
            outputs=[self._output.array],
            device=self.device,
            threads=self.threads,
        )


def driving_joints(mesh: SkinnedMesh, joint_count: int) -> np.ndarray | None:
    """Skeleton joints with a non-zero skin weight on ``mesh`` (None when the mesh has no influences)."""
    if mesh.joint_indices.size == 0:
        return None
    used = mesh.joint_indices[mesh.joint_weights != 0.0]
    used = np.unique(used[(used >= 0) & (used < joint_count)])
    return used if len(used) else None


def make_deformer(
    method: str,
    skeleton: Skeleton,
    mesh: SkinnedMesh,
    *,
    binding: AttachmentBinding | None = None,
    device=None,
    threads: int | None = None,
) -> Deformer:
    """Build the deformer of ``method`` (``attach``, ``lbs`` or ``dqs``) for one mesh.

    For ``attach`` without a ``binding``, the mesh is bound by closest projection to the bones driven
    by the joints that carry skin weight on it.
    """
    if method == "attach":
        if binding is None:
            binding = bind_closest(
                mesh.points_skel, skeleton, driving_joints=driving_joints(mesh, skeleton.joint_count), device=device
            )
        return AttachmentDeformer(skeleton, binding, device=device, threads=threads)
    if method == "lbs":
        return LinearBlendDeformer(skeleton, mesh, device=device, threads=threads)
    if method == "dqs":
        return DualQuaternionDeformer(skeleton, mesh, device=device, threads=threads)
    raise InputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
