"""Bones from joints (pairs, zero-length, leaves), bone poses and skinning transforms."""

import numpy as np
import pytest
from meshes import branching_pose_case, chain_skeleton, random_pose
from pxr import Usd, UsdSkel
from reference_deform import attachment_deform
from reference_rig import joint_dual_quaternions, pose_bone_ends, quat_rotate, skinning_matrices
from tolerances import EXACT, FLOAT64_ROUNDING_ATOL, HOST_ATOL, HOST_FLOAT32_ATOL, LEAF_TAIL_ATOL

from warpdeform import InputError, SkelStage
from warpdeform.binding import bind_closest
from warpdeform.rig import (
    dual_quaternion_pose,
    joint_pair_bones,
    leaf_extension,
    pose_bones,
    quat_from_rotation,
    quat_multiply,
    rig_scale,
    skinning_transforms,
)
from warpdeform.rigs import rotation_matrix


def test_joint_pairs_make_bones():
    """Verify every parent->child pair is one bone from x_p to x_c driven by p."""
    skel = chain_skeleton([[0, 0, 0], [2, 0, 0], [2, 3, 0], [1, 1, 1]], parents=[-1, 0, 1, 0])
    bones = joint_pair_bones(skel, scale=rig_scale(skel))
    np.testing.assert_array_equal(bones.bone_joint, [0, 1, 0])
    np.testing.assert_array_equal(bones.bone_child, [1, 2, 3])
    np.testing.assert_allclose(bones.bone_length, [2.0, 3.0, np.sqrt(3.0)], rtol=EXACT, atol=HOST_ATOL)
    np.testing.assert_array_equal(bones.bone_candidate, [1, 1, 1])


def test_zero_length_bone_takes_no_vertices_and_child_still_drives():
    """Verify a joint coincident with its parent gives a non-candidate bone, and its own bones still move."""
    skel = chain_skeleton([[0, 0, 0], [2, 0, 0], [2, 0, 0], [4, 0, 0]])
    bones = joint_pair_bones(skel, scale=rig_scale(skel))
    np.testing.assert_array_equal(bones.bone_candidate, [1, 0, 1])
    points = np.array([[1.0, 0.3, 0.0], [2.0, 0.4, 0.0], [3.0, 0.3, 0.0]])
    binding = bind_closest(points, skel, device="cpu")
    assert 1 not in binding.vertex_bone  # the zero-length pair j1 -> j2
    assert binding.bones.bone_joint[binding.vertex_bone[2]] == 2  # j2 -> j3 drives the far vertex


def test_all_zero_length_bones_are_refused():
    """Verify a bind pose with every joint at one place is an InputError naming a joint."""
    skel = chain_skeleton([[1, 1, 1]] * 3)
    with pytest.raises(InputError, match=r"every bone has zero length.*'j0/j1'"):
        joint_pair_bones(skel, scale=rig_scale(skel))


def test_leaf_extension_reaches_the_vertices_beyond():
    """Verify a leaf bone points at the centroid of the vertices beyond it and reaches the farthest one."""
    skel = chain_skeleton([[0, 0, 0], [2, 0, 0]])
    beyond = np.array([[3.0, 1.0, 0.0], [2.5, 0.5, 0.0], [3.5, 1.5, 0.0]])
    tail = leaf_extension(skel, 1, beyond)
    direction = (beyond.mean(0) - [2, 0, 0]) / np.linalg.norm(beyond.mean(0) - [2, 0, 0])
    np.testing.assert_allclose((tail - [2, 0, 0]) / np.linalg.norm(tail - [2, 0, 0]), direction, rtol=EXACT, atol=HOST_ATOL)
    assert np.linalg.norm(tail - [2, 0, 0]) == pytest.approx(np.max((beyond - [2, 0, 0]) @ direction))
    np.testing.assert_array_equal(leaf_extension(skel, 1, np.zeros((0, 3))), [2, 0, 0])  # nothing beyond: point bone


def test_leaf_joint_drives_the_vertices_beyond_it():
    """Verify fingertip-like vertices past a leaf joint follow the leaf joint's rotation."""
    skel = chain_skeleton([[0, 0, 0], [2, 0, 0], [3, 0, 0]])
    points = np.array([[1.0, 0.2, 0], [2.5, 0.2, 0], [3.6, 0.1, 0], [3.9, -0.1, 0]])
    binding = bind_closest(points, skel, device="cpu")
    bones = binding.bones
    leaf = [b for b in range(bones.bone_count) if bones.bone_child[b] < 0]
    assert len(leaf) == 1 and bones.bone_joint[leaf[0]] == 2
    np.testing.assert_array_equal(binding.vertex_bone[2:], [leaf[0], leaf[0]])
    assert bones.bone_tail[leaf[0]][0] == pytest.approx(3.9, abs=LEAF_TAIL_ATOL)
    # Rotate only the leaf joint: the two tip vertices move rigidly about it, the others stay.
    pose = skel.joint_bind.copy()
    pose[2] = rotation_matrix([0, 0, 1], 0.8) @ skel.joint_bind[2]
    bp = pose_bones(bones, skel, pose)
    moved = attachment_deform(binding.vertex_bone, binding.vertex_t, binding.vertex_offset,
                              bp.bone_head, bp.bone_tail, bp.bone_rotation, np.eye(4))
    np.testing.assert_allclose(moved[:2], points[:2], rtol=EXACT, atol=HOST_FLOAT32_ATOL)
    expected_tip = (points[2:] - [3, 0, 0]) @ rotation_matrix([0, 0, 1], 0.8)[:3, :3] + [3, 0, 0]
    np.testing.assert_allclose(moved[2:], expected_tip, rtol=EXACT, atol=HOST_FLOAT32_ATOL)


def test_single_joint_skeleton_binds_rigidly():
    """Verify a skeleton without joint pairs binds every vertex to its root's (leaf) bone."""
    skel = chain_skeleton([[0, 0, 0]])
    points = np.random.default_rng(0).normal(size=(30, 3))
    binding = bind_closest(points, skel, device="cpu")
    assert binding.bones.bone_count == 1
    np.testing.assert_array_equal(binding.vertex_bone, 0)


def test_skinning_transforms_match_usdskel(example_usda):
    """Verify inv(bind) * skel equals UsdSkel's own ComputeSkinningTransforms at several times."""
    source = SkelStage(example_usda)
    stage = Usd.Stage.Open(example_usda)
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath(source.rigs[0].skel_root_path))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(source.rigs[0].skeleton.path)))
    for time in (1.0, 13.0, 24.5, 30.25):
        ours = skinning_transforms(source.rigs[0].skeleton.joint_bind, source.joint_transforms(0, time))
        theirs = np.array(query.ComputeSkinningTransforms(Usd.TimeCode(time))).reshape(-1, 4, 4)
        np.testing.assert_allclose(ours, theirs, rtol=EXACT, atol=HOST_ATOL)


def test_pose_bones_follow_joints():
    """Verify posed bone ends are the posed joints (a leaf's tail moves with its joint), rotations are the
    driver's, stretch moves the tail."""
    rng = np.random.default_rng(3)
    skel = chain_skeleton([[0, 0, 0], [2, 0, 0], [3, 1, 0]])
    points = rng.normal(size=(50, 3)) * 0.3 + [1.5, 0.0, 0.0]
    bones = bind_closest(points, skel, device="cpu").bones
    pose = random_pose(skel, rng, stretch=True)
    bp = pose_bones(bones, skel, pose)
    skinning = skinning_transforms(skel.joint_bind, pose)
    pairs = bones.bone_child >= 0
    assert pairs.sum() == 2 and (~pairs).any()  # j0 -> j1, j1 -> j2 and the leaf bone of j2
    np.testing.assert_allclose(bp.bone_head, pose[bones.bone_joint, 3, :3], rtol=EXACT, atol=HOST_ATOL)
    np.testing.assert_allclose(bp.bone_tail[pairs], pose[bones.bone_child[pairs], 3, :3], rtol=EXACT, atol=HOST_ATOL)
    leaf_skinning = skinning[bones.bone_joint[~pairs]]
    np.testing.assert_allclose(bp.bone_tail[~pairs], np.einsum("ni,nij->nj", bones.bone_tail[~pairs], leaf_skinning[:, :3, :3])
                               + leaf_skinning[:, 3, :3], rtol=EXACT, atol=HOST_ATOL)
    for b in range(bones.bone_count):
        # The quaternion rotates like the driver joint's skinning matrix.
        v = rng.normal(size=3)
        np.testing.assert_allclose(quat_rotate(bp.bone_rotation[b], v), v @ skinning[bones.bone_joint[b], :3, :3], rtol=EXACT,
                                   atol=HOST_ATOL)


@pytest.mark.parametrize("scale", [False, True])
def test_pose_bones_and_dual_quaternions_match_the_scipy_references(scale):
    """Verify rig.pose_bones and rig.dual_quaternion_pose equal the per-bone and per-joint references
    built on scipy.linalg.polar and scipy.spatial.transform.Rotation, with and without joint scale."""
    skel, bones, pose = branching_pose_case(np.random.default_rng(40 + scale), scale)
    bp = pose_bones(bones, skel, pose)
    head, tail, rotation = pose_bone_ends(bones.bone_joint, bones.bone_child, bones.bone_tail, skel.joint_bind, pose)
    np.testing.assert_allclose(bp.bone_head, head, rtol=EXACT, atol=HOST_ATOL)
    np.testing.assert_allclose(bp.bone_tail, tail, rtol=EXACT, atol=HOST_ATOL)
    np.testing.assert_allclose(bp.bone_rotation, rotation, rtol=EXACT, atol=HOST_ATOL)  # both w >= 0
    real, dual, stretch, has_stretch = dual_quaternion_pose(skinning_transforms(skel.joint_bind, pose))
    real_ref, dual_ref, stretch_ref, has_stretch_ref = joint_dual_quaternions(skinning_matrices(skel.joint_bind, pose))
    np.testing.assert_allclose(real, real_ref, rtol=EXACT, atol=HOST_ATOL)
    np.testing.assert_allclose(dual, dual_ref, rtol=EXACT, atol=HOST_ATOL)
    np.testing.assert_allclose(stretch, stretch_ref, rtol=EXACT, atol=HOST_ATOL)
    assert has_stretch == has_stretch_ref == scale


def test_quat_multiply_composes_rotations():
    """Verify the Hamilton product composes rotations in the column-vector order (a after b)."""
    rng = np.random.default_rng(9)
    a, b = rng.normal(size=4), rng.normal(size=4)
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v = rng.normal(size=3)
    np.testing.assert_allclose(quat_rotate(quat_multiply(a, b), v), quat_rotate(a, quat_rotate(b, v)), rtol=EXACT,
                               atol=FLOAT64_ROUNDING_ATOL)


def test_quaternions_of_half_turns_keep_their_axis():
    """Verify 180-degree rotations about mixed-sign axes convert to quaternions that rotate the same way."""
    axes = np.array([[1, -1, 0], [0, 1, -1], [-1, 0, 1], [1, -2, 3], [1, 0, 0]], dtype=float)
    angles = [np.pi, np.pi, np.pi, np.pi - 1e-9, np.pi]
    matrices = np.stack([rotation_matrix(a, t)[:3, :3] for a, t in zip(axes, angles, strict=True)])
    quats = quat_from_rotation(matrices)
    v = np.array([0.3, -0.7, 0.2])
    for matrix, q in zip(matrices, quats, strict=True):
        np.testing.assert_allclose(quat_rotate(q, v), v @ matrix, rtol=EXACT, atol=HOST_ATOL)


def test_leaf_extension_of_a_flat_end_cap_continues_the_parent_bone():
    """Verify points spread evenly around a leaf joint give an extension along the parent bone, not noise."""
    skel = chain_skeleton([[0, 0, 0], [2, 0, 0]])
    angle = np.linspace(0, 2 * np.pi, 17)[:-1]
    ring = np.stack([np.full(16, 2.0), np.cos(angle), np.sin(angle)], axis=1) + np.array([1e-7, 3e-8, -2e-8])
    np.testing.assert_allclose(leaf_extension(skel, 1, ring), [2.0, 0.0, 0.0], rtol=EXACT, atol=HOST_FLOAT32_ATOL)  # nothing beyond along x
    tip = np.vstack([ring, [2.4, 0.0, 0.0]])
    tail = leaf_extension(skel, 1, tip)
    np.testing.assert_allclose(tail, [2.4, 0, 0], rtol=EXACT, atol=HOST_FLOAT32_ATOL)
