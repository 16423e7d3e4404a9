"""Pictures that ``compare`` and ``bind`` write on request: the method comparison sheet
(``compare --sheet OUT.png``) and the binding picture (``bind --picture OUT.png``).

The data's path, sheet: USD stage -> per mesh, the binding and one deformer per method, built exactly as
:func:`warpdeform.jobs.compare` builds them (``mesh_binding``, ``make_deformer``, the same settings) ->
every sampled frame deformed once to measure how much the methods differ and the animation's world
bounds -> the chosen frames (:func:`~warpdeform.pictures.sheet.choose_frames`, or ``--sheet-frames``)
deformed again and rendered (``render_image``, one camera framing the whole range's bounds) -> the
sheet laid out with ``compare``'s metrics under each column (:mod:`warpdeform.pictures.sheet`).

Binding picture: stage (the binding layer ``bind`` just wrote, so the picture shows what was stored)
-> per mesh, the binding's marked edges (:func:`~warpdeform.pictures.binding.binding_marks`, the
report's own edge kernel) -> one render of the rest pose coloured by bone with the marks drawn over it.

Both write a PNG into a hidden temporary file in the output's folder and rename it into place when it
is complete; on any failure (an interrupt included) the temporary is removed and nothing is written.
Bad options are refused before any work with an :class:`~warpdeform.errors.InputError` (exit 2).
"""

from __future__ import annotations

import argparse
import math
import os
import time as _time
from dataclasses import dataclass, field

import numpy as np

from warpdeform.errors import InputError
from warpdeform.files import atomic_output
from warpdeform.jobs.common import check_output_path

__all__ = [
    "MAX_SHEET_ROWS",
    "SheetParams",
    "add_binding_picture_args",
    "add_sheet_args",
    "binding_picture_path",
    "check_picture_path",
    "parse_size",
    "run_binding_picture",
    "run_sheet",
    "sheet_params",
]

PICTURE_EXTENSIONS = (".png",)
DEFAULT_CELL = (420, 340)
"""One sheet cell, (width, height) pixels: three columns make a sheet about 1270 pixels wide."""
DEFAULT_SHEET_ROWS = 3
MAX_SHEET_ROWS = 12
"""Most frames one sheet shows (``--sheet-frames``): more would make a picture no one can read."""
DEFAULT_PICTURE_SIZE = (1280, 720)


# ---------------------------------------------------------------------------------------------- options


def parse_size(value: str, option: str) -> tuple[int, int]:
    """``WxH`` as (width, height) pixels, each 16..8192.

    Raises:
        InputError: not of the form WxH, or out of range.
    """
    width, sep, height = str(value).lower().partition("x")
    try:
        size = (int(width), int(height))
    except ValueError:
        size = None
    if not sep or size is None or not all(16 <= s <= 8192 for s in size):
        raise InputError(f"{option} {value!r}: expected WxH in pixels, each 16 to 8192 (e.g. 420x340)")
    return size


def add_sheet_args(parser: argparse.ArgumentParser) -> None:
    """``compare``'s sheet options: ``--sheet OUT.png``, ``--sheet-frames SPEC``, ``--sheet-cell WxH``
    and ``--force``."""
    group = parser.add_argument_group("comparison sheet")
    group.add_argument("--sheet", metavar="OUT.png", default=None,
                       help="also render a comparison sheet: columns = the methods of --methods (two or more), "
                       "rows = frames, the metrics table under each column")
    group.add_argument("--sheet-frames", metavar="SPEC", default=None,
                       help="frames of the sheet, comma-separated frame specs (10,24 or 1:48x12; at most "
                       f"{MAX_SHEET_ROWS}); default: the {DEFAULT_SHEET_ROWS} frames where the methods differ most")
    group.add_argument("--sheet-cell", metavar="WxH", default=None,
                       help=f"size of one picture of the sheet in pixels (default {DEFAULT_CELL[0]}x{DEFAULT_CELL[1]})")
    group.add_argument("--force", action="store_true", help="replace the --sheet picture if it exists")


def add_binding_picture_args(parser: argparse.ArgumentParser) -> None:
    """``bind``'s picture options: ``--picture OUT.png`` and ``--picture-size WxH`` (bind's own ``--force``
    replaces an existing picture too)."""
    parser.add_argument("--picture", metavar="OUT.png", default=None,
                        help="also render the binding: coloured by bone, adjacency violations red, gap edges yellow")
    parser.add_argument("--picture-size", metavar="WxH", default=None,
                        help=f"size of the --picture in pixels (default {DEFAULT_PICTURE_SIZE[0]}x{DEFAULT_PICTURE_SIZE[1]})")


def check_picture_path(path: str, *, force: bool, option: str = "--sheet") -> str:
    """Validate where a picture may be written, before any work; returns the absolute path
    (:func:`~warpdeform.jobs.common.check_output_path` with the picture extensions).

    Raises:
        InputError: not ``.png``, exists without ``force``, is a folder, or its folder is missing or not
            writable.
    """
    return check_output_path(None, path, force=force, extensions=PICTURE_EXTENSIONS, option=option)


def _sheet_times(spec: str) -> list[float]:
    """``--sheet-frames``: comma-separated usdrecord frame specs -> distinct time codes, increasing."""
    from warpdeform.usd.stage import parse_frame_spec

    items = [item.strip() for item in str(spec).split(",")]
    if not all(items):
        raise InputError(f"--sheet-frames {spec!r}: an empty frame between commas")
    times: list[float] = []
    for item in items:
        try:
            times += parse_frame_spec(item)
        except InputError as error:
            raise InputError(f"--sheet-frames {spec!r}: {error}") from None
        if len(times) > MAX_SHEET_ROWS:
            break
    times = sorted(set(float(t) for t in times))
    if not times or not all(math.isfinite(t) for t in times):
        raise InputError(f"--sheet-frames {spec!r}: names no finite frame")
    if len(times) > MAX_SHEET_ROWS:
        raise InputError(f"--sheet-frames {spec!r}: more than {MAX_SHEET_ROWS} frames (a sheet shows at most {MAX_SHEET_ROWS})")
    return times


@dataclass
class SheetParams:
    """A validated ``compare --sheet`` request."""

    input: str
    output: str
    """Absolute path of the PNG to write."""
    methods: tuple[str, ...]
    frames: str | None = None
    """``compare``'s ``--frames`` (the range the metrics, the chooser and the camera cover)."""
    sheet_times: list[float] | None = None
    """The frames to show; None: :func:`~warpdeform.pictures.sheet.choose_frames`."""
    cell: tuple[int, int] = DEFAULT_CELL
    device: str | None = None
    settings: object | None = None
    """AttachmentSettings (None: the defaults)."""
    bind_mode: str | None = None
    max_samples: int | None = None
    force: bool = False
    rows: int = DEFAULT_SHEET_ROWS
    """How many frames the chooser picks when ``sheet_times`` is None."""


def _parse_methods(spec) -> tuple[str, ...]:
    from warpdeform.types import Method

    items = tuple(item.strip() for item in spec.split(",")) if isinstance(spec, str) else tuple(spec)
    if not all(items):
        raise InputError(f"--methods {spec!r}: an empty method name")
    methods = tuple(Method.parse(item, "--methods").value for item in items)
    if len(set(methods)) != len(methods):
        raise InputError(f"--methods {spec!r}: names a method more than once")
    return methods


def sheet_params(args) -> SheetParams | None:
    """The sheet request of ``compare``'s parsed arguments (:func:`add_sheet_args`), validated before any
    work; None without ``--sheet``.

    A sheet compares methods, so ``--methods`` must name at least two (one method has nothing to
    differ from, and "the frames where the methods differ most" would mean nothing).

    Raises:
        InputError: ``--sheet-frames``, ``--sheet-cell`` or ``--force`` without ``--sheet``, a picture
            path that is not a writable new ``.png`` (:func:`check_picture_path`), fewer than two
            methods, or bad ``--sheet-frames`` / ``--sheet-cell``.
    """
    output = getattr(args, "sheet", None)
    if output is None:
        for dest, flag in (("sheet_frames", "--sheet-frames"), ("sheet_cell", "--sheet-cell")):
            if getattr(args, dest, None) is not None:
                raise InputError(f"{flag} does nothing without --sheet OUT.png")
        if getattr(args, "force", False):
            raise InputError("--force does nothing without --sheet OUT.png (compare writes nothing else)")
        return None
    methods = _parse_methods(getattr(args, "methods", "attach,lbs,dqs"))
    if len(methods) < 2:
        raise InputError(f"--sheet compares methods: --methods {','.join(methods)} names one; name two or more "
                         "(e.g. attach,lbs)")
    cell = parse_size(args.sheet_cell, "--sheet-cell") if getattr(args, "sheet_cell", None) is not None else DEFAULT_CELL
    times = _sheet_times(args.sheet_frames) if getattr(args, "sheet_frames", None) is not None else None
    path = check_picture_path(output, force=bool(getattr(args, "force", False)))
    # No check against INPUT: the picture ends in .png, which no USD input does.
    input_path = getattr(args, "input", None)
    # The same AttachmentSettings compare gets from these arguments, so the pictures match its table.
    from warpdeform.cli import joint_settings
    from warpdeform.jobs.times import DEFAULT_MAX_SAMPLES

    settings = joint_settings(args)

    return SheetParams(input=input_path, output=path, methods=methods, frames=getattr(args, "frames", None),
                       sheet_times=times, cell=cell, device=getattr(args, "device", None), settings=settings,
                       bind_mode=getattr(args, "bind", None),
                       max_samples=getattr(args, "max_samples", DEFAULT_MAX_SAMPLES),
                       force=bool(getattr(args, "force", False)))


def binding_picture_path(args) -> tuple[str, tuple[int, int]] | None:
    """``bind``'s picture request (:func:`add_binding_picture_args`), validated before any work:
    (absolute PNG path, (width, height)), or None without ``--picture``.

    Raises:
        InputError: ``--picture-size`` without ``--picture``, a bad size, or a picture path that is not a
            writable new ``.png`` (``--force`` replaces one).
    """
    output = getattr(args, "picture", None)
    if output is None:
        if getattr(args, "picture_size", None) is not None:
            raise InputError("--picture-size does nothing without --picture OUT.png")
        return None
    size = parse_size(args.picture_size, "--picture-size") if getattr(args, "picture_size", None) else DEFAULT_PICTURE_SIZE
    return check_picture_path(output, force=bool(getattr(args, "force", False)), option="--picture"), size


# ---------------------------------------------------------------------------------------------- writing


def write_png(image: np.ndarray, output: str) -> int:
    """Write ``image`` ((H, W, 3) uint8) to ``output`` through :func:`warpdeform.files.atomic_output` (a
    hidden temporary in the same folder, renamed over ``output`` only once complete, removed on any
    failure or interrupt). Returns the file's size in bytes."""
    from PIL import Image

    with atomic_output(output, extension=".png") as temporary:
        Image.fromarray(np.ascontiguousarray(image, np.uint8)).save(temporary, format="PNG", optimize=True)
    return os.path.getsize(output)


# ---------------------------------------------------------------------------------------------- scene


def _world(points_skel: np.ndarray, skel_to_world: np.ndarray) -> np.ndarray:
    """(n, 3) skeleton-space points -> world, with a (4, 4) row-vector matrix (USD's convention)."""
    points = np.asarray(points_skel, np.float64).reshape(-1, 3)
    return points @ skel_to_world[:3, :3] + skel_to_world[3, :3]


def _skel_to_world(source, rig, time: float) -> np.ndarray:
    from pxr import Usd, UsdGeom

    prim = source.stage.GetPrimAtPath(rig.skeleton.path)
    return np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode(time)), np.float64)


@dataclass
class _PosedScene:
    """Every skinned mesh of a stage with one deformer per method, posed frame by frame into one world
    space triangle soup (the meshes' vertices concatenated, triangles offset to match)."""

    source: object
    methods: tuple[str, ...]
    items: list = field(default_factory=list)
    """(rig index, rig, mesh, {method: deformer})."""
    triangles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int64))

    @classmethod
    def build(cls, source, methods, *, settings, bind_mode, device) -> _PosedScene:
        from warpdeform.deform import make_deformer, mesh_binding

        scene = cls(source, tuple(methods))
        triangles, offset = [], 0
        for r, rig in enumerate(source.rigs):
            for mesh in rig.meshes:
                # As compare: one binding per mesh shared by the attach deformer; lbs / dqs use the weights.
                binding = mesh_binding(mesh, rig.skeleton, bind_mode, device=device)[0] if "attach" in methods else None
                deformers = {m: make_deformer(m, rig.skeleton, mesh, binding=binding, settings=settings, device=device)
                             for m in methods}
                scene.items.append((r, rig, mesh, deformers))
                triangles.append(np.asarray(mesh.triangles(), np.int64).reshape(-1, 3) + offset)
                offset += mesh.point_count
        scene.triangles = np.concatenate(triangles) if triangles else np.zeros((0, 3), np.int64)
        return scene

    def pose(self, time: float) -> dict[str, np.ndarray]:
        """method -> (vertex_count, 3) float64 world positions of every mesh at ``time``."""
        out = {m: [] for m in self.methods}
        rig_state = {}
        for r, rig, _mesh, deformers in self.items:
            if r not in rig_state:
                rig_state[r] = (self.source.joint_transforms(r, time), self.source.joint_controls(r, time),
                                _skel_to_world(self.source, rig, time))
            pose, controls, to_world = rig_state[r]
            for method, deformer in deformers.items():
                deformer.deform(pose, None, controls)
                out[method].append(_world(deformer.download(), to_world))
        return {m: (np.concatenate(v) if v else np.zeros((0, 3))) for m, v in out.items()}


# ---------------------------------------------------------------------------------------------- sheet


def _frame_label(time: float) -> str:
    return f"t = {time:g}"


def run_sheet(args_or_params, *, report: dict | None = None) -> dict:
    """Render the comparison sheet of a ``compare`` request and write it.

    Args:
        args_or_params: ``compare``'s parsed arguments (with :func:`add_sheet_args`' options) or a
            :class:`SheetParams`.
        report: :func:`warpdeform.jobs.compare`'s report of the same input, frames, methods, settings
            and binding, for the tables; None computes it.

    Returns:
        ``{"output", "bytes", "size": [width, height], "frames": [time, ...], "differences": [max
        vertex distance between methods at each shown frame, scene units], "cell_boxes": [[x0, y0, x1,
        y1] per column] per row (pixels), "seconds"}``.

    Raises:
        InputError: bad options or input (nothing is written).
    """
    from warpdeform.jobs.common import start_job
    from warpdeform.jobs.compare import compare
    from warpdeform.jobs.times import DEFAULT_MAX_SAMPLES, job_times
    from warpdeform.pictures import frame_camera, render_image
    from warpdeform.pictures.sheet import choose_frames, compose_sheet, frame_differences, method_table

    started = _time.perf_counter()
    params = args_or_params if isinstance(args_or_params, SheetParams) else sheet_params(args_or_params)
    if params is None:
        raise InputError("run_sheet: no --sheet OUT.png given")
    max_samples = params.max_samples or DEFAULT_MAX_SAMPLES
    if report is None:
        report = compare(params.input, frames=params.frames, methods=params.methods, device=params.device,
                         settings=params.settings, bind_mode=params.bind_mode, max_samples=max_samples)
    job = start_job(params.input, device=params.device)
    source = job.source
    times, _frame_range, _estimate = job_times(source, params.frames, max_samples, writes=False)
    scene = _PosedScene.build(source, params.methods, settings=params.settings, bind_mode=params.bind_mode,
                              device=job.device)
    # One pass over the range: the per-frame difference between methods and the world bounds of every
    # method at every frame, so the camera frames the whole animation and stays fixed.
    differences = np.zeros(len(times))
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    shown = list(params.sheet_times) if params.sheet_times is not None else None
    for i, t in enumerate(times):
        posed = scene.pose(t)
        differences[i] = frame_differences({m: p[None] for m, p in posed.items()})[0]
        for p in posed.values():
            if len(p):
                low, high = np.minimum(low, p.min(axis=0)), np.maximum(high, p.max(axis=0))
    if shown is None:
        chosen = choose_frames(differences, params.rows)
        shown = [times[i] for i in chosen]
    cells, shown_differences = [], []
    posed_shown = []
    for t in shown:
        posed = scene.pose(t)
        posed_shown.append(posed)
        shown_differences.append(float(frame_differences({m: p[None] for m, p in posed.items()})[0]))
        for p in posed.values():  # a --sheet-frames frame may lie outside the compared range
            if len(p):
                low, high = np.minimum(low, p.min(axis=0)), np.maximum(high, p.max(axis=0))
    if not np.all(np.isfinite(low)):
        raise InputError(f"{params.input}: no skinned mesh has points to render")
    up_axis = source.info.up_axis if source.info.up_axis in ("Y", "Z") else "Y"
    camera = frame_camera(np.stack([low, high]), params.cell, up_axis=up_axis)
    for posed in posed_shown:
        cells.append([render_image(posed[m], scene.triangles, size=params.cell, camera=camera, up_axis=up_axis)
                      for m in params.methods])
    name = os.path.basename(params.input)
    subtitle = ("frames " + ", ".join(f"{t:g}" for t in shown)
                + (" (where the methods differ most" if params.sheet_times is None else " (chosen")
                + f"; metrics over {report['sample_count']} samples, frames {report['frame_range'][0]:g}-"
                f"{report['frame_range'][1]:g})")
    sheet = compose_sheet(cells, title=f"{name}: {' / '.join(params.methods)}", subtitle=subtitle,
                          column_titles=list(params.methods), row_titles=[_frame_label(t) for t in shown],
                          tables=[method_table(report, m) for m in params.methods])
    size = write_png(sheet.image, params.output)
    return {"output": params.output, "bytes": size, "size": [sheet.layout.width, sheet.layout.height],
            "frames": [float(t) for t in shown], "differences": shown_differences,
            "cell_boxes": [[list(sheet.layout.cell_box(r, c)) for c in range(len(params.methods))]
                           for r in range(len(shown))],
            "seconds": _time.perf_counter() - started}


# ---------------------------------------------------------------------------------------------- binding


def _short_bone_name(name: str) -> str:
    """``a/b -> a/b/c`` as ``b -> c``: joint paths are long, the last names tell the bones apart."""
    return " -> ".join(part.strip().rsplit("/", 1)[-1] for part in name.split("->"))


def run_binding_picture(input_path: str, output_path: str, *, mode: str | None = None, device: str | None = None,
                        size: tuple[int, int] = DEFAULT_PICTURE_SIZE, force: bool = False,
                        checked: bool = False) -> dict:
    """Render the binding of every skinned mesh of ``input_path`` at rest, coloured by bone
    (``bone_palette``), with adjacency-violation edges red and gap edges yellow (thick lines, their
    vertices coloured too) and a legend with the counts; write it to ``output_path`` (PNG).

    Args:
        input_path: a USD file; after ``bind``, the binding layer it wrote (so the picture shows the
            stored binding).
        output_path: the ``.png`` to write.
        mode: None: each mesh's stored binding, else a default bind (as ``bake``); a mode binds afresh.
        device: Warp device.
        size: (width, height) pixels.
        force: replace an existing picture.
        checked: ``output_path`` was already validated (:func:`binding_picture_path`); skip the
            exists check, which would now see nothing new.

    Returns:
        ``{"output", "bytes", "size", "meshes": [{"path", "violation_edges", "violation_vertices",
        "gap_edges", "gap_vertices"}], "seconds"}``.

    Raises:
        InputError: bad input or picture path (nothing is written).
    """
    from warpdeform.binding.report import GAP_RATIO
    from warpdeform.deform import mesh_binding
    from warpdeform.jobs.common import start_job
    from warpdeform.pictures import bone_palette, frame_camera, render_image
    from warpdeform.pictures.binding import (
        BindingMarks,
        binding_colors,
        binding_marks,
        draw_marks,
        legend_lines,
    )

    started = _time.perf_counter()
    output = os.path.abspath(output_path) if checked else check_picture_path(output_path, force=force, option="--picture")
    job = start_job(input_path, device=device)
    source = job.source
    rest_time = source.info.start_time_code if source.info.has_time_range else 0.0
    points, triangles, colors, bones = [], [], [], []
    violation_edges, gap_edges, meshes = [], [], []
    offset = 0
    per_bone: dict[str, list] = {}
    for rig in source.rigs:
        to_world = _skel_to_world(source, rig, rest_time)
        for mesh in rig.meshes:
            binding, _source = mesh_binding(mesh, rig.skeleton, mode, device=job.device)
            marks = binding_marks(binding, mesh.points_skel, mesh.triangles(), device=job.device)
            palette = bone_palette(binding.bones.bone_count)
            points.append(_world(mesh.points_skel, to_world))
            triangles.append(np.asarray(mesh.triangles(), np.int64).reshape(-1, 3) + offset)
            colors.append(binding_colors(binding.vertex_bone, palette, marks))
            violation_edges.append(marks.violation_edges + offset)
            gap_edges.append(marks.gap_edges + offset)
            candidates = np.nonzero(np.asarray(binding.bones.bone_candidate) != 0)[0]
            heads = _world(binding.bones.bone_head[candidates], to_world)
            tails = _world(binding.bones.bone_tail[candidates], to_world)
            bones.append(np.stack([heads, tails], axis=1))
            counts = np.bincount(np.asarray(binding.vertex_bone)[np.asarray(binding.vertex_bone) >= 0],
                                 minlength=binding.bones.bone_count)
            for b in np.nonzero(counts)[0]:
                entry = per_bone.setdefault(_short_bone_name(binding.bones.bone_name[b]), [0, palette[b]])
                entry[0] += int(counts[b])
            meshes.append({"path": mesh.path, "violation_edges": len(marks.violation_edges),
                           "violation_vertices": len(marks.violation_vertices),
                           "gap_edges": len(marks.gap_edges), "gap_vertices": len(marks.gap_vertices)})
            offset += mesh.point_count
    if not offset:
        raise InputError(f"{input_path}: no skinned mesh has points to render")
    all_points = np.concatenate(points)
    all_marks = BindingMarks(np.concatenate(violation_edges).astype(np.int32), np.concatenate(gap_edges).astype(np.int32),
                             gap_ratio=float(GAP_RATIO))
    up_axis = source.info.up_axis if source.info.up_axis in ("Y", "Z") else "Y"
    camera = frame_camera(np.stack([all_points.min(axis=0), all_points.max(axis=0)]), size, up_axis=up_axis)
    image = render_image(all_points, np.concatenate(triangles), size=size, camera=camera,
                         point_colors=np.concatenate(colors), bones=np.concatenate(bones), up_axis=up_axis)
    # The legend lists the bones by name with their colours; a rig with many bones lists the first ones
    # that fit the picture's height.
    room = max(0, (size[1] - 16) // 18 - 2)
    entries = [(name, count, color) for name, (count, color) in per_bone.items()]
    legend = legend_lines(all_marks, entries[:room] if len(entries) <= room else entries[:max(room - 1, 0)])
    if len(entries) > room and room:
        legend.append((f"... and {len(entries) - room + 1} more bones", (255, 255, 255)))
    image = draw_marks(image, all_points, all_marks, camera, line_width=max(2, size[1] // 240), legend=legend)
    written = write_png(image, output)
    return {"output": output, "bytes": written, "size": list(size), "meshes": meshes,
            "seconds": _time.perf_counter() - started}
