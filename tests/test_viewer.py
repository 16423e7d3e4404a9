"""``warpdeform view`` (warpdeform.viewer): a real VTK window under Xvfb, driven by injected interactor
events (``SetEventInformation`` + ``InvokeEvent``, display coordinates), against the commands it must agree
with: the pose it solves equals the one ``warpdeform pose`` gives from the stroke document it saves, and a
surface stroke's layer equals ``warpdeform sculpt``'s.

The display: ``$DISPLAY`` when set, else an Xvfb started here (``.ci/run`` installs Debian's ``xvfb``);
skipped with the reason only when neither can be had.
"""

from __future__ import annotations

import gc
import json
import os
import shutil
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdSkel
from test_pose_cli import ANIMATION, arm_files, file_digest, write_doc  # noqa: F401 (fixture)
from test_sculpt_cli import upper_contour_stroke
from test_sketch_pose import TIME, drawn
from tolerances import EXACT, POSE_JOINT_PX, VIEWER_CAMERA_PX, VIEWER_POSE_ATOL
from usd_checks import validation_issues

from warpdeform.cli import main
from warpdeform.usd import read_camera, read_mesh_edits
from warpdeform.usd.stage import SkelStage

WIDTH, HEIGHT = 640, 360


@pytest.fixture(scope="module")
def display():
    """A usable X display for the module: ``$DISPLAY``, else a fresh Xvfb (stopped afterwards)."""
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    binary = shutil.which("Xvfb")
    if binary is None:
        pytest.skip("no display can be made: DISPLAY is unset and Xvfb is not installed (apt-get install xvfb)")
    read_end, write_end = os.pipe()
    process = subprocess.Popen([binary, "-displayfd", str(write_end), "-screen", "0", "1280x1024x24", "-nolisten",
                                "tcp"], pass_fds=(write_end,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_end)
    with os.fdopen(read_end) as stream:
        number = stream.readline().strip()
    if not number:
        process.kill()
        pytest.skip("no display can be made: Xvfb did not start")
    os.environ["DISPLAY"] = f":{number}"
    try:
        yield os.environ["DISPLAY"]
    finally:
        gc.collect()  # windows a failed test's traceback kept: their X connections close before the server
        del os.environ["DISPLAY"]
        process.terminate()
        process.wait(timeout=10)


def open_window(path, display, **options):
    from warpdeform.viewer import ViewerSession
    from warpdeform.viewer.window import ViewerWindow

    session = ViewerSession(str(path), device="cpu", method=options.pop("method", "attach"))
    session.play_range(options.pop("frames", None))
    return ViewerWindow(session, size=(WIDTH, HEIGHT), **options)


def key(window, keysym: str) -> None:
    iren = window.plotter.iren.interactor
    iren.SetKeyEventInformation(0, 0, keysym if len(keysym) == 1 else "\0", 0, keysym)
    iren.InvokeEvent("KeyPressEvent")
    iren.InvokeEvent("CharEvent")


def drag(window, pixels) -> None:
    """Press at the first document pixel, move through the others, release at the last."""
    window.inject_drag(pixels)


def skel_transforms(path, time) -> np.ndarray:
    return SkelStage(str(path)).joint_transforms(0, time)


def test_window_camera_projects_as_vtk(arm_files, display):
    """The strokes' camera the viewer derives from its VTK camera projects world points where VTK draws
    them; looking through a prim camera gives that prim's SketchCamera back."""
    window = open_window(arm_files["shot"], display, camera_prim="/Cam", time=TIME)
    try:
        renderer = window.plotter.renderer
        for setup in ("prim", "navigated"):
            if setup == "navigated":
                window.plotter.camera.azimuth = 35.0
                window.plotter.camera.elevation = 20.0
                renderer.GetActiveCamera().SetWindowCenter(0.1, -0.2)
            camera = window.current_camera()
            scene = window.session.scene()
            world = scene.joint_world(scene.input_pose(TIME), TIME)
            ours, _ = camera.project(world)
            theirs = []
            for point in world:
                renderer.SetWorldPoint(*point, 1.0)
                renderer.WorldToDisplay()
                x, y, _ = renderer.GetDisplayPoint()
                theirs.append([x, HEIGHT - y])
            np.testing.assert_allclose(ours, theirs, rtol=EXACT, atol=VIEWER_CAMERA_PX)
        prim = read_camera(Usd.Stage.Open(str(arm_files["shot"])), "/Cam", WIDTH, HEIGHT, time=TIME)
        window.set_mode("baseline")  # a stroke mode returns to the prim's view
        back = window.current_camera()
        np.testing.assert_allclose(back.camera_to_world, prim.camera_to_world, rtol=EXACT, atol=1e-9)
        np.testing.assert_allclose([back.fx, back.fy, back.cx, back.cy], [prim.fx, prim.fy, prim.cx, prim.cy],
                                   rtol=EXACT, atol=VIEWER_CAMERA_PX)
    finally:
        window.close()


def test_mouse_strokes_and_knot_drag_pose_like_warpdeform_pose(arm_files, display, tmp_path, capsys):
    """A baseline and an offset stroke drawn with the mouse, then an offset knot dragged: the pose solves on
    release and while dragging; undo / redo step over the drag; the saved document through
    ``warpdeform pose`` gives the viewer's pose, and the viewer's own layer is that command's layer."""
    files = arm_files
    strokes, layer = tmp_path / "arm.strokes.json", tmp_path / "arm.posed.usda"
    window = open_window(files["shot"], display, camera_prim="/Cam", time=TIME, strokes_path=str(strokes),
                         layer_path=str(layer))
    try:
        session = window.session
        camera = window.current_camera()
        scene = session.scene()
        rest_px, _ = camera.project(scene.joint_world(scene.input_pose(TIME), TIME))
        target_px, _ = camera.project(scene.joint_world(files["target"], TIME))
        key(window, "b")
        assert window.mode == "baseline"
        drag(window, drawn(rest_px))
        assert window.mode == "offset" and not session.operations  # a baseline waits for its offset
        drag(window, drawn(target_px))
        (operation,) = session.operations
        assert operation["type"] == "pose" and window.mode == "baseline"
        solved = session.solution.pose
        solved_px, _ = camera.project(scene.joint_world(solved, TIME))
        assert np.linalg.norm(solved_px[1:] - target_px[1:], axis=1).max() < 2.0  # strokes quantised to pixels
        assert window.solve_ms is not None and window.solve_ms > 0

        # Drag the offset's last knot 10 px down in three moves: it re-solves on every move.
        knots = {k: v for i, k, v in session.knots()}
        end = knots["offset"][-1]
        down = np.array([0.0, 1.0])
        moves = [end, end + 4 * down, end + 7 * down, end + 10 * down]
        drag(window, moves)
        moved = session.parsed().operations[0].offset.knots
        np.testing.assert_allclose(moved[-1], np.floor(end + 10 * down) + 0.5, rtol=EXACT, atol=1e-9)
        dragged = session.solution.pose
        assert not np.allclose(dragged.rotations, solved.rotations)
        wrist_px, _ = camera.project(scene.joint_world(dragged, TIME))
        assert wrist_px[-1, 1] > solved_px[-1, 1] + 3.0  # the hand follows the knot down

        key(window, "z")  # undo the drag (one step)
        np.testing.assert_allclose(session.solution.pose.rotations, solved.rotations, rtol=EXACT, atol=1e-12)
        key(window, "y")
        np.testing.assert_allclose(session.solution.pose.rotations, dragged.rotations, rtol=EXACT, atol=1e-12)

        key(window, "x")  # save
        assert strokes.is_file() and layer.is_file()
    finally:
        window.close()

    document = json.loads(strokes.read_text())
    assert document["camera"] == {"prim": "/Cam"} and document["time"] == TIME
    assert document["image"]["width"] == WIDTH and len(document["operations"]) == 1
    by_command = tmp_path / "by_command.usda"
    assert main(["pose", str(files["shot"]), "--strokes", str(strokes), "-o", str(by_command)]) == 0, \
        capsys.readouterr().err
    expected = dragged.to_skel_transforms(scene.parents)
    np.testing.assert_allclose(skel_transforms(by_command, TIME), expected, rtol=EXACT, atol=VIEWER_POSE_ATOL)
    stages = [Usd.Stage.Open(str(path)) for path in (layer, by_command)]  # kept alive while read
    ours, theirs = (UsdSkel.Animation(stage.GetPrimAtPath(ANIMATION)).GetRotationsAttr() for stage in stages)
    assert list(ours.GetTimeSamples()) == list(theirs.GetTimeSamples())
    for sample in ours.GetTimeSamples():
        np.testing.assert_array_equal(np.array(ours.Get(sample)), np.array(theirs.Get(sample)))
    # A valid layer over the input: no validation issue the input does not already have.
    assert validation_issues(str(layer)) <= validation_issues(str(files["shot"]))
    assert Sdf.Layer.FindOrOpen(str(layer)).subLayerPaths[0].endswith("shot.usda")


def test_surface_stroke_saves_the_sculpt_layer(arm_files, display, tmp_path, capsys):
    """A surface stroke drawn over the arm's upper contour: the viewer's sculpt layer holds the same edit
    as ``warpdeform sculpt`` of the saved document."""
    files = arm_files
    strokes, layer = tmp_path / "surface.strokes.json", tmp_path / "surface.sculpted.usda"
    window = open_window(files["shot"], display, camera_prim="/Cam", time=TIME, strokes_path=str(strokes),
                         layer_path=str(layer))
    try:
        session = window.session
        scene = session.scene()
        mask = scene.raster_query(scene.input_pose(TIME), TIME).render(window.current_camera()).silhouette_mask()
        stroke = upper_contour_stroke(mask)
        key(window, "s")
        drag(window, stroke[::3])
        (operation,) = session.operations
        assert operation["type"] == "surface"
        (result,) = session.solution.results
        assert result.kind == "surface" and len(result.layer.vertices) > 0
        edited = np.array(window.mesh.points)
        key(window, "z")  # undo: the edit layer leaves the scene, the mesh shows without it
        assert not session.operations and scene.edit_layers == []
        unedited = np.array(window.mesh.points)
        moved = np.abs(edited - unedited).max(axis=1)
        assert moved.max() > 0.01 and np.count_nonzero(moved) <= len(result.edit.roi)
        key(window, "y")
        np.testing.assert_array_equal(np.array(window.mesh.points), edited)
        window.save()
    finally:
        window.close()
    by_command = tmp_path / "by_command.usda"
    assert main(["sculpt", str(files["shot"]), "--strokes", str(strokes), "-o", str(by_command)]) == 0, \
        capsys.readouterr().err
    source_ours, source_theirs = SkelStage(str(layer)), SkelStage(str(by_command))
    (ours,) = read_mesh_edits(source_ours, source_ours.rigs[0].meshes[0])
    (theirs,) = read_mesh_edits(source_theirs, source_theirs.rigs[0].meshes[0])
    np.testing.assert_array_equal(ours.vertices, theirs.vertices)
    np.testing.assert_array_equal(ours.offsets, theirs.offsets)
    assert validation_issues(str(layer)) <= validation_issues(str(files["shot"]))


def test_playback_advances_frames_in_place(arm_files, display):
    """Space starts playback; each timer event draws the next frame (looping at the end) by overwriting
    the mesh's points array in place; the HUD shows the frame's deform / query / draw split."""
    window = open_window(arm_files["shot"], display, frames="1:10")
    try:
        data = window.mesh.GetPoints().GetData()
        before = np.array(window.mesh.points)
        assert window.frame == 0
        key(window, "space")
        assert window.playing
        iren = window.plotter.iren.interactor
        for _ in range(3):
            iren.InvokeEvent("TimerEvent")
        assert window.frame == 3 and window.time == 4.0
        assert window.mesh.GetPoints().GetData() is data  # the same VTK array, written in place
        assert np.abs(np.array(window.mesh.points) - before).max() > 0.01
        window.show_frame(len(window.times) - 1)
        iren.InvokeEvent("TimerEvent")
        assert window.frame == 0  # loops
        hud = window.hud.GetInput()
        assert "deform" in hud and "query" in hud and "draw" in hud and "fps" in hud
        key(window, "space")
        iren.InvokeEvent("TimerEvent")
        assert window.frame == 0 and not window.playing
        # A joint-control slider (the elbow's thickness) changes the attach mesh through the widget's event.
        key(window, "bracketright")
        assert window.selected_joint == 1
        plain = np.array(window.mesh.points)
        slider = window.control_sliders["thickness"]
        slider.GetRepresentation().SetValue(1.8)
        slider.InvokeEvent("EndInteractionEvent")
        assert window.control_overrides == {1: {"thickness": pytest.approx(1.8)}}
        assert np.abs(np.array(window.mesh.points) - plain).max() > 0.05
        key(window, "c")  # bone colours
        assert window.color == "bone" and window.actor.mapper.GetScalarVisibility()
        key(window, "c")  # edge strain: the thickened elbow stretches its edges
        assert window.color == "metric:edge-strain"
        strain = np.array(window.mesh.point_data["metric"])
        assert np.all(np.isfinite(strain)) and strain.max() > 10.0  # percent
        key(window, "m")  # attach -> lbs: another deformer, same buffer
        assert window.session.method == "lbs" and window.mesh.GetPoints().GetData() is data
    finally:
        window.close()


def test_event_loop_plays_and_stops_on_sigterm(arm_files, display):
    """In the real event loop (``run``), playback advances on VTK's repeating timer, and a SIGTERM sent
    while the loop waits in C++ ends it and comes out as Interrupted (exit 143 at the CLI)."""
    from warpdeform.jobs.signals import Interrupted

    window = open_window(arm_files["shot"], display, frames="1:48")
    try:
        key(window, "space")
        killer = threading.Timer(1.5, os.kill, (os.getpid(), signal.SIGTERM))
        killer.start()
        started = time.perf_counter()
        with pytest.raises(Interrupted) as stopped:
            window.run()
        killer.join()
        assert stopped.value.signum == signal.SIGTERM
        assert time.perf_counter() - started < 5.0
        assert window.frame >= 2  # the repeating timer stepped playback while the loop ran
        assert signal.getsignal(signal.SIGTERM) is not None  # the handler in place before is back
    finally:
        window.close()


@pytest.mark.parametrize("where", ["display", "offscreen"])
def test_scripted_view_replays_a_document_and_writes_a_screenshot(arm_files, display, tmp_path, capsys,
                                                                   monkeypatch, where):
    """``view --strokes --screenshot``: plays --frames, replays the document, writes the picture; on the
    display, and offscreen (EGL) when DISPLAY is unset."""
    if where == "offscreen":
        monkeypatch.delenv("DISPLAY")
    files = arm_files
    camera = read_camera(Usd.Stage.Open(str(files["shot"])), "/Cam", WIDTH, HEIGHT, time=TIME)
    scene = SkelStage(str(files["shot"]))
    from warpdeform.sketch.document import SketchScene

    sketch = SketchScene(scene, device="cpu")
    rest_px, _ = camera.project(sketch.joint_world(sketch.input_pose(TIME), TIME))
    target_px, _ = camera.project(sketch.joint_world(files["target"], TIME))
    doc = {"format": "warpdeform-sketch", "version": 1, "image": {"width": WIDTH, "height": HEIGHT}, "time": TIME,
           "camera": {"prim": "/Cam"}, "skeleton": "/TwistingArm/Skeleton",
           "operations": [{"type": "pose", "baseline": drawn(rest_px).tolist(), "offset": drawn(target_px).tolist()}]}
    path = write_doc(tmp_path, "doc.json", doc)
    shot = tmp_path / "shot.png"
    status = main(["view", str(files["shot"]), "--frames", "1:4", "--strokes", path, "--screenshot", str(shot),
                   "--json"])
    out, err = capsys.readouterr()
    assert status == 0, err
    report = json.loads(out)
    assert report["operations"] == 1 and report["frames"] == 4 and report["time"] == TIME
    import imageio.v3 as imageio_v3

    image = imageio_v3.imread(shot)
    assert image.shape[:2] == (HEIGHT, WIDTH)
    assert len(np.unique(image.reshape(-1, image.shape[-1]), axis=0)) > 50  # a picture, not a blank
    # The replayed pose equals warpdeform pose's on the same document.
    posed = tmp_path / "posed.usda"
    assert main(["pose", str(files["shot"]), "--strokes", path, "-o", str(posed)]) == 0
    solved_px, _ = camera.project((skel_transforms(posed, TIME) @ sketch.skel_to_world(TIME))[:, 3, :3])
    assert np.linalg.norm(solved_px - target_px, axis=1).max() < POSE_JOINT_PX


@pytest.mark.parametrize("case", ["missing input", "bad strokes", "bad camera"])
def test_bad_input_exits_2_with_one_line_and_nothing_written(arm_files, display, tmp_path, capsys, case):
    files = arm_files
    shot = tmp_path / "out.png"
    argv = ["view", str(files["shot"]), "--screenshot", str(shot)]
    if case == "missing input":
        argv[1] = str(tmp_path / "missing.usda")
    elif case == "bad strokes":
        bad = tmp_path / "bad.json"
        bad.write_text("{ not json")
        argv += ["--strokes", str(bad)]
    else:
        argv += ["--camera", "/Nope"]
    before = sorted(os.listdir(tmp_path)), file_digest(files["shot"])
    status = main(argv)
    _, err = capsys.readouterr()
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warpdeform: error: ")
    assert {"missing input": "missing.usda", "bad strokes": "bad.json", "bad camera": "/Nope"}[case] in lines[0]
    assert (sorted(os.listdir(tmp_path)), file_digest(files["shot"])) == before


def test_a_stroke_that_solves_nothing_is_refused_and_changes_nothing(arm_files):
    """The session (no window): a pose stroke in empty space is refused with the document's one-line
    message; the operation list, the solution and the undo history stay as they were."""
    from warpdeform.errors import InputError
    from warpdeform.viewer import ViewerSession

    session = ViewerSession(str(arm_files["shot"]), device="cpu")
    camera = read_camera(Usd.Stage.Open(str(arm_files["shot"])), "/Cam", WIDTH, HEIGHT, time=TIME)
    session.start_sketch(camera, TIME, prim="/Cam")
    scene = session.scene()
    rest_px, _ = camera.project(scene.joint_world(scene.input_pose(TIME), TIME))
    target_px, _ = camera.project(scene.joint_world(arm_files["target"], TIME))
    session.add_operation(session.pose_operation(drawn(rest_px), drawn(target_px)))
    before = (json.dumps(session.operations), session.solution.pose.rotations.copy())
    corner = np.array([[5.0, 5.0], [60.0, 8.0], [120.0, 12.0]])
    with pytest.raises(InputError, match=r"viewer strokes: operations\[1\]"):
        session.add_operation(session.pose_operation(corner, corner + np.array([0.0, 30.0])))
    assert json.dumps(session.operations) == before[0]
    np.testing.assert_array_equal(session.solution.pose.rotations, before[1])
    assert session.undo() and not session.operations and session.solution is None
    assert not session.undo()  # the refused stroke left no undo step
