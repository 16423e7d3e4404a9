"""Limb-level binding robustness under pose (issue 9): on a rig whose every vertex's limb is known by
construction (:class:`warpdeform.rigs.LabelledRig`), rotating some limbs at their root joints must move
nothing of the other limbs and move each rotated limb rigidly with its bone, away from the joints' blend
margins, without tearing the mesh.

The blend margins are the smoothing zones (:func:`warpdeform.quality.smoothing_zone_mask`) of the vertices
attached where they belong: each labelled vertex projected onto the nearest bone of its own limb, with the
deformer's influence lengths. They do not depend on the binding under test, so a vertex the binding puts
on the wrong limb near a joint is still measured.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from warpdeform.quality.zones import smoothing_zone_mask
from warpdeform.rigs.shapes import rotation_matrix
from warpdeform.types import AttachmentBinding, Skeleton

__all__ = ["LimbMotion", "limb_bones", "limb_motion", "limb_pose", "limb_roots"]

RIGID_EPSILON = 1e-9
"""A limb whose root joint's skinning transform differs from the identity by more than this moved."""


@dataclass
class LimbMotion:
    """How a pose moved the limbs of a labelled rig (lengths relative to the body's height)."""

    moved_limbs: list[int]
    height: float
    other_moved_max: float
    """Largest displacement of a vertex of a limb that was not moved, outside the moved joints' margins."""
    other_moved_count: int
    """Such vertices that moved by more than the tolerance."""
    left_behind_max: float
    """Largest distance of a moved limb's vertex, outside the margins, from its rest position carried
    rigidly by the limb's root joint."""
    left_behind_count: int
    worst_stretch: float
    """Largest posed / rest edge length over the whole mesh."""
    misbound: float
    """Fraction of the labelled vertices outside every limb root's margin bound to another limb's bones."""
    tolerance: float
    """The displacement counted, relative to the height."""
    margin: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, bool))
    """(n,) bool: the moved joints' blend margins."""
    posed: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    """(n, 3) float64: the deformed points measured."""


def limb_roots(rig) -> np.ndarray:
    """The root joint of each limb: its first joint whose parent is on another limb (or is none), (limbs,)."""
    roots = np.full(len(rig.limb_names), -1)
    for j, p in enumerate(rig.joint_parent):
        limb = rig.joint_limb[j]
        if roots[limb] < 0 and (p < 0 or rig.joint_limb[p] != limb):
            roots[limb] = j
    return roots


def limb_bones(rig, bones) -> tuple[np.ndarray, np.ndarray]:
    """Each labelled vertex projected onto the nearest bone of its own limb (a bone's limb is its driving
    joint's), every bone of non-zero length counting whether a candidate or not.

    Returns:
        ``(bone (n,) int, t (n,) float64)``; bone -1 and t 0 for unlabelled vertices.
    """
    points = np.asarray(rig.points, np.float64)
    head, tail = bones.bone_head, bones.bone_tail
    axis = tail - head
    length2 = np.einsum("ij,ij->i", axis, axis)
    usable = length2 > 0
    t = np.clip(np.einsum("nbj,bj->nb", points[:, None, :] - head[None], axis) / np.where(usable, length2, 1.0), 0.0, 1.0)
    distance = np.linalg.norm(points[:, None, :] - (head[None] + t[..., None] * axis[None]), axis=2)
    bone_limb = np.asarray(rig.joint_limb)[bones.bone_joint]
    own = (bone_limb[None, :] == np.asarray(rig.vertex_limb)[:, None]) & usable[None, :]
    distance = np.where(own, distance, np.inf)
    best = np.argmin(distance, axis=1)
    labelled = own.any(axis=1)
    rows = np.arange(len(points))
    return np.where(labelled, best, -1), np.where(labelled, t[rows, best], 0.0)


def limb_pose(skeleton: Skeleton, rotations: dict) -> np.ndarray:
    """Joint-to-skeleton transforms (joint_count, 4, 4) with ``rotations`` {joint: (axis, radians)} applied
    to the joints' local frames (right-handed, row vectors; the joints' children follow)."""
    bind, parents = skeleton.joint_bind, skeleton.joint_parent
    posed = np.empty_like(bind)
    for j, p in enumerate(parents):
        local = bind[j] if p < 0 else bind[j] @ np.linalg.inv(bind[p])
        if j in rotations:
            rotation = rotation_matrix(*rotations[j])
            local = rotation @ local
        posed[j] = local if p < 0 else local @ posed[p]
    return posed


def limb_motion(rig, binding: AttachmentBinding, pose: np.ndarray, *, height: float | None = None,
                tolerance: float = 1e-3, settings=None, device="cpu") -> LimbMotion:
    """Deform ``rig`` with ``binding`` at ``pose`` (:class:`warpdeform.deform.AttachmentDeformer`) and
    measure what moved against the rig's limb labels.

    Args:
        rig: a :class:`warpdeform.rigs.LabelledRig` (its skeleton must be the one ``binding`` was bound to).
        binding: the binding under test.
        pose: joint-to-skeleton transforms (joint_count, 4, 4), rotating some limbs at their root joints
            (:func:`limb_pose`); rotations inside a limb count as that limb's vertices left behind.
        height: the body's height; default ``rig.height`` if it has one, else its rest points' y extent.
        tolerance: the displacement the counts count, relative to the height (the issue's 1e-3).
        settings: optional :class:`warpdeform.types.AttachmentSettings`.
        device: Warp device of the deformer.
    """
    from warpdeform.deform import AttachmentDeformer

    skeleton = rig.skeleton()
    pose = np.asarray(pose, np.float64)
    deformer = AttachmentDeformer(skeleton, binding, settings=settings, device=device)
    deformer.deform(pose)
    posed = deformer.download().astype(np.float64)
    rest = np.asarray(rig.points, np.float64)
    if height is None:
        height = float(getattr(rig, "height", 0.0) or np.ptp(rest[:, 1]))
    limb = np.asarray(rig.vertex_limb)
    roots = limb_roots(rig)
    skinning = np.einsum("jab,jbc->jac", np.linalg.inv(skeleton.joint_bind), pose)
    moved = [k for k, r in enumerate(roots) if r >= 0 and np.abs(skinning[r] - np.eye(4)).max() > RIGID_EPSILON]

    bone, t = limb_bones(rig, binding.bones)
    truth = replace(binding, vertex_bone=np.maximum(bone, 0), vertex_t=t, joint_influence=deformer.joint_influence)
    labelled = bone >= 0
    margin = smoothing_zone_mask(truth, [roots[k] for k in moved]) & labelled
    displacement = np.linalg.norm(posed - rest, axis=1)
    still = labelled & ~np.isin(limb, moved) & ~margin
    other = displacement[still]
    behind = np.zeros(0)
    homogeneous = np.concatenate([rest, np.ones((len(rest), 1))], axis=1)
    for k in moved:
        members = (limb == k) & ~margin
        rigid = homogeneous[members] @ skinning[roots[k]]
        behind = np.concatenate([behind, np.linalg.norm(posed[members] - rigid[:, :3], axis=1)])

    tris = np.asarray(rig.triangles, np.int64)
    edges = np.unique(np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1), axis=0)
    rest_length = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    posed_length = np.linalg.norm(posed[edges[:, 0]] - posed[edges[:, 1]], axis=1)
    keep = rest_length > 0
    stretch = float((posed_length[keep] / rest_length[keep]).max()) if keep.any() else 1.0

    every_root = smoothing_zone_mask(truth, [r for r in roots if r >= 0 and skeleton.joint_parent[r] >= 0])
    outside = labelled & ~every_root
    bound_limb = np.asarray(rig.joint_limb)[binding.bones.bone_joint[binding.vertex_bone]]
    misbound = float((bound_limb[outside] != limb[outside]).sum() / max(int(outside.sum()), 1))
    cut = tolerance * height
    return LimbMotion(
        moved_limbs=moved, height=height,
        other_moved_max=float(other.max() / height) if len(other) else 0.0, other_moved_count=int((other > cut).sum()),
        left_behind_max=float(behind.max() / height) if len(behind) else 0.0, left_behind_count=int((behind > cut).sum()),
        worst_stretch=stretch, misbound=misbound, tolerance=tolerance, margin=margin, posed=posed,
    )
