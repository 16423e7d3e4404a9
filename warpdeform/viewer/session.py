"""The viewer's sketch state without a window: the stage, one :class:`~warpdeform.sketch.SketchScene` per
deformation method, the operation list with undo / redo, and saving.

The viewer holds no algorithm of its own. Every change to the operation list (a stroke finished, a knot
moved, an undo) rebuilds the stroke document it stands for (:meth:`ViewerSession.document_dict`, the
format of :mod:`warpdeform.sketch.document`), validates it with
:meth:`~warpdeform.sketch.document.SketchDocument.from_dict` (the parser ``warpdeform pose`` and
``warpdeform sculpt`` use) and solves it with
:func:`~warpdeform.sketch.document.evaluate_document` on the scene the matching command would build: the
attach scene for a pose-only document (``warpdeform pose``), the scene of the viewer's method when the
document has surface operations (``warpdeform sculpt --method``). Saving writes that document and hands
it to :func:`warpdeform.jobs.pose.pose_layer` or :func:`warpdeform.jobs.sculpt.sculpt`, so the layer
follows exactly those commands' rules.

Pixels are the stroke document's: origin top-left, y down, pixel centres at +0.5 (SKETCH.md section 1).
"""

from __future__ import annotations

import copy
import json
import os
import time as _time
from dataclasses import dataclass, field

import numpy as np

from warpdeform.errors import InputError
from warpdeform.jobs.common import check_output_path, output_beside, start_job
from warpdeform.sketch.camera import SketchCamera
from warpdeform.sketch.document import (
    DOCUMENT_FORMAT,
    DOCUMENT_VERSION,
    SketchDocument,
    SketchScene,
    evaluate_document,
)
from warpdeform.types import Method

__all__ = ["DEFAULT_POSE_OPTIONS", "STROKE_KEYS", "Solution", "ViewerSession", "camera_spec", "default_strokes_path"]

DEFAULT_POSE_OPTIONS = {"select": "surface", "correspondence": "frame", "depth": "view_plane"}
"""Options of a pose operation drawn in the viewer (the document's defaults, written out)."""
STROKE_KEYS = {"pose": ("baseline", "offset"), "surface": ("stroke",)}
"""The strokes of each operation type, in drawing order."""
DOCUMENT_LABEL = "viewer strokes"
"""How errors name the document the viewer builds."""


def default_strokes_path(input_path: str) -> str:
    """Where the viewer saves its stroke document by default: ``<stem>.strokes.json`` beside the input."""
    return output_beside(input_path, ".strokes.json")


def camera_spec(camera: SketchCamera, prim: str | None = None) -> dict:
    """The document's ``camera`` object: the prim when given, else ``camera``'s explicit intrinsics and pose."""
    if prim is not None:
        return {"prim": prim}
    return {"explicit": {
        "projection": camera.projection,
        "intrinsics_px": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy},
        "camera_to_world": np.asarray(camera.camera_to_world).tolist(),
        "clipping_range": [camera.near, camera.far],
        "matrix_convention": "column_vector_row_major_json",
    }}


@dataclass
class Solution:
    """The evaluated operation list.

    Attributes:
        document: the :class:`~warpdeform.sketch.document.SketchDocument` that was solved.
        camera: its camera at its time.
        input_pose, pose: the animation's pose at the sketch time and the pose after every operation.
        results: one pose or surface result per operation (as :func:`evaluate_document` returns them).
        method: the scene's method (``attach`` for a pose-only document).
        seconds: the whole evaluation (validation, every selection and solve), seconds.
    """

    document: SketchDocument
    camera: SketchCamera
    input_pose: object
    pose: object
    results: list
    method: str
    seconds: float = 0.0


@dataclass
class _Snapshot:
    operations: list
    time: float | None
    camera: SketchCamera | None
    spec: dict | None


@dataclass
class ViewerSession:
    """A stage opened for viewing and sketching.

    Args:
        input_path: a UsdSkel file (never modified).
        device: Warp device of the deformers and the G-buffer (``cpu``, ``cuda:0``).
        method: the displayed deformer (``attach``, ``lbs``, ``dqs``).
        skeleton: the Skeleton prim path (None: the stage's first rig).

    Raises:
        InputError: unreadable input, unknown device or skeleton, a mesh without weights for lbs/dqs.
    """

    input_path: str
    device: object = None
    method: str = "attach"
    skeleton: str | None = None
    operations: list = field(default_factory=list)
    """The operation objects of the document (JSON data, as the stroke document holds them)."""
    sketch_time: float | None = None
    """The time code the strokes are drawn at (set by the first stroke; None while there is none)."""
    sketch_camera: SketchCamera | None = None
    sketch_camera_spec: dict | None = None
    solution: Solution | None = None

    def __post_init__(self):
        job = start_job(self.input_path, device=self.device)
        self.source, self.device = job.source, job.device
        self.method = Method.parse(self.method, "--method").value
        if not self.source.rigs:
            raise InputError(f"{self.source.path}: no skinned mesh under a UsdSkel Skeleton to view")
        if self.skeleton is None:
            self.skeleton = self.source.rigs[0].skeleton.path
        self._scenes: dict[str, SketchScene] = {}
        self._times: list[float] = []
        self._undo: list[_Snapshot] = []
        self._redo: list[_Snapshot] = []
        self.scene(self.method)

    # ------------------------------------------------------------------ scenes

    def scene(self, method: str | None = None) -> SketchScene:
        """The :class:`SketchScene` of ``method`` (default the viewer's), built on first use; every scene
        shares the first one's binding."""
        method = Method.parse(method or self.method, "--method").value
        if method not in self._scenes:
            first = next(iter(self._scenes.values()), None)
            scene = SketchScene(self.source, skeleton=self.skeleton, device=self.device, method=method,
                                binding=first.binding() if first is not None else None)
            scene.deformer()  # a mesh without skin weights is refused here, not mid-frame
            self._scenes[method] = scene
        return self._scenes[method]

    def set_method(self, method: str) -> None:
        """Display (and, with surface operations, sculpt) with ``method``; re-solves.

        Raises:
            InputError: the mesh cannot be deformed with ``method`` (the method is left as it was)."""
        method = Method.parse(method, "--method").value
        self.scene(method)
        previous, self.method = self.method, method
        if self.operations:
            try:
                self.solve()
            except InputError:
                self.method = previous
                self.solve()
                raise

    @property
    def times(self) -> list[float]:
        return self._times

    def play_range(self, frames: str | None) -> list[float]:
        """The time codes of ``--frames`` (usdrecord's spelling), or of the stage's range, with the
        animation's keys inside it (as ``bake`` samples them)."""
        from warpdeform.jobs.times import sample_times, time_grid

        keys = [t for rig in self.source.rigs for t in rig.key_times]
        grid = time_grid(frames, self.source.info, self.source.path, keys)
        self._times = [float(t) for t in sample_times(grid, keys)]
        return self._times

    # ------------------------------------------------------------------ the document

    def document_dict(self) -> dict:
        """The stroke document of the current operations (SKETCH.md 7.1; what Save writes)."""
        scene = self.scene()
        camera = self.sketch_camera
        return {
            "format": DOCUMENT_FORMAT, "version": DOCUMENT_VERSION,
            "image": {"width": camera.width, "height": camera.height, "origin": "top_left", "y_axis": "down",
                      "pixel_center": 0.5},
            "time": self.sketch_time,
            "camera": copy.deepcopy(self.sketch_camera_spec),
            "skeleton": scene.skeleton.path,
            "mesh": scene.mesh.path,
            "stage": os.path.basename(self.input_path),
            "topology_hash": scene.topology_hash(),
            "operations": copy.deepcopy(self.operations),
        }

    def start_sketch(self, camera: SketchCamera, time: float, *, prim: str | None = None,
                     spec: dict | None = None) -> None:
        """Fix the camera and time the strokes are drawn with (the first stroke does; later ones reuse it).
        ``spec``: the document's camera object (default :func:`camera_spec` of ``camera`` and ``prim``)."""
        if self.operations:
            raise InputError("the strokes' camera and time are fixed by the first operation; undo it first")
        self.sketch_camera, self.sketch_time = camera, float(time)
        self.sketch_camera_spec = copy.deepcopy(spec) if spec is not None else camera_spec(camera, prim)

    def parsed(self) -> SketchDocument:
        """The current operations as the document parser reads them."""
        return SketchDocument.from_dict(self.document_dict(), label=DOCUMENT_LABEL)

    def solve(self, *, measure: bool = False) -> Solution | None:
        """Validate and evaluate the current document (module docstring); None without operations.

        Raises:
            InputError: as :func:`evaluate_document` (no chain near a stroke, a stroke matching no
                silhouette); one line naming the operation."""
        for scene in self._scenes.values():
            scene.reset_edits()
        if not self.operations:
            self.solution = None
            return None
        started = _time.perf_counter()
        document = self.parsed()
        # The scene the consuming command builds: pose -> attach, sculpt -> --method.
        method = self.method if document.has_surface_operations else "attach"
        scene = self.scene(method)
        camera, input_pose, pose, results = evaluate_document(document, scene, device=self.device, measure=measure)
        self.solution = Solution(document, camera, input_pose, pose, results, method,
                                 _time.perf_counter() - started)
        return self.solution

    def display_scene(self) -> SketchScene:
        """The scene the window draws: the viewer's method, holding the solved edits when the document has
        surface operations (so it is also the solve's scene then)."""
        return self.scene()

    def display_pose(self, time: float):
        """The pose shown at ``time``: the solved pose at the sketch time, the animation elsewhere (a key
        layer keys the sketch time only)."""
        if self.solution is not None and self.sketch_time is not None and float(time) == self.sketch_time:
            return self.solution.pose
        return self.scene().input_pose(float(time))

    # ------------------------------------------------------------------ editing

    def _snapshot(self) -> _Snapshot:
        return _Snapshot(copy.deepcopy(self.operations), self.sketch_time, self.sketch_camera,
                         copy.deepcopy(self.sketch_camera_spec))

    def _restore(self, snapshot: _Snapshot) -> None:
        self.operations = copy.deepcopy(snapshot.operations)
        self.sketch_time, self.sketch_camera = snapshot.time, snapshot.camera
        self.sketch_camera_spec = copy.deepcopy(snapshot.spec)

    def _change(self, edit, *, record: bool = True) -> Solution | None:
        """Apply ``edit`` (a function of the operation list) and re-solve; on an InputError the list is
        restored (the stroke refused, its message raised)."""
        before = self._snapshot()
        edit()
        try:
            solution = self.solve()
        except InputError:
            self._restore(before)
            self.solve()
            raise
        if record:
            self._undo.append(before)
            self._redo.clear()
        return solution

    def next_id(self, kind: str) -> str:
        used = {op.get("id") for op in self.operations}
        index = len(self.operations)
        while f"{kind}{index}" in used:
            index += 1
        return f"{kind}{index}"

    def add_operation(self, operation: dict) -> Solution | None:
        """Append one operation object (as a stroke document holds it) and re-solve; undoable.

        Raises:
            InputError: the operation does not validate or solve (the list is left as it was)."""
        if self.sketch_camera is None:
            raise InputError("no sketch camera: start_sketch first")
        return self._change(lambda: self.operations.append(copy.deepcopy(operation)))

    def pose_operation(self, baseline, offset, **options) -> dict:
        """A pose operation object from two strokes' pixels ((n, 2) each), with the default options."""
        return {"id": self.next_id("pose"), "type": "pose",
                "baseline": {"points": np.asarray(baseline, float).tolist()},
                "offset": {"points": np.asarray(offset, float).tolist()},
                "options": {**DEFAULT_POSE_OPTIONS, **options}}

    def surface_operation(self, stroke, **options) -> dict:
        """A surface (silhouette over-sketch) operation object from a stroke's pixels (n, 2)."""
        return {"id": self.next_id("surface"), "type": "surface",
                "stroke": {"points": np.asarray(stroke, float).tolist()}, "options": dict(options)}

    def knots(self) -> list[tuple[int, str, np.ndarray]]:
        """(operation index, stroke key, (k, 2) knots) of every stroke, as the parser reads them."""
        if not self.operations:
            return []
        found = []
        for index, spec in enumerate(self.parsed().operations):
            for key in STROKE_KEYS[spec.kind]:
                found.append((index, key, np.array(getattr(spec, key).control_knots())))
        return found

    def curves(self) -> list[tuple[str, np.ndarray]]:
        """(stroke key, (m, 2) dense curve pixels) of every stroke."""
        if not self.operations:
            return []
        return [(key, np.array(getattr(spec, key).curve())) for spec in self.parsed().operations
                for key in STROKE_KEYS[spec.kind]]

    def begin_knot_drag(self) -> None:
        """Record the state before a knot drag (the whole drag is one undo step)."""
        self._undo.append(self._snapshot())
        self._redo.clear()

    def move_knot(self, index: int, key: str, knot: int, position) -> Solution | None:
        """Move knot ``knot`` of stroke ``key`` of operation ``index`` to ``position`` (2,) pixels and
        re-solve (the knots become the stroke's authoritative ``knots``); not an undo step by itself
        (:meth:`begin_knot_drag`).

        Raises:
            InputError: the moved stroke does not solve (the knot is left where it was)."""
        spec = self.parsed().operations[index]
        stroke = getattr(spec, key).with_knot_moved(knot, position)

        def edit():
            value = self.operations[index][key]
            points = value if isinstance(value, list) else value.get("points", stroke.knots.tolist())
            self.operations[index][key] = {"points": points,
                                           "knots": {"type": stroke.knot_type, "points": stroke.knots.tolist()}}

        return self._change(edit, record=False)

    def undo(self) -> bool:
        """Undo the last operation change; False when there is nothing to undo."""
        return self._step(self._undo, self._redo)

    def redo(self) -> bool:
        """Redo the last undone change; False when there is nothing to redo."""
        return self._step(self._redo, self._undo)

    def _step(self, source: list, target: list) -> bool:
        """Restore the newest snapshot of ``source``, keeping the present one on ``target``, and re-solve."""
        if not source:
            return False
        target.append(self._snapshot())
        self._restore(source.pop())
        self.solve()
        return True

    # ------------------------------------------------------------------ saving

    def default_layer_path(self) -> str:
        from warpdeform.jobs.pose import default_pose_path
        from warpdeform.jobs.sculpt import default_sculpt_path

        surface = any(op.get("type") == "surface" for op in self.operations)
        return (default_sculpt_path if surface else default_pose_path)(self.input_path)

    def save(self, strokes_path: str | None = None, layer_path: str | None = None, *, force: bool = False):
        """Write the stroke document and the layer it gives: ``warpdeform pose``'s pose layer, or with
        surface operations ``warpdeform sculpt --method <the viewer's>``'s layer (their own code, their
        rules). Returns (strokes path, the command's report).

        Raises:
            InputError: no operation yet, or a bad output path; nothing is written."""
        from warpdeform.files import atomic_output
        from warpdeform.jobs.pose import pose_layer
        from warpdeform.jobs.sculpt import sculpt

        if not self.operations:
            raise InputError("nothing to save: draw a stroke first")
        strokes_path = check_output_path(self.input_path, strokes_path or default_strokes_path(self.input_path),
                                         force=force, extensions=(".json",), option="--save-strokes")
        layer_path = check_output_path(self.input_path, layer_path or self.default_layer_path(), force=force)
        if os.path.abspath(strokes_path) == os.path.abspath(layer_path):
            raise InputError(f"--save-layer {layer_path}: the same file as the stroke document")
        self.parsed()  # validates before anything exists
        existed = os.path.exists(strokes_path)
        with atomic_output(strokes_path, extension=".json") as temporary:
            with open(temporary, "w", encoding="utf-8") as stream:
                json.dump(self.document_dict(), stream, indent=2)
                stream.write("\n")
        try:
            if any(op.get("type") == "surface" for op in self.operations):
                report = sculpt(self.input_path, strokes_path, layer_path, method=self.method,
                                device=str(self.device), force=force)
            else:
                report = pose_layer(self.input_path, strokes_path, layer_path, device=str(self.device), force=force)
        except BaseException:
            if not existed:
                os.remove(strokes_path)
            raise
        return strokes_path, report
