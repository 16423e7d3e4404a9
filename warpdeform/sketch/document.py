"""The stroke document (SKETCH.md 7.1) and its evaluation: JSON in, validated on load, operations solved in
order against a UsdSkel stage (SKETCH.md 4.4, 8.1).

Format ``"warpdeform-sketch"``, version 1. Fields read (``*`` required):

- ``format``\\*, ``version``\\* (1);
- ``image``\\*: ``width``\\*, ``height``\\* (pixels, >= 1); ``origin`` ``"top_left"``, ``y_axis``
  ``"down"``, ``pixel_center`` 0.5 when given (SKETCH.md section 1; anything else is refused);
- ``time``\\*: the time code the strokes were drawn at (the CLI's ``--time`` overrides it);
- ``camera``\\*: ``prim`` (a Camera prim path on the stage, wins when given) and/or ``explicit``:
  ``projection`` (perspective | orthographic), ``intrinsics_px`` {``fx``, ``fy``, ``cx``, ``cy``},
  ``camera_to_world`` (4 x 4, column-vector, rows as JSON lists), ``clipping_range`` [near, far];
- ``skeleton``\\*: the Skeleton prim path; ``mesh``: the Mesh prim path used for surface selection
  (default: the skeleton's first skinned mesh); ``stage``, ``topology_hash`` (``sha1:`` of the mesh's
  face counts and indices; a mismatch drops every ``resolved`` chain, which is then re-resolved);
- ``operations``\\*: a non-empty list, each ``type``\\* ``"pose"``, ``id`` (default ``op<i>``),
  ``baseline``\\* and ``offset``\\* (a list of [x, y] pixel pairs, or ``{"points": ..., "pressure": ...,
  "knots": {"type": ..., "points": ...}}``; knots, when present, are authoritative), ``options``
  (``select``, ``chain`` (explicit joint paths, mode C), ``max_px``, ``correspondence``,
  ``parameterization``, ``depth``, ``axis``, ``stretch`` {``enabled``, ``min``, ``max``, ``weight``},
  ``solver`` {``type`` greedy | lm, ``max_nfev``, ``tol_px``}, ``move_root``, ``output`` key |
  additive) and
  ``resolved`` {``chain``} (a locked chain, used like ``options.chain``); or ``type`` ``"surface"``
  (SKETCH.md 6, a silhouette over-sketch), ``id``, ``stroke``\\* (as a baseline), ``options``
  (``target`` silhouette, ``match_max_px``, ``roi`` {``kind`` geodesic, ``radius`` (scene units) or
  ``radius_factor``}, ``solver`` (arap | laplacian, or {``type``, ``max_iterations``, ``tol``,
  ``weights`` cotan}), ``layer`` {``frame`` attachment, ``weight``, ``frames`` all, ``name`` (the edit's
  name, default the id)}) and ``resolved`` (an optional cache, re-resolved on every evaluation).
  Pose and surface operations apply in document order.

Every refusal is one :class:`~warpdeform.errors.InputError` line naming the document and the field:
``strokes.json: operations[0].baseline: expected a list of [x, y] pixel pairs``.

:class:`SketchScene` holds what evaluation needs from the stage (skeleton, input pose at a time,
skeleton-to-world, the mesh's binding, its attachment deformer and the G-buffer's
:class:`~warpdeform.sketch.gbuffer.RasterQuery`, built only when surface selection asks for them).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time as _time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from warpdeform.arrays import difference_sorted
from warpdeform.errors import InputError
from warpdeform.sketch.camera import PROJECTIONS, SketchCamera
from warpdeform.sketch.chain import DEFAULT_MAX_PX, SELECT_MODES, ChainSelection, select_chain
from warpdeform.sketch.pose import (
    AXES,
    CORRESPONDENCES,
    DEPTH_MODES,
    SOLVERS,
    JointPose,
    PoseOptions,
    PoseResult,
    StretchOptions,
    solve_chain_pose,
    solve_path_pose,
)
from warpdeform.sketch.strokes import KNOT_TYPES, Operation, Stroke
from warpdeform.sketch.surface import MAX_MATCH_DISTANCE_PX, ROI_RADIUS_FACTOR, SURFACE_METHODS

__all__ = [
    "DOCUMENT_FORMAT",
    "DOCUMENT_VERSION",
    "OUTPUT_MODES",
    "CameraSpec",
    "OperationResult",
    "PoseOperationSpec",
    "SketchDocument",
    "SketchScene",
    "SurfaceOperationResult",
    "SurfaceOperationSpec",
    "evaluate_document",
    "pose_from_strokes",
    "solve_operation",
    "topology_hash",
]

DOCUMENT_FORMAT = "warpdeform-sketch"
DOCUMENT_VERSION = 1
OUTPUT_MODES = ("key", "additive")
"""How a pose reaches the animation: keyed samples at the time, or an offset over every sample."""


# ---------------------------------------------------------------------------------------------- validation

class _Fields:
    """Typed reads of a JSON value with one-line errors ``<document>: <field>: <problem>``."""

    def __init__(self, label: str):
        self.label = label

    def fail(self, where: str, problem: str):
        raise InputError(f"{self.label}: {where}: {problem}")

    def mapping(self, value, where: str) -> dict:
        if not isinstance(value, dict):
            self.fail(where, f"expected an object, got {_kind(value)}")
        return value

    def required(self, parent: dict, key: str, where: str):
        if key not in parent:
            self.fail(f"{where}{key}" if where else key, "missing (required)")
        return parent[key]

    def number(self, value, where: str, *, positive: bool = False, integer: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(where, f"expected a number, got {_kind(value)}")
        if not math.isfinite(value):
            self.fail(where, "expected a finite number")
        if integer and float(value) != int(value):
            self.fail(where, f"expected a whole number, got {value}")
        if positive and not value > 0:
            self.fail(where, f"expected a positive number, got {value}")
        return int(value) if integer else float(value)

    def string(self, value, where: str, choices=None) -> str:
        if not isinstance(value, str) or not value:
            self.fail(where, f"expected a non-empty string, got {_kind(value)}")
        if choices is not None and value not in choices:
            self.fail(where, f"{value!r} is not one of {', '.join(choices)}")
        return value

    def boolean(self, value, where: str) -> bool:
        if not isinstance(value, bool):
            self.fail(where, f"expected true or false, got {_kind(value)}")
        return value

    def pixels(self, value, where: str, *, minimum: int = 2) -> np.ndarray:
        message = "expected a list of [x, y] pixel pairs"
        if not isinstance(value, list) or not all(
                isinstance(p, list) and len(p) == 2 and all(isinstance(c, (int, float)) and not isinstance(c, bool)
                                                            for c in p) for p in value):
            self.fail(where, message)
        array = np.array(value, dtype=np.float64).reshape(-1, 2)
        if not np.all(np.isfinite(array)):
            self.fail(where, "pixel coordinates must be finite")
        if len(array) < minimum:
            self.fail(where, f"{message}, at least {minimum}")
        return array


def _kind(value) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(value), "a number" if isinstance(value, (int, float)) else type(value).__name__)


# ---------------------------------------------------------------------------------------------- records

@dataclass(frozen=True)
class CameraSpec:
    """The document's camera: a prim path, explicit intrinsics and pose, or both (the prim wins)."""

    prim: str | None = None
    projection: str = "perspective"
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    camera_to_world: np.ndarray | None = None
    near: float = 0.01
    far: float = 1.0e6

    @property
    def explicit(self) -> bool:
        return self.fx is not None


@dataclass(frozen=True)
class PoseOperationSpec:
    """One ``"pose"`` operation as loaded: strokes, selection and solver options.

    Attributes:
        id: the operation's id.
        baseline, offset: the strokes (:class:`~warpdeform.sketch.strokes.Stroke`).
        options: :class:`~warpdeform.sketch.pose.PoseOptions`.
        select: ``"surface"`` or ``"joints"``.
        chain: explicit joint paths (``options.chain`` or ``resolved.chain``), or None.
        chain_from_resolved: ``chain`` came from ``resolved`` (dropped on a topology-hash mismatch).
        max_px: mode B's end distance, pixels.
        output: ``"key"`` or ``"additive"``.
        source: the operation's JSON object (for saving back).
    """

    kind: ClassVar[str] = "pose"
    id: str
    baseline: Stroke
    offset: Stroke
    options: PoseOptions
    select: str = "surface"
    chain: tuple[str, ...] | None = None
    chain_from_resolved: bool = False
    max_px: float = DEFAULT_MAX_PX
    output: str = "key"
    source: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SurfaceOperationSpec:
    """One ``"surface"`` operation as loaded (SKETCH.md 6): an over-sketch stored as an edit layer.

    Attributes:
        id: the operation's id.
        stroke: the stroke the matched silhouette part should follow.
        method: ``"arap"`` or ``"laplacian"``.
        iterations: ARAP's most local/global iterations (``solver.max_iterations``).
        tol: ARAP's early stop (``solver.tol``), None: every iteration.
        roi_radius: geodesic ROI radius in scene units (``roi.radius``), None: ``radius_factor`` times
            the largest handle displacement.
        radius_factor: ``roi.radius_factor``.
        match_max_px: the stroke's largest mean distance to a silhouette part that still matches, pixels.
        weight: the edit layer's weight.
        name: the edit layer's name (an identifier).
        source: the operation's JSON object.
    """

    kind: ClassVar[str] = "surface"
    id: str
    stroke: Stroke
    method: str = "arap"
    iterations: int = 10
    tol: float | None = None
    roi_radius: float | None = None
    radius_factor: float = ROI_RADIUS_FACTOR
    match_max_px: float = MAX_MATCH_DISTANCE_PX
    weight: float = 1.0
    name: str = ""
    source: dict = field(default_factory=dict)


@dataclass
class SketchDocument:
    """A loaded stroke document (module docstring). :meth:`load` validates everything it reads."""

    label: str
    width: int
    height: int
    time: float
    camera: CameraSpec
    skeleton: str
    mesh: str | None
    operations: list[PoseOperationSpec | SurfaceOperationSpec]
    stage: str | None = None
    topology_hash: str | None = None
    source: dict = field(default_factory=dict)

    @classmethod
    def load(cls, path: str | os.PathLike) -> SketchDocument:
        """Read and validate a document file.

        Raises:
            InputError: one line naming the file and the field (unreadable, not JSON, a field missing,
                of the wrong type or out of range).
        """
        label = os.fspath(path)
        try:
            with open(label, encoding="utf-8") as stream:
                text = stream.read()
        except FileNotFoundError:
            raise InputError(f"{label}: no such stroke document") from None
        except IsADirectoryError:
            raise InputError(f"{label}: is a folder, not a stroke document") from None
        except (OSError, UnicodeDecodeError) as error:
            raise InputError(f"{label}: cannot be read ({getattr(error, 'strerror', None) or error})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise InputError(f"{label}: not JSON (line {error.lineno}, column {error.colno}: {error.msg})") from None
        return cls.from_dict(data, label=os.path.basename(label))

    @classmethod
    def from_dict(cls, data, *, label: str = "document") -> SketchDocument:
        """Validate a document already parsed from JSON (``label`` names it in errors)."""
        f = _Fields(label)
        data = f.mapping(data, "document")
        if f.required(data, "format", "") != DOCUMENT_FORMAT:
            f.fail("format", f"expected {DOCUMENT_FORMAT!r}, got {data['format']!r}")
        version = f.required(data, "version", "")
        if isinstance(version, bool) or version != DOCUMENT_VERSION:
            f.fail("version", f"expected {DOCUMENT_VERSION}, got {version!r}")
        image = f.mapping(f.required(data, "image", ""), "image")
        width = f.number(f.required(image, "width", "image."), "image.width", positive=True, integer=True)
        height = f.number(f.required(image, "height", "image."), "image.height", positive=True, integer=True)
        for key, expected in (("origin", "top_left"), ("y_axis", "down"), ("pixel_center", 0.5)):
            if key in image and image[key] != expected:
                f.fail(f"image.{key}", f"only {expected!r} is supported (SKETCH.md section 1), got {image[key]!r}")
        time = f.number(f.required(data, "time", ""), "time")
        camera = _read_camera_spec(f, f.mapping(f.required(data, "camera", ""), "camera"))
        skeleton = f.string(f.required(data, "skeleton", ""), "skeleton")
        mesh = f.string(data["mesh"], "mesh") if data.get("mesh") is not None else None
        stage = f.string(data["stage"], "stage") if data.get("stage") is not None else None
        topology = f.string(data["topology_hash"], "topology_hash") if data.get("topology_hash") is not None else None
        operations = f.required(data, "operations", "")
        if not isinstance(operations, list) or not operations:
            f.fail("operations", "expected a non-empty list of operations")
        specs = [_read_operation(f, op, i) for i, op in enumerate(operations)]
        ids = [s.id for s in specs]
        for i, op_id in enumerate(ids):
            if op_id in ids[:i]:
                f.fail(f"operations[{i}].id", f"{op_id!r} is used twice")
        names = [(i, s.name) for i, s in enumerate(specs) if s.kind == "surface"]
        for k, (i, name) in enumerate(names):
            if name in [n for _, n in names[:k]]:
                f.fail(f"operations[{i}].options.layer.name", f"edit name {name!r} is used twice")
        return cls(label=label, width=width, height=height, time=time, camera=camera, skeleton=skeleton, mesh=mesh,
                   operations=specs, stage=stage, topology_hash=topology, source=data)

    def to_dict(self) -> dict:
        """The document as JSON data (what it was loaded from; ``resolved`` chains as last recorded)."""
        return json.loads(json.dumps(self.source))

    def save(self, path: str | os.PathLike) -> None:
        """Write :meth:`to_dict` as indented JSON."""
        with open(path, "w", encoding="utf-8") as stream:
            json.dump(self.to_dict(), stream, indent=2)
            stream.write("\n")

    def record_chains(self, results: list[OperationResult]) -> None:
        """Lock each operation's resolved chain into the document (``resolved.chain``, SKETCH.md 4.1 C), so
        a re-evaluation selects the same joints."""
        for spec, result in zip(self.operations, results, strict=False):
            if spec.kind == "pose":
                spec.source.setdefault("resolved", {})["chain"] = list(result.selection.names)

    @property
    def has_surface_operations(self) -> bool:
        return any(spec.kind == "surface" for spec in self.operations)


def _read_camera_spec(f: _Fields, camera: dict) -> CameraSpec:
    prim = f.string(camera["prim"], "camera.prim") if camera.get("prim") is not None else None
    explicit = camera.get("explicit")
    if prim is None and explicit is None:
        f.fail("camera", "missing both prim and explicit (give a Camera prim path or explicit intrinsics)")
    if prim is not None and not prim.startswith("/"):
        f.fail("camera.prim", f"expected an absolute prim path, got {prim!r}")
    if explicit is None:
        return CameraSpec(prim=prim)
    explicit = f.mapping(explicit, "camera.explicit")
    projection = f.string(explicit.get("projection", "perspective"), "camera.explicit.projection", PROJECTIONS)
    intrinsics = f.mapping(f.required(explicit, "intrinsics_px", "camera.explicit."), "camera.explicit.intrinsics_px")
    values = {}
    for key in ("fx", "fy", "cx", "cy"):
        values[key] = f.number(f.required(intrinsics, key, "camera.explicit.intrinsics_px."),
                               f"camera.explicit.intrinsics_px.{key}", positive=key in ("fx", "fy"))
    matrix = f.required(explicit, "camera_to_world", "camera.explicit.")
    if not (isinstance(matrix, list) and len(matrix) == 4 and all(
            isinstance(row, list) and len(row) == 4 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                            for v in row) for row in matrix)):
        f.fail("camera.explicit.camera_to_world", "expected 4 rows of 4 numbers (column-vector camera-to-world)")
    matrix = np.array(matrix, dtype=np.float64)
    if not np.all(np.isfinite(matrix)):
        f.fail("camera.explicit.camera_to_world", "expected finite numbers")
    rotation = matrix[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6) or np.linalg.det(rotation) < 0 or \
            not np.allclose(matrix[3], [0, 0, 0, 1]):
        f.fail("camera.explicit.camera_to_world", "expected a rigid transform (rotation and translation)")
    convention = explicit.get("matrix_convention", "column_vector_row_major_json")
    if convention != "column_vector_row_major_json":
        f.fail("camera.explicit.matrix_convention", f"only 'column_vector_row_major_json' is supported, got {convention!r}")
    near, far = 0.01, 1.0e6
    if explicit.get("clipping_range") is not None:
        clip = explicit["clipping_range"]
        if not isinstance(clip, list) or len(clip) != 2:
            f.fail("camera.explicit.clipping_range", "expected [near, far]")
        near = f.number(clip[0], "camera.explicit.clipping_range[0]")
        far = f.number(clip[1], "camera.explicit.clipping_range[1]")
        if not (far > near and (projection == "orthographic" or near > 0)):
            f.fail("camera.explicit.clipping_range", f"expected 0 < near < far, got [{near}, {far}]")
    return CameraSpec(prim=prim, projection=projection, camera_to_world=matrix, near=near, far=far, **values)


def _read_stroke(f: _Fields, value, where: str) -> Stroke:
    if isinstance(value, list):
        return Stroke(f.pixels(value, where))
    if not isinstance(value, dict):
        f.fail(where, "expected a list of [x, y] pixel pairs or an object with points")
    knots, knot_type = None, "catmull_rom_centripetal"
    if value.get("knots") is not None:
        spec = value["knots"]
        if isinstance(spec, list):
            knots = f.pixels(spec, f"{where}.knots")
        else:
            spec = f.mapping(spec, f"{where}.knots")
            knot_type = f.string(spec.get("type", knot_type), f"{where}.knots.type", KNOT_TYPES)
            knots = f.pixels(f.required(spec, "points", f"{where}.knots."), f"{where}.knots.points")
    if "points" not in value and knots is None:
        f.fail(f"{where}.points", "missing (required unless knots are given)")
    points = f.pixels(value["points"], f"{where}.points") if "points" in value else knots
    pressure = None
    if value.get("pressure") is not None:
        pressure = value["pressure"]
        if not isinstance(pressure, list) or len(pressure) != len(points) or not all(
                isinstance(p, (int, float)) and not isinstance(p, bool) and 0.0 <= p <= 1.0 for p in pressure):
            f.fail(f"{where}.pressure", f"expected {len(points)} numbers in [0, 1], one per point")
    stroke = Stroke(points, pressure=pressure, knots=knots, knot_type=knot_type)
    if len(stroke.curve()) < 2:
        f.fail(where, "the stroke has fewer than 2 distinct points")
    return stroke


OPERATION_TYPES = ("pose", "surface")


def _read_operation(f: _Fields, op, index: int) -> PoseOperationSpec | SurfaceOperationSpec:
    where = f"operations[{index}]"
    op = f.mapping(op, where)
    kind = f.string(f.required(op, "type", f"{where}."), f"{where}.type", OPERATION_TYPES)
    op_id = f.string(op["id"], f"{where}.id") if op.get("id") is not None else f"op{index}"
    if kind == "surface":
        return _read_surface_operation(f, op, index, op_id)
    baseline = _read_stroke(f, f.required(op, "baseline", f"{where}."), f"{where}.baseline")
    offset = _read_stroke(f, f.required(op, "offset", f"{where}."), f"{where}.offset")
    options = f.mapping(op.get("options") or {}, f"{where}.options")
    w = f"{where}.options"

    def choice(key, allowed, default):
        return f.string(options[key], f"{w}.{key}", allowed) if options.get(key) is not None else default

    select = choice("select", SELECT_MODES, "surface")
    chain, from_resolved = None, False
    for source, key in ((options, "chain"), (op.get("resolved") or {}, "chain")):
        if chain is None and isinstance(source, dict) and source.get(key) is not None:
            names = source[key]
            label = f"{w}.chain" if source is options else f"{where}.resolved.chain"
            if not isinstance(names, list) or len(names) < 2 or not all(isinstance(n, str) and n for n in names):
                f.fail(label, "expected a list of at least 2 joint paths")
            chain, from_resolved = tuple(names), source is not options
    if op.get("resolved") is not None:
        f.mapping(op["resolved"], f"{where}.resolved")
    max_px = f.number(options["max_px"], f"{w}.max_px", positive=True) if options.get("max_px") is not None else DEFAULT_MAX_PX
    stretch = StretchOptions()
    if options.get("stretch") is not None:
        s = f.mapping(options["stretch"], f"{w}.stretch")
        stretch = StretchOptions(
            enabled=f.boolean(s.get("enabled", False), f"{w}.stretch.enabled"),
            min=f.number(s.get("min", 0.5), f"{w}.stretch.min", positive=True),
            max=f.number(s.get("max", 2.0), f"{w}.stretch.max", positive=True),
            weight=f.number(s.get("weight", 1.0), f"{w}.stretch.weight"),
        )
        if not (stretch.min <= 1.0 <= stretch.max):
            f.fail(f"{w}.stretch", f"expected min <= 1 <= max, got min={stretch.min}, max={stretch.max}")
        if not 0.0 <= stretch.weight <= 1.0:
            f.fail(f"{w}.stretch.weight", f"expected a number in [0, 1], got {stretch.weight}")
    solver, max_nfev, tol_px = "lm", 100, 0.05
    if options.get("solver") is not None:
        s = options["solver"]
        if isinstance(s, str):
            solver = f.string(s, f"{w}.solver", SOLVERS)
        else:
            s = f.mapping(s, f"{w}.solver")
            solver = f.string(s.get("type", "lm"), f"{w}.solver.type", SOLVERS)
            max_nfev = f.number(s.get("max_nfev", 100), f"{w}.solver.max_nfev", positive=True, integer=True)
            tol_px = f.number(s.get("tol_px", 0.05), f"{w}.solver.tol_px", positive=True)
    pose_options = PoseOptions(
        correspondence=choice("correspondence", CORRESPONDENCES, "frame"),
        parameterization=choice("parameterization", ("closest", "proportional"), "closest"),
        depth=choice("depth", DEPTH_MODES, "view_plane"),
        axis=choice("axis", AXES, "forward"),
        stretch=stretch, solver=solver, max_nfev=max_nfev, tol_px=tol_px,
        move_root=f.boolean(options.get("move_root", False), f"{w}.move_root"),
    )
    output = choice("output", (*OUTPUT_MODES, "additive_layer"), "key")
    return PoseOperationSpec(id=op_id, baseline=baseline, offset=offset, options=pose_options, select=select,
                             chain=chain, chain_from_resolved=from_resolved, max_px=max_px,
                             output="additive" if output == "additive_layer" else output, source=op)


def _read_surface_operation(f: _Fields, op: dict, index: int, op_id: str) -> SurfaceOperationSpec:
    where = f"operations[{index}]"
    stroke = _read_stroke(f, f.required(op, "stroke", f"{where}."), f"{where}.stroke")
    options = f.mapping(op.get("options") or {}, f"{where}.options")
    w = f"{where}.options"
    f.string(options.get("target", "silhouette"), f"{w}.target", ("silhouette",))
    match_max_px = (f.number(options["match_max_px"], f"{w}.match_max_px", positive=True)
                    if options.get("match_max_px") is not None else MAX_MATCH_DISTANCE_PX)
    roi = f.mapping(options.get("roi") or {}, f"{w}.roi")
    f.string(roi.get("kind", "geodesic"), f"{w}.roi.kind", ("geodesic",))
    if roi.get("radius") is not None and roi.get("radius_factor") is not None:
        f.fail(f"{w}.roi", "give radius (scene units) or radius_factor, not both")
    radius = f.number(roi["radius"], f"{w}.roi.radius", positive=True) if roi.get("radius") is not None else None
    factor = (f.number(roi["radius_factor"], f"{w}.roi.radius_factor", positive=True)
              if roi.get("radius_factor") is not None else ROI_RADIUS_FACTOR)
    method, iterations, tol = "arap", 10, None
    if options.get("solver") is not None:
        solver = options["solver"]
        if isinstance(solver, str):
            method = f.string(solver, f"{w}.solver", SURFACE_METHODS)
        else:
            solver = f.mapping(solver, f"{w}.solver")
            method = f.string(solver.get("type", "arap"), f"{w}.solver.type", SURFACE_METHODS)
            f.string(solver.get("weights", "cotan"), f"{w}.solver.weights", ("cotan",))
            if solver.get("max_iterations") is not None:
                iterations = f.number(solver["max_iterations"], f"{w}.solver.max_iterations", positive=True,
                                      integer=True)
            if solver.get("tol") is not None:
                tol = f.number(solver["tol"], f"{w}.solver.tol", positive=True)
    layer = f.mapping(options.get("layer") or {}, f"{w}.layer")
    f.string(layer.get("frame", "attachment"), f"{w}.layer.frame", ("attachment",))
    f.string(layer.get("frames", "all"), f"{w}.layer.frames", ("all",))
    weight = f.number(layer.get("weight", 1.0), f"{w}.layer.weight")
    if layer.get("name") is not None:
        name = f.string(layer["name"], f"{w}.layer.name")
        if not (name.isidentifier() and name.isascii()):
            f.fail(f"{w}.layer.name", f"{name!r} is not an identifier (letters, digits, _; not starting with a digit)")
    else:
        name = op_id
        if not (name.isidentifier() and name.isascii()):
            f.fail(f"{w}.layer.name", f"missing, and the id {op_id!r} is not an identifier to name the edit by")
    if op.get("resolved") is not None:
        f.mapping(op["resolved"], f"{where}.resolved")
    return SurfaceOperationSpec(id=op_id, stroke=stroke, method=method, iterations=iterations, tol=tol,
                                roi_radius=radius, radius_factor=factor, match_max_px=match_max_px, weight=weight,
                                name=name, source=op)


# ---------------------------------------------------------------------------------------------- scene

def topology_hash(face_vertex_counts: np.ndarray, face_vertex_indices: np.ndarray) -> str:
    """``sha1:<hex>`` of a mesh's face counts and indices (int32, little-endian): the document's
    ``topology_hash``."""
    digest = hashlib.sha1()
    digest.update(np.ascontiguousarray(face_vertex_counts, dtype="<i4").tobytes())
    digest.update(np.ascontiguousarray(face_vertex_indices, dtype="<i4").tobytes())
    return "sha1:" + digest.hexdigest()


class SketchScene:
    """One rig of a stage, ready for sketching: skeleton, input pose, skeleton-to-world, the mesh's surface
    edits, and (built on first use) the mesh's binding, its deformer and its :class:`RasterQuery`.

    The G-buffer shows the mesh as a bake would produce it at that pose and time: the deformer of
    ``method`` with the skeleton's authored joint controls, then the mesh's stored surface edits and those
    added by earlier operations (:meth:`add_edit`), in order.

    Args:
        source: a :class:`~warpdeform.usd.stage.SkelStage` or a USD file path.
        skeleton: the Skeleton prim path (None: the stage's only rig).
        mesh: the skinned Mesh prim path for surface selection and edits (None: the rig's first mesh).
        device: Warp device of the deformer and the G-buffer.
        method: the deformer (``attach``, ``lbs``, ``dqs``).
        binding: the mesh's attachment binding when the caller already has it (another scene of the same
            mesh: the viewer keeps one scene per method); None binds on first use.

    Raises:
        InputError: unknown skeleton or mesh, bad stored edits, a mesh without weights for lbs/dqs.
    """

    def __init__(self, source, *, skeleton: str | None = None, mesh: str | None = None, device=None,
                 method: str = "attach", binding=None):
        from warpdeform.sketch.edits import EDIT_METHODS
        from warpdeform.usd.edits import read_mesh_edits
        from warpdeform.usd.stage import SkelStage

        if method not in EDIT_METHODS:
            raise InputError(f"--method {method!r}: choose one of {', '.join(EDIT_METHODS)}")
        self.source = source if isinstance(source, SkelStage) else SkelStage(source)
        self.device = device
        self.method = method
        if skeleton is None and len(self.source.rigs) != 1:
            raise InputError(f"{self.source.path}: {len(self.source.rigs)} rigs; name the skeleton")
        self.rig_index = 0 if skeleton is None else self.source.rig_index(skeleton)
        self.rig = self.source.rigs[self.rig_index]
        self.skeleton = self.rig.skeleton
        self.parents = np.asarray(self.skeleton.joint_parent)
        self.joint_names = list(self.skeleton.joint_names)
        self.mesh_index = 0 if mesh is None else self.source.mesh_index(self.rig_index, mesh)
        self.mesh = self.rig.meshes[self.mesh_index]
        self._binding = binding
        self._deformer = None
        self._raster = None
        self._edit_layers = read_mesh_edits(self.source, self.mesh)
        self.stored_edit_count = len(self._edit_layers)
        """Edits the mesh held on the stage (the first of :attr:`edit_layers`)."""
        self._edits = None
        self.last_points: np.ndarray | None = None

    @property
    def stage(self):
        """The composed ``Usd.Stage``."""
        return self.source.stage

    def topology_hash(self) -> str:
        return topology_hash(self.mesh.face_vertex_counts, self.mesh.face_vertex_indices)

    def skel_to_world(self, time: float) -> np.ndarray:
        """(4, 4) row-vector skeleton-space-to-world transform at ``time``."""
        from pxr import Usd, UsdGeom

        cache = UsdGeom.XformCache(Usd.TimeCode(time))
        prim = self.stage.GetPrimAtPath(self.skeleton.path)
        return np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64).reshape(4, 4)

    def input_pose(self, time: float) -> JointPose:
        """The animated pose at ``time`` as a :class:`JointPose` (local rotations, translations, scales)."""
        return JointPose.from_skel_transforms(self.source.joint_transforms(self.rig_index, time), self.parents)

    def joint_world(self, pose: JointPose, time: float) -> np.ndarray:
        """(J, 3) world joint positions of ``pose``."""
        skel = pose.to_skel_transforms(self.parents)
        world = skel @ self.skel_to_world(time)
        return world[:, 3, :3]

    def binding(self):
        """The mesh's attachment binding (stored, else bound with the default mode; cached)."""
        if self._binding is None:
            from warpdeform.deform import mesh_binding

            self._binding, _ = mesh_binding(self.mesh, self.skeleton, None, device=self.device)
        return self._binding

    @property
    def edit_layers(self) -> list:
        """The mesh's :class:`~warpdeform.sketch.edits.SurfaceEditLayer` list: stored ones, then added ones."""
        return list(self._edit_layers)

    def add_edit(self, layer) -> None:
        """Append an edit layer: later G-buffers and :meth:`deformed_points` include it."""
        self._edit_layers.append(layer)
        self._edits = None

    def reset_edits(self) -> None:
        """Drop the edit layers :meth:`add_edit` added; the stage's stored edits stay (a fresh evaluation
        of a document on the same scene: the viewer re-solves after every stroke)."""
        del self._edit_layers[self.stored_edit_count:]
        self._edits = None

    def deformer(self):
        """The mesh's deformer of :attr:`method` (cached)."""
        if self._deformer is None:
            from warpdeform.deform import make_deformer

            binding = self.binding() if self.method == "attach" else None
            self._deformer = make_deformer(self.method, self.skeleton, self.mesh, binding=binding, device=self.device)
        return self._deformer

    def controls(self, time: float):
        """The skeleton's authored joint controls at ``time`` (None when it has none)."""
        return self.source.joint_controls(self.rig_index, time)

    def deform_mesh(self, pose: JointPose, time: float, *, controls=None):
        """Deform the mesh to ``pose`` at ``time`` on the scene's device: the deformer, then every edit
        layer (class docstring). Returns the deformer's output array ((n,) ``wp.vec3``, world space,
        reused every call). ``controls``: joint controls to use instead of the authored ones
        (:class:`~warpdeform.types.JointControls`; the viewer's sliders)."""
        from warpdeform.sketch.edits import SurfaceEdits

        deformer = self.deformer()
        skel_to_world = self.skel_to_world(time)
        # The deformer's output transform takes skeleton space straight to world space.
        deformer.deform(pose.to_skel_transforms(self.parents), skel_to_world,
                        self.controls(time) if controls is None else controls)
        if self._edit_layers:
            if self._edits is None:
                self._edits = SurfaceEdits(deformer, self._edit_layers, where=f"{self.source.path}: mesh {self.mesh.path}")
            self._edits.apply(deformer.points, skel_to_world, time)
        return deformer.points

    def deformed_points(self, pose: JointPose, time: float, *, controls=None) -> np.ndarray:
        """(n, 3) float64 world positions of the mesh at ``pose`` and ``time`` (:meth:`deform_mesh`, read
        back)."""
        self.deform_mesh(pose, time, controls=controls)
        return self.deformer().download().astype(np.float64)

    def raster_query(self, pose: JointPose, time: float):
        """The :class:`RasterQuery` of :meth:`deformed_points` (refit after the first; the points are kept
        as :attr:`last_points`)."""
        points = self.last_points = self.deformed_points(pose, time)
        return self.refit_query(points)

    def refit_query(self, points: np.ndarray):
        """The :class:`RasterQuery` refit to ``points`` (n, 3) world positions (built on first use)."""
        from warpdeform.sketch.gbuffer import RasterQuery

        if self._raster is None:
            self._raster = RasterQuery(points, self.mesh.triangles(), device=self.device)
        else:
            self._raster.update(points)
        return self._raster

    def surface_points(self, pose: JointPose, time: float, camera: SketchCamera, pixels: np.ndarray):
        """The baseline samples' :class:`SurfacePoints` on the mesh posed by ``pose`` (exact ray lookup)."""
        # Exact rays for the samples only: a whole G-buffer render cost ~30 ms at 1280x720 on the CPU.
        return self.raster_query(pose, time).cast(camera, pixels, vertex_bone=self.binding().vertex_bone)

    def camera(self, spec: CameraSpec, width: int, height: int, time: float, *, label: str = "document") -> SketchCamera:
        """The document's camera at ``time``: the prim when given (refused when the stage lacks it), else
        the explicit intrinsics."""
        if spec.prim is not None:
            from warpdeform.usd.camera import read_camera

            try:
                return read_camera(self.stage, spec.prim, width, height, time=time)
            except InputError as error:
                raise InputError(f"{label}: camera.prim: {error}") from None
        return SketchCamera.from_intrinsics(width, height, spec.fx, spec.fy, spec.cx, spec.cy,
                                            camera_to_world=spec.camera_to_world, projection=spec.projection,
                                            near=spec.near, far=spec.far)


# ---------------------------------------------------------------------------------------------- solving

@dataclass
class SurfaceOperationResult:
    """One evaluated surface operation.

    Attributes:
        id: the operation's id.
        edit: the :class:`~warpdeform.sketch.surface.SurfaceEdit` (world-space displacement, ROI, ...).
        layer: the :class:`~warpdeform.sketch.edits.SurfaceEditLayer` it stores (the ROI less its fixed
            ring, offsets in the deformer's vertex frames).
        distance_px_before: mean distance from the stroke to the nearest silhouette pixel before the edit
            (:func:`~warpdeform.sketch.surface.stroke_silhouette_distance`), pixels.
        distance_px_after, max_px_after: mean and largest such distance to the new silhouette, of the
            mesh as a bake shows it (offsets stored in float32, the layer's weight); None unmeasured.
        match_distance_px: the matched part's mean distance from the stroke (the match's own measure).
        seconds: the whole operation (G-buffer, edit, frames, measurement).
    """

    kind: ClassVar[str] = "surface"
    id: str
    edit: object
    layer: object
    distance_px_before: float
    distance_px_after: float | None = None
    max_px_after: float | None = None
    match_distance_px: float = 0.0
    seconds: float = 0.0


def solve_surface_operation(
    scene: SketchScene,
    camera: SketchCamera,
    spec: SurfaceOperationSpec,
    pose: JointPose,
    time: float,
    *,
    index: int = 0,
    label: str = "document",
    measure: bool = True,
) -> SurfaceOperationResult:
    """Over-sketch ``spec.stroke`` on the mesh of ``scene`` at ``pose`` and ``time`` and add the edit to the
    scene as a layer in its deformer's vertex frames (SKETCH.md 6.6 step 2).

    Raises:
        InputError: the stroke matches no silhouette, the edit's name is taken by a stored edit; one line
            naming the document and the operation.
    """
    from warpdeform.sketch.edits import SurfaceEditLayer, to_local
    from warpdeform.sketch.surface import stroke_silhouette_distance, surface_edit

    started = _time.perf_counter()
    where = f"operations[{index}]"
    if spec.name in [layer.name for layer in scene.edit_layers]:
        raise InputError(f"{label}: {where}.options.layer.name: mesh {scene.mesh.path} already holds an edit "
                         f"named {spec.name!r}")
    raster = scene.raster_query(pose, time)
    points = scene.last_points
    faces = scene.mesh.triangles()
    gbuffer = raster.render(camera)
    try:
        before = stroke_silhouette_distance(gbuffer, spec.stroke)
        edit = surface_edit(points, faces, camera, spec.stroke, gbuffer=gbuffer,
                            method=spec.method, roi_radius=spec.roi_radius, radius_factor=spec.radius_factor,
                            iterations=spec.iterations, tol=spec.tol, max_distance_px=spec.match_max_px)
    except InputError as error:
        raise InputError(f"{label}: {where}.stroke: {error}") from None
    vertices = difference_sorted(edit.roi, edit.anchors).astype(np.int32)  # the ring stays fixed: offset 0
    skel = pose.to_skel_transforms(scene.parents)
    # The displacement is in world space and the frames' output transform is skeleton -> world.
    offsets = to_local(scene.deformer(), skel, vertices, edit.displacement[vertices],
                       skel_to_mesh=scene.skel_to_world(time), controls=scene.controls(time))
    layer = SurfaceEditLayer(spec.name, vertices, offsets, weight=spec.weight, method=scene.method)
    scene.add_edit(layer)
    result = SurfaceOperationResult(spec.id, edit, layer, before[0], match_distance_px=edit.distance_px)
    if measure:
        after = scene.raster_query(pose, time)
        try:
            result.distance_px_after, result.max_px_after = stroke_silhouette_distance(after.render(camera), spec.stroke)
        except InputError:  # the edit moved the silhouette out of the image: nothing to measure against
            pass
    result.seconds = _time.perf_counter() - started
    return result


@dataclass
class OperationResult:
    """One evaluated operation: its id, the chain selection and the pose solve."""

    kind: ClassVar[str] = "pose"

    id: str
    selection: ChainSelection
    result: PoseResult
    operation: Operation
    seconds: float = 0.0
    selection_ms: float = 0.0


def solve_operation(
    scene: SketchScene,
    camera: SketchCamera,
    operation: Operation,
    time: float,
    *,
    options: PoseOptions | None = None,
    select: str = "surface",
    chain=None,
    max_px: float = DEFAULT_MAX_PX,
    device=None,
) -> tuple[ChainSelection, PoseResult, float]:
    """Select the chain and solve one :class:`~warpdeform.sketch.strokes.Operation` from its stored input
    pose (``operation.input_pose``: local transforms (J, 4, 4) row-vector). A pure function of the input
    pose, the current knots and the options (SKETCH.md 3.3); ``operation.warm_start`` only seeds least
    squares. Returns (selection, result, selection milliseconds)."""
    options = options or PoseOptions()
    solve_input = operation.solve_input(options.samples)
    pose = JointPose.from_local_transforms(np.array(solve_input.input_pose))
    started = _time.perf_counter()
    world = scene.joint_world(pose, time)
    joints_px, depth = camera.project(world)
    joints_px = np.where((depth > 0)[:, None] | (not camera.perspective), joints_px, np.nan)
    surface = None
    if chain is None and select == "surface":
        surface = scene.surface_points(pose, time, camera, solve_input.baseline)
        binding = scene.binding()
        bone_joint, bone_child, vertex_t = binding.bones.bone_joint, binding.bones.bone_child, binding.vertex_t
    else:
        bone_joint = bone_child = vertex_t = None
    selection = select_chain(joints_px, scene.parents, scene.joint_names, solve_input.baseline, select=select,
                             chain=chain, surface=surface, bone_joint=bone_joint, bone_child=bone_child,
                             vertex_t=vertex_t, max_px=max_px, device=device or scene.device)
    selection_ms = (_time.perf_counter() - started) * 1e3
    baseline, offset, sigma = solve_input.baseline, solve_input.offset, solve_input.sigma
    if selection.reversed:
        # Arc length must grow from the chain's root (SKETCH.md 4.2.2): walk both strokes the other way.
        baseline, offset, sigma = baseline[::-1], offset[::-1], 1.0 - sigma[::-1]
    if selection.split:
        # Hand to hand across the chest (SKETCH.md 4.1 B.4): two sub-chains anchored at the common ancestor,
        # each solved with its part of the strokes (the path is in stroke order, so never reversed).
        result = solve_path_pose(camera, scene.parents, pose, selection.joints, selection.ancestor, baseline,
                                 offset, sigma, skel_to_world=scene.skel_to_world(time), options=options,
                                 joint_names=scene.joint_names, warm_start=operation.warm_start, device=device)
    else:
        result = solve_chain_pose(camera, scene.parents, pose, selection.joints, baseline, offset, sigma,
                                  skel_to_world=scene.skel_to_world(time), options=options,
                                  joint_names=scene.joint_names, warm_start=operation.warm_start, device=device)
    result.metrics["runtime_ms"]["selection"] = selection_ms
    result.metrics["selection"] = selection.mode
    return selection, result, selection_ms


def pose_from_strokes(
    scene: SketchScene,
    camera: SketchCamera,
    baseline: Stroke,
    offset: Stroke,
    *,
    time: float,
    pose: JointPose | None = None,
    options: PoseOptions | None = None,
    select: str = "surface",
    chain=None,
    max_px: float = DEFAULT_MAX_PX,
    device=None,
) -> PoseResult:
    """SKETCH.md 8.1's ``pose_from_strokes``: pose ``scene``'s skeleton at ``time`` (from ``pose``, default
    the animation's) so the chain under ``baseline`` follows ``offset``. Returns the
    :class:`~warpdeform.sketch.pose.PoseResult` (``.metrics["selection"]`` says how the chain was chosen)."""
    pose = pose if pose is not None else scene.input_pose(time)
    operation = Operation(input_pose=pose.to_local_transforms(), baseline=baseline, offset=offset)
    _, result, _ = solve_operation(scene, camera, operation, time, options=options, select=select, chain=chain,
                                   max_px=max_px, device=device)
    return result


def evaluate_document(
    document: SketchDocument,
    scene: SketchScene,
    *,
    time: float | None = None,
    device=None,
    measure: bool = True,
) -> tuple[SketchCamera, JointPose, JointPose, list[OperationResult | SurfaceOperationResult]]:
    """Evaluate every operation of ``document`` in order (SKETCH.md 4.4): each starts from the pose the
    previous one left, and its G-buffer shows the mesh in that pose with the edits made so far; a surface
    operation adds its edit layer to ``scene`` (:meth:`SketchScene.add_edit`).

    Args:
        document: the loaded document.
        scene: its stage's rig (:class:`SketchScene` of ``document.skeleton`` and ``document.mesh``).
        time: the time code (default ``document.time``).
        device: Warp device (default the scene's).
        measure: surface operations also re-render the edited mesh and measure the stroke's distance to
            its new silhouette (:attr:`SurfaceOperationResult.distance_px_after`).

    Returns:
        (camera, input pose, final pose, one :class:`OperationResult` or
        :class:`SurfaceOperationResult` per operation).

    Raises:
        InputError: the camera prim is missing, an explicit chain names an unknown joint, no chain is
            found near a stroke, a surface stroke matches no silhouette, an edit name is taken; one line
            naming the document and the field.
    """
    time = document.time if time is None else float(time)
    camera = scene.camera(document.camera, document.width, document.height, time, label=document.label)
    hash_matches = document.topology_hash is None or document.topology_hash == scene.topology_hash()
    input_pose = scene.input_pose(time)
    pose = input_pose
    results = []
    for index, spec in enumerate(document.operations):
        started = _time.perf_counter()
        if spec.kind == "surface":
            results.append(solve_surface_operation(scene, camera, spec, pose, time, index=index,
                                                   label=document.label, measure=measure))
            continue
        chain = spec.chain if (spec.chain is not None and (hash_matches or not spec.chain_from_resolved)) else None
        operation = Operation(input_pose=pose.to_local_transforms(), baseline=spec.baseline, offset=spec.offset,
                              options={"id": spec.id})
        where = f"operations[{index}].{'resolved' if spec.chain_from_resolved else 'options'}"
        try:
            selection, result, selection_ms = solve_operation(
                scene, camera, operation, time, options=spec.options, select=spec.select, chain=chain,
                max_px=spec.max_px, device=device)
        except InputError as error:
            message = str(error)
            if message.startswith("chain"):
                message = f"{where}.{message}"
            elif message.startswith("baseline"):
                message = f"operations[{index}].{message}"
            raise InputError(f"{document.label}: {message}") from None
        pose = result.pose
        results.append(OperationResult(spec.id, selection, result, operation.with_warm_start(result.parameters),
                                       _time.perf_counter() - started, selection_ms))
    return camera, input_pose, pose, results
