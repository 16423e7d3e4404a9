"""Bakes in blocks of frames (``Deformer.deform_block``) give, bit for bit, what frame-by-frame bakes give:
any block size, per-frame joint controls that change inside a block, twists that unwrap across block
boundaries, meshes with and without surface edits, every method."""

import sys
from pathlib import Path

import numpy as np
import pytest
from meshes import write_chain_stage
from pxr import Sdf, Usd, Vt
from test_bake_clips import assert_same_composed_values

import warpdeform as wd
from warpdeform.cli import example_path
from warpdeform.usd import CONTROL_ATTRIBUTES

BLOCK_SIZES = (1, 3, 7, 64)


def _animated_controls_stage(path) -> str:
    """A bending chain over 12 frames whose thickness and bulge keys change every few frames (frames with
    all controls neutral between them, so a block mixes the kernel's scaled / bulged variants)."""
    write_chain_stage(path, times=tuple(float(t) for t in range(1, 13)))
    stage = Usd.Stage.Open(str(path))
    skeleton = stage.GetPrimAtPath("/Rig/Skeleton")
    thickness = skeleton.CreateAttribute(CONTROL_ATTRIBUTES["thickness"], Sdf.ValueTypeNames.FloatArray)
    bulge = skeleton.CreateAttribute(CONTROL_ATTRIBUTES["bulge"], Sdf.ValueTypeNames.FloatArray)
    width = skeleton.CreateAttribute(CONTROL_ATTRIBUTES["bulge_width"], Sdf.ValueTypeNames.FloatArray)
    for time, scale, amount in ((1.0, 1.0, 0.0), (3.0, 1.4, 0.0), (4.0, 1.0, 0.0), (6.0, 1.0, 0.3), (8.0, 0.7, -0.2),
                                (9.0, 1.0, 0.0), (12.0, 1.2, 0.25)):
        thickness.Set(Vt.FloatArray([scale, 1.0, 1.0]), time)
        bulge.Set(Vt.FloatArray([amount, amount, 0.0]), time)
        width.Set(Vt.FloatArray([0.3, 0.3, 0.3]), time)
    stage.GetRootLayer().Save()
    return str(path)


def _bake_with_blocks(monkeypatch, source: str, output: str, block: int, **options):
    bake_module = sys.modules["warpdeform.jobs.bake"]
    monkeypatch.setattr(bake_module, "MAX_BLOCK_FRAMES", block)
    report = wd.bake(source, output, **options)
    monkeypatch.undo()
    return report


@pytest.mark.parametrize("method", ["attach", "lbs", "dqs"])
def test_block_sizes_bake_the_same_bits(tmp_path, monkeypatch, method):
    """Verify the packaged example (a 340-degree wrist twist) and a chain with per-frame controls bake
    the same values at every sample with blocks of 1, 3, 7 and 64 frames."""
    sources = {"arm": example_path()}
    if method == "attach":
        sources["controls"] = _animated_controls_stage(tmp_path / "controls.usda")
    for name, source in sources.items():
        reference = str(tmp_path / f"{name}_{method}_1.usdc")
        _bake_with_blocks(monkeypatch, source, reference, 1, method=method)
        for block in BLOCK_SIZES[1:]:
            output = str(tmp_path / f"{name}_{method}_{block}.usdc")
            _bake_with_blocks(monkeypatch, source, output, block, method=method)
            assert assert_same_composed_values(reference, output) > 0, (name, block)


def test_controls_change_the_shape_inside_a_block(tmp_path, monkeypatch):
    """Verify the controls' keys reach their own frames inside one block: the thickened frame differs from
    its neutral neighbours (so the comparison above is not of identical frames)."""
    source = _animated_controls_stage(tmp_path / "controls.usda")
    output = str(tmp_path / "out.usdc")
    _bake_with_blocks(monkeypatch, source, output, 64)
    baked, rest_stage = Usd.Stage.Open(output), Usd.Stage.Open(source)
    points = baked.GetPrimAtPath("/Rig/Tube").GetAttribute("points")
    rest = np.asarray(rest_stage.GetPrimAtPath("/Rig/Tube").GetAttribute("points").Get())
    upper = np.abs(rest[:, 0] - 0.5) < 0.1  # on bone j0 -> j1 (which stays put), outside the elbow zone
    radius = {t: np.linalg.norm(np.asarray(points.Get(t))[upper, 1:], axis=1).mean() for t in (3.0, 4.0, 8.0)}
    rest_radius = np.linalg.norm(rest[upper, 1:], axis=1).mean()
    np.testing.assert_allclose([radius[3.0], radius[4.0]], [1.4 * rest_radius, rest_radius], rtol=1e-5)
    assert radius[8.0] < 0.72 * rest_radius  # thickness 0.7, and the bulge of -0.2 takes a little more


def test_block_frame_count_follows_the_memory_budget(monkeypatch):
    """Verify blocks hold as many frames as fit BLOCK_BYTES of points and normals over all meshes (the arm's
    indexed faceVarying normals one per smoothing group, the bracelet's one per point), at least one, at
    most MAX_BLOCK_FRAMES and the bake's samples."""
    from warpdeform.jobs.bake import BLOCK_BYTES, MAX_BLOCK_FRAMES, block_frame_count, frame_normal_count

    source = wd.SkelStage(example_path())
    meshes = [mesh for rig in source.rigs for mesh in rig.meshes]
    assert [(m.point_count, frame_normal_count(m)) for m in meshes] == [(1896, 1944), (128, 128)]
    finger = wd.SkelStage(str(Path(example_path()).with_name("finger.usda"))).rigs[0].meshes[0]
    assert finger.normals is None and frame_normal_count(finger) == 0
    frame_bytes = 12 * (1896 + 1944 + 128 + 128)
    assert block_frame_count(meshes, 1000) == min(MAX_BLOCK_FRAMES, BLOCK_BYTES // frame_bytes)
    assert block_frame_count(meshes, 5) == 5
    monkeypatch.setattr(sys.modules["warpdeform.jobs.bake"], "BLOCK_BYTES", frame_bytes * 3 + 1)
    assert block_frame_count(meshes, 1000) == 3
    monkeypatch.setattr(sys.modules["warpdeform.jobs.bake"], "BLOCK_BYTES", 1)
    assert block_frame_count(meshes, 1000) == 1
