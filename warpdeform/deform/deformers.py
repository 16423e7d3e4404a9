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

from warpdeform.binding import (
    default_influence,
    distal_partners,
    driving_joints,
    joint_parent_bones,
    twist_split_joints,
)
from warpdeform.device import (
    RangeLaunch,
    Readback,
    Staging,
    column_matrices,
    resolve_device,
    to_device,
    warp_mat44,
)
from warpdeform.errors import InputError
from warpdeform.kernels.deform.attach import (
    AttachmentBones,
    AttachmentJoints,
    AttachmentOptions,
    make_deform_attachment_kernel,
    skin_dqs_kernel,
    skin_lbs_kernel,
)
from warpdeform.kernels.rig.pose import (
    pose_bone_ends_kernel,
    pose_dual_quaternion_kernel,
    pose_joint_rotations_kernel,
)
from warpdeform.types import AttachmentBinding, AttachmentSettings, JointControls, Skeleton, SkinnedMesh

__all__ = [
    "METHODS",
    "AttachmentDeformer",
    "Deformer",
    "DualQuaternionDeformer",
    "LinearBlendDeformer",
    "bone_influence_fractions",
    "driving_joints",
    "make_deformer",
    "resolve_influence",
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
        self._command.set_param("output_transform", warp_mat44(_IDENTITY if skel_to_mesh is None else skel_to_mesh))
        self._command.launch()
        return self._output.array

    def download(self) -> np.ndarray:
        """Host view (vertex_count, 3) float32 of the last output; reused by the next frame."""
        return self._output.download()

    def _stage(self, joint_skel: np.ndarray, controls: JointControls | None) -> None:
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
    """Attachment deformation (Toothman & Neff; METHOD.md sections 3-4): v' = a' + s'' per vertex.

    Per frame: the joint transforms are uploaded once; a joint kernel computes each joint's rotation,
    its joint-relative rotation and that rotation's swing/twist split (with signs kept coherent from
    frame to frame, so blends stay continuous through half turns); a bone kernel computes the posed
    bone ends; the vertex kernel applies smoothing, twist distribution, length adjustment, crease
    rigidity and thickness controls (``kernels/skinning.py``). Call :meth:`reset_history` before
    jumping to an unrelated frame.
    """

    method = "attach"

    def __init__(
        self,
        skeleton: Skeleton,
        binding: AttachmentBinding,
        *,
        settings: AttachmentSettings | None = None,
        device=None,
        threads: int | None = None,
    ):
        super().__init__(skeleton, binding.vertex_count, device=device)
        self.binding = binding
        self.settings = settings = settings or AttachmentSettings()
        _check_settings(settings)
        bones = binding.bones
        device = self.device
        joint_count = skeleton.joint_count
        self.joint_influence = resolve_influence(skeleton, binding, settings.influence)
        rho_plus, rho_minus = bone_influence_fractions(bones, self.joint_influence)
        parent_bone = joint_parent_bones(bones, skeleton)

        self._joints_in = _JointPoseInputs(skeleton, device, slots=joint_count)
        joint_parent = to_device(skeleton.joint_parent.astype(np.int32), wp.int32, device)
        joint_rotation = wp.empty(joint_count, dtype=wp.quat, device=device)
        joint_relative = wp.empty(joint_count, dtype=wp.quat, device=device)
        joint_swing = wp.empty(joint_count, dtype=wp.quat, device=device)
        joint_twist_angle = wp.empty(joint_count, dtype=float, device=device)
        joint_relative_power = wp.empty(joint_count, dtype=wp.vec4, device=device)
        joint_swing_power = wp.empty(joint_count, dtype=wp.vec4, device=device)
        identity = np.tile(np.array([[0.0, 0.0, 0.0, 1.0]], np.float32), (joint_count, 1))
        self._relative_history = to_device(identity, wp.quat, device)
        self._swing_history = to_device(identity, wp.quat, device)
        self._twist_history = wp.zeros(joint_count, dtype=float, device=device)
        self._coherent = False
        self._pose_joints = wp.launch(
            pose_joint_rotations_kernel,
            dim=joint_count,
            inputs=[
                self._joints_in.joint_skel.array,
                self._joints_in.joint_bind_inverse,
                joint_parent,
                to_device(twist_split_joints(bones, skeleton).astype(np.int32), wp.int32, device),
                int(settings.split_twist),
                0,
                self._relative_history,
                self._swing_history,
                self._twist_history,
            ],
            outputs=[joint_rotation, joint_relative, joint_swing, joint_twist_angle, joint_relative_power, joint_swing_power],
            device=device,
            record_cmd=True,
        )
        bone_head = wp.empty(bones.bone_count, dtype=wp.vec3, device=device)
        bone_tail = wp.empty(bones.bone_count, dtype=wp.vec3, device=device)
        bone_axis = wp.empty(bones.bone_count, dtype=wp.vec3, device=device)
        bone_joint = to_device(bones.bone_joint, wp.int32, device)
        bone_child = to_device(bones.bone_child, wp.int32, device)
        self._pose_bones = wp.launch(
            pose_bone_ends_kernel,
            dim=bones.bone_count,
            inputs=[
                self._joints_in.joint_skel.array,
                self._joints_in.joint_bind_inverse,
                joint_parent,
                joint_relative,
                bone_joint,
                bone_child,
                to_device(bones.bone_tail, wp.vec3, device),
            ],
            outputs=[bone_head, bone_tail, bone_axis],
            device=device,
            record_cmd=True,
        )

        bone_data = AttachmentBones()
        bone_data.bone_joint = bone_joint
        bone_data.bone_child = bone_child
        bone_data.bone_rest_length = to_device(bones.bone_length, float, device)
        bone_data.bone_rho_plus = to_device(rho_plus, float, device)
        bone_data.bone_rho_minus = to_device(rho_minus, float, device)
        bone_data.bone_head = bone_head
        bone_data.bone_tail = bone_tail
        bone_data.bone_axis = bone_axis
        rest_axis = bones.bone_tail - bones.bone_head
        rest_length = np.linalg.norm(rest_axis, axis=1, keepdims=True)
        rest_axis = np.where(rest_length > 0, rest_axis / np.maximum(rest_length, 1e-300), [1.0, 0.0, 0.0])
        bone_data.bone_rest_axis = to_device(rest_axis, wp.vec3, device)
        self._controls = {
            name: Staging(joint_count, float, device) for name in ("thickness", "bulge", "bulge_center", "bulge_width")
        }
        neutral = JointControls.neutral(joint_count)
        for name, staging in self._controls.items():
            staging.upload(getattr(neutral, name))
        joint_data = AttachmentJoints()
        joint_data.joint_parent_bone = to_device(parent_bone, wp.int32, device)
        joint_data.joint_rotation = joint_rotation
        joint_data.joint_relative_power = joint_relative_power
        joint_data.joint_swing_power = joint_swing_power
        joint_data.joint_twist_angle = joint_twist_angle
        joint_data.joint_thickness = self._controls["thickness"].array
        joint_data.joint_bulge = self._controls["bulge"].array
        joint_data.joint_bulge_center = self._controls["bulge_center"].array
        joint_data.joint_bulge_width = self._controls["bulge_width"].array
        options = AttachmentOptions()
        options.smoothing = {"none": 0, "s1": 1, "s2": 2}[settings.smoothing]
        options.smooth_profile = int(settings.profile == "smoothstep")
        options.split_twist = int(settings.split_twist)
        options.length_adjust = int(settings.length_adjust)
        options.concave_clamp = int(settings.concave_clamp)
        options.crease_width = float(settings.crease_width)
        options.squash = int(settings.squash)
        options.scaled = int(settings.squash)
        options.bulged = 0
        self._options = options
        self._vertex_inputs = [
            to_device(binding.vertex_bone, wp.int32, device),
            to_device(binding.vertex_t, float, device),
            to_device(binding.vertex_offset, wp.vec3, device),
            to_device(distal_partners(binding, skeleton), wp.int32, device),
            bone_data,
            joint_data,
        ]
        self._threads = threads
        self._commands: dict[tuple[bool, bool], RangeLaunch] = {}
        self._select_command()

    def reset_history(self) -> None:
        """Forget last frame's rotation signs (the next frame starts from the w >= 0 hemisphere)."""
        self._coherent = False

    def _select_command(self) -> None:
        """The recorded launch of the kernel variant for the current options (built on first use)."""
        settings, options = self.settings, self._options
        key = (bool(options.scaled), bool(options.bulged))
        if key not in self._commands:
            kernel = make_deform_attachment_kernel(
                options.smoothing, options.smooth_profile, settings.split_twist, settings.length_adjust,
                settings.crease_width > 0.0, settings.concave_clamp, key[0], key[1],
            )
            self._commands[key] = RangeLaunch(
                kernel, self.vertex_count, inputs=[*self._vertex_inputs, options, warp_mat44(_IDENTITY)],
                outputs=[self._output.array], device=self.device, threads=self._threads,
            )
        self._command = self._commands[key]

    def _upload_controls(self, controls: JointControls) -> None:
        for name, staging in self._controls.items():
            staging.upload(getattr(controls, name))
        # Use the kernel variant without per-vertex scale work when no control asks for it (the common case).
        scaled = int(self.settings.squash or bool(np.any(np.asarray(controls.thickness) != 1.0)))
        bulged = int(bool(np.any((np.asarray(controls.bulge) != 0.0) & (np.asarray(controls.bulge_width) > 0.0))))
        if (self._options.scaled, self._options.bulged) != (scaled, bulged):
            self._options.scaled, self._options.bulged = scaled, bulged
            self._select_command()

    def _stage(self, joint_skel, controls=None):
        self._joints_in.upload(joint_skel)
        if controls is not None:
            self._upload_controls(controls)
        self._pose_joints.set_param_by_name("coherent", int(self._coherent))
        self._pose_joints.launch()
        self._pose_bones.launch()
        self._coherent = True


def _check_settings(settings: AttachmentSettings) -> None:
    if settings.smoothing not in ("none", "s1", "s2"):
        raise InputError(f"smoothing {settings.smoothing!r}: choose s2, s1 or none")
    if settings.profile not in ("linear", "smoothstep"):
        raise InputError(f"profile {settings.profile!r}: choose linear or smoothstep")
    if not 0.0 <= settings.crease_width <= 1.0:
        raise InputError(f"crease width {settings.crease_width}: must lie in [0, 1]")


def resolve_influence(skeleton: Skeleton, binding: AttachmentBinding, overrides: dict[str, float]) -> np.ndarray:
    """Influence length per joint: the binding's (or the default rule's), then the skeleton's authored
    ``warpdeform:influence`` where positive, then ``overrides`` (CLI / settings) by joint name.

    Raises:
        InputError: an override names no joint of the skeleton, or is not a positive length.
    """
    influence = binding.joint_influence
    if influence is None:
        influence = default_influence(binding, skeleton)
    influence = np.array(influence, dtype=np.float64)
    if skeleton.joint_influence is not None:
        authored = np.asarray(skeleton.joint_influence, dtype=np.float64)
        influence = np.where(authored > 0.0, authored, influence)
    if overrides:
        by_name: dict[str, list[int]] = {}
        for j, name in enumerate(skeleton.joint_names):
            by_name.setdefault(name, []).append(j)
            by_name.setdefault(name.rsplit("/", 1)[-1], []).append(j)
        for name, value in overrides.items():
            if name not in by_name:
                raise InputError(f"influence: skeleton {skeleton.path} has no joint '{name}'")
            if not (value > 0.0 and np.isfinite(value)):
                raise InputError(f"influence of joint '{name}': {value} is not a positive length")
            influence[by_name[name]] = value
    return influence


def bone_influence_fractions(bones, joint_influence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """rho+ and rho- per bone: the fraction of the bone each end joint's smoothing covers, in [0.05, 0.5].

    rho+ = L_p / l_b from the proximal joint, rho- = L_c / l_b from the distal one; a point bone gets 0.5.
    """
    length = bones.bone_length
    with np.errstate(divide="ignore", invalid="ignore"):
        plus = np.where(length > 0, joint_influence[bones.bone_joint] / length, np.inf)
        child_influence = joint_influence[np.maximum(bones.bone_child, 0)]
        minus = np.where(length > 0, child_influence / length, np.inf)
    plus = np.clip(np.nan_to_num(plus, nan=0.5, posinf=0.5), 0.05, 0.5)
    minus = np.clip(np.nan_to_num(minus, nan=0.5, posinf=0.5), 0.05, 0.5)
    return plus.astype(np.float32), minus.astype(np.float32)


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

    def _stage(self, joint_skel, controls=None):
        self._joints.upload(joint_skel)
        self._any_stretch.zero_()
        self._pose.launch()


def make_deformer(
    method: str,
    skeleton: Skeleton,
    mesh: SkinnedMesh,
    *,
    binding: AttachmentBinding | None = None,
    settings: AttachmentSettings | None = None,
    device=None,
    threads: int | None = None,
) -> Deformer:
    """Build the deformer of ``method`` (``attach``, ``lbs`` or ``dqs``) for one mesh.

    For ``attach`` without a ``binding``, the mesh's stored binding is used (``mesh.binding``), else it is
    bound with the default mode (:func:`warpdeform.refine.bind_mesh`).
    """
    if method == "attach":
        if binding is None and mesh.binding_problem is not None:
            raise InputError(mesh.binding_problem)
        if binding is None:
            binding = mesh.binding
        if binding is None:
            from warpdeform.binding import bind_mesh

            binding = bind_mesh(mesh, skeleton, device=device)
        return AttachmentDeformer(skeleton, binding, settings=settings, device=device, threads=threads)
    if method == "lbs":
        return LinearBlendDeformer(skeleton, mesh, device=device, threads=threads)
    if method == "dqs":
        return DualQuaternionDeformer(skeleton, mesh, device=device, threads=threads)
    raise InputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
