"""``pose``: solve a stroke document (SKETCH.md 7.1) against a UsdSkel stage and write the pose as a new layer.

The data's path: stroke document (``warpdeform.sketch.document``, validated first) -> the stage's rig
(``warpdeform.jobs.common.start_job``) -> per operation, in order: chain selection through the
G-buffer and the pose solve (``warpdeform.sketch``) -> a layer of ``over``s on the rig's SkelAnimation
(a sublayer of INPUT, written atomically by :class:`~warpdeform.usd.layers.OverLayerWriter`).

What the layer holds, per ``--mode``:

- ``key``: ``rotations`` (and, where a bone was stretched or a root moved, ``translations``) of the SkelAnimation with
  every time sample of the input kept and one sample at the solve's time holding the solved values for
  the solved joints (the input's own interpolated value for every other joint). A stronger layer's time
  samples replace the weaker layer's whole sample map, so the input's samples are copied, never dropped.
  An attribute with only a default value gets the one sample, which then holds at every time.
- ``additive``: the solved offset at the solve's time, ``q_delta = q_new * conj(q_in(T))`` per solved
  joint, is applied on the left of that joint's rotation at *every* authored sample (or the default)
  of the animation, ``q(t) <- q_delta * q(t)``; a stretched joint's translation is scaled by
  ``|t_new| / |t_in(T)|`` at every sample. The rest of the animation plays as before, offset.

``scales`` are never written (SKETCH.md 4.3.4: stretch is a translation of the child joint). Bad input
(document, stage, camera prim, joint names) raises one-line :class:`~warpdeform.errors.InputError`
before any output exists; the input file is only ever opened for reading.

CLI: ``warpdeform pose`` (:mod:`warpdeform.cli` parses the options and calls :func:`pose_layer`).
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import asdict, dataclass, field

import numpy as np

from warpdeform import __version__
from warpdeform.errors import InputError
from warpdeform.jobs.common import output_beside, start_job
from warpdeform.rig.pose import quat_multiply
from warpdeform.sketch.document import OUTPUT_MODES, SketchDocument, SketchScene, evaluate_document
from warpdeform.usd.layers import OverLayerWriter

__all__ = ["PoseLayerWriter", "PoseReport", "default_pose_path", "operation_record", "pose_layer", "resolve_mode",
           "write_animation"]

STRETCH_EPSILON = 1e-9
"""A chain joint whose translation changed by more than this (relative) was stretched (or, as a chain root
with ``move_root``, moved): translations are written only then."""


def default_pose_path(input_path: str) -> str:
    """Where ``pose`` writes by default: ``<stem>.posed.usda`` beside the input (text, small, readable)."""
    return output_beside(input_path, ".posed.usda")


@dataclass
class PoseReport:
    """What a pose job did; :meth:`to_json_dict` is the CLI's ``--json`` object."""

    input: str
    output: str
    strokes: str
    mode: str
    time: float
    device: str
    animation: str = ""
    operations: list[dict] = field(default_factory=list)
    """Per operation: ``id``, ``chain`` (joint paths), ``selection`` (explicit, surface or joints),
    ``residual_px`` {joint path: pixels}, ``joint_px_max``, ``iterations``, ``runtime_ms``."""
    seconds: float = 0.0
    seconds_solve: float = 0.0
    seconds_save: float = 0.0
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> str:
        worst = max((op["joint_px_max"] for op in self.operations), default=0.0)
        count = len(self.operations)
        return (f"posed {count} operation{'s' if count != 1 else ''} at time {self.time:g} ({self.mode}), "
                f"largest joint residual {worst:.3g} px, in {self.seconds:.2f} s -> {self.output}")

    def to_json_dict(self) -> dict:
        return asdict(self)


class PoseLayerWriter(OverLayerWriter):
    """A layer over the input holding a SkelAnimation's ``rotations`` / ``translations`` overs."""

    def write_joint_array(self, prim_path: str, name: str, samples: dict[float, np.ndarray],
                          default: np.ndarray | None) -> None:
        """Author attribute ``name`` (``rotations`` quatf[] or ``translations`` float3[]) of the prim at
        ``prim_path``: ``samples`` {time: (n, 4) or (n, 3) array} and an optional default value."""
        from pxr import Sdf, Vt

        prim = Sdf.CreatePrimInLayer(self.layer, Sdf.Path(prim_path))
        rotations = name == "rotations"
        value_type = Sdf.ValueTypeNames.QuatfArray if rotations else Sdf.ValueTypeNames.Float3Array
        spec = prim.attributes.get(name) or Sdf.AttributeSpec(prim, name, value_type)

        def as_value(array):
            array = np.ascontiguousarray(array, dtype=np.float32)
            return Vt.QuatfArray.FromNumpy(array) if rotations else Vt.Vec3fArray.FromNumpy(array)

        with self._writing():
            if default is not None:
                spec.default = as_value(default)
            nbytes = 0
            for time_code, array in sorted(samples.items()):
                self.layer.SetTimeSample(spec.path, float(time_code), as_value(array))
                nbytes += np.asarray(array).nbytes
            self.note_written(nbytes)


def _animation_values(attr):
    """({time: (n, k) float64}, default (n, k) float64 or None) of an array attribute."""
    samples = {float(t): np.array(attr.Get(t), dtype=np.float64) for t in attr.GetTimeSamples()}
    default = attr.Get() if attr.HasAuthoredValue() else None
    if default is not None and not samples:
        default = np.array(default, dtype=np.float64)
    else:
        default = None
    return samples, default


def _conjugate(quat: np.ndarray) -> np.ndarray:
    return quat * np.array([-1.0, -1.0, -1.0, 1.0])


def pose_layer(
    input_path: str,
    strokes_path: str,
    output_path: str | None = None,
    *,
    time: float | None = None,
    mode: str | None = None,
    device: str | None = None,
    force: bool = False,
) -> PoseReport:
    """Solve the stroke document ``strokes_path`` on ``input_path`` and write the pose layer.

    Args:
        input_path: a UsdSkel file (never modified).
        strokes_path: the stroke document (JSON, SKETCH.md 7.1).
        output_path: ``.usda``, ``.usdc`` or ``.usd`` layer to create; default ``<stem>.posed.usda``
            beside the input.
        time: the time code to solve and key at (default: the document's ``time``).
        mode: ``key`` or ``additive`` (module docstring); default the operations' ``options.output``.
        device: Warp device of the deformer and the G-buffer (``cpu``, ``cuda:0``).
        force: replace an existing output.

    Raises:
        InputError: bad document, stage, camera, joint or output; nothing is written.
    """
    started = _time.perf_counter()
    document = SketchDocument.load(strokes_path)
    surface = [i for i, op in enumerate(document.operations) if op.kind == "surface"]
    if surface:
        raise InputError(f"{document.label}: operations[{surface[0]}] is a 'surface' operation; warpdeform sculpt "
                         "writes documents with surface operations (their edits and the pose)")
    mode = resolve_mode(document, mode)
    if time is not None and not np.isfinite(time):
        raise InputError(f"--time {time}: expected a finite time code")
    job = start_job(input_path, device=device, output_path=output_path or default_pose_path(input_path), force=force)
    source, warp_device, output = job.source, job.device, job.output
    label = document.label
    for name, check in (("skeleton", lambda: source.rig_index(document.skeleton)),
                        ("mesh", lambda: document.mesh is None or source.mesh_index(document.skeleton, document.mesh))):
        try:
            check()
        except InputError as error:
            raise InputError(f"{label}: {name}: {error}") from None
    scene = SketchScene(source, skeleton=document.skeleton, mesh=document.mesh, device=warp_device)
    solve_time = document.time if time is None else float(time)
    if scene.rig.animation_path is None:
        raise InputError(f"{label}: skeleton {scene.skeleton.path} has no SkelAnimation (skel:animationSource) "
                         "to carry the pose; bind one first")
    _, input_pose, final_pose, results = evaluate_document(document, scene, time=solve_time, device=warp_device)
    solve_seconds = _time.perf_counter() - started

    report = PoseReport(input=os.path.abspath(input_path), output=output, strokes=os.path.abspath(strokes_path),
                        mode=mode, time=solve_time, device=str(warp_device), animation=scene.rig.animation_path,
                        seconds_solve=solve_seconds, warnings=list(source.warnings))
    if document.stage is not None and os.path.basename(document.stage) != os.path.basename(input_path):
        report.warnings.append(f"{label} was drawn on stage {document.stage!r}; solved on {input_path} (INPUT wins)")
    solved, moved = solved_joints(results)
    report.operations = [operation_record(r) for r in results]

    info = source.info
    writer = PoseLayerWriter(
        output, input_path, info, (info.start_time_code, info.end_time_code) if info.has_time_range else None,
        custom_data={"warpdeform": {"version": __version__, "command": "pose", "mode": mode, "time": solve_time,
                                    "strokes": os.path.basename(strokes_path)}},
    )
    report.warnings += [f"removed {path}, a temporary left by a run that was killed" for path in writer.removed_stale]
    try:
        write_animation(writer, scene, input_pose, final_pose, solved, moved, solve_time, mode, label)
        save_started = _time.perf_counter()
        writer.commit()
        report.seconds_save = _time.perf_counter() - save_started
    except BaseException:
        writer.abort()
        raise
    report.seconds = _time.perf_counter() - started
    return report


def solved_joints(results) -> tuple[list[int], list[int]]:
    """The joints whose rotations the pose results set, and those whose translations may have changed
    (stretch, ``move_root``); surface results are skipped."""
    poses = [r for r in results if r.kind == "pose"]
    solved = sorted({int(j) for r in poses for j in r.result.chain[:-1]})
    moved = sorted({int(j) for r in poses for j in r.result.chain})
    return solved, moved


def operation_record(r) -> dict:
    """One pose operation's entry of a ``--json`` report."""
    metrics = r.result.metrics
    return {
        "id": r.id,
        "type": "pose",
        "chain": list(r.result.chain_names),
        "selection": r.selection.mode,
        "selection_fallback": r.selection.fallback,
        "residual_px": r.result.residuals_by_joint(),
        "joint_px_max": metrics["joint_px_max"],
        "stretch": {name: float(s) for name, s in zip(r.result.chain_names, r.result.stretch, strict=True)},
        "iterations": metrics["iterations"],
        "runtime_ms": metrics["runtime_ms"],
        "seconds": r.seconds,
    }


def resolve_mode(document: SketchDocument, mode: str | None) -> str:
    if mode is not None:
        if mode not in OUTPUT_MODES:
            raise InputError(f"--mode {mode!r}: choose one of {', '.join(OUTPUT_MODES)}")
        return mode
    modes = {op.output for op in document.operations if op.kind == "pose"} or {"key"}
    if len(modes) > 1:
        raise InputError(f"{document.label}: operations disagree on options.output ({', '.join(sorted(modes))}); "
                         "pass --mode")
    return modes.pop()


def write_animation(writer: PoseLayerWriter, scene: SketchScene, input_pose, final_pose, solved: list[int],
                     moved: list[int], time_code: float, mode: str, label: str) -> None:
    """Author the SkelAnimation overs of the solved joints (module docstring)."""
    from pxr import UsdSkel

    anim_path = scene.rig.animation_path
    animation = UsdSkel.Animation(scene.stage.GetPrimAtPath(anim_path))
    tokens = [str(t) for t in (animation.GetJointsAttr().Get() or [])]
    position = {name: i for i, name in enumerate(tokens)}
    for j in sorted(set(solved) | set(moved)):
        if scene.joint_names[j] not in position:
            raise InputError(f"{label}: joint {scene.joint_names[j]!r} is not animated by {anim_path} "
                             "(not in its joints); the pose cannot be written there")
    rotation_attr, translation_attr = animation.GetRotationsAttr(), animation.GetTranslationsAttr()
    rotation_value, translation_value = rotation_attr.Get(time_code), translation_attr.Get(time_code)
    if rotation_value is None or translation_value is None:
        raise InputError(f"{label}: {anim_path}: rotations and translations must be authored to carry the pose")
    rotation_at_t = np.array(rotation_value, dtype=np.float64).reshape(-1, 4)
    translation_at_t = np.array(translation_value, dtype=np.float64).reshape(-1, 3)
    if len(rotation_at_t) != len(tokens) or len(translation_at_t) != len(tokens):
        raise InputError(f"{label}: {anim_path}: rotations and translations need one value per joint at time "
                         f"{time_code:g}")
    stretched = [j for j in moved
                 if np.linalg.norm(final_pose.translations[j] - input_pose.translations[j])
                 > STRETCH_EPSILON * max(np.linalg.norm(input_pose.translations[j]), 1e-300)]

    rot_samples, rot_default = _animation_values(rotation_attr)
    new_rotation = rotation_at_t.copy()
    for j in solved:
        new_rotation[position[scene.joint_names[j]]] = final_pose.rotations[j]
    if mode == "key":
        rot_samples[float(time_code)] = new_rotation
    else:
        delta = {position[scene.joint_names[j]]: quat_multiply(final_pose.rotations[j][None],
                                                               _conjugate(rotation_at_t[position[scene.joint_names[j]]])[None])[0]
                 for j in solved}
        rot_samples, rot_default = _offset_rotations(rot_samples, rot_default, delta)
    writer.write_joint_array(anim_path, "rotations", rot_samples, rot_default)

    if stretched:
        tr_samples, tr_default = _animation_values(translation_attr)
        if mode == "key":
            new_translation = translation_at_t.copy()
            for j in stretched:
                new_translation[position[scene.joint_names[j]]] = final_pose.translations[j]
            tr_samples[float(time_code)] = new_translation
        else:
            factor = {position[scene.joint_names[j]]: np.linalg.norm(final_pose.translations[j])
                      / np.linalg.norm(input_pose.translations[j]) for j in stretched}
            tr_samples = {t: _scaled(v, factor) for t, v in tr_samples.items()}
            tr_default = None if tr_default is None else _scaled(tr_default, factor)
        writer.write_joint_array(anim_path, "translations", tr_samples, tr_default)


def _offset_rotations(samples: dict, default, delta: dict[int, np.ndarray]):
    def apply(values):
        values = np.array(values, dtype=np.float64).reshape(-1, 4)
        for index, q in delta.items():
            values[index] = quat_multiply(q[None], values[index][None])[0]
        return values

    return {t: apply(v) for t, v in samples.items()}, (None if default is None else apply(default))


def _scaled(values, factor: dict[int, float]) -> np.ndarray:
    values = np.array(values, dtype=np.float64).reshape(-1, 3)
    for index, f in factor.items():
        values[index] = values[index] * f
    return values


# ---------------------------------------------------------------------------------------------- CLI
