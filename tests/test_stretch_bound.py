"""The stretch floor (warpdeform.quality.stretch_lower_bound): the least worst edge stretch that any
deformation must have to keep constrained vertices within a tolerance of their targets, checked against
a brute-force all-pairs reference on small grids and against real deformations on issue 9's bodies."""

from __future__ import annotations

import numpy as np
import pytest
from tolerances import EXACT, KERNEL_ATOL

from warpdeform.binding import bind
from warpdeform.quality import limb_motion, limb_pose, limb_stretch_bound, stretch_lower_bound
from warpdeform.rigs import random_body
from warpdeform.rigs.shapes import rotation_matrix


def _grid(columns, rows, spacing=0.1, seed=None):
    """A flat triangulated grid (columns x rows vertices), optionally jittered."""
    x, y = np.meshgrid(np.arange(columns) * spacing, np.arange(rows) * spacing, indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    if seed is not None:
        points[:, :2] += np.random.default_rng(seed).uniform(-0.3, 0.3, (len(points), 2)) * spacing
    index = np.arange(columns * rows).reshape(columns, rows)
    a, b, c, d = index[:-1, :-1].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    return points, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def _brute_force(points, triangles, groups, tolerance):
    """Every pair of vertices of different groups, over Floyd-Warshall edge-path distances."""
    n = len(points)
    distance = np.full((n, n), np.inf)
    np.fill_diagonal(distance, 0.0)
    for tri in triangles:
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            distance[a, b] = distance[b, a] = np.linalg.norm(points[a] - points[b])
    for k in range(n):
        distance = np.minimum(distance, distance[:, k:k + 1] + distance[k:k + 1, :])
    best = 0.0
    for g, (ids_g, target_g) in enumerate(groups):
        for h, (ids_h, target_h) in enumerate(groups):
            if g == h:
                continue
            for i, ti in zip(ids_g, target_g, strict=True):
                for j, tj in zip(ids_h, target_h, strict=True):
                    best = max(best, (np.linalg.norm(ti - tj) - 2 * tolerance) / distance[i, j])
    return best


@pytest.mark.parametrize("seed", [None, 1, 2])
def test_uniform_groups_match_all_pairs(seed):
    """Verify that for groups whose targets are all equal (a still end and a translated end of a strip)
    the bound equals the all-pairs reference: the nearest vertex of the other group is the worst pair."""
    points, triangles = _grid(8, 4, seed=seed)
    still = np.arange(0, 4)
    moved = np.arange(28, 32)
    groups = [(still, np.zeros((4, 3))), (moved, np.tile([0.0, 0.0, 1.5], (4, 1)))]
    bound = stretch_lower_bound(points, triangles, groups, 0.01)
    reference = _brute_force(points, triangles, groups, 0.01)
    np.testing.assert_allclose(bound.gradient, reference, rtol=EXACT, atol=KERNEL_ATOL)
    assert bound.stretch == pytest.approx(max(1.0, reference - 1.0), abs=KERNEL_ATOL)
    assert bound.vertex in moved or bound.vertex in still


def test_rotated_group_is_a_valid_bound():
    """Verify that with a rotated group (targets that differ within it) the bound never exceeds the
    all-pairs reference (it measures a subset of the pairs) and is reached by an actual deformation: the
    rigid rotation of the far end, blended linearly along the strip, stretches an edge at least that much."""
    points, triangles = _grid(6, 3, seed=3)
    still = np.arange(0, 3)
    moved = np.arange(12, 18)
    rotation = rotation_matrix([0, 1, 0], np.radians(70))[:3, :3]
    pivot = np.array([-1.0, 0.1, 0.0])
    target = (points[moved] - pivot) @ rotation + pivot - points[moved]
    groups = [(still, np.zeros((3, 3))), (moved, target)]
    bound = stretch_lower_bound(points, triangles, groups, 0.0)
    assert bound.gradient <= _brute_force(points, triangles, groups, 0.0) + KERNEL_ATOL
    assert bound.stretch > 2.0
    # A deformation meeting both targets exactly: blend from still (x <= x_still) to rotated (x >= x_moved).
    x = points[:, 0]
    weight = np.clip((x - x[still].max()) / (x[moved].min() - x[still].max()), 0.0, 1.0)[:, None]
    posed = points + weight * ((points - pivot) @ rotation + pivot - points)
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    stretch = np.linalg.norm(posed[edges[:, 0]] - posed[edges[:, 1]], axis=1) / np.linalg.norm(
        points[edges[:, 0]] - points[edges[:, 1]], axis=1)
    assert stretch.max() >= bound.stretch


def test_tolerance_and_free_vertices_lower_the_bound():
    """Verify the bound falls as the tolerance grows (slack at both ends) and reaches 1 (no stretch forced)
    once the tolerance covers the whole displacement, and that a group with no vertices forces nothing."""
    points, triangles = _grid(6, 3)
    groups = [(np.arange(3), np.zeros((3, 3))), (np.arange(15, 18), np.tile([0.0, 0.0, 2.0], (3, 1)))]
    strict, loose = (stretch_lower_bound(points, triangles, groups, t) for t in (0.0, 0.5))
    assert loose.gradient < strict.gradient
    assert stretch_lower_bound(points, triangles, groups, 1.0).stretch == 1.0
    assert stretch_lower_bound(points, triangles, [groups[0], (np.zeros(0, int), np.zeros((0, 3)))], 0.0).vertex == -1


def test_floor_never_exceeds_a_deformation_meeting_the_tolerances():
    """Verify on bodies of issue 9's family (the tests' grid) that wherever the default binding's
    deformation meets both motion tolerances, its worst stretch is at least the floor (a bound that held
    less would be wrong), and that limb_motion's floor is limb_stretch_bound's."""
    checked = 0
    for seed in (0, 4, 7):
        rig = random_body(seed, 0.08)
        skeleton = rig.skeleton()
        binding = bind(rig.points, rig.triangles, skeleton, driving_joints=rig.driving_joints("bone"), device="cpu")
        for rotations in ({rig.joint("hipL"): ([1, 0, 0], np.radians(-60))},
                          {rig.joint("shoulderL"): ([0, 0, 1], np.radians(60))},
                          {rig.joint("hipL"): ([1, 0, 0], np.radians(-50)), rig.joint("shoulderR"): ([0, 0, 1], np.radians(-70))}):
            pose = limb_pose(skeleton, rotations)
            motion = limb_motion(rig, binding, pose)
            assert motion.stretch_floor == limb_stretch_bound(rig, binding, pose).stretch
            if motion.other_moved_count == 0 and motion.left_behind_count == 0:
                assert motion.worst_stretch >= motion.stretch_floor
                checked += 1
    assert checked >= 6


def test_malformed_groups_are_refused():
    """Verify a clear error for displacements that do not match their vertices, an out-of-range vertex and
    a vertex in two groups."""
    points, triangles = _grid(4, 3)
    with pytest.raises(ValueError, match="group 1: 2 vertices but displacements of shape"):
        stretch_lower_bound(points, triangles, [([0], np.zeros((1, 3))), ([5, 6], np.zeros((3, 3)))], 0.0)
    with pytest.raises(ValueError, match=r"vertex ids must lie in \[0, 12\)"):
        stretch_lower_bound(points, triangles, [([0, 12], np.zeros((2, 3)))], 0.0)
    with pytest.raises(ValueError, match="vertex 3 is already in group 0"):
        stretch_lower_bound(points, triangles, [([2, 3], np.zeros((2, 3))), ([3], np.zeros((1, 3)))], 0.0)


def test_limb_motion_measures_given_points():
    """Verify limb_motion of the attachment deformer's own points, handed in, equals its own measurement,
    and that moving one still torso vertex by 1 % of the height is counted."""
    from warpdeform.deform import AttachmentDeformer

    rig = random_body(0, 0.08)
    skeleton = rig.skeleton()
    binding = bind(rig.points, rig.triangles, skeleton, driving_joints=rig.driving_joints("bone"), device="cpu")
    pose = limb_pose(skeleton, {rig.joint("hipL"): ([1, 0, 0], np.radians(-60))})
    own = limb_motion(rig, binding, pose)
    deformer = AttachmentDeformer(skeleton, binding, device="cpu")
    deformer.deform(pose)
    posed = deformer.download().astype(np.float64)
    given = limb_motion(rig, binding, pose, posed=posed)
    assert (given.other_moved_count, given.left_behind_count, given.worst_stretch, given.stretch_floor) == (
        own.other_moved_count, own.left_behind_count, own.worst_stretch, own.stretch_floor)
    still = np.nonzero(~own.margin & (np.asarray(rig.vertex_limb) == 0))[0][0]
    posed[still, 0] += 0.01 * given.height
    assert limb_motion(rig, binding, pose, posed=posed).other_moved_count == own.other_moved_count + 1
    with pytest.raises(ValueError, match="posed: expected"):
        limb_motion(rig, binding, pose, posed=posed[:-1])
