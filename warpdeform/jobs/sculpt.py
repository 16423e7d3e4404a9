"""``sculpt``: over-sketch a mesh's silhouettes from a stroke document (SKETCH.md 6) and store the edits
as layers (SKETCH.md 6.6) in a new layer over INPUT, so ``warpdeform bake`` carries them through every
frame.

The data's path: stroke document (``warpdeform.sketch.document``, validated first) -> the stage's rig
(``warpdeform.jobs.common.start_job``) -> per operation, in order (:func:`evaluate_document`): a pose
solve, or a surface edit on the mesh as the deformer of ``--method`` and the edits so far show it at the
document's time (G-buffer silhouettes, stroke match, geodesic ROI, ARAP or Laplacian solve) -> each edit's
world displacement expressed in its vertices' frames (:func:`warpdeform.sketch.edits.to_local`) -> one
layer of ``over``s, written atomically: the mesh's stored edits plus the new ones
(:func:`warpdeform.usd.write_surface_edits`) and, when the document also poses, the SkelAnimation's
overs exactly as ``warpdeform pose`` writes them. Bad input raises one-line
:class:`~warpdeform.errors.InputError` before any output exists.

:func:`sculpt_layer` stores a displacement made elsewhere (a NumPy array) the same way.
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import asdict, dataclass, field

import numpy as np

from warpdeform import __version__
from warpdeform.deform import make_deformer, mesh_binding
from warpdeform.errors import InputError
from warpdeform.jobs.common import output_beside, start_job
from warpdeform.sketch.document import SketchDocument, SketchScene, evaluate_document
from warpdeform.sketch.edits import SurfaceEditLayer, to_local
from warpdeform.types import Method
from warpdeform.usd import read_mesh_edits, write_surface_edits
from warpdeform.usd.layers import OverLayerWriter

__all__ = ["SculptDocumentReport", "SculptReport", "default_sculpt_path", "sculpt", "sculpt_layer"]


COARSE_WARNING_PX = 1.0
"""A surface operation whose stroke stays further than this (mean, pixels) from the new silhouette gets a
warning: the mesh has too few vertices under the stroke to take its shape (a 160-vertex cylinder leaves a
3 px bump at 1.7-2.3 px)."""


def default_sculpt_path(input_path: str) -> str:
    """Where ``sculpt`` writes by default: ``<stem>.sculpted.usda`` beside the input (text, small)."""
    return output_beside(input_path, ".sculpted.usda")


@dataclass
class SculptReport:
    """What a sculpt job did; ``asdict`` is a ``--json`` object."""

    input: str
    output: str
    mesh: str
    edit: str
    edits: list[str]
    """Every edit the mesh holds in the output, in order (the new one last)."""
    method: str
    time: float
    roi_size: int
    seconds: float

    def to_json_dict(self) -> dict:
        return asdict(self)


def sculpt_layer(
    input_path: str,
    displacement: np.ndarray,
    output_path: str | None = None,
    *,
    name: str,
    time: float,
    mesh: str | None = None,
    method: Method | str = Method.ATTACH,
    weight: float = 1.0,
    device: str | None = None,
    force: bool = False,
) -> SculptReport:
    """Store ``displacement`` of one mesh, made on its deformed points at ``time``, as edit ``name``.

    Args:
        input_path: a USD file with a skinned Mesh (never modified).
        displacement: (point_count, 3) offsets of the deformed points at ``time``, the mesh's own space
            (scene units); the edit's ROI is the vertices with a non-zero offset.
        output_path: ``.usda``/``.usdc``/``.usd`` layer to create; default ``<stem>.sculpted.usda``.
        name: the edit's name (an identifier, not already stored on the mesh).
        time: the time code the displacement was made at.
        mesh: the Mesh prim path; None = the stage's only skinned mesh.
        method: the deformer whose frames store the edit (``attach``, ``lbs``, ``dqs``); bake the
            result with the same method.
        weight: the edit's constant layer weight.
        device: Warp device; None is Warp's default.
        force: replace an existing output.

    Raises:
        InputError: bad input, mesh, name or displacement; nothing is written.
    """
    started = _time.perf_counter()
    method = Method.parse(method, "--method").value
    job = start_job(input_path, device=device,
                    output_path=output_path or default_sculpt_path(input_path), force=force)
    source, output = job.source, job.output
    found = [(r, m, rig, item) for r, rig in enumerate(source.rigs) for m, item in enumerate(rig.meshes)
             if mesh is None or item.path == mesh]
    if len(found) != 1:
        raise InputError(f"{source.path}: no skinned mesh {mesh}" if mesh is not None else
                         f"{source.path}: {len(found)} skinned meshes; name one with mesh=")
    r, m, rig, skinned = found[0]
    where = f"{source.path}: mesh {skinned.path}"
    displacement = np.asarray(displacement, dtype=np.float64)
    if displacement.shape != (skinned.point_count, 3) or not np.all(np.isfinite(displacement)):
        raise InputError(f"{where}: displacement must be finite with shape ({skinned.point_count}, 3), "
                         f"got {displacement.shape}")
    existing = read_mesh_edits(source, skinned)
    if name in [edit.name for edit in existing]:
        raise InputError(f"{where}: already holds an edit named '{name}'")
    binding = mesh_binding(skinned, rig.skeleton, device=job.device)[0] if method == "attach" else None
    deformer = make_deformer(method, rig.skeleton, skinned, binding=binding, device=job.device)
    roi = np.flatnonzero(np.any(displacement != 0.0, axis=1)).astype(np.int32)
    offsets = to_local(deformer, source.joint_transforms(r, time), roi, displacement[roi],
                       skel_to_mesh=source.skel_to_mesh(r, m, time), controls=source.joint_controls(r, time))
    edit = SurfaceEditLayer(name, roi, offsets, weight=weight, method=method)
    edit.check(skinned.point_count, where)
    edits = [*existing, edit]
    info = source.info
    # The input's time range, so a bake of the output without --frames covers the same frames.
    writer = OverLayerWriter(output, input_path, info, (info.start_time_code, info.end_time_code) if info.has_time_range else None,
                             custom_data={"warpdeform": {"version": __version__, "sculpt_method": method}})
    try:
        write_surface_edits(writer.layer, skinned.path, edits)
        writer.commit()
    except BaseException:
        writer.abort()
        raise
    return SculptReport(input=os.path.abspath(input_path), output=output, mesh=skinned.path, edit=name,
                        edits=[e.name for e in edits], method=method, time=float(time), roi_size=len(roi),
                        seconds=_time.perf_counter() - started)


@dataclass
class SculptDocumentReport:
    """What :func:`sculpt` did; :meth:`to_json_dict` is the CLI's ``--json`` object."""

    input: str
    output: str
    strokes: str
    mesh: str
    method: str
    time: float
    device: str
    mode: str
    """How the document's pose operations were written (``key`` / ``additive``; unused without any)."""
    operations: list[dict] = field(default_factory=list)
    """Per operation, in order. Surface: ``id``, ``type``, ``edit`` (the layer's name),
    ``distance_px_before``, ``distance_px_after`` / ``max_px_after`` (mean / largest distance from the
    stroke to the nearest silhouette pixel, before and after, as a bake shows it), ``match_distance_px``
    (the matched part's distance, the match's measure), ``roi_size``, ``handles``, ``anchors``, ``radius``, ``solver``, ``iterations``,
    ``seconds_factor``, ``seconds``. Pose: as ``warpdeform pose --json`` reports them."""
    edits: list[str] = field(default_factory=list)
    """Every edit the mesh holds in the output, in order (the new ones last)."""
    seconds: float = 0.0
    seconds_save: float = 0.0
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> str:
        surface = [op for op in self.operations if op["type"] == "surface"]
        poses = len(self.operations) - len(surface)
        after = [op["distance_px_after"] for op in surface if op["distance_px_after"] is not None]
        distance = f", stroke to silhouette {max(after):.2f} px mean (worst edit)" if after else ""
        posed = f" and {poses} pose operation{'s' if poses != 1 else ''}" if poses else ""
        return (f"sculpted {len(surface)} edit{'s' if len(surface) != 1 else ''}{posed} on {self.mesh} at time "
                f"{self.time:g} ({self.method}){distance}, in {self.seconds:.2f} s -> {self.output}")

    def to_json_dict(self) -> dict:
        return asdict(self)


def sculpt(
    input_path: str,
    strokes_path: str,
    output_path: str | None = None,
    *,
    time: float | None = None,
    method: Method | str = Method.ATTACH,
    mode: str | None = None,
    device: str | None = None,
    force: bool = False,
) -> SculptDocumentReport:
    """Evaluate the stroke document ``strokes_path`` (pose and surface operations, in order) on
    ``input_path`` and write its edits (and pose) as a new layer.

    Args:
        input_path: a UsdSkel file (never modified).
        strokes_path: the stroke document (JSON, SKETCH.md 7.1) with at least one ``surface`` operation.
        output_path: ``.usda``, ``.usdc`` or ``.usd`` layer to create; default ``<stem>.sculpted.usda``.
        time: the time code to sketch at (default: the document's ``time``).
        method: the deformer the strokes were drawn over and whose frames store the edits (``attach``,
            ``lbs``, ``dqs``); bake the result with the same method.
        mode: how pose operations are written (``key`` or ``additive``, see :mod:`warpdeform.jobs.pose`).
        device: Warp device of the deformer and the G-buffer.
        force: replace an existing output.

    Raises:
        InputError: bad document, stage, camera, mesh, method or output; a stroke that matches no
            silhouette; an edit name the mesh already holds. Nothing is written.
    """
    from warpdeform.jobs.pose import (
        PoseLayerWriter,
        operation_record,
        resolve_mode,
        solved_joints,
        write_animation,
    )

    started = _time.perf_counter()
    document = SketchDocument.load(strokes_path)
    label = document.label
    if not document.has_surface_operations:
        raise InputError(f"{label}: has no 'surface' operation to sculpt (warpdeform pose writes pose-only documents)")
    method = Method.parse(method, "--method").value
    mode = resolve_mode(document, mode)
    if time is not None and not np.isfinite(time):
        raise InputError(f"--time {time}: expected a finite time code")
    job = start_job(input_path, device=device, output_path=output_path or default_sculpt_path(input_path), force=force)
    source, output = job.source, job.output
    for name, check in (("skeleton", lambda: source.rig_index(document.skeleton)),
                        ("mesh", lambda: document.mesh is None or source.mesh_index(document.skeleton, document.mesh))):
        try:
            check()
        except InputError as error:
            raise InputError(f"{label}: {name}: {error}") from None
    scene = SketchScene(source, skeleton=document.skeleton, mesh=document.mesh, device=job.device, method=method)
    sketch_time = document.time if time is None else float(time)
    poses = any(op.kind == "pose" for op in document.operations)
    if poses and scene.rig.animation_path is None:
        raise InputError(f"{label}: skeleton {scene.skeleton.path} has no SkelAnimation (skel:animationSource) "
                         "to carry the document's pose operations")
    _, input_pose, final_pose, results = evaluate_document(document, scene, time=sketch_time, device=job.device)

    report = SculptDocumentReport(input=os.path.abspath(input_path), output=output,
                                  strokes=os.path.abspath(strokes_path), mesh=scene.mesh.path, method=method,
                                  time=sketch_time, device=str(job.device), mode=mode,
                                  warnings=list(source.warnings))
    for r in results:
        if r.kind == "pose":
            report.operations.append(operation_record(r))
            continue
        edit = r.edit
        report.operations.append({
            "id": r.id, "type": "surface", "edit": r.layer.name,
            "distance_px_before": float(r.distance_px_before),
            "distance_px_after": r.distance_px_after, "max_px_after": r.max_px_after,
            "match_distance_px": float(r.match_distance_px),
            "roi_size": len(edit.roi), "handles": len(edit.handles), "anchors": len(edit.anchors),
            "radius": float(edit.radius), "solver": edit.method, "iterations": int(edit.iterations),
            "seconds_factor": float(edit.factor_seconds), "seconds": float(r.seconds),
        })
    for op in report.operations:
        after = op.get("distance_px_after")
        if op["type"] == "surface" and after is not None and after > COARSE_WARNING_PX:
            report.warnings.append(
                f"operation {op['id']}: the new silhouette is still {after:.2f} px (mean) from the stroke, with "
                f"{op['handles']} mesh vertices under it: the mesh is too coarse there to follow the stroke closely")
    edits = scene.edit_layers
    report.edits = [e.name for e in edits]
    info = source.info
    writer = PoseLayerWriter(
        output, input_path, info, (info.start_time_code, info.end_time_code) if info.has_time_range else None,
        custom_data={"warpdeform": {"version": __version__, "command": "sculpt", "sculpt_method": method,
                                    "time": sketch_time, "strokes": os.path.basename(strokes_path)}},
    )
    report.warnings += [f"removed {path}, a temporary left by a run that was killed" for path in writer.removed_stale]
    try:
        if poses:
            solved, moved = solved_joints(results)
            write_animation(writer, scene, input_pose, final_pose, solved, moved, sketch_time, mode, label)
        with writer._writing():
            write_surface_edits(writer.layer, scene.mesh.path, edits)
        save_started = _time.perf_counter()
        writer.commit()
        report.seconds_save = _time.perf_counter() - save_started
    except BaseException:
        writer.abort()
        raise
    report.seconds = _time.perf_counter() - started
    return report
