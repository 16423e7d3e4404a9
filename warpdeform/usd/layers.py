"""Layer writers: a new layer of ``over``s on the input, saved atomically (a temporary file beside
the output, renamed onto it only when complete). The temporary's name lets a later run remove one that
a killed run left (:func:`temporary_path`, :func:`stale_temporaries`); a crate output is saved into it
in steps and a text output written by a child interpreter, so a signal never waits long
(:data:`FLUSH_BYTES`, :data:`TEXT_IN_PROCESS_BYTES`). :class:`BakeLayerWriter` holds a bake's per-frame
points, extents and normals (:class:`~warpdeform.usd.clips.ClipBakeWriter` streams them into value
clips instead); :class:`BindingLayerWriter` holds each mesh's stored binding (its attributes are
:mod:`warpdeform.usd.stored_binding`'s). Samples are authored at the spec level (``Sdf.Layer.
SetTimeSample``, measured faster than ``Usd.Attribute.Set``: 41 against 43 us for 3273 points, 1.25
against 1.93 ms for 100 k) from arrays built by :func:`vec3f_array`.

Imports ``pxr``, NumPy, ``warpdeform.types``, ``warpdeform.errors`` and ``warpdeform.usd`` modules
(``values``, ``stage`` for :class:`~warpdeform.usd.stage.StageInfo`, ``stored_binding``); runs
``sys.executable`` for the text export.
"""

from __future__ import annotations

import ctypes
import glob
import os
import shutil
import signal
import subprocess
import sys
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Tf, UsdGeom, UsdSkel, Vt

from warpdeform.errors import InputError
from warpdeform.files import remove_stale_temporaries, stale_temporaries, temporary_path
from warpdeform.types import AttachmentBinding, Skeleton, SkinnedMesh
from warpdeform.usd.stage import StageInfo
from warpdeform.usd.stored_binding import write_stored_binding
from warpdeform.usd.values import tf_message

__all__ = [
    "FLUSH_BYTES",
    "OUTPUT_EXTENSIONS",
    "TEXT_IN_PROCESS_BYTES",
    "BakeLayerWriter",
    "BindingLayerWriter",
    "OverLayerWriter",
    "remove_stale_folders",
    "signals_deferred",
    "stale_temporaries",
    "temporary_path",
    "vec3f_array",
]

OUTPUT_EXTENSIONS = (".usda", ".usdc", ".usd")
"""File extensions an output layer may have (USD picks text or crate from it)."""

FLUSH_BYTES = 64 * 1024 * 1024
"""Bytes of samples a crate output holds in memory before they are saved into the temporary file. A
crate layer saved again over the file it was created as appends only what is new (as
``UsdSkel.BakeSkinning`` flushes its layers), so each save takes a bounded time (0.06-0.55 s per 64 MiB
measured on a 2-core VM, against 0.5-2.2 s for one save of 547 MB), a signal is honoured within that,
and memory stays bounded (355 MB peak instead of 817 MB for that bake). The schedule depends only on the
bytes written, so the output stays byte-identical across runs (0.24 % larger than one saved at once)."""

TEXT_IN_PROCESS_BYTES = 2 * 1024 * 1024
"""A ``.usda`` output is built as crate in its temporary (saved in steps like any crate output) and
written as text at the end, the one save that cannot be split: up to this many bytes of samples (about
0.3 s of text) in this process, above it in a child process that a signal stops at once (a 349 MB text
layer takes 7.2 s to write on a 2-core VM, too long to make a stopped job wait)."""

_CRATE_MAGIC = b"PXR-USDC"

# Run by a fresh interpreter (no fork: USD's and Warp's threads would not survive one): crate in, text out.
_EXPORT_TEXT = r"""
import sys
if sys.path and sys.path[0] in ("", "."):
    del sys.path[0]  # not the current folder: only the installed pxr
from pxr import Sdf, Tf
try:
    layer = Sdf.Layer.FindOrOpen(sys.argv[1])
    ok = layer is not None and layer.Export(sys.argv[2])
except Tf.ErrorException as error:
    sys.stderr.write(str(error).replace("\n", " ") + "\n")
    ok = False
sys.exit(0 if ok else 1)
"""


@dataclass
class _MeshSpecs:
    points: Sdf.Path
    extent: Sdf.Path
    normals: Sdf.Path | None


@dataclass
class OverLayerWriter:
    """A new layer of ``over``s on the input, written to a temporary file beside the output and renamed
    onto it on :meth:`commit`. It sublayers the input (by a relative path when one exists) and copies
    the stage metadata (up axis, meters per unit, default prim, time codes).

    On creation it removes the output's stale temporaries (:attr:`removed_stale` lists them) and creates
    its own (:func:`temporary_path`; crate even for a ``.usda`` output). Writers call
    :meth:`note_written` so a crate temporary is saved every :attr:`flush_bytes`; :meth:`abort` (on any
    error or signal) removes every temporary."""

    output_path: str
    input_path: str
    info: StageInfo
    time_range: tuple[float, float] | None
    """Start and end time codes to author; None authors none (the input's, if any, still compose)."""
    custom_data: dict = field(default_factory=dict)
    flush_bytes: int = FLUSH_BYTES
    """See :data:`FLUSH_BYTES`; only crate outputs are saved in steps (a text layer is rewritten whole
    by every save)."""

    def __post_init__(self):
        self.output_path = os.path.abspath(self.output_path)
        folder = os.path.dirname(self.output_path)
        # Temporaries of this output that a killed run left behind (see stale_temporaries).
        self.removed_stale: list[str] = remove_stale_temporaries(self.output_path)
        # A text output is built as crate (saved in steps) and written as text on commit.
        self._text = os.path.splitext(self.output_path)[1].lower() == ".usda"
        self.committed = False
        """True once the output is renamed into place (:meth:`abort` then leaves it)."""
        self._text_path: str | None = None
        self._written_bytes = 0
        self.temp_path = temporary_path(self.output_path, extension=".usdc" if self._text else None)
        try:
            layer = Sdf.Layer.CreateNew(self.temp_path)
        except Tf.ErrorException as error:
            self.abort()
            raise InputError(f"{folder}: cannot write the output there ({tf_message(error)})") from None
        if layer is None:
            self.abort()
            raise InputError(f"{folder}: cannot write the output there")
        self.layer = layer
        self._pending_bytes = 0
        # CreateNew has written the empty layer: its first bytes say whether USD chose crate.
        try:
            with open(self.temp_path, "rb") as stream:
                self._crate = stream.read(len(_CRATE_MAGIC)) == _CRATE_MAGIC
        except OSError:
            self._crate = False
        try:
            relative = os.path.relpath(os.path.abspath(self.input_path), folder)
        except ValueError:  # another drive (Windows): no relative path exists
            relative = os.path.abspath(self.input_path)
        layer.subLayerPaths.append(relative.replace(os.sep, "/"))
        info = self.info
        root = layer.pseudoRoot
        root.SetInfo(UsdGeom.Tokens.upAxis, info.up_axis)
        root.SetInfo(UsdGeom.Tokens.metersPerUnit, info.meters_per_unit)
        if info.default_prim:
            layer.defaultPrim = info.default_prim
        layer.timeCodesPerSecond = info.time_codes_per_second
        layer.framesPerSecond = info.frames_per_second
        if self.time_range is not None:
            layer.startTimeCode, layer.endTimeCode = self.time_range
        if self.custom_data:
            layer.customLayerData = self.custom_data

    def note_written(self, nbytes: int) -> None:
        """Count ``nbytes`` of samples authored since the last save; a crate output is saved into the
        temporary file once :attr:`flush_bytes` are pending (see :data:`FLUSH_BYTES`)."""
        self._pending_bytes += nbytes
        self._written_bytes += nbytes
        if self._crate and self._pending_bytes >= self.flush_bytes:
            self._save()

    @contextmanager
    def _writing(self):
        """Any failure or interruption inside aborts (temporaries removed); an OS or USD error becomes
        one :class:`InputError` line naming the output."""
        try:
            yield
        except (OSError, Tf.ErrorException) as error:
            self.abort()
            message = tf_message(error) if isinstance(error, Tf.ErrorException) else error.strerror
            raise InputError(f"{self.output_path}: cannot write the output ({message})") from None
        except BaseException:
            self.abort()
            raise

    def _save(self) -> None:
        with self._writing():
            if not self.layer.Save():
                raise InputError(f"{os.path.dirname(self.output_path)}: saving the output failed")
            self._pending_bytes = 0

    def commit(self, before_rename=None) -> None:
        """Save the temporary file and rename it onto the output path (a text output: write the text
        into a second temporary, see :data:`TEXT_IN_PROCESS_BYTES`, and rename that).

        ``before_rename``: called just before that rename (a value-clip bake moves its clip folder into
        place there); a stopping signal that arrives from then until the rename is done is held back and
        delivered after it, so the two renames are never separated by a signal."""
        if not self._text:
            self._save()
            final = self.temp_path
        else:
            self._save()
            self._text_path = temporary_path(self.output_path)
            with self._writing():
                if self._written_bytes <= TEXT_IN_PROCESS_BYTES:
                    if not self.layer.Export(self._text_path):
                        raise InputError(f"{self.output_path}: cannot write the output")
                else:
                    self._export_in_child()
            final = self._text_path
        # The signal is held until the renames are done and this writer is committed (so an abort on the
        # way out leaves the new output whole), then delivered.
        with signals_deferred():
            with self._writing():
                if before_rename is not None:
                    before_rename()
                os.replace(final, self.output_path)
                self.committed = True
            if self._text:
                self._remove(self.temp_path)

    def _export_in_child(self) -> None:
        """Write the saved crate temporary as text in a fresh interpreter; a signal here kills it."""
        child = subprocess.Popen([sys.executable, "-c", _EXPORT_TEXT, self.temp_path, self._text_path],
                                 stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            _, err = child.communicate()
        except BaseException:
            child.kill()
            child.wait()
            # USD writes the text through a file of its own beside ours (the name without its extension
            # plus 6 random characters), renamed onto ours when done; a killed child leaves it.
            stem = os.path.splitext(self._text_path)[0]
            for leftover in glob.glob(glob.escape(stem) + ".??????"):
                self._remove(leftover)
            raise
        if child.returncode != 0:
            lines = err.strip().splitlines()
            detail = tf_message(lines[-1]) if lines else f"exit status {child.returncode}"
            raise InputError(f"{self.output_path}: cannot write the output ({detail})")

    @staticmethod
    def _remove(path: str | None) -> None:
        if path is None:
            return
        try:
            os.remove(path)
        except OSError:
            pass

    def abort(self) -> None:
        """Remove the temporary files, if any."""
        self._remove(self.temp_path)
        self._remove(self._text_path)


def remove_stale_folders(output_path: str) -> list[str]:
    """Remove the temporary folders of ``output_path`` that dead runs left (the clip folders of
    :mod:`warpdeform.usd.clips`, named like every temporary, see :func:`stale_temporaries`); returns them."""
    removed = []
    for path in stale_temporaries(output_path):
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path, ignore_errors=True)
            if not os.path.exists(path):
                removed.append(path)
    return removed


@contextmanager
def signals_deferred():
    """Within the block SIGINT, SIGTERM and SIGHUP are recorded instead of handled; the handlers in
    place come back at its end and the first signal recorded is then handed to its handler (which raises,
    under :func:`~warpdeform.jobs.signals.terminate_as_interrupt`). Outside the main thread it does
    nothing. Keeps a few quick steps that must happen together (two renames) from being split."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    previous = {}
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        number = getattr(signal, name, None)
        if number is None:
            continue
        current = signal.getsignal(number)
        if current in (signal.SIG_IGN, None):
            continue
        previous[number] = current
        signal.signal(number, lambda signum, _frame: received.append(signum))
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        if received:
            handler = previous[received[0]]
            if callable(handler):
                handler(received[0], None)
            else:  # SIG_DFL: the default action, as if it had arrived now
                signal.raise_signal(received[0])


def _fill_fresh_array(array: np.ndarray) -> Vt.Vec3fArray:
    """A new ``Vt.Vec3fArray`` holding ``array`` ((n, 3) float32, C-contiguous), copied in with one memmove.

    ``Vt.Vec3fArray.FromNumpy`` converts element by element (about 1.3 GB/s on a 2-core Xeon: 2.1 ms for
    250 k points, 26 us for 3273); one memmove into a freshly allocated array takes 0.3 ms / 5 us. The
    array is new and referenced by nothing else when it is written (its buffer, which Python exposes as
    read-only, is its own storage), and the value is handed to USD only afterwards."""
    value = Vt.Vec3fArray(len(array))
    ctypes.memmove(np.asarray(value).ctypes.data, array.ctypes.data, array.nbytes)
    return value


def _fresh_array_fill_works() -> bool:
    """Whether :func:`_fill_fresh_array` writes a new array's own storage in this usd-core (two fresh
    arrays: the one written holds the values, the other stays zero); else FromNumpy is used."""
    try:
        values = np.arange(24, dtype=np.float32).reshape(8, 3) + 1.0
        other = Vt.Vec3fArray(8)
        filled = _fill_fresh_array(values)
        return np.array_equal(np.asarray(filled), values) and not np.asarray(other).any()
    except Exception:  # any failure of the buffer route: the plain conversion
        return False


_FAST_FILL = _fresh_array_fill_works()
_FAST_FILL_MIN = 128


def vec3f_array(array: np.ndarray) -> Vt.Vec3fArray:
    """``array`` ((n, 3), cast to C-contiguous float32) as a new ``Vt.Vec3fArray`` with the same bits (a
    ``Vt.Vec3fArray`` is returned as it is)."""
    if isinstance(array, Vt.Vec3fArray):
        return array
    array = np.ascontiguousarray(array, dtype=np.float32)
    # Below about 100 vectors (an extent) FromNumpy's fixed cost is the smaller one (0.4 us against 3.4).
    if _FAST_FILL and array.ndim == 2 and array.shape[1] == 3 and len(array) >= _FAST_FILL_MIN:
        return _fill_fresh_array(array)
    return Vt.Vec3fArray.FromNumpy(array)


class BakeLayerWriter(OverLayerWriter):
    """The bake's layer: per baked mesh ``points`` and ``extent`` time samples, normals where the source
    authored them, and an empty ``skel:skeleton`` so no UsdSkel-aware consumer skins the baked points a
    second time."""

    def __post_init__(self):
        super().__post_init__()
        # Clip folders of killed value-clip bakes of this output (warpdeform.usd.clips).
        self.removed_stale += remove_stale_folders(self.output_path)
        self._meshes: list[_MeshSpecs] = []
        self._roots: list[Sdf.Path] = []

    def frame_done(self) -> None:
        """Every sample of one time is written (a value-clip writer saves a complete clip here)."""

    def add_mesh(self, mesh: SkinnedMesh, normal_indices: np.ndarray | None = None) -> int:
        """Declare the overs of one baked mesh; returns its index for :meth:`write_mesh`. With
        ``normal_indices`` (int, one per face corner; the bake's
        :func:`~warpdeform.deform.geometry.normal_indices`) the mesh's normals are written indexed: these
        as ``primvars:normals:indices`` (a default, once) and each frame's values one per index."""
        prim_path = Sdf.Path(mesh.path)
        prim = Sdf.CreatePrimInLayer(self.layer, prim_path)
        points = Sdf.AttributeSpec(prim, UsdGeom.Tokens.points, Sdf.ValueTypeNames.Point3fArray)
        extent = Sdf.AttributeSpec(prim, UsdGeom.Tokens.extent, Sdf.ValueTypeNames.Float3Array)
        normals_path = None
        if mesh.normals is not None:
            normals = Sdf.AttributeSpec(prim, mesh.normals.attribute, Sdf.ValueTypeNames.Normal3fArray)
            if not len(mesh.normals.rest_normals):  # rewritten as vertex normals (see SkelStage)
                normals.SetInfo("interpolation", UsdGeom.Tokens.vertex)
            if normal_indices is not None:
                if mesh.normals.attribute != "primvars:normals":
                    raise ValueError(f"{mesh.path}: only primvars:normals can be indexed, not {mesh.normals.attribute}")
                if len(normal_indices) != int(np.sum(mesh.face_vertex_counts)):
                    raise ValueError(f"{mesh.path}: {len(normal_indices)} normal indices for "
                                     f"{int(np.sum(mesh.face_vertex_counts))} face corners")
                indices = Sdf.AttributeSpec(prim, mesh.normals.attribute + ":indices", Sdf.ValueTypeNames.IntArray)
                indices.default = Vt.IntArray.FromNumpy(np.ascontiguousarray(normal_indices, np.int32))
                self.note_written(4 * len(normal_indices))
            elif mesh.normals.indexed:
                # Flat values are written per frame; block the source's indices so they cannot apply.
                indices = Sdf.AttributeSpec(prim, mesh.normals.attribute + ":indices", Sdf.ValueTypeNames.IntArray)
                indices.default = Sdf.ValueBlock()
            if mesh.normals.attribute == "primvars:normals":
                # primvars:normals wins over normals; block the weaker one too so it cannot go stale.
                weaker = Sdf.AttributeSpec(prim, UsdGeom.Tokens.normals, Sdf.ValueTypeNames.Normal3fArray)
                weaker.default = Sdf.ValueBlock()
            normals_path = normals.path
        skeleton = Sdf.RelationshipSpec(prim, UsdSkel.Tokens.skelSkeleton, custom=False)
        skeleton.targetPathList.ClearEditsAndMakeExplicit()
        self._meshes.append(_MeshSpecs(points.path, extent.path, normals_path))
        return len(self._meshes) - 1

    def add_root_extent(self, skel_root_path: str) -> int:
        """Declare extent samples for a SkelRoot whose source authored an extent (else it would go stale)."""
        prim = Sdf.CreatePrimInLayer(self.layer, Sdf.Path(skel_root_path))
        extent = Sdf.AttributeSpec(prim, UsdGeom.Tokens.extent, Sdf.ValueTypeNames.Float3Array)
        self._roots.append(extent.path)
        return len(self._roots) - 1

    def write_mesh(self, index: int, time: float, points: np.ndarray, extent: np.ndarray, normals=None) -> None:
        specs = self._meshes[index]
        values = [(specs.points, points), (specs.extent, extent)]
        if specs.normals is not None and normals is not None:
            values.append((specs.normals, normals))
        nbytes = 0
        for path, array in values:
            value = vec3f_array(array)
            self.layer.SetTimeSample(path, time, value)
            nbytes += 12 * len(value)
        self.note_written(nbytes)

    def write_root_extent(self, index: int, time: float, extent: np.ndarray) -> None:
        self.layer.SetTimeSample(self._roots[index], time, vec3f_array(extent))


class BindingLayerWriter(OverLayerWriter):
    """A layer over the input holding each mesh's binding as
    :data:`~warpdeform.usd.stored_binding.BINDING_ATTRIBUTES`."""

    def write_binding(self, mesh: SkinnedMesh, skeleton: Skeleton, binding: AttachmentBinding, mode: str) -> None:
        """Author ``binding`` of ``mesh`` (made with bind mode ``mode``) as an over of the mesh prim."""
        write_stored_binding(self.layer, mesh, skeleton, binding, mode)
