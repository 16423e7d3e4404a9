"""``sculpt`` (storage half): store a surface displacement made at one time as an edit layer
(SKETCH.md 6.6) in a new layer over INPUT, so ``warpdeform bake`` carries it through every frame.

The data's path: the stage's rig (``warpdeform.jobs.common.start_job``) -> the mesh's deformer posed at
``time`` -> the displacement (mesh space, at that pose) expressed in each vertex's frame
(:func:`warpdeform.sketch.edits.to_local`) -> the mesh's stored edits plus the new one
(:func:`warpdeform.usd.write_surface_edits`) in a layer of ``over``s written atomically. Bad input raises
one-line :class:`~warpdeform.errors.InputError` before any output exists.

Not built here: the stroke half (stroke document -> :func:`warpdeform.sketch.surface.surface_edit` ->
displacement) and the ``warpdeform sculpt`` command; :func:`sculpt_layer` takes the displacement.
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import asdict, dataclass

import numpy as np

from warpdeform import __version__
from warpdeform.deform import make_deformer, mesh_binding
from warpdeform.errors import InputError
from warpdeform.jobs.common import output_beside, start_job
from warpdeform.sketch.edits import SurfaceEditLayer, to_local
from warpdeform.types import Method
from warpdeform.usd import read_mesh_edits, write_surface_edits
from warpdeform.usd.layers import OverLayerWriter

__all__ = ["SculptReport", "default_sculpt_path", "sculpt_layer"]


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
    edit = SurfaceEditLayer(name, roi, offsets, weight=weight)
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
