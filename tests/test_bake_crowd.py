"""Crowd stages (issue 14, item 3): a stage of many referenced characters bakes every mesh of every rig,
each character as it bakes alone, in one layer and in value clips."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from warpdeform.cli import example_path
from warpdeform.jobs.bake import bake
from warpdeform.usd import author_crowd_stage

CROWD_ATOL = 1e-9
"""Mesh-space points of a referenced character against the same character baked alone: the two stages
differ only by the reference's parent translation, which the skeleton-to-mesh transform cancels in
float64 (measured: at most 1.2e-15 scene units, on coordinates next to zero)."""


def crowd(folder, count: int) -> str:
    shutil.copy(example_path(), folder / "arm.usda")
    path = str(folder / f"crowd{count}.usda")
    author_crowd_stage(path, "arm.usda", count, offset=(10.0, 0.5, 0.0))
    return path


@pytest.mark.parametrize("method,clip_frames", [("attach", None), ("lbs", 0), ("dqs", 7)])
def test_a_crowd_bakes_every_mesh_of_every_character(tmp_path, method, clip_frames):
    path = crowd(tmp_path, 5)
    report = bake(path, str(tmp_path / "crowd.usdc"), method=method, clip_frames=clip_frames, device="cpu")
    single = bake(str(tmp_path / "arm.usda"), str(tmp_path / "single.usdc"), method=method, device="cpu")
    assert len(report.meshes) == 5 * len(single.meshes)
    # The five references bind alike: one fresh bind per distinct mesh, each as the mesh binds alone.
    assert report.bind_count == (single.bind_count if method == "attach" else 0)
    assert single.bind_count == (len(single.meshes) if method == "attach" else 0)
    assert report.point_count == 5 * single.point_count and report.sample_count == single.sample_count
    baked, alone = Usd.Stage.Open(str(tmp_path / "crowd.usdc")), Usd.Stage.Open(str(tmp_path / "single.usdc"))
    for entry in single.meshes:
        reference = alone.GetPrimAtPath(entry["path"]).GetAttribute("points")
        times = reference.GetTimeSamples()
        relative = entry["path"][len("/TwistingArm"):]
        for i in range(5):
            prim = baked.GetPrimAtPath(f"/Crowd/c{i}{relative}")
            assert prim.GetRelationship("skel:skeleton").GetTargets() == []  # skinning off: never twice
            points = prim.GetAttribute("points")
            assert list(points.GetTimeSamples()) == list(times)
            worst = max(np.abs(np.array(points.Get(t)) - np.array(reference.Get(t))).max() for t in times)
            assert worst <= CROWD_ATOL, (prim.GetPath(), worst)
    # World space: each character where its reference put it.
    cache = UsdGeom.XformCache(Usd.TimeCode(12.0))
    first = baked.GetPrimAtPath("/Crowd/c0/Arm")
    last = baked.GetPrimAtPath("/Crowd/c4/Arm")
    shift = np.array(cache.GetLocalToWorldTransform(last))[3, :3] - np.array(cache.GetLocalToWorldTransform(first))[3, :3]
    np.testing.assert_allclose(shift, [40.0, 2.0, 0.0], atol=1e-9)


def test_binding_input_key_tells_apart_what_the_bind_reads(tmp_path):
    """Verify the crowd's binding cache key (binding_input_key) is equal for a second read of one asset and
    changes with any input of the bind: a moved point, the bind mode, a joint's bind transform, the faces,
    and which joints carry weight; and that two meshes with one key get bit-identical bindings from
    separate binds (so sharing one changes nothing)."""
    from warpdeform.binding import bind_mesh
    from warpdeform.deform import binding_input_key
    from warpdeform.usd import SkelStage as read_stage

    first, second = read_stage(example_path()), read_stage(example_path())
    mesh, skeleton = first.rigs[0].meshes[0], first.rigs[0].skeleton
    key = binding_input_key(mesh, skeleton, "repair")
    assert binding_input_key(second.rigs[0].meshes[0], second.rigs[0].skeleton, "repair") == key
    assert binding_input_key(mesh, skeleton, "closest") != key
    moved = read_stage(example_path()).rigs[0].meshes[0]
    moved.points = moved.points.copy()
    moved.points[7, 1] += 1e-6
    assert binding_input_key(moved, skeleton, "repair") != key
    other = read_stage(example_path()).rigs[0]
    other.skeleton.joint_bind = other.skeleton.joint_bind.copy()
    other.skeleton.joint_bind[-1, 3, 0] += 1e-9
    assert binding_input_key(other.meshes[0], other.skeleton, "repair") != key
    faces = read_stage(example_path()).rigs[0].meshes[0]
    faces.face_vertex_indices = faces.face_vertex_indices[::-1].copy()
    assert binding_input_key(faces, skeleton, "repair") != key
    weights = read_stage(example_path()).rigs[0].meshes[0]
    weights.joint_weights = np.where(weights.joint_indices == weights.joint_indices.max(), 0.0, weights.joint_weights)
    assert binding_input_key(weights, skeleton, "repair") != key
    a = bind_mesh(mesh, skeleton, mode="repair", device="cpu")
    b = bind_mesh(second.rigs[0].meshes[0], second.rigs[0].skeleton, mode="repair", device="cpu")
    np.testing.assert_array_equal(a.vertex_bone, b.vertex_bone)
    np.testing.assert_array_equal(a.vertex_t, b.vertex_t)
    np.testing.assert_array_equal(a.vertex_offset, b.vertex_offset)
