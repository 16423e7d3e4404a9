"""warpdeform.metrics: each kernel against a NumPy reference, and the zone metrics on known shapes."""

import numpy as np
import pytest
from meshes import limb_skeleton, pose_local_rotations, triangulated
from reference_quality import first_hit, intersecting_pairs, segment_distance
from tolerances import (
    ANGLE_DEGREES_ATOL,
    EXACT,
    FLOAT32_ROUNDING_ATOL,
    FLOAT32_SUM_ATOL,
    KERNEL_ATOL,
    KERNEL_RTOL,
    LBS_THICKNESS_ATOL,
)

import warpdeform as wd
from warpdeform.binding import bind_closest
from warpdeform.quality import (
    cast_rays,
    dihedral_angles,
    distance_to_bone_axis,
    distance_to_segments,
    interior_edges,
    joint_zones,
    measure_pose,
    self_intersections,
    signed_volume,
    triangle_volumes,
    turning_angles,
)
from warpdeform.rigs import capped_cylinder

CUBE_POINTS = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
CUBE_TRIANGLES = np.array([
    [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
    [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
])


def test_distances_to_segments_and_axes(device):
    """Verify point-to-skeleton and point-to-own-axis distances against NumPy."""
    rng = np.random.default_rng(0)
    points = rng.normal(size=(500, 3)) * 3
    heads, tails = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    tails[2] = heads[2]  # a point bone
    np.testing.assert_allclose(distance_to_segments(points, heads, tails, device=device),
                               segment_distance(points, heads, tails), rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    bone = rng.integers(0, 6, len(points))
    axis = tails[bone] - heads[bone]
    offset = points - heads[bone]
    unit = np.where(np.linalg.norm(axis, axis=1, keepdims=True) > 0, axis / np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300), 0)
    expected = np.linalg.norm(offset - np.sum(offset * unit, axis=1, keepdims=True) * unit, axis=1)
    np.testing.assert_allclose(distance_to_bone_axis(points, bone.astype(np.int32), heads, tails, device=device), expected,
                               rtol=KERNEL_RTOL, atol=KERNEL_ATOL)


def test_signed_volume_of_a_cube_and_a_sphere(device):
    """Verify the divergence-theorem volume: exactly 1 for the unit cube, any reference point for closed meshes."""
    assert signed_volume(CUBE_POINTS, CUBE_TRIANGLES, device=device) == pytest.approx(1.0, abs=FLOAT32_SUM_ATOL)
    shifted = triangle_volumes(CUBE_POINTS, CUBE_TRIANGLES, np.full((12, 3), 5.0), device=device).sum()
    assert shifted == pytest.approx(1.0, abs=KERNEL_ATOL)
    per = triangle_volumes(CUBE_POINTS, CUBE_TRIANGLES, device=device)
    a, b, c = (CUBE_POINTS[CUBE_TRIANGLES[:, k]] for k in range(3))
    np.testing.assert_allclose(per, np.einsum("ij,ij->i", a, np.cross(b, c)) / 6, rtol=EXACT, atol=FLOAT32_ROUNDING_ATOL)
    rig = capped_cylinder()
    volume = signed_volume(rig["points"], triangulated(rig), device=device)
    polygon_area = 0.5 * 64 * np.sin(2 * np.pi / 64)  # the n-gon section of a unit circle
    assert volume == pytest.approx(polygon_area * 8.0, rel=KERNEL_RTOL)


def test_self_intersections_match_brute_force(device):
    """Verify the BVH pair search finds exactly the brute-force intersecting pairs (adjacent ones excluded)."""
    rng = np.random.default_rng(4)
    points = rng.uniform(0, 3, size=(60, 3))
    triangles = rng.integers(0, 60, size=(40, 3))
    triangles = triangles[[len(set(t)) == 3 for t in triangles]]
    found = self_intersections(points, triangles, device=device)
    expected = intersecting_pairs(points, triangles)
    assert len(expected) > 5
    np.testing.assert_array_equal(found, expected)
    assert len(self_intersections(CUBE_POINTS, CUBE_TRIANGLES, device=device)) == 0


def test_cast_rays_match_brute_force(device):
    """Verify first-hit distances (either face side) against a brute-force ray cast, misses as -1."""
    rng = np.random.default_rng(5)
    origins = rng.uniform(0.2, 0.8, size=(20, 3))
    directions = rng.normal(size=(20, 3))
    hits = cast_rays(CUBE_POINTS, CUBE_TRIANGLES, origins, directions, device=device)
    expected = [first_hit(CUBE_POINTS, CUBE_TRIANGLES, o, d) for o, d in zip(origins, directions, strict=True)]
    np.testing.assert_allclose(hits, expected, rtol=EXACT, atol=KERNEL_ATOL)
    assert cast_rays(CUBE_POINTS, CUBE_TRIANGLES, [[5.0, 5, 5]], [[1.0, 0, 0]], device=device)[0] == -1.0


def test_dihedral_angles_and_edges(device):
    """Verify interior edges and the angle between face normals (90 degrees on a cube's edges)."""
    edges, faces = interior_edges(CUBE_TRIANGLES)
    assert len(edges) == 18  # 12 cube edges + 6 face diagonals
    angles = dihedral_angles(CUBE_POINTS, CUBE_TRIANGLES, faces, device=device)
    np.testing.assert_allclose(np.sort(angles), [0.0] * 6 + [90.0] * 12, rtol=EXACT, atol=ANGLE_DEGREES_ATOL)
    assert turning_angles([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0]]).tolist() == pytest.approx([0.0, 90.0])


def test_lbs_joint_thickness_is_cos_half_angle():
    """Verify METHOD.md 11.8: with equal weights at the joint, LBS thickness along the bisector is cos(theta/2)."""
    rig = capped_cylinder()
    skel = limb_skeleton(rig)
    binding = bind_closest(rig["points"], skel, device="cpu")
    triangles = triangulated(rig)
    zones = joint_zones(binding, skel, triangles)
    points = rig["points"].astype(np.float32)
    from warpdeform.rigs import limb_weights
    from warpdeform.types import SkinnedMesh

    indices, weights = limb_weights(rig["points"][:, 0], skel.joint_position[:, 0], np.ones(3))
    mesh = SkinnedMesh("/m", points, rig["face_vertex_counts"], rig["face_vertex_indices"], False, np.eye(4), indices, weights)
    for degrees in (90, 135):
        pose = pose_local_rotations(skel, {1: ((0, 0, 1), np.radians(degrees))})
        lbs = wd.make_deformer("lbs", skel, mesh, device="cpu")
        lbs.deform(pose)
        zone = measure_pose(rig["points"], lbs.download(), triangles, skel, binding, pose, zones).zones[0]
        expected = np.cos(np.radians(degrees) / 2)
        assert zone.thickness_inner == pytest.approx(expected, abs=LBS_THICKNESS_ATOL)
        assert zone.thickness_outer == pytest.approx(expected, abs=LBS_THICKNESS_ATOL)


def test_smoothing_zone_mask_matches_a_per_vertex_loop():
    """Verify smoothing_zone_mask against a per-vertex loop: a vertex is in a joint's zone when its bone
    starts there and t l < L_j, or ends there and (1 - t) l < L_j."""
    from warpdeform.quality import smoothing_zone_mask
    from warpdeform.rigs import armpit

    rig = armpit()
    binding = bind_closest(rig.points, rig.skeleton(), device="cpu")
    bones = binding.bones
    for joints in ([2], [1, 3]):
        expected = np.zeros(binding.vertex_count, bool)
        for i in range(binding.vertex_count):
            b, t = binding.vertex_bone[i], float(binding.vertex_t[i])
            for j in joints:
                influence, length = binding.joint_influence[j], bones.bone_length[b]
                if (bones.bone_joint[b] == j and t * length < influence) or (
                        bones.bone_child[b] == j and (1 - t) * length < influence):
                    expected[i] = True
        mask = smoothing_zone_mask(binding, joints)
        np.testing.assert_array_equal(mask, expected)
        assert 0 < mask.sum() < len(mask)


def test_vertex_neighbours_list_each_unique_edge_from_both_ends():
    """Verify the picture metrics' CSR adjacency against a set of edges built triangle by triangle: random
    triangles with repeated and degenerate ones, an isolated vertex, neighbours in increasing order."""
    from warpdeform.pictures.metrics import vertex_neighbours

    rng = np.random.default_rng(7)
    vertex_count = 60
    triangles = rng.integers(0, vertex_count - 1, size=(150, 3))  # the last vertex is on no triangle
    triangles[:10] = triangles[10:20]  # repeats
    triangles[20:25, 1] = triangles[20:25, 0]  # degenerate: two corners on one vertex
    offsets, neighbours = vertex_neighbours(triangles, vertex_count)
    expected = [set() for _ in range(vertex_count)]
    for a, b, c in triangles.tolist():
        for u, v in ((a, b), (b, c), (c, a)):
            if u != v:
                expected[u].add(v)
                expected[v].add(u)
    assert offsets.dtype == np.int32 and neighbours.dtype == np.int32 and offsets[-1] == len(neighbours)
    for vertex in range(vertex_count):
        assert neighbours[offsets[vertex]:offsets[vertex + 1]].tolist() == sorted(expected[vertex]), vertex
