"""Closest-projection binding: reference agreement, invariants, determinism, driving joints."""

import numpy as np
import pytest
from meshes import chain_mesh, chain_skeleton
from reference_binding import closest_projection
from tolerances import EXACT, KERNEL_ATOL, KERNEL_RTOL

from warpdeform.binding import bind_closest, driving_joints


def test_bind_closest_matches_reference(device):
    """Verify the binding equals brute-force closest projection on the final bones."""
    skel = chain_skeleton([[0, 0, 0], [2, 0, 0], [3.5, 0.5, 0], [5, 0, 0]])
    mesh = chain_mesh(skel)
    binding = bind_closest(mesh.points_skel, skel, device=device)
    bones = binding.bones
    ref_bone, ref_t, ref_s = closest_projection(mesh.points_skel, bones.bone_head, bones.bone_tail, bones.bone_candidate)
    np.testing.assert_array_equal(binding.vertex_bone, ref_bone)
    np.testing.assert_allclose(binding.vertex_t, ref_t, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    np.testing.assert_allclose(binding.vertex_offset, ref_s, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)


def test_binding_invariants(device):
    """Verify 0 <= t <= 1, a + s reproduces the vertex, and every vertex has a candidate bone."""
    skel = chain_skeleton([[0, 0, 0], [2, 0, 0], [4, 0, 0]])
    mesh = chain_mesh(skel)
    binding = bind_closest(mesh.points_skel, skel, device=device)
    assert binding.vertex_t.min() >= 0.0 and binding.vertex_t.max() <= 1.0
    bones = binding.bones
    b = binding.vertex_bone
    assert b.min() >= 0 and np.all(bones.bone_candidate[b] == 1)
    attach = bones.bone_head[b] + binding.vertex_t[:, None] * (bones.bone_tail[b] - bones.bone_head[b])
    np.testing.assert_allclose(attach + binding.vertex_offset, mesh.points_skel, rtol=EXACT, atol=KERNEL_ATOL)


def test_binding_is_deterministic_across_threads_and_devices(device, monkeypatch):
    """Verify one-thread, four-thread and repeated bindings agree (tie-breaking is deterministic)."""
    skel = chain_skeleton([[0, 0, 0], [2, 0, 0], [4, 0, 0]])
    rng = np.random.default_rng(0)
    points = np.round(rng.uniform(-1, 5, size=(120_000, 3)), 2)  # many exact ties on a grid
    monkeypatch.setenv("WARPDEFORM_CPU_THREADS", "4")
    first = bind_closest(points, skel, device=device)
    second = bind_closest(points, skel, device=device)
    np.testing.assert_array_equal(first.vertex_bone, second.vertex_bone)
    monkeypatch.setenv("WARPDEFORM_CPU_THREADS", "1")
    single = bind_closest(points, skel, device="cpu")
    np.testing.assert_array_equal(first.vertex_bone, single.vertex_bone)
    if device == "cpu":
        np.testing.assert_array_equal(first.vertex_t, single.vertex_t)
    else:  # CUDA may contract to FMA: same bones, t within float32 rounding
        np.testing.assert_allclose(first.vertex_t, single.vertex_t, rtol=EXACT, atol=KERNEL_ATOL)


def test_driving_joints_restrict_the_candidates():
    """Verify a mesh weighted only to the last joint binds only to bones that joint drives."""
    skel = chain_skeleton([[0, 0, 0], [2, 0, 0], [4, 0, 0]])
    mesh = chain_mesh(skel)
    mesh.joint_indices = np.full_like(mesh.joint_indices, 2)
    mesh.joint_weights = np.tile(np.array([[1.0, 0.0]], np.float32), (mesh.point_count, 1))
    drivers = driving_joints(mesh, skel.joint_count)
    np.testing.assert_array_equal(drivers, [2])
    binding = bind_closest(mesh.points_skel, skel, driving_joints=drivers, device="cpu")
    np.testing.assert_array_equal(np.unique(binding.bones.bone_joint[binding.vertex_bone]), [2])


def test_partition_median_equals_numpy():
    """Verify partition_median (the per-joint window median of the default influences) equals np.median
    for odd and even sizes, ties included."""
    from warpdeform.binding.influence import partition_median

    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 4, 9, 10, 1001):
        values = rng.normal(size=n)
        assert partition_median(values) == np.median(values)
        assert partition_median(np.round(values)) == np.median(np.round(values))


def test_joint_weight_matrix_sums_each_points_influences(example_usda):
    """Verify SkinnedMesh.joint_weight_matrix equals a per-point loop over its (index, weight) pairs, with
    a joint repeated in one point's influences summed."""
    import warpdeform as wd

    rig = wd.SkelStage(example_usda).rigs[0]
    mesh = rig.meshes[0]
    mesh.joint_indices = mesh.joint_indices.copy()
    mesh.joint_indices[0, :] = mesh.joint_indices[0, 0]  # every influence of point 0 on one joint
    expected = np.zeros((mesh.point_count, rig.skeleton.joint_count))
    for i in range(mesh.point_count):
        for j, w in zip(mesh.joint_indices[i], mesh.joint_weights[i], strict=True):
            expected[i, j] += w
    np.testing.assert_array_equal(mesh.joint_weight_matrix(rig.skeleton.joint_count), expected)
    assert expected[0, mesh.joint_indices[0, 0]] == pytest.approx(float(mesh.joint_weights[0].sum()))


def _chain_with_head():
    """pelvis -> neck -> head -> top along y (a neck bone ending at the head joint, the head's own bone)."""
    return chain_skeleton([[0, 0, 0], [0, 2, 0], [0, 3, 0], [0, 3.8, 0]],
                          names=["pelvis", "pelvis/neck", "pelvis/neck/head", "pelvis/neck/head/top"])


def test_driven_bones_keep_the_bone_ending_at_a_weighted_joint():
    """Verify the candidate rule (issue 9 item 3): with several joints weighted, a bone qualifies when either
    end is weighted (the neck -> head bone with only the pelvis and head weighted); with one joint weighted
    (a prop), only that joint's own bones do."""
    from warpdeform.binding import build_bones, driven_bones

    skeleton = _chain_with_head()
    bones, _ = build_bones(skeleton.joint_position, skeleton)
    ends = [(skeleton.joint_names[j].split("/")[-1], skeleton.joint_names[c].split("/")[-1] if c >= 0 else None)
            for j, c in zip(bones.bone_joint, bones.bone_child, strict=True)]
    several = {end for end, ok in zip(ends, driven_bones(bones, np.array([0, 2]), skeleton.joint_count), strict=True) if ok}
    assert several == {("pelvis", "neck"), ("neck", "head"), ("head", "top")}
    single = {end for end, ok in zip(ends, driven_bones(bones, np.array([2]), skeleton.joint_count), strict=True) if ok}
    assert single == {("head", "top")}


def test_a_prop_weighted_to_the_head_binds_only_to_the_heads_bones():
    """Verify a sphere straddling the head joint, weighted only to the head, binds only to bones the head
    drives (none of it to the neck bone ending at the head), in the default mode and closest projection."""
    from meshes import sphere_mesh

    from warpdeform.binding import bind

    skeleton = _chain_with_head()
    points, triangles = sphere_mesh(center=(0, 3.1, 0), radius=0.7)
    for mode in ("closest", "repair"):
        binding = bind(points, triangles, skeleton, mode=mode, driving_joints=np.array([2]), device="cpu")
        assert set(binding.bones.bone_joint[binding.vertex_bone].tolist()) == {2}, mode
