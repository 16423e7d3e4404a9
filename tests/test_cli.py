"""The CLI end to end through main([...]), plus one subprocess run of the installed entry points."""

import json
import os
import subprocess
import sys

import pytest
from meshes import write_chain_stage
from pxr import Usd, UsdGeom

from warpdeform.cli import main


def test_bake_prints_a_one_line_summary(tmp_path, capsys):
    """Verify a bake returns 0 and prints meshes, points, samples and seconds on one line."""
    source = write_chain_stage(tmp_path / "in.usda")
    assert main(["bake", source, "-o", str(tmp_path / "out.usdc")]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    assert "baked 1 mesh, 544 points, 3 time samples" in out[0] and " s -> " in out[0]


def test_bake_json_report(tmp_path, capsys):
    """Verify --json prints one parseable object describing the bake."""
    source = write_chain_stage(tmp_path / "in.usda")
    assert main(["bake", source, "-o", str(tmp_path / "out.usda"), "--json", "--method", "dqs", "--frames", "1:3x0.5"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["method"] == "dqs" and report["device"] == "cpu"
    assert report["sample_count"] == 5 and report["frame_range"] == [1.0, 3.0]
    assert report["meshes"] == [{"path": "/Rig/Tube", "points": 544, "normals": None, "binding": None}]
    assert report["output"] == str(tmp_path / "out.usda")
    assert report["seconds"] > 0


def test_quiet_prints_nothing(tmp_path, capfd):
    """Verify --quiet writes nothing on stdout or stderr (Warp's and USD's native output included)."""
    source = write_chain_stage(tmp_path / "in.usda")
    assert main(["bake", source, "-o", str(tmp_path / "out.usdc"), "--quiet"]) == 0
    captured = capfd.readouterr()
    assert captured.out == "" and captured.err == ""
    assert (tmp_path / "out.usdc").is_file()


def test_default_output_is_beside_the_input(tmp_path):
    """Verify the default OUTPUT is INPUT_STEM.baked.usdc in the input's folder."""
    source = write_chain_stage(tmp_path / "hero.usda")
    assert main(["bake", source, "--quiet"]) == 0
    assert (tmp_path / "hero.baked.usdc").is_file()


def test_no_input_bakes_the_packaged_example_into_the_current_folder(tmp_path, monkeypatch):
    """Verify `warpdeform bake` alone bakes the packaged example into ./twisting_arm.baked.usdc."""
    monkeypatch.chdir(tmp_path)
    assert main(["bake", "--quiet"]) == 0
    stage = Usd.Stage.Open(str(tmp_path / "twisting_arm.baked.usdc"))
    arm = UsdGeom.Mesh(stage.GetPrimAtPath("/TwistingArm/Arm"))
    assert arm.GetPointsAttr().GetNumTimeSamples() == 49


def test_force_replaces_an_existing_output(tmp_path):
    """Verify --force overwrites, and without it the existing file is kept."""
    source = write_chain_stage(tmp_path / "in.usda")
    output = tmp_path / "out.usda"
    output.write_text("#usda 1.0\n")
    assert main(["bake", source, "-o", str(output), "--quiet"]) == 2
    assert output.read_text() == "#usda 1.0\n"
    assert main(["bake", source, "-o", str(output), "--quiet", "--force"]) == 0
    assert "points.timeSamples" in output.read_text()


def test_module_and_console_script_run(tmp_path):
    """Verify `python -m warpdeform --help` starts, the installed distribution declares the `warpdeform`
    console script for cli.main, and that script runs."""
    from importlib.metadata import entry_points

    scripts = {entry.name: entry.value for entry in entry_points(group="console_scripts") if entry.name == "warpdeform"}
    assert scripts == {"warpdeform": "warpdeform.cli:main"}
    env = dict(os.environ, PYTHONSAFEPATH="1")
    result = subprocess.run([sys.executable, "-m", "warpdeform", "bake", "--help"], capture_output=True, text=True,
                            cwd=tmp_path, env=env, check=False)
    assert result.returncode == 0 and "--frames FRAMESPEC" in result.stdout
    script = os.path.join(os.path.dirname(sys.executable), "warpdeform")
    if not os.path.exists(script):
        pytest.skip("the console script is not installed next to this interpreter")
    result = subprocess.run([script, "bake", str(tmp_path / "missing.usda")], capture_output=True, text=True, check=False)
    assert result.returncode == 2
    assert result.stderr.strip() == f"warpdeform: error: {tmp_path / 'missing.usda'}: no such file"
