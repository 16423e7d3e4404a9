"""Per-frame deformation: our attach, lbs and dqs Warp deformers against UsdSkel's own skinning.

Peers, measured in the same run on the same data: ``UsdSkel.SkinPointsLBS`` with Matrix4f transforms
(``inSerial=False``, the fastest USD path, and ``inSerial=True``) and ``UsdSkel.SkinPoints`` with
dualQuaternion (``inSerial=False``). Meshes: CesiumMan (if WARPDEFORM_ASSETS is set) and synthetic
100 k / 1 M points with 50 joints and 4 influences.

Our figure is one ``Deformer.deform()`` call: the joint-transform upload, the pose kernels, the vertex
kernel and a device synchronise; the download to host is timed separately. ``attach`` runs the default
settings (S2 smoothing, twist split, length adjustment, crease rigidity); ``attach_rigid`` is the
issue-2 model (rigid bones, no smoothing), for comparison.
The peer's figure is the skinning call alone, on a fresh copy of the rest points made outside the timed
region (the call skins in place). Prints ``name.metric value`` lines, then ratios (peer time / ours:
> 1 means we are faster).

    python bench/bench_deform.py [--device cpu|cuda:0] [--sizes 100000,1000000] [--threads N]
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from pxr import Gf, UsdSkel, Vt

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import fmt_ms, machine, measure, random_rigid_pose, synthetic_rig

import warpdeform as wd
from warpdeform.device import init_warp, resolve_device
from warpdeform.rig import skinning_transforms


def cases(sizes: list[int]):
    assets = os.environ.get("WARPDEFORM_ASSETS")
    if assets and os.path.isfile(os.path.join(assets, "CesiumMan.usdz")):
        source = wd.SkelStage(os.path.join(assets, "CesiumMan.usdz"))
        rig = source.rigs[0]
        poses = [source.joint_transforms(0, t) for t in (5.0, 10.0, 20.0, 30.0)]
        yield "cesiumman", rig.skeleton, rig.meshes[0], poses
    for size in sizes:
        skeleton, mesh = synthetic_rig(size)
        yield f"synthetic{size // 1000}k", skeleton, mesh, [random_rigid_pose(skeleton, s) for s in range(4)]


def bench_case(name, skeleton, mesh, poses, device, args) -> None:
    n = mesh.point_count
    calls = max(3, min(200, 2_000_000 // max(n, 1)))
    results = {}
    rigid = wd.AttachmentSettings(smoothing="none", split_twist=False, length_adjust=False, crease_width=0.0)
    for method in ("attach", "attach_rigid", "lbs", "dqs"):
        settings = rigid if method == "attach_rigid" else None
        deformer = wd.make_deformer(method.split("_")[0], skeleton, mesh, settings=settings, device=device,
                                    threads=args.threads)
        deformer.deform(poses[0])  # warm-up: module load, first launch
        frame = iter(range(10**9))
        results[method] = measure(lambda d=deformer, f=frame: d.deform(poses[next(f) % len(poses)]),
                                  repeats=args.repeats, calls=calls, sync_device=device)
        if method == "attach":
            results["download"] = measure(deformer.download, repeats=args.repeats, calls=calls)

    # UsdSkel peers on the same rest points, influences and pose.
    skinning = skinning_transforms(skeleton.joint_bind, poses[1])
    xforms_f = Vt.Matrix4fArray([Gf.Matrix4f(m.tolist()) for m in skinning])
    xforms_d = Vt.Matrix4dArray([Gf.Matrix4d(m.tolist()) for m in skinning])
    indices = Vt.IntArray.FromNumpy(mesh.joint_indices.ravel().astype(np.int32))
    weights = Vt.FloatArray.FromNumpy(mesh.joint_weights.ravel().astype(np.float32))
    k = mesh.joint_indices.shape[1]
    rest = Vt.Vec3fArray.FromNumpy(mesh.points)
    bind_f, bind_d = Gf.Matrix4f(mesh.geom_bind.tolist()), Gf.Matrix4d(mesh.geom_bind.tolist())

    def fresh():
        return Vt.Vec3fArray(rest)

    def lbs(points, serial):
        return UsdSkel.SkinPointsLBS(bind_f, xforms_f, indices, weights, k, points, serial)

    def dqs(points):
        return UsdSkel.SkinPoints(UsdSkel.Tokens.dualQuaternion, bind_d, xforms_d, indices, weights, k, points, False)

    results["usd_lbs_parallel"] = measure(lambda p: lbs(p, False), repeats=args.repeats, calls=calls, setup=fresh)
    results["usd_lbs_serial"] = measure(lambda p: lbs(p, True), repeats=args.repeats, calls=calls, setup=fresh)
    results["usd_dqs_parallel"] = measure(dqs, repeats=args.repeats, calls=calls, setup=fresh)
    for key, stats in results.items():
        print(f"{name}.{key}.ms {stats['median'] * 1e3:.4f}    # {fmt_ms(stats)}, {n} points")
    peer = results["usd_lbs_parallel"]["median"]
    for method in ("attach", "attach_rigid", "lbs"):
        print(f"{name}.ratio.usd_lbs_parallel_over_{method} {peer / results[method]['median']:.2f}")
    print(f"{name}.ratio.usd_lbs_serial_over_attach {results['usd_lbs_serial']['median'] / results['attach']['median']:.2f}")
    print(f"{name}.ratio.usd_dqs_parallel_over_dqs {results['usd_dqs_parallel']['median'] / results['dqs']['median']:.2f}")
    sys.stdout.flush()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sizes", default="100000,1000000")
    parser.add_argument("--threads", type=int, default=None, help="CPU threads for our launches (default: all usable)")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    init_warp()
    device = resolve_device(args.device)
    print(f"# machine: {machine()}; device: {device} ({getattr(device, 'name', '')})")
    sizes = [int(s) for s in args.sizes.split(",") if s]
    for name, skeleton, mesh, poses in cases(sizes):
        bench_case(name, skeleton, mesh, poses, device, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
