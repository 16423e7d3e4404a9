"""Weight-based skinning from the asset's own joint weights: linear blend and dual quaternion, matching
UsdSkel's classicLinear and dualQuaternion methods (the baselines attachment deformation is compared with)."""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdeform.deform.base import IDENTITY, Deformer
from warpdeform.device import RangeLaunch, Staging, to_device, warp_mat44
from warpdeform.errors import InputError
from warpdeform.kernels.deform.skinning import skin_dqs_kernel, skin_lbs_kernel
from warpdeform.kernels.rig.pose import pose_dual_quaternion_kernel
from warpdeform.types import Skeleton, SkinnedMesh

__all__ = ["DualQuaternionDeformer", "LinearBlendDeformer"]

# UsdSkel's threshold (GfIsClose in _ConvertToDualQuaternions) for treating a joint's scale/shear part as
# the identity: any entry of P - I at least this large turns the per-point scale blend on.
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
    """Dual quaternion skinning from the asset's joint weights, matching UsdSkel's dualQuaternion method.

    Per frame the joints' transforms go to the device in float64 (as UsdSkel factors them in double) and
    ``pose_dual_quaternion_kernel`` splits each skinning transform into a dual quaternion and a scale/shear
    matrix; ``skin_dqs_kernel`` blends them per vertex.
    """

    method = "dqs"

    def __init__(self, skeleton: Skeleton, mesh: SkinnedMesh, *, device=None, threads: int | None = None):
        super().__init__(skeleton, mesh, device=device)
        device = self.device
        slots = self._slot_count
        # float64 joint transforms: a float32 skinning transform, or a float32 polar factor, is off by ~1e-7
        # to 1e-6 of its size, which DQS carries to every point times its distance from the origin.
        self._joint_skel = Staging(slots, wp.mat44d, device)
        self._joint_skel.host_view[...] = np.eye(4)  # extra slots stay the identity
        inverse = np.repeat(np.eye(4)[None], slots, axis=0)
        inverse[: skeleton.joint_count] = skeleton.joint_bind_inverse
        self._joint_bind_inverse = to_device(np.swapaxes(inverse, -1, -2), wp.mat44d, device)
        identity_real = np.tile(np.array([[0.0, 0.0, 0.0, 1.0]]), (slots, 1))
        self._joint_real = to_device(identity_real, wp.quatd, device)
        self._joint_dual = wp.zeros(slots, dtype=wp.quatd, device=device)
        self._joint_stretch = to_device(np.repeat(np.eye(3, dtype=np.float32)[None], slots, axis=0), wp.mat33, device)
        self._any_stretch = wp.zeros(1, dtype=wp.int32, device=device)
        self._pose = wp.launch(
            pose_dual_quaternion_kernel,
            dim=skeleton.joint_count,
            inputs=[self._joint_skel.array, self._joint_bind_inverse, _STRETCH_TOLERANCE],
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
        self._joint_skel.upload(np.swapaxes(joint_skel, -1, -2), count=self.skeleton.joint_count)  # column vectors
        self._any_stretch.zero_()
        self._pose.launch()
