"""The one NumPy <-> Warp boundary: device resolution, uploads, readbacks and per-vertex launches.

Notes for callers:
- On the CPU device a ``wp.array`` made from NumPy, and ``.numpy()`` of a CPU array, may alias host
  memory; on CUDA both are copies. Code here never relies on either: per-frame buffers are explicit.
- Warp's CPU backend runs a launch on one thread. :class:`RangeLaunch` splits CPU launches of
  per-vertex (or per-face) kernels over Python threads (the GIL is released during a launch); each thread covers a
  disjoint vertex range through the kernel's ``first_vertex`` argument. Launches are recorded once and
  replayed per frame, which keeps the per-frame Python overhead to a few microseconds.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

from .errors import InputError

__all__ = [
    "RangeLaunch",
    "Readback",
    "Staging",
    "as_device",
    "check_environment",
    "column_matrices",
    "cpu_thread_count",
    "init_warp",
    "launch_range",
    "resolve_device",
    "sort_keys",
    "to_device",
    "warp_mat44",
]

_init_lock = threading.Lock()
_initialised = False
_pool: ThreadPoolExecutor | None = None

# Below this many elements per thread, handing work to a thread costs more than it saves.
_MIN_ELEMENTS_PER_THREAD = 32768


@contextlib.contextmanager
def _silence_stderr():
    """Silence file descriptor 2 (Warp's native library prints the CUDA-driver notice there)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def init_warp(*, quiet: bool = True) -> None:
    """Initialise Warp once. With ``quiet``, its greeting, module-load lines and driver notice are hidden."""
    global _initialised
    with _init_lock:
        if quiet:
            wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
        if _initialised:
            return
        if quiet:
            with _silence_stderr():
                wp.init()
        else:
            wp.init()
        _initialised = True


def resolve_device(device: str | None = None):
    """Return the Warp device for ``device`` (``"cpu"``, ``"cuda:0"``; None = Warp's default).

    Raises:
        InputError: the device does not exist on this machine, or an environment variable
            (:func:`check_environment`) is malformed.
    """
    # Every job resolves its device before reading its input, so a bad variable fails before any work.
    check_environment()
    init_warp()
    try:
        resolved = wp.get_device(device)
    except Exception as error:  # Warp raises RuntimeError or ValueError depending on the alias
        available = ", ".join(str(d) for d in wp.get_devices())
        raise InputError(f"device {device!r} is not available ({error}); available: {available}") from None
    return resolved


# More CPU threads than this is a typo, not a machine (each thread takes at least 32768 elements).
MAX_CPU_THREADS = 4096


def cpu_thread_count() -> int:
    """Threads used for CPU launches: ``WARPDEFORM_CPU_THREADS`` or the cores this process may use.

    Raises:
        InputError: ``WARPDEFORM_CPU_THREADS`` is set but not a whole number from 1 to
            :data:`MAX_CPU_THREADS` (an empty value counts as unset).
    """
    value = os.environ.get("WARPDEFORM_CPU_THREADS", "").strip()
    if value:
        try:
            threads = int(value)
        except ValueError:
            threads = 0
        if not 1 <= threads <= MAX_CPU_THREADS:
            raise InputError(
                f"environment variable WARPDEFORM_CPU_THREADS={value!r}: expected a whole number of threads "
                f"from 1 to {MAX_CPU_THREADS} (or unset it to use every core)"
            )
        return threads
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def check_environment() -> None:
    """Validate the environment variables warpdeform reads, like options, before any work.

    Raises:
        InputError: one line naming the variable and its value.
    """
    cpu_thread_count()


def to_device(values: np.ndarray, dtype, device) -> wp.array:
    """Copy host ``values`` into a new device array of Warp ``dtype`` (float64 data is cast to float32
    unless ``dtype`` is a double-precision type such as ``wp.mat44d``)."""
    values = np.asarray(values)
    if values.dtype == np.float64 and getattr(dtype, "_wp_scalar_type_", dtype) is not wp.float64:
        values = values.astype(np.float32)
    return wp.array(np.ascontiguousarray(values), dtype=dtype, device=device, copy=True)


def as_device(values, dtype, device) -> wp.array:
    """``values`` itself when it already is a Warp array of ``dtype`` on ``device`` (data kept on the
    device between calls), else :func:`to_device` of it."""
    warp_dtype = wp.float32 if dtype is float else dtype
    if isinstance(values, wp.array) and values.dtype == warp_dtype and values.device == device:
        return values
    return to_device(values, dtype, device)


def to_host(array: wp.array, dtype=None) -> np.ndarray:
    """A host copy of a device array (a copy on the CPU device too, where ``numpy()`` would alias the
    array and change under the next launch), optionally cast to ``dtype``."""
    values = array.numpy()
    return values.astype(dtype) if dtype is not None else values.copy()


def sort_keys(keys: wp.array, count: int) -> None:
    """Sort the first ``count`` entries of ``keys`` (an integer Warp array of at least 2 x ``count``
    entries, as ``wp.utils.radix_sort_pairs`` needs) in place, ascending, when only their order matters
    (no values travel with them). On the CPU NumPy sorts them in the array's own memory: 4x Warp's CPU
    radix sort of (key, value) pairs (0.05 against 0.22 s for 3 M int64 keys, 2 cores); on CUDA the
    radix sort, with throwaway values."""
    count = int(count)
    if keys.device.is_cuda:
        wp.utils.radix_sort_pairs(keys, wp.zeros(keys.shape[0], dtype=wp.int32, device=keys.device), count)
    else:
        keys.numpy()[:count].sort()


def column_matrices(row_matrices: np.ndarray) -> np.ndarray:
    """USD row-vector (n, 4, 4) float64 matrices as Warp column-vector float32 matrices."""
    return np.ascontiguousarray(np.swapaxes(row_matrices, -1, -2), dtype=np.float32)


def warp_mat44(row_matrix: np.ndarray) -> wp.mat44:
    """A USD row-vector (4, 4) matrix as a Warp column-vector ``mat44``."""
    return wp.mat44(*column_matrices(np.asarray(row_matrix, dtype=np.float64)).ravel().tolist())


class _Mirrored:
    """A device array with a preallocated host mirror: pinned memory on CUDA, the array itself on the CPU."""

    def __init__(self, shape, dtype, device):
        self.device = device
        self.array = wp.empty(shape, dtype=dtype, device=device)
        if device.is_cuda:
            self._host = wp.empty(shape, dtype=dtype, device="cpu", pinned=True)
        else:
            self._host = self.array
        self.host_view = self._host.numpy()


class Staging(_Mirrored):
    """A device array refreshed from host values every frame, without allocating."""

    def __init__(self, shape, dtype, device):
        super().__init__(shape, dtype, device)
        self._copied = wp.Event(device) if device.is_cuda else None
        self._pending = False

    def wait(self) -> None:
        """Wait for the last host -> device copy (asynchronous on CUDA) before writing the host view."""
        if self._pending:
            wp.synchronize_event(self._copied)
            self._pending = False

    def upload_prefix(self, count: int) -> wp.array:
        """Copy the first ``count`` elements of the host view (written after :meth:`wait`) to the device."""
        if self.device.is_cuda:
            wp.copy(self.array, self._host, count=int(count))
            wp.record_event(self._copied)
            self._pending = True
        return self.array

    def upload(self, values: np.ndarray, *, count: int | None = None) -> wp.array:
        """Copy ``values`` (cast to the array's dtype) into the first ``count`` elements (default all)."""
        if self._pending:
            # The previous host -> device copy is asynchronous: let it finish before reusing the buffer.
            wp.synchronize_event(self._copied)
        if count is None:
            self.host_view[...] = values
        else:
            self.host_view[:count] = values
        if self.device.is_cuda:
            wp.copy(self.array, self._host)
            wp.record_event(self._copied)
            self._pending = True
        return self.array


class Readback(_Mirrored):
    """A device output array read back to its host mirror on demand."""

    def download(self, count: int | None = None, *, wait: bool = True) -> np.ndarray:
        """Host view of the array's current values (the first ``count`` elements, default all). The view
        is reused: copy it to keep a frame. With ``wait`` False (CUDA) the copy is only queued: the view
        holds the values once the device is synchronised (by a later download that waits)."""
        if self.device.is_cuda:
            wp.copy(self._host, self.array, count=self.array.shape[0] if count is None else int(count))
            if wait:
                wp.synchronize_device(self.device)
        return self.host_view if count is None else self.host_view[: int(count)]


def _split_is_safe(kernel) -> bool:
    """Whether ``kernel``'s module is built so that its CPU entry points may run on several threads at once
    (see :class:`RangeLaunch`): release mode at optimization level 1 or more."""
    options = kernel.module.options
    mode = options.get("mode") or wp.config.mode
    level = options.get("optimization_level")
    if level is None:
        level = getattr(wp.config, "optimization_level", None)
    return mode == "release" and level != 0


class RangeLaunch:
    """A kernel launch over a 1-D range (vertices, faces, ...), recorded once and replayed every frame;
    with ``frames``, a 2-D launch over (frames, range) of a block of frames (``wp.tid()`` gives the frame
    first), whose frame count :meth:`set_frames` changes between launches.

    The kernel's first parameter is the offset of the range it covers (``first_vertex``, ``first_face``).
    Every thread must write only its own elements (no atomics, no tiles). On the CPU the range is split
    into contiguous chunks (:meth:`chunk_bounds`), one recorded launch each, run from ``threads`` Python
    threads (default :func:`cpu_thread_count`); on CUDA it is one launch. Arrays passed at construction
    are bound for good (refresh them in place, e.g. with :class:`Staging`); scalars and matrices can be
    changed per frame with :meth:`set_param`. One object must not be launched from two threads at once.

    Why concurrent CPU launches are safe here (read in warp-lang 1.20.1; ``tests/test_cpu_threads.py``
    checks 500 split launches bit for bit against one launch):

    - ``Launch.launch`` -> ``invoke`` (``warp/_src/context.py``) calls the kernel's ``*_cpu_forward``
      entry through a ``ctypes.CFUNCTYPE`` pointer (``ModuleExec.get_kernel_hooks``), and ctypes releases
      the GIL around such calls; ``invoke`` packs the arguments into a new ctypes struct per call and
      every chunk is its own ``Launch``, so the threads share no launch state.
    - Each entry keeps its task index on its own stack: Warp 1.3.0 removed the static CPU task index that
      made launches from several threads unsafe (CHANGELOG 1.3.0, NVIDIA/warp#224).
    - The module is compiled and loaded, and the entry looked up, when the chunks are recorded
      (``Launch.__init__`` calls ``Module.load``) on the constructing thread; replays never touch the
      CPU JIT or its registry (whose concurrent-load race was NVIDIA/warp#1705).
    - What is left shared is the tile-storage pointer ``wp::shared_tile_storage``, a ``static`` per module
      on x86-64 (``warp/native/tile.h``; "LLVM's JIT doesn't support TLS"), saved, set and restored by
      every entry. Release builds of kernels without tiles only save and restore it, never dereference
      it (read in the compiled objects). Debug builds do (``tile_shared_storage_t::check``) and crash
      under concurrent launches, and -O0 builds reload it (``init``): modules built either way run as
      one launch.
    """

    def __init__(self, kernel, count: int, inputs: list, outputs: list, device, *, threads: int | None = None,
                 min_per_thread: int = _MIN_ELEMENTS_PER_THREAD, frames: int | None = None):
        self.device = device
        self.count = int(count)
        self.frames = frames
        # A block's frames share each chunk, so the split is decided on all of the block's elements.
        self._bounds = self.chunk_bounds(self.count, device, threads=threads, kernel=kernel,
                                         min_per_thread=min_per_thread, frames=frames or 1)
        self._commands = [
            wp.launch(kernel, dim=self._dim(lo, hi, frames), inputs=[lo, *inputs], outputs=outputs, device=device,
                      record_cmd=True)
            for lo, hi in self._bounds
        ]
        if len(self._commands) > 1:
            global _pool
            with _init_lock:
                if _pool is None or _pool._max_workers < len(self._commands):
                    _pool = ThreadPoolExecutor(max_workers=len(self._commands), thread_name_prefix="warpdeform-cpu")
            self._pool = _pool

    @staticmethod
    def _dim(lo: int, hi: int, frames: int | None):
        return hi - lo if frames is None else (frames, hi - lo)

    def set_frames(self, frames: int) -> None:
        """The frame count of the next launches (a 2-D launch's first dimension; 1 for a one-frame launch)."""
        frames = int(frames)
        if self.frames is None:  # a one-frame (1-D) launch
            if frames != 1:
                raise ValueError(f"set_frames({frames}): this launch was recorded for one frame")
            return
        if frames != self.frames:
            for command, (lo, hi) in zip(self._commands, self._bounds, strict=True):
                command.set_dim(self._dim(lo, hi, frames))
            self.frames = frames

    @staticmethod
    def chunk_bounds(count: int, device, *, threads: int | None = None, kernel=None,
                     min_per_thread: int = _MIN_ELEMENTS_PER_THREAD, frames: int = 1) -> list[tuple[int, int]]:
        """The ``(first, end)`` element ranges a launch of ``count`` elements on ``device`` is split into.

        One range on CUDA, for a ``kernel`` whose module is built in debug mode or at optimization level
        0, or below 2 x ``min_per_thread`` (default 32768) elements; otherwise up to ``threads`` (default
        :func:`cpu_thread_count`) near-equal ranges of at least ``min_per_thread`` elements each (a
        kernel whose threads each reduce thousands of points passes a smaller one). No range for
        ``count`` 0. With ``frames`` (a block's), the thread count is decided on ``count x frames``
        elements, each range covering its elements in every frame.
        """
        count = int(count)
        thread_count = 1
        if not device.is_cuda and (kernel is None or _split_is_safe(kernel)):
            thread_count = cpu_thread_count() if threads is None else max(1, threads)
            thread_count = min(thread_count, count, max(1, count * int(frames) // max(1, int(min_per_thread))))
        bounds = np.linspace(0, count, max(1, thread_count) + 1).astype(np.int64)
        return [(int(lo), int(hi)) for lo, hi in itertools.pairwise(bounds) if hi > lo]

    @property
    def chunk_count(self) -> int:
        """How many recorded launches (and threads) one :meth:`launch` runs."""
        return len(self._commands)

    def set_param(self, name: str, value) -> None:
        for command in self._commands:
            command.set_param_by_name(name, value)

    def launch(self) -> None:
        if len(self._commands) == 1:
            self._commands[0].launch()
        elif self._commands:
            for future in [self._pool.submit(command.launch) for command in self._commands]:
                future.result()


def launch_range(kernel, count: int, inputs: list, outputs: list, device, *, threads: int | None = None,
                 frames: int | None = None):
    """Launch a range kernel once (see :class:`RangeLaunch`)."""
    RangeLaunch(kernel, count, inputs, outputs, device, threads=threads, frames=frames).launch()
