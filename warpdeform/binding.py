"""Attachment binding: which bone each vertex hangs from, where (t) and with which scale vector (s).

``bind_closest`` is the closest-projection binding of Toothman & Neff (METHOD.md section 5.1) on the
bones of :mod:`warpdeform.rig` (joint pairs plus leaf extensions); the projection runs as a Warp kernel.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .device import launch_range, resolve_device, to_device
from .errors import InputError
from .kernels.binding import project_closest_bone_kernel
from .rig import ZERO_LENGTH_TOLERANCE, joint_pair_bones, leaf_extension, rig_scale
from .types import AttachmentBinding, Bones, Skeleton

__all__ = ["bind_closest", "project_closest"]


def project_closest(
    points: np.ndarray,
    bone_head: np.ndarray,
    bone_tail: np.ndarray,
    bone_candidate: np.ndarray,
    *,
    tie_tolerance: float,
    device=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest point of the candidate bones for every point (one kernel launch).

    Args:
        points: (vertex_count, 3) positions.
        bone_head, bone_tail: (bone_count, 3) segment ends, same space as ``points``.
        bone_candidate: (bone_count,) int, non-zero where a point may bind.
        tie_tolerance: distances closer than this count as ties (scene units).
        device: Warp device.

    Returns:
        vertex_bone (vertex_count,) int32 (-1 if no candidate), vertex_t (vertex_count,) float32 and
        vertex_offset s = v - a (vertex_count, 3) float32.
    """
    device = resolve_device(device)
    vertex_count = len(points)
    position = to_device(points, wp.vec3, device)
    head = to_device(bone_head, wp.vec3, device)
    tail = to_device(bone_tail, wp.vec3, device)
    candidate = to_device(np.asarray(bone_candidate, dtype=np.int32), wp.int32, device)
    vertex_bone = wp.empty(vertex_count, dtype=wp.int32, device=device)
    vertex_t = wp.empty(vertex_count, dtype=float, device=device)
    vertex_offset = wp.empty(vertex_count, dtype=wp.vec3, device=device)
    launch_range(
        project_closest_bone_kernel,
        vertex_count,
        inputs=[position, head, tail, candidate, float(tie_tolerance)],
        outputs=[vertex_bone, vertex_t, vertex_offset],
        device=device,
    )
    return vertex_bone.numpy(), vertex_t.numpy(), vertex_offset.numpy()


def bind_closest(
    points_skel: np.ndarray,
    skeleton: Skeleton,
    *,
    driving_joints: np.ndarray | None = None,
    device=None,
) -> AttachmentBinding:
    """Bind every vertex to its closest bone (Toothman & Neff's closest projection).

    Args:
        points_skel: bind-pose vertex positions in skeleton space, shape (vertex_count, 3).
        skeleton: the skeleton; bones come from its joints (rules in :mod:`warpdeform.rig`).
        driving_joints: indices of the joints allowed to drive these vertices (the bake passes the
            joints with a non-zero skin weight on the mesh, so a prop weighted to the head binds only to
            the head's bones); None allows every joint.
        device: Warp device for the projection kernel.

    Returns:
        The binding, with the bones it refers to, in skeleton space.

    Raises:
        InputError: the skeleton has no usable bone for these vertices.
    """
    points = np.asarray(points_skel, dtype=np.float64).reshape(-1, 3)
    scale = rig_scale(skeleton, points)
    tolerance = ZERO_LENGTH_TOLERANCE * scale
    pairs = joint_pair_bones(skeleton, scale=scale)
    leaves = [j for j, children in enumerate(skeleton.joint_children()) if not children]

    # Pass 1 (joint pairs only) finds the vertices beyond each leaf joint, which size its extension bone.
    beyond_leaf = np.full(len(points), -1, dtype=np.int64)
    if pairs.bone_candidate.any():
        pair_bone, pair_t, _ = project_closest(
            points, pairs.bone_head, pairs.bone_tail, pairs.bone_candidate, tie_tolerance=tolerance, device=device
        )
        at_tail = pair_t >= 1.0
        beyond_leaf[at_tail] = pairs.bone_child[pair_bone[at_tail]]
    elif leaves:
        roots = np.asarray(leaves)
        nearest = np.argmin(np.linalg.norm(points[:, None, :] - skeleton.joint_position[roots][None], axis=2), axis=1)
        beyond_leaf = roots[nearest]
    leaf_tail = np.array([leaf_extension(skeleton, j, points[beyond_leaf == j]) for j in leaves]).reshape(-1, 3)

    leaf_index = np.asarray(leaves, dtype=np.int32)
    bones = Bones(
        bone_joint=np.concatenate([pairs.bone_joint, leaf_index]).astype(np.int32),
        bone_child=np.concatenate([pairs.bone_child, np.full(len(leaves), -1, dtype=np.int32)]).astype(np.int32),
        bone_head=np.concatenate([pairs.bone_head, skeleton.joint_position[leaf_index]]).reshape(-1, 3),
        bone_tail=np.concatenate([pairs.bone_tail, leaf_tail]).reshape(-1, 3),
        bone_candidate=np.concatenate([pairs.bone_candidate, np.ones(len(leaves), dtype=np.int32)]).astype(np.int32),
        bone_name=pairs.bone_name + [f"{skeleton.joint_names[j]} (leaf)" for j in leaves],
    )
    if driving_joints is not None:
        allowed = np.zeros(skeleton.joint_count, dtype=bool)
        allowed[np.asarray(driving_joints, dtype=np.int64)] = True
        bones.bone_candidate = bones.bone_candidate * allowed[bones.bone_joint].astype(np.int32)
    if not bones.bone_candidate.any():
        raise InputError(f"skeleton {skeleton.path}: no bone of positive length is driven by the mesh's joints")

    vertex_bone, vertex_t, vertex_offset = project_closest(
        points, bones.bone_head, bones.bone_tail, bones.bone_candidate, tie_tolerance=tolerance, device=device
    )
    return AttachmentBinding(
        bones=bones,
        vertex_bone=vertex_bone.astype(np.int32),
        vertex_t=vertex_t.astype(np.float32),
        vertex_offset=vertex_offset.astype(np.float32),
    )
