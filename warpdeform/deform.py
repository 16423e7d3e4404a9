"""Per-frame deformers: attachment (the default), linear blend and dual quaternion skinning.

A deformer is built once per mesh (all device buffers allocated and its launches recorded up front)
and called every frame with the skeleton's pose; ``deform`` writes into a preallocated output and
allocates no device memory per frame. CPU and CUDA run the same kernels; the device is chosen at
construction.

The pose is given as joint-to-skeleton-space transforms (what ``UsdSkel.SkeletonQuery.
ComputeJointSkelTransforms`` returns) plus the skeleton-space -> mesh-space transform of the frame,
so the output is in the mesh's own space, ready to author as its ``points``. Per frame the host only
uploads the joint transforms; bone ends, rotations and dual quaternions are computed by kernels
(``kernels/pose.py``).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .binding import bind_closest
from .device import RangeLaunch, Readback, Staging, column_matrices, resolve_device, to_device, warp_mat44
from .errors import InputError
from .kernels.pose import pose_bones_kernel, pose_dual_quaternion_kernel
from .kernels.skinning import deform_attachment_kernel, skin_dqs_kernel, skin_lbs_kernel
from .types import AttachmentBinding, Skeleton, SkinnedMesh

__all__ = [
    "METHODS",
    "AttachmentDeformer",
    "Deformer",
    "DualQuaternionDeformer",
    "LinearBlendDeformer",
    "driving_joints",
    "make_deformer",
]

METHODS = ("attach", "lbs", "dqs")

_IDENTITY = np.eye(4)

# UsdSkel's threshold (GfIsClose) for treating a joint's scale/shear part as the identity.
_STRETCH_TOLERANCE = 1e-6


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
        self._stage(joint_skel)
        self._command.set_param("output_transform", warp_mat44(_IDENTITY if skel_to_mesh is None else skel_to_mesh))
        self._command.launch()
        return self._output.array

    def download(self) -> np.ndarray:
        """Host view (vertex_count, 3) float32 of the last output; reused by the next frame."""
        return self._output.download()

    def _stage(self, joint_skel: np.ndarray) -> None:
        """Refresh the device inputs of the recorded launch ``self._command`` for this pose."""
        raise NotImplementedError


class _JointPoseInputs:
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


class AttachmentDeformer(Deformer):
    """Attachment deformation v' = p' + t (c' - p') + Q_b s (Toothman & Neff; METHOD.md section 3.2)."""

    method = "attach"

    def __init__(self, skeleton: Skeleton, binding: AttachmentBinding, *, device=None, threads: int | None = None):
        super().__init__(skeleton, binding.vertex_count, device=device)
        self.binding = binding
        bones = binding.bones
        device = self.device
        self._joints = _JointPoseInputs(skeleton, device, slots=skeleton.joint_count)
        self._bone_head = wp.empty(bones.bone_count, dtype=wp.vec3, device=device)
        self._bone_tail = wp.empty(bones.bone_count, dtype=wp.vec3, device=device)
        self._bone_rotation = wp.empty(bones.bone_count, dtype=wp.quat, device=device)
        self._pose = wp.launch(
            pose_bones_kernel,
            dim=bones.bone_count,
            inputs=[
                self._joints.joint_skel.array,
                self._joints.joint_bind_inverse,
                to_device(bones.bone_joint, wp.int32, device),
                to_device(bones.bone_child, wp.int32, device),
                to_device(bones.bone_tail, wp.vec3, device),
            ],
            outputs=[self._bone_head, self._bone_tail, self._bone_rotation],
            device=device,
            record_cmd=True,
        )
        self._command = RangeLaunch(
            deform_attachment_kernel,
            self.vertex_count,
            inputs=[
                to_device(binding.vertex_bone, wp.int32, device),
                to_device(binding.vertex_t, float, device),
                to_device(binding.vertex_offset, wp.vec3, device),
                self._bone_head,
                self._bone_tail,
                self._bone_rotation,
                warp_mat44(_IDENTITY),
            ],
            outputs=[self._output.array],
            device=device,
            threads=threads,
        )

    def _stage(self, joint_skel):
        self._joints.upload(joint_skel)
        self._pose.launch()


class _WeightedDeformer(Deformer):
    """Shared set-up of the weight-based baselines: rest points in skeleton space and influences."""

    def __init__(self, skeleton: Skeleton, mesh: SkinnedMesh, *, device=None):
        super().__init__(skeleton, mesh.point_count, device=device)
        if mesh.joint_indices.size == 0:
            raise InputError(f"mesh {mesh.path}: has no joint influences, so --method {self.method} cannot skin it")
        self._rest = to_device(mesh.points_skel, wp.vec3, self.device)
        self._influence_joint = to_device(mesh.joint_indices.astype(np.int32), wp.int32, self.device)
        self._influence_weight = to_device(mesh.joint_weights.astype(np.float32), float, self.device)
        # One slot past the skeleton's joints holds the identity, for mesh joints the skeleton lacks.
        self._slot_count = skeleton.joint_count + 1


class LinearBlendDeformer(_WeightedDeformer):
    """Linear blend skinning from the asset's joint weights, matching ``UsdSkel.SkinPointsLBS``."""

    method = "lbs"

    def __init__(self, skeleton: Skeleton, mesh: SkinnedMesh, *, device=None, threads: int | None = None):
        super().__init__(skeleton, mesh, device=device)
        self._joint_matrix = Staging(self._slot_count, wp.mat44, self.device)
        self._joint_matrix.host_view[...] = np.eye(4, dtype=np.float32)
        self._command = RangeLaunch(
            skin_lbs_kernel,
            self.vertex_count,
            inputs=[self._rest, self._influence_joint, self._influence_weight, self._joint_matrix.array, warp_mat44(_IDENTITY)],
            outputs=[self._output.array],
            device=self.device,
            threads=threads,
        )

    def _stage(self, joint_skel):
        # Skinning transforms inv(bind) * skel in float64 on the host (a few joints), then float32 columns.
        skinning = self.skeleton.joint_bind_inverse @ joint_skel
        self._joint_matrix.upload(np.swapaxes(skinning, -1, -2), count=self.skeleton.joint_count)


class DualQuaternionDeformer(_WeightedDeformer):
    """Dual quaternion skinning from the asset's joint weights, matching UsdSkel's dualQuaternion method."""

    method = "dqs"

    def __init__(self, skeleton: Skeleton, mesh: SkinnedMesh, *, device=None, threads: int | None = None):
        super().__init__(skeleton, mesh, device=device)
        device = self.device
        slots = self._slot_count
        self._joints = _JointPoseInputs(skeleton, device, slots=slots)
        identity_real = np.tile(np.array([[0.0, 0.0, 0.0, 1.0]], np.float32), (slots, 1))
        self._joint_real = to_device(identity_real, wp.quat, device)
        self._joint_dual = wp.zeros(slots, dtype=wp.quat, device=device)
        self._joint_stretch = to_device(np.repeat(np.eye(3, dtype=np.float32)[None], slots, axis=0), wp.mat33, device)
        self._any_stretch = wp.zeros(1, dtype=wp.int32, device=device)
        self._pose = wp.launch(
            pose_dual_quaternion_kernel,
            dim=skeleton.joint_count,
            inputs=[self._joints.joint_skel.array, self._joints.joint_bind_inverse, _STRETCH_TOLERANCE],
            outputs=[self._joint_real, self._joint_dual, self._joint_stretch, self._any_stretch],
            device=device,
            record_cmd=True,
        )
        self._command = RangeLaunch(
            skin_dqs_kernel,
            self.vertex_count,
            inputs=[
                self._rest,
                self._influence_joint,
                self._influence_weight,
                self._joint_real,
                self._joint_dual,
                self._joint_stretch,
                self._any_stretch,
                warp_mat44(_IDENTITY),
            ],
            outputs=[self._output.array],
            device=device,
            threads=threads,
        )

    def _stage(self, joint_skel):
        self._joints.upload(joint_skel)
        self._any_stretch.zero_()
        self._pose.launch()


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
