"""Planning a batch: each shot's time codes, split into chunks, and the fingerprint that lets a finished
chunk be skipped when the batch runs again.

A shot's time codes are exactly the ones ``warpdeform bake`` of it samples (:func:`warpdeform.jobs.times.job_times`
on its stage, with its FRAMESPEC and limit). Chunk k holds samples ``[k N, (k + 1) N)`` of that list
(N = the chunk size in samples), so every animation key falls in exactly one chunk and the chunks of a
shot, put together, are the single bake's samples.

A chunk's fingerprint is a SHA-256 over what its result depends on: warpdeform's version, the shot's
bake options (output excluded), the chunk's time codes and position in the shot, the shot's first time
code (the joint state a chunk starts from is replayed from there), and every layer the shot's stage
composes (path, size, modification time). A chunk file whose recorded fingerprint matches is reused.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass

from warpdeform import __version__
from warpdeform.batch.manifest import Shot
from warpdeform.errors import InputError

__all__ = ["DEFAULT_CHUNK_FRAMES", "ChunkPlan", "ShotPlan", "chunk_bounds", "plan_shot"]

DEFAULT_CHUNK_FRAMES = 48
"""Time samples per chunk when neither the manifest nor ``--chunk-frames`` sets it (two seconds at 24
fps: enough work per task to hide the scheduler's cost, small enough to spread a shot over workers)."""


def chunk_bounds(count: int, chunk_frames: int) -> list[tuple[int, int]]:
    """``[(first, end), ...]`` sample index ranges of ``count`` samples in chunks of ``chunk_frames``."""
    if chunk_frames < 1:
        raise InputError(f"--chunk-frames {chunk_frames}: must be at least 1")
    return [(lo, min(lo + chunk_frames, count)) for lo in range(0, count, chunk_frames)]


@dataclass(frozen=True)
class ChunkPlan:
    """One chunk of a shot.

    Attributes:
        shot: the shot's name.
        index: the chunk's position in the shot (0-based).
        first, end: its samples' index range in the shot's time codes.
        times: its own time codes, in order.
        clip_times: the time codes its clip holds: its own and the next chunk's first (so the value
            between them interpolates as in one layer; :mod:`warpdeform.usd.clips`).
        fingerprint: see the module docstring.
    """

    shot: str
    index: int
    first: int
    end: int
    times: tuple[float, ...]
    clip_times: tuple[float, ...]
    fingerprint: str


@dataclass(frozen=True)
class ShotPlan:
    """A shot's time codes and chunks.

    Attributes:
        shot: the :class:`~warpdeform.batch.manifest.Shot`.
        times: every time code the shot's bake samples.
        chunks: the :class:`ChunkPlan` list, in time order.
        point_count: points baked per time code (all meshes).
        layers: the stage's composed layer files (what the fingerprints cover).
        bind_mode: the mode a bind task binds every mesh with once for all the chunks (an attach shot
            with ``bind`` set, or whose meshes store no binding, as the bake would bind them all), None
            when the chunks need none (lbs/dqs, stored bindings) or bind some meshes themselves (a mix of
            stored and unstored).
        binding_fingerprint: names the bind task's layer (``binding.<fingerprint>.usdc``).
    """

    shot: Shot
    times: tuple[float, ...]
    chunks: tuple[ChunkPlan, ...]
    point_count: int
    layers: tuple[str, ...]
    bind_mode: str | None = None
    binding_fingerprint: str = ""


def _layer_stamps(stage) -> list[tuple[str, int, int]]:
    """(path, size, mtime_ns) of every file layer the stage composes, sorted."""
    stamps = set()
    for layer in stage.GetUsedLayers():
        path = layer.realPath
        if not path or not os.path.exists(path):  # anonymous / in-memory layers, or inside a .usdz
            continue
        info = os.stat(path)
        stamps.add((os.path.abspath(path), info.st_size, info.st_mtime_ns))
    return sorted(stamps)


def plan_shot(shot: Shot, chunk_frames: int) -> ShotPlan:
    """Read the shot's stage and plan its chunks (module docstring).

    Raises:
        InputError: the shot's input is unreadable or bad, or its frames would be refused by the bake;
            the message names the shot.
    """
    from warpdeform.jobs.common import check_input_file
    from warpdeform.jobs.times import job_times
    from warpdeform.usd.stage import SkelStage

    try:
        check_input_file(shot.input)
        source = SkelStage(shot.input)
        times, _, _ = job_times(source, shot.frames, shot.max_samples, writes=True)
    except InputError as error:
        raise InputError(f"shot {shot.name}: {error}") from None
    stamps = _layer_stamps(source.stage)
    options = [a for i, a in enumerate(shot.bake_argv) if not (a == "-o" or (i and shot.bake_argv[i - 1] == "-o"))]
    base = {"version": __version__, "options": options, "layers": stamps, "start": float(times[0]) if times else None}
    chunks = []
    for index, (lo, hi) in enumerate(chunk_bounds(len(times), chunk_frames)):
        part = tuple(float(t) for t in times[lo:hi])
        clip = tuple(float(t) for t in times[lo : min(hi + 1, len(times))])
        text = json.dumps({**base, "chunk": index, "times": [repr(t) for t in clip]}, sort_keys=True)
        chunks.append(ChunkPlan(shot.name, index, lo, hi, part, clip, hashlib.sha256(text.encode()).hexdigest()))
    meshes = [mesh for rig in source.rigs for mesh in rig.meshes]
    point_count = sum(mesh.point_count for mesh in meshes)
    bind_mode = None
    if shot.method == "attach" and (shot.bind is not None or all(m.binding is None and m.binding_problem is None
                                                                  for m in meshes)):
        from warpdeform.types import DEFAULT_BIND_MODE

        bind_mode = shot.bind or DEFAULT_BIND_MODE
    binding = hashlib.sha256(json.dumps({"version": __version__, "layers": stamps, "mode": bind_mode},
                                        sort_keys=True).encode()).hexdigest()
    return ShotPlan(shot=shot, times=tuple(float(t) for t in times), chunks=tuple(chunks), point_count=point_count,
                    layers=tuple(s[0] for s in stamps), bind_mode=bind_mode, binding_fingerprint=binding)
