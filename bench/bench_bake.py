"""Whole bakes: ``warpdeform.bake`` (``warpdeform.jobs.bake``) against ``UsdSkel.BakeSkinning``, in process, warm caches.

Cases: CesiumMan (3273 points, 48 frames) and a dense version of the packaged arm (``--dense-points``,
default about 250 k points, no authored normals unless ``--face-varying``, 48 frames), generated into a
temporary folder.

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
import importlib
import os
import statistics
import sys
import tempfile
import time

from pxr import Gf, Sdf, Usd, UsdSkel

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import machine

import warpdeform as wd
from warpdeform.cli import example_path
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


def dense_arm(folder: str, points: int, *, frames: int | None = None, name: str = "dense_arm",
              face_varying: bool = False) -> str:
    """The packaged arm's skeleton and animation around one dense tube (no normals), written to ``folder``;
    with ``frames``, the animation stretched over that many frames (the range 1 to ``frames``); with
    ``face_varying``, faceVarying ``primvars:normals`` (each corner's radial direction, not indexed), as
    exporters write them for production characters."""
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
    if face_varying:
        radial = tube[indices] * np.array([0.0, 1.0, 1.0])
        radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-12)
        spec["meshes"][0].update(normals=radial.astype(np.float32), normals_interpolation="faceVarying",
                                 normals_primvar=True)
    spec["skeleton_xform"] = None
    spec.pop("comment")
    if frames is not None:
        first, last = spec["time_range"]
        animation = spec["animation"]
        animation["times"] = 1.0 + (np.asarray(animation["times"], float) - first) * (frames - 1) / (last - first)
        spec["time_range"] = (1.0, float(frames))
    path = os.path.join(folder, f"{name}.usdc")
    author_skinned_stage(path, **spec)
    return path


def _discard(path: str) -> None:
    """Remove a measured bake's output (and its clip folder): a 1 M-point x 500-frame layer is 6 GB."""
    import shutil

    shutil.rmtree(path + ".clips", ignore_errors=True)
    if os.path.exists(path):
        os.remove(path)


def run_case(name: str, asset: str, scratch: str, args) -> None:
    results: dict[str, list[float]] = {"usdskel_bake": []}
    methods = ("attach", "lbs", "dqs")
    # Warm-up (kernel modules, caches): on the asset itself, or for the heavy cases on the packaged example
    # (the same kernels; a 1 M x 500 warm-up would double the run).
    warm_input = example_path() if getattr(args, "heavy", False) else asset
    for method in methods:
        results[f"warpdeform_{method}"] = []
        wd.bake(warm_input, os.path.join(scratch, "warm.usdc"), method=method, device=args.device, force=True)
    # A TD's second shot: the binding stored once by `warpdeform bind` (not timed), the bake reads it.
    stored = os.path.join(scratch, f"{name}.binding.usdc")
    wd.bind_layer(asset, stored, device=args.device, force=True)
    results["warpdeform_attach_stored"] = []
    # The same lbs bake written as value clips of 12 samples (issue 14): the cost of streaming the output.
    results["warpdeform_lbs_clips"] = []
    wd.bake(warm_input, os.path.join(scratch, "warm_clips.usdc"), method="lbs", device=args.device, clip_frames=12,
            force=True)
    _discard(os.path.join(scratch, "warm.usdc"))
    _discard(os.path.join(scratch, "warm_clips.usdc"))
    reports = {}

    def timed(key, run, output):
        started = time.perf_counter()
        result = run(output)
        results[key].append(time.perf_counter() - started)
        _discard(output)
        return result

    for i in range(args.repeats):
        timed("usdskel_bake", lambda out: peer_bake(asset, out) and None, os.path.join(scratch, f"{name}_peer{i}.usdc"))
        for method in methods:
            reports[method] = timed(f"warpdeform_{method}",
                                    lambda out, m=method: wd.bake(asset, out, method=m, device=args.device),
                                    os.path.join(scratch, f"{name}_{method}{i}.usdc"))
        timed("warpdeform_attach_stored", lambda out: wd.bake(stored, out, device=args.device),
              os.path.join(scratch, f"{name}_stored{i}.usdc"))
        timed("warpdeform_lbs_clips", lambda out: wd.bake(asset, out, method="lbs", device=args.device, clip_frames=12),
              os.path.join(scratch, f"{name}_clips{i}.usdc"))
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
    parser.add_argument("--crowd", type=int, default=0,
                        help="also a crowd stage of N references to the packaged arm (the issue's 100); 0 skips it")
    parser.add_argument("--big-points", type=int, default=0,
                        help="also a generated character of this many points (the issue's 1 M); 0 skips it")
    parser.add_argument("--big-frames", type=int, default=500, help="frames of the --big-points character")
    parser.add_argument("--heavy-repeats", type=int, default=1, help="repeats of the crowd and big cases")
    parser.add_argument("--author-thread", action="store_true",
                        help="author on the bake's writer thread (warpdeform.jobs.bake.AUTHOR_IN_THREAD)")
    parser.add_argument("--face-varying", action="store_true",
                        help="the dense and --big-points tubes author faceVarying primvars:normals (one per corner)")
    parser.add_argument("--flat-normals", action="store_true",
                        help="write faceVarying normals flat, one per corner (warpdeform.deform.geometry.INDEXED_NORMALS off)")
    args = parser.parse_args()
    init_warp()
    if args.author_thread:
        importlib.import_module("warpdeform.jobs.bake").AUTHOR_IN_THREAD = True
    if args.flat_normals:
        importlib.import_module("warpdeform.deform.geometry").INDEXED_NORMALS = False
    print(f"# machine: {machine()}; device: {args.device}; writer thread: {args.author_thread}; "
          f"faceVarying normals: {'flat' if args.flat_normals else 'indexed'}")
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
        face_varying = getattr(args, "face_varying", False)
        if args.dense_points:
            run_case("dense_arm", dense_arm(scratch, args.dense_points, face_varying=face_varying), scratch, args)
        heavy = argparse.Namespace(**{**vars(args), "repeats": getattr(args, "heavy_repeats", 1), "heavy": True})
        if getattr(args, "crowd", 0):
            run_case(f"crowd{args.crowd}", crowd_stage(scratch, args.crowd), scratch, heavy)
        if getattr(args, "big_points", 0):
            run_case(f"big{args.big_points // 1000}k_{args.big_frames}f",
                     dense_arm(scratch, args.big_points, frames=args.big_frames, name="big_arm",
                               face_varying=face_varying), scratch, heavy)


def crowd_stage(folder: str, count: int) -> str:
    """A stage of ``count`` characters: references to the packaged arm, 10 units apart (each its own
    SkelRoot, skeleton and animation), with the arm's 48-frame range."""
    import shutil

    from warpdeform.usd import author_crowd_stage

    shutil.copy(example_path(), os.path.join(folder, "crowd_arm.usda"))
    path = os.path.join(folder, f"crowd{count}.usda")
    author_crowd_stage(path, "crowd_arm.usda", count)
    return path


if __name__ == "__main__":
    raise SystemExit(main())
