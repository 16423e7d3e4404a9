"""Leaf extensions end inside the mesh (warpdeform.binding.projection._tails_inside) and the ray-crossing
kernel they use (kernels/binding/visibility.py, count_ray_crossings_kernel) against brute-force ray
casting (tests/reference_binding.py)."""

from __future__ import annotations

import numpy as np
import reference_binding as ref
from meshes import chain_skeleton
from tolerances import EXACT, KERNEL_ATOL

from warpdeform.binding import LEAF_INSIDE_MARGIN, MeshTopology, Visibility, build_bones
from warpdeform.rigs import multi_component
from warpdeform.rigs.shapes import tube_mesh


def _triangles(counts, indices):
    """Fan triangulation of polygons (face vertex counts and indices)."""
    tris, start = [], 0
    for count in counts:
        face = indices[start:start + count]
        tris += [(face[0], face[k], face[k + 1]) for k in range(1, count - 1)]
        start += count
    return np.asarray(tris, np.int64)


def _slanted_foot(slant=0.8, segments=24):
    """A tube along +x from 0 to 2, radius 0.25, sheared beyond x = 1.5 so that its end cap lies on the
    slant x = 2 + slant * y (the rings between move by a growing share of it, so nothing folds): the
    vertices beyond x = 1 project up to 2 + 0.25 slant on the axis, where the axis left the mesh at
    x = 2."""
    x = np.linspace(0.0, 2.0, 21)
    points, counts, indices, _ = tube_mesh(x, np.full(len(x), 0.25), np.full(len(x), 0.25), segments)
    share = np.clip((points[:, 0] - 1.5) / 0.5, 0.0, 1.0)
    points[:, 0] += share * slant * points[:, 1]
    return points, _triangles(counts, indices)


def test_ray_crossings_match_brute_force(device):
    """Verify Visibility.ray_crossings counts each ray's crossings of its vertex's own component and the
    first distance, against float64 Moller-Trumbore over that component's faces, for rays from inside
    and outside two separate shells (a ray never counts the other shell)."""
    rig = multi_component()
    tris = np.asarray(rig.triangles, np.int64)
    topology = MeshTopology.build(len(rig.points), tris, device)
    visibility = Visibility(rig.points, topology, device)
    face_component, vertex_component = ref.components(len(rig.points), tris)
    rng = np.random.default_rng(7)
    vertices = rng.choice(len(rig.points), size=200)
    low, high = rig.points.min(0), rig.points.max(0)
    origins = rng.uniform(low, high, size=(200, 3))
    directions = rng.normal(size=(200, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    scale = float(np.linalg.norm(high - low))
    count, first = visibility.ray_crossings(origins, directions, vertices, 1e-6 * scale)
    checked = 0
    for k, (o, d, v) in enumerate(zip(origins, directions, vertices, strict=True)):
        mine = np.nonzero(face_component == vertex_component[v])[0]
        t, _, margin = ref.ray_hits(rig.points, tris[mine], o, d)
        if np.any(np.abs(margin) < 1e-4):
            continue  # grazes an edge: float32 and float64 may count it once or twice
        checked += 1
        assert count[k] == len(t), k
        if len(t):
            np.testing.assert_allclose(first[k], t.min(), rtol=EXACT, atol=KERNEL_ATOL * scale)
        else:
            assert first[k] == -1.0
    assert checked >= 150
    assert (count % 2 == 1).any() and (count == 0).any() and (count >= 2).any()


def test_slanted_end_keeps_its_leaf_tail_inside(device):
    """Verify a leaf whose end is cut on the slant gets its tail where the axis leaves the mesh, pulled in
    by LEAF_INSIDE_MARGIN (without the ray test it lies 0.2 past the surface): the new tail is inside the
    closed tube (an odd number of crossings along any ray from it), the old one outside (even)."""
    points, tris = _slanted_foot()
    skeleton = chain_skeleton([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    topology = MeshTopology.build(len(points), tris, device)
    visibility = Visibility(points, topology, device)
    outside, _ = build_bones(points, skeleton, sees=visibility.sees, device=device)
    inside, _ = build_bones(points, skeleton, sees=visibility.sees, crossings=visibility.ray_crossings, device=device)
    leaf = len(inside.bone_name) - 1
    assert inside.bone_name[leaf].endswith("(leaf)")
    assert outside.bone_tail[leaf][0] > 2.15  # the old rule: past the surface
    # The axis (towards the centroid beyond the joint, tilted by the slant) leaves the cap's plane
    # x = 2 + 0.8 y at s = 1 / (d_x - 0.8 d_y) from the joint at x = 1.
    joint = np.array([1.0, 0.0, 0.0])
    direction = (outside.bone_tail[leaf] - joint) / np.linalg.norm(outside.bone_tail[leaf] - joint)
    exit_distance = 1.0 / (direction[0] - 0.8 * direction[1])
    expected = joint + (1.0 - LEAF_INSIDE_MARGIN) * exit_distance * direction
    np.testing.assert_allclose(inside.bone_tail[leaf], expected, rtol=EXACT, atol=KERNEL_ATOL)
    rays = np.random.default_rng(3).normal(size=(16, 3))
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    for tail, parity in ((inside.bone_tail[leaf], 1), (outside.bone_tail[leaf], 0)):
        count, _ = visibility.ray_crossings(np.tile(tail, (16, 1)), rays, np.zeros(16, np.int64), 1e-6)
        assert np.all(count % 2 == parity), (tail, count)


def test_joint_outside_the_mesh_keeps_its_tail(device):
    """Verify a leaf joint outside the mesh (a fingertip joint placed past the skin) keeps the tail the
    vertices beyond it give: the parity test says the joint is not inside, so nothing is clamped."""
    points, tris = _slanted_foot(slant=0.0)
    skeleton = chain_skeleton([[-1.0, 0.0, 0.0], [-0.5, 0.0, 0.0]])  # the leaf joint lies before the tube
    topology = MeshTopology.build(len(points), tris, device)
    visibility = Visibility(points, topology, device)
    plain, _ = build_bones(points, skeleton, sees=visibility.sees, device=device)
    clamped, _ = build_bones(points, skeleton, sees=visibility.sees, crossings=visibility.ray_crossings, device=device)
    np.testing.assert_array_equal(clamped.bone_tail, plain.bone_tail)
