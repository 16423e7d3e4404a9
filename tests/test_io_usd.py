"""Reading rigs through UsdSkel: topology, bind pose, meshes, influences, normals, time sampling."""

import numpy as np
import pytest
from meshes import usdskel_queries, write_chain_stage, write_two_rig_stage
from pxr import Usd, UsdGeom, UsdSkel, Vt
from tolerances import EXACT, HOST_ATOL, USDSKEL_POINTS_ATOL, USDSKEL_POINTS_IN_MESH_SPACE_ATOL

from warpdeform import InputError, SkelStage, make_deformer
from warpdeform.jobs.times import DEFAULT_MAX_SAMPLES, job_times
from warpdeform.rigs import rotation_matrix, translation_matrix
from warpdeform.usd import parse_frame_spec


def test_example_rig_is_read_through_usdskel(example_usda):
    """Verify joints, parents, bind pose, meshes, influences and normals of the packaged example."""
    source = SkelStage(example_usda)
    assert len(source.rigs) == 1
    rig = source.rigs[0]
    assert rig.skel_root_path == "/TwistingArm"
    assert rig.animation_path == "/TwistingArm/Skeleton/Animation"
    assert rig.skeleton.joint_names == ["shoulder", "shoulder/elbow", "shoulder/elbow/wrist"]
    np.testing.assert_array_equal(rig.skeleton.joint_parent, [-1, 0, 1])
    np.testing.assert_allclose(rig.skeleton.joint_position, [[0, 0, 0], [3, 0, 0], [5.8, 0, 0]], rtol=EXACT, atol=HOST_ATOL)
    np.testing.assert_allclose(rig.skeleton.joint_rest[:, 3, :3], [[0, 0, 0], [3, 0, 0], [2.8, 0, 0]], rtol=EXACT,
                               atol=HOST_ATOL)  # local
    arm, bracelet = rig.meshes
    assert arm.path == "/TwistingArm/Arm" and bracelet.path == "/TwistingArm/Bracelet"
    assert set(arm.face_vertex_counts.tolist()) == {4, 24}  # quads and two 24-gon caps, kept as authored
    assert arm.normals.attribute == "primvars:normals" and arm.normals.interpolation == "faceVarying"
    assert arm.normals.indexed and len(arm.normals.rest_normals) == arm.face_vertex_counts.sum()
    assert bracelet.normals.attribute == "normals" and bracelet.normals.interpolation == "vertex"
    # Rigid (constant) influences are expanded to every point.
    assert bracelet.joint_indices.shape == (bracelet.point_count, 1)
    np.testing.assert_array_equal(bracelet.joint_indices, 1)
    np.testing.assert_allclose(arm.geom_bind, translation_matrix([1.0, 0.0, 0.0]), rtol=EXACT, atol=HOST_ATOL)
    assert 24.5 in rig.key_times


def test_triangles_fan_every_polygon(example_usda):
    """Verify internal triangulation makes n-2 triangles per n-gon and keeps the authored topology."""
    arm = SkelStage(example_usda).rigs[0].meshes[0]
    tris = arm.triangles()
    assert len(tris) == int(np.sum(arm.face_vertex_counts - 2))
    assert len(arm.face_vertex_indices) == int(arm.face_vertex_counts.sum())


@pytest.mark.parametrize(
    ("spec", "count", "has_half"),
    [(None, 49, True), ("10:20", 11, False), ("20:30", 12, True), ("1:48x2", 25, True), ("24.5", 1, True)],
)
def test_sample_times_add_animation_keys_inside_the_range(example_usda, spec, count, has_half):
    """Verify baked times are the requested frames plus the animation keys inside them (24.5)."""
    times, frame_range, _ = job_times(SkelStage(example_usda), spec, DEFAULT_MAX_SAMPLES, writes=False)
    assert len(times) == count
    assert (24.5 in times) == has_half
    assert frame_range[0] == min(times) and frame_range[1] == max(times)
    assert times == sorted(times)


def test_frame_spec_parsing():
    """Verify usdrecord FRAMESPECs parse and bad ones are InputErrors."""
    assert parse_frame_spec("1:3") == [1.0, 2.0, 3.0]
    assert parse_frame_spec("1:2x0.5") == [1.0, 1.5, 2.0]
    with pytest.raises(InputError, match="--frames"):
        parse_frame_spec("one:two")


def test_skel_to_mesh_goes_through_world(example_usda):
    """Verify skeleton space -> mesh space is skelLocalToWorld * inverse(meshLocalToWorld)."""
    source = SkelStage(example_usda)
    stage = Usd.Stage.Open(example_usda)
    cache = UsdGeom.XformCache(5.0)
    skel_world = np.array(cache.GetLocalToWorldTransform(stage.GetPrimAtPath("/TwistingArm/Skeleton")))
    for m, name in enumerate(["Arm", "Bracelet"]):
        mesh_world = np.array(cache.GetLocalToWorldTransform(stage.GetPrimAtPath(f"/TwistingArm/{name}")))
        np.testing.assert_allclose(source.skel_to_mesh(0, m, 5.0), skel_world @ np.linalg.inv(mesh_world), rtol=EXACT,
                                   atol=HOST_ATOL)


def test_several_skeletons_per_stage(tmp_path):
    """Verify every SkelRoot of a stage becomes a rig with its own meshes."""
    source = SkelStage(write_two_rig_stage(tmp_path))
    assert sorted(r.skel_root_path for r in source.rigs) == ["/A", "/B"]
    assert sorted(r.skeleton.joint_count for r in source.rigs) == [3, 4]



def test_mesh_joint_order_is_mapped_to_the_skeleton(tmp_path):
    """Verify a mesh's own skel:joints order is remapped onto the skeleton's, matching UsdSkel's LBS."""
    path = write_chain_stage(tmp_path / "order.usda")
    stage = Usd.Stage.Open(path)
    mesh_prim = stage.GetPrimAtPath("/Rig/Tube")
    binding = UsdSkel.BindingAPI(mesh_prim)
    # Reverse the mesh-local joint order and rewrite the indices so the skinning is unchanged.
    names = ["j0/j1/j2", "j0/j1", "j0"]
    binding.CreateJointsAttr(names)
    indices = np.array(binding.GetJointIndicesPrimvar().Get())
    binding.GetJointIndicesPrimvar().Set(Vt.IntArray.FromNumpy((2 - indices).astype(np.int32)))
    stage.GetRootLayer().Save()
    source = SkelStage(path)
    mesh = source.rigs[0].meshes[0]
    deformer = make_deformer("lbs", source.rigs[0].skeleton, mesh, device="cpu")
    time = 3.0
    deformer.deform(source.joint_transforms(0, time), source.skel_to_mesh(0, 0, time))
    check = Usd.Stage.Open(path)
    query, skel_query = usdskel_queries(check)
    assert len(query.GetJointOrder()) == 3
    expected = Vt.Vec3fArray.FromNumpy(mesh.points)
    assert query.ComputeSkinnedPoints(skel_query.ComputeSkinningTransforms(time), expected, time)
    np.testing.assert_allclose(deformer.download(), np.array(expected), rtol=EXACT, atol=USDSKEL_POINTS_ATOL)


def test_animation_joint_order_is_mapped_by_skeleton_query(tmp_path):
    """Verify an animation authored in another joint order poses the right joints (AnimMapper)."""
    path = write_chain_stage(tmp_path / "anim.usda", bend=1.2)
    reference = SkelStage(path).joint_transforms(0, 3.0)
    stage = Usd.Stage.Open(path)
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Rig/Skeleton/Animation"))
    order = [2, 0, 1]
    joints = list(anim.GetJointsAttr().Get())
    anim.GetJointsAttr().Set([joints[i] for i in order])
    for attr in (anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr()):
        for t in attr.GetTimeSamples():
            values = list(attr.Get(t))
            attr.Set(type(attr.Get(t))([values[i] for i in order]), t)
    stage.GetRootLayer().Save()
    np.testing.assert_array_equal(SkelStage(path).joint_transforms(0, 3.0), reference)  # the same values, reordered


def test_mesh_transform_differs_from_skeleton(tmp_path):
    """Verify points come out in the mesh's own space when mesh and skeleton carry different transforms."""
    mesh_xform = rotation_matrix([0, 1, 1], 0.7) @ translation_matrix([2.0, -1.0, 3.0])
    skel_xform = rotation_matrix([1, 0, 0], -0.4) @ translation_matrix([0.0, 5.0, 0.0])
    path = write_chain_stage(tmp_path / "xf.usda", mesh_xform=mesh_xform, skeleton_xform=skel_xform)
    source = SkelStage(path)
    mesh = source.rigs[0].meshes[0]
    deformer = make_deformer("lbs", source.rigs[0].skeleton, mesh, device="cpu")
    stage = Usd.Stage.Open(path)
    query, skel_query = usdskel_queries(stage)
    for time in (1.0, 2.0, 3.0):
        deformer.deform(source.joint_transforms(0, time), source.skel_to_mesh(0, 0, time))
        skinned = Vt.Vec3fArray.FromNumpy(mesh.points)
        assert query.ComputeSkinnedPoints(skel_query.ComputeSkinningTransforms(time), skinned, time)
        skel_space = np.array(skinned, dtype=float)
        xf = UsdGeom.XformCache(time)
        to_mesh = np.array(xf.GetLocalToWorldTransform(stage.GetPrimAtPath("/Rig/Skeleton"))) @ np.linalg.inv(
            np.array(xf.GetLocalToWorldTransform(stage.GetPrimAtPath("/Rig/Tube"))))
        expected = skel_space @ to_mesh[:3, :3] + to_mesh[3, :3]
        np.testing.assert_allclose(deformer.download(), expected, rtol=EXACT, atol=USDSKEL_POINTS_IN_MESH_SPACE_ATOL)
