"""Weight-based skinning from the asset's own joint weights: linear blend and dual quaternion, matching
UsdSkel's classicLinear and dualQuaternion methods (the baselines attachment deformation is compared with)."""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdeform.deform.base import IDENTITY, Deformer, JointPoseInputs
from warpdeform.device import RangeLaunch, Staging, to_device, warp_mat44
from warpdeform.errors import InputError
from warpdeform.kernels.deform.skinning import skin_dqs_kernel, skin_lbs_kernel
from warpdeform.kernels.rig.pose import pose_dual_quaternion_kernel
from warpdeform.types import Skeleton, SkinnedMesh

__all__ = ["DualQuaternionDeformer", "LinearBlendDeformer"]

# UsdSkel's threshold (GfIsClose) for treating a joint's scale/shear part as the identity.
_STRETCH_TOLERANCE = 1e-6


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
            inputs=[self._rest, self._influence_joint, self._influence_weight, self._joint_matrix.array, warp_mat44(IDENTITY)],
            outputs=[self._output.array],
            device=self.device,
            threads=threads,
        )

    def _stage(self, joint_skel, controls=None):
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
        self._joints = JointPoseInputs(skeleton, device, slots=slots)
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
                warp_mat44(IDENTITY),
            ],
            outputs=[self._output.array],
            device=device,
            threads=threads,
        )

    def _stage(self, joint_skel, controls=None):
        self._joints.upload(joint_skel)
        self._any_stretch.zero_()
        self._pose.launch()
