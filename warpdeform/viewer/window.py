"""The viewer window: a pyvista (VTK) Plotter drawing a :class:`~warpdeform.viewer.session.ViewerSession`.

What is drawn: the deformed character (one ``vtkPolyData`` whose points array is overwritten in place
every frame, never rebuilt), the skeleton on an overlay layer, the strokes and their control knots as 2D
overlays, a HUD (frame, method, mode, colour, frame time split into deform / query / draw, playback
rate, the last solve's latency), a time slider and, for the attach method, joint-control sliders of the
selected joint.

Per frame (:meth:`ViewerWindow.show_frame`): *deform* is the scene's deformer and edit layers on the Warp
device (:meth:`~warpdeform.sketch.SketchScene.deform_mesh`); *query* refits the G-buffer's ``wp.Mesh`` to
those points on the device (:meth:`~warpdeform.sketch.SketchScene.refit_query`, so a stroke's lookup
sees the mesh as drawn) and, with a metric colouring, computes the metric; *draw* copies the points into
the VTK buffer and renders.

Modes (keys): ``b`` baseline stroke, ``o`` offset stroke, ``s`` surface stroke, ``n`` navigate (the
mouse turns the camera). In a stroke mode the left button draws; pressing on a knot handle drags it
(the operation re-solves while dragged). A baseline stroke is followed by its offset stroke (the mode
switches to ``o`` by itself); the finished pair is one pose operation. Other keys: ``space`` play /
pause (looping), ``Left`` / ``Right`` one frame, ``m`` next method, ``c`` next colouring, ``k`` skeleton
on / off, ``bracketleft`` / ``bracketright`` select the previous / next joint for the sliders, ``z``
undo, ``y`` redo, ``x`` save (stroke document and layer), ``q`` quit.

Every stroke becomes a stroke-document operation and goes through the session (no algorithm here):
:meth:`ViewerWindow.apply_operation` is the one path for mouse strokes and for a replayed document.
"""

from __future__ import annotations

import contextlib
import os
import time as _time

import numpy as np

from warpdeform.errors import InputError
from warpdeform.viewer.camera import (
    apply_sketch_camera,
    event_to_pixel,
    pixels_to_display,
    sketch_camera_from_vtk,
)

__all__ = ["COLOR_CYCLE", "KNOT_PICK_PX", "MODES", "FrameTimes", "ViewerWindow"]

MODES = ("navigate", "baseline", "offset", "surface")
MODE_KEYS = {"n": "navigate", "b": "baseline", "o": "offset", "s": "surface"}
COLOR_CYCLE = ("none", "bone", "metric:edge-strain", "metric:bulge", "metric:volume", "metric:distance-to-lbs")
"""The colourings ``c`` steps through (``warpdeform render --color``'s modes)."""
METHOD_CYCLE = ("attach", "lbs", "dqs")
KNOT_PICK_PX = 8.0
"""A press within this many pixels of a knot handle drags the knot instead of starting a stroke."""
MIN_STROKE_POINTS = 2
_CLAY_RGB = (0.80, 0.76, 0.70)
_BONE_RGB = (0.15, 0.35, 0.85)
_STROKE_RGB = {"baseline": (0, 175, 200), "offset": (235, 120, 20), "stroke": (20, 160, 70), "live": (90, 90, 90)}
_KNOT_RGB = (200, 30, 30)
HEARTBEAT_MS = 100
"""The event loop calls into Python at least this often (milliseconds), so a Ctrl-C or SIGTERM is
honoured."""
_OBSERVER_PRIORITY = 10.0
"""Priority of the window's mouse and timer observers (VTK's widgets observe at 0.5, pyvista at 0)."""
_CONTROL_SLIDERS = (("thickness", 0.25, 3.0), ("bulge", 0.0, 1.0), ("bulge_width", 0.0, 0.5))
"""The attach joint controls the sliders set for the selected joint: name, low, high."""


class FrameTimes:
    """The last frame's deform / query / draw milliseconds and the playback rate (steps per second)."""

    def __init__(self):
        self.deform_ms = self.query_ms = self.draw_ms = 0.0
        self.fps = 0.0
        self._last_step: float | None = None
        self.history: list[tuple[float, float, float]] = []

    def step(self) -> None:
        now = _time.perf_counter()
        if self._last_step is not None and now > self._last_step:
            rate = 1.0 / (now - self._last_step)
            self.fps = rate if self.fps == 0.0 else 0.8 * self.fps + 0.2 * rate
        self._last_step = now

    def stop(self) -> None:
        self._last_step = None


@contextlib.contextmanager
def _window_class(off_screen: bool):
    name = "VTK_DEFAULT_OPENGL_WINDOW"
    before = os.environ.get(name)
    os.environ[name] = "vtkEGLRenderWindow" if off_screen else "vtkXOpenGLRenderWindow"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = before


def _polydata_2d(polylines: list[np.ndarray], colors: list[tuple[int, int, int]], *, vertices: bool = False):
    """A vtkPolyData of 2D polylines (or points) in display coordinates with one RGB per cell."""
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk

    data = vtk.vtkPolyData()
    points = vtk.vtkPoints()
    cells = vtk.vtkCellArray()
    rgb = vtk.vtkUnsignedCharArray()
    rgb.SetNumberOfComponents(3)
    rgb.SetName("rgb")
    offset = 0
    all_points = []
    for line, color in zip(polylines, colors, strict=True):
        line = np.asarray(line, dtype=np.float64).reshape(-1, 2)
        if len(line) == 0:
            continue
        all_points.append(np.column_stack([line, np.zeros(len(line))]))
        if vertices:
            for i in range(len(line)):
                cells.InsertNextCell(1)
                cells.InsertCellPoint(offset + i)
                rgb.InsertNextTuple3(*color)
        else:
            cells.InsertNextCell(len(line))
            for i in range(len(line)):
                cells.InsertCellPoint(offset + i)
            rgb.InsertNextTuple3(*color)
        offset += len(line)
    if all_points:
        points.SetData(numpy_to_vtk(np.concatenate(all_points), deep=True))
    data.SetPoints(points)
    if vertices:
        data.SetVerts(cells)
    else:
        data.SetLines(cells)
    data.GetCellData().SetScalars(rgb)
    return data


class ViewerWindow:
    """The window of one session (module docstring).

    Args:
        session: the :class:`~warpdeform.viewer.session.ViewerSession`.
        size: (width, height) pixels of the drawing area (the stroke document's image size).
        off_screen: draw without a display (EGL); events can still be injected.
        camera_prim: a Camera prim to look through (the strokes' camera: the document names the prim).
        time: the first frame's time code (default the first of the playback range).
        color: the colouring (:data:`COLOR_CYCLE`).
        strokes_path, layer_path, force: where ``x`` saves (defaults beside INPUT) and whether it replaces.

    Raises:
        InputError: a bad camera prim or colouring.
    """

    def __init__(self, session, *, size=(960, 540), off_screen: bool = False, camera_prim: str | None = None,
                 time: float | None = None, color: str = "none", strokes_path: str | None = None,
                 layer_path: str | None = None, force: bool = False):
        from warpdeform.jobs.render import parse_color

        self.session = session
        self.size = (int(size[0]), int(size[1]))
        self.camera_prim = camera_prim
        self.strokes_path, self.layer_path, self.force = strokes_path, layer_path, force
        parse_color(color)
        self.color = color
        times = session.times or session.play_range(None)
        self.times = list(times)
        self.frame = 0 if time is None else self._nearest_frame(time)
        self.mode = "navigate"
        self.playing = False
        self.show_skeleton = True
        self.selected_joint = 0
        self.control_overrides: dict[int, dict[str, float]] = {}
        self.message = ""
        self.timing = FrameTimes()
        self.solve_ms: float | None = None
        self._stroke: list[np.ndarray] = []
        self._pending_baseline: np.ndarray | None = None
        self._drag: tuple[int, str, int] | None = None
        self._metric_range = None
        self._metrics = None
        self._timer_id = None
        self._closed = False

        self._prim_camera = None
        if camera_prim is not None:
            from warpdeform.usd.camera import read_camera

            try:
                self._prim_camera = read_camera(session.source.stage, camera_prim, *self.size, time=self.time)
            except InputError as error:
                raise InputError(f"--camera {error}") from None

        self._make_plotter(off_screen)

    # ------------------------------------------------------------------ set-up

    def _make_plotter(self, off_screen: bool) -> None:
        import vtk

        if not off_screen:
            # Mesa refuses a GLX context on a thread where an EGL one is current (X error BadAccess in
            # glXMakeCurrent, which ends the process): close the pictures' offscreen renderers first (they
            # are made again on the next picture).
            from warpdeform.pictures import close_renderers

            close_renderers()

        with _window_class(off_screen):
            import pyvista as pv

            plotter = pv.Plotter(window_size=list(self.size), off_screen=off_screen, lighting="light_kit",
                                 title="warpdeform view")
        self._pv = pv
        self.plotter = plotter
        plotter.set_background((0.97, 0.97, 0.96))
        scene = self.session.display_scene()
        triangles = scene.mesh.triangles().astype(np.int64)
        faces = np.empty((len(triangles), 4), dtype=np.int64)
        faces[:, 0], faces[:, 1:] = 3, triangles
        self._triangles = triangles
        points = scene.deformed_points(self.session.display_pose(self.time), self.time).astype(np.float32)
        self.mesh = pv.PolyData(points, faces.ravel())
        self.mesh.point_data["bone_rgb"] = np.zeros((len(points), 3), np.uint8)
        self.mesh.point_data["metric"] = np.zeros(len(points), np.float32)
        self.mesh.point_data.active_scalars_name = None
        self.actor = plotter.add_mesh(self.mesh, color=_CLAY_RGB, smooth_shading=False, specular=0.2,
                                      name="character", render=False, show_scalar_bar=False)
        self.actor.mapper.ScalarVisibilityOff()
        # The VTK array the points live in: written in place every frame.
        self._points_view = self.mesh.points

        # Skeleton on an overlay layer (same camera), so bones inside the mesh stay visible.
        overlay = vtk.vtkRenderer()
        overlay.SetLayer(1)
        overlay.InteractiveOff()
        overlay.SetActiveCamera(plotter.renderer.GetActiveCamera())
        plotter.render_window.SetNumberOfLayers(2)
        plotter.render_window.AddRenderer(overlay)
        self._overlay = overlay
        parents = scene.parents
        self._children = np.flatnonzero(parents >= 0)
        joints = scene.joint_world(self.session.display_pose(self.time), self.time)
        count = len(self._children)
        self.bones = pv.PolyData(np.concatenate([joints[parents[self._children]], joints[self._children]]),
                                 lines=np.column_stack([np.full(count, 2), np.arange(count),
                                                        count + np.arange(count)]).ravel())
        bone_mapper = vtk.vtkPolyDataMapper()
        bone_mapper.SetInputData(self.bones)
        self._bone_actor = vtk.vtkActor()
        self._bone_actor.SetMapper(bone_mapper)
        self._bone_actor.GetProperty().SetColor(*_BONE_RGB)
        self._bone_actor.GetProperty().SetLineWidth(3.0)
        self._bone_actor.GetProperty().SetRenderLinesAsTubes(True)
        overlay.AddActor(self._bone_actor)

        # 2D overlays: strokes, the stroke being drawn, knot handles; and the HUD.
        self._stroke_mapper = vtk.vtkPolyDataMapper2D()
        self._live_mapper = vtk.vtkPolyDataMapper2D()
        self._knot_mapper = vtk.vtkPolyDataMapper2D()
        for mapper, width, name in ((self._stroke_mapper, 2.0, "_stroke_actor"), (self._live_mapper, 2.0, "_live_actor"),
                                    (self._knot_mapper, 9.0, "_knot_actor")):
            mapper.SetInputData(_polydata_2d([], []))
            mapper.SetScalarModeToUseCellData()
            mapper.SetColorModeToDirectScalars()
            actor = vtk.vtkActor2D()
            actor.SetMapper(mapper)
            actor.GetProperty().SetLineWidth(width)
            actor.GetProperty().SetPointSize(width)
            plotter.renderer.AddViewProp(actor)
            setattr(self, name, actor)
        self.hud = vtk.vtkTextActor()
        self.hud.GetTextProperty().SetFontSize(14)
        self.hud.GetTextProperty().SetColor(0.1, 0.1, 0.1)
        self.hud.GetTextProperty().SetFontFamilyToCourier()
        self.hud.GetTextProperty().SetVerticalJustificationToTop()
        self.hud.SetDisplayPosition(8, self.size[1] - 8)
        plotter.renderer.AddViewProp(self.hud)

        # Camera: the prim's, else a framing of the first frame.
        if self._prim_camera is not None:
            self._look_through(self._prim_camera)
        else:
            plotter.view_vector((0.3, 0.25, 1.0) if self._up_axis() == "Y" else (0.3, -1.0, 0.25),
                                viewup=(0, 1, 0) if self._up_axis() == "Y" else (0, 0, 1))
            plotter.reset_camera(render=False)
            plotter.camera.zoom(1.1)
        self._sliders()
        self._events()
        self._set_color(self.color)
        # The first show() arms pyvista's render() (a no-op before it) and, on a display, maps the window
        # without entering the event loop.
        if off_screen:
            plotter.show(auto_close=False)
        else:
            plotter.show(interactive_update=True, auto_close=False)
        self.show_frame()

    def _up_axis(self) -> str:
        return str(self.session.source.info.up_axis or "Y").upper()

    def _sliders(self) -> None:
        plotter = self.plotter
        low, high = (self.times[0], self.times[-1]) if len(self.times) > 1 else (self.times[0], self.times[0] + 1.0)
        self.time_slider = plotter.add_slider_widget(
            self._on_time_slider, [low, high], value=self.time, title="time", pointa=(0.30, 0.07),
            pointb=(0.70, 0.07), style="modern", fmt="%.1f", interaction_event="always", title_height=0.025)
        low_y = 0.93 - (len(_CONTROL_SLIDERS) - 1) * 0.11
        self._slider_areas = [(0.27, 0.0, 0.73, 0.14), (0.73, low_y - 0.06, 1.0, 1.0)]
        self.control_sliders = {}
        for row, (name, lo, hi) in enumerate(_CONTROL_SLIDERS):
            y = 0.93 - row * 0.11
            self.control_sliders[name] = plotter.add_slider_widget(
                lambda value, n=name: self._on_control_slider(n, value), [lo, hi], value=self._control_value(name),
                title=name.replace("_", " "), pointa=(0.76, y), pointb=(0.97, y), style="modern", fmt="%.2f",
                interaction_event="end", title_height=0.02)

    def _events(self) -> None:
        iren = self.plotter.iren
        iren.clear_key_event_callbacks()
        keys = {"space": self.toggle_play, "Left": lambda: self.step(-1), "Right": lambda: self.step(1),
                "m": self.next_method, "c": self.next_color, "k": self.toggle_skeleton,
                "bracketleft": lambda: self.select_joint(-1), "bracketright": lambda: self.select_joint(1),
                "z": self.undo, "y": self.redo, "x": self.save, "q": self.quit}
        for key, mode in MODE_KEYS.items():
            keys[key] = lambda m=mode: self.set_mode(m)
        for key, callback in keys.items():
            iren.add_key_event(key, self._guarded(callback))
        # On the VTK interactor itself, ahead of the widgets and pyvista's own observers: pyvista's
        # interactor swallows button releases otherwise (pyvista issue #4976).
        for event, callback in (("LeftButtonPressEvent", self._on_press), ("MouseMoveEvent", self._on_move),
                                ("LeftButtonReleaseEvent", self._on_release), ("TimerEvent", self._on_timer)):
            iren.interactor.AddObserver(event, callback, _OBSERVER_PRIORITY)
        import vtk

        self._user_style = vtk.vtkInteractorStyleUser()
        self.plotter.enable_trackball_style()

    def _guarded(self, callback):
        """A key callback whose one-line refusal shows in the HUD instead of ending the event loop."""

        def run():
            try:
                callback()
            except InputError as error:
                self.message = str(error)
                self.refresh()

        return run

    # ------------------------------------------------------------------ state

    @property
    def time(self) -> float:
        return self.times[self.frame]

    def _nearest_frame(self, time: float) -> int:
        return int(np.argmin(np.abs(np.asarray(self.times) - float(time))))

    def _control_value(self, name: str) -> float:
        override = self.control_overrides.get(self.selected_joint, {})
        if name in override:
            return override[name]
        controls = self.session.scene().controls(self.time)
        if controls is None:
            from warpdeform.types import JointControls

            controls = JointControls.neutral(len(self.session.scene().joint_names))
        return float(getattr(controls, name)[self.selected_joint])

    def _controls(self, time: float):
        """The joint controls at ``time`` with the sliders' overrides (None: the authored ones)."""
        if not self.control_overrides:
            return None
        from dataclasses import replace

        from warpdeform.types import JointControls

        scene = self.session.scene()
        controls = scene.controls(time) or JointControls.neutral(len(scene.joint_names))
        values = {name: np.array(getattr(controls, name), np.float32) for name, _, _ in _CONTROL_SLIDERS}
        for joint, override in self.control_overrides.items():
            for name, value in override.items():
                values[name][joint] = value
        return replace(controls, **values)

    # ------------------------------------------------------------------ drawing

    def show_frame(self, frame: int | None = None) -> None:
        """Deform, query and draw one frame (module docstring), timing each part."""
        import warp as wp

        if frame is not None:
            self.frame = int(frame) % len(self.times)
        session, time = self.session, self.time
        scene = session.display_scene()
        device = session.device
        started = _time.perf_counter()
        pose = session.display_pose(time)
        points = scene.deform_mesh(pose, time, controls=self._controls(time))
        wp.synchronize_device(device)
        deformed = _time.perf_counter()
        scene.refit_query(points)
        host = scene.deformer().download()
        joints = scene.joint_world(pose, time)
        if self.color.startswith("metric:"):
            self._update_metric(host, joints, pose, time)
        wp.synchronize_device(device)
        queried = _time.perf_counter()
        self._points_view[:] = host
        self.mesh.GetPoints().Modified()
        if self.show_skeleton:
            count = len(self._children)
            bone_points = self.bones.points
            bone_points[:count] = joints[scene.parents[self._children]]
            bone_points[count:] = joints[self._children]
            self.bones.GetPoints().Modified()
        self._hud_text()
        self.plotter.render()
        drawn = _time.perf_counter()
        self.timing.deform_ms = (deformed - started) * 1e3
        self.timing.query_ms = (queried - deformed) * 1e3
        self.timing.draw_ms = (drawn - queried) * 1e3
        self.timing.history.append((self.timing.deform_ms, self.timing.query_ms, self.timing.draw_ms))
        if self.time_slider.GetRepresentation().GetValue() != time:
            self.time_slider.GetRepresentation().SetValue(time)

    def refresh(self) -> None:
        """Redraw the strokes, knots and HUD over the current frame."""
        self._draw_strokes()
        self.show_frame()

    def _hud_text(self) -> None:
        t = self.timing
        joint = self.session.scene().joint_names[self.selected_joint].split("/")[-1]
        lines = [
            f"frame {self.time:g}  [{self.times[0]:g}..{self.times[-1]:g}]  {'playing' if self.playing else 'paused'}"
            f"  {t.fps:.1f} fps",
            f"method {self.session.method}   mode {self.mode}   colour {self.color}",
            f"deform {t.deform_ms:.1f} ms  query {t.query_ms:.1f} ms  draw {t.draw_ms:.1f} ms",
            f"operations {len(self.session.operations)}"
            + (f"   sketch time {self.session.sketch_time:g}" if self.session.sketch_time is not None else "")
            + (f"   solve {self.solve_ms:.0f} ms" if self.solve_ms is not None else ""),
            f"joint [{self.selected_joint}] {joint}" + ("" if self.session.method == "attach" else " (controls: attach)"),
        ]
        if self.message:
            lines.append(self.message[:160])
        self.hud.SetInput("\n".join(lines))

    def _draw_strokes(self) -> None:
        height = self.size[1]
        curves = self.session.curves()
        lines = [pixels_to_display(curve, height) for _, curve in curves]
        colors = [_STROKE_RGB[key] for key, _ in curves]
        if self._pending_baseline is not None:
            lines.append(pixels_to_display(self._pending_baseline, height))
            colors.append(_STROKE_RGB["baseline"])
        self._stroke_mapper.SetInputData(_polydata_2d(lines, colors))
        knots = [pixels_to_display(k, height) for _, _, k in self.session.knots()]
        self._knot_mapper.SetInputData(_polydata_2d(knots, [_KNOT_RGB] * len(knots), vertices=True))
        live = [pixels_to_display(np.array(self._stroke), height)] if len(self._stroke) > 1 else []
        self._live_mapper.SetInputData(_polydata_2d(live, [_STROKE_RGB["live"]] * len(live)))

    # ------------------------------------------------------------------ colouring

    def _set_color(self, color: str) -> None:
        from warpdeform.jobs.render import parse_color

        mode, name = parse_color(color)
        scene = self.session.display_scene()
        mapper = self.actor.mapper
        self._metric_range = None
        if mode == "none":
            mapper.ScalarVisibilityOff()
        elif mode == "bone":
            from warpdeform.pictures import bone_palette

            if self.session.method == "attach":
                vertex_bone = scene.binding().vertex_bone.astype(np.int64)
            else:
                vertex_bone = np.argmax(scene.mesh.joint_weight_matrix(scene.skeleton.joint_count), axis=1)
            self.mesh.point_data["bone_rgb"][:] = bone_palette(int(vertex_bone.max()) + 1)[vertex_bone]
            mapper.SetScalarModeToUsePointFieldData()
            mapper.SelectColorArray("bone_rgb")
            mapper.SetColorModeToDirectScalars()
            mapper.ScalarVisibilityOn()
        else:
            from warpdeform.pictures.metrics import METRICS, VertexMetrics

            spec = METRICS[name]
            if spec.needs_lbs and not scene.mesh.joint_indices.size:
                raise InputError(f"--color {color}: mesh {scene.mesh.path} has no skin weights to compare with LBS")
            if self._metrics is None:
                self._metrics = VertexMetrics(scene.mesh.points_skel, self._triangles, scene.skeleton.joint_position,
                                              scene.parents, device=self.session.device)
            lut = self._pv.LookupTable(cmap="coolwarm" if spec.signed else "viridis", n_values=256)
            mapper.SetLookupTable(lut)
            mapper.SetScalarModeToUsePointFieldData()
            mapper.SelectColorArray("metric")
            mapper.SetColorModeToMapScalars()
            mapper.ScalarVisibilityOn()
        self.color = color

    def _update_metric(self, points, joints, pose, time) -> None:
        """The metric of the current points into the mesh's ``metric`` array (the colour range is fixed
        at the first frame of the colouring: 99.5th percentile of |value|, symmetric when signed)."""
        from warpdeform.pictures.metrics import METRICS

        name = self.color.split(":", 1)[1]
        spec = METRICS[name]
        session = self.session
        lbs = None
        if spec.needs_lbs:
            lbs = session.scene("lbs").deformed_points(pose, time) if session.method != "lbs" else points
        # Skeleton-space rest against world-space pose: the metrics are invariant under the rigid
        # skeleton-to-world transform (lengths, distances to bones, volumes).
        values = self._metrics.metric(name, np.asarray(points, np.float64), posed_joints=joints, lbs_points=lbs)
        if self._metric_range is None:
            finite = np.abs(values[np.isfinite(values)])
            top = float(np.percentile(finite, 99.5)) if finite.size else 1.0
            top = top if top > 0 else 1.0
            self._metric_range = (-top, top) if spec.signed else (0.0, top)
            self.actor.mapper.SetScalarRange(*self._metric_range)
        self.mesh.point_data["metric"][:] = values

    # ------------------------------------------------------------------ actions

    def set_mode(self, mode: str) -> None:
        """Switch to ``mode`` (:data:`MODES`). A stroke mode fixes the camera: with strokes already drawn (or
        a camera prim) it returns to the strokes' camera."""
        if mode not in MODES:
            raise InputError(f"mode {mode!r}: choose one of {', '.join(MODES)}")
        self.mode = mode
        if mode == "navigate":
            self.plotter.enable_trackball_style()
        else:
            if self.session.sketch_camera is not None:
                self._look_through(self.session.sketch_camera)
            elif self._prim_camera is not None:
                self._look_through(self._prim_camera)
            self.plotter.iren.style = self._user_style
        self.message = ""
        self.refresh()

    def _look_through(self, sketch) -> None:
        camera = self.plotter.renderer.GetActiveCamera()
        centre = np.asarray(self.mesh.center, dtype=np.float64)
        position = np.asarray(sketch.camera_to_world)[:3, 3]
        apply_sketch_camera(camera, sketch, distance=max(float(np.linalg.norm(centre - position)), 1e-6))
        self.plotter.renderer.ResetCameraClippingRange()
        # pyvista resets a camera it thinks was never set on the first render.
        self.plotter.renderer.camera_set = True

    def current_camera(self):
        """The window's camera as the strokes' :class:`SketchCamera` (pixels of this window)."""
        self.plotter.renderer.ResetCameraClippingRange()
        return sketch_camera_from_vtk(self.plotter.renderer.GetActiveCamera(), self.size)

    def toggle_play(self) -> None:
        """Start / stop playback: while playing, every tick of the event loop's timer (:meth:`run`, one
        per frame at the stage's frame rate) draws the next frame, looping."""
        self.playing = not self.playing
        self.timing.stop()
        self.show_frame()

    def frame_interval_ms(self) -> int:
        """Milliseconds between playback frames: the stage's framesPerSecond (else 24)."""
        info = self.session.source.info
        fps = info.frames_per_second or info.time_codes_per_second or 24.0
        return max(1, round(1000.0 / fps))

    def _on_timer(self, *_args) -> None:
        if self.playing:
            self.step(1)

    def run(self) -> None:
        """Run the window's event loop until ``q`` or the window is closed. One repeating timer ticks at
        the frame rate: it steps playback, and it calls into Python often enough for a signal to be
        honoured (Python runs signal handlers only between bytecodes, never inside VTK's C++ loop).
        SIGINT, SIGTERM and SIGHUP end the loop and are raised afterwards as
        :class:`~warpdeform.jobs.signals.Interrupted`."""
        import signal

        from warpdeform.jobs.signals import TERMINATING_SIGNALS, Interrupted

        iren = self.plotter.iren.interactor
        stopped: list[int] = []

        def handler(signum, _frame):
            stopped.append(signum)
            iren.TerminateApp()

        previous = {number: signal.getsignal(number) for number in TERMINATING_SIGNALS
                    if signal.getsignal(number) is not signal.SIG_IGN}
        for number in previous:
            signal.signal(number, handler)
        self._timer_id = iren.CreateRepeatingTimer(min(self.frame_interval_ms(), HEARTBEAT_MS))
        try:
            iren.Start()
        finally:
            iren.DestroyTimer(self._timer_id)
            self._timer_id = None
            for number, current in previous.items():
                signal.signal(number, current if current is not None else signal.SIG_DFL)
        if stopped:
            raise Interrupted(stopped[0])

    def step(self, count: int = 1) -> None:
        """Move ``count`` frames (looping at both ends) and draw."""
        self.timing.step()
        self.show_frame((self.frame + count) % len(self.times))

    def _on_time_slider(self, value: float) -> None:
        frame = self._nearest_frame(value)
        if frame != self.frame:
            self.show_frame(frame)

    def select_joint(self, step: int) -> None:
        count = len(self.session.scene().joint_names)
        self.selected_joint = (self.selected_joint + step) % count
        for name, slider in self.control_sliders.items():
            slider.GetRepresentation().SetValue(self._control_value(name))
        self.show_frame()

    def _on_control_slider(self, name: str, value: float) -> None:
        if value == self._control_value(name):
            return  # a slider showing the joint's value (its creation, a joint change): no override
        self.control_overrides.setdefault(self.selected_joint, {})[name] = float(value)
        if self.session.method != "attach":
            self.message = "joint controls change the attach method only (press m)"
        self.show_frame()

    def next_method(self) -> None:
        method = METHOD_CYCLE[(METHOD_CYCLE.index(self.session.method) + 1) % len(METHOD_CYCLE)]
        self.set_method(method)

    def set_method(self, method: str) -> None:
        started = _time.perf_counter()
        self.session.set_method(method)
        if self.session.operations:
            self.solve_ms = (_time.perf_counter() - started) * 1e3
        self._metrics = None
        self._set_color(self.color if not self.color.startswith("bone") else "bone")
        self.message = ""
        self.refresh()

    def next_color(self) -> None:
        color = COLOR_CYCLE[(COLOR_CYCLE.index(self.color) + 1) % len(COLOR_CYCLE)] if self.color in COLOR_CYCLE \
            else COLOR_CYCLE[0]
        try:
            self._set_color(color)
        except InputError as error:  # distance-to-lbs on a mesh without weights: skip it
            self.message = str(error)
            self._set_color(COLOR_CYCLE[0])
        self.show_frame()

    def toggle_skeleton(self) -> None:
        self.show_skeleton = not self.show_skeleton
        self._bone_actor.SetVisibility(self.show_skeleton)
        self.show_frame()

    def undo(self) -> None:
        self._timed(self.session.undo)
        self._pending_baseline = None
        self._after_edit()

    def redo(self) -> None:
        self._timed(self.session.redo)
        self._after_edit()

    def save(self):
        """Write the stroke document and its layer (:meth:`ViewerSession.save`); returns its result."""
        strokes, report = self.session.save(self.strokes_path, self.layer_path, force=self.force)
        self.message = f"saved {os.path.basename(strokes)} and {os.path.basename(report.output)}"
        self.refresh()
        return strokes, report

    def quit(self) -> None:
        """Leave the event loop (:func:`~warpdeform.viewer.app.view` then closes the window)."""
        self.playing = False
        self.plotter.iren.interactor.TerminateApp()

    def inject_drag(self, pixels, *, on_release=None) -> None:
        """Drive the window as a mouse drag would, for scripts, tests and benchmarks: a left-button press
        at the first of ``pixels`` ((n, 2) document pixels, top-left origin), moves through the rest and a
        release at the last, as interactor events (``on_release`` is called just before the release)."""
        interactor = self.plotter.iren.interactor
        height = self.size[1]
        positions = [(int(np.floor(p[0])), int(height - 1 - np.floor(p[1]))) for p in pixels]
        interactor.SetEventInformation(*positions[0], 0, 0)
        interactor.InvokeEvent("LeftButtonPressEvent")
        for position in positions[1:]:
            interactor.SetEventInformation(*position, 0, 0)
            interactor.InvokeEvent("MouseMoveEvent")
        interactor.SetEventInformation(*positions[-1], 0, 0)
        if on_release is not None:
            on_release()
        interactor.InvokeEvent("LeftButtonReleaseEvent")

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self._timer_id is not None:
                self.plotter.iren.interactor.DestroyTimer(self._timer_id)
                self._timer_id = None
            window = self.plotter.render_window
            self.plotter.close()
            if window is not None:
                window.Finalize()  # the X connection goes now, not whenever Python frees the window

    def screenshot(self) -> np.ndarray:
        """(H, W, 3) uint8 picture of the window, row 0 at the top."""
        self.plotter.render()
        return np.ascontiguousarray(self.plotter.screenshot(return_img=True)[:, :, :3])

    # ------------------------------------------------------------------ strokes

    def _timed(self, action):
        started = _time.perf_counter()
        result = action()
        self.solve_ms = (_time.perf_counter() - started) * 1e3
        return result

    def _after_edit(self) -> None:
        session = self.session
        if session.sketch_time is not None:
            self.frame = self._nearest_frame(session.sketch_time)
        self.message = ""
        self.refresh()

    def apply_operation(self, operation: dict) -> None:
        """Add one stroke-document operation and re-solve: the path of mouse strokes and of replayed
        documents. The first one fixes the strokes' camera (this window's, or its camera prim) and time
        (the current frame).

        Raises:
            InputError: the operation does not solve (it is not added)."""
        session = self.session
        if session.sketch_camera is None:  # a replayed document has set its own camera already
            session.start_sketch(self.current_camera() if self._prim_camera is None else self._prim_camera,
                                 self.time, prim=self.camera_prim)
        elif self.time != session.sketch_time:
            self.frame = self._nearest_frame(session.sketch_time)
        self._timed(lambda: session.add_operation(operation))
        self._pending_baseline = None
        self._after_edit()

    def replay(self, document) -> None:
        """Replay a loaded :class:`~warpdeform.sketch.SketchDocument`'s operations one by one through
        :meth:`apply_operation`, with its camera and time."""
        if (document.width, document.height) != self.size:
            raise InputError(f"{document.label}: image {document.width}x{document.height} differs from the window "
                             f"{self.size[0]}x{self.size[1]}")
        scene = self.session.scene()
        camera = scene.camera(document.camera, document.width, document.height, document.time, label=document.label)
        if document.time not in self.times:
            self.times = sorted({*self.times, float(document.time)})
        self.frame = self._nearest_frame(document.time)
        self._look_through(camera)
        self.session.start_sketch(camera, document.time, spec=document.source["camera"])
        for operation in document.source["operations"]:
            self.apply_operation(operation)

    def _event_pixel(self) -> np.ndarray:
        x, y = self.plotter.iren.interactor.GetEventPosition()
        return event_to_pixel(x, y, self.size[1])

    def _knot_at(self, pixel: np.ndarray):
        best, found = KNOT_PICK_PX, None
        for index, key, knots in self.session.knots():
            distance = np.linalg.norm(knots - pixel, axis=1)
            k = int(np.argmin(distance))
            if distance[k] <= best:
                best, found = float(distance[k]), (index, key, k)
        return found

    def _on_slider(self) -> bool:
        """Whether the event lies on a slider's area (normalised display rectangles of :meth:`_sliders`):
        the slider takes it, no stroke starts."""
        x, y = self.plotter.iren.interactor.GetEventPosition()
        u, v = x / self.size[0], y / self.size[1]
        return any(x0 <= u <= x1 and y0 <= v <= y1 for x0, y0, x1, y1 in self._slider_areas)

    def _sketch_ready(self) -> bool:
        """Whether a stroke may start now: the window has the strokes' size and shows their frame (else
        the frame is brought back and the HUD says why)."""
        session = self.session
        size = tuple(int(v) for v in self.plotter.window_size)
        if session.sketch_camera is None:
            self.size = size  # the first stroke fixes the image size
            return True
        if size != (session.sketch_camera.width, session.sketch_camera.height):
            self.message = (f"the strokes were drawn in a {session.sketch_camera.width}x{session.sketch_camera.height}"
                            f" window; this one is {size[0]}x{size[1]}: resize it back to draw")
            self.refresh()
            return False
        if self.time != session.sketch_time:
            self.frame = self._nearest_frame(session.sketch_time)
            self.playing = False
            self.message = f"strokes are drawn at frame {session.sketch_time:g}: back there, draw again"
            self.refresh()
            return False
        return True

    def _on_press(self, *_args) -> None:
        if self.mode == "navigate" or self._on_slider() or not self._sketch_ready():
            return
        pixel = self._event_pixel()
        knot = self._knot_at(pixel)
        if knot is not None:
            self.session.begin_knot_drag()
            self._drag = knot
            return
        self._stroke = [pixel]

    def _on_move(self, *_args) -> None:
        if self.mode == "navigate":
            return
        if self._drag is not None:
            index, key, knot = self._drag
            try:
                self._timed(lambda: self.session.move_knot(index, key, knot, self._event_pixel()))
                self.message = ""
            except InputError as error:
                self.message = str(error)
            self.refresh()
        elif self._stroke:
            self._stroke.append(self._event_pixel())
            self._draw_strokes()
            self.plotter.render()

    def _on_release(self, *_args) -> None:
        if self.mode == "navigate":
            return
        if self._drag is not None:
            self._drag = None
            self.refresh()
            return
        if not self._stroke:
            return
        self._stroke.append(self._event_pixel())
        points = np.array(self._stroke)
        self._stroke = []
        try:
            self.finish_stroke(self.mode, points)
        except InputError as error:
            self.message = str(error)
            self.refresh()

    def finish_stroke(self, mode: str, points: np.ndarray) -> None:
        """A stroke drawn in ``mode`` with ``points`` (n, 2) document pixels: a baseline waits for its
        offset; an offset completes a pose operation; a surface stroke is one surface operation."""
        from warpdeform.sketch.strokes import clean_polyline

        if len(clean_polyline(points)) < MIN_STROKE_POINTS:
            raise InputError("stroke too short: drag the mouse while the button is down")
        if mode == "baseline":
            self._pending_baseline = points
            self.mode = "offset"
            self.message = "baseline drawn: now the offset stroke"
            self.refresh()
        elif mode == "offset":
            if self._pending_baseline is None:
                raise InputError("draw the baseline stroke first (b)")
            self.apply_operation(self.session.pose_operation(self._pending_baseline, points))
            self.mode = "baseline"
        elif mode == "surface":
            self.apply_operation(self.session.surface_operation(points))
