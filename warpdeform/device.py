"""The one NumPy <-> Warp boundary: device resolution, uploads, readbacks and per-vertex launches.

Notes for callers:
- On the CPU device a ``wp.array`` made from NumPy, and ``.numpy()`` of a CPU array, may alias host
  memory; on CUDA both are copies. Code here never relies on either: per-frame buffers are explicit.
- Warp's CPU backend runs a launch on one thread. :func:`launch_per_vertex` splits CPU launches of
  per-vertex kernels over Python threads (Warp releases the GIL during a launch); each thread covers a
  disjoint vertex range through the kernel's ``first_vertex`` argument.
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
    "Readback",
    "Staging",
    "column_matrices",
    "cpu_thread_count",
    "init_warp",
    "launch_per_vertex",
    "resolve_device",
    "to_device",
    "warp_mat44",
]

_init_lock = threading.Lock()
_initialised = False
_loaded_modules: set[tuple[str, str]] = set()
_pool: ThreadPoolExecutor | None = None

# Below this many vertices per thread, thread start-up costs more than it saves.
_MIN_VERTICES_PER_THREAD = 32768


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
        InputError: the device does not exist on this machine.
    """
    init_warp()
    try:
        resolved = wp.get_device(device)
    except Exception as error:  # Warp raises RuntimeError or ValueError depending on the alias
        available = ", ".join(str(d) for d in wp.get_devices())
        raise InputError(f"device {device!r} is not available ({error}); available: {available}") from None
    return resolved


def cpu_thread_count() -> int:
    """Threads used for CPU launches: ``WARPDEFORM_CPU_THREADS`` or the cores this process may use."""
    value = os.environ.get("WARPDEFORM_CPU_THREADS")
    if value:
        return max(1, int(value))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def to_device(values: np.ndarray, dtype, device) -> wp.array:
    """Copy host ``values`` into a new device array of Warp ``dtype`` (float data is cast to float32)."""
    values = np.asarray(values)
    if values.dtype == np.float64:
        values = values.astype(np.float32)
    return wp.array(np.ascontiguousarray(values), dtype=dtype, device=device, copy=True)


def column_matrices(row_matrices: np.ndarray) -> np.ndarray:
    """USD row-vector (n, 4, 4) float64 matrices as Warp column-vector float32 matrices."""
    return np.ascontiguousarray(np.swapaxes(row_matrices, -1, -2), dtype=np.float32)


def warp_mat44(row_matrix: np.ndarray) -> wp.mat44:
    """A USD row-vector (4, 4) matrix as a Warp column-vector ``mat44``."""
    return wp.mat44(*column_matrices(np.asarray(row_matrix, dtype=np.float64)).ravel().tolist())


class Staging:
    """A device array refreshed from host values every frame, without allocating.

    On CUDA the values go through a pinned host buffer; on the CPU the host view is the device array.
    """

    def __init__(self, shape, dtype, device):
        self.device = device
        self.array = wp.empty(shape, dtype=dtype, device=device)
        if device.is_cuda:
            self._host = wp.empty(shape, dtype=dtype, device="cpu", pinned=True)
        else:
            self._host = self.array
        self.host_view = self._host.numpy()
        self._copied = wp.Event(device) if device.is_cuda else None
        self._pending = False

    def upload(self, values: np.ndarray) -> wp.array:
        if self._pending:
            # The previous host -> device copy is asynchronous: let it finish before reusing the buffer.
            wp.synchronize_event(self._copied)
        self.host_view[...] = values
        if self.device.is_cuda:
            wp.copy(self.array, self._host)
            wp.record_event(self._copied)
            self._pending = True
        return self.array


class Readback:
    """A device output array with a preallocated host mirror (pinned on CUDA)."""

    def __init__(self, shape, dtype, device):
        self.device = device
        self.array = wp.empty(shape, dtype=dtype, device=device)
        if device.is_cuda:
            self._host = wp.empty(shape, dtype=dtype, device="cpu", pinned=True)
        else:
            self._host = self.array
        self.host_view = self._host.numpy()

    def download(self) -> np.ndarray:
        """Host view of the array's current values. The view is reused: copy it to keep a frame."""
        if self.device.is_cuda:
            wp.copy(self._host, self.array)
            wp.synchronize_device(self.device)
        return self.host_view


def _ensure_loaded(kernel, device) -> None:
    key = (kernel.module.name, str(device))
    if key not in _loaded_modules:
        wp.load_module(kernel.module, device=device)
        _loaded_modules.add(key)


def launch_per_vertex(kernel, vertex_count: int, inputs: list, outputs: list, device, *, threads: int | None = None):
    """Launch a kernel whose first parameter is ``first_vertex`` over ``vertex_count`` vertices.

    On the CPU the range is split into contiguous chunks launched from ``threads`` Python threads
    (default :func:`cpu_thread_count`); on CUDA it is one launch.
    """
    if vertex_count == 0:
        return
    if device.is_cuda:
        wp.launch(kernel, dim=vertex_count, inputs=[0, *inputs], outputs=outputs, device=device)
        return
    thread_count = cpu_thread_count() if threads is None else max(1, threads)
    thread_count = min(thread_count, max(1, vertex_count // _MIN_VERTICES_PER_THREAD))
    if thread_count == 1:
        wp.launch(kernel, dim=vertex_count, inputs=[0, *inputs], outputs=outputs, device=device)
        return
    _ensure_loaded(kernel, device)
    global _pool
    if _pool is None or _pool._max_workers < thread_count:
        _pool = ThreadPoolExecutor(max_workers=thread_count, thread_name_prefix="warpdeform-cpu")
    bounds = np.linspace(0, vertex_count, thread_count + 1).astype(np.int64)
    futures = [
        _pool.submit(
            wp.launch, kernel, dim=int(hi - lo), inputs=[int(lo), *inputs], outputs=outputs, device=device
        )
        for lo, hi in itertools.pairwise(bounds)
    ]
    for future in futures:
        future.result()
