"""``warpdeform batch`` throughput: a 20-shot manifest in this process and on local Dask clusters of 1 and
2 worker processes, and the scheduler's cost per task.

Shots: the packaged arm's skeleton and animation around a denser tube (``--points`` points, 48 frames,
no stored binding: each shot's bind task binds it once for its chunks) and the packaged arm itself,
alternating; each shot cut into chunks of ``--chunk-frames`` samples. Every run starts from an empty output folder (no
chunk reused). Throughput is point-samples (points x time samples baked) per second of wall time, the
whole batch from the manifest to the last output (planning, cluster start excluded: the cluster is
started before the clock, as a TD's long-lived one would be).

Scheduler cost per task: (wall time - summed task time / workers) / tasks on the batch, and the round
trip of 400 empty tasks on the same cluster (``client.map`` then ``gather``).

    python bench/bench_batch.py [--shots 20] [--points 20000] [--chunk-frames 12] [--workers 1,2]
                                [--gpu-workers N] [--device cuda:0]

``--gpu-workers N``: a local cluster of N workers with one GPU each (``CUDA_VISIBLE_DEVICES``, a ``GPU``
resource; their tasks run on ``cuda:0``), as ``warpdeform batch --local N --gpus-per-worker 1``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_bake import dense_arm
from common import machine

from warpdeform.batch import load_manifest
from warpdeform.batch.run import batch, local_cluster
from warpdeform.cli import example_path


def manifest(folder: str, shots: int, points: int, chunk_frames: int) -> str:
    dense = dense_arm(folder, points)
    shutil.copy(example_path(), os.path.join(folder, "arm.usda"))
    lines = [f"chunk-frames = {chunk_frames}"]
    for i in range(shots):
        source = os.path.basename(dense) if i % 2 == 0 else "arm.usda"
        lines += ["[[shots]]", f"name = 'shot{i:02d}'", f"input = '{source}'", f"output = 'out/shot{i:02d}.usdc'"]
    path = os.path.join(folder, "batch.toml")
    with open(path, "w") as stream:
        stream.write("\n".join(lines) + "\n")
    return path


def _noop(x):
    return x


def run(label: str, path: str, client=None, workers: int = 1, device: str | None = None) -> None:
    folder = os.path.join(os.path.dirname(path), "out")
    shutil.rmtree(folder, ignore_errors=True)
    started = time.perf_counter()
    report = batch(load_manifest(path), client=client, device=device)
    wall = time.perf_counter() - started
    assert not report.failed, report.failed
    tasks = [c for s in report.shots for c in s["chunks"]]
    busy = (sum(c["seconds"] for c in tasks) + sum(s["assemble"]["seconds"] for s in report.shots)
            + sum(s["binding"]["seconds"] for s in report.shots if s["binding"]))
    count = len(tasks) + 2 * len(report.shots)
    print(f"{label}.point_samples_per_s {report.point_samples / wall:.0f}    # {report.point_samples} in {wall:.2f} s")
    print(f"{label}.tasks {count}    # {len(tasks)} chunks, {len(report.shots)} binds and assembles each; "
          f"task time {busy:.2f} s")
    if client is not None:
        print(f"{label}.scheduler_ms_per_task {(wall - busy / workers) / count * 1e3:.1f}    "
              "# (wall - task time / workers) / tasks")
        started = time.perf_counter()
        client.gather(client.map(_noop, range(400), pure=False))
        print(f"{label}.empty_task_ms {(time.perf_counter() - started) / 400 * 1e3:.2f}    # 400 empty tasks, round trip")
    sys.stdout.flush()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shots", type=int, default=20)
    parser.add_argument("--points", type=int, default=20_000)
    parser.add_argument("--chunk-frames", type=int, default=12)
    parser.add_argument("--workers", default="1,2", help="comma list of local CPU worker counts")
    parser.add_argument("--gpu-workers", type=int, default=0,
                        help="also a local cluster of this many workers with one GPU each (tasks on cuda:0)")
    parser.add_argument("--device", default=None, help="Warp device of the in-process run (default cpu)")
    args = parser.parse_args()
    print(f"# machine: {machine()}; {args.shots} shots (dense arm of {args.points} points / packaged arm), "
          f"chunks of {args.chunk_frames}")
    from distributed import Client

    with tempfile.TemporaryDirectory() as scratch:
        path = manifest(scratch, args.shots, args.points, args.chunk_frames)
        batch(load_manifest(path), only_shot="shot00", device=args.device)  # warm-up: kernel cache
        run("in_process", path, device=args.device)
        for workers in (int(w) for w in args.workers.split(",") if w):
            with local_cluster(workers) as cluster, Client(cluster) as client:
                run(f"local{workers}", path, client, workers)
        if args.gpu_workers:
            with local_cluster(args.gpu_workers, gpus_per_worker=1) as cluster, Client(cluster) as client:
                run(f"gpu{args.gpu_workers}", path, client, args.gpu_workers)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
