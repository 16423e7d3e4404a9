"""Value-clip output of a bake: the samples streamed into clip layers of N time samples each, saved and
released as they complete, and stitched under the output layer with ``UsdUtils.StitchClips``.

Layout, for an output ``shot.baked.usdc``::

    shot.baked.usdc                       the output layer: sublayers the clips' stitched layer(s) and
                                          INPUT; stage metadata and the static overs (skel:skeleton = [],
                                          blocked normals indices), no samples
    shot.baked.usdc.clips/                the clip folder, named after the output (:func:`clip_folder`)
        clip.00000.usdc ...               clip k: samples k*N .. (k+1)*N of the sampled time codes
        value_clips.<Prim>.usdc           StitchClips' result for the top-level prim <Prim>: clips
                                          metadata (assetPaths, active, times, manifest), sublayers
        value_clips.<Prim>.topology.usdc  the prims and attributes of the clips (StitchClips' topology)
        value_clips.<Prim>.manifest.usdc  the animated attributes (StitchClips' manifest)

A clip is saved into its temporary in steps of
:data:`~warpdeform.usd.layers.FLUSH_BYTES` like a one-layer crate output, so memory is bounded by that
step, not by the clip's size. Each clip also holds the first sample of the next one, so that between its last own sample and the
next clip's first the value interpolates as it does in a single layer; with the duplicate ``times``
entries StitchClips writes at each boundary removed (``Usd.ClipsAPI.SetClipTimes``; the mapping is the
identity throughout), the composed attributes have exactly the single-layer bake's time samples and
values at every time.

Nothing is visible under the output's names before the end: the clip folder is built as a hidden
temporary folder beside the output (each clip saved into a temporary and renamed, like every output),
and on commit it is renamed to :func:`clip_folder` just before the output layer's temporary is renamed
onto the output, the two renames kept together (:func:`~warpdeform.usd.layers.signals_deferred`). An
existing clip folder (``--force``) is moved aside first and removed once the new output is in place. On
any failure or signal the temporary folder is removed; one a killed run left is removed by the next run
for the same output (:func:`~warpdeform.usd.layers.remove_stale_folders`).

Imports ``pxr`` and ``warpdeform.usd.layers``.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd, UsdUtils, Vt

from warpdeform.errors import InputError
from warpdeform.files import temporary_path
from warpdeform.types import SkinnedMesh
from warpdeform.usd.layers import BakeLayerWriter, vec3f_array

__all__ = [
    "CLIP_FOLDER_SUFFIX",
    "ClipBakeWriter",
    "ClipFileWriter",
    "clip_folder",
    "clip_name",
    "remove_replaced_clips",
    "stitch_clip_files",
]

CLIP_FOLDER_SUFFIX = ".clips"
"""The clip folder is the output's path with this appended (``shot.baked.usdc.clips``)."""

_STITCHED_STEM = "value_clips"


def clip_folder(output_path: str) -> str:
    """The clip folder of ``output_path``: beside it, named after it (``<output>.clips``)."""
    return os.path.abspath(output_path) + CLIP_FOLDER_SUFFIX


def clip_name(index: int) -> str:
    """File name of clip ``index`` inside the clip folder."""
    return f"clip.{index:05d}.usdc"


def _remove_tree(path: str | None) -> None:
    if path is None or not os.path.lexists(path):
        return
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path, ignore_errors=True)
    else:
        try:
            os.remove(path)
        except OSError:
            pass


def remove_replaced_clips(output_path: str) -> bool:
    """Remove the clip folder of ``output_path`` (after a one-layer bake replaced a clip bake there);
    True when there was one."""
    folder = clip_folder(output_path)
    if not os.path.lexists(folder):
        return False
    _remove_tree(folder)
    return True


def stitch_clip_files(folder: str, clip_paths: list[str], top_prims, first_time: float, last_time: float, *,
                      tag: str = "") -> list[str]:
    """``UsdUtils.StitchClips`` of ``clip_paths`` for each top-level prim path in ``top_prims``, written
    into ``folder`` as ``value_clips.<Prim>[.<tag>].usdc`` (with StitchClips' topology and manifest beside
    it); returns those file names. Each clip holds the next one's first sample (module docstring), so the
    duplicate boundary entries StitchClips writes are removed: the composed samples are then exactly the
    single layer's."""
    names = []
    for top in top_prims:
        name = f"{_STITCHED_STEM}.{top.name}{'.' + tag if tag else ''}.usdc"
        path = os.path.join(folder, name)
        result = Sdf.Layer.CreateNew(path)
        if result is None or not UsdUtils.StitchClips(result, list(clip_paths), top, first_time, last_time):
            raise InputError(f"{folder}: stitching the clips failed")
        # StitchClips repeats a clip's end and the next clip's start at the same stage time (a jump
        # discontinuity); here both map to the same time, and the repeats would add near-duplicate time
        # samples (t - 1e-8) to every attribute, so they go.
        stage = Usd.Stage.Open(result)
        clips = Usd.ClipsAPI(stage.GetPrimAtPath(top))
        kept = []
        for stage_time, clip_time in clips.GetClipTimes():
            if not kept or kept[-1] != (stage_time, clip_time):
                kept.append((stage_time, clip_time))
        clips.SetClipTimes(Vt.Vec2dArray(kept))
        if not result.Save():
            raise InputError(f"{folder}: saving the stitched clips failed")
        del stage, clips, result
        names.append(name)
    return names


@dataclass
class ClipFileWriter(BakeLayerWriter):
    """One value clip written on its own (a batch chunk, :mod:`warpdeform.batch`): a layer at
    ``output_path`` holding the baked prims' samples at its times (and the bake's static overs, which
    StitchClips moves into the topology layer), no sublayers; saved into a temporary and renamed, like
    every output. Its ``customLayerData`` carries the chunk's fingerprint."""

    def __post_init__(self):
        super().__post_init__()
        del self.layer.subLayerPaths[:]  # a clip is read for its samples only


@dataclass
class ClipBakeWriter(BakeLayerWriter):
    """:class:`~warpdeform.usd.layers.BakeLayerWriter` whose samples go to value clips of
    :attr:`clip_frames` samples (module docstring). Samples must come in the order of :attr:`times`, one
    time after another, each followed by :meth:`frame_done`."""

    times: tuple[float, ...] = ()
    """Every sampled time code, increasing."""
    clip_frames: int = 1

    def __post_init__(self):
        super().__post_init__()
        if self.clip_frames < 1 or not self.times:
            self.abort()
            raise ValueError("ClipBakeWriter needs clip_frames >= 1 and at least one time")
        self.times = tuple(float(t) for t in self.times)
        self.clips_path = clip_folder(self.output_path)
        self.clip_count = -(-len(self.times) // self.clip_frames)
        self._aside: str | None = None
        self._moved = False
        self._folder = temporary_path(self.output_path, extension=CLIP_FOLDER_SUFFIX)
        try:
            os.mkdir(self._folder)
        except OSError as error:
            self._folder = None
            self.abort()
            raise InputError(f"{os.path.dirname(self.output_path)}: cannot write the clip folder there "
                             f"({error.strerror})") from None
        self._sample_specs: list[tuple[Sdf.Path, Sdf.ValueTypeName]] = []
        self._open: dict[int, list] = {}  # clip index -> [layer, temporary path, bytes since its last save]
        self._frame = 0
        self.clip_paths: list[str] = []
        """Final paths (inside the clip folder once committed) of the clips saved so far."""

    # -- declaring --------------------------------------------------------------------------------

    def add_mesh(self, mesh: SkinnedMesh, normal_indices: np.ndarray | None = None) -> int:
        index = super().add_mesh(mesh, normal_indices)
        specs = self._meshes[index]
        self._sample_specs += [(specs.points, Sdf.ValueTypeNames.Point3fArray),
                               (specs.extent, Sdf.ValueTypeNames.Float3Array)]
        if specs.normals is not None:
            self._sample_specs.append((specs.normals, Sdf.ValueTypeNames.Normal3fArray))
        return index

    def add_root_extent(self, skel_root_path: str) -> int:
        index = super().add_root_extent(skel_root_path)
        self._sample_specs.append((self._roots[index], Sdf.ValueTypeNames.Float3Array))
        return index

    # -- samples ----------------------------------------------------------------------------------

    def _clip_range(self, index: int) -> tuple[int, int]:
        """First and last sample (inclusive) clip ``index`` holds: its own and the next clip's first."""
        first = index * self.clip_frames
        return first, min(first + self.clip_frames, len(self.times) - 1)

    def _clip_layer(self, index: int) -> Sdf.Layer:
        if index in self._open:
            return self._open[index][0]
        final = os.path.join(self._folder, clip_name(index))
        temporary = temporary_path(final)
        with self._writing():
            layer = Sdf.Layer.CreateNew(temporary)
            if layer is None:
                raise InputError(f"{self._folder}: cannot write a clip there")
            first, last = self._clip_range(index)
            layer.startTimeCode, layer.endTimeCode = self.times[first], self.times[last]
            layer.timeCodesPerSecond = self.info.time_codes_per_second
            layer.framesPerSecond = self.info.frames_per_second
            for path, type_name in self._sample_specs:
                prim = Sdf.CreatePrimInLayer(layer, path.GetPrimPath())
                Sdf.AttributeSpec(prim, path.name, type_name)
        self._open[index] = [layer, temporary, 0]
        return layer

    def _frame_clips(self) -> list[int]:
        """The clips the current sample goes to: its own, and the previous one when it starts a clip."""
        if self._frame >= len(self.times):
            raise ValueError(f"more samples than the {len(self.times)} times declared")
        index, offset = divmod(self._frame, self.clip_frames)
        return [index, index - 1] if offset == 0 and index > 0 else [index]

    def _author(self, path: Sdf.Path, time: float, value: Vt.Vec3fArray) -> None:
        for index in self._frame_clips():
            state = self._open.get(index)
            layer = state[0] if state is not None else self._clip_layer(index)
            layer.SetTimeSample(path, time, value)
            state = self._open[index]
            # A clip is saved into its temporary in steps too (see FLUSH_BYTES), so memory stays bounded
            # by the step, not by the clip's size.
            state[2] += 12 * len(value)
            if state[2] >= self.flush_bytes:
                with self._writing():
                    if not layer.Save():
                        raise InputError(f"{self._folder}: saving a clip failed")
                state[2] = 0

    def write_mesh(self, index: int, time: float, points: np.ndarray, extent: np.ndarray, normals=None) -> None:
        specs = self._meshes[index]
        values = [(specs.points, points), (specs.extent, extent)]
        if specs.normals is not None and normals is not None:
            values.append((specs.normals, normals))
        for path, array in values:
            self._author(path, time, vec3f_array(array))

    def write_root_extent(self, index: int, time: float, extent: np.ndarray) -> None:
        self._author(self._roots[index], time, vec3f_array(extent))

    def frame_done(self) -> None:
        """The current time's samples are all written: a clip that is now complete is saved into its
        temporary, renamed and released."""
        index, offset = divmod(self._frame, self.clip_frames)
        self._frame += 1
        if offset == 0 and index > 0:
            self._close(index - 1)

    def _close(self, index: int) -> None:
        layer, temporary, _ = self._open.pop(index)
        final = os.path.join(self._folder, clip_name(index))
        with self._writing():
            if not layer.Save():
                raise InputError(f"{self._folder}: saving a clip failed")
            del layer  # the only reference: USD frees the clip's samples
            os.replace(temporary, final)
        self.clip_paths.append(final)

    # -- the end ----------------------------------------------------------------------------------

    def _stitch(self) -> list[str]:
        """StitchClips per top-level prim of the baked prims; returns the stitched layers' paths relative
        to the output's folder (as they will be once the clip folder is in place)."""
        top_prims = sorted({path.GetPrimPath().GetPrefixes()[0] for path, _ in self._sample_specs})
        names = stitch_clip_files(self._folder, self.clip_paths, top_prims, self.times[0], self.times[-1])
        return [f"{os.path.basename(self.clips_path)}/{name}" for name in names]

    def commit(self) -> None:
        """Save the last clips, stitch them, sublayer the stitched layers under the output layer, and put
        the clip folder and then the output in place."""
        with self._writing():
            for index in sorted(self._open):
                self._close(index)
            if self._frame != len(self.times):
                raise ValueError(f"{self._frame} of {len(self.times)} times were written")
            stitched = self._stitch()
        for position, path in enumerate(stitched):
            self.layer.subLayerPaths.insert(position, path)
        super().commit(before_rename=self._move_into_place)
        _remove_tree(self._aside)
        self._aside = None

    def _move_into_place(self) -> None:
        if os.path.lexists(self.clips_path):
            self._aside = temporary_path(self.output_path, extension=CLIP_FOLDER_SUFFIX + ".old")
            os.replace(self.clips_path, self._aside)
        os.replace(self._folder, self.clips_path)
        self._moved = True

    def abort(self) -> None:
        """Remove the temporaries, the clips with them (a clip folder already moved into place goes too,
        and the one it replaced comes back)."""
        super().abort()
        self._open = {}  # unsaved clips: dropped (their temporaries are inside the folder)
        if getattr(self, "committed", False):
            # A signal delivered right after the renames: the new output and its clips stay; only the
            # replaced clip folder, moved aside, goes.
            _remove_tree(getattr(self, "_aside", None))
            self._aside = None
            return
        if getattr(self, "_moved", False):
            _remove_tree(self.clips_path)
            self._moved = False
        _remove_tree(getattr(self, "_folder", None))
        aside = getattr(self, "_aside", None)
        if aside is not None and not os.path.lexists(self.clips_path):
            try:
                os.replace(aside, self.clips_path)
            except OSError:
                pass
            self._aside = None

