"""G-buffer (SKETCH.md 5.2): a 1920x1080 ray-cast render of a ~1 M-triangle mesh, refit included, and the
lookup of 1 k stroke samples.

Mesh: a torus built in NumPy (``--triangles`` rounded to 2 x rings x segments), wobbled per frame by a
smooth non-rigid displacement (frames precomputed outside the timed region, already on the device as a
deformer would leave them). Camera: perspective, the torus tilted towards it and filling most of the image.

Timed (median [min-max] of ``--repeats`` rounds after one warm-up, each round timing every case once in
turn, device synchronised inside the timed region):

- ``frame``: ``RasterQuery.update(points)`` (copy into the mesh's points, ``wp.Mesh.refit``) plus
  ``RasterQuery.render(camera, out=...)``: the per-frame cost the issue targets;
- ``refit`` and ``render`` alone, and ``upload_refit`` (update from host NumPy points instead);
- peers in the same run: ``faces_only`` (the same rays writing only the face id: a plain
  ``wp.mesh_query_ray`` kernel without the G-buffer's extra outputs) and ``rebuild_frame`` (a new
  ``wp.Mesh`` (BVH build) of the frame's points instead of the refit, then the render);
- ``lookup_ray`` / ``lookup_texel``: 1 k stroke samples -> SurfacePoints with the bones (exact sub-pixel
  rays / the containing pixel's G-buffer entry), host results included.

Prints ``name.metric value`` lines, then ratios (> 1: the peer is slower).

    python bench/bench_gbuffer.py [--device cpu] [--device cuda:0] [--triangles 1000000]
                                  [--width 1920 --height 1080] [--repeats 7] [--samples 1000] [--threads N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import fmt_ms, machine

from warpdeform.device import init_warp, launch_range, resolve_device, to_device
from warpdeform.kernels.sketch.gbuffer import render_gbuffer_kernel
from warpdeform.sketch import RasterQuery, SketchCamera
from warpdeform.sketch.gbuffer import put_camera


def torus(triangles: int, major: float = 1.0, minor: float = 0.35):
    """(points (n, 3) float64, faces (m, 3) int32) of a closed torus with about ``triangles`` faces, its
    rings twice as many as its segments."""
    segments = max(3, round(np.sqrt(triangles / 4.0)))
    rings = max(3, round(triangles / (2.0 * segments)))
    theta = np.linspace(0.0, 2 * np.pi, rings, endpoint=False)[:, None]
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)[None, :]
    radius = major + minor * np.cos(phi)
    points = np.stack(np.broadcast_arrays(radius * np.cos(theta), minor * np.sin(phi), radius * np.sin(theta)),
                      axis=-1).reshape(-1, 3)
    ring, segment = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a = ring * segments + segment
    b = ((ring + 1) % rings) * segments + segment
    c = ((ring + 1) % rings) * segments + (segment + 1) % segments
    d = ring * segments + (segment + 1) % segments
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return points, faces.astype(np.int32)


def wobble(points: np.ndarray, phase: float) -> np.ndarray:
    """A smooth non-rigid displacement (every BVH box changes)."""
    return points + 0.05 * np.sin(4.0 * points[:, [1, 2, 0]] + phase)


def interleaved(cases: dict, *, repeats: int, device) -> dict:
    """Median / min / max seconds per call of each case, the cases timed in turn within every round (so a
    neighbour's load on a shared machine lands on all of them alike, and the ratios stay fair)."""
    samples = {name: [] for name in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            started = time.perf_counter()
            fn()
            wp.synchronize_device(device)
            samples[name].append(time.perf_counter() - started)
    return {name: {"median": statistics.median(values), "min": min(values), "max": max(values)}
            for name, values in samples.items()}


def bench_device(device, args) -> None:
    points, faces = torus(args.triangles)
    tag = f"gbuffer{args.width}x{args.height}.{len(faces) // 1000}k.{device}"
    camera = SketchCamera.look_at([0.0, 1.25, 2.05], [0.0, 0.0, 0.0], (0.0, 1.0, 0.0), np.radians(45.0),
                                  (args.width, args.height))
    frames_host = [wobble(points, phase) for phase in (0.0, 0.7, 1.4, 2.1)]
    frames = [to_device(frame, wp.vec3, device) for frame in frames_host]
    started = time.perf_counter()
    query = RasterQuery(points, faces, device=device)
    wp.synchronize_device(device)
    build_s = time.perf_counter() - started
    print(f"# {tag}: {len(points)} points, {len(faces)} triangles, first BVH build {build_s:.3f} s", flush=True)
    gbuffer = query.render(camera)  # warm-up: module load, first launch
    query.update(frames[0])
    query.render(camera, out=gbuffer)
    faces_out = query.render_faces(camera)
    wp.synchronize_device(device)
    coverage = float(gbuffer.hit_mask.mean())
    counter = iter(range(10**9))

    def frame():
        query.update(frames[next(counter) % len(frames)])
        query.render(camera, out=gbuffer)

    def refit():
        query.update(frames[next(counter) % len(frames)])

    def upload_refit():
        query.update(frames_host[next(counter) % len(frames_host)])

    def rebuild_frame():
        # The peer: a fresh wp.Mesh (BVH build) of the frame's points instead of the refit, then the same
        # render kernel into the same buffers.
        rebuilt = wp.Mesh(points=frames[next(counter) % len(frames)], indices=query._indices)
        launch_range(render_gbuffer_kernel, args.width * args.height, [rebuilt.id, put_camera(camera)],
                     [gbuffer.face_array, gbuffer.barycentric_array, gbuffer.depth_array, gbuffer.position_array,
                      gbuffer.normal_array], device)

    cases = {
        "frame": frame,
        "refit": refit,
        "upload_refit": upload_refit,
        "render": lambda: query.render(camera, out=gbuffer),
        "faces_only": lambda: query.render_faces(camera, faces_out),
        "rebuild_frame": rebuild_frame,
    }
    results = interleaved(cases, repeats=args.repeats, device=device)
    query.update(frames[0])
    gbuffer = query.render(camera)
    rng = np.random.default_rng(0)
    # Stroke samples: a wavy line across the torus (most hit, some in the hole and the background).
    x = np.linspace(0.05, 0.95, args.samples) * args.width
    samples = np.stack([x, args.height * (0.5 + 0.3 * np.sin(x / args.width * 6.0))], axis=1)
    samples += rng.uniform(-0.5, 0.5, samples.shape)
    vertex_bone = (np.arange(len(points)) // 1000).astype(np.int32)
    surface = gbuffer.lookup(samples, vertex_bone=vertex_bone)
    results.update(interleaved({f"lookup_{mode}": lambda m=mode: gbuffer.lookup(samples, vertex_bone=vertex_bone,
                                                                                  mode=m)
                                for mode in ("ray", "texel")}, repeats=3 * args.repeats, device=device))
    for key, stats in results.items():
        print(f"{tag}.{key}.ms {stats['median'] * 1e3:.4f}    # {fmt_ms(stats)}")
    print(f"{tag}.coverage {coverage:.3f}    # fraction of pixels that hit")
    print(f"{tag}.lookup_hits {int(surface.hit.sum())}    # of {args.samples} samples")
    print(f"{tag}.ratio.faces_only_over_render {results['faces_only']['median'] / results['render']['median']:.3f}")
    print(f"{tag}.ratio.rebuild_frame_over_frame "
          f"{results['rebuild_frame']['median'] / results['frame']['median']:.2f}")
    sys.stdout.flush()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", action="append", default=None, help="cpu (default), cuda:0; repeatable")
    parser.add_argument("--triangles", type=int, default=1_000_000)
    parser.add_argument("--width", type=int, default=1920)
    parser.add_argument("--height", type=int, default=1080)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--threads", type=int, default=None, help="CPU threads for the per-pixel launches")
    args = parser.parse_args()
    if args.threads is not None:
        os.environ["WARPDEFORM_CPU_THREADS"] = str(args.threads)
    init_warp()
    for name in args.device or ["cpu"]:
        device = resolve_device(name)
        print(f"# machine: {machine()}; device: {device} ({getattr(device, 'name', '')})", flush=True)
        bench_device(device, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
