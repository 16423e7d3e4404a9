"""Weight-based skinning from the asset's own joint weights: linear blend and dual quaternion, matching
UsdSkel's classicLinear and dualQuaternion methods (the baselines attachment deformation is compared with)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import warp as wp

from warpdeform.deform.base import IDENTITY, Deformer, as_members
from warpdeform.device import RangeLaunch, Staging, to_device, warp_mat44
from warpdeform.errors import InputError
from warpdeform.kernels.deform.skinning import make_skin_dqs_kernel, make_skin_lbs_kernel
from warpdeform.kernels.rig.pose import pose_dual_quaternion_kernel
from warpdeform.types import Skeleton, SkinnedMesh

__all__ = ["DualQuaternionDeformer", "LinearBlendDeformer"]

# UsdSkel's threshold (GfIsClose in _ConvertToDualQuaternions) for treating a joint's scale/shear part as
# the identity: any entry of P - I at least this large turns the per-point scale blend on.
_STRETCH_TOLERANCE = 1e-6


class _WeightedDeformer(Deformer):
    """Shared set-up of the weight-based baselines: rest points in skeleton space and influences, of one
    mesh or of a group (``skeleton`` and ``mesh`` sequences, one skeleton per mesh; see
    :class:`~warpdeform.deform.Deformer`) whose meshes all have the same influences per point."""

    def __init__(self, skeleton: Skeleton | Sequence[Skeleton], mesh: SkinnedMesh | Sequence[SkinnedMesh], *,
                 device=None, frames: int = 1):
        skeletons, meshes = as_members(skeleton, mesh)
        super().__init__(skeletons, [m.point_count for m in meshes], device=device, frames=frames)
        for m in meshes:
            if m.joint_indices.size == 0:
                raise InputError(f"mesh {m.path}: has no joint influences, so --method {self.method} cannot skin it")
        if len({m.joint_indices.shape[1] for m in meshes}) != 1:
            # Padding with zero weights would move DQS's pivot where every weight of a point is negative.
            raise ValueError("a group's meshes must have the same number of influences per point")
        # One slot past all the meshes' joints holds the identity, for mesh joints the skeleton lacks (a
        # mesh's own index joint_count).
        self._slot_count = self.joint_count + 1
        influence_joint = [np.where(m.joint_indices == s.joint_count, self.joint_count, m.joint_indices + first)
                           for m, s, first in zip(meshes, skeletons, self.joints.starts[:-1], strict=True)]
        self._rest = to_device(np.concatenate([m.points_skel for m in meshes]), wp.vec3, self.device)
        self._influence_joint = to_device(np.concatenate(influence_joint).astype(np.int32), wp.int32, self.device)
        self._influence_weight = to_device(np.concatenate([m.joint_weights for m in meshes]).astype(np.float32), float,
                                           self.device)


class LinearBlendDeformer(_WeightedDeformer):
    """Linear blend skinning from the asset's joint weights, matching ``UsdSkel.SkinPointsLBS``."""

    method = "lbs"

    def __init__(self, skeleton: Skeleton | Sequence[Skeleton], mesh: SkinnedMesh | Sequence[SkinnedMesh], *,
                 device=None, threads: int | None = None, frames: int = 1):
        super().__init__(skeleton, mesh, device=device, frames=frames)
        slots = self._slot_count
        # Frame k of a block: entries k * slots onwards; each frame's extra slot stays the identity.
        self._joint_matrix = Staging(slots * self.block_frames, wp.mat44, self.device)
        self._joint_matrix.host_view[...] = np.eye(4, dtype=np.float32)
        self._joint_rows = self._joint_matrix.host_view.reshape(self.block_frames, slots, 4, 4)
        self._joint_matrix.upload_prefix(slots * self.block_frames)
        block = self._block_kernels  # else the one-frame (1-D) kernel
        self._command = RangeLaunch(
            make_skin_lbs_kernel(block, self._grouped),
            self.vertex_count,
            inputs=[self._rest, self._influence_joint, self._influence_weight, self._joint_matrix.array, slots,
                    self._vertex_mesh, self.mesh_count, self._output_transform.array, warp_mat44(IDENTITY)],
            outputs=[self._output.array],
            device=self.device,
            threads=threads,
            frames=self.block_frames if block else None,
        )

    def _stage(self, joint_skel, controls=None):
        # Skinning transforms inv(bind) * skel in float64 on the host (a few joints), then float32 columns.
        frames = len(joint_skel)
        skinning = self._joint_bind_inverse @ joint_skel
        self._joint_matrix.wait()
        self._joint_rows[:frames, : self.joint_count] = np.swapaxes(skinning, -1, -2)
        self._joint_matrix.upload_prefix(frames * self._slot_count)


class DualQuaternionDeformer(_WeightedDeformer):
    """Dual quaternion skinning from the asset's joint weights, matching UsdSkel's dualQuaternion method.

    Per frame the joints' transforms go to the device in float64 (as UsdSkel factors them in double) and
    ``pose_dual_quaternion_kernel`` splits each skinning transform into a dual quaternion and a scale/shear
    matrix; ``skin_dqs_kernel`` blends them per vertex.
    """

    method = "dqs"

    def __init__(self, skeleton: Skeleton | Sequence[Skeleton], mesh: SkinnedMesh | Sequence[SkinnedMesh], *,
                 device=None, threads: int | None = None, frames: int = 1):
        super().__init__(skeleton, mesh, device=device, frames=frames)
        device = self.device
        slots = self._slot_count
        frames = self.block_frames
        # float64 joint transforms: a float32 skinning transform, or a float32 polar factor, is off by ~1e-7
        # to 1e-6 of its size, which DQS carries to every point times its distance from the origin.
        # Frame k of a block: entries k * slots onwards; each frame's extra slot stays the identity.
        self._joint_skel = Staging(slots * frames, wp.mat44d, device)
        self._joint_skel.host_view[...] = np.eye(4)
        self._joint_rows = self._joint_skel.host_view.reshape(frames, slots, 4, 4)
        inverse = np.repeat(np.eye(4)[None], slots, axis=0)
        inverse[: self.joint_count] = self._joint_bind_inverse
        self._joint_bind_inverse_device = to_device(np.swapaxes(inverse, -1, -2), wp.mat44d, device)
        identity_real = np.tile(np.array([[0.0, 0.0, 0.0, 1.0]]), (slots * frames, 1))
        self._joint_real = to_device(identity_real, wp.quatd, device)
        self._joint_dual = wp.zeros(slots * frames, dtype=wp.quatd, device=device)
        self._joint_stretch = to_device(np.repeat(np.eye(3, dtype=np.float32)[None], slots * frames, axis=0), wp.mat33,
                                        device)
        self._any_stretch = wp.zeros(frames * self.mesh_count, dtype=wp.int32, device=device)  # per frame and mesh
        self._block_count = 1
        self._pose = wp.launch(
            pose_dual_quaternion_kernel,
            dim=(1, self.joint_count),
            inputs=[self._joint_skel.array, self._joint_bind_inverse_device, to_device(self.joints.owner(), wp.int32, device),
                    self.mesh_count, _STRETCH_TOLERANCE],
            outputs=[self._joint_real, self._joint_dual, self._joint_stretch, self._any_stretch],
            device=device,
            record_cmd=True,
        )
        block = self._block_kernels  # else the one-frame (1-D) kernel
        self._command = RangeLaunch(
            make_skin_dqs_kernel(block, self._grouped),
            self.vertex_count,
            inputs=[
                self._rest,
                self._influence_joint,
                self._influence_weight,
                self._joint_real,
                self._joint_dual,
                self._joint_stretch,
                self._any_stretch,
                slots,
                self._vertex_mesh,
                self.mesh_count,
                self._output_transform.array,
                warp_mat44(IDENTITY),
            ],
            outputs=[self._output.array],
            device=device,
            threads=threads,
            frames=frames if block else None,
        )

    def _stage(self, joint_skel, controls=None):
        frames = len(joint_skel)
        self._joint_skel.wait()
        self._joint_rows[:frames, : self.joint_count] = np.swapaxes(joint_skel, -1, -2)  # column vectors
        self._joint_skel.upload_prefix(frames * self._slot_count)
        if frames != self._block_count:
            self._pose.set_dim((frames, self.joint_count))
            self._block_count = frames
        self._any_stretch.zero_()
        self._pose.launch()
