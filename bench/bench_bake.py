"""Whole bakes: ``warpdeform.bake`` (``warpdeform.jobs.bake``) against ``UsdSkel.BakeSkinning``, in process, warm caches.

Cases: CesiumMan (3273 points, 48 frames) and a dense version of the packaged arm (``--dense-points``,
default about 250 k points, no authored normals, 48 frames), generated into a temporary folder.

Both sides do the full job from a file to a saved file: open the stage, compute every sample, save.
- peer: a new root layer that sublayers the asset, ``UsdSkel.BakeSkinning(stage.Traverse(), interval)``,
  ``Save()`` (usdc). It writes points and extents (its normals stay stale: the asset authors
  ``primvars:normals``, which BakeSkinning does not deform) and leaves skinning bound;
- ours: ``warpdeform.bake(...)`` (usdc), which also recomputes the normals and switches skinning off;
  ``attach`` binds every mesh with the default mode inside the bake, ``attach_stored`` bakes a layer
  holding the binding (made once by ``warpdeform.bind_layer``, not timed), as a TD's later shots do;
  ``lbs_clips`` is the lbs bake written as value clips of 12 samples (``clip_frames=12``).
Kernel modules are loaded by a warm-up bake first (the cold compile is a one-off, reported by
bench_deform's first call, not here). Prints ``name.metric value`` lines and the ratio peer / ours.

    WARPDEFORM_ASSETS=../shared/assets python bench/bench_bake.py [--device cpu] [--repeats 7]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

from pxr import Gf, Sdf, Usd, UsdSkel

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import machine

import warpdeform as wd
from warpdeform.device import init_warp


def peer_bake(asset: str, output: str):
    layer = Sdf.Layer.CreateNew(output)
    layer.subLayerPaths.append(asset)
    # The time metadata makes BakeSkinning sample every frame of the range (not only the keys), as ours does.
    source = Sdf.Layer.FindOrOpen(asset)
    layer.startTimeCode, layer.endTimeCode = source.startTimeCode, source.endTimeCode
    layer.timeCodesPerSecond, layer.framesPerSecond = source.timeCodesPerSecond, source.framesPerSecond
    stage = Usd.Stage.Open(layer)
    assert UsdSkel.BakeSkinning(stage.Traverse(), Gf.Interval(stage.GetStartTimeCode(), stage.GetEndTimeCode()))
    layer.Save()
    return stage


def dense_arm(folder: str, points: int) -> str:
    """The packaged arm's skeleton and animation around one dense tube (no normals), written to ``folder``."""
    import numpy as np

    from warpdeform.rigs import tube_mesh, twisting_arm
    from warpdeform.usd import author_skinned_stage

    spec = twisting_arm()
    segments = 512
    rings = max(points // segments, 2)
    x = np.linspace(-0.6, 7.2, rings)
    radius = np.interp(x, [-0.6, 3.0, 5.8, 7.2], [0.55, 0.45, 0.38, 0.3])
    tube, counts, indices, _ = tube_mesh(x, radius, radius, segments)
    elbow = np.clip((tube[:, 0] - 2.4) / 1.2, 0, 1)
    wrist = np.clip((tube[:, 0] - 5.4) / 0.8, 0, 1)
    weights = np.stack([1 - elbow, elbow * (1 - wrist), elbow * wrist], axis=1)
    spec["meshes"] = [{
        "name": "Arm", "points": tube, "face_vertex_counts": counts, "face_vertex_indices": indices,
        "joint_indices": np.tile(np.arange(3, dtype=np.int32), (len(tube), 1)), "joint_weights": weights,
    }]
    spec["skeleton_xform"] = None
    spec.pop("comment")
    path = os.path.join(folder, "dense_arm.usdc")
    author_skinned_stage(path, **spec)
    return path


def run_case(name: str, asset: str, scratch: str, args) -> None:
    results: dict[str, list[float]] = {"usdskel_bake": []}
    methods = ("attach", "lbs", "dqs")
    for method in methods:
        results[f"warpdeform_{method}"] = []
        wd.bake(asset, os.path.join(scratch, "warm.usdc"), method=method, device=args.device, force=True)
    # A TD's second shot: the binding stored once by `warpdeform bind` (not timed), the bake reads it.
    stored = os.path.join(scratch, f"{name}.binding.usdc")
    wd.bind_layer(asset, stored, device=args.device, force=True)
    results["warpdeform_attach_stored"] = []
    # The same lbs bake written as value clips of 12 samples (issue 14): the cost of streaming the output.
    results["warpdeform_lbs_clips"] = []
    wd.bake(asset, os.path.join(scratch, "warm_clips.usdc"), method="lbs", device=args.device, clip_frames=12,
            force=True)
    reports = {}
    for i in range(args.repeats):
        started = time.perf_counter()
        peer_bake(asset, os.path.join(scratch, f"{name}_peer{i}.usdc"))
        results["usdskel_bake"].append(time.perf_counter() - started)
        for method in methods:
            started = time.perf_counter()
            reports[method] = wd.bake(asset, os.path.join(scratch, f"{name}_{method}{i}.usdc"), method=method, device=args.device)
            results[f"warpdeform_{method}"].append(time.perf_counter() - started)
        started = time.perf_counter()
        wd.bake(stored, os.path.join(scratch, f"{name}_stored{i}.usdc"), device=args.device)
        results["warpdeform_attach_stored"].append(time.perf_counter() - started)
        started = time.perf_counter()
        wd.bake(asset, os.path.join(scratch, f"{name}_clips{i}.usdc"), method="lbs", device=args.device, clip_frames=12)
        results["warpdeform_lbs_clips"].append(time.perf_counter() - started)
    methods = (*methods, "attach_stored", "lbs_clips")
    for method in ("attach", "lbs"):
        report = reports[method]
        print(f"# {name}: {report.point_count} points x {report.sample_count} samples; last {method} bake: "
              f"setup {report.seconds_setup * 1e3:.1f} ms, frames {report.seconds_frames * 1e3:.1f} ms, "
              f"save {report.seconds_save * 1e3:.1f} ms")
    for key, values in results.items():
        print(f"{name}.bake.{key}.ms {statistics.median(values) * 1e3:.2f}    # [{min(values) * 1e3:.2f}-{max(values) * 1e3:.2f}]")
    peer = statistics.median(results["usdskel_bake"])
    for method in methods:
        print(f"{name}.bake.ratio.usdskel_over_{method} {peer / statistics.median(results[f'warpdeform_{method}']):.2f}")
    sys.stdout.flush()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--dense-points", type=int, default=250_000, help="0 skips the dense case")
    args = parser.parse_args()
    init_warp()
    print(f"# machine: {machine()}; device: {args.device}")
    run_bake_inputs(run_case, args)
    return 0


def run_bake_inputs(run_case, args) -> None:
    """``run_case(name, path, scratch, args)`` on the bake benchmarks' inputs: CesiumMan from
    ``$WARPDEFORM_ASSETS`` (skipped, said, when absent) and the dense arm of ``args.dense_points``
    points (0 skips it), in a scratch folder removed afterwards."""
    folder = os.environ.get("WARPDEFORM_ASSETS")
    with tempfile.TemporaryDirectory() as scratch:
        if folder and os.path.isfile(os.path.join(folder, "CesiumMan.usdz")):
            run_case("cesiumman", os.path.join(folder, "CesiumMan.usdz"), scratch, args)
        else:
            print("# CesiumMan skipped: WARPDEFORM_ASSETS does not point at the shared assets")
        if args.dense_points:
            run_case("dense_arm", dense_arm(scratch, args.dense_points), scratch, args)


if __name__ == "__main__":
    raise SystemExit(main())
