"""Closest projection (Toothman & Neff; METHOD.md section 5.1) and the bones vertices may bind to.

Owns: :func:`project_closest` (one kernel launch, ``kernels/binding/projection.py``), :func:`build_bones`
(joint pairs plus leaf extensions, rules in :mod:`warpdeform.rig`), :func:`bind_closest` (the ``closest``
mode), :func:`finish_binding` (the record with its default influences), :func:`driving_joints` and
:func:`driven_bones` (the candidate rule for partially weighted meshes).
Imports ``rig``, ``device``, ``types``, ``errors``, :mod:`warpdeform.binding.influence` and the kernels.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdeform.arrays import unique_sorted
from warpdeform.binding.influence import default_influence
from warpdeform.device import launch_range, resolve_device, to_device, to_host
from warpdeform.errors import InputError
from warpdeform.kernels.binding.projection import project_closest_bone_kernel
from warpdeform.rig import ZERO_LENGTH_TOLERANCE, joint_pair_bones, leaf_extension, rig_scale
from warpdeform.types import AttachmentBinding, Bones, Skeleton, SkinnedMesh

__all__ = [
    "bind_closest",
    "build_bones",
    "driven_bones",
    "driving_joints",
    "finish_binding",
    "project_closest",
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
    """Skeleton joints with a non-zero skin weight on ``mesh`` (None when the mesh has no influences); the
    bones at either end of one of them are the mesh's candidates (:func:`driven_bones`)."""
    if mesh.joint_indices.size == 0:
        return None
    used = mesh.joint_indices[mesh.joint_weights != 0.0]
    used = unique_sorted(used[(used >= 0) & (used < joint_count)])
    return used if len(used) else None


def driven_bones(bones: Bones, driving_joints: np.ndarray, joint_count: int) -> np.ndarray:
    """(bone_count,) bool: the bones the joints ``driving_joints`` (indices) let vertices bind to.

    A bone qualifies when either of its end joints carries skin weight (its driving joint p, or its distal
    joint c), so partial weight painting (a leg weighted only to its knee) keeps the bone that ends at the
    painted joint (the thigh). A mesh weighted to a single joint is a rigid prop: it binds only to that
    joint's own bones (those it drives, its leaf extension included), which move rigidly with it, and not
    to the bone ending at it (the neck, for a prop weighted to the head), whose vertices would follow the
    parent joint's rotation and blend across the joint. Either way a vertex binds only near the weighted
    joints: to a bone with a weighted joint at one of its ends.
    """
    joints = np.unique(np.asarray(driving_joints, dtype=np.int64))
    allowed = np.zeros(joint_count + 1, dtype=bool)  # index -1 (a leaf extension's missing child) reads the extra False
    allowed[joints] = True
    driven = allowed[bones.bone_joint]
    if len(joints) > 1:
        driven = driven | allowed[bones.bone_child]
    return driven


def build_bones(
    points_skel: np.ndarray,
    skeleton: Skeleton,
    *,
    driving_joints: np.ndarray | None = None,
    sees=None,
    crossings=None,
    device=None,
) -> tuple[Bones, float]:
    """The bones vertices may bind to: joint pairs and leaf extensions (rules in :mod:`warpdeform.rig`).

    Args:
        points_skel: bind-pose vertex positions in skeleton space, shape (vertex_count, 3); they size the
            leaf extensions.
        skeleton: the skeleton.
        driving_joints: indices of the joints that carry skin weight on these vertices (the bake passes
            :func:`driving_joints`): only bones with one of them at either end are candidates, and a mesh
            weighted to one joint binds only to that joint's own bones (:func:`driven_bones`); None allows
            every bone.
        sees: optional visibility test ``sees(origins (k, 3), vertices (k,)) -> (k,) bool``
            (:meth:`warpdeform.binding.Visibility.sees`); when given, only vertices that a leaf joint sees size its extension,
            so a hand hanging beside the hip does not aim its extension at the torso.
        crossings: optional ray test ``crossings(origins, directions, vertices, step) -> (count, first)``
            (:meth:`warpdeform.binding.Visibility.ray_crossings`); when given, a leaf extension whose tail
            would lie outside the mesh while its joint lies inside ends inside, short of where its axis
            leaves the surface (:func:`_tails_inside`).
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
    beyond = [order[bounds[0, k]:bounds[1, k]] for k in range(len(leaves))]
    leaf_tail = np.array([leaf_extension(skeleton, j, points[beyond[k]]) for k, j in enumerate(leaves)]).reshape(-1, 3)
    if crossings is not None and leaves:
        leaf_tail = _tails_inside(skeleton, leaves, leaf_tail, beyond, points, crossings, scale)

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
        bones.bone_candidate = bones.bone_candidate * driven_bones(bones, driving_joints, skeleton.joint_count).astype(np.int32)
    if not bones.bone_candidate.any():
        raise InputError(f"skeleton {skeleton.path}: no bone of positive length ends at a joint weighted on the mesh")
    return bones, tolerance


LEAF_INSIDE_MARGIN = 0.05
"""A leaf tail clamped inside the mesh ends this fraction of the joint's distance to the surface short of it."""


def _tails_inside(skeleton, leaves, leaf_tail, beyond, points, crossings, scale) -> np.ndarray:
    """Leaf tails moved back inside the mesh: a tail is sized by the farthest projection of the vertices
    beyond its joint, which on a slanted end (a foot's sole, a fingertip) lies beyond where the axis
    leaves the surface. Such a tail is outside the mesh, so the vertices there cannot see their own bone
    and the visibility test hands them to any bone they see through the air (the other foot's tail,
    2 units away on issue 9's body at 100 k vertices). Where the joint is inside its component (an odd
    number of crossings along the axis) and the axis leaves it before the tail, the tail moves to
    (1 - :data:`LEAF_INSIDE_MARGIN`) of the way to the exit. A joint outside the mesh (or an open mesh
    whose parity says so) keeps its tail."""
    origin = skeleton.joint_position[np.asarray(leaves)]
    axis = leaf_tail - origin
    reach = np.linalg.norm(axis, axis=1)
    rows = [k for k in range(len(leaves)) if reach[k] > 0.0 and len(beyond[k])]
    if not rows:
        return leaf_tail
    direction = axis[rows] / reach[rows, None]
    # The ray is cast against the component of the vertex farthest along the axis (the tail's own).
    farthest = [int(beyond[k][np.argmax((points[beyond[k]] - origin[k]) @ d)]) for k, d in zip(rows, direction, strict=True)]
    count, first = crossings(origin[rows], direction, farthest, 1e-6 * scale)
    tails = leaf_tail.copy()
    for row, k in enumerate(rows):
        if count[row] % 2 == 1 and 0.0 < first[row] < reach[k]:
            tails[k] = origin[k] + (1.0 - LEAF_INSIDE_MARGIN) * first[row] * direction[row]
    return tails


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
