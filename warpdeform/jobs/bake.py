"""``bake``: deform every skinned mesh of a UsdSkel stage over a frame range into a new USD layer.

The data's path: USD stage -> rigs (``warpdeform.usd``) -> each mesh's binding, and one deformer per group
of meshes that deform alike (``warpdeform.deform``; :data:`GROUP_MESHES`) -> per-frame points, normals,
extent of every mesh -> a layer of ``over``s beside the output
(``warpdeform.usd``), renamed into place only when complete. Bad input raises
:class:`~warpdeform.errors.InputError` before anything is written; the input file is only ever opened
for reading.
"""

from __future__ import annotations

import functools
import itertools
import os
import queue
import threading
import time as _time
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from warpdeform import __version__
from warpdeform.deform import (
    Deformer,
    MeshGeometry,
    SeamRelaxation,
    group_key,
    make_deformer,
    mesh_binding,
    normal_indices,
)
from warpdeform.deform.seams import check_seam_relax
from warpdeform.errors import InputError
from warpdeform.jobs.common import default_output_path, progress_bar, start_job
from warpdeform.jobs.times import DEFAULT_MAX_SAMPLES, check_clip_frames, job_times, parse_size, plan_output
from warpdeform.sketch.edits import SurfaceEdits
from warpdeform.types import AttachmentSettings, BindMode, Choice, JointControls, Method
from warpdeform.usd import BakeLayerWriter, read_mesh_edits
from warpdeform.usd.clips import ClipBakeWriter, ClipFileWriter, clip_folder, remove_replaced_clips
from warpdeform.usd.layers import vec3f_array

__all__ = ["BakeReport", "bake"]


@dataclass
class BakeReport:
    """What a bake did; ``asdict(report)`` is the CLI's ``--json`` object."""

    input: str
    output: str
    method: str
    device: str
    meshes: list[dict] = field(default_factory=list)
    """Per baked mesh: ``path``, ``points``, ``normals`` (attribute or None), ``binding`` (``stored``, the
    bind mode used, or None for lbs/dqs) and, for a mesh with stored surface edits only, ``edits`` (their
    names, in the order applied)."""
    frame_range: tuple[float, float] = (0.0, 0.0)
    sample_count: int = 0
    """Time codes written per mesh (frames plus animation keys inside the range)."""
    point_count: int = 0
    seconds: float = 0.0
    seconds_setup: float = 0.0
    """Reading the stage, binding and allocating device buffers."""
    seconds_frames: float = 0.0
    """Deforming, normals, extents and authoring the samples."""
    seconds_save: float = 0.0
    output_bytes_estimate: int = 0
    """Bytes of points, normals and extents the layer was estimated to hold before the bake (the limit
    check and the layout's choice; USD's deduplication of repeated samples makes the file smaller)."""
    max_memory: int = 0
    """The memory budget in bytes (``max_memory``) the layout was chosen against."""
    clip_frames: int | None = None
    """Time samples per value clip, or None when the output is one layer."""
    clip_count: int = 0
    clip_folder: str | None = None
    """The folder holding the value clips (``<output>.clips``), or None."""
    settings: dict = field(default_factory=dict)
    """Attachment settings used (``attach`` only)."""
    bind_count: int = 0
    """Fresh binds the bake ran (``attach`` without stored bindings): meshes whose bind inputs are equal,
    such as a crowd's references to one asset, share one (``warpdeform.deform.binding_input_key``)."""
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> str:
        meshes = len(self.meshes)
        return (
            f"baked {meshes} mesh{'es' if meshes != 1 else ''}, {self.point_count} points, "
            f"{self.sample_count} time samples ({self.frame_range[0]:g}-{self.frame_range[1]:g}) "
            f"with {self.method} on {self.device} in {self.seconds:.2f} s -> {self.output}"
            + (f" ({self.clip_count} value clip{'s' if self.clip_count != 1 else ''} of {self.clip_frames} "
               f"samples in {self.clip_folder})" if self.clip_frames is not None else "")
        )

    def to_json_dict(self) -> dict:
        data = asdict(self)
        data["frame_range"] = list(self.frame_range)
        return data


def bake(
    input_path: str,
    output_path: str | None = None,
    *,
    frames: str | None = None,
    method: Method | str = Method.ATTACH,
    device: str | None = None,
    force: bool = False,
    progress: bool = False,
    settings: AttachmentSettings | None = None,
    bind_mode: BindMode | str | None = None,
    max_samples: int = DEFAULT_MAX_SAMPLES,
    clip_frames: int | None = None,
    max_memory: int | str | None = None,
    time_codes=None,
    history=(),
    clip_data: dict | None = None,
    seam_relax: bool = False,
) -> BakeReport:
    """Bake the deformation of every skinned mesh of ``input_path`` into a new layer.

    Args:
        input_path: a USD file with at least one SkelRoot and skinned Mesh (never modified).
        output_path: ``.usda``, ``.usdc`` or ``.usd`` file to create; default ``<stem>.baked.usdc``
            beside the input.
        frames: usdrecord-style FRAMESPEC (``1:48x1``); default the stage's start to end time code.
        method: a :class:`~warpdeform.types.Method`: ``attach`` (attachment deformation, default), ``lbs``
            or ``dqs`` (the asset's weights).
        device: Warp device (``cpu``, ``cuda:0``); None is Warp's default device.
        force: replace an existing output.
        progress: show progress bars on stderr (set-up: reading the animation and binding; then frames).
        settings: attachment deformation settings (default :class:`AttachmentSettings`); the skeleton's
            authored ``warpdeform:*`` controls and influences apply on top.
        bind_mode: a :class:`~warpdeform.types.BindMode` for ``attach``. None uses each
            mesh's stored binding (``warpdeform bind``) and binds meshes without one with the default
            mode; a mode binds every mesh afresh with it.
        max_samples: most time samples per mesh (see :mod:`warpdeform.jobs.times`); a longer bake is
            refused with its estimate (samples, points, output bytes) before any work.
        clip_frames: output layout. None: one layer while the estimated output fits ``max_memory``,
            else value clips (:mod:`warpdeform.usd.clips`) of as many samples as fit a quarter of it
            (at most :data:`~warpdeform.jobs.times.CLIP_BYTES`); 0: always one layer; N >= 1: value
            clips of N time samples each, in the folder ``<output>.clips`` beside the output.
        max_memory: the memory budget, bytes or a SIZE (``4G``, ``512M``); None: a quarter of the
            physical memory (:func:`~warpdeform.jobs.times.default_max_memory`).
        time_codes: the increasing time codes to sample instead of ``frames``' (a batch chunk's).
        history: increasing time codes before the first sample whose joints are posed first, without
            deforming: the per-joint state that carries from frame to frame (the twist's unwrapping,
            quaternion hemispheres) then equals a bake that sampled them (a batch chunk replays its shot
            from the start).
        seam_relax: relax every mesh's bone seams after the attachment deformation
            (:class:`~warpdeform.deform.seams.SeamRelaxation`; ``attach`` only). Such a mesh deforms alone
            and a frame at a time, with a host solve per frame.
        clip_data: write OUTPUT as one value clip (:class:`~warpdeform.usd.clips.ClipFileWriter`) with
            this ``customLayerData`` (a batch chunk's fingerprint) instead of a layer over INPUT.

    Raises:
        InputError: bad input or output, bad ``clip_frames`` or ``max_memory``, value clips when one
            sample of output is over the budget, an existing clip folder without ``force``, or over
            ``max_samples``; nothing is written.
        KeyboardInterrupt: stopped (SIGINT, or SIGTERM/SIGHUP under
            :func:`~warpdeform.jobs.signals.terminate_as_interrupt`); the temporary file is removed.
    """
    started = _time.perf_counter()
    method = Method.parse(method, "--method").value
    if seam_relax:
        check_seam_relax(method)
    bind_mode = BindMode.parse(bind_mode, "--bind").value if bind_mode is not None else None
    check_clip_frames(clip_frames)
    budget = parse_size(max_memory) if max_memory is not None else None
    job = start_job(input_path, device=device, output_path=output_path or default_output_path(input_path), force=force)
    source, warp_device, output = job.source, job.device, job.output
    times, frame_range, estimate = job_times(source, frames, max_samples, writes=True)
    if time_codes is not None:
        times = [float(t) for t in time_codes]
        if not times or any(b <= a for a, b in itertools.pairwise(times)):
            raise InputError("time_codes: expected increasing time codes")
        frame_range = (times[0], times[-1])
    history = [float(t) for t in history]
    if any(b <= a for a, b in itertools.pairwise([*history, times[0]])):
        raise InputError("history: expected increasing time codes before the first sample")
    plan = (plan_output(estimate, clip_frames=clip_frames, max_memory=budget) if clip_data is None
            else plan_output(estimate, clip_frames=0, max_memory=budget))
    if plan.clip_frames is not None and os.path.lexists(clip_folder(output)) and not force:
        raise InputError(f"{clip_folder(output)}: the clip folder already exists (use --force to replace it)")
    settings = settings or AttachmentSettings()
    report = BakeReport(
        input=os.path.abspath(input_path),
        output=output,
        method=method,
        device=str(warp_device),
        frame_range=frame_range,
        sample_count=len(times),
        output_bytes_estimate=estimate.output_bytes,
        max_memory=plan.max_memory,
        clip_frames=plan.clip_frames,
        clip_count=plan.clip_count,
        clip_folder=clip_folder(output) if plan.clip_frames is not None else None,
        settings=({**{f.name: _plain(getattr(settings, f.name)) for f in fields(settings)}, "seam_relax": bool(seam_relax)}
                  if method == "attach" else {}),
        warnings=list(source.warnings),
    )
    mesh_count = sum(len(rig.meshes) for rig in source.rigs)
    with progress_bar(progress, len(source.rigs) * len(times) + mesh_count * (len(times) + 1), "bake set-up: animation",
                      "step") as setup_bar:
        joint_samples, control_samples, to_mesh_samples = _read_animation(source, times, setup_bar)
        setup_bar.set_description("bake set-up: binding" if method == "attach" else "bake set-up: meshes")
        jobs = []  # per mesh, in the stage's order: (rig index, mesh index, mesh)
        groups: list[_MeshGroup] = []
        grouped: dict[tuple, list] = {}  # group key -> the (job, binding) of its meshes
        fresh_bindings: dict[bytes, object] = {}  # meshes that bind alike (a crowd's copies of one asset) bind once
        block = block_frame_count([mesh for rig in source.rigs for mesh in rig.meshes], len(times))
        for r, rig in enumerate(source.rigs):
            for m, mesh in enumerate(rig.meshes):
                binding, binding_source = (mesh_binding(mesh, rig.skeleton, bind_mode, device=warp_device,
                                                        shared=fresh_bindings)
                                           if method == "attach" else (None, None))
                # Stored surface edits (SKETCH.md 6.6), checked here, before any output exists. A mesh with
                # edits or seam relaxation deforms alone and a frame at a time (both act on one frame's points).
                layers = read_mesh_edits(source, mesh)
                job = len(jobs)
                jobs.append((r, m, mesh))
                if layers or seam_relax:
                    deformer = make_deformer(method, rig.skeleton, mesh, binding=binding, settings=settings,
                                             device=warp_device)
                    edits = SurfaceEdits(deformer, layers, where=f"{source.path}: mesh {mesh.path}") if layers else None
                    relax = SeamRelaxation(deformer, mesh.triangles()) if seam_relax else None
                    groups.append(_MeshGroup([job], [r], [m], deformer,
                                             MeshGeometry(mesh, warp_device, with_normals=mesh.normals is not None),
                                             edits, relax))
                else:
                    key = group_key(method, mesh) if GROUP_MESHES else (job,)
                    grouped.setdefault(key, []).append((job, binding))
                report.warnings += [f"mesh {mesh.path}: edit '{layer.name}' was made in {layer.method} frames; "
                                    f"baked in {method} frames (bake with --method {layer.method} to keep its shape)"
                                    for layer in layers if layer.method not in (None, method)]
                report.meshes.append({
                    "path": mesh.path,
                    "points": mesh.point_count,
                    "normals": mesh.normals.attribute if mesh.normals is not None else None,
                    "binding": binding_source,
                    **({"edits": [layer.name for layer in layers]} if layers else {}),
                })
                report.point_count += mesh.point_count
                setup_bar.update(1)
        report.bind_count = len(fresh_bindings)
        for members in grouped.values():
            rigs = [jobs[job][0] for job, _ in members]
            meshes = [jobs[job][2] for job, _ in members]
            deformer = make_deformer(method, [source.rigs[r].skeleton for r in rigs], meshes,
                                     binding=[binding for _, binding in members] if method == "attach" else None,
                                     settings=settings, device=warp_device, frames=block)
            geometry = MeshGeometry(meshes, warp_device, with_normals=meshes[0].normals is not None, frames=block)
            groups.append(_MeshGroup([job for job, _ in members], rigs, [jobs[job][1] for job, _ in members], deformer,
                                     geometry))

    layer_data = {"warpdeform": {"version": __version__, "method": method,
                                 **({"settings": _layer_safe(report.settings)} if report.settings else {})}}
    if clip_data is not None:
        writer = ClipFileWriter(output, input_path, source.info, frame_range,
                                custom_data={**layer_data, **clip_data})
    elif plan.clip_frames is None:
        writer = BakeLayerWriter(output, input_path, source.info, frame_range, custom_data=layer_data)
    else:
        writer = ClipBakeWriter(output, input_path, source.info, frame_range, custom_data=layer_data,
                                times=tuple(times), clip_frames=plan.clip_frames)
    report.warnings += [f"removed {path}, a temporary left by a run that was killed" for path in writer.removed_stale]
    try:
        # Each mesh's normals as its geometry computes them: per smoothing group, indexed, or flat.
        indices = {job: group.geometry.normal_indices(k) for group in groups for k, job in enumerate(group.jobs)}
        mesh_slots = [writer.add_mesh(mesh, indices[job]) for job, (_, _, mesh) in enumerate(jobs)]
        root_slots = {
            r: writer.add_root_extent(rig.skel_root_path)
            for r, rig in enumerate(source.rigs)
            if source.root_has_authored_extent(r)
        }
        report.seconds_setup = _time.perf_counter() - started

        frame_started = _time.perf_counter()
        if history:
            _replay_history(source, history, groups)
        with progress_bar(progress, len(times), "bake", "frame") as bar:
            _bake_frames(writer, source, times, jobs, groups, mesh_slots, root_slots, joint_samples, to_mesh_samples,
                         control_samples, bar)
        report.seconds_frames = _time.perf_counter() - frame_started

        save_started = _time.perf_counter()
        writer.commit()
        report.seconds_save = _time.perf_counter() - save_started
    except BaseException:
        writer.abort()
        raise
    if plan.clip_frames is None and force and remove_replaced_clips(output):
        report.warnings.append(f"removed {clip_folder(output)}, the value clips of the output it replaced")
    report.seconds = _time.perf_counter() - started
    return report


GROUP_MESHES = True
"""Deform the meshes of a bake that share a :func:`~warpdeform.deform.group_key` together (issue 14, item
3): one deformer and one geometry over their concatenated vertices, so a block of frames costs the same
few launches, one upload and one download for any number of meshes and characters. Off: a deformer per
mesh (the tests' reference; each mesh's samples are the same bits either way)."""


@dataclass
class _MeshGroup:
    """Meshes deformed together: ``deformer`` and ``geometry`` hold their vertices one after another, in
    the order of ``jobs`` (indices into the bake's meshes), each of rig ``rigs[i]``, its mesh ``meshes[i]``."""

    jobs: list[int]
    rigs: list[int]
    meshes: list[int]
    deformer: Deformer
    geometry: MeshGeometry
    edits: SurfaceEdits | None = None
    """A mesh with stored surface edits: alone in its group, deformed a frame at a time."""
    relax: SeamRelaxation | None = None
    """A mesh baked with seam relaxation: alone in its group, deformed a frame at a time."""


def _group_joints(group: _MeshGroup, joint_samples) -> np.ndarray:
    """The group's pose rows at every time of ``joint_samples`` (per rig, (times, joint_count, 4, 4)):
    each mesh's skeleton's joints, mesh after mesh, (times, group joint_count, 4, 4)."""
    if len(group.rigs) == 1:
        return joint_samples[group.rigs[0]]
    return np.concatenate([joint_samples[r] for r in group.rigs], axis=1)


def _group_controls(group: _MeshGroup, control_samples) -> list:
    """The group's joint controls at every time of ``control_samples`` (per rig, a list of
    :class:`JointControls` or None): each mesh's skeleton's, mesh after mesh (neutral for a rig that
    authors none, whose entries are all None), or None where no rig of the group authors controls."""
    if len(group.rigs) == 1:
        return control_samples[group.rigs[0]]
    if all(control_samples[r][0] is None for r in group.rigs):
        return [None] * len(control_samples[group.rigs[0]])
    neutral = [JointControls.neutral(skeleton.joint_count) for skeleton in group.deformer.skeletons]
    samples = []
    for ti in range(len(control_samples[group.rigs[0]])):
        controls = [control_samples[r][ti] if control_samples[r][ti] is not None else neutral[i]
                    for i, r in enumerate(group.rigs)]
        samples.append(JointControls(**{f.name: np.concatenate([getattr(c, f.name) for c in controls])
                                        for f in fields(JointControls)}))
    return samples


def _replay_history(source, history, groups) -> None:
    """Pose every deformer's joints at the ``history`` times, in order, without deforming a vertex."""
    joint_samples = [source.joint_transform_samples(r, history) for r in range(len(source.rigs))]
    control_samples = [source.joint_control_samples(r, history) for r in range(len(source.rigs))]
    for group in groups:
        joints, controls = _group_joints(group, joint_samples), _group_controls(group, control_samples)
        for ti in range(len(history)):
            group.deformer.advance(joints[ti], controls[ti])


def _read_animation(source, times, bar):
    """Joint transforms, joint controls and skeleton-to-mesh transforms of every rig at every time (read
    and checked before any output exists: NaN/inf animation is bad input). One pass per rig and mesh over
    the times (:meth:`~warpdeform.usd.SkelStage.joint_transform_samples` and its siblings), a transform
    that cannot vary computed once."""
    joint_samples, control_samples, to_mesh_samples = [], [], []
    for r, rig in enumerate(source.rigs):
        joint_samples.append(source.joint_transform_samples(r, times))
        control_samples.append(source.joint_control_samples(r, times))
        bar.update(len(times))
        per_mesh = []
        for m in range(len(rig.meshes)):
            per_mesh.append(source.skel_to_mesh_samples(r, m, times))
            bar.update(len(times))
        to_mesh_samples.append(per_mesh)
    return joint_samples, control_samples, to_mesh_samples


AUTHOR_IN_THREAD = False
"""Author each frame's samples (and the save steps and clips) on a writer thread while the next frame is
computed. Off: on the 2-core CPU it measured 0.88x (CesiumMan) and 0.96x (250 k-point arm) of authoring
inline (bench/RESULTS.md, issue 14), because a crate Save and most USD authoring hold the GIL (a Python
thread runs at about 10 % of its speed during a Save) and the CPU kernels already use both cores; kept,
tested bit-identical, for a device whose kernels leave the host cores free."""

_AUTHOR_QUEUE_FRAMES = 4
"""Frames computed ahead of the writer thread at most (their samples wait in the queue as Vt arrays)."""


class _WriterThread:
    """Runs the frames' authoring calls in order on one thread. An error there is raised in the caller at
    its next :meth:`submit` or at :meth:`finish`; :meth:`stop` (on any error or signal in the caller)
    drops what is queued and waits for the call in progress, so the writer can then be aborted safely."""

    def __init__(self):
        self._queue: queue.Queue = queue.Queue(maxsize=_AUTHOR_QUEUE_FRAMES)
        self._error: BaseException | None = None
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="warpdeform-author", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            call = self._queue.get()
            if call is None:
                return
            if self._error is not None or self._stopping:
                continue
            try:
                call()
            except BaseException as error:  # handed to the caller
                self._error = error

    def _raise(self) -> None:
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def submit(self, call) -> None:
        self._raise()
        self._queue.put(call)

    def finish(self) -> None:
        self._queue.put(None)
        self._thread.join()
        self._raise()

    def stop(self) -> None:
        self._stopping = True
        while True:
            try:
                self._queue.put(None, timeout=0.05)
                break
            except queue.Full:
                continue
        self._thread.join()


BLOCK_BYTES = 128 << 20
"""Bytes of points and normals (all meshes) one block of frames holds at most: frames are deformed in
blocks (``Deformer.deform_block``, one set of launches and one download per block) of as many frames as
fit, at most :data:`MAX_BLOCK_FRAMES`."""

MAX_BLOCK_FRAMES = 64


def frame_normal_count(mesh) -> int:
    """Normal vectors one frame of ``mesh`` holds: its smoothing groups where its normals are written
    indexed (:func:`~warpdeform.deform.normal_indices`), else one per authored element (per point where they
    are recomputed as vertex normals), none without normals."""
    if mesh.normals is None:
        return 0
    indices = normal_indices(mesh)
    if indices is not None:
        return int(indices.max()) + 1 if len(indices) else 0
    return len(mesh.normals.rest_normals) or mesh.point_count


def block_frame_count(meshes, sample_count: int) -> int:
    """Frames per block for a bake of ``meshes`` (:class:`~warpdeform.types.SkinnedMesh`) over
    ``sample_count`` samples (see :data:`BLOCK_BYTES`)."""
    frame_bytes = sum(12 * (mesh.point_count + frame_normal_count(mesh)) for mesh in meshes)
    return int(max(1, min(MAX_BLOCK_FRAMES, sample_count, BLOCK_BYTES // max(frame_bytes, 1))))


def _bake_frames(writer, source, times, jobs, groups, mesh_slots, root_slots, joint_samples, to_mesh_samples,
                 control_samples, bar) -> None:
    """Deform every mesh at every time, add its surface edits, and author points, normals and extents (the
    SkelRoot's too), the authoring on a writer thread (:data:`AUTHOR_IN_THREAD`). Each group of meshes
    without edits is deformed a block of frames at a time; a mesh with edits a frame at a time (edits
    apply to one frame's points). Samples are authored frame by frame, the meshes in the stage's order."""
    to_root = {(r, m): source.mesh_to_root_samples(r, m, times) for (r, m, _mesh) in jobs if r in root_slots}
    block = max((group.deformer.block_frames for group in groups), default=1)
    # The groups' pose rows and controls at every time, concatenated once.
    poses = [(_group_joints(group, joint_samples), _group_controls(group, control_samples)) for group in groups]
    author = _WriterThread() if AUTHOR_IN_THREAD else None
    try:
        for first in range(0, len(times), block):
            span = range(first, min(first + block, len(times)))
            # Per mesh, per frame of the block: (points, extent, normals) as new Vt arrays (the host views
            # are the next block's buffers).
            job_frames: list = [None] * len(jobs)
            for group, (joints, controls) in zip(groups, poses, strict=True):
                for job, frames in zip(group.jobs, _deform_span(group, span, times, joints, controls, to_mesh_samples),
                                       strict=True):
                    job_frames[job] = frames
            for k, ti in enumerate(span):
                root_bounds: dict[int, list[np.ndarray]] = {}
                samples = []
                for slot, (r, m, _mesh), frames in zip(mesh_slots, jobs, job_frames, strict=True):
                    points, extent, normals = frames[k]
                    samples.append((slot, points, extent, normals))
                    if r in root_slots:
                        root_bounds.setdefault(r, []).append(_transform_box(extent, to_root[r, m][ti]))
                roots = []
                for r, boxes in root_bounds.items():
                    corners = np.concatenate(boxes)
                    roots.append((root_slots[r], np.stack([corners.min(0), corners.max(0)])))
                frame = functools.partial(_author_frame, writer, times[ti], samples, roots)
                if author is None:
                    frame()
                else:
                    author.submit(frame)
                bar.update(1)
        if author is not None:
            author.finish()
    except BaseException:
        if author is not None:
            author.stop()
        raise


def _deform_span(group: _MeshGroup, span: range, times, joints, controls, to_mesh_samples) -> list[list[tuple]]:
    """Per mesh of ``group``, its (points, extent, normals) samples at the times of ``span`` (indices into
    ``times``); ``joints`` and ``controls``: the group's at every time (:func:`_group_joints`,
    :func:`_group_controls`)."""
    deformer, geometry = group.deformer, group.geometry
    pairs = list(zip(group.rigs, group.meshes, strict=True))
    if group.edits is None and group.relax is None:
        lo, hi = span.start, span.stop
        to_mesh = np.stack([to_mesh_samples[r][m][lo:hi] for r, m in pairs], axis=1)  # (frames, meshes, 4, 4)
        points_device = deformer.deform_block(joints[lo:hi], to_mesh, controls[lo:hi])
        frames = hi - lo
        # The copies queue behind each other on CUDA; the extents' last one waits for them all.
        normals = geometry.block_normals(points_device, frames, wait=False) if geometry.with_normals else None
        points = deformer.download_block(frames, wait=False)
        extents = geometry.block_mesh_extents(points_device, frames)
        return [[(vec3f_array(points[k, deformer.vertices.rows(i)]), extents[k, i],
                  vec3f_array(normals[k, geometry.elements.rows(i)]) if normals is not None else None)
                 for k in range(frames)]
                for i in range(len(pairs))]
    (r, m), = pairs
    samples = []
    for ti in span:
        points_device = deformer.deform(joints[ti], to_mesh_samples[r][m][ti], controls[ti])
        if group.relax is not None:
            group.relax.apply(points_device, joints[ti], to_mesh_samples[r][m][ti])
        if group.edits is not None:
            group.edits.apply(points_device, to_mesh_samples[r][m][ti], times[ti])
        normals = geometry.normals(points_device) if geometry.with_normals else None
        extent = geometry.extent(points_device)
        samples.append((vec3f_array(deformer.download()), extent, vec3f_array(normals) if normals is not None else None))
    return [samples]


def _author_frame(writer, time_code: float, samples, roots) -> None:
    for slot, points, extent, normals in samples:
        writer.write_mesh(slot, time_code, points, extent, normals)
    for slot, extent in roots:
        writer.write_root_extent(slot, time_code, extent)
    writer.frame_done()


def _plain(value):
    """A setting as the report and the layer store it (a :class:`~warpdeform.types.Choice` as its string)."""
    return value.value if isinstance(value, Choice) else value


def _layer_safe(settings: dict) -> dict:
    """Settings as USD dictionary values (no empty dicts, numbers as floats)."""
    safe = {}
    for key, value in settings.items():
        if isinstance(value, dict):
            if value:
                safe[key] = {str(k): float(v) for k, v in value.items()}
        else:
            safe[key] = value
    return safe


def _transform_box(extent: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """The 8 corners of an axis-aligned box moved by a row-vector transform, (8, 3)."""
    low, high = extent.astype(np.float64)
    corners = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1]) for z in (low[2], high[2])])
    return corners @ matrix[:3, :3] + matrix[3, :3]
