"""End-to-end bakes: layer structure, metadata, skinning switched off, validation, normals, parity."""

import os

import numpy as np
import pytest
from meshes import write_chain_stage
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel
from reference_deform import corner_normals, vertex_normals
from tolerances import EXACT, FLOAT32_ATOL, NORMAL_ATOL, USDSKEL_PARITY_RELATIVE
from usd_checks import file_hash, folder_listing, skinning_targets, validation_issues, world_points

from warpdeform import bake


@pytest.fixture(scope="module")
def baked_example(tmp_path_factory):
    """The packaged example baked once with the default method, as text so it can be inspected."""
    from warpdeform.cli import example_path

    folder = tmp_path_factory.mktemp("bake")
    output = str(folder / "arm.baked.usda")
    report = bake(example_path(), output)
    return example_path(), output, report


def test_layer_sublayers_input_and_holds_only_overs(baked_example):
    """Verify the output sublayers the input by a relative path and every prim spec is an over."""
    source, output, _ = baked_example
    layer = Sdf.Layer.FindOrOpen(output)
    assert list(layer.subLayerPaths) == [os.path.relpath(source, os.path.dirname(output))]
    specs = []
    layer.Traverse(layer.pseudoRoot.path, lambda p: specs.append(p) if p.IsPrimPath() else None)
    assert specs
    for path in specs:
        assert layer.GetPrimAtPath(path).specifier == Sdf.SpecifierOver, path


def test_stage_metadata_is_copied(baked_example):
    """Verify up axis, meters per unit, default prim, time range and rates come from the source."""
    source, output, _ = baked_example
    src = Usd.Stage.Open(source)
    layer = Sdf.Layer.FindOrOpen(output)
    assert layer.pseudoRoot.GetInfo("upAxis") == UsdGeom.GetStageUpAxis(src)
    assert layer.pseudoRoot.GetInfo("metersPerUnit") == UsdGeom.GetStageMetersPerUnit(src) == 0.1
    assert layer.defaultPrim == "TwistingArm"
    assert (layer.startTimeCode, layer.endTimeCode) == (1.0, 48.0)
    assert layer.timeCodesPerSecond == src.GetTimeCodesPerSecond()
    assert layer.framesPerSecond == src.GetFramesPerSecond()


def test_points_and_extent_sampled_at_frames_and_keys(baked_example):
    """Verify every frame 1..48 plus the key 24.5 is sampled, and extents bound the points."""
    _, output, report = baked_example
    stage = Usd.Stage.Open(output)
    for mesh_path in ("/TwistingArm/Arm", "/TwistingArm/Bracelet"):
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path))
        times = mesh.GetPointsAttr().GetTimeSamples()
        assert times == [float(t) for t in range(1, 25)] + [24.5] + [float(t) for t in range(25, 49)]
        assert mesh.GetExtentAttr().GetTimeSamples() == times
        for time in (1.0, 24.5, 40.0):
            points = np.array(mesh.GetPointsAttr().Get(time))
            extent = np.array(mesh.GetExtentAttr().Get(time))
            np.testing.assert_array_equal(extent, [points.min(0), points.max(0)])
    assert report.sample_count == 49


def test_skinning_is_switched_off(baked_example):
    """Verify each baked mesh has an empty skel:skeleton, so UsdSkel no longer skins it."""
    source, output, _ = baked_example
    assert sorted(skinning_targets(source)) == ["/TwistingArm/Arm", "/TwistingArm/Bracelet"]
    assert skinning_targets(output) == []
    stage = Usd.Stage.Open(output)
    for mesh_path in ("/TwistingArm/Arm", "/TwistingArm/Bracelet"):
        rel = UsdSkel.BindingAPI(stage.GetPrimAtPath(mesh_path)).GetSkeletonRel()
        assert rel.HasAuthoredTargets() and rel.GetTargets() == []
    assert stage.GetPrimAtPath("/TwistingArm").IsA(UsdSkel.Root)  # not retyped, unlike BakeSkinning


def test_validation_adds_no_issue(baked_example):
    """Verify every pxr.UsdValidation validator finds nothing new in the composed output."""
    source, output, _ = baked_example
    assert validation_issues(output) - validation_issues(source) == set()


def test_normals_are_recomputed_not_stale(baked_example):
    """Verify faceVarying (indexed) and vertex normals are recomputed from the baked points; the arm's
    faceVarying primvar is written indexed, one value per smoothing group each frame and the corners'
    indices once."""
    _, output, _ = baked_example
    stage = Usd.Stage.Open(output)
    arm = UsdGeom.Mesh(stage.GetPrimAtPath("/TwistingArm/Arm"))
    primvar = UsdGeom.PrimvarsAPI(arm.GetPrim()).GetPrimvar("normals")
    assert primvar.GetInterpolation() == "faceVarying"
    assert arm.GetNormalsAttr().Get(12.0) is None  # the weaker normals attribute is blocked too
    counts = np.array(arm.GetFaceVertexCountsAttr().Get())
    indices = np.array(arm.GetFaceVertexIndicesAttr().Get())
    assert primvar.IsIndexed() and primvar.GetIndicesAttr().GetNumTimeSamples() == 0
    normal_index = np.array(primvar.GetIndices())
    assert len(normal_index) == counts.sum() and normal_index.min() == 0
    # 1 944 smoothing groups for 7 536 corners: every value is used, none twice.
    assert len(primvar.Get(12.0)) == normal_index.max() + 1 == len(np.unique(normal_index)) < len(normal_index) / 3
    rest_source = Usd.Stage.Open(stage.GetRootLayer().subLayerPaths[0] if os.path.isabs(stage.GetRootLayer().subLayerPaths[0])
                                 else os.path.join(os.path.dirname(output), stage.GetRootLayer().subLayerPaths[0]))
    rest_corner = np.array(UsdGeom.PrimvarsAPI(rest_source.GetPrimAtPath("/TwistingArm/Arm")).GetPrimvar("normals").ComputeFlattened())
    for time in (1.0, 24.5):
        points = np.array(arm.GetPointsAttr().Get(time), dtype=float)
        expected = corner_normals(points, counts, indices, rest_corner)
        np.testing.assert_allclose(np.array(primvar.ComputeFlattened(time)), expected, rtol=EXACT, atol=NORMAL_ATOL)
    bracelet = UsdGeom.Mesh(stage.GetPrimAtPath("/TwistingArm/Bracelet"))
    points = np.array(bracelet.GetPointsAttr().Get(30.0), dtype=float)
    expected = vertex_normals(points, np.array(bracelet.GetFaceVertexCountsAttr().Get()),
                              np.array(bracelet.GetFaceVertexIndicesAttr().Get()))
    np.testing.assert_allclose(np.array(bracelet.GetNormalsAttr().Get(30.0)), expected, rtol=EXACT, atol=NORMAL_ATOL)


def _example_with_normals(path: str, how: str) -> str:
    """The packaged example flattened into ``path`` with the arm's faceVarying normals authored ``how``:
    ``indexed`` (as packaged), ``flat`` (primvars:normals, one value per corner) or ``attribute`` (the
    plain ``normals`` attribute, which cannot be indexed)."""
    from warpdeform.cli import example_path

    layer = Usd.Stage.Open(example_path()).Flatten()
    stage = Usd.Stage.Open(layer)
    arm = UsdGeom.Mesh(stage.GetPrimAtPath("/TwistingArm/Arm"))
    primvar = UsdGeom.PrimvarsAPI(arm.GetPrim()).GetPrimvar("normals")
    corner = primvar.ComputeFlattened()
    if how != "indexed":
        primvar.BlockIndices()
        primvar.Set(corner)
    if how == "attribute":
        arm.GetPrim().RemoveProperty("primvars:normals")
        arm.GetPrim().RemoveProperty("primvars:normals:indices")
        arm.CreateNormalsAttr(corner)
        arm.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    layer.Export(path)
    return path


@pytest.mark.parametrize("how", ["indexed", "flat", "attribute"])
def test_indexed_normals_read_as_the_flat_bake(tmp_path, monkeypatch, how):
    """Verify a bake writing faceVarying normals indexed gives, through ComputeFlattened, the flat bake's
    normals bit for bit at every time, for an indexed and a flat ``primvars:normals`` source, and that a
    plain ``normals`` attribute is written flat (it cannot be indexed)."""
    import warpdeform.deform.geometry as geometry

    source = _example_with_normals(str(tmp_path / f"arm_{how}.usda"), how)
    outputs = {}
    for indexed in (True, False):
        monkeypatch.setattr(geometry, "INDEXED_NORMALS", indexed)
        outputs[indexed] = str(tmp_path / f"arm_{how}_{indexed}.usdc")
        bake(source, outputs[indexed], method="attach")
    stages = {k: Usd.Stage.Open(v) for k, v in outputs.items()}
    normals = {}
    for indexed, stage in stages.items():
        prim = stage.GetPrimAtPath("/TwistingArm/Arm")
        if how == "attribute":
            assert not UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals").HasAuthoredValue()
            normals[indexed] = UsdGeom.Mesh(prim).GetNormalsAttr()
            continue
        primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
        assert primvar.IsIndexed() == indexed and primvar.GetInterpolation() == "faceVarying"
        normals[indexed] = primvar
    times = stages[False].GetPrimAtPath("/TwistingArm/Arm").GetAttribute("points").GetTimeSamples()
    assert len(times) == 49
    for time in times:
        if how == "attribute":
            flat, ours = (np.array(normals[k].Get(time)) for k in (False, True))
        else:
            flat, ours = (np.array(normals[k].ComputeFlattened(time)) for k in (False, True))
        assert flat.shape == (7536, 3) and ours.tobytes() == flat.tobytes(), time
    if how != "attribute":
        assert os.path.getsize(outputs[True]) < 0.6 * os.path.getsize(outputs[False])


def test_lbs_bake_matches_usdskel_bake_skinning(tmp_path):
    """Verify our lbs bake equals UsdSkel.BakeSkinning in world space at every time code of the example."""
    from warpdeform.cli import example_path

    ours = str(tmp_path / "ours.usdc")
    bake(example_path(), ours, method="lbs")
    theirs_layer = Sdf.Layer.CreateNew(str(tmp_path / "theirs.usda"))
    theirs_layer.subLayerPaths.append(example_path())
    theirs_layer.Save()
    theirs = Usd.Stage.Open(theirs_layer)
    assert UsdSkel.BakeSkinning(theirs.Traverse(), Gf.Interval(1.0, 48.0))
    mine = Usd.Stage.Open(ours)
    for mesh_path in ("/TwistingArm/Arm", "/TwistingArm/Bracelet"):
        # BakeSkinning samples the animation keys (the rigid bracelet as an animated transform); ours
        # holds those times too, plus every frame.
        ours_times = UsdGeom.Mesh(mine.GetPrimAtPath(mesh_path)).GetPointsAttr().GetTimeSamples()
        prim = theirs.GetPrimAtPath(mesh_path)
        times = UsdGeom.Mesh(prim).GetPointsAttr().GetTimeSamples() or UsdGeom.Xformable(prim).GetTimeSamples()
        assert len(times) == 9 and set(times) <= set(ours_times)
        rest = world_points(Usd.Stage.Open(example_path()), mesh_path, 1.0)
        diag = np.linalg.norm(rest.max(0) - rest.min(0))
        for time in times:
            error = np.abs(world_points(mine, mesh_path, time) - world_points(theirs, mesh_path, time)).max()
            assert error <= USDSKEL_PARITY_RELATIVE * diag, (mesh_path, time, error / diag)


@pytest.mark.parametrize(("extension", "header"), [(".usda", b"#usda"), (".usdc", b"PXR-USDC"), (".usd", b"PXR-USDC")])
def test_output_format_follows_extension(tmp_path, extension, header):
    """Verify .usda is text and .usdc/.usd are crate files, and no temporary file is left."""
    source = write_chain_stage(tmp_path / "in.usda")
    output = tmp_path / f"out{extension}"
    bake(source, str(output))
    assert output.read_bytes().startswith(header)
    assert folder_listing(str(tmp_path)) == sorted(["in.usda", f"out{extension}"])


def test_input_is_never_modified(tmp_path):
    """Verify baking leaves the input byte for byte unchanged."""
    source = write_chain_stage(tmp_path / "in.usda")
    before = file_hash(source)
    bake(source, str(tmp_path / "out.usdc"), method="attach")
    bake(source, str(tmp_path / "out.usdc"), method="dqs", force=True)
    assert file_hash(source) == before


def test_several_skeletons_are_all_baked(tmp_path):
    """Verify a stage with two SkelRoots gets baked points for both meshes."""
    write_chain_stage(tmp_path / "a.usda", root_name="A")
    write_chain_stage(tmp_path / "b.usda", root_name="B", joint_x=(0.0, 1.0, 2.0, 3.0), bend=1.0)
    layer = Sdf.Layer.CreateNew(str(tmp_path / "both.usda"))
    layer.subLayerPaths[:] = ["a.usda", "b.usda"]
    layer.Save()
    report = bake(str(tmp_path / "both.usda"), str(tmp_path / "both.baked.usda"))
    assert sorted(m["path"] for m in report.meshes) == ["/A/Tube", "/B/Tube"]
    stage = Usd.Stage.Open(str(tmp_path / "both.baked.usda"))
    for path in ("/A/Tube", "/B/Tube"):
        assert UsdGeom.Mesh(stage.GetPrimAtPath(path)).GetPointsAttr().GetNumTimeSamples() == 3


def test_skel_root_extent_is_updated_when_authored(tmp_path):
    """Verify an authored SkelRoot extent gets baked samples that bound every baked mesh."""
    source = write_chain_stage(tmp_path / "in.usda")
    stage = Usd.Stage.Open(source)
    UsdGeom.Boundable(stage.GetPrimAtPath("/Rig")).CreateExtentAttr([(-1, -1, -1), (1, 1, 1)])
    stage.GetRootLayer().Save()
    bake(source, str(tmp_path / "out.usda"))
    out = Usd.Stage.Open(str(tmp_path / "out.usda"))
    extent = np.array(UsdGeom.Boundable(out.GetPrimAtPath("/Rig")).GetExtentAttr().Get(3.0))
    points = world_points(out, "/Rig/Tube", 3.0)
    assert np.all(points.min(0) >= extent[0] - FLOAT32_ATOL) and np.all(points.max(0) <= extent[1] + FLOAT32_ATOL)


def test_attach_bake_on_the_device(tmp_path, device):
    """Verify a bake on each test device equals the CPU bake within float32 rounding."""
    source = write_chain_stage(tmp_path / "in.usda")
    bake(source, str(tmp_path / "cpu.usdc"), device="cpu")
    bake(source, str(tmp_path / "dev.usdc"), device=device)
    a, b = Usd.Stage.Open(str(tmp_path / "cpu.usdc")), Usd.Stage.Open(str(tmp_path / "dev.usdc"))
    for time in (1.0, 2.0, 3.0):
        np.testing.assert_allclose(world_points(b, "/Rig/Tube", time), world_points(a, "/Rig/Tube", time), rtol=EXACT,
                                   atol=FLOAT32_ATOL)


# -- per-frame host cost (issue 14): batched reads and the CPU extent give the values they replaced -----


def _sequential_bounds(points: np.ndarray) -> np.ndarray:
    """The obvious reference of an extent: one pass over the points in order from +-inf, keeping the
    earlier value on ties (so the first zero's sign) and skipping NaN, as Warp's min/max do."""
    low = np.full(3, np.inf, np.float32)
    high = np.full(3, -np.inf, np.float32)
    for point in points:
        for axis, x in enumerate(point):
            if x < low[axis]:
                low[axis] = x
            if x > high[axis]:
                high[axis] = x
    return np.stack([low, high])


def test_extent_parts_fold_to_the_sequential_bounds(device):
    """Verify extents (parts on every core or CUDA thread, folded on the host) have the bits of one
    sequential pass, signed zeros and NaN included, at sizes around the part sizes, alone and as a frame
    of a block."""
    import warp as wp

    from warpdeform.deform.geometry import MeshGeometry
    from warpdeform.types import SkinnedMesh

    device = wp.get_device(device)
    rng = np.random.default_rng(0)
    for trial, count in enumerate((1, 5, 256, 257, 4096, 4097, 3273, 70_000, 9000, 1, 8193)):
        points = rng.normal(size=(count, 3)).astype(np.float32)
        if trial % 2 == 0:  # zeros of both signs at the minimum or maximum
            points = np.abs(points) * (1 if trial % 4 == 0 else -1)
            points[rng.integers(0, count, 40)] = 0.0
            points[rng.integers(0, count, 40)] = -0.0
        if trial % 3 == 0:
            points[rng.integers(0, count, 9), rng.integers(0, 3)] = np.nan
        if trial == 9:
            points[:, 1] = np.nan
        mesh = SkinnedMesh(path="/M", points=points, face_vertex_counts=np.zeros(0, np.int32),
                           face_vertex_indices=np.zeros(0, np.int32), left_handed=False, geom_bind=np.eye(4),
                           joint_indices=np.zeros((count, 1), np.int32), joint_weights=np.ones((count, 1), np.float32))
        expected = _sequential_bounds(points)
        got = MeshGeometry(mesh, device, with_normals=False).extent(wp.array(points, dtype=wp.vec3, device=device))
        assert got.tobytes() == expected.tobytes(), (count, got, expected)
        # As the second frame of a block (the first frame another set of points): the same bits.
        other = rng.normal(size=(count, 3)).astype(np.float32)
        block = wp.array(np.concatenate([other, points]), dtype=wp.vec3, device=device)
        both = MeshGeometry(mesh, device, with_normals=False, frames=2).block_extents(block, 2)
        assert both[1].tobytes() == expected.tobytes() and both[0].tobytes() == _sequential_bounds(other).tobytes(), count


def test_batched_transform_reads_equal_the_per_time_reads(tmp_path):
    """Verify the batched joint, control and skeleton-to-mesh reads equal the per-time ones, with an animated
    mesh transform (read per time) and a static one (read once)."""
    from warpdeform.rigs import rotation_matrix, translation_matrix
    from warpdeform.usd import SkelStage

    source = write_chain_stage(tmp_path / "in.usda", mesh_xform=rotation_matrix([0, 0, 1], 0.3) @ translation_matrix([1, 2, 3]))
    stage = Usd.Stage.Open(source)
    op = UsdGeom.Xformable(stage.GetPrimAtPath("/Rig/Tube")).AddTranslateOp(opSuffix="wobble")
    for t, x in ((1.0, 0.0), (3.0, 2.5)):
        op.Set(Gf.Vec3d(x, 0.0, 0.0), t)
    stage.GetRootLayer().Save()
    for path, animated in ((source, True), (write_chain_stage(tmp_path / "still.usda"), False)):
        rigs = SkelStage(path)
        times = [1.0, 1.5, 2.0, 3.0]
        to_mesh = rigs.skel_to_mesh_samples(0, 0, times)
        assert to_mesh.shape == (4, 4, 4)
        assert (to_mesh[0].tobytes() != to_mesh[-1].tobytes()) == animated
        for i, t in enumerate(times):
            assert to_mesh[i].tobytes() == rigs.skel_to_mesh(0, 0, t).tobytes()
            assert rigs.mesh_to_root_samples(0, 0, times)[i].tobytes() == rigs.mesh_to_root(0, 0, t).tobytes()
            assert rigs.joint_transform_samples(0, times)[i].tobytes() == rigs.joint_transforms(0, t).tobytes()
        assert rigs.joint_control_samples(0, times) == [None] * 4


def test_fast_vec3f_arrays_equal_from_numpy():
    """Verify the memmove-filled Vt arrays the writers author hold FromNumpy's bits, for float32 and float64
    input, and that two arrays never share storage."""
    from pxr import Vt

    from warpdeform.usd.layers import _FAST_FILL, vec3f_array

    assert _FAST_FILL  # the fast route is in use with this usd-core
    rng = np.random.default_rng(0)
    for count in (1, 3273, 100_000):
        for dtype in (np.float32, np.float64):
            values = rng.normal(size=(count, 3)).astype(dtype)
            first, second = vec3f_array(values), vec3f_array(values[::-1])
            assert np.asarray(first).tobytes() == np.asarray(Vt.Vec3fArray.FromNumpy(values.astype(np.float32))).tobytes()
            assert np.asarray(second).tobytes() == values[::-1].astype(np.float32).tobytes()
    assert len(vec3f_array(np.zeros((0, 3), np.float32))) == 0
