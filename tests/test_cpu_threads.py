"""The CPU thread split (issue 8, item 5): RangeLaunch's chunks, launched concurrently from Python
threads, give exactly what one single-threaded launch gives, launch after launch.

Every split launch first poisons its outputs (NaN, or -7 for indices), so a chunk that did not run, ran
on the wrong range or raced with another shows as a mismatch. Why the split is safe in the pinned Warp
is noted in :class:`warpdeform.device.RangeLaunch`.
"""

from __future__ import annotations

import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import warp as wp
from meshes import chain_skeleton, random_pose

from warpdeform.binding import bind_closest
from warpdeform.deform import AttachmentDeformer
from warpdeform.device import RangeLaunch, launch_range, resolve_device, to_device
from warpdeform.kernels.binding.projection import project_closest_bone_kernel
from warpdeform.rigs import tube_mesh

LAUNCHES = 500
THREADS = 3
POSES = 5
NAN3 = wp.vec3(np.nan, np.nan, np.nan)


@pytest.fixture(autouse=True)
def frequent_thread_switches():
    """Hand the GIL over every 10 us instead of every 5 ms, so the Python side of concurrent launches
    (argument packing, parameter updates) interleaves far more often than in production."""
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)
    yield
    sys.setswitchinterval(interval)


@pytest.fixture(scope="module")
def big_rig():
    """A 4-joint chain inside a 389-ring x 253-segment tube: 98,417 vertices, 3 chunks of 32,805 or
    32,806 (at least the 32,768 a chunk needs; odd sizes, so chunks start off SIMD boundaries)."""
    skeleton = chain_skeleton([[0, 0, 0], [2, 0, 0], [3.5, 0.5, 0], [5, 0, 0]])
    x = np.linspace(-0.5, 6.0, 389)
    radius = 0.5 + 0.1 * np.sin(x)
    points, _, _, _ = tube_mesh(x, radius, 0.8 * radius, 253)
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("WARPDEFORM_CPU_THREADS", "1")  # the rig itself does not depend on the split under test
        binding = bind_closest(points, skeleton, device="cpu")
    return skeleton, points, binding


def _attach_frames(deformer, poses, launches):
    """The deformer's output for ``poses[k % len(poses)]``, k < launches, each from a poisoned buffer."""
    for k in range(launches):
        deformer.points.fill_(NAN3)
        deformer.reset_history()  # every frame from the same sign history, as for the reference
        deformer.deform(poses[k % len(poses)])
        yield k, deformer.download()


def _attach_setup(big_rig):
    skeleton, _, binding = big_rig
    cpu = resolve_device("cpu")
    assert len(RangeLaunch.chunk_bounds(binding.vertex_count, cpu, threads=THREADS)) == THREADS
    rng = np.random.default_rng(8)
    poses = [random_pose(skeleton, rng, stretch=True) for _ in range(POSES)]
    single = AttachmentDeformer(skeleton, binding, device=cpu, threads=1)
    expected = [frame.copy() for _, frame in _attach_frames(single, poses, POSES)]
    assert np.isfinite(expected).all()
    return poses, expected


def test_attach_split_launches_are_bit_identical(big_rig):
    """Verify 500 launches of the attachment kernel split over 3 threads equal the single-threaded one."""
    skeleton, _, binding = big_rig
    poses, expected = _attach_setup(big_rig)
    split = AttachmentDeformer(skeleton, binding, device="cpu", threads=THREADS)
    for k, frame in _attach_frames(split, poses, LAUNCHES):
        np.testing.assert_array_equal(frame, expected[k % POSES], err_msg=f"split launch {k}")


class _Projection:
    """Closest-bone projection of the rig's points, as ``warpdeform.binding.project_closest`` runs it."""

    def __init__(self, big_rig):
        _, points, binding = big_rig
        self.device = resolve_device("cpu")
        self.count = len(points)
        bones = binding.bones
        self.inputs = [
            to_device(points, wp.vec3, self.device),
            to_device(bones.bone_head, wp.vec3, self.device),
            to_device(bones.bone_tail, wp.vec3, self.device),
            to_device(bones.bone_candidate.astype(np.int32), wp.int32, self.device),
            1e-4,
        ]
        self.outputs = [
            wp.empty(self.count, dtype=wp.int32, device=self.device),
            wp.empty(self.count, dtype=float, device=self.device),
            wp.empty(self.count, dtype=wp.vec3, device=self.device),
        ]

    def run(self, threads: int) -> list[np.ndarray]:
        for array, poison in zip(self.outputs, (-7, np.nan, NAN3), strict=True):
            array.fill_(poison)
        launch_range(project_closest_bone_kernel, self.count, self.inputs, self.outputs, self.device, threads=threads)
        return [array.numpy() for array in self.outputs]


def test_projection_split_launches_are_bit_identical(big_rig):
    """Verify 500 split launches of the closest-bone projection kernel equal the single-threaded one."""
    projection = _Projection(big_rig)
    chunks = RangeLaunch.chunk_bounds(projection.count, projection.device, threads=THREADS,
                                      kernel=project_closest_bone_kernel)
    assert len(chunks) == THREADS
    expected = [values.copy() for values in projection.run(threads=1)]
    assert (expected[0] >= 0).all() and np.isfinite(expected[2]).all()
    for k in range(LAUNCHES):
        for name, got, want in zip(("vertex_bone", "vertex_t", "vertex_offset"), projection.run(THREADS), expected,
                                   strict=True):
            np.testing.assert_array_equal(got, want, err_msg=f"split launch {k}: {name}")


def test_split_launches_from_two_python_threads(big_rig):
    """Verify split deformer and projection launches issued at once from two Python threads (sharing the
    chunk pool) stay bit-identical to single-threaded launches."""
    skeleton, _, binding = big_rig
    poses, expected_frames = _attach_setup(big_rig)
    projection = _Projection(big_rig)
    expected_projection = [values.copy() for values in projection.run(threads=1)]
    split = AttachmentDeformer(skeleton, binding, device="cpu", threads=THREADS)
    rounds = LAUNCHES // 5
    start = threading.Barrier(2)

    def deform() -> list[int]:
        start.wait()
        return [k for k, frame in _attach_frames(split, poses, rounds) if not np.array_equal(frame, expected_frames[k % POSES])]

    def project() -> list[int]:
        start.wait()
        return [k for k in range(rounds)
                if not all(map(np.array_equal, projection.run(THREADS), expected_projection))]

    with ThreadPoolExecutor(max_workers=2) as callers:
        deformer_failures, projection_failures = (future.result() for future in [callers.submit(deform),
                                                                                   callers.submit(project)])
    assert not deformer_failures, f"deformer launches {deformer_failures[:5]} differ"
    assert not projection_failures, f"projection launches {projection_failures[:5]} differ"


@wp.kernel(module="unique")
def _scale_kernel(first: int, values: wp.array[float], out: wp.array[float]):
    i = first + wp.tid()
    out[i] = 2.0 * values[i]


@pytest.mark.parametrize("options", [{"mode": "debug"}, {"optimization_level": 0}])
def test_debug_and_unoptimised_builds_are_not_split(options):
    """Verify a kernel whose module is built in debug mode or at -O0 (whose CPU entries dereference Warp's
    shared tile-storage pointer) runs as one launch, and is split again once built in release mode."""
    cpu = resolve_device("cpu")
    module = _scale_kernel.module
    count = THREADS * 40_000
    saved = {name: module.options.get(name) for name in ("mode", "optimization_level")}
    try:
        wp.set_module_options(options, module=module)
        assert RangeLaunch.chunk_bounds(count, cpu, threads=THREADS, kernel=_scale_kernel) == [(0, count)]
        wp.set_module_options({"mode": "release", "optimization_level": 2}, module=module)
        assert len(RangeLaunch.chunk_bounds(count, cpu, threads=THREADS, kernel=_scale_kernel)) == THREADS
    finally:
        wp.set_module_options(saved, module=module)
