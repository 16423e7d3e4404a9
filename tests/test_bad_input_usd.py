"""Malformed UsdSkel input (issue 10, item 2): every refusal is exit status 2 with exactly one stderr line
naming the file, the prim and the attribute, USD's own diagnostics never printed before it, nothing
written in the output folder and the input unchanged, for bake, bind and compare alike."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from meshes import write_chain_stage
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
from usd_checks import file_hash, folder_listing

from warpdeform.cli import main

SKELETON = "/Rig/Skeleton"
ANIMATION = "/Rig/Skeleton/Animation"
MESH = "/Rig/Tube"


def _argv(command: str, path: str, folder) -> list[str]:
    """The command line of ``command`` on ``path``, writing (if it writes) into ``folder``."""
    if command == "bake":
        return ["bake", path, "-o", str(folder / "out.usdc"), "--quiet"]
    if command == "bind":
        return ["bind", path, "-o", str(folder / "out.binding.usda"), "--quiet"]
    return ["compare", path]


def _assert_refused(tmp_path, argv, capfd, *needles, inputs=()) -> str:
    """Run ``argv`` in-process; check exit 2, one stderr line holding every needle, no stdout, nothing
    new in ``tmp_path`` and every input byte-identical. Returns the line."""
    before = folder_listing(str(tmp_path))
    hashes = {p: file_hash(p) for p in inputs}
    capfd.readouterr()
    status = main(argv)
    captured = capfd.readouterr()
    assert status == 2, captured.err
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("warpdeform: error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert folder_listing(str(tmp_path)) == before
    assert {p: file_hash(p) for p in inputs} == hashes
    return lines[0]


def _chain(tmp_path, name: str, edit=None) -> str:
    """The chain stage of tests/meshes.py written to ``name``, then ``edit(stage)`` applied and saved."""
    path = write_chain_stage(tmp_path / name)
    if edit is not None:
        stage = Usd.Stage.Open(path)
        edit(stage)
        stage.GetRootLayer().Save()
    return path


def _shorten(attr: Usd.Attribute, keep: int) -> None:
    """Keep the first ``keep`` values of ``attr`` at its default and at every time sample."""
    if attr.Get() is not None:
        attr.Set(attr.Get()[:keep])
    for time in attr.GetTimeSamples():
        attr.Set(attr.Get(time)[:keep], time)


# -- the cases listed in issue 10 ----------------------------------------------------------------------


@pytest.mark.parametrize("command", ["bake", "bind", "compare"])
def test_joint_indices_shorter_than_weights(tmp_path, capfd, command):
    """Verify jointIndices shorter than jointWeights (a TypeError traceback before) names the mesh and both
    primvars, in every command."""
    path = _chain(tmp_path, "short.usda", lambda stage: _shorten(
        stage.GetPrimAtPath(MESH).GetAttribute("primvars:skel:jointIndices"), -3))
    line = _assert_refused(tmp_path, _argv(command, path, tmp_path), capfd, path, f"mesh {MESH}",
                           "primvars:skel:jointIndices has 1085 values", "primvars:skel:jointWeights 1088",
                           inputs=[path])
    assert "Traceback" not in line


def test_rotations_shorter_than_joints(tmp_path, capfd):
    """Verify rotations shorter than the animation's joints (USD warned 20 times and the bake wrote the
    rest pose) names the animation, the attribute and the first time."""
    path = _chain(tmp_path, "rot.usda", lambda stage: _shorten(stage.GetPrimAtPath(ANIMATION).GetAttribute("rotations"), 2))
    _assert_refused(tmp_path, _argv("bake", path, tmp_path), capfd, path, f"animation {ANIMATION}",
                    "rotations has 2 values at time 1 for its 3 joints", inputs=[path])


def test_animation_maps_no_joint(tmp_path, capfd):
    """Verify an animation none of whose joints names a skeleton joint (a motionless bake before) is
    refused, naming the animation and the skeleton."""
    path = _chain(tmp_path, "nomap.usda",
                  lambda stage: stage.GetPrimAtPath(ANIMATION).GetAttribute("joints").Set(["x", "x/y", "x/y/z"]))
    _assert_refused(tmp_path, _argv("bake", path, tmp_path), capfd, path, f"animation {ANIMATION}",
                    "none of its 3 joints", f"skeleton {SKELETON}", inputs=[path])


def test_duplicate_joint_names(tmp_path, capfd):
    """Verify duplicate names in a Skeleton's joints (lbs then differed from UsdSkel by 0.9 of the mesh's
    diagonal) are refused, naming the skeleton, the attribute and the name."""
    path = _chain(tmp_path, "dup.usda",
                  lambda stage: stage.GetPrimAtPath(SKELETON).GetAttribute("joints").Set(["j0", "j0/j1", "j0/j1"]))
    _assert_refused(tmp_path, [*_argv("bake", path, tmp_path), "--method", "lbs"], capfd, path,
                    f"skeleton {SKELETON}", "joints names 'j0/j1' twice", inputs=[path])


def _shot(tmp_path, sublayers: list[str]) -> str:
    path = str(tmp_path / "shot.usda")
    layer = Sdf.Layer.CreateNew(path)
    layer.subLayerPaths[:] = sublayers
    layer.Save()
    return path


def test_missing_sublayer_beside_a_present_one(tmp_path, capfd):
    """Verify a stage one of whose sublayers is missing (the rig in the other one baked silently) is
    refused, naming the missing layer and the layer that lists it."""
    rig = _chain(tmp_path, "rig.usda")
    path = _shot(tmp_path, ["./missing_fx.usda", "./rig.usda"])
    _assert_refused(tmp_path, _argv("bake", path, tmp_path), capfd, path, "sublayer",
                    "missing_fx.usda", "shot.usda", "could not be opened", inputs=[path, rig])


def test_only_sublayer_missing(tmp_path, capfd):
    """Verify a file whose only sublayer is missing gives one line (USD's warning was printed before it),
    naming the missing layer rather than the empty stage."""
    path = _shot(tmp_path, ["./missing_rig.usda"])
    line = _assert_refused(tmp_path, _argv("bind", path, tmp_path), capfd, path, "missing_rig.usda",
                           "could not be opened", inputs=[path])
    assert "no SkelRoot" not in line


def test_bind_transforms_mismatch_prints_nothing_before(tmp_path, capfd):
    """Verify a bindTransforms count other than the joint count prints exactly our line (USD's own
    warning came first before), with USD's diagnostic folded into it."""
    path = _chain(tmp_path, "bind.usda", lambda stage: _shorten(stage.GetPrimAtPath(SKELETON).GetAttribute("bindTransforms"), 2))
    line = _assert_refused(tmp_path, _argv("bake", path, tmp_path), capfd, path, f"skeleton {SKELETON}",
                           "bindTransforms has 2 matrices for its 3 joints", inputs=[path])
    assert "[USD: " in line and "does not match the number of joints" in line


def test_bind_transforms_mismatch_in_a_process(tmp_path):
    """Verify the same through a real process: the C++ library's stderr carries nothing but our line."""
    path = _chain(tmp_path, "bind.usda", lambda stage: _shorten(stage.GetPrimAtPath(SKELETON).GetAttribute("bindTransforms"), 2))
    out = tmp_path / "out"
    out.mkdir()
    digest = file_hash(path)
    # cwd: not the checkout, whose warpdeform/ (without kernels/) would shadow the installed package.
    result = subprocess.run([sys.executable, "-m", "warpdeform", "bake", path, "-o", str(out / "x.usdc")],
                            capture_output=True, text=True, timeout=120, check=False, cwd=out)
    assert result.returncode == 2, result.stderr
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("warpdeform: error: ") and "bindTransforms" in lines[0], result.stderr
    assert os.listdir(out) == [] and file_hash(path) == digest


def test_verbose_prints_usd_diagnostics_after_the_line(tmp_path, capfd):
    """Verify --verbose keeps warpdeform's line first and then prints each diagnostic USD issued, one
    "warpdeform: usd:" line each; still exit 2 and nothing written."""
    path = _chain(tmp_path, "bind.usda", lambda stage: _shorten(stage.GetPrimAtPath(SKELETON).GetAttribute("bindTransforms"), 2))
    before = folder_listing(str(tmp_path))
    capfd.readouterr()
    status = main([*_argv("bake", path, tmp_path), "--verbose"])
    lines = capfd.readouterr().err.splitlines()
    assert status == 2
    assert lines[0].startswith("warpdeform: error: ") and "bindTransforms" in lines[0]
    assert len(lines) >= 2 and all(line.startswith("warpdeform: usd: ") for line in lines[1:])
    assert any("does not match the number of joints" in line for line in lines[1:])
    assert folder_listing(str(tmp_path)) == before


@pytest.mark.parametrize("value", ["abc", "0", "-1", "1e3", "99999999999999999999"])
@pytest.mark.parametrize("command", ["bake", "bind", "compare"])
def test_cpu_threads_variable(tmp_path, capfd, monkeypatch, command, value):
    """Verify WARPDEFORM_CPU_THREADS that is not a whole number from 1 to 4096 (abc was a ValueError
    traceback) is a one-line refusal naming the variable and its value, before any work."""
    path = _chain(tmp_path, "in.usda")
    monkeypatch.setenv("WARPDEFORM_CPU_THREADS", value)
    _assert_refused(tmp_path, _argv(command, path, tmp_path), capfd, "WARPDEFORM_CPU_THREADS", repr(value),
                    "from 1 to 4096", inputs=[path])


# -- the other refusal classes of validate.py ----------------------------------------------------------


def _retype(stage, prim_path: str, name: str, type_name, value) -> None:
    """Re-author ``prim_path.name`` with another value type, keeping its metadata (through Sdf: the Usd
    API authors a schema attribute with the schema's type)."""
    prim_spec = stage.GetRootLayer().GetPrimAtPath(prim_path)
    old = prim_spec.attributes[name]
    info = {key: old.GetInfo(key) for key in ("interpolation", "elementSize") if old.HasInfo(key)}
    prim_spec.RemoveProperty(old)
    spec = Sdf.AttributeSpec(prim_spec, name, type_name)
    for key, item in info.items():
        spec.SetInfo(key, item)
    spec.default = value


def _edit_primvar(name: str, change):
    def edit(stage):
        primvar = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(MESH)).GetPrimvar(name)
        change(primvar)
    return edit


def _set_weights_nan(primvar):
    values = np.array(primvar.Get(), dtype=np.float32)
    values[5] = np.nan
    primvar.Set(Vt.FloatArray.FromNumpy(values))


def _set_bind_inf(stage):
    attr = stage.GetPrimAtPath(SKELETON).GetAttribute("bindTransforms")
    matrices = list(attr.Get())
    matrices[1] = Gf.Matrix4d(*([float("inf")] * 16))
    attr.Set(Vt.Matrix4dArray(matrices))


def _set_points_nan(stage):
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(MESH)).GetPointsAttr()
    points = np.array(attr.Get(), dtype=np.float32)
    points[3, 1] = np.nan
    attr.Set(Vt.Vec3fArray.FromNumpy(points))


def _translations_short_at(time: float):
    def edit(stage):
        attr = stage.GetPrimAtPath(ANIMATION).GetAttribute("translations")
        attr.Set(attr.Get(time)[:1], time)
    return edit


def _nan_rotation_scale(stage):
    attr = stage.GetPrimAtPath(ANIMATION).GetAttribute("scales")
    values = list(attr.Get(3.0))
    values[2] = Gf.Vec3h(float("nan"), 1, 1)
    attr.Set(Vt.Vec3hArray(values), 3.0)


def _mesh_joints_override(stage):
    # A skel:joints override of one joint: index 1 is then out of its range.
    UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH)).CreateJointsAttr(["j0"])


def _retarget_skeleton(stage):
    UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH)).GetSkeletonRel().SetTargets([Sdf.Path("/Rig/NoSuchSkeleton")])


def _retarget_animation(stage):
    UsdSkel.BindingAPI(stage.GetPrimAtPath(SKELETON)).GetAnimationSourceRel().SetTargets([Sdf.Path(MESH)])


CASES = {
    "element size 0": (_edit_primvar("skel:jointIndices", lambda p: p.GetAttr().SetMetadata("elementSize", 0)),
                       ["primvars:skel:jointIndices has elementSize 0"]),
    "element sizes disagree": (_edit_primvar("skel:jointIndices", lambda p: p.SetElementSize(3)),
                               ["elementSize 3", "disagree"]),
    "not a multiple of elementSize": (lambda s: [_shorten(s.GetPrimAtPath(MESH).GetAttribute(f"primvars:skel:{n}"), -1)
                                                 for n in ("jointIndices", "jointWeights")],
                                      ["primvars:skel:jointIndices has 1087 values; 1088 expected (2 per point, 544 points)"]),
    "interpolations disagree": (_edit_primvar("skel:jointWeights", lambda p: p.SetInterpolation(UsdGeom.Tokens.constant)),
                                ["primvars:skel:jointIndices (vertex, elementSize 2)", "(constant, elementSize 2) disagree"]),
    "weights double[]": (lambda s: _retype(s, MESH, "primvars:skel:jointWeights", Sdf.ValueTypeNames.DoubleArray,
                                           Vt.DoubleArray([0.5] * 1088)),
                         ["primvars:skel:jointWeights has type double[]; float[] expected"]),
    "weights NaN": (_edit_primvar("skel:jointWeights", _set_weights_nan), ["primvars:skel:jointWeights contain NaN"]),
    "weights empty": (_edit_primvar("skel:jointWeights", lambda p: p.Set(Vt.FloatArray())),
                      ["primvars:skel:jointWeights is empty"]),
    "index past skel:joints": (_mesh_joints_override, ["joint index 1", "its skel:joints has 1 joint"]),
    "points NaN": (_set_points_nan, [f"mesh {MESH}: points contain NaN or inf"]),
    "points coincide": (lambda s: UsdGeom.Mesh(s.GetPrimAtPath(MESH)).GetPointsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(1, 1, 1)] * 544)),
                        [f"mesh {MESH}: all 544 points coincide"]),
    "bindTransforms inf": (_set_bind_inf, [f"skeleton {SKELETON}: bindTransforms of joint 'j0/j1' contains NaN or inf"]),
    "restTransforms longer": (lambda s: s.GetPrimAtPath(SKELETON).GetAttribute("restTransforms").Set(
        Vt.Matrix4dArray([Gf.Matrix4d(1)] * 4)), ["restTransforms has 4 matrices for its 3 joints"]),
    "joints string[]": (lambda s: _retype(s, SKELETON, "joints", Sdf.ValueTypeNames.StringArray, ["j0", "j0/j1", "j0/j1/j2"]),
                        [f"skeleton {SKELETON}: joints has type string[]; token[] expected"]),
    "points string[]": (lambda s: _retype(s, MESH, "points", Sdf.ValueTypeNames.StringArray, ["a", "b", "c"]),
                        ["points has type string[]; float3[]"]),
    "joints empty": (lambda s: s.GetPrimAtPath(SKELETON).GetAttribute("joints").Set([]), ["joints is empty"]),
    "translations short at time 2": (_translations_short_at(2.0), [f"animation {ANIMATION}: translations has 1 value at time 2"]),
    "scales NaN at time 3": (_nan_rotation_scale, ["scales of joint 'j0/j1/j2' is non-finite (NaN or inf) at time 3"]),
    "scales unauthored": (lambda s: s.GetPrimAtPath(ANIMATION).RemoveProperty("scales"), ["scales is unauthored"]),
    "skel:skeleton target missing": (_retarget_skeleton, [f"{MESH}.skel:skeleton targets /Rig/NoSuchSkeleton, which is no prim"]),
    "animationSource not an animation": (_retarget_animation, ["skel:animationSource targets /Rig/Tube, which is a Mesh prim"]),
    "timeCodesPerSecond 0": (lambda s: s.SetTimeCodesPerSecond(0), ["timeCodesPerSecond is 0"]),
    "framesPerSecond negative": (lambda s: s.SetFramesPerSecond(-24), ["framesPerSecond is -24"]),
    "start after end": (lambda s: (s.SetStartTimeCode(5), s.SetEndTimeCode(1)), ["startTimeCode 5 is after its endTimeCode 1"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_malformed_rig(tmp_path, capfd, case):
    """Verify each malformed array, relationship or setting is refused with one line naming it."""
    edit, needles = CASES[case]
    # Crate, because USD's text parser itself refuses a negative framesPerSecond.
    path = _chain(tmp_path, "bad.usdc", edit)
    _assert_refused(tmp_path, _argv("bake", path, tmp_path), capfd, path, *needles, inputs=[path])


def test_bad_normals_are_recomputed(tmp_path, capfd):
    """Verify NaN in authored normals is not a refusal: they are rewritten as vertex normals, with a
    warning, and the bake's normals are finite."""
    def nan_normals(stage):
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(MESH))
        normals = np.zeros((len(mesh.GetPointsAttr().Get()), 3), np.float32)
        normals[:, 1] = 1.0
        normals[7] = np.nan
        mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    path = _chain(tmp_path, "normals.usda", nan_normals)
    out = tmp_path / "out.usda"
    assert main(["bake", path, "-o", str(out)]) == 0
    assert "normals (vertex, 544 values) is rewritten" in capfd.readouterr().err
    baked = Usd.Stage.Open(str(out))
    normals = np.array(UsdGeom.Mesh(baked.GetPrimAtPath(MESH)).GetNormalsAttr().Get(2.0))
    assert len(normals) and np.isfinite(normals).all()


def test_usd_diagnostics_are_kept_for_verbose(tmp_path):
    """Verify the API a --verbose CLI uses: a refusal's InputError.details holds USD's diagnostics in
    full, and its message folds in the first."""
    from warpdeform.errors import InputError
    from warpdeform.usd import SkelStage

    path = _chain(tmp_path, "bind.usda", lambda stage: _shorten(stage.GetPrimAtPath(SKELETON).GetAttribute("bindTransforms"), 2))
    with pytest.raises(InputError) as refused:
        SkelStage(path)
    assert any("size of 'bindTransforms' attr [2]" in detail for detail in refused.value.details)
    assert "\n" not in str(refused.value) and "[USD: " in str(refused.value)
    clean = SkelStage(_chain(tmp_path, "clean.usda"))
    assert clean.diagnostics == [] and clean.warnings == []


@pytest.mark.parametrize("spec", ["1:", "-1:", " 2:"])
def test_frame_spec_ending_in_colon(spec):
    """Verify parse_frame_spec refuses a frame spec ending in ':' before USD parses it (usd-core 26.11's
    CreateFromFrameSpec crashes the process on it; found by tests/test_fuzz.py)."""
    from warpdeform.errors import InputError
    from warpdeform.usd import parse_frame_spec

    with pytest.raises(InputError, match="END is missing"):
        parse_frame_spec(spec)


def test_frames_ending_in_colon_in_a_process(tmp_path):
    """Verify ``--frames=1:`` through the CLI is a one-line refusal, in a real process (the crash would
    otherwise take the test session down): the bake's own frame parser must refuse it as well."""
    path = _chain(tmp_path, "in.usda")
    digest = file_hash(path)
    out = tmp_path / "out"
    out.mkdir()
    # cwd: not the checkout, whose warpdeform/ (without kernels/) would shadow the installed package.
    result = subprocess.run([sys.executable, "-m", "warpdeform", "bake", path, "-o", str(out / "x.usdc"), "--frames=1:"],
                            capture_output=True, text=True, timeout=120, check=False, cwd=out)
    assert result.returncode == 2, (result.returncode, result.stderr[-2000:])
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and "--frames '1:'" in lines[0], result.stderr
    assert os.listdir(out) == [] and file_hash(path) == digest


def test_compare_on_a_flat_mesh_reports_no_volume(tmp_path, capfd):
    """Verify compare on a mesh flattened into a plane (a cape: it encloses no volume) succeeds and reports
    the whole-mesh volume change as NaN instead of dividing by the zero rest volume (a ZeroDivisionError
    traceback before, found by the fuzz suite)."""

    def flatten(stage):
        points = stage.GetPrimAtPath(MESH).GetAttribute("points")
        flat = np.array(points.Get(), np.float64)
        flat[:, 2] = 0.0
        points.Set(Vt.Vec3fArray.FromNumpy(flat.astype(np.float32)))

    path = _chain(tmp_path, "flat.usda", flatten)
    capfd.readouterr()
    status = main(["compare", path, "--json"])
    captured = capfd.readouterr()
    assert status == 0, captured.err

    methods = json.loads(captured.out)["meshes"][0]["methods"]
    assert methods  # every method measured
    for summary in (m["summary"] for m in methods.values()):
        # The undefined whole-mesh volume change, not a made-up number; the rest is still measured.
        assert np.isnan(summary["volume_change_min"]) and np.isnan(summary["volume_change_max"])
        assert np.isfinite(summary["zone_volume_worst"])
