"""``warpdeform sculpt`` (warpdeform.jobs.sculpt): surface operations of a stroke document over-sketch the
mesh's silhouette, the edits are stored as a layer, and ``warpdeform bake`` of that layer shows them.

Every check goes through real files: the packaged arm under a USD Camera prim, the command run in-process
through ``warpdeform.cli.main``, the output baked with ``warpdeform.bake`` and re-rendered through the
G-buffer to measure the stroke's distance to the baked mesh's silhouette.
"""

from __future__ import annotations

import copy
import json
import os

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom
from test_pose_cli import _drop, _set, arm_document, arm_files, file_digest, write_doc  # noqa: F401 (fixture)
from test_sketch_pose import TIME
from tolerances import EXACT, SURFACE_SILHOUETTE_MAX_PX, SURFACE_SILHOUETTE_MEAN_PX

from warpdeform.cli import main
from warpdeform.jobs.bake import bake
from warpdeform.sketch import RasterQuery, SketchCamera, Stroke
from warpdeform.sketch.document import SketchScene
from warpdeform.sketch.surface import RoiSolver, extract_silhouettes, match_stroke, stroke_silhouette_distance
from warpdeform.usd import read_camera, read_mesh_edits
from warpdeform.usd.stage import SkelStage

MESH = "/TwistingArm/Arm"
WIDTH, HEIGHT = 640, 360


def run(command, argv, capsys):
    status = main([command, *(str(a) for a in argv)])
    out, err = capsys.readouterr()
    return status, out, err


def camera_of(files):
    return read_camera(Usd.Stage.Open(str(files["shot"])), "/Cam", WIDTH, HEIGHT, time=TIME)


def upper_contour_stroke(mask: np.ndarray, height_px: float = 4.0, span=(0.3, 0.5)) -> np.ndarray:
    """A stroke along the top of the silhouette mask between the fractions ``span`` of its width, raised by
    a ``height_px`` sine bump (pixel centres lie just inside the contour)."""
    columns = np.flatnonzero(mask.any(axis=0))
    xs = np.arange(columns.min() + span[0] * np.ptp(columns), columns.min() + span[1] * np.ptp(columns)).astype(int)
    top = np.array([np.flatnonzero(mask[:, x]).min() for x in xs])
    t = (xs - xs[0]) / (xs[-1] - xs[0])
    return np.stack([xs + 0.5, top - height_px * np.sin(np.pi * t)], axis=1)


def surface_document(files, stroke, *, time=TIME, **options) -> dict:
    doc = arm_document(files)
    doc["image"] = {"width": WIDTH, "height": HEIGHT}
    doc["time"] = time
    doc["operations"] = [{"id": "bump", "type": "surface", "stroke": {"points": np.asarray(stroke).tolist()},
                          "options": options}]
    return doc


def world_points(path, time) -> np.ndarray:
    """The arm's composed points at ``time`` in world space, (n, 3) float64."""
    stage = Usd.Stage.Open(str(path))
    prim = stage.GetPrimAtPath(MESH)
    points = np.array(prim.GetAttribute("points").Get(time), dtype=np.float64)
    matrix = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time), dtype=np.float64)
    return points @ matrix[:3, :3] + matrix[3, :3]


def silhouette_distance(points, faces, camera, stroke) -> tuple[float, float]:
    """Mean and largest distance (pixels) from the stroke to the silhouette of ``points`` under ``camera``."""
    parts = extract_silhouettes(RasterQuery(points, faces, device="cpu").render(camera), faces)
    _, mapping, mean_px = match_stroke(parts, stroke)
    return mean_px, float(mapping.sample_distance_px.max())


def rest_stroke(files, method="attach", time=TIME):
    scene = SketchScene(str(files["shot"]), device="cpu", method=method)
    camera = camera_of(files)
    mask = scene.raster_query(scene.input_pose(time), time).render(camera).silhouette_mask()
    return upper_contour_stroke(mask), scene.mesh.triangles()


@pytest.mark.parametrize("method", ["attach", "lbs", "dqs"])
def test_sculpt_layer_bakes_the_over_sketch(arm_files, tmp_path, capsys, method):
    files = arm_files
    stroke, faces = rest_stroke(files, method)
    doc = write_doc(tmp_path, "strokes.json", surface_document(files, stroke))
    output = tmp_path / "sculpted.usda"
    before = {p: file_digest(files[p]) for p in ("shot", "arm")}
    status, out, err = run("sculpt", [files["shot"], "--strokes", doc, "-o", output, "--method", method, "--json"],
                           capsys)
    assert status == 0, err
    assert {p: file_digest(files[p]) for p in ("shot", "arm")} == before  # the input is never modified
    report = json.loads(out)
    (operation,) = report["operations"]
    assert operation["type"] == "surface" and operation["edit"] == "bump" and report["edits"] == ["bump"]
    assert operation["distance_px_before"] > 2.0  # the stroke really is off the silhouette before
    assert operation["distance_px_after"] < SURFACE_SILHOUETTE_MEAN_PX
    assert operation["max_px_after"] < SURFACE_SILHOUETTE_MAX_PX
    assert operation["roi_size"] > operation["handles"] > 5 and operation["iterations"] == 10
    assert report["method"] == method and report["time"] == TIME

    layer = Sdf.Layer.FindOrOpen(str(output))
    assert layer.GetPrimAtPath(MESH).specifier == Sdf.SpecifierOver
    (edit,) = read_mesh_edits(SkelStage(str(output)), SkelStage(str(output)).rigs[0].meshes[0])
    assert edit.name == "bump" and edit.method == method and len(edit.vertices) > 0

    # The bake of the layer, with the same method, shows the sketched silhouette at the sketch's time ...
    sculpted, plain = tmp_path / "sculpted.usdc", tmp_path / "plain.usdc"
    bake(str(output), str(sculpted), method=method, device="cpu")
    bake(str(files["shot"]), str(plain), method=method, device="cpu")
    camera = camera_of(files)
    mean_px, max_px = silhouette_distance(world_points(sculpted, TIME), faces, camera, stroke)
    assert mean_px < SURFACE_SILHOUETTE_MEAN_PX and max_px < SURFACE_SILHOUETTE_MAX_PX, (mean_px, max_px)
    # ... and on every frame only the edited vertices differ from the plain bake (exactly).
    untouched = np.setdiff1d(np.arange(len(world_points(plain, TIME))), edit.vertices)
    stage_sculpted, stage_plain = Usd.Stage.Open(str(sculpted)), Usd.Stage.Open(str(plain))
    times = stage_plain.GetPrimAtPath(MESH).GetAttribute("points").GetTimeSamples()
    assert len(times) >= 5
    moved = 0.0
    for time in times:
        a = np.array(stage_sculpted.GetPrimAtPath(MESH).GetAttribute("points").Get(time))
        b = np.array(stage_plain.GetPrimAtPath(MESH).GetAttribute("points").Get(time))
        assert np.abs(a[untouched] - b[untouched]).max() == EXACT
        moved = max(moved, float(np.abs(a - b).max()))
    assert moved > 0.01  # the edit is there on the frames too


def test_pose_then_surface_in_one_document(arm_files, tmp_path, capsys):
    """Operations apply in order: the surface stroke is drawn over the arm as the pose operation left it,
    and the output layer holds both the pose and the edit."""
    files = arm_files
    scene = SketchScene(str(files["shot"]), device="cpu")
    camera = camera_of(files)
    mask = scene.raster_query(files["target"], TIME).render(camera).silhouette_mask()
    stroke = upper_contour_stroke(mask, span=(0.15, 0.35))
    doc = arm_document(files)  # the pose operation of tests/test_pose_cli.py, drawn at 1280x720
    surface = surface_document(files, stroke)["operations"][0]
    # Both strokes in one image: the surface stroke's pixels are at 640x360, so scale them to the document.
    surface["stroke"]["points"] = (np.asarray(stroke) * 2.0).tolist()
    doc["operations"].append(surface)
    path = write_doc(tmp_path, "strokes.json", doc)
    output = tmp_path / "both.usda"
    status, out, err = run("sculpt", [files["shot"], "--strokes", path, "-o", output, "--json"], capsys)
    assert status == 0, err
    report = json.loads(out)
    assert [op["type"] for op in report["operations"]] == ["pose", "surface"]
    assert report["operations"][1]["distance_px_after"] < SURFACE_SILHOUETTE_MEAN_PX
    layer = Sdf.Layer.FindOrOpen(str(output))
    assert "rotations" in layer.GetPrimAtPath("/TwistingArm/Skeleton/Animation").attributes
    baked = tmp_path / "both.usdc"
    bake(str(output), str(baked), frames=f"{TIME:g}", device="cpu")
    big = read_camera(Usd.Stage.Open(str(files["shot"])), "/Cam", 1280, 720, time=TIME)
    mean_px, max_px = silhouette_distance(world_points(baked, TIME), scene.mesh.triangles(), big, stroke * 2.0)
    assert mean_px < SURFACE_SILHOUETTE_MEAN_PX and max_px < SURFACE_SILHOUETTE_MAX_PX, (mean_px, max_px)


def test_edits_stack_over_a_sculpted_layer(arm_files, tmp_path, capsys):
    """A second sculpt over the first one's output keeps the first edit and adds its own; reusing a name
    is refused."""
    files = arm_files
    stroke, faces = rest_stroke(files)
    first = tmp_path / "first.usda"
    doc = write_doc(tmp_path, "one.json", surface_document(files, stroke))
    assert run("sculpt", [files["shot"], "--strokes", doc, "-o", first], capsys)[0] == 0
    # The second stroke is drawn over the first sculpt's result, on another stretch of the contour.
    scene = SketchScene(str(first), device="cpu")
    assert [e.name for e in scene.edit_layers] == ["bump"]
    mask = scene.raster_query(scene.input_pose(TIME), TIME).render(camera_of(files)).silhouette_mask()
    second_stroke = upper_contour_stroke(mask, span=(0.6, 0.8))
    second_doc = surface_document(files, second_stroke)
    second_doc["operations"][0]["options"] = {"layer": {"name": "second"}}
    second = tmp_path / "second.usda"
    status, out, err = run("sculpt", [first, "--strokes", write_doc(tmp_path, "two.json", second_doc), "-o", second],
                           capsys)
    assert status == 0, err
    assert "sculpted 1 edit" in out
    assert [e.name for e in read_mesh_edits(SkelStage(str(second)), SkelStage(str(second)).rigs[0].meshes[0])] == \
        ["bump", "second"]
    baked = tmp_path / "second.usdc"
    bake(str(second), str(baked), frames=f"{TIME:g}", device="cpu")
    points = world_points(baked, TIME)
    for each in (stroke, second_stroke):
        mean_px, _ = silhouette_distance(points, faces, camera_of(files), each)
        assert mean_px < SURFACE_SILHOUETTE_MEAN_PX, mean_px

    status, out, err = run("sculpt", [first, "--strokes", doc, "-o", tmp_path / "again.usda"], capsys)
    assert status == 2 and "operations[0].options.layer.name" in err and "already holds an edit named 'bump'" in err
    assert not (tmp_path / "again.usda").exists()


OPTIONS = ["operations", 0, "options"]
MALFORMED = {
    "no stroke": (_drop(["operations", 0, "stroke"]), "operations[0].stroke: missing"),
    "stroke text": (_set(["operations", 0, "stroke"], "abc"), "operations[0].stroke: expected a list"),
    "unknown type": (_set(["operations", 0, "type"], "sculpt"), "operations[0].type: 'sculpt' is not one of pose, surface"),
    "unknown target": (_set([*OPTIONS, "target"], "crease"), "options.target: 'crease' is not one of silhouette"),
    "match text": (_set([*OPTIONS, "match_max_px"], "far"), "options.match_max_px: expected a number"),
    "roi kind": (_set([*OPTIONS, "roi"], {"kind": "screen"}), "options.roi.kind: 'screen' is not one of geodesic"),
    "roi both": (_set([*OPTIONS, "roi"], {"radius": 1.0, "radius_factor": 2.0}), "options.roi: give radius"),
    "roi negative": (_set([*OPTIONS, "roi"], {"radius": -1.0}), "options.roi.radius: expected a positive number"),
    "solver unknown": (_set([*OPTIONS, "solver"], "poisson"), "options.solver: 'poisson' is not one of arap, laplacian"),
    "iterations zero": (_set([*OPTIONS, "solver"], {"max_iterations": 0}), "options.solver.max_iterations: expected a positive"),
    "iterations fraction": (_set([*OPTIONS, "solver"], {"max_iterations": 2.5}), "expected a whole number"),
    "weights uniform": (_set([*OPTIONS, "solver"], {"weights": "uniform"}), "options.solver.weights: 'uniform'"),
    "layer frame": (_set([*OPTIONS, "layer"], {"frame": "world"}), "options.layer.frame: 'world' is not one of attachment"),
    "layer weight text": (_set([*OPTIONS, "layer"], {"weight": "full"}), "options.layer.weight: expected a number"),
    "layer name": (_set([*OPTIONS, "layer"], {"name": "2 bumps"}), "options.layer.name: '2 bumps' is not an identifier"),
    "id not a name": (_set(["operations", 0, "id"], "belly-sil"), "options.layer.name: missing, and the id 'belly-sil'"),
    "far stroke": (_set(["operations", 0, "stroke"], [[5.0, 5.0], [40.0, 8.0], [80.0, 5.0]]),
                   "operations[0].stroke: the stroke matches no silhouette"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_bad_surface_operations_exit_2_with_one_line_and_nothing_written(arm_files, tmp_path, capsys, case):
    edit, expected = MALFORMED[case]
    stroke, _ = rest_stroke(arm_files)
    doc = copy.deepcopy(surface_document(arm_files, stroke))
    edit(doc)
    path = write_doc(tmp_path, "strokes.json", doc)
    status, out, err = run("sculpt", [arm_files["shot"], "--strokes", path, "-o", tmp_path / "out.usda"], capsys)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warpdeform: error: strokes.json: "), err
    assert expected in lines[0], lines[0]
    assert out == "" and sorted(os.listdir(tmp_path)) == ["strokes.json"]


def test_each_command_refuses_the_others_documents(arm_files, tmp_path, capsys):
    stroke, _ = rest_stroke(arm_files)
    surface = write_doc(tmp_path, "surface.json", surface_document(arm_files, stroke))
    status, _, err = run("pose", [arm_files["shot"], "--strokes", surface, "-o", tmp_path / "p.usda"], capsys)
    assert status == 2 and "operations[0] is a 'surface' operation; warpdeform sculpt" in err
    pose = write_doc(tmp_path, "pose.json", arm_document(arm_files))
    status, _, err = run("sculpt", [arm_files["shot"], "--strokes", pose, "-o", tmp_path / "s.usda"], capsys)
    assert status == 2 and "has no 'surface' operation" in err
    status, _, err = run("sculpt", [arm_files["shot"], "--strokes", surface, "-o", tmp_path / "s.jpg"], capsys)
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert sorted(os.listdir(tmp_path)) == ["pose.json", "surface.json"]


def test_arap_tolerance_stops_early_and_equals_the_fixed_count():
    """``solver.tol``: single libigl iterations in a loop give the fixed-count result step for step, and a
    loose tolerance stops before the limit."""
    from meshes import sphere_mesh

    points, faces = sphere_mesh(rings=16, segments=24)
    points = np.asarray(points, np.float64)
    roi = np.arange(len(points))
    fixed = np.array([0, 5, 40, 100, 200, len(points) - 1])
    target = points[fixed] + np.array([0.0, 0.0, 0.2])
    exact = RoiSolver(points, faces, roi, fixed, iterations=6).solve(target)
    stepped = RoiSolver(points, faces, roi, fixed, iterations=6, tol=1e-12)
    np.testing.assert_allclose(stepped.solve(target), exact, rtol=0.0, atol=1e-12)
    assert stepped.iterations_run == 6
    loose = RoiSolver(points, faces, roi, fixed, iterations=50, tol=1e-3)
    loose.solve(target)
    assert 1 <= loose.iterations_run < 50


def test_readme_surface_example_runs(arm_files, tmp_path, capsys):
    """The stroke document README.md shows under `warpdeform sculpt` is valid and, on the packaged arm seen
    from the tests' camera, sculpts the stroke onto the silhouette."""
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme[readme.index("## `warpdeform sculpt`"):]
    example = section[section.index("```json") + len("```json"):]
    doc = json.loads(example[:example.index("```")])
    path = write_doc(tmp_path, "readme.json", doc)
    status, out, err = run("sculpt", [arm_files["shot"], "--strokes", path, "-o", tmp_path / "s.usda", "--json"],
                           capsys)
    assert status == 0, err
    (operation,) = json.loads(out)["operations"]
    assert operation["distance_px_before"] > 1.0 and operation["distance_px_after"] < SURFACE_SILHOUETTE_MEAN_PX


@pytest.mark.parametrize("method", ["attach", "lbs", "dqs"])
def test_sculpt_posed_cesium_man(tmp_path, capsys, method):
    """A third-party character in mid-animation (CesiumMan, frame 10, seen from the side): strokes over two
    stretches of its outer contour are sculpted there by each deformer, within the issue's distances, as the
    bake of the output shows them."""
    from shared_assets import asset_path
    from test_sketch_pose import document_dict
    from test_sketch_surface import over_sketch

    asset, time = asset_path("CesiumMan.usdz"), 10.0
    scene = SketchScene(asset, device="cpu", method=method)
    points = scene.deformed_points(scene.input_pose(time), time)
    centre = (points.min(axis=0) + points.max(axis=0)) / 2.0
    extent = np.ptp(points, axis=0)
    view = SketchCamera.look_at(centre + 4.5 * np.eye(3)[np.argmin(extent)], centre, np.eye(3)[np.argmax(extent)],
                                np.radians(25), (480, 360))
    faces = scene.mesh.triangles()
    gbuffer = RasterQuery(points, faces, device="cpu").render(view)
    outline = extract_silhouettes(gbuffer, faces)[0]
    strokes = [over_sketch(outline, gbuffer.hit_mask, int(where * len(outline.pixels)), 40, 4.0) for where in (0.1, 0.4)]
    operations = [{"id": f"edit{i}", "type": "surface", "stroke": stroke.tolist()} for i, stroke in enumerate(strokes)]
    doc = document_dict(view, scene.skeleton.path, operations, mesh=scene.mesh.path)
    doc["time"] = time
    output = tmp_path / "sculpted.usda"
    status, out, err = run("sculpt", [asset, "--strokes", write_doc(tmp_path, "s.json", doc), "-o", output,
                                      "--method", method, "--json"], capsys)
    assert status == 0, err
    for operation in json.loads(out)["operations"]:
        assert operation["distance_px_before"] > 2.0
        assert operation["distance_px_after"] < SURFACE_SILHOUETTE_MEAN_PX
        assert operation["max_px_after"] < SURFACE_SILHOUETTE_MAX_PX
    baked = tmp_path / "sculpted.usdc"
    bake(str(output), str(baked), frames=f"{time:g}", method=method, device="cpu")
    stage = Usd.Stage.Open(str(baked))
    prim = stage.GetPrimAtPath(scene.mesh.path)
    matrix = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time), dtype=np.float64)
    world = np.array(prim.GetAttribute("points").Get(time), dtype=np.float64) @ matrix[:3, :3] + matrix[3, :3]
    rendered = RasterQuery(world, faces, device="cpu").render(view)
    for stroke in strokes:
        mean_px, max_px = stroke_silhouette_distance(rendered, Stroke(stroke))
        assert mean_px < SURFACE_SILHOUETTE_MEAN_PX and max_px < SURFACE_SILHOUETTE_MAX_PX, (mean_px, max_px)


def test_a_mesh_too_coarse_for_the_stroke_gets_a_warning(tmp_path, capsys):
    """RiggedSimple's 160-vertex cylinder cannot take a 3 px bump between two of its contour vertices: the
    edit is written, and the summary warns with the distance left."""
    from shared_assets import asset_path
    from test_sketch_pose import document_dict
    from test_sketch_surface import over_sketch

    asset = asset_path("RiggedSimple.usdz")
    scene = SketchScene(asset, device="cpu")
    time = (scene.source.info.start_time_code + scene.source.info.end_time_code) / 2.0
    points = scene.deformed_points(scene.input_pose(time), time)
    centre, extent = (points.min(axis=0) + points.max(axis=0)) / 2.0, np.ptp(points, axis=0)
    view = SketchCamera.look_at(centre + 3.0 * extent.max() * np.eye(3)[np.argmin(extent)], centre,
                                np.eye(3)[np.argmax(extent)], np.radians(30), (400, 300))
    faces = scene.mesh.triangles()
    gbuffer = RasterQuery(points, faces, device="cpu").render(view)
    outline = extract_silhouettes(gbuffer, faces)[0]
    stroke = over_sketch(outline, gbuffer.hit_mask, int(0.2 * len(outline.pixels)), 30, 3.0)
    doc = document_dict(view, scene.skeleton.path, [{"id": "e", "type": "surface", "stroke": stroke.tolist()}],
                        mesh=scene.mesh.path)
    doc["time"] = time
    output = tmp_path / "coarse.usda"
    status, out, err = run("sculpt", [asset, "--strokes", write_doc(tmp_path, "s.json", doc), "-o", output], capsys)
    assert status == 0 and output.exists()
    assert "warning: operation e: the new silhouette is still" in err and "too coarse" in err
    assert out.startswith("sculpted 1 edit")
