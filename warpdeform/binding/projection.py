"""Attachment binding: which bone each vertex hangs from, where (t) and with which scale vector (s).

``bind_closest`` is the closest-projection binding of Toothman & Neff (METHOD.md section 5.1) on the
bones of :mod:`warpdeform.rig` (joint pairs plus leaf extensions); the projection runs as a Warp kernel.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdeform.device import launch_range, resolve_device, to_device, to_host
from warpdeform.errors import InputError
from warpdeform.kernels.binding.projection import project_closest_bone_kernel
from warpdeform.rig import ZERO_LENGTH_TOLERANCE, joint_pair_bones, leaf_extension, rig_scale
from warpdeform.types import AttachmentBinding, Bones, Skeleton, SkinnedMesh

__all__ = [
    "INFLUENCE_PER_RADIUS",
    "TWIST_SPLIT_MAX_ANGLE",
    "bind_closest",
    "build_bones",
    "default_influence",
    "distal_partners",
    "driving_joints",
    "finish_binding",
    "joint_parent_bones",
    "joint_radius",
    "project_closest",
    "twist_split_joints",
]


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
    return to_host(vertex_bone), to_host(vertex_t), to_host(vertex_offset)


def driving_joints(mesh: SkinnedMesh, joint_count: int) -> np.ndarray | None:
    """Skeleton joints with a non-zero skin weight on ``mesh`` (None when the mesh has no influences)."""
    if mesh.joint_indices.size == 0:
        return None
    used = mesh.joint_indices[mesh.joint_weights != 0.0]
    used = np.unique(used[(used >= 0) & (used < joint_count)])
    return used if len(used) else None


def build_bones(
    points_skel: np.ndarray,
    skeleton: Skeleton,
    *,
    driving_joints: np.ndarray | None = None,
    sees=None,
    device=None,
) -> tuple[Bones, float]:
    """The bones vertices may bind to: joint pairs and leaf extensions (rules in :mod:`warpdeform.rig`).

    Args:
        points_skel: bind-pose vertex positions in skeleton space, shape (vertex_count, 3); they size the
            leaf extensions.
        skeleton: the skeleton.
        driving_joints: indices of the joints allowed to drive these vertices (the bake passes the
            joints with a non-zero skin weight on the mesh, so a prop weighted to the head binds only to
            the head's bones); None allows every joint.
        sees: optional visibility test ``sees(origins (k, 3), vertices (k,)) -> (k,) bool`` (see
            :mod:`warpdeform.refine`); when given, only vertices that a leaf joint sees size its extension,
            so a hand hanging beside the hip does not aim its extension at the torso.
        device: Warp device for the projection kernel.

    Returns:
        (bones, tie tolerance in scene units).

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
        if sees is not None and at_tail.any():
            index = np.nonzero(at_tail)[0]
            hidden = ~np.asarray(sees(skeleton.joint_position[beyond_leaf[index]], index), bool)
            beyond_leaf[index[hidden]] = -1
    elif leaves:
        roots = np.asarray(leaves)
        nearest = np.argmin(np.linalg.norm(points[:, None, :] - skeleton.joint_position[roots][None], axis=2), axis=1)
        beyond_leaf = roots[nearest]
    # The points beyond each leaf, grouped with one sort instead of a mask per leaf.
    order = np.argsort(beyond_leaf, kind="stable")
    bounds = np.searchsorted(beyond_leaf[order], np.stack([leaves, np.asarray(leaves) + 1]) if leaves else np.zeros((2, 0)))
    leaf_tail = np.array([leaf_extension(skeleton, j, points[order[bounds[0, k]:bounds[1, k]]])
                          for k, j in enumerate(leaves)]).reshape(-1, 3)

    leaf_index = np.asarray(leaves, dtype=np.int32)
    bones = Bones(
        bone_joint=np.concatenate([pairs.bone_joint, leaf_index]).astype(np.int32),
        bone_child=np.concatenate([pairs.bone_child, np.full(len(leaves), -1, dtype=np.int32)]).astype(np.int32),
        bone_head=np.concatenate([pairs.bone_head, skeleton.joint_position[leaf_index]]).reshape(-1, 3),
        bone_tail=np.concatenate([pairs.bone_tail, leaf_tail]).reshape(-1, 3),
        # A leaf with nothing beyond it gets a zero-length extension: like any zero-length bone, no vertex binds to it.
        bone_candidate=np.concatenate([pairs.bone_candidate, (np.linalg.norm(
            leaf_tail - skeleton.joint_position[leaves], axis=1) > tolerance).astype(np.int32) if leaves else np.zeros(0, np.int32)]).astype(np.int32),
        bone_name=pairs.bone_name + [f"{skeleton.joint_names[j]} (leaf)" for j in leaves],
    )
    if driving_joints is not None:
        allowed = np.zeros(skeleton.joint_count, dtype=bool)
        allowed[np.asarray(driving_joints, dtype=np.int64)] = True
        bones.bone_candidate = bones.bone_candidate * allowed[bones.bone_joint].astype(np.int32)
    if not bones.bone_candidate.any():
        raise InputError(f"skeleton {skeleton.path}: no bone of positive length is driven by the mesh's joints")
    return bones, tolerance


def bind_closest(
    points_skel: np.ndarray,
    skeleton: Skeleton,
    *,
    driving_joints: np.ndarray | None = None,
    device=None,
) -> AttachmentBinding:
    """Bind every vertex to its closest bone (Toothman & Neff's closest projection, METHOD.md 5.1).

    Args: as :func:`build_bones`.

    Returns:
        The binding, with the bones it refers to and default influences, in skeleton space.
    """
    points = np.asarray(points_skel, dtype=np.float64).reshape(-1, 3)
    bones, tolerance = build_bones(points, skeleton, driving_joints=driving_joints, device=device)
    vertex_bone, vertex_t, vertex_offset = project_closest(
        points, bones.bone_head, bones.bone_tail, bones.bone_candidate, tie_tolerance=tolerance, device=device
    )
    return finish_binding(skeleton, bones, vertex_bone, vertex_t, vertex_offset)


def finish_binding(skeleton: Skeleton, bones: Bones, vertex_bone, vertex_t, vertex_offset) -> AttachmentBinding:
    """An AttachmentBinding with the default influences computed from it."""
    binding = AttachmentBinding(
        bones=bones,
        vertex_bone=np.asarray(vertex_bone).astype(np.int32),
        vertex_t=np.asarray(vertex_t).astype(np.float32),
        vertex_offset=np.asarray(vertex_offset).astype(np.float32),
    )
    binding.joint_influence = default_influence(binding, skeleton)
    return binding


def joint_parent_bones(bones: Bones, skeleton: Skeleton) -> np.ndarray:
    """Per joint, the candidate pair bone ending at it (its parent bone), or -1 (root, or zero length)."""
    parent_bone = np.full(skeleton.joint_count, -1, dtype=np.int32)
    for b in np.flatnonzero((bones.bone_child >= 0) & (bones.bone_candidate != 0)):
        parent_bone[bones.bone_child[b]] = b
    return parent_bone


TWIST_SPLIT_MAX_ANGLE = 45.0
"""Degrees: a joint's twist is spread along its parent bone only when one of its own bones continues
the parent bone within this angle at rest (a forearm into the hand, a thigh into the shin), or when it
has none."""


def twist_split_joints(bones: Bones, skeleton: Skeleton) -> np.ndarray:
    """Per joint, whether its twist about the parent bone is spread along that bone (METHOD.md 3.4's
    forearm-style twist), (joint_count,) bool.

    The swing/twist split measures twist about the parent bone's axis, which is the child's own twist
    only when the child continues along that axis. Where the child leaves at an angle (a clavicle into
    an A-pose arm, a pelvis → hip connector into the thigh), a plain swing of the child (flexing the arm
    forward) has a large component about the parent's axis, and spreading it would twist the parent's
    vertices (the torso's top, the pelvis): so a joint with a parent bone splits unless it has bones of
    its own and none of them is within :data:`TWIST_SPLIT_MAX_ANGLE` of the parent bone. A joint with no
    bone of its own (nothing of this mesh beyond it: a sleeve's wrist) splits, as a forearm should.
    """
    parent_bone = joint_parent_bones(bones, skeleton)
    axis = bones.bone_tail - bones.bone_head
    length = np.linalg.norm(axis, axis=1)
    unit = np.divide(axis, length[:, None], out=np.zeros_like(axis), where=length[:, None] > 0)
    threshold = np.cos(np.radians(TWIST_SPLIT_MAX_ANGLE))
    splits = np.zeros(skeleton.joint_count, bool)
    for j in np.flatnonzero(parent_bone >= 0):
        own = (bones.bone_joint == j) & (bones.bone_candidate != 0) & (length > 0)
        splits[j] = bool(not own.any() or (unit[own] @ unit[parent_bone[j]]).max() >= threshold)
    return splits


INFLUENCE_PER_RADIUS = 1.5
"""Default influence length in limb radii (METHOD.md 3.3: L >= r theta / 2 avoids inner folds to ~170 deg)."""


def default_influence(binding: AttachmentBinding, skeleton: Skeleton) -> np.ndarray:
    """Default influence length per joint: L_j = 1.5 r_j, r_j the local limb radius (:func:`joint_radius`).

    A joint with no vertex nearby gets a quarter of its mean adjacent bone length.

    Returns:
        (joint_count,) float64, scene units.
    """
    radius, fallback = _joint_radius(binding, skeleton)
    return np.where(radius > 0, INFLUENCE_PER_RADIUS * radius, fallback)


def joint_radius(binding: AttachmentBinding, skeleton: Skeleton) -> np.ndarray:
    """Local limb radius r_j per joint (0 where no vertex is near the joint), scene units.

    r_j is the median rest distance |s| of the vertices attached within 0.5 r_j of joint j on its
    adjacent bones, found by fixed-point iteration from a window of a quarter of the longest adjacent
    bone (METHOD.md 3.3).
    """
    return _joint_radius(binding, skeleton)[0]


def _median(values: np.ndarray) -> float:
    """np.median of a 1-D array by one partition (no NaN checks: 2-4x faster on the per-joint windows)."""
    n = len(values)
    half = n // 2
    if n % 2:
        return float(np.partition(values, half)[half])
    part = np.partition(values, [half - 1, half])
    return 0.5 * float(part[half - 1] + part[half])


def _joint_radius(binding: AttachmentBinding, skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    bones = binding.bones
    bone_length = bones.bone_length  # a property: computed once here
    length = bone_length[binding.vertex_bone]
    l0 = np.linalg.norm(binding.vertex_offset.astype(np.float64), axis=1)
    t = binding.vertex_t.astype(np.float64)
    from_head = t * length
    from_tail = (1.0 - t) * length
    order = np.argsort(binding.vertex_bone, kind="stable")
    starts = np.searchsorted(binding.vertex_bone[order], np.arange(bones.bone_count + 1))
    members = [order[starts[b]:starts[b + 1]] for b in range(bones.bone_count)]
    parent_bone = joint_parent_bones(bones, skeleton)
    radii = np.zeros(skeleton.joint_count)
    fallback = np.zeros(skeleton.joint_count)
    for j in range(skeleton.joint_count):
        outgoing = [b for b in np.flatnonzero(bones.bone_joint == j) if bones.bone_candidate[b]]
        incoming = [parent_bone[j]] if parent_bone[j] >= 0 else []
        lengths = [bone_length[b] for b in outgoing + incoming]
        if not lengths:
            continue
        distance = np.concatenate([from_head[members[b]] for b in outgoing] + [from_tail[members[b]] for b in incoming])
        radius = np.concatenate([l0[members[b]] for b in outgoing] + [l0[members[b]] for b in incoming])
        fallback[j] = 0.25 * float(np.mean(lengths))
        window = 0.25 * max(lengths)
        for _ in range(4):
            near = radius[distance <= window]
            if len(near) == 0:
                break
            radii[j] = _median(near)
            window = 0.5 * radii[j]
    return radii, fallback


def distal_partners(binding: AttachmentBinding, skeleton: Skeleton) -> np.ndarray:
    """Per vertex, the bone leaving its bone's distal joint c that is nearest to the rest vertex (-1 if none).

    This is the partner the joint's smoothing, length adjustment and crease pair it with on the parent
    side of c (a branching joint has several child bones to choose from).
    """
    bones = binding.bones
    child = bones.bone_child[binding.vertex_bone]
    partner = np.full(binding.vertex_count, -1, dtype=np.int32)
    rest = bones.bone_head[binding.vertex_bone] + binding.vertex_t[:, None] * (
        bones.bone_tail[binding.vertex_bone] - bones.bone_head[binding.vertex_bone]
    ) + binding.vertex_offset
    for c in np.unique(child[child >= 0]):
        leaving = [b for b in np.flatnonzero(bones.bone_joint == c) if bones.bone_candidate[b] or bones.bone_child[b] < 0]
        if not leaving:
            continue
        vertices = np.flatnonzero(child == c)
        if len(leaving) == 1:
            partner[vertices] = leaving[0]
            continue
        best = np.full(len(vertices), np.inf)
        for b in leaving:
            head, tail = bones.bone_head[b], bones.bone_tail[b]
            axis = tail - head
            length_sq = axis @ axis
            s = np.zeros(len(vertices)) if length_sq == 0 else np.clip((rest[vertices] - head) @ axis / length_sq, 0, 1)
            distance = np.linalg.norm(rest[vertices] - (head + s[:, None] * axis), axis=1)
            closer = distance < best
            partner[vertices[closer]] = b
            best[closer] = distance[closer]
    return partner
