"""SkelStage's addressing API: a path or an open Usd.Stage in, rigs and meshes by index or by prim path."""

from __future__ import annotations

import pathlib
import re

import numpy as np
import pytest
from meshes import write_chain_stage, write_two_rig_stage
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from warpdeform import InputError, SkelStage
from warpdeform.usd import CONTROL_ATTRIBUTES


def _in_memory_copy(path: str) -> Usd.Stage:
    """An anonymous in-memory stage holding the content of the file at ``path``."""
    stage = Usd.Stage.CreateInMemory()
    stage.GetRootLayer().TransferContent(Sdf.Layer.FindOrOpen(path))
    return stage


def _two_rigs_under_one_root(tmp_path) -> Usd.Stage:
    """A stage whose one SkelRoot /R holds two rigs, /R/A/Skeleton (3 joints) and /R/B/Skeleton (4 joints)."""
    a = write_chain_stage(tmp_path / "a.usda", root_name="A")
    b = write_chain_stage(tmp_path / "b.usda", root_name="B", joint_x=(0.0, 1.0, 2.0, 3.0), bend=1.0)
    stage = Usd.Stage.CreateInMemory()
    UsdSkel.Root.Define(stage, "/R")
    for name, file in (("A", a), ("B", b)):
        # An Xform here overrides the referenced SkelRoot's type, so /R is the only SkelRoot.
        stage.DefinePrim(f"/R/{name}", "Xform").GetReferences().AddReference(file, f"/{name}")
    return stage


def _one_line_error(excinfo) -> str:
    message = str(excinfo.value)
    assert "\n" not in message
    return message


def test_open_stage_reads_like_its_file(example_usda):
    """Verify a SkelStage made from an open Usd.Stage uses that stage and reads what its file gives."""
    stage = Usd.Stage.Open(example_usda)
    from_file = SkelStage(example_usda)
    from_stage = SkelStage(stage)
    assert from_stage.stage is stage
    assert from_stage.path == stage.GetRootLayer().identifier
    assert [(r.skel_root_path, r.skeleton.path, [m.path for m in r.meshes]) for r in from_stage.rigs] == [
        (r.skel_root_path, r.skeleton.path, [m.path for m in r.meshes]) for r in from_file.rigs
    ]
    assert from_stage.info == from_file.info
    assert from_stage.warnings == from_file.warnings
    for time in (1.0, 5.0, 24.5):
        np.testing.assert_array_equal(from_stage.joint_transforms(0, time), from_file.joint_transforms(0, time))
        for m in range(len(from_file.rigs[0].meshes)):
            np.testing.assert_array_equal(from_stage.skel_to_mesh(0, m, time), from_file.skel_to_mesh(0, m, time))


def test_path_like_source(tmp_path):
    """Verify a pathlib.Path opens like its string, and path holds the string."""
    path = pathlib.Path(write_chain_stage(tmp_path / "chain.usda"))
    source = SkelStage(path)
    assert source.path == str(path)
    assert [r.skeleton.path for r in source.rigs] == ["/Rig/Skeleton"]


def test_in_memory_stage_sees_unsaved_edits(tmp_path):
    """Verify an anonymous in-memory stage is read as composed, unsaved edits included."""
    stage = _in_memory_copy(write_chain_stage(tmp_path / "chain.usda"))
    points = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/Rig/Tube")).GetPointsAttr().Get(), dtype=np.float32)
    moved = points + np.float32(0.25)
    UsdGeom.Mesh(stage.GetPrimAtPath("/Rig/Tube")).GetPointsAttr().Set(moved)
    UsdGeom.Boundable(stage.GetPrimAtPath("/Rig")).CreateExtentAttr([(-1, -1, -1), (1, 1, 1)])
    thickness = np.array([1.0, 1.5, 2.0], dtype=np.float32)
    skeleton = stage.GetPrimAtPath("/Rig/Skeleton")
    skeleton.CreateAttribute(CONTROL_ATTRIBUTES["thickness"], Sdf.ValueTypeNames.FloatArray).Set(thickness.tolist())

    source = SkelStage(stage)
    assert Sdf.Layer.IsAnonymousLayerIdentifier(source.path)
    np.testing.assert_array_equal(source.rigs[0].meshes[0].points, moved)
    assert source.root_has_authored_extent("/Rig")
    np.testing.assert_array_equal(source.joint_controls("/Rig/Skeleton", 2.0).thickness, thickness)
    assert SkelStage(str(tmp_path / "chain.usda")).joint_controls(0, 2.0) is None


def test_in_memory_stage_without_skel_root_names_it():
    """Verify an open stage with nothing skinned raises InputError labelled with its root layer."""
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.Xform.Define(stage, "/World")
    with pytest.raises(InputError, match="no SkelRoot") as excinfo:
        SkelStage(stage)
    assert _one_line_error(excinfo).startswith(stage.GetRootLayer().identifier)


def test_rig_index_by_skel_root_and_skeleton_path(tmp_path):
    """Verify rigs resolve by SkelRoot path, Skeleton path, Sdf.Path and (negative, NumPy) index."""
    source = SkelStage(write_two_rig_stage(tmp_path))
    b = [r.skel_root_path for r in source.rigs].index("/B")
    assert source.rig_index("/B") == b
    assert source.rig_index("/B/Skeleton") == b
    assert source.rig_index(Sdf.Path("/B/Skeleton")) == b
    assert source.rig_index(b - len(source.rigs)) == b
    assert source.rig_index(np.int64(b)) == b
    assert source.rig_index(1 - b) == 1 - b
    assert source.rigs[source.rig_index("/A")].skeleton.joint_count == 3
    for time in (1.0, 2.5, 3.0):
        by_path = source.joint_transforms("/B", time)
        assert by_path.shape == (4, 4, 4)
        np.testing.assert_array_equal(by_path, source.joint_transforms(b, time))
        np.testing.assert_array_equal(source.joint_transforms("/A/Skeleton", time), source.joint_transforms(1 - b, time))


def test_unknown_rig_path_is_one_line_input_error(example_usda):
    """Verify an unknown rig path raises a one-line InputError naming the path; bad indices stay IndexError."""
    source = SkelStage(example_usda)
    with pytest.raises(InputError, match=re.escape("/TwistingArm/Nope")) as excinfo:
        source.joint_transforms("/TwistingArm/Nope", 1.0)
    assert "/TwistingArm/Skeleton" in _one_line_error(excinfo)
    with pytest.raises(InputError, match=re.escape("/TwistingArm/Arm")):
        source.rig_index("/TwistingArm/Arm")  # a mesh, not a rig
    with pytest.raises(IndexError, match="rig index 1"):
        source.joint_transforms(1, 1.0)
    with pytest.raises(IndexError, match="rig index -2"):
        source.rig_index(-2)
    with pytest.raises(TypeError):
        source.rig_index(0.0)


def test_skel_root_with_two_rigs_is_ambiguous(tmp_path):
    """Verify a SkelRoot path naming two rigs is refused with both skeletons named; their Skeleton paths work."""
    source = SkelStage(_two_rigs_under_one_root(tmp_path))
    assert sorted((r.skel_root_path, r.skeleton.path) for r in source.rigs) == [
        ("/R", "/R/A/Skeleton"), ("/R", "/R/B/Skeleton"),
    ]
    with pytest.raises(InputError, match="names 2 rigs") as excinfo:
        source.rig_index("/R")
    message = _one_line_error(excinfo)
    assert "/R/A/Skeleton" in message and "/R/B/Skeleton" in message
    a = source.rig_index("/R/A/Skeleton")
    b = source.rig_index("/R/B/Skeleton")
    assert {a, b} == {0, 1}
    assert source.rigs[b].skeleton.joint_count == 4
    assert [m.path for m in source.rigs[b].meshes] == ["/R/B/Tube"]
    assert source.mesh_index("/R/B/Skeleton", "/R/B/Tube") == 0
    with pytest.raises(InputError, match=re.escape("/R/B/Tube")) as excinfo:
        source.mesh_index("/R/A/Skeleton", "/R/B/Tube")
    assert "skeleton /R/B/Skeleton skins it" in _one_line_error(excinfo)


def test_meshes_by_prim_path(example_usda):
    """Verify meshes resolve by prim path, and the transforms by path equal those by index."""
    source = SkelStage(example_usda)
    rig = source.rigs[0]
    for m, mesh in enumerate(rig.meshes):
        assert source.mesh_index(0, mesh.path) == m
        assert source.mesh_index("/TwistingArm", Sdf.Path(mesh.path)) == m
        assert source.mesh_index("/TwistingArm/Skeleton", m - len(rig.meshes)) == m
    bracelet = source.mesh_index(0, "/TwistingArm/Bracelet")
    assert rig.meshes[bracelet].path == "/TwistingArm/Bracelet"
    # The two meshes have different transforms, so picking the wrong one would show.
    assert not np.array_equal(source.skel_to_mesh(0, 0, 5.0), source.skel_to_mesh(0, 1, 5.0))
    for time in (1.0, 5.0, 13.0):
        np.testing.assert_array_equal(
            source.skel_to_mesh("/TwistingArm", "/TwistingArm/Bracelet", time), source.skel_to_mesh(0, bracelet, time)
        )
        np.testing.assert_array_equal(
            source.mesh_to_root("/TwistingArm/Skeleton", "/TwistingArm/Bracelet", time),
            source.mesh_to_root(0, bracelet, time),
        )


def test_unknown_mesh_is_one_line_input_error(example_usda):
    """Verify an unknown mesh path raises a one-line InputError naming it; an index past the end stays IndexError."""
    source = SkelStage(example_usda)
    with pytest.raises(InputError, match=re.escape("/TwistingArm/Hat")) as excinfo:
        source.skel_to_mesh(0, "/TwistingArm/Hat", 1.0)
    assert "/TwistingArm/Skeleton" in _one_line_error(excinfo)
    with pytest.raises(IndexError, match="mesh index 2"):
        source.mesh_to_root(0, 2, 1.0)
    with pytest.raises(InputError, match=re.escape("/Elsewhere")):
        source.mesh_index("/Elsewhere", 0)
