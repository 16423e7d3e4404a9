"""Attachment deformation (Toothman & Neff; METHOD.md sections 3-4): the per-frame deformer and the
influence lengths and fractions it reads."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import warp as wp

from warpdeform.binding import (
    bone_influence_fractions,
    default_influence,
    distal_partners,
    joint_parent_bones,
    twist_split_joints,
)
from warpdeform.deform.base import IDENTITY, Deformer, JointPoseInputs, MeshRanges, as_members
from warpdeform.device import RangeLaunch, Staging, to_device, warp_mat44
from warpdeform.device_model import put_binding, put_bones
from warpdeform.errors import InputError
from warpdeform.kernels.deform.attach import (
    AttachmentJoints,
    AttachmentOptions,
    make_attachment_rotation_kernel,
    make_deform_attachment_kernel,
)
from warpdeform.kernels.rig.pose import pose_bone_ends_kernel, pose_joint_rotations_kernel
from warpdeform.types import (
    AttachmentBinding,
    AttachmentSettings,
    Bones,
    JointControls,
    Profile,
    Skeleton,
    Smoothing,
)

__all__ = ["AttachmentDeformer", "GroupBinding", "bone_influence_fractions", "resolve_influence"]


class AttachmentDeformer(Deformer):
    """Attachment deformation (Toothman & Neff; METHOD.md sections 3-4): v' = a' + s'' per vertex.

    Per frame: the joint transforms are uploaded once; a joint kernel computes each joint's rotation,
    its joint-relative rotation and that rotation's swing/twist split (with signs kept coherent from
    frame to frame, so blends stay continuous through half turns); a bone kernel computes the posed
    bone ends; the vertex kernel applies smoothing, twist distribution, length adjustment, crease
    rigidity and thickness controls (``kernels/deform/attach.py``). Call :meth:`reset_history` before
    jumping to an unrelated frame.

    A group (``skeleton`` and ``binding`` sequences, one skeleton per binding; see
    :class:`~warpdeform.deform.Deformer`) derives each mesh's per-joint and per-bone values (influences,
    zone fractions, parent bones, twist split, distal partners) from its own skeleton and binding, as a
    one-mesh deformer does, and concatenates them with their indices offset (:class:`GroupBinding`).
    Its joint controls are every mesh's skeleton's, concatenated the same way.
    """

    method = "attach"

    def __init__(
        self,
        skeleton: Skeleton | Sequence[Skeleton],
        binding: AttachmentBinding | Sequence[AttachmentBinding],
        *,
        settings: AttachmentSettings | None = None,
        device=None,
        threads: int | None = None,
        frames: int = 1,
    ):
        skeletons, bindings = as_members(skeleton, binding)
        super().__init__(skeletons, [b.vertex_count for b in bindings], device=device, frames=frames)
        frames = self.block_frames
        self.settings = settings = settings or AttachmentSettings()
        _check_settings(settings)
        device = self.device
        joint_count = self.joint_count
        group = GroupBinding(skeletons, bindings, settings.influence)
        self.binding = bindings[0] if len(bindings) == 1 else group.binding
        """The binding deformed (a group's: every mesh's, concatenated)."""
        bones = group.binding.bones
        self.joint_influence = group.joint_influence
        rho_plus, rho_minus = group.rho_plus, group.rho_minus

        self._joints_in = JointPoseInputs(self._joint_bind_inverse, device, slots=joint_count, frames=frames)
        joint_parent = to_device(group.joint_parent, wp.int32, device)
        # Posed per-joint values of every frame of a block (frame k's from entry k * joint_count).
        block_joints = joint_count * frames
        joint_rotation = wp.empty(block_joints, dtype=wp.quat, device=device)
        joint_relative = wp.empty(block_joints, dtype=wp.quat, device=device)
        joint_swing = wp.empty(block_joints, dtype=wp.quat, device=device)
        joint_twist_angle = wp.empty(block_joints, dtype=float, device=device)
        joint_relative_power = wp.empty(block_joints, dtype=wp.vec4, device=device)
        joint_swing_power = wp.empty(block_joints, dtype=wp.vec4, device=device)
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
                to_device(group.joint_splits_twist, wp.int32, device),
                int(settings.split_twist),
                0,
                1,
                self._relative_history,
                self._swing_history,
                self._twist_history,
            ],
            outputs=[joint_rotation, joint_relative, joint_swing, joint_twist_angle, joint_relative_power, joint_swing_power,
                     self._relative_history, self._swing_history, self._twist_history],
            device=device,
            record_cmd=True,
        )
        # The bones with fresh buffers for their posed ends, which the bone kernel writes every frame.
        bone_data = put_bones(bones, device, influence_fractions=(rho_plus, rho_minus), posed=True, frames=frames)
        self._bone_count = bones.bone_count
        self._pose_bones = wp.launch(
            pose_bone_ends_kernel,
            dim=(1, bones.bone_count),
            inputs=[
                self._joints_in.joint_skel.array,
                self._joints_in.joint_bind_inverse,
                joint_parent,
                joint_relative,
                bone_data.bone_joint,
                bone_data.bone_child,
                bone_data.bone_rest_tail,
            ],
            outputs=[bone_data.bone_head, bone_data.bone_tail, bone_data.bone_axis],
            device=device,
            record_cmd=True,
        )

        self._controls = {
            name: Staging(block_joints, float, device) for name in ("thickness", "bulge", "bulge_center", "bulge_width")
        }
        neutral = JointControls.neutral(joint_count)
        for name, staging in self._controls.items():
            staging.upload(np.tile(np.asarray(getattr(neutral, name), np.float32), frames))
        self._current_controls = neutral
        self._uniform_rows = frames  # leading frames of the staged controls that hold _current_controls
        self._block_count = 1  # frames of the recorded joint and bone launches
        joint_data = AttachmentJoints()
        joint_data.joint_parent_bone = to_device(group.joint_parent_bone, wp.int32, device)
        joint_data.joint_rotation = joint_rotation
        joint_data.joint_relative_power = joint_relative_power
        joint_data.joint_swing_power = joint_swing_power
        joint_data.joint_twist_angle = joint_twist_angle
        joint_data.joint_thickness = self._controls["thickness"].array
        joint_data.joint_bulge = self._controls["bulge"].array
        joint_data.joint_bulge_center = self._controls["bulge_center"].array
        joint_data.joint_bulge_width = self._controls["bulge_width"].array
        options = AttachmentOptions()
        options.smoothing = {"none": 0, "s1": 1, "s2": 2}[Smoothing.parse(settings.smoothing).value]
        options.smooth_profile = int(Profile.parse(settings.profile) is Profile.SMOOTHSTEP)
        options.split_twist = int(settings.split_twist)
        options.length_adjust = int(settings.length_adjust)
        options.concave_clamp = int(settings.concave_clamp)
        options.crease_width = float(settings.crease_width)
        options.squash = int(settings.squash)
        options.scaled = int(settings.squash)
        options.bulged = 0
        self._options = options
        vertex_data = put_binding(bones, group.binding.vertex_bone, group.binding.vertex_t, device,
                                  vertex_offset=group.binding.vertex_offset, vertex_partner=group.vertex_partner,
                                  attach=False)
        self._vertex_inputs = [vertex_data, bone_data, joint_data]
        self._threads = threads
        self._commands: dict[tuple[bool, bool], RangeLaunch] = {}
        self._select_command()
        self._rotations: wp.array | None = None  # vertex_rotations' output, allocated on first use

    def vertex_rotation_command(self, vertex_ids: wp.array) -> RangeLaunch:
        """A recorded launch that writes the attachment frames of ``vertex_ids`` ((k,) wp.int32 on the
        deformer's device, each once) into :meth:`vertex_rotations`' array, for the pose of the last
        :meth:`deform` at the time it is launched (what a per-frame caller replays)."""
        rotations = self._rotation_array()
        settings, options = self.settings, self._options
        kernel = make_attachment_rotation_kernel(options.smoothing, options.smooth_profile, bool(settings.split_twist))
        return RangeLaunch(kernel, vertex_ids.shape[0], inputs=[vertex_ids, *self._vertex_inputs], outputs=[rotations],
                           device=self.device, threads=self._threads)

    def vertex_rotations(self, vertex_ids: wp.array | None = None) -> wp.array:
        """Each vertex's attachment frame at the pose of the last :meth:`deform`: the rotation the deform
        kernel applied to its scale vector (skeleton space; the mesh-space frame is the linear part of that
        call's ``skel_to_mesh`` times it). The frame surface edits are stored in (SKETCH.md 6.6).

        Args:
            vertex_ids: (k,) wp.int32 on the deformer's device, the vertices to refresh (each once); None
                refreshes all.

        Returns:
            (vertex_count,) wp.quat on the deformer's device, reused by every call; only the listed entries
            are current (the others keep older values, the identity at first).
        """
        rotations = self._rotation_array()
        if vertex_ids is None:
            vertex_ids = to_device(np.arange(self.vertex_count, dtype=np.int32), wp.int32, self.device)
        self.vertex_rotation_command(vertex_ids).launch()
        return rotations

    def _rotation_array(self) -> wp.array:
        if self._rotations is None:
            identity = np.tile(np.array([[0.0, 0.0, 0.0, 1.0]], np.float32), (self.vertex_count, 1))
            self._rotations = to_device(identity, wp.quat, self.device)
        return self._rotations

    def reset_history(self) -> None:
        """Forget last frame's rotation signs (the next frame starts from the w >= 0 hemisphere)."""
        self._coherent = False

    def _select_command(self) -> None:
        """The recorded launch of the kernel variant for the current options (built on first use)."""
        settings, options = self.settings, self._options
        key = (bool(options.scaled), bool(options.bulged))
        if key not in self._commands:
            block = self._block_kernels  # else the one-frame (1-D) kernel
            kernel = make_deform_attachment_kernel(
                options.smoothing, options.smooth_profile, settings.split_twist, settings.length_adjust,
                settings.crease_width > 0.0, settings.concave_clamp, key[0], key[1], block, self._grouped,
            )
            self._commands[key] = RangeLaunch(
                kernel, self.vertex_count,
                inputs=[*self._vertex_inputs, options, self._vertex_mesh, self.mesh_count, self._output_transform.array,
                        warp_mat44(IDENTITY)],
                outputs=[self._output.array], device=self.device, threads=self._threads,
                frames=self.block_frames if block else None,
            )
        self._command = self._commands[key]

    def _upload_controls(self, controls: list) -> None:
        """Stage a block's controls, frame k's in rows k * joint_count onwards (a None entry repeats the
        frame before's, the last block's at first), and pick the kernel variant the block needs."""
        frames = len(controls)
        if all(c is None for c in controls) and self._uniform_rows >= frames:
            return
        joint_count = self.joint_count
        rows = {name: np.empty((frames, joint_count), np.float32) for name in self._controls}
        current = self._current_controls
        for k, control in enumerate(controls):
            current = current if control is None else control
            for name, values in rows.items():
                values[k] = getattr(current, name)
        for name, staging in self._controls.items():
            staging.wait()
            staging.host_view[: frames * joint_count] = rows[name].ravel()
            staging.upload_prefix(frames * joint_count)
        uniform = all(np.array_equal(values, values[-1:].repeat(frames, 0)) for values in rows.values())
        self._current_controls = current
        self._uniform_rows = frames if uniform else 0
        # Use the kernel variant without per-vertex scale work when no frame's control asks for it (the
        # common case); a variant's extra factors are exactly 1 for frames that need none.
        scaled = int(self.settings.squash or bool(np.any(rows["thickness"] != 1.0)))
        bulged = int(bool(np.any((rows["bulge"] != 0.0) & (rows["bulge_width"] > 0.0))))
        if (self._options.scaled, self._options.bulged) != (scaled, bulged):
            self._options.scaled, self._options.bulged = scaled, bulged
            self._select_command()

    def _stage(self, joint_skel, controls):
        frames = len(joint_skel)
        self._joints_in.upload(joint_skel)
        self._upload_controls(controls)
        if frames != self._block_count:
            self._pose_joints.set_param_by_name("frame_count", frames)
            self._pose_bones.set_dim((frames, self._bone_count))
            self._block_count = frames
        self._pose_joints.set_param_by_name("coherent", int(self._coherent))
        self._pose_joints.launch()
        self._pose_bones.launch()
        self._coherent = True


class GroupBinding:
    """The bindings of a group's meshes concatenated, with the per-joint and per-bone values each mesh's
    own skeleton and binding give it, concatenated the same way: a mesh's joints and bones come after
    the meshes' before it and every index into them is offset (-1, none, stays -1). For one mesh, its
    own values."""

    def __init__(self, skeletons: list[Skeleton], bindings: list[AttachmentBinding], overrides: dict[str, float]):
        joints = MeshRanges([s.joint_count for s in skeletons])
        bone_rows = MeshRanges([b.bones.bone_count for b in bindings])
        columns: dict[str, list[np.ndarray]] = {}

        def add(**values):
            for name, value in values.items():
                columns.setdefault(name, []).append(np.asarray(value))

        for m, (skeleton, binding) in enumerate(zip(skeletons, bindings, strict=True)):
            bones = binding.bones
            influence = resolve_influence(skeleton, binding, overrides)
            rho_plus, rho_minus = bone_influence_fractions(bones, influence)
            add(joint_influence=influence, rho_plus=rho_plus, rho_minus=rho_minus,
                joint_parent=joints.offset(m, skeleton.joint_parent),
                joint_parent_bone=bone_rows.offset(m, joint_parent_bones(bones, skeleton)),
                joint_splits_twist=twist_split_joints(bones, skeleton),
                vertex_partner=bone_rows.offset(m, distal_partners(binding, skeleton)),
                bone_joint=joints.offset(m, bones.bone_joint), bone_child=joints.offset(m, bones.bone_child),
                bone_head=bones.bone_head, bone_tail=bones.bone_tail, bone_candidate=bones.bone_candidate,
                vertex_bone=bone_rows.offset(m, binding.vertex_bone), vertex_t=binding.vertex_t,
                vertex_offset=binding.vertex_offset)
        column = {name: np.concatenate(parts) for name, parts in columns.items()}
        self.joint_influence = column["joint_influence"]
        """(joint_count,) float64 influence lengths (:func:`resolve_influence`)."""
        self.rho_plus, self.rho_minus = column["rho_plus"], column["rho_minus"]
        """(bone_count,) float32 zone fractions (:func:`bone_influence_fractions`)."""
        self.joint_parent = column["joint_parent"].astype(np.int32)
        self.joint_parent_bone = column["joint_parent_bone"].astype(np.int32)
        self.joint_splits_twist = column["joint_splits_twist"].astype(np.int32)
        """(joint_count,) int32 each."""
        self.vertex_partner = column["vertex_partner"].astype(np.int32)
        """(vertex_count,) int32 distal partner bones."""
        bones = Bones(bone_joint=column["bone_joint"], bone_child=column["bone_child"], bone_head=column["bone_head"],
                      bone_tail=column["bone_tail"], bone_candidate=column["bone_candidate"],
                      bone_name=[name for b in bindings for name in b.bones.bone_name])
        self.binding = AttachmentBinding(bones=bones, vertex_bone=column["vertex_bone"], vertex_t=column["vertex_t"],
                                         vertex_offset=column["vertex_offset"], joint_influence=self.joint_influence)
        """Every mesh's binding and bones, one after another."""


def _check_settings(settings: AttachmentSettings) -> None:
    Smoothing.parse(settings.smoothing, "smoothing")
    Profile.parse(settings.profile, "profile")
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
