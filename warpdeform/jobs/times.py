"""Which time codes a job samples, and how much work and output that is, decided before any of it runs.

The rule (README.md, "Time codes"):

- ``--frames START:END[xSTEP]`` (time codes, as ``usdrecord`` spells them): START + i * STEP for every
  i >= 0 that stays within END. A sample within :data:`END_TOLERANCE` of END is END itself, so
  ``0:3023.99999999994`` ends at 3023.99999999994, never at 3024. A reversed range (``10:1``) steps
  down from START and bakes the same set of time codes as the forward one would on that grid (a
  layer's samples have no order).
- Default: the stage's ``startTimeCode`` + i * (``timeCodesPerSecond`` / ``framesPerSecond``), one
  sample per frame of playback, the same time codes ``UsdSkel.BakeSkinning`` computes
  (``_GetStagePlaybackTimeCodesInRange`` in OpenUSD's ``bakeSkinning.cpp``: start + step * i with the
  same double arithmetic), plus ``endTimeCode`` itself even when it falls between frames
  (``endTimeCode`` 1290.56 bakes 1290.56). BakeSkinning also adds one frame past the end where the
  animation's keys reach it; warpdeform never samples past the range.
- A stage that authors no time range samples its animation's keys (as BakeSkinning does).
- Every key of the animation, its skeleton's and meshes' transforms and the joint controls inside the
  range is added exactly, because points interpolate linearly between samples while skinned motion
  does not; a frame within :data:`END_TOLERANCE` of a key gives way to the key.

The number of samples is worked out from START, END and STEP before any list is built, so a runaway
range (``1:1000000``, ``1:10x0.000001``, an ``endTimeCode`` of 1e7) is refused at once
(:func:`check_work`) instead of growing in memory. The same estimate decides a bake's output layout
(:func:`plan_output`): one layer while it fits ``--max-memory``, value clips above it. Imports NumPy, ``warpdeform.errors`` and
``warpdeform.usd.frames`` (no ``pxr`` of its own).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

import numpy as np

from warpdeform.errors import InputError
from warpdeform.usd.frames import frame_spec_range

__all__ = [
    "CLIP_BYTES",
    "DEFAULT_MAX_SAMPLES",
    "DEFAULT_MEMORY_FRACTION",
    "END_TOLERANCE",
    "MIN_STRIDE",
    "OutputPlan",
    "TimeGrid",
    "WorkEstimate",
    "check_clip_frames",
    "check_work",
    "default_max_memory",
    "estimate_work",
    "job_times",
    "parse_size",
    "plan_output",
    "sample_times",
    "time_grid",
]

MIN_STRIDE = 1e-3
"""Smallest step between samples, in time codes (a smaller one is refused: a typo such as ``x0.000001``
asks for a million samples per frame)."""

END_TOLERANCE = 1e-6
"""Time codes within which a frame counts as the range's end or as an animation key (absolute; well
below :data:`MIN_STRIDE`, well above the rounding of time codes up to 1e7)."""

DEFAULT_MAX_SAMPLES = 100_000
"""Default of ``--max-samples``: time samples per mesh a job may take without the limit being raised
(over an hour of animation at 24 frames per second)."""

_BYTES_PER_VECTOR = 12
"""One float32 point or normal in the output layer."""


@dataclass(frozen=True)
class TimeGrid:
    """The regular part of the sampled times: ``start + i * stride`` for ``i`` in ``range(count)``,
    the last one replaced by ``end`` when it lies within :data:`END_TOLERANCE` of it, plus ``end`` itself
    when ``exact_end`` (the stage's own range). Time codes throughout."""

    start: float
    end: float
    stride: float
    count: int
    exact_end: bool
    what: str
    """How the range was given, for messages: ``--frames '1:48'`` or ``<file>: the stage's range``."""

    @property
    def last(self) -> float:
        """The grid's last time code (``end`` when it is baked or within the tolerance of it)."""
        last = self.start + self.stride * (self.count - 1)
        return self.end if self.exact_end or abs(last - self.end) <= END_TOLERANCE else last

    @property
    def low(self) -> float:
        return min(self.start, self.last)

    @property
    def high(self) -> float:
        return max(self.start, self.last)

    def times(self) -> np.ndarray:
        """The grid's time codes, increasing (float64)."""
        # start + stride * i, exactly as BakeSkinning forms them (no accumulated error).
        times = self.start + self.stride * np.arange(self.count, dtype=np.float64)
        if self.count and abs(times[-1] - self.end) <= END_TOLERANCE:
            times[-1] = self.end
        elif self.exact_end:
            times = np.append(times, self.end)
        return np.sort(times)


def _grid_count(start: float, end: float, stride: float) -> int:
    """Samples start + i * stride (i >= 0) that stay within ``end``, counting one within
    :data:`END_TOLERANCE` past it as the end."""
    return math.floor((end - start) / stride + END_TOLERANCE / abs(stride)) + 1


def time_grid(frames: str | None, info, path: str, key_times) -> TimeGrid:
    """The grid of ``--frames`` ``frames`` or, when None, of the stage (``info`` is its
    :class:`~warpdeform.usd.StageInfo`; ``key_times`` every key of its rigs, used when it authors no
    range). Builds no list.

    Raises:
        InputError: the spec does not parse, is empty, steps by less than :data:`MIN_STRIDE`, or the
            stage's range or frame rate is unusable (names the file and the metadata).
    """
    if frames is not None:
        what = f"--frames {frames!r}"
        if not frames.strip():
            raise InputError(f"{what}: empty; give START:END[xSTEP] or leave --frames out for the stage's range")
        start, end, stride = frame_spec_range(frames)
        if not all(math.isfinite(v) for v in (start, end, stride)):
            raise InputError(f"{what}: START, END and STEP must be finite")
        if abs(stride) < MIN_STRIDE:
            raise InputError(f"{what}: step {abs(stride):g} is below the {MIN_STRIDE:g} time-code minimum")
        if start == end:
            return TimeGrid(start, end, stride, 1, False, what)
        return TimeGrid(start, end, stride, _grid_count(start, end, stride), False, what)
    what = f"{path}: the stage's range"
    if not info.has_time_range:
        keys = sorted(key_times)
        if not keys:
            return TimeGrid(0.0, 0.0, 1.0, 1, False, what)
        # No authored range: the keys alone (added by sample_times), as UsdSkel.BakeSkinning does.
        return TimeGrid(keys[0], keys[-1], 1.0, 1, keys[-1] != keys[0], what)
    start, end = info.start_time_code, info.end_time_code
    tcps, fps = info.time_codes_per_second, info.frames_per_second
    if not (math.isfinite(start) and math.isfinite(end)):
        raise InputError(f"{path}: startTimeCode {start:g} / endTimeCode {end:g} are not finite; pass --frames")
    if end < start:
        raise InputError(f"{path}: endTimeCode {end:g} is before startTimeCode {start:g}; pass --frames START:END")
    if not (math.isfinite(tcps) and tcps > 0 and math.isfinite(fps) and fps > 0):
        raise InputError(f"{path}: timeCodesPerSecond {tcps:g} and framesPerSecond {fps:g} must be positive; "
                         "pass --frames START:ENDxSTEP")
    stride = tcps / fps
    if stride < MIN_STRIDE:
        raise InputError(f"{path}: one frame is {stride:g} time codes (timeCodesPerSecond {tcps:g} / framesPerSecond "
                         f"{fps:g}), below the {MIN_STRIDE:g} time-code minimum; pass --frames START:ENDxSTEP")
    if start == end:
        return TimeGrid(start, end, stride, 1, False, what)
    return TimeGrid(start, end, stride, _grid_count(start, end, stride), True, what)


def _keys_in_range(key_times, low: float, high: float) -> np.ndarray:
    keys = np.unique(np.asarray(list(key_times), dtype=np.float64))
    return keys[(keys >= low) & (keys <= high)]


def sample_times(grid: TimeGrid, key_times) -> list[float]:
    """The grid's time codes and every key of ``key_times`` inside its range, increasing; a grid time
    within :data:`END_TOLERANCE` of a key is dropped for the key (keys are exact; two keys are never
    merged)."""
    grid_times = grid.times()
    keys = _keys_in_range(key_times, grid.low, grid.high)
    if len(keys):
        position = np.searchsorted(keys, grid_times)
        after = np.abs(keys[np.minimum(position, len(keys) - 1)] - grid_times)
        before = np.abs(keys[np.maximum(position - 1, 0)] - grid_times)
        near_key = np.minimum(after, before) <= END_TOLERANCE
        # The range's own ends stay exactly as given; a key within the tolerance of one adds nothing.
        is_end = (grid_times == grid.start) | (grid_times == grid.last)
        ends = grid_times[is_end]
        grid_times = grid_times[~near_key | is_end]
        if len(ends):
            keys = keys[np.min(np.abs(keys[:, None] - ends[None, :]), axis=1) > END_TOLERANCE]
    merged = np.unique(np.concatenate([grid_times, keys]))
    return [float(t) for t in merged]


@dataclass(frozen=True)
class WorkEstimate:
    """What a job will compute and write, before it runs."""

    samples: int
    """Time samples per mesh: frames plus the keys inside the range that fall between frames (exact
    but for keys within the tolerance of each other)."""
    points: int
    """Points over every mesh."""
    output_bytes: int
    """Bytes of points, normals and extents the output layer will hold, before USD's deduplication; an
    upper bound where faceVarying normals are written indexed (counted per corner, not per smoothing
    group: the count needs no binding or grouping pass)."""

    @property
    def point_samples(self) -> int:
        return self.samples * self.points


def estimate_work(grid: TimeGrid, key_times, meshes, root_extents: int = 0) -> WorkEstimate:
    """Estimate from the grid, the key times and the :class:`~warpdeform.types.SkinnedMesh` list
    (``root_extents``: SkelRoots whose extent is rewritten too)."""
    extra_end = 1 if grid.exact_end and abs(grid.start + grid.stride * (grid.count - 1) - grid.end) > END_TOLERANCE else 0
    keys = _keys_in_range(key_times, grid.low, grid.high)
    # A key on a frame adds no sample; counted without building the grid.
    steps = (keys - grid.start) / grid.stride
    index = np.round(steps)
    between = (np.abs(steps - index) * abs(grid.stride) > END_TOLERANCE) | (index < 0) | (index > grid.count - 1)
    if grid.exact_end:
        between &= np.abs(keys - grid.end) > END_TOLERANCE
    samples = grid.count + extra_end + int(np.count_nonzero(between))
    per_sample = 2 * _BYTES_PER_VECTOR * root_extents
    points = 0
    for mesh in meshes:
        points += mesh.point_count
        normals = 0
        if mesh.normals is not None:
            normals = len(mesh.normals.rest_normals) or mesh.point_count
        per_sample += _BYTES_PER_VECTOR * (mesh.point_count + normals + 2)
    return WorkEstimate(samples=samples, points=points, output_bytes=samples * per_sample)


def _size(count: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if count < 1000 or unit == "TB":
            return f"{count:.3g} {unit}"
        count /= 1000
    raise AssertionError("unreachable")


def check_work(grid: TimeGrid, estimate: WorkEstimate, max_samples: int, *, writes: bool) -> None:
    """Refuse a job over ``max_samples`` time samples, with the estimate in the one-line message.

    Raises:
        InputError: ``max_samples`` is not positive, or the job is over it.
    """
    if max_samples < 1:
        raise InputError(f"--max-samples {max_samples}: must be at least 1")
    if estimate.samples > max_samples:
        output = f", about {_size(estimate.output_bytes)} of output" if writes else ""
        raise InputError(
            f"{grid.what}: {estimate.samples} time samples x {estimate.points} points "
            f"({estimate.point_samples:.3g} point samples{output}) is over --max-samples {max_samples}; "
            "raise --max-samples to run it"
        )


def job_times(source, frames: str | None, max_samples: int, *, writes: bool) -> tuple[list[float], tuple[float, float], WorkEstimate]:
    """Times a job samples on ``source`` (a :class:`~warpdeform.usd.SkelStage`), its frame range and
    the work estimate, after the limit check. Raises :class:`InputError` as :func:`time_grid` and
    :func:`check_work` do."""
    key_times = [t for rig in source.rigs for t in rig.key_times]
    grid = time_grid(frames, source.info, source.path, key_times)
    meshes = [mesh for rig in source.rigs for mesh in rig.meshes]
    roots = sum(1 for r in range(len(source.rigs)) if source.root_has_authored_extent(r)) if writes else 0
    estimate = estimate_work(grid, key_times, meshes, roots)
    check_work(grid, estimate, max_samples, writes=writes)
    times = sample_times(grid, key_times)
    return times, (float(grid.low), float(grid.high)), estimate


# -- output layout: one layer or value clips ------------------------------------------------------

DEFAULT_MEMORY_FRACTION = 0.25
"""Default of ``--max-memory``: this fraction of the machine's physical memory (``os.sysconf``)."""

_FALLBACK_MEMORY = 4 << 30
"""Physical memory assumed where ``os.sysconf`` cannot tell (not POSIX)."""

CLIP_BYTES = 256 << 20
"""Most bytes of samples an automatic clip holds, and at most a quarter of ``--max-memory``. Memory does
not grow with a clip's size (each clip is saved in 64 MiB steps, see
:data:`~warpdeform.usd.layers.FLUSH_BYTES`); the size sets the files' granularity: a consumer reading
one time opens one clip."""

_SIZE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([kKmMgGtT]?)(i?[bB])?\s*$")
_SIZE_UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}


def default_max_memory() -> int:
    """:data:`DEFAULT_MEMORY_FRACTION` of the physical memory (4 GiB assumed where it cannot be read)."""
    try:
        physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, OSError, ValueError):
        physical = 0
    return int((physical if physical > 0 else _FALLBACK_MEMORY) * DEFAULT_MEMORY_FRACTION)


def parse_size(value, option: str = "--max-memory") -> int:
    """Bytes of a SIZE: a whole number of bytes or a number with K, M, G or T (powers of 1024; ``B`` or
    ``iB`` may follow: ``4G``, ``512M``, ``1.5GiB``, ``100000``); an int is taken as bytes.

    Raises:
        InputError: not a size, or not at least 1 byte (names ``option``).
    """
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise InputError(f"{option} {value!r}: expected a size such as 4G, 512M or a number of bytes")
    if isinstance(value, int):
        number = value
    else:
        match = _SIZE.match(value)
        if not match:
            raise InputError(f"{option} {value!r}: expected a size such as 4G, 512M or a number of bytes")
        number = float(match.group(1)) * _SIZE_UNITS[match.group(2).lower()]
        if not math.isfinite(number):
            raise InputError(f"{option} {value!r}: not a finite size")
        number = int(number)
    if number < 1:
        raise InputError(f"{option} {value!r}: must be at least 1 byte")
    return number


@dataclass(frozen=True)
class OutputPlan:
    """How a bake lays out its output, decided before any work."""

    clip_frames: int | None
    """Time samples per value clip, or None for one layer."""
    max_memory: int
    """The budget in bytes (``--max-memory``)."""
    clip_count: int = 0
    """Number of clip layers (0 for one layer)."""


def plan_output(estimate: WorkEstimate, *, clip_frames: int | None, max_memory: int | str | None) -> OutputPlan:
    """One layer or value clips for a bake of ``estimate``.

    ``clip_frames``: None chooses (one layer while :attr:`WorkEstimate.output_bytes` fits ``max_memory``,
    else clips of as many samples as :data:`CLIP_BYTES` and a quarter of the budget allow, at least one);
    0 always writes one layer; N >= 1 writes clips of N samples. ``max_memory``: bytes or a SIZE
    (:func:`parse_size`); None is :func:`default_max_memory`.

    Raises:
        InputError: a bad ``clip_frames`` or ``max_memory``, or clips (given or chosen) when one time
            sample of output is larger than the budget (a sample is held whole while it is written).
    """
    budget = default_max_memory() if max_memory is None else parse_size(max_memory)
    check_clip_frames(clip_frames)
    samples = max(estimate.samples, 1)
    frame_bytes = estimate.output_bytes / samples
    if clip_frames == 0:
        return OutputPlan(None, budget)
    if clip_frames is None and estimate.output_bytes <= budget:
        return OutputPlan(None, budget)
    if frame_bytes > budget:
        raise InputError(f"--max-memory {_size(budget)}: one time sample of output is about {_size(frame_bytes)} "
                         f"({estimate.points} points), over the budget; raise --max-memory")
    if clip_frames is None:
        clip_frames = max(1, int(min(CLIP_BYTES, budget / 4) // max(frame_bytes, 1.0)))
    return OutputPlan(clip_frames, budget, clip_count=-(-samples // clip_frames))


def check_clip_frames(clip_frames) -> None:
    """Refuse a ``clip_frames`` that is not None or a whole number >= 0 (one line naming ``--clip-frames``)."""
    if clip_frames is None:
        return
    if isinstance(clip_frames, bool) or not isinstance(clip_frames, int):
        raise InputError(f"--clip-frames {clip_frames!r}: expected a whole number of time samples (0: one layer)")
    if clip_frames < 0:
        raise InputError(f"--clip-frames {clip_frames}: must be at least 1 (or 0 for one layer)")
