"""Bindings as USD: ``warpdeform bind`` layers, exact round trips, bake and compare using a stored binding,
and the refusals (topology changed, joint gone, bad input)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from meshes import write_chain_stage
from pxr import Sdf, Usd, UsdGeom, Vt
from usd_checks import file_hash, folder_listing, validation_issues

import warpdeform as wd
from warpdeform.binding import bind_mesh
from warpdeform.cli import example_path, main
from warpdeform.jobs import bind_layer
from warpdeform.usd import BINDING_ATTRIBUTES, SkelStage


def _binding_arrays(binding):
    bones = binding.bones
    return {
        "vertex_bone": binding.vertex_bone, "vertex_t": binding.vertex_t, "vertex_offset": binding.vertex_offset,
        "bone_joint": bones.bone_joint, "bone_child": bones.bone_child, "bone_head": bones.bone_head,
        "bone_tail": bones.bone_tail, "bone_candidate": bones.bone_candidate, "joint_influence": binding.joint_influence,
    }


@pytest.mark.parametrize("extension", [".usda", ".usdc"])
def test_binding_round_trips_exactly(tmp_path, extension):
    """Verify every array of a binding reads back bit for bit from a bind layer (text and crate)."""
    source = example_path()
    output = str(tmp_path / f"arm.binding{extension}")
    bind_layer(source, output)
    original = SkelStage(source)
    stored = SkelStage(output)
    for rig, rig_stored in zip(original.rigs, stored.rigs, strict=True):
        for mesh, mesh_stored in zip(rig.meshes, rig_stored.meshes, strict=True):
            assert mesh.binding is None and mesh_stored.binding is not None
            expected = _binding_arrays(bind_mesh(mesh, rig.skeleton))
            got = _binding_arrays(mesh_stored.binding)
            for key, value in expected.items():
                assert got[key].dtype.kind == np.asarray(value).dtype.kind, key
                np.testing.assert_array_equal(got[key], value, err_msg=key)


def test_bind_layer_is_an_over_that_validates(tmp_path):
    """Verify the layer sublayers the input, holds only overs with vertex primvars, and adds no
    validation issue; the input file is untouched."""
    source = write_chain_stage(tmp_path / "in.usda")
    digest = file_hash(source)
    output = str(tmp_path / "in.binding.usda")
    assert main(["bind", source, "--quiet"]) == 0
    assert file_hash(source) == digest
    layer = Sdf.Layer.FindOrOpen(output)
    assert list(layer.subLayerPaths) == ["in.usda"]
    prims = []
    layer.Traverse(layer.pseudoRoot.path, lambda path: prims.append(layer.GetPrimAtPath(path)) if path.IsPrimPath() else None)
    assert all(prim.specifier == Sdf.SpecifierOver for prim in prims)
    stage = Usd.Stage.Open(output)
    mesh = stage.GetPrimAtPath("/Rig/Tube")
    for key in ("bone", "t", "scale"):
        primvar = UsdGeom.PrimvarsAPI(mesh).GetPrimvar(BINDING_ATTRIBUTES[key].removeprefix("primvars:"))
        assert primvar and primvar.GetInterpolation() == UsdGeom.Tokens.vertex
        assert len(primvar.Get()) == 544
    assert validation_issues(output) - validation_issues(source) == set()


def test_bake_uses_the_stored_binding(tmp_path):
    """Verify bake takes a stored binding (reported as such, same points as binding afresh with the same
    mode) and honours an edited one."""
    source = write_chain_stage(tmp_path / "in.usda")
    layer_path = str(tmp_path / "in.binding.usda")
    bind_layer(source, layer_path)
    stored = wd.bake(layer_path, str(tmp_path / "stored.usdc"))
    fresh = wd.bake(source, str(tmp_path / "fresh.usdc"), bind_mode="repair")
    assert stored.meshes[0]["binding"] == "stored" and fresh.meshes[0]["binding"] == "repair"

    def points(path):
        stage = Usd.Stage.Open(path)  # held: a prim does not keep its stage alive
        return np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/Rig/Tube")).GetPointsAttr().Get(3.0))

    np.testing.assert_array_equal(points(str(tmp_path / "stored.usdc")), points(str(tmp_path / "fresh.usdc")))
    # A TD edits the binding: every vertex onto the first bone. The bake follows it.
    layer = Sdf.Layer.FindOrOpen(layer_path)
    attribute = layer.GetAttributeAtPath("/Rig/Tube." + BINDING_ATTRIBUTES["bone"])
    attribute.default = Vt.IntArray([0] * 544)
    layer.Save()
    edited = wd.bake(layer_path, str(tmp_path / "edited.usdc"))
    assert edited.meshes[0]["binding"] == "stored"
    moved = np.linalg.norm(points(str(tmp_path / "edited.usdc")) - points(str(tmp_path / "stored.usdc")), axis=1)
    assert moved.max() > 0.1


def test_bake_refuses_a_binding_for_another_topology(tmp_path, capfd):
    """Verify a binding whose mesh topology changed is refused: exit 2, one line naming the mesh and the
    topology, nothing written."""
    source = write_chain_stage(tmp_path / "in.usda")
    layer_path = str(tmp_path / "in.binding.usda")
    bind_layer(source, layer_path)
    stage = Usd.Stage.Open(source)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Rig/Tube"))
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    indices[:4] = indices[:4][::-1]  # the artist flipped a face
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray(indices.tolist()))
    stage.GetRootLayer().Save()
    before = folder_listing(str(tmp_path))
    assert main(["bake", layer_path, "-o", str(tmp_path / "out.usdc")]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/Rig/Tube" in err[0] and "topology" in err[0] and "warpdeform bind" in err[0]
    assert folder_listing(str(tmp_path)) == before
    # Binding afresh (--bind) ignores the stale binding.
    assert main(["bake", layer_path, "-o", str(tmp_path / "out.usdc"), "--bind", "closest", "--quiet"]) == 0


def test_bake_refuses_a_binding_naming_a_missing_joint(tmp_path, capfd):
    """Verify a stored binding that names a joint the skeleton no longer has is refused, naming it."""
    source = write_chain_stage(tmp_path / "in.usda")
    layer_path = str(tmp_path / "in.binding.usda")
    bind_layer(source, layer_path)
    layer = Sdf.Layer.FindOrOpen(layer_path)
    attribute = layer.GetAttributeAtPath("/Rig/Tube." + BINDING_ATTRIBUTES["bone_joints"])
    joints = list(attribute.default)
    joints[0] = "j0/gone"
    attribute.default = Vt.TokenArray(joints)
    layer.Save()
    assert main(["bake", layer_path, "-o", str(tmp_path / "out.usdc")]) == 2
    err = capfd.readouterr().err
    assert "'j0/gone'" in err and "/Rig/Tube" in err


def test_bind_report_and_json(tmp_path, capsys):
    """Verify --report prints the METHOD.md 5.5 metrics and per-bone counts, and --json the same as data."""
    source = write_chain_stage(tmp_path / "in.usda")
    assert main(["bind", source, "-o", str(tmp_path / "a.usda"), "--report", "--mode", "closest"]) == 0
    out = capsys.readouterr().out
    for needle in ("/Rig/Tube", "gap edges", "adjacency violations", "t-ordering flips", "invisible attachments",
                   "vertices per bone", "j0 -> j0/j1", "bound 1 mesh, 544 points with closest", "doubtful vertices     0"):
        assert needle in out, needle
    assert main(["bind", source, "-o", str(tmp_path / "b.usda"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["mode"] == "repair"
    quality = report["meshes"][0]["quality"]
    assert sum(quality["vertices_per_bone"].values()) == 544 == report["point_count"]
    assert quality["adjacency_violations"] == 0 and quality["edge_count"] > 544
    assert {"gap_fraction", "gap_max", "t_flips", "invisible"} <= set(quality)
    assert quality["doubtful"] == 0 and quality["doubtful_vertices"] == {"clamped": [], "runner_up": [], "neighbour": [],
                                                                          "seam": []}


def _write_crotch_stage(path) -> tuple[str, object]:
    """R3 (coarse) as a UsdSkel stage, every vertex weighted fully to the joint of its closest bone."""
    from warpdeform.binding import bind_closest
    from warpdeform.rigs import crotch, translation_matrix
    from warpdeform.usd import author_skinned_stage

    rig = crotch(spacing=0.1)
    skeleton = rig.skeleton()
    joint = bind_closest(rig.points, skeleton, device="cpu")
    joint = joint.bones.bone_joint[joint.vertex_bone].astype(np.int32)
    parents = rig.joint_parent
    rest_local = np.stack([translation_matrix(rig.joint_position[j] - (rig.joint_position[p] if p >= 0 else 0.0))
                           for j, p in enumerate(parents)])
    author_skinned_stage(str(path), root_name="Body", joint_names=rig.joint_names, joint_bind=skeleton.joint_bind,
                         joint_rest_local=rest_local, animation=None,
                         meshes=[{"name": "Skin", "points": rig.points, "face_vertex_counts": np.full(len(rig.triangles), 3),
                                  "face_vertex_indices": rig.triangles.ravel(), "joint_indices": joint[:, None],
                                  "joint_weights": np.ones((len(joint), 1))}])
    return str(path), rig


def test_bind_report_flags_doubtful_vertices(tmp_path, capsys):
    """Verify --report prints the doubtful-vertex counts and per-bone counts of R3 bound by closest
    projection, and --json their vertex indices, which point at the crotch (below the torso's middle)."""
    source, rig = _write_crotch_stage(tmp_path / "crotch.usda")
    assert main(["bind", source, "-o", str(tmp_path / "a.usda"), "--report", "--mode", "closest", "--device", "cpu"]) == 0
    out = capsys.readouterr().out
    line = next(text for text in out.splitlines() if "doubtful vertices" in text)
    assert int(line.split()[2]) > 100
    for needle in ("clamped t at an inner joint", "runner-up of another limb", "neighbour on another limb",
                   "seam at a joint's zone", "vertices per bone (doubtful)", "pelvis/hipL -> pelvis/hipL/kneeL"):
        assert needle in out, needle
    assert main(["bind", source, "-o", str(tmp_path / "b.usda"), "--json", "--mode", "closest", "--device", "cpu"]) == 0
    quality = json.loads(capsys.readouterr().out)["meshes"][0]["quality"]
    assert quality["doubtful"] == int(line.split()[2])
    flagged = sorted(set().union(*map(set, quality["doubtful_vertices"].values())))
    assert len(flagged) == quality["doubtful"] == sum(quality["doubtful_per_bone"].values())
    assert {name: len(index) for name, index in quality["doubtful_vertices"].items()} == {
        "clamped": quality["doubtful_clamped"], "runner_up": quality["doubtful_runner_up"], "neighbour": quality["doubtful_neighbour"],
        "seam": quality["doubtful_seam"]}
    assert np.median(rig.points[flagged, 1]) < 1.5


@pytest.mark.parametrize("case", ["missing", "same", "exists", "mode"])
def test_bind_bad_input(tmp_path, capfd, case):
    """Verify bind refuses bad input with exit 2 and one line, writing nothing."""
    source = write_chain_stage(tmp_path / "in.usda")
    argv = {
        "missing": ["bind", str(tmp_path / "nope.usda")],
        "same": ["bind", source, "-o", source],
        "exists": ["bind", source, "-o", source.replace("in.usda", "taken.usda")],
        "mode": ["bind", source, "--mode", "heat"],
    }[case]
    if case == "exists":
        (tmp_path / "taken.usda").write_text("#usda 1.0\n")
    before = folder_listing(str(tmp_path))
    digest = file_hash(source)
    assert main(argv) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warpdeform: error: ")
    assert folder_listing(str(tmp_path)) == before and file_hash(source) == digest


def test_compare_reports_the_binding_it_used(tmp_path):
    """Verify compare uses a stored binding and says so; --bind overrides it."""
    source = write_chain_stage(tmp_path / "in.usda")
    layer_path = str(tmp_path / "in.binding.usda")
    bind_layer(source, layer_path, mode="closest")
    assert wd.compare(layer_path, methods=("attach",))["meshes"][0]["binding"] == "stored"
    assert wd.compare(layer_path, methods=("attach",), bind_mode="envelope")["meshes"][0]["binding"] == "envelope"


def test_bind_with_report_equals_bind_then_report():
    """Verify bind_mesh_with_report (one connectivity and BVH build) gives the binding bind_mesh gives and
    the report binding_report gives, in the default and the closest mode."""
    import dataclasses

    from warpdeform.binding import bind_mesh, bind_mesh_with_report, binding_report
    from warpdeform.cli import example_path

    rig = wd.SkelStage(example_path()).rigs[0]
    mesh = rig.meshes[0]
    for mode in ("repair", "closest"):
        binding, report = bind_mesh_with_report(mesh, rig.skeleton, mode=mode, device="cpu")
        expected = bind_mesh(mesh, rig.skeleton, mode=mode, device="cpu")
        np.testing.assert_array_equal(binding.vertex_bone, expected.vertex_bone)
        np.testing.assert_array_equal(binding.vertex_t, expected.vertex_t)
        np.testing.assert_array_equal(binding.vertex_offset, expected.vertex_offset)
        assert dataclasses.asdict(report) == dataclasses.asdict(
            binding_report(expected, mesh.points_skel, mesh.triangles(), device="cpu"))
