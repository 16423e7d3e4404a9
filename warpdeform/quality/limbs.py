"""Limb-level binding robustness under pose (issue 9): on a rig whose every vertex's limb is known by
construction (:class:`warpdeform.rigs.LabelledRig`), rotating some limbs at their root joints must move
nothing of the other limbs and move each rotated limb rigidly with its bone, away from the joints' blend
margins, without tearing the mesh.

The blend margins are the smoothing zones (:func:`warpdeform.quality.smoothing_zone_mask`) of the vertices
attached where they belong: each labelled vertex projected onto the nearest bone of its own limb, with the
deformer's influence lengths. They do not depend on the binding under test, so a vertex the binding puts
on the wrong limb near a joint is still measured.

The three criteria can contradict each other: where a still vertex and a rigidly moved one lie close
together over the surface, every path between them must stretch. :func:`stretch_lower_bound` measures
how much at least, for any deformation (``LimbMotion.stretch_floor``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from warpdeform.binding import mesh_edges, smoothing_zone_mask
from warpdeform.rigs.shapes import rotation_matrix
from warpdeform.types import AttachmentBinding, AttachmentSettings, Skeleton

__all__ = ["LimbMotion", "StretchBound", "limb_bones", "limb_motion", "limb_pose", "limb_roots", "limb_stretch_bound",
           "stretch_lower_bound", "worst_edge_stretch"]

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
    stretch_floor: float
    """The least worst edge stretch any deformation meeting both motion tolerances can have at this pose
    (:func:`limb_stretch_bound`; 1 when they force none)."""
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


def worst_edge_stretch(rest: np.ndarray, posed: np.ndarray, edges: np.ndarray, *, scale: float = 1.0,
                       min_fraction: float = 0.0) -> float:
    """The largest posed / rest length over ``edges`` ((e, 2) vertex indices), the posed lengths divided
    by ``scale`` (a mesh frame's uniform scale); edges no longer than ``min_fraction`` of the longest
    rest edge (zero-length ones always) are left out. 1.0 when none is left."""
    rest = np.asarray(rest, np.float64)
    posed = np.asarray(posed, np.float64)
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    rest_length = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    keep = rest_length > (min_fraction * rest_length.max() if len(rest_length) else 0.0)
    keep &= rest_length > 0
    if not keep.any():
        return 1.0
    posed_length = np.linalg.norm(posed[edges[keep, 0]] - posed[edges[keep, 1]], axis=1)
    return float((posed_length / (rest_length[keep] * scale)).max())


def limb_motion(rig, binding: AttachmentBinding, pose: np.ndarray, *, height: float | None = None,
                tolerance: float = 1e-3, settings=None, device="cpu", posed: np.ndarray | None = None) -> LimbMotion:
    """Deform ``rig`` with ``binding`` at ``pose`` (:class:`warpdeform.deform.AttachmentDeformer`) and
    measure what moved against the rig's limb labels (or measure ``posed``, points some other deformer
    gave at that pose).

    Args:
        rig: a :class:`warpdeform.rigs.LabelledRig` (its skeleton must be the one ``binding`` was bound to).
        binding: the binding under test.
        pose: joint-to-skeleton transforms (joint_count, 4, 4), rotating some limbs at their root joints
            (:func:`limb_pose`); rotations inside a limb count as that limb's vertices left behind.
        height: the body's height; default ``rig.height`` if it has one, else its rest points' y extent.
        tolerance: the displacement the counts count, relative to the height (the issue's 1e-3).
        settings: optional :class:`warpdeform.types.AttachmentSettings`.
        device: Warp device of the deformer.
        posed: optional (n, 3) points to measure instead of the attachment deformer's (the margins still
            use the influence lengths ``settings`` gives that deformer).
    """
    from warpdeform.deform import AttachmentDeformer
    from warpdeform.deform.attach import resolve_influence

    skeleton = rig.skeleton()
    pose = np.asarray(pose, np.float64)
    if posed is None:
        deformer = AttachmentDeformer(skeleton, binding, settings=settings, device=device)
        deformer.deform(pose)
        posed = deformer.download()
        influence = deformer.joint_influence
    else:
        influence = resolve_influence(skeleton, binding, (settings or AttachmentSettings()).influence)
    posed = np.asarray(posed, np.float64)
    if posed.shape != (len(rig.points), 3):
        raise ValueError(f"posed: expected ({len(rig.points)}, 3) points, got {posed.shape}")
    rest = np.asarray(rig.points, np.float64)
    if height is None:
        height = float(getattr(rig, "height", 0.0) or np.ptp(rest[:, 1]))
    limb = np.asarray(rig.vertex_limb)
    roots = limb_roots(rig)
    skinning, moved = _moved_limbs(skeleton, roots, pose)

    truth, labelled = _truth_binding(rig, binding, influence)
    margin = smoothing_zone_mask(truth, [roots[k] for k in moved]) & labelled
    groups = _motion_groups(rig, rest, roots, skinning, moved, margin, labelled)
    floor = stretch_lower_bound(rest, rig.triangles, groups, tolerance * height)
    displacement = posed - rest
    still, _ = groups[0]
    other = np.linalg.norm(displacement[still], axis=1)
    behind = np.concatenate([np.zeros(0)] + [np.linalg.norm(displacement[ids] - target, axis=1) for ids, target in groups[1:]])

    stretch = worst_edge_stretch(rest, posed, mesh_edges(rig.triangles))

    every_root = smoothing_zone_mask(truth, [r for r in roots if r >= 0 and skeleton.joint_parent[r] >= 0])
    outside = labelled & ~every_root
    bound_limb = np.asarray(rig.joint_limb)[binding.bones.bone_joint[binding.vertex_bone]]
    misbound = float((bound_limb[outside] != limb[outside]).sum() / max(int(outside.sum()), 1))
    cut = tolerance * height
    return LimbMotion(
        moved_limbs=moved, height=height,
        other_moved_max=float(other.max() / height) if len(other) else 0.0, other_moved_count=int((other > cut).sum()),
        left_behind_max=float(behind.max() / height) if len(behind) else 0.0, left_behind_count=int((behind > cut).sum()),
        worst_stretch=stretch, stretch_floor=floor.stretch, misbound=misbound, tolerance=tolerance, margin=margin, posed=posed,
    )


def _moved_limbs(skeleton: Skeleton, roots: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """The joints' skinning transforms (joint_count, 4, 4) at ``pose`` and the limbs whose root moved."""
    skinning = np.einsum("jab,jbc->jac", np.linalg.inv(skeleton.joint_bind), pose)
    moved = [k for k, r in enumerate(roots) if r >= 0 and np.abs(skinning[r] - np.eye(4)).max() > RIGID_EPSILON]
    return skinning, moved


def _truth_binding(rig, binding: AttachmentBinding, joint_influence: np.ndarray) -> tuple[AttachmentBinding, np.ndarray]:
    """``binding`` with each labelled vertex attached where it belongs (:func:`limb_bones`; see the
    module's docstring), whose smoothing zones are the blend margins, and which vertices are labelled
    ((n,) bool)."""
    bone, t = limb_bones(rig, binding.bones)
    truth = replace(binding, vertex_bone=np.maximum(bone, 0), vertex_t=t, joint_influence=joint_influence)
    return truth, bone >= 0


@dataclass
class StretchBound:
    """What the motion tolerances alone force on the worst edge stretch (:func:`stretch_lower_bound`)."""

    stretch: float
    """No deformation within the tolerances stretches every edge less than this (>= 1)."""
    gradient: float
    """Largest (displacement difference - 2 tolerance) / surface distance over the pairs measured."""
    vertex: int
    """The constrained vertex of the pair that gives ``gradient`` (-1 when nothing is constrained)."""
    source: int
    """The other vertex of that pair, nearest to ``vertex`` over the surface among its group."""
    distance: float
    """Their distance over the mesh's edges."""


def stretch_lower_bound(points, triangles, groups, tolerance: float) -> StretchBound:
    """A lower bound on the worst edge stretch (posed / rest length) of any deformation that moves each
    constrained vertex to within ``tolerance`` of its target.

    Why it holds: take constrained vertices i and j and the shortest path between them along the mesh's
    edges, of length D. Their displacements differ by at least |u*_i - u*_j| - 2 tolerance, so some edge e
    of the path changes its vector by at least that times |e| / D, and its posed length is at least that
    change less |e|: its stretch is at least (|u*_i - u*_j| - 2 tolerance) / D - 1. Every pair gives a
    valid bound; this measures each vertex against the nearest vertex of every other group (exact for a
    group whose targets are all equal, such as vertices that must stay still).

    Args:
        points: (n, 3) rest positions.
        triangles: (m, 3) vertex indices.
        groups: sequence of ``(vertex_ids (k,) int, target_displacement (k, 3))``; vertices of one group are
            compared only with the other groups' vertices.
        tolerance: how far each constrained vertex may miss its target (length).

    Raises:
        ValueError: a group's displacements do not match its vertices, a vertex id is out of range, or a
            vertex is in two groups.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    points = np.asarray(points, np.float64)
    edges = mesh_edges(triangles)
    length = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
    n = len(points)
    graph = coo_matrix((np.r_[length, length], (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
                       shape=(n, n)).tocsr()
    target = np.full((n, 3), np.nan)
    owner = np.full(n, -1)
    for g, (ids, displacement) in enumerate(groups):
        ids, displacement = np.asarray(ids, np.int64).reshape(-1), np.asarray(displacement, np.float64)
        if displacement.shape != (len(ids), 3):
            raise ValueError(f"group {g}: {len(ids)} vertices but displacements of shape {displacement.shape}")
        if len(ids) and (ids.min() < 0 or ids.max() >= n):
            raise ValueError(f"group {g}: vertex ids must lie in [0, {n}), got {ids.min()}..{ids.max()}")
        if np.any(owner[ids] >= 0):
            raise ValueError(f"group {g}: vertex {int(ids[owner[ids] >= 0][0])} is already in group {int(owner[ids][owner[ids] >= 0][0])}")
        owner[ids] = g
        target[ids] = displacement
    best = StretchBound(1.0, 0.0, -1, -1, 0.0)
    for g, (sources, _) in enumerate(groups):
        sources = np.asarray(sources, np.int64)
        others = np.concatenate([np.asarray(ids, np.int64) for h, (ids, _) in enumerate(groups) if h != g] or [np.zeros(0, np.int64)])
        if len(sources) == 0 or len(others) == 0:
            continue
        distance, _, nearest = dijkstra(graph, directed=False, indices=sources, min_only=True, return_predecessors=True)
        reached = others[np.isfinite(distance[others]) & (distance[others] > 0)]
        if len(reached) == 0:
            continue
        gap = np.linalg.norm(target[reached] - target[nearest[reached]], axis=1) - 2.0 * tolerance
        gradient = gap / distance[reached]
        k = int(np.argmax(gradient))
        if gradient[k] > best.gradient:
            best = StretchBound(max(1.0, float(gradient[k]) - 1.0), float(gradient[k]), int(reached[k]),
                                int(nearest[reached[k]]), float(distance[reached[k]]))
    return best


def limb_stretch_bound(rig, binding: AttachmentBinding, pose: np.ndarray, *, height: float | None = None,
                       tolerance: float = 1e-3, settings: AttachmentSettings | None = None) -> StretchBound:
    """:func:`stretch_lower_bound` for :func:`limb_motion`'s tolerances: the other limbs' vertices outside
    the moved joints' margins stay within ``tolerance`` x height of rest, each moved limb's within it of
    its root joint's rigid motion; unlabelled vertices and the margins are free. A bound above the issue's
    3x says that no deformer (and no binding) meets all three of the issue's criteria at that pose.

    Args: as :func:`limb_motion` (``settings`` for the influence lengths the margins use).
    """
    from warpdeform.deform.attach import resolve_influence

    skeleton = rig.skeleton()
    pose = np.asarray(pose, np.float64)
    rest = np.asarray(rig.points, np.float64)
    if height is None:
        height = float(getattr(rig, "height", 0.0) or np.ptp(rest[:, 1]))
    influence = resolve_influence(skeleton, binding, (settings or AttachmentSettings()).influence)
    roots = limb_roots(rig)
    skinning, moved = _moved_limbs(skeleton, roots, pose)
    truth, labelled = _truth_binding(rig, binding, influence)
    margin = smoothing_zone_mask(truth, [roots[k] for k in moved]) & labelled
    groups = _motion_groups(rig, rest, roots, skinning, moved, margin, labelled)
    return stretch_lower_bound(rest, rig.triangles, groups, tolerance * height)


def _motion_groups(rig, rest, roots, skinning, moved, margin, labelled) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`stretch_lower_bound`'s groups for :func:`limb_motion`'s tolerances: the other limbs' vertices
    outside the margins (target: no motion), then each moved limb's (target: its root joint's rigid motion)."""
    limb = np.asarray(rig.vertex_limb)
    still = np.nonzero(labelled & ~np.isin(limb, moved) & ~margin)[0]
    groups = [(still, np.zeros((len(still), 3)))]
    homogeneous = np.concatenate([rest, np.ones((len(rest), 1))], axis=1)
    for k in moved:
        members = np.nonzero((limb == k) & ~margin)[0]
        groups.append((members, (homogeneous[members] @ skinning[roots[k]])[:, :3] - rest[members]))
    return groups
