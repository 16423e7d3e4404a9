"""Joint options end to end: skeleton attributes (influence, animatable thickness/bulge), CLI flags, compare."""

import json

import numpy as np
import pytest
from meshes import write_chain_stage
from pxr import Sdf, Usd, UsdGeom, Vt
from tolerances import BASELINE_BULGE_ATOL, BASELINE_VOLUME_PERCENT_ATOL, EXACT, KERNEL_RTOL

import warpdeform as wd
from warpdeform.cli import main
from warpdeform.usd import CONTROL_ATTRIBUTES, INFLUENCE_ATTRIBUTE


def _skeleton(stage):
    return stage.GetPrimAtPath("/Rig/Skeleton")


def test_influence_attribute_overrides_the_automatic_length(tmp_path):
    """Verify warpdeform:influence on the Skeleton sets a joint's zone length (<= 0 keeps the automatic one)."""
    path = write_chain_stage(tmp_path / "in.usda")
    stage = Usd.Stage.Open(path)
    _skeleton(stage).CreateAttribute(INFLUENCE_ATTRIBUTE, Sdf.ValueTypeNames.FloatArray).Set(Vt.FloatArray([0.0, 0.9, -1.0]))
    stage.GetRootLayer().Save()
    source = wd.SkelStage(path)
    rig = source.rigs[0]
    np.testing.assert_array_equal(rig.skeleton.joint_influence, np.float32([0.0, 0.9, -1.0]))  # as authored (float[])
    deformer = wd.make_deformer("attach", rig.skeleton, rig.meshes[0], device="cpu")
    assert deformer.joint_influence[1] == pytest.approx(0.9)
    assert deformer.joint_influence[0] == pytest.approx(deformer.binding.joint_influence[0])
    # A CLI/settings override still wins over the attribute.
    settings = wd.AttachmentSettings(influence={"j1": 0.4})
    assert wd.make_deformer("attach", rig.skeleton, rig.meshes[0], settings=settings, device="cpu").joint_influence[1] == 0.4


def test_animated_thickness_is_baked_at_its_own_keys(tmp_path):
    """Verify time-sampled warpdeform:thickness thickens the bone at its keys and its keys are baked."""
    path = write_chain_stage(tmp_path / "in.usda", times=(1.0, 3.0), bend=0.0)
    stage = Usd.Stage.Open(path)
    attr = _skeleton(stage).CreateAttribute(CONTROL_ATTRIBUTES["thickness"], Sdf.ValueTypeNames.FloatArray)
    attr.Set(Vt.FloatArray([1.0, 1.0, 1.0]), 1.0)
    attr.Set(Vt.FloatArray([1.5, 1.0, 1.0]), 2.5)  # a key between frames
    stage.GetRootLayer().Save()
    report = wd.bake(path, str(tmp_path / "out.usda"))
    baked = Usd.Stage.Open(str(tmp_path / "out.usda"))
    points = UsdGeom.Mesh(baked.GetPrimAtPath("/Rig/Tube")).GetPointsAttr()
    assert points.GetTimeSamples() == [1.0, 2.0, 2.5, 3.0] and report.sample_count == 4
    rest = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/Rig/Tube")).GetPointsAttr().Get())
    mid_upper = np.abs(rest[:, 0] - 0.5) < 0.1  # on bone j0 -> j1, outside the elbow zone
    radius_rest = np.linalg.norm(rest[mid_upper, 1:], axis=1)
    radius_key = np.linalg.norm(np.array(points.Get(2.5))[mid_upper, 1:], axis=1)
    np.testing.assert_allclose(radius_key, 1.5 * radius_rest, rtol=KERNEL_RTOL, atol=EXACT)
    np.testing.assert_allclose(np.linalg.norm(np.array(points.Get(1.0))[mid_upper, 1:], axis=1), radius_rest,
                               rtol=KERNEL_RTOL, atol=EXACT)


def test_bad_control_attribute_is_refused(tmp_path, capfd):
    """Verify a control attribute with the wrong joint count is a one-line error naming it."""
    path = write_chain_stage(tmp_path / "in.usda")
    stage = Usd.Stage.Open(path)
    _skeleton(stage).CreateAttribute(CONTROL_ATTRIBUTES["bulge"], Sdf.ValueTypeNames.FloatArray).Set(Vt.FloatArray([0.1]))
    stage.GetRootLayer().Save()
    assert main(["bake", path, "-o", str(tmp_path / "out.usda")]) == 2
    err = capfd.readouterr().err.strip()
    assert err.count("\n") == 0 and "/Rig/Skeleton.warpdeform:bulge has 1 values for 3 joints" in err
    assert not (tmp_path / "out.usda").exists()


@pytest.mark.parametrize(
    ("flags", "key", "value"),
    [
        (["--smoothing", "s1", "--profile", "smoothstep"], "smoothing", "s1"),
        (["--no-twist-split", "--no-length-adjust", "--concave-clamp", "--squash"], "length_adjust", False),
        (["--crease-width", "0"], "crease_width", 0.0),
        (["--influence", "j0/j1=0.8"], "influence", {"j0/j1": 0.8}),
    ],
)
def test_joint_flags_reach_the_bake(tmp_path, capsys, flags, key, value):
    """Verify each joint option of `bake` arrives in the settings the bake used (reported in --json)."""
    path = write_chain_stage(tmp_path / "in.usda")
    assert main(["bake", path, "-o", str(tmp_path / "out.usda"), "--json", *flags]) == 0
    assert json.loads(capsys.readouterr().out)["settings"][key] == value


@pytest.mark.parametrize(("flags", "needle"), [(["--influence", "j9=1"], "no joint 'j9'"),
                                               (["--influence", "j1"], "JOINT=LENGTH"),
                                               (["--crease-width", "2"], "crease width 2.0")])
def test_bad_joint_flags(tmp_path, capfd, flags, needle):
    """Verify bad joint options are one-line errors with status 2 and nothing written."""
    path = write_chain_stage(tmp_path / "in.usda")
    assert main(["bake", path, "-o", str(tmp_path / "out.usda"), *flags]) == 2
    err = capfd.readouterr().err.strip()
    assert err.count("\n") == 0 and needle in err
    assert not (tmp_path / "out.usda").exists()


def test_compare_reports_every_method(tmp_path, capsys):
    """Verify `compare --json` measures attach, lbs and dqs on the cylinder rig with METHOD.md's baselines."""
    from warpdeform.cli import example_path

    cylinder = example_path().replace("twisting_arm.usda", "cylinder_elbow.usda")
    assert main(["compare", cylinder, "--frames", "3", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    methods = report["meshes"][0]["methods"]
    assert set(methods) == {"attach", "lbs", "dqs"}
    # bend 135: LBS loses ~22 % of the zone, DQS keeps it and bulges ~11 %, attach keeps it without bulge.
    assert methods["lbs"]["summary"]["zone_volume_worst"] == pytest.approx(-21.98, abs=BASELINE_VOLUME_PERCENT_ATOL)
    assert abs(methods["dqs"]["summary"]["zone_volume_worst"]) < 0.5
    assert methods["dqs"]["summary"]["bulge_max"] == pytest.approx(0.107, abs=BASELINE_BULGE_ATOL)
    assert abs(methods["attach"]["summary"]["zone_volume_worst"]) < 4.0
    assert methods["attach"]["summary"]["bulge_max"] < 0.01
    assert methods["attach"]["summary"]["same_side_max"] == 0


def test_compare_prints_a_table(tmp_path, capsys):
    """Verify the text report has one row per metric and a column per method."""
    from warpdeform.cli import example_path

    assert main(["compare", example_path(), "--frames", "24:25", "--methods", "attach,dqs"]) == 0
    out = capsys.readouterr().out
    assert "attach" in out and "dqs" in out and "lbs " not in out.split("\n")[3]
    assert "worst joint-zone volume change" in out
