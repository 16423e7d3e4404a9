"""Deformers: rest pose, rigid motion, stretch, reference agreement and no per-frame allocation."""

import numpy as np
import pytest
from meshes import chain_mesh, chain_skeleton, random_pose
from reference_deform import attachment_deform, dual_quaternion_blend, linear_blend
from reference_rig import joint_dual_quaternions, pose_bone_ends, skinning_matrices
from tolerances import EXACT, KERNEL_ATOL, KERNEL_RTOL, REST_POSE_RELATIVE, RIGID_RELATIVE

from warpdeform import AttachmentSettings, SkelStage, make_deformer
from warpdeform.rigs import rotation_matrix, translation_matrix


def _rig():
    skel = chain_skeleton([[0, 0, 0], [2, 0, 0], [3.5, 0.5, 0], [5, 0, 0]])
    return skel, chain_mesh(skel)


def _diag(points):
    return float(np.linalg.norm(points.max(0) - points.min(0)))


@pytest.mark.parametrize("method", ["attach", "lbs", "dqs"])
def test_rest_pose_reproduces_mesh(device, method):
    """Verify the bind pose reproduces the rest points within 1e-6 of the bounding-box diagonal."""
    skel, mesh = _rig()
    deformer = make_deformer(method, skel, mesh, device=device)
    deformer.deform(skel.joint_bind)
    error = np.abs(deformer.download() - mesh.points).max()
    assert error <= REST_POSE_RELATIVE * _diag(mesh.points)


@pytest.mark.parametrize("method", ["attach", "lbs", "dqs"])
def test_rest_pose_of_every_example_mesh(example_usda, method):
    """Verify the example's meshes come back unchanged at bind pose through their own transforms."""
    source = SkelStage(example_usda)
    rig = source.rigs[0]
    for mesh in rig.meshes:
        deformer = make_deformer(method, rig.skeleton, mesh, device="cpu")
        skel_to_mesh = np.linalg.inv(mesh.geom_bind)  # bind time: mesh space = skeleton space * inv(geomBind)
        deformer.deform(rig.skeleton.joint_bind, skel_to_mesh)
        error = np.abs(deformer.download() - mesh.points).max()
        assert error <= REST_POSE_RELATIVE * _diag(mesh.points), mesh.path


@pytest.mark.parametrize("method", ["attach", "lbs", "dqs"])
def test_rigid_motion_of_whole_skeleton_moves_mesh_rigidly(device, method):
    """Verify a rigid transform applied to every joint moves the mesh by exactly that transform."""
    skel, mesh = _rig()
    motion = rotation_matrix([1, 2, 3], 1.1) @ translation_matrix([3.0, -2.0, 0.5])
    deformer = make_deformer(method, skel, mesh, device=device)
    deformer.deform(skel.joint_bind @ motion)
    expected = mesh.points.astype(float) @ motion[:3, :3] + motion[3, :3]
    error = np.abs(deformer.download() - expected).max()
    assert error <= RIGID_RELATIVE * _diag(mesh.points)


def test_rigid_attach_matches_reference_under_random_stretched_poses(device):
    """Verify smoothing="none" without twist split is v' = p' + t (c' - p') + Q_b s for random poses with stretched bones."""
    rng = np.random.default_rng(11)
    skel, mesh = _rig()
    deformer = make_deformer("attach", skel, mesh, settings=AttachmentSettings(smoothing="none", split_twist=False), device=device)
    binding = deformer.binding
    output = rotation_matrix([0, 1, 0], 0.3) @ translation_matrix([0.0, 1.0, 0.0])
    for _ in range(3):
        pose = random_pose(skel, rng, stretch=True)
        deformer.deform(pose, output)
        bones = binding.bones
        head, tail, rotation = pose_bone_ends(bones.bone_joint, bones.bone_child, bones.bone_tail, skel.joint_bind, pose)
        expected = attachment_deform(binding.vertex_bone, binding.vertex_t, binding.vertex_offset, head, tail, rotation,
                                     output)
        np.testing.assert_allclose(deformer.download(), expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)


def test_lbs_and_dqs_match_references(device):
    """Verify the weight-based deformers equal the NumPy references for a random pose with scale."""
    rng = np.random.default_rng(12)
    skel, mesh = _rig()
    pose = random_pose(skel, rng)
    pose[2] = np.diag([1.3, 0.8, 1.1, 1.0]) @ pose[2]  # a scaled joint exercises DQS's stretch path
    skinning = skinning_matrices(skel.joint_bind, pose)
    rest = mesh.points_skel.astype(np.float32).astype(float)
    lbs = make_deformer("lbs", skel, mesh, device=device)
    lbs.deform(pose)
    np.testing.assert_allclose(lbs.download(), linear_blend(rest, mesh.joint_indices, mesh.joint_weights, skinning, np.eye(4)),
                               rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    dqs = make_deformer("dqs", skel, mesh, device=device)
    dqs.deform(pose)
    real, dual, stretch, has_stretch = joint_dual_quaternions(skinning)
    assert has_stretch
    expected = dual_quaternion_blend(rest, mesh.joint_indices, mesh.joint_weights, real, dual, stretch, has_stretch, np.eye(4))
    np.testing.assert_allclose(dqs.download(), expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)


def test_attach_stretch_slides_attachments_and_keeps_cross_sections(device):
    """Verify stretching a bone moves vertices along it by t (k - 1) l and keeps their distance to the axis."""
    skel, mesh = _rig()
    deformer = make_deformer("attach", skel, mesh, device=device)
    pose = skel.joint_bind.copy()
    k = 1.5
    pose[1:, 3, 0] = 2.0 * k + (skel.joint_position[1:, 0] - 2.0)  # joint 1 moves from x=2 to x=3, the rest follow
    deformer.deform(pose)
    out = deformer.download()
    binding = deformer.binding
    on_first = binding.vertex_bone == 0
    slide = binding.vertex_t[on_first] * (k - 1.0) * 2.0
    np.testing.assert_allclose(out[on_first, 0], mesh.points[on_first, 0] + slide, rtol=EXACT, atol=KERNEL_ATOL)
    np.testing.assert_allclose(np.linalg.norm(out[on_first, 1:], axis=1), np.linalg.norm(mesh.points[on_first, 1:], axis=1),
                               rtol=EXACT, atol=KERNEL_ATOL)


@pytest.mark.parametrize("method", ["attach", "lbs", "dqs"])
def test_no_per_frame_allocation(device, method):
    """Verify every frame writes the same preallocated output buffer."""
    rng = np.random.default_rng(13)
    skel, mesh = _rig()
    deformer = make_deformer(method, skel, mesh, device=device)
    first = deformer.deform(random_pose(skel, rng))
    pointer = first.ptr
    host = deformer.download()
    for _ in range(3):
        again = deformer.deform(random_pose(skel, rng))
        assert again is first and again.ptr == pointer
        assert deformer.download() is host or np.shares_memory(deformer.download(), host)


def test_pose_shape_is_checked():
    """Verify a pose with the wrong joint count is refused."""
    skel, mesh = _rig()
    deformer = make_deformer("attach", skel, mesh, device="cpu")
    with pytest.raises(ValueError, match="joint_skel must have shape"):
        deformer.deform(np.zeros((2, 4, 4)))
