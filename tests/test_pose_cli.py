"""``warpdeform pose`` (warpdeform.jobs.pose): the stroke document solved on a stage, written as a layer.

The command is run in-process through ``warpdeform.cli.main(["pose", ...])``, once as a real
``python -m warpdeform pose`` process. Strokes come from a known target pose of
the packaged arm, as in tests/test_sketch_pose.py.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel
from test_sketch_pose import ARM_ANGLES, TIME, document_dict, drawn, target_pose
from tolerances import POSE_ANGLE_DEGREES, POSE_JOINT_PX, POSE_STRETCH_RTOL

from warpdeform.cli import example_path, main
from warpdeform.jobs.bake import bake
from warpdeform.rig.pose import quat_multiply
from warpdeform.sketch.camera import SketchCamera
from warpdeform.sketch.document import SketchScene
from warpdeform.usd import read_camera
from warpdeform.usd.stage import SkelStage

ANIMATION = "/TwistingArm/Skeleton/Animation"
SKELETON = "/TwistingArm/Skeleton"
CHAIN = ["shoulder", "shoulder/elbow", "shoulder/elbow/wrist"]


def run(argv, capsys):
    status = main(["pose", *(str(a) for a in argv)])
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture(scope="module")
def arm_files(tmp_path_factory):
    """A folder with ``arm.usda`` (the packaged arm) and ``shot.usda`` (arm plus a Camera prim ``/Cam``
    looking at it along -Z from 22 units), the camera as a SketchCamera, and the target pose's
    strokes."""
    folder = tmp_path_factory.mktemp("pose_cli")
    shutil.copy(example_path(), folder / "arm.usda")
    layer = Sdf.Layer.CreateNew(str(folder / "shot.usda"))
    layer.subLayerPaths.append("arm.usda")
    layer.Save()
    stage = Usd.Stage.Open(str(folder / "shot.usda"))
    camera_prim = UsdGeom.Camera.Define(stage, "/Cam")
    camera_prim.AddTranslateOp().Set(Gf.Vec3d(2.3, 12.0, 22.0))
    camera_prim.GetFocalLengthAttr().Set(35.0)
    camera_prim.GetHorizontalApertureAttr().Set(36.0)
    camera_prim.GetVerticalApertureAttr().Set(20.25)
    camera_prim.GetClippingRangeAttr().Set(Gf.Vec2f(0.1, 1000.0))
    stage.GetRootLayer().Save()
    camera = read_camera(stage, "/Cam", 1280, 720, time=TIME)
    scene = SketchScene(str(folder / "arm.usda"), device="cpu")
    target = target_pose(scene, ARM_ANGLES)
    rest_px, _ = camera.project(scene.joint_world(scene.input_pose(TIME), TIME))
    target_px, _ = camera.project(scene.joint_world(target, TIME))
    return {"folder": folder, "shot": folder / "shot.usda", "arm": folder / "arm.usda", "camera": camera,
            "scene": scene, "target": target, "rest_px": rest_px, "target_px": target_px}


def arm_document(files, **options) -> dict:
    doc = document_dict(files["camera"], SKELETON, [{
        "id": "arm_raise", "type": "pose",
        "baseline": {"points": drawn(files["rest_px"]).tolist()},
        "offset": {"points": drawn(files["target_px"]).tolist()},
        "options": {"select": "surface", "correspondence": "frame", "depth": "view_plane", **options},
    }], mesh="/TwistingArm/Arm", stage="shot.usda")
    doc["camera"] = {"prim": "/Cam"}
    return doc


def write_doc(folder, name, doc) -> str:
    path = os.path.join(folder, name)
    with open(path, "w", encoding="utf-8") as stream:
        json.dump(doc, stream)
    return path


def file_digest(path) -> str:
    with open(path, "rb") as stream:
        return hashlib.sha256(stream.read()).hexdigest()


def anim_values(stage, name, time):
    animation = UsdSkel.Animation(stage.GetPrimAtPath(ANIMATION))
    attr = animation.GetRotationsAttr() if name == "rotations" else animation.GetTranslationsAttr()
    return np.array(attr.Get(time), dtype=np.float64)


def mesh_points(path) -> np.ndarray:
    """The arm mesh's points at TIME on the stage of ``path``, (n, 3) float64."""
    stage = Usd.Stage.Open(str(path))
    return np.array(stage.GetPrimAtPath("/TwistingArm/Arm").GetAttribute("points").Get(TIME), dtype=np.float64)


def quat_angle_degrees(a, b) -> np.ndarray:
    dot = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1)) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))


def test_pose_key_layer_composes_over_input_and_bakes(arm_files, tmp_path, capsys):
    files = arm_files
    doc = write_doc(tmp_path, "strokes.json", arm_document(files))
    output = tmp_path / "posed.usda"
    before = {p: file_digest(files[p]) for p in ("shot", "arm")}
    status, out, err = run([files["shot"], "--strokes", doc, "-o", output, "--json"], capsys)
    assert status == 0, err
    report = json.loads(out)
    operation = report["operations"][0]
    assert operation["chain"] == CHAIN and operation["selection"] == "surface"
    assert set(operation["residual_px"]) == set(CHAIN)
    assert max(operation["residual_px"].values()) < POSE_JOINT_PX
    assert operation["iterations"]["greedy_passes"] >= 2 and operation["iterations"]["nfev"] >= 1
    assert report["seconds"] > 0 and report["mode"] == "key" and report["time"] == TIME
    assert {p: file_digest(files[p]) for p in ("shot", "arm")} == before  # the input is never modified

    layer = Sdf.Layer.FindOrOpen(str(output))
    assert [os.path.normpath(os.path.join(tmp_path, p)) for p in layer.subLayerPaths] == [str(files["shot"])]
    spec = layer.GetPrimAtPath(ANIMATION)
    assert spec.specifier == Sdf.SpecifierOver
    assert set(spec.attributes.keys()) == {"rotations"}  # no stretch: no translations, never scales
    input_stage = Usd.Stage.Open(str(files["shot"]))
    posed_stage = Usd.Stage.Open(str(output))
    rotations = UsdSkel.Animation(posed_stage.GetPrimAtPath(ANIMATION)).GetRotationsAttr()
    original = UsdSkel.Animation(input_stage.GetPrimAtPath(ANIMATION)).GetRotationsAttr()
    assert list(rotations.GetTimeSamples()) == list(original.GetTimeSamples())  # every key kept (T was one)
    for time in original.GetTimeSamples()[1:]:
        np.testing.assert_array_equal(anim_values(posed_stage, "rotations", time), anim_values(input_stage, "rotations", time))
    # The composed stage holds the target pose: its joints project onto the target's.
    target = files["target"]
    posed = SkelStage(str(output))
    solved = posed.joint_transforms(0, TIME)
    skel_to_world = files["scene"].skel_to_world(TIME)
    joints_px, _ = files["camera"].project((solved @ skel_to_world)[:, 3, :3])
    assert np.linalg.norm(joints_px - files["target_px"], axis=1).max() < POSE_JOINT_PX
    assert quat_angle_degrees(anim_values(posed_stage, "rotations", TIME)[:2], target.rotations[:2]).max() < POSE_ANGLE_DEGREES

    # bake of the posed layer shows the posed joints: its points are the deformer's at the target pose.
    baked = tmp_path / "posed.baked.usdc"
    bake(str(output), str(baked), frames=f"{TIME:g}", device="cpu")
    baked_points = mesh_points(baked)
    unposed = tmp_path / "unposed.baked.usdc"
    bake(str(files["shot"]), str(unposed), frames=f"{TIME:g}", device="cpu")
    unposed_points = mesh_points(unposed)
    from warpdeform.deform import make_deformer, mesh_binding

    rig = posed.rigs[0]
    binding, _ = mesh_binding(rig.meshes[0], rig.skeleton, None, device="cpu")
    deformer = make_deformer("attach", rig.skeleton, rig.meshes[0], binding=binding, device="cpu")
    deformer.deform(target.to_skel_transforms(rig.skeleton.joint_parent), posed.skel_to_mesh(0, 0, TIME))
    expected = deformer.download()
    pixels_per_unit = files["camera"].fx / 22.0
    assert np.abs(baked_points - expected).max() < POSE_JOINT_PX / pixels_per_unit
    assert np.abs(unposed_points - expected).max() > 1.0  # the pose moved the hand by units


def test_pose_additive_offsets_every_sample(arm_files, tmp_path, capsys):
    files = arm_files
    doc = write_doc(tmp_path, "strokes.json", arm_document(files, output="additive"))
    output = tmp_path / "posed.usdc"
    status, out, err = run([files["shot"], "--strokes", doc, "-o", output, "--quiet"], capsys)
    assert status == 0, err
    assert out == "" and err == ""
    input_stage, posed_stage = Usd.Stage.Open(str(files["shot"])), Usd.Stage.Open(str(output))
    at_t = anim_values(posed_stage, "rotations", TIME)
    delta = quat_multiply(at_t, anim_values(input_stage, "rotations", TIME) * [-1, -1, -1, 1])
    for time in (7.0, 13.0, 24.5, 48.0):
        before, after = anim_values(input_stage, "rotations", time), anim_values(posed_stage, "rotations", time)
        np.testing.assert_allclose(after[:2], quat_multiply(delta[:2], before[:2]), rtol=0.0, atol=1e-6)
        np.testing.assert_array_equal(after[2], before[2])  # the wrist was not solved
    assert quat_angle_degrees(at_t[:2], files["target"].rotations[:2]).max() < POSE_ANGLE_DEGREES


def test_pose_stretch_writes_translations_never_scales(arm_files, tmp_path, capsys):
    files = arm_files
    doc = arm_document(files, correspondence="absolute", stretch={"enabled": True, "min": 0.5, "max": 2.0})
    longer = files["target_px"][0] + 1.25 * (files["target_px"] - files["target_px"][0])
    doc["operations"][0]["offset"] = {"points": drawn(longer).tolist()}
    output = tmp_path / "stretched.usda"
    status, out, err = run([files["shot"], "--strokes", write_doc(tmp_path, "s.json", doc), "-o", output, "--json"], capsys)
    assert status == 0, err
    report = json.loads(out)
    assert max(report["operations"][0]["residual_px"].values()) < POSE_JOINT_PX
    layer = Sdf.Layer.FindOrOpen(str(output))
    assert set(layer.GetPrimAtPath(ANIMATION).attributes.keys()) == {"rotations", "translations"}
    input_stage, posed_stage = Usd.Stage.Open(str(files["shot"])), Usd.Stage.Open(str(output))
    ratio = (np.linalg.norm(anim_values(posed_stage, "translations", TIME), axis=1)
             / np.linalg.norm(np.maximum(anim_values(input_stage, "translations", TIME), 1e-30), axis=1))
    np.testing.assert_allclose(ratio[1:], 1.25, rtol=POSE_STRETCH_RTOL, atol=0.0)
    np.testing.assert_array_equal(anim_values(posed_stage, "translations", 13.0), anim_values(input_stage, "translations", 13.0))
    scales = UsdSkel.Animation(posed_stage.GetPrimAtPath(ANIMATION)).GetScalesAttr()
    original = UsdSkel.Animation(input_stage.GetPrimAtPath(ANIMATION)).GetScalesAttr()
    np.testing.assert_array_equal(np.array(scales.Get(TIME)), np.array(original.Get(TIME)))


def test_pose_time_option_keys_another_time(arm_files, tmp_path, capsys):
    files = arm_files
    doc = write_doc(tmp_path, "strokes.json", arm_document(files))
    output = tmp_path / "posed.usda"
    status, _, err = run([files["shot"], "--strokes", doc, "-o", output, "--time", "3.5", "--quiet"], capsys)
    assert status == 0, err
    stage = Usd.Stage.Open(str(output))
    rotations = UsdSkel.Animation(stage.GetPrimAtPath(ANIMATION)).GetRotationsAttr()
    assert 3.5 in rotations.GetTimeSamples() and 7.0 in rotations.GetTimeSamples()
    # The output exists now: without --force a second run is refused and leaves it as it was.
    digest = file_digest(output)
    status, _, err = run([files["shot"], "--strokes", doc, "-o", output], capsys)
    assert status == 2 and "already exists" in err and len(err.strip().splitlines()) == 1
    assert file_digest(output) == digest


def _drop(path):
    def edit(doc):
        node = doc
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return edit


def _set(path, value):
    def edit(doc):
        node = doc
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return edit


MALFORMED = {
    "no format": (_drop(["format"]), "format: missing"),
    "no version": (_drop(["version"]), "version: missing"),
    "no image": (_drop(["image"]), "image: missing"),
    "no width": (_drop(["image", "width"]), "image.width: missing"),
    "no height": (_drop(["image", "height"]), "image.height: missing"),
    "no time": (_drop(["time"]), "time: missing"),
    "no camera": (_drop(["camera"]), "camera: missing"),
    "no skeleton": (_drop(["skeleton"]), "skeleton: missing"),
    "no operations": (_drop(["operations"]), "operations: missing"),
    "no type": (_drop(["operations", 0, "type"]), "operations[0].type: missing"),
    "no baseline": (_drop(["operations", 0, "baseline"]), "operations[0].baseline: missing"),
    "no offset": (_drop(["operations", 0, "offset"]), "operations[0].offset: missing"),
    "wrong format": (_set(["format"], "svg"), "format: expected 'warpdeform-sketch'"),
    "width text": (_set(["image", "width"], "1280"), "image.width: expected a number"),
    "time text": (_set(["time"], "one"), "time: expected a number"),
    "operations object": (_set(["operations"], {}), "operations: expected a non-empty list"),
    "baseline text": (_set(["operations", 0, "baseline"], "abc"), "operations[0].baseline: expected a list of [x, y] pixel pairs"),
    "baseline triples": (_set(["operations", 0, "baseline"], [[1, 2, 3], [4, 5, 6]]),
                         "operations[0].baseline: expected a list of [x, y] pixel pairs"),
    "offset points text": (_set(["operations", 0, "offset", "points"], [[1, "x"]]),
                           "operations[0].offset.points: expected a list of [x, y] pixel pairs"),
    "stretch enabled text": (_set(["operations", 0, "options", "stretch"], {"enabled": "yes"}),
                             "operations[0].options.stretch.enabled: expected true or false"),
    "unknown solver": (_set(["operations", 0, "options", "solver"], {"type": "newton"}),
                       "operations[0].options.solver.type: 'newton' is not one of"),
    "unknown depth": (_set(["operations", 0, "options", "depth"], "free"), "operations[0].options.depth: 'free'"),
    "unknown joint": (_set(["operations", 0, "options", "chain"], ["shoulder", "nope"]),
                      "operations[0].options.chain[1]: no joint 'nope'"),
    "camera prim absent": (_set(["camera"], {"prim": "/NoCam"}), "camera.prim: /NoCam: no camera prim"),
    "camera prim not a camera": (_set(["camera"], {"prim": "/TwistingArm"}), "camera.prim: /TwistingArm: is a SkelRoot"),
    "unknown skeleton": (_set(["skeleton"], "/Nope"), "skeleton: "),
    "unknown mesh": (_set(["mesh"], "/TwistingArm/Nope"), "mesh: "),
    "chain not a path": (_set(["operations", 0, "options", "chain"], ["shoulder", "shoulder/elbow/wrist"]),
                         "operations[0].options.chain[1]: joint 'shoulder/elbow/wrist' is not a child"),
    "negative focal": (_set(["camera"], {"explicit": {"intrinsics_px": {"fx": -1, "fy": 1, "cx": 0, "cy": 0},
                                                      "camera_to_world": np.eye(4).tolist()}}),
                       "camera.explicit.intrinsics_px.fx: expected a positive number"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_documents_exit_2_with_one_line_and_nothing_written(arm_files, tmp_path, capsys, case):
    edit, expected = MALFORMED[case]
    doc = copy.deepcopy(arm_document(arm_files))
    edit(doc)
    path = write_doc(tmp_path, "strokes.json", doc)
    output = tmp_path / "posed.usda"
    status, out, err = run([arm_files["shot"], "--strokes", path, "-o", output], capsys)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("warpdeform: error: ")
    assert expected in lines[0], lines[0]
    assert "strokes.json: " in lines[0]
    assert out == ""
    assert sorted(os.listdir(tmp_path)) == ["strokes.json"]  # nothing written, no temporaries


def test_unreadable_documents_exit_2(arm_files, tmp_path, capsys):
    (tmp_path / "bad.json").write_text("{not json")
    for doc, expected in ((tmp_path / "bad.json", "bad.json: not JSON"), (tmp_path / "none.json", "no such stroke document")):
        status, _, err = run([arm_files["shot"], "--strokes", doc, "-o", tmp_path / "o.usda"], capsys)
        assert status == 2 and expected in err and len(err.strip().splitlines()) == 1
    status, _, err = run([arm_files["shot"], "-o", tmp_path / "o.usda"], capsys)
    assert status == 2 and "--strokes" in err
    assert not (tmp_path / "o.usda").exists()


def test_pose_runs_as_a_module(arm_files, tmp_path):
    doc = write_doc(tmp_path, "strokes.json", arm_document(arm_files))
    output = tmp_path / "posed.usda"
    command = [sys.executable, "-m", "warpdeform", "pose", str(arm_files["shot"]), "--strokes", doc, "-o", str(output)]
    done = subprocess.run(command, capture_output=True, text=True, cwd="/")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("posed 1 operation at time 1 (key)")
    assert output.exists()
    done = subprocess.run(command, capture_output=True, text=True, cwd="/")
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1


def test_explicit_camera_document_matches_the_prim(arm_files):
    """The document's explicit intrinsics (SketchCamera written as JSON) give back the same camera."""
    camera = arm_files["camera"]
    doc = document_dict(camera, SKELETON, arm_document(arm_files)["operations"])
    from warpdeform.sketch.document import SketchDocument

    loaded = SketchDocument.from_dict(doc)
    rebuilt = arm_files["scene"].camera(loaded.camera, loaded.width, loaded.height, TIME)
    assert isinstance(rebuilt, SketchCamera)
    points = np.array([[0.0, 12.0, 0.0], [5.8, 12.0, 1.0]])
    np.testing.assert_allclose(rebuilt.project(points)[0], camera.project(points)[0], rtol=0.0, atol=1e-9)


def test_readme_document_example_is_valid():
    """Verify the stroke document README.md shows under `warpdeform pose` passes the document's own
    validation (a README example that drifted from the format would fail here)."""
    from pathlib import Path

    from warpdeform.sketch.document import SketchDocument

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme[readme.index("## `warpdeform pose`"):]
    example = section[section.index("```json") + len("```json"):]
    doc = SketchDocument.from_dict(json.loads(example[:example.index("```")]), label="README.md")
    assert doc.width == 1280 and doc.camera.prim == "/Cam" and len(doc.operations) == 1
