"""Stored surface edits (SKETCH.md 6.6) in ``warpdeform.bake``: per-frame time with and without them.

The issue's target: applying stored edits adds at most 10 % to a bake's per-frame time. Each case bakes
the asset as it is and a layer over it holding edits on every mesh (made here, not timed), with the
default method (``attach``) and with ``lbs``; the per-frame time is the report's ``seconds_frames`` /
``sample_count`` (deform, edits, normals, extents, authoring). Edit layouts: ``roi10`` one edit over 10 %
of each mesh's vertices (the nearest to a random one: a sculpted region), ``all`` three edits over every vertex (the worst case: three
full-mesh launches and a frame for every vertex). Kernels are loaded by a warm-up bake of each first.
Prints ``name.metric value`` lines (medians over ``--repeats``, runs interleaved, and the added
percentage of the minima too).

    WARPDEFORM_ASSETS=../shared/assets python bench/bench_edits.py [--device cpu] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys

import numpy as np
from pxr import Sdf

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_bake import run_bake_inputs
from common import machine

import warpdeform as wd
from warpdeform.device import init_warp
from warpdeform.sketch.edits import SurfaceEditLayer
from warpdeform.usd import SkelStage, write_surface_edits


def edited_layer(asset: str, output: str, layout: str, seed: int = 0) -> str:
    """A layer over ``asset`` holding random surface edits on every skinned mesh (``layout``: roi10, all)."""
    rng = np.random.default_rng(seed)
    source = SkelStage(asset)
    layer = Sdf.Layer.CreateNew(output)
    layer.subLayerPaths.append(asset)
    root = Sdf.Layer.FindOrOpen(asset)
    layer.startTimeCode, layer.endTimeCode = root.startTimeCode, root.endTimeCode
    layer.timeCodesPerSecond, layer.framesPerSecond = root.timeCodesPerSecond, root.framesPerSecond
    for key in ("upAxis", "metersPerUnit"):
        if root.pseudoRoot.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, root.pseudoRoot.GetInfo(key))
    if root.defaultPrim:
        layer.defaultPrim = root.defaultPrim
    for rig in source.rigs:
        for mesh in rig.meshes:
            n = mesh.point_count
            if layout == "roi10":
                # A sculpted region: the 10 % of the vertices nearest a random one (as a geodesic ROI is).
                rest = mesh.points
                seed_point = rest[rng.integers(n)]
                ids = [np.sort(np.argsort(np.linalg.norm(rest - seed_point, axis=1))[: max(n // 10, 1)])]
            else:
                ids = [np.arange(n)] * 3
            edits = [SurfaceEditLayer(f"edit{e}", v.astype(np.int32), rng.normal(scale=1e-3, size=(len(v), 3)))
                     for e, v in enumerate(ids)]
            write_surface_edits(layer, mesh.path, edits)
    layer.Save()
    return output


def run_case(name: str, asset: str, scratch: str, args) -> None:
    inputs = {"plain": asset}
    for layout in ("roi10", "all"):
        inputs[layout] = edited_layer(asset, os.path.join(scratch, f"{name}_{layout}.usdc"), layout)
    for method in ("attach", "lbs"):
        per_frame: dict[str, list[float]] = {key: [] for key in inputs}
        for path in inputs.values():  # warm-up: kernel modules, caches
            wd.bake(path, os.path.join(scratch, "warm.usdc"), method=method, device=args.device, force=True)
        report = None
        for _ in range(args.repeats):
            for key, path in inputs.items():
                report = wd.bake(path, os.path.join(scratch, f"{name}_{key}.baked.usdc"), method=method,
                                 device=args.device, force=True)
                per_frame[key].append(report.seconds_frames / report.sample_count)
        print(f"# {name} {method}: {report.point_count} points x {report.sample_count} samples")
        plain = statistics.median(per_frame["plain"])
        for key, values in per_frame.items():
            print(f"{name}.{method}.{key}.ms_per_frame {statistics.median(values) * 1e3:.3f}    "
                  f"# [{min(values) * 1e3:.3f}-{max(values) * 1e3:.3f}]")
        for key in ("roi10", "all"):
            print(f"{name}.{method}.{key}.added_percent {100.0 * (statistics.median(per_frame[key]) / plain - 1.0):.1f}")
            # The fastest runs: on a shared machine other work only adds time, so the minima compare best.
            print(f"{name}.{method}.{key}.added_percent_of_min "
                  f"{100.0 * (min(per_frame[key]) / min(per_frame['plain']) - 1.0):.1f}")
        sys.stdout.flush()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--dense-points", type=int, default=100_000, help="0 skips the dense case")
    args = parser.parse_args()
    init_warp()
    print(f"# machine: {machine()}; device: {args.device}")
    run_bake_inputs(run_case, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
