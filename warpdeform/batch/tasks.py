"""The two tasks of a batch, run by Dask workers, farm tasks or this process alike: bake one chunk of a
shot into its value clip, and assemble a shot's clips under its output layer.

Layout, for a shot whose output is ``shot.baked.usdc`` (the same folder a ``warpdeform bake
--clip-frames`` output uses, :func:`warpdeform.usd.clips.clip_folder`)::

    shot.baked.usdc                                  the output layer: sublayers the stitched layers and
                                                     INPUT, the bake's static overs, no samples
    shot.baked.usdc.clips/
        clip.<k>.<chunk fingerprint>.usdc            chunk k's samples (and the next chunk's first)
        value_clips.<Prim>.<shot fingerprint>.usdc   StitchClips' result (topology and manifest beside)
        binding.<fingerprint>.usdc                   the meshes' binding, made once by the bind task
                                                     for every chunk (attach shots that bind)

Files are named by the fingerprints of what they hold (:mod:`warpdeform.batch.plan`), so a task never
overwrites a file another output refers to: a chunk is written once (to a temporary, renamed), a rerun
finds it and reuses it, and the output layer, renamed into place last, is the one switch from the old
result to the new one. The assemble task then removes the folder's files no output refers to any more.

A chunk replays its shot's earlier time codes through the joints only
(:meth:`~warpdeform.deform.base.Deformer.advance`), so its samples equal the one-process bake's bit for
bit. Bad input is returned as a record with ``status`` ``failed`` and the one-line ``reason`` (never
retried); anything else raises (the scheduler retries it).
"""

from __future__ import annotations

import hashlib
import os
import socket
import time as _time

from warpdeform.batch.plan import ShotPlan
from warpdeform.errors import InputError

__all__ = ["assemble_shot", "bind_shot", "binding_path", "chunk_path", "recorded_batch", "run_chunk"]

_BATCH_KEY = "warpdeform_batch"
"""The ``customLayerData`` key of a chunk clip's and an assembled output's fingerprint."""


def chunk_path(plan: ShotPlan, index: int) -> str:
    """Where chunk ``index`` of ``plan`` is written (module docstring)."""
    from warpdeform.usd.clips import clip_folder

    chunk = plan.chunks[index]
    return os.path.join(clip_folder(plan.shot.output), f"clip.{index:05d}.{chunk.fingerprint[:16]}.usdc")


def binding_path(plan: ShotPlan) -> str | None:
    """Where the bind task of ``plan`` writes (None when the shot needs none)."""
    from warpdeform.usd.clips import clip_folder

    if plan.bind_mode is None:
        return None
    return os.path.join(clip_folder(plan.shot.output), f"binding.{plan.binding_fingerprint[:16]}.usdc")


def bind_shot(plan: ShotPlan, device: str | None = None) -> dict:
    """Bind the shot's meshes once for all its chunks (``plan.bind_mode``; a stored-binding layer over
    INPUT, :func:`warpdeform.jobs.bind.bind_layer`), unless that layer is already there (its name holds
    the fingerprint of what it depends on, and it appears only complete). Returns ``status``, ``reason``,
    ``path`` (None: the chunks bind what they need), ``skipped``, ``seconds``, ``worker``."""
    from warpdeform.jobs.bind import bind_layer

    started = _time.perf_counter()
    path = binding_path(plan)
    record = {"status": "done", "reason": "", "path": path, "skipped": path is None or os.path.isfile(path),
              "seconds": 0.0, "worker": _worker()}
    if not record["skipped"]:
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            bind_layer(plan.shot.input, path, mode=plan.bind_mode, device=_device(device), force=True)
        except InputError as error:
            record.update(status="failed", reason=f"shot {plan.shot.name}: {error}")
        except OSError as error:
            record.update(status="failed", reason=f"shot {plan.shot.name}: {os.path.dirname(path)}: cannot write "
                                                  f"there ({error.strerror})")
    record["seconds"] = _time.perf_counter() - started
    return record


def recorded_batch(path: str) -> dict | None:
    """The batch record (``fingerprint``, ``shot``, ...) a chunk clip or an assembled output stores in its
    ``customLayerData``; None when the file is missing, unreadable or no batch wrote it."""
    if not os.path.isfile(path):
        return None
    from pxr import Sdf, Tf

    try:
        layer = Sdf.Layer.OpenAsAnonymous(path, metadataOnly=True)
    except Tf.ErrorException:
        return None
    if layer is None:
        return None
    data = layer.customLayerData.get(_BATCH_KEY)
    return dict(data) if isinstance(data, dict) else None


def _recorded_fingerprint(path: str) -> str | None:
    """The fingerprint :func:`recorded_batch` finds, or None."""
    record = recorded_batch(path)
    return record.get("fingerprint") if record else None


def _worker() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def _device(device: str | None) -> str:
    """The task's Warp device: ``device``, else ``cuda:0`` on a worker given a GPU, else ``cpu``."""
    if device is not None:
        return device
    if os.environ.get("CUDA_VISIBLE_DEVICES", "").strip() not in ("", "-1"):
        from warpdeform.device import init_warp

        init_warp()
        import warp as wp

        if wp.get_cuda_device_count() > 0:
            return "cuda:0"
    return "cpu"


def run_chunk(plan: ShotPlan, index: int, device: str | None = None, binding: dict | None = None) -> dict:
    """Bake chunk ``index`` of ``plan`` into its clip (or reuse the clip already there). ``binding``: the
    shot's :func:`bind_shot` record (None: the chunk makes sure of it itself, as a farm task does).
    Returns the chunk's record: ``shot``, ``chunk``, ``status`` (``done`` / ``failed``), ``reason``,
    ``skipped``, ``worker``, ``device``, ``seconds``, ``point_samples``, ``attempts`` (times the task ran,
    this one included) and ``retries`` (``attempts`` - 1), ``path``."""
    from warpdeform.jobs.bake import bake

    started = _time.perf_counter()
    shot, chunk = plan.shot, plan.chunks[index]
    path = chunk_path(plan, index)
    record = {"shot": shot.name, "chunk": index, "status": "done", "reason": "", "skipped": False,
              "worker": _worker(), "device": "", "seconds": 0.0, "point_samples": plan.point_count * len(chunk.times),
              "attempts": 1, "retries": 0, "path": path}
    if _recorded_fingerprint(path) == chunk.fingerprint:
        record["skipped"] = True
        record["seconds"] = _time.perf_counter() - started
        return record
    # One line per attempt beside the clip: how many times the task ran (a worker that died mid-task had
    # it rescheduled), removed with the chunk's other leftovers by the assemble task.
    attempts = path + ".attempts"
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(attempts, "a", encoding="utf-8") as stream:
            stream.write(f"{record['worker']}\n")
        with open(attempts, encoding="utf-8") as stream:
            record["attempts"] = sum(1 for _ in stream)
        record["retries"] = record["attempts"] - 1
    except OSError as error:
        record.update(status="failed", reason=f"shot {shot.name}: {os.path.dirname(path)}: cannot write the clips "
                                              f"there ({error.strerror})")
        record["seconds"] = _time.perf_counter() - started
        return record
    if binding is None and plan.bind_mode is not None:
        binding = bind_shot(plan, device)
    if binding is not None and binding["status"] != "done":
        record.update(status="failed", reason=binding["reason"])
        record["seconds"] = _time.perf_counter() - started
        return record
    # With the shot's binding layer, the chunk bakes over it and reads the stored binding.
    source, bind_mode = shot.input, shot.bind
    if binding is not None and binding["path"] is not None:
        source, bind_mode = binding["path"], None
    try:
        record["device"] = _device(device)
        bake(source, path, time_codes=chunk.clip_times, history=plan.times[: chunk.first], method=shot.method,
             settings=shot.settings, bind_mode=bind_mode, device=record["device"], force=True,
             max_samples=shot.max_samples, seam_relax=shot.seam_relax,
             clip_data={_BATCH_KEY: {"fingerprint": chunk.fingerprint, "shot": shot.name, "chunk": index}})
    except InputError as error:
        record.update(status="failed", reason=f"shot {shot.name}: {error}")
    record["seconds"] = _time.perf_counter() - started
    return record


def _shot_fingerprint(plan: ShotPlan) -> str:
    return hashlib.sha256("".join(chunk.fingerprint for chunk in plan.chunks).encode()).hexdigest()


def assemble_shot(plan: ShotPlan, *chunks: dict, binding: dict | None = None) -> dict:
    """Stitch the clips of ``plan``'s chunks under its output layer (module docstring). ``chunks``: the
    chunk tasks' records (a farm's assemble task passes none: the clips are checked on disk); ``binding``:
    the bind task's record. Returns the shot's record: ``name``, ``input``, ``output``, ``status``,
    ``reason``, ``samples``, ``points``, ``chunks`` (the records), ``binding``, ``assemble`` (``worker``,
    ``seconds``, ``skipped``)."""
    started = _time.perf_counter()
    shot = plan.shot
    record = {"name": shot.name, "input": shot.input, "output": shot.output, "status": "done", "reason": "",
              "samples": len(plan.times), "points": plan.point_count, "chunks": list(chunks), "binding": binding,
              "assemble": None}
    failed = [c for c in chunks if c["status"] != "done"]
    if failed:
        record.update(status="failed", reason=failed[0]["reason"])
        return record
    paths = [chunk_path(plan, k) for k in range(len(plan.chunks))]
    for k, path in enumerate(paths):
        if _recorded_fingerprint(path) != plan.chunks[k].fingerprint:
            record.update(status="failed", reason=f"shot {shot.name}: chunk {k}'s clip is missing or stale "
                                                  f"({path}); run its task first")
            return record
    fingerprint = _shot_fingerprint(plan)
    skipped = _recorded_fingerprint(shot.output) == fingerprint
    try:
        if not skipped:
            _write_output(plan, paths, fingerprint)
        _remove_unreferenced(plan, paths, fingerprint)
    except InputError as error:
        record.update(status="failed", reason=f"shot {shot.name}: {error}")
    record["assemble"] = {"worker": _worker(), "seconds": _time.perf_counter() - started, "skipped": skipped}
    return record


def _top_prims(source):
    from pxr import Sdf

    paths = [mesh.path for rig in source.rigs for mesh in rig.meshes]
    paths += [rig.skel_root_path for r, rig in enumerate(source.rigs) if source.root_has_authored_extent(r)]
    return sorted({Sdf.Path(p).GetPrefixes()[0] for p in paths})


def _write_output(plan: ShotPlan, paths: list[str], fingerprint: str) -> None:
    """The output layer: the stitched clips and INPUT as sublayers, the bake's static overs (from
    :class:`~warpdeform.usd.layers.BakeLayerWriter`), written to a temporary and renamed."""
    from pxr import Sdf

    from warpdeform.deform.geometry import normal_indices
    from warpdeform.jobs.common import check_output_path
    from warpdeform.usd.clips import clip_folder, stitch_clip_files
    from warpdeform.usd.layers import BakeLayerWriter
    from warpdeform.usd.stage import SkelStage

    shot = plan.shot
    check_output_path(shot.input, shot.output, force=True)  # the folder exists by now: the chunks made it
    source = SkelStage(shot.input)
    folder = clip_folder(shot.output)
    tag = fingerprint[:16]
    for name in os.listdir(folder):  # a run killed after stitching left these; this output refers to none yet
        if name.startswith("value_clips.") and f".{tag}." in name:
            os.remove(os.path.join(folder, name))
    stitched = stitch_clip_files(folder, paths, _top_prims(source), plan.times[0], plan.times[-1], tag=tag)
    first = Sdf.Layer.OpenAsAnonymous(paths[0], metadataOnly=True)
    data = dict(first.customLayerData) if first is not None else {}
    data[_BATCH_KEY] = {"fingerprint": fingerprint, "shot": shot.name, "chunks": len(paths)}
    writer = BakeLayerWriter(shot.output, shot.input, source.info, (plan.times[0], plan.times[-1]), custom_data=data)
    try:
        for rig in source.rigs:
            for mesh in rig.meshes:
                writer.add_mesh(mesh, normal_indices(mesh))  # the chunks' bakes index normals alike
        for r, rig in enumerate(source.rigs):
            if source.root_has_authored_extent(r):
                writer.add_root_extent(rig.skel_root_path)
        for position, name in enumerate(stitched):
            writer.layer.subLayerPaths.insert(position, f"{os.path.basename(folder)}/{name}")
        writer.commit()
    except BaseException:
        writer.abort()
        raise


def _remove_unreferenced(plan: ShotPlan, paths: list[str], fingerprint: str) -> None:
    """Remove the clip folder's files that the new output does not use (older chunks and stitched layers,
    attempt markers) and the temporaries that chunk tasks killed on this host left (a task rerun
    elsewhere never removes them itself); temporaries of running writers are left to their owners."""
    from warpdeform.files import remove_stale_temporaries
    from warpdeform.usd.clips import clip_folder

    folder = clip_folder(plan.shot.output)
    for path in [*paths, binding_path(plan)]:
        if path is not None:
            remove_stale_temporaries(path)
    keep = {os.path.basename(p) for p in paths}
    if binding_path(plan) is not None:
        keep.add(os.path.basename(binding_path(plan)))
    tag = fingerprint[:16]
    for name in os.listdir(folder):
        if name in keep or f".{tag}." in name:
            continue
        if name.startswith(("clip.", "value_clips.", "binding.")):
            try:
                os.remove(os.path.join(folder, name))
            except OSError:
                pass
