"""Meshes deformed in groups (issue 14, item 3): a bake deforms the meshes that share a group key with one
deformer and one geometry over their concatenated vertices (``warpdeform.jobs.bake.GROUP_MESHES``), and
every mesh's points, normals and extents are bit for bit what a deformer of its own gives: several
characters with different skeletons and mesh sizes, per-rig joint controls, faceVarying normals beside
meshes without, a mesh with stored surface edits (alone, a frame at a time), every method, any block size,
one sample, and a batch chunk's replayed history."""

from __future__ import annotations

import dataclasses
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from meshes import write_chain_stage
from pxr import Sdf, Usd, UsdGeom, Vt
from test_bake_clips import assert_same_composed_values

import warpdeform as wd
from warpdeform.cli import example_path
from warpdeform.usd import CONTROL_ATTRIBUTES, author_crowd_stage, write_surface_edits

EXAMPLES = Path(example_path()).parent
"""The packaged examples' folder."""


def _write_controls(path) -> None:
    """Animated thickness and bulge keys on the chain stage at ``path`` (3 joints, frames 1-12)."""
    stage = Usd.Stage.Open(str(path))
    skeleton = stage.GetPrimAtPath("/A/Skeleton")
    thickness = skeleton.CreateAttribute(CONTROL_ATTRIBUTES["thickness"], Sdf.ValueTypeNames.FloatArray)
    bulge = skeleton.CreateAttribute(CONTROL_ATTRIBUTES["bulge"], Sdf.ValueTypeNames.FloatArray)
    width = skeleton.CreateAttribute(CONTROL_ATTRIBUTES["bulge_width"], Sdf.ValueTypeNames.FloatArray)
    for time, scale, amount in ((1.0, 1.0, 0.0), (3.0, 1.4, 0.0), (5.0, 1.0, 0.3), (9.0, 0.8, -0.2), (12.0, 1.0, 0.0)):
        thickness.Set(Vt.FloatArray([scale, 1.0, 1.0]), time)
        bulge.Set(Vt.FloatArray([amount, amount, 0.0]), time)
        width.Set(Vt.FloatArray([0.3, 0.3, 0.3]), time)
    stage.GetRootLayer().Save()


def cast_stage(folder) -> str:
    """A stage of several characters, each its own SkelRoot, skeleton and animation: /A a 3-joint chain
    with animated joint controls, /B a 4-joint chain of another size, /C0 and /C1 the packaged twisting
    arm (its arm with faceVarying normals, its bracelet with vertex normals) moved apart, /D the packaged finger, /E a chain with a stored surface edit."""
    from warpdeform.sketch.edits import SurfaceEditLayer

    times = tuple(float(t) for t in range(1, 13))
    write_chain_stage(folder / "a.usda", root_name="A", times=times)
    _write_controls(folder / "a.usda")
    write_chain_stage(folder / "b.usda", root_name="B", joint_x=(0.0, 1.5, 2.5, 4.5), times=times, bend=1.0)
    write_chain_stage(folder / "e.usda", root_name="E", times=times, bend=1.3)
    for name in ("twisting_arm.usda", "finger.usda"):
        shutil.copy(EXAMPLES / name, folder / name)
    stage = Usd.Stage.CreateNew(str(folder / "cast.usda"))
    stage.SetStartTimeCode(1.0)
    stage.SetEndTimeCode(12.0)
    stage.SetTimeCodesPerSecond(24.0)
    stage.SetFramesPerSecond(24.0)
    for prim_name, file, shift in (("A", "a.usda", 0.0), ("B", "b.usda", 8.0), ("C0", "twisting_arm.usda", 16.0),
                                   ("C1", "twisting_arm.usda", 24.0), ("D", "finger.usda", 32.0), ("E", "e.usda", 40.0)):
        prim = stage.DefinePrim(f"/{prim_name}")
        prim.GetReferences().AddReference(file)
        UsdGeom.Xformable(prim).AddTranslateOp().Set((shift, 0.0, 0.0))
    stage.GetRootLayer().Save()
    layer = Sdf.Layer.FindOrOpen(str(folder / "cast.usda"))
    rng = np.random.default_rng(0)
    edit = SurfaceEditLayer("bump", np.arange(0, 60, 3), rng.normal(scale=0.05, size=(20, 3)),
                            weight_samples=((1.0, 0.0), (12.0, 1.0)))
    write_surface_edits(layer, "/E/Tube", [edit])
    layer.Save()
    return str(folder / "cast.usda")


def _bake(monkeypatch, source: str, output: str, *, grouped: bool, block: int | None = None, **options):
    """``wd.bake`` with meshes grouped or each alone (and at most ``block`` frames a block); returns the
    report and how many deformers the bake made."""
    bake_module = sys.modules["warpdeform.jobs.bake"]
    made = []

    def counting_make_deformer(*args, **kwargs):
        made.append(args)
        return original(*args, **kwargs)

    original = bake_module.make_deformer
    monkeypatch.setattr(bake_module, "GROUP_MESHES", grouped)
    monkeypatch.setattr(bake_module, "make_deformer", counting_make_deformer)
    if block is not None:
        monkeypatch.setattr(bake_module, "MAX_BLOCK_FRAMES", block)
    try:
        report = wd.bake(source, output, device="cpu", **options)
    finally:
        monkeypatch.undo()
    return report, len(made)


@pytest.mark.parametrize("method", ["attach", "lbs", "dqs"])
def test_a_cast_of_characters_bakes_the_same_bits_grouped(tmp_path, monkeypatch, method):
    """Verify every mesh of the cast stage bakes the same points, normals and extents grouped as alone,
    with blocks of 64 and of 5 frames (a block boundary inside the animation), and that grouping made
    fewer deformers: per group key one, plus one for the mesh with edits."""
    source = cast_stage(tmp_path)
    alone, alone_deformers = _bake(monkeypatch, source, str(tmp_path / "alone.usdc"), grouped=False, method=method)
    mesh_count = len(alone.meshes)
    assert mesh_count == 8 and alone_deformers == mesh_count  # the arm has two meshes
    assert [entry.get("edits") for entry in alone.meshes].count(["bump"]) == 1
    for block in (64, 5):
        output = str(tmp_path / f"grouped{block}.usdc")
        grouped, deformers = _bake(monkeypatch, source, output, grouped=True, block=block, method=method)
        # The chains (no normals) in one group, the arms (faceVarying normals) and the finger by their
        # normals, the edited chain alone.
        assert deformers < mesh_count, deformers
        assert grouped.meshes == alone.meshes
        assert assert_same_composed_values(str(tmp_path / "alone.usdc"), output) > 0, block


def test_the_cast_bakes_differ_per_character(tmp_path, monkeypatch):
    """Verify the comparison above compares different values: the two arms differ from the chains, the
    controlled chain /A differs from the plain /E in thickness, and the edit moves /E from an unedited bake."""
    source = cast_stage(tmp_path)
    _bake(monkeypatch, source, str(tmp_path / "grouped.usdc"), grouped=True)
    baked = Usd.Stage.Open(str(tmp_path / "grouped.usdc"))
    a = np.asarray(baked.GetAttributeAtPath("/A/Tube.points").Get(3.0))
    e = np.asarray(baked.GetAttributeAtPath("/E/Tube.points").Get(3.0))
    assert a.shape == e.shape and not np.array_equal(a, e)
    plain = write_chain_stage(tmp_path / "plain_e.usda", root_name="E", times=tuple(float(t) for t in range(1, 13)),
                              bend=1.3)
    wd.bake(plain, str(tmp_path / "plain_e.usdc"), device="cpu")
    plain_stage = Usd.Stage.Open(str(tmp_path / "plain_e.usdc"))
    unedited = np.asarray(plain_stage.GetAttributeAtPath("/E/Tube.points").Get(12.0))
    edited = np.asarray(baked.GetAttributeAtPath("/E/Tube.points").Get(12.0))
    assert not np.array_equal(edited, unedited)


@pytest.mark.parametrize("method", ["attach", "dqs"])
def test_one_sample_and_a_replayed_history_bake_the_same_bits_grouped(tmp_path, monkeypatch, method):
    """Verify a one-sample bake (one-frame blocks: a group still launches its block kernels) and a batch
    chunk that replays frames 1-6 before sampling 7-12 (``history``) are the same grouped as alone."""
    source = cast_stage(tmp_path)
    for name, options in (("one", {"frames": "6"}),
                          ("chunk", {"time_codes": [7.0, 8.0, 9.0, 10.0, 11.0, 12.0],
                                     "history": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]})):
        alone_path, grouped_path = str(tmp_path / f"{name}_alone.usdc"), str(tmp_path / f"{name}_grouped.usdc")
        alone, _ = _bake(monkeypatch, source, alone_path, grouped=False, method=method, **options)
        _, deformers = _bake(monkeypatch, source, grouped_path, grouped=True, method=method, **options)
        assert deformers < len(alone.meshes)
        assert assert_same_composed_values(alone_path, grouped_path) > 0, name


def test_a_crowd_is_one_group_per_mesh_of_its_character(tmp_path, monkeypatch):
    """Verify a crowd of 12 references to the packaged arm bakes with two deformers (the arm's arms, with
    faceVarying normals, and its bracelets, with vertex normals), the same bits as a deformer per mesh."""
    shutil.copy(example_path(), tmp_path / "arm.usda")
    source = str(tmp_path / "crowd.usda")
    author_crowd_stage(source, "arm.usda", 12, offset=(10.0, 0.5, 0.0))
    for method in ("attach", "lbs"):
        alone_path, grouped_path = str(tmp_path / f"{method}_alone.usdc"), str(tmp_path / f"{method}_grouped.usdc")
        alone, alone_deformers = _bake(monkeypatch, source, alone_path, grouped=False, method=method)
        _, deformers = _bake(monkeypatch, source, grouped_path, grouped=True, method=method)
        assert alone_deformers == len(alone.meshes) == 24 and deformers == 2
        assert assert_same_composed_values(alone_path, grouped_path) > 0, method


def _points_mesh(points: np.ndarray, path: str):
    """A mesh of ``points`` without faces (extents only)."""
    from warpdeform.types import SkinnedMesh

    count = len(points)
    return SkinnedMesh(path=path, points=points, face_vertex_counts=np.zeros(0, np.int32),
                       face_vertex_indices=np.zeros(0, np.int32), left_handed=False, geom_bind=np.eye(4),
                       joint_indices=np.zeros((count, 1), np.int32), joint_weights=np.ones((count, 1), np.float32))


def test_group_extents_are_each_meshs_sequential_bounds():
    """Verify a group's extents (each mesh's parts folded on their own) have, per mesh and frame, the bits
    of one sequential pass over that mesh's points (signed zeros and NaN included; sizes around the part
    size, a mesh without points between them: zeros)."""
    import warp as wp
    from test_bake import _sequential_bounds

    from warpdeform.deform import MeshGeometry

    device = wp.get_device("cpu")
    rng = np.random.default_rng(1)
    frames, counts = 2, (5, 4097, 0, 4096, 300)
    points = [rng.normal(size=(frames, count, 3)).astype(np.float32) for count in counts]
    points[1] = np.abs(points[1])
    points[1][:, rng.integers(0, 4097, 30)] = -0.0  # the minimum a zero of either sign, first one -0
    points[1][:, rng.integers(0, 4097, 30)] = 0.0
    points[3][1, 17, 2] = np.nan
    meshes = [_points_mesh(p[0], f"/M{k}") for k, p in enumerate(points)]
    geometry = MeshGeometry(meshes, device, with_normals=False, frames=frames)
    block = np.concatenate([np.concatenate([p[f] for p in points]) for f in range(frames)])
    extents = geometry.block_mesh_extents(wp.array(block, dtype=wp.vec3, device=device), frames)
    assert extents.shape == (frames, len(counts), 2, 3)
    for k, p in enumerate(points):
        for f in range(frames):
            expected = _sequential_bounds(p[f]) if len(p[f]) else np.zeros((2, 3), np.float32)
            assert extents[f, k].tobytes() == expected.tobytes(), (k, f, extents[f, k], expected)


def test_group_normals_are_each_meshs_own():
    """Verify a group's normals (faces, corners and smoothing groups offset into one set of arrays) are, per
    mesh, the bits of the mesh's own geometry: the packaged arm's faceVarying arm twice, and its
    vertex-normal bracelet with the finger's mesh (no authored normals: per point, +z where none)."""
    import warp as wp

    from warpdeform.deform import MeshGeometry
    from warpdeform.usd import SkelStage

    device = wp.get_device("cpu")
    arm = SkelStage(example_path()).rigs[0].meshes
    finger = SkelStage(str(EXAMPLES / "finger.usda")).rigs[0].meshes
    rng = np.random.default_rng(2)
    for meshes in ([arm[0], arm[0]], [arm[1], *finger]):
        geometry = MeshGeometry(meshes, device, with_normals=True, frames=2)
        posed = [(m.points[None] + 0.1 * rng.normal(size=(2, m.point_count, 3))).astype(np.float32) for m in meshes]
        block = np.concatenate([np.concatenate([p[f] for p in posed]) for f in range(2)])
        normals = geometry.block_normals(wp.array(block, dtype=wp.vec3, device=device), 2).copy()
        for k, (mesh, p) in enumerate(zip(meshes, posed, strict=True)):
            alone = MeshGeometry(mesh, device, with_normals=True, frames=2)
            expected = alone.block_normals(wp.array(p.reshape(-1, 3), dtype=wp.vec3, device=device), 2)
            assert normals[:, geometry.elements.rows(k)].tobytes() == expected.tobytes(), k


def test_indexed_normals_expand_to_the_flat_ones():
    """Verify indexed faceVarying normals (one per smoothing group; the default for primvars:normals) give,
    expanded through ``normal_indices``, the flat per-corner normals bit for bit, per mesh of a group and
    frame of a block; where a group's faces cancel (a frame collapsed to one point) each group takes its
    first corner's authored normal, each flat corner its own, which differ by under 1e-4."""
    import warp as wp

    from warpdeform.deform import MeshGeometry, normal_indices
    from warpdeform.usd import SkelStage

    device = wp.get_device("cpu")
    arm = SkelStage(example_path()).rigs[0].meshes[0]
    meshes = [arm, arm]
    indexed = MeshGeometry(meshes, device, with_normals=True, frames=2)
    flat = MeshGeometry(meshes, device, with_normals=True, frames=2, indexed=False)
    assert indexed.indexed and not flat.indexed
    groups = indexed.elements.total // 2
    assert flat.elements.total == 2 * 7536 and groups < 7536 / 3
    rng = np.random.default_rng(3)
    moved = (arm.points + 0.05 * rng.normal(size=arm.points.shape)).astype(np.float32)
    collapsed = np.zeros_like(arm.points)
    block = np.concatenate([moved, moved[::-1].copy(), collapsed, collapsed])
    points = wp.array(block, dtype=wp.vec3, device=device)
    ours = indexed.block_normals(points, 2).copy()
    theirs = flat.block_normals(points, 2).copy()
    rest = arm.normals.rest_normals
    for k in range(2):
        index = indexed.normal_indices(k)
        assert np.array_equal(index, normal_indices(arm)) and flat.normal_indices(k) is None
        corner = ours[:, indexed.elements.rows(k)][:, index]
        assert corner[0].tobytes() == theirs[0, flat.elements.rows(k)].tobytes(), k
        assert np.array_equal(theirs[1, flat.elements.rows(k)], rest)
        first = np.array([np.flatnonzero(index == g)[0] for g in range(index.max() + 1)])
        assert np.array_equal(ours[1, indexed.elements.rows(k)], rest[first])
        assert np.abs(corner[1] - rest).max() < 1e-4


@pytest.mark.parametrize("method", ["attach", "lbs", "dqs"])
def test_a_group_deformer_gives_each_mesh_its_own_deformers_bits(tmp_path, method):
    """Verify the API: one deformer over two characters' meshes (a 3- and a 4-joint chain, different sizes)
    gives, per mesh, the bits of the mesh's own deformer, for a block of frames (deform_block) and for one
    frame (deform, which a group runs as a one-frame block), each mesh through its own skel -> mesh transform."""
    from warpdeform.usd import SkelStage

    paths = [write_chain_stage(tmp_path / "a.usda", root_name="A", times=(1.0, 2.0, 3.0, 4.0)),
             write_chain_stage(tmp_path / "b.usda", root_name="B", joint_x=(0.0, 1.0, 2.5, 3.0),
                               times=(1.0, 2.0, 3.0, 4.0), bend=1.1)]
    stages = [SkelStage(path) for path in paths]
    skeletons = [stage.rigs[0].skeleton for stage in stages]
    meshes = [stage.rigs[0].meshes[0] for stage in stages]
    times = [1.0, 2.0, 3.0, 4.0]
    joints = [stage.joint_transform_samples(0, times) for stage in stages]
    shift = np.eye(4)
    shift[3, :3] = (0.5, -2.0, 1.0)  # mesh B somewhere else than its skeleton (row-vector translation)
    to_mesh = [stages[0].skel_to_mesh_samples(0, 0, times), stages[1].skel_to_mesh_samples(0, 0, times) @ shift]
    group = wd.make_deformer(method, skeletons, meshes, device="cpu", frames=len(times))
    assert group.mesh_count == 2 and group.joint_count == sum(s.joint_count for s in skeletons)
    group.deform_block(np.concatenate(joints, axis=1), np.stack(to_mesh, axis=1))
    grouped = group.download_block(len(times)).copy()
    one_frame = group.deform(np.concatenate(joints, axis=1)[2], np.stack(to_mesh, axis=1)[2])
    one_frame = one_frame.numpy().copy()
    for k, (skeleton, mesh) in enumerate(zip(skeletons, meshes, strict=True)):
        alone = wd.make_deformer(method, skeleton, mesh, device="cpu", frames=len(times))
        alone.deform_block(joints[k], to_mesh[k])
        assert grouped[:, group.vertices.rows(k)].tobytes() == alone.download_block(len(times)).tobytes(), k
        alone.deform(joints[k][2], to_mesh[k][2])  # after the same frames (attach's joint state carries over)
        assert one_frame[group.vertices.rows(k)].tobytes() == alone.download().tobytes(), k


def test_a_group_refuses_meshes_it_cannot_hold(tmp_path):
    """Verify a skinning group refuses meshes of different influence counts, and a group's pose needs one
    skel -> mesh transform per mesh."""
    from warpdeform.usd import SkelStage

    stage = SkelStage(write_chain_stage(tmp_path / "a.usda", root_name="A"))
    skeleton, mesh = stage.rigs[0].skeleton, stage.rigs[0].meshes[0]
    wider = dataclasses.replace(mesh, joint_indices=np.pad(mesh.joint_indices, ((0, 0), (0, 1))),
                                joint_weights=np.pad(mesh.joint_weights, ((0, 0), (0, 1))))
    with pytest.raises(ValueError, match="influences per point"):
        wd.make_deformer("lbs", [skeleton, skeleton], [mesh, wider], device="cpu")
    group = wd.make_deformer("lbs", [skeleton, skeleton], [mesh, mesh], device="cpu", frames=2)
    joints = stage.joint_transform_samples(0, [1.0, 2.0])
    with pytest.raises(ValueError, match="skel_to_mesh must have shape"):
        group.deform_block(np.concatenate([joints, joints], axis=1), np.repeat(np.eye(4)[None], 2, axis=0))
