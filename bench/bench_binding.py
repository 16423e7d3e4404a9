"""Binding: time per mode at 100 k vertices / 50 bones, and binding quality per mode on the failure rigs.

Performance: the 50-bone ``creature`` rig of ``warpdeform.sdf_rigs`` polygonised to ~100 k vertices;
each mode's whole ``warpdeform.binding.bind`` (topology, BVHs, bones, projection, envelopes, repair, smoothing) is
timed after a warm-up (kernel modules loaded), median of ``--repeats``. Peers in the same run on the
same mesh: our closest projection, and one frame of ``UsdSkel.SkinPointsLBS`` (Matrix4f,
``inSerial=False``) with 4 influences, to say what a binding costs in frames of skinning.

Quality (``--quality``): METHOD.md 5.5 metrics for every mode on R3-R6 and the creature: misbound %
of labelled vertices, adjacency violations, gap edges (ratio > 3), t-ordering flips, invisible
attachments; with the default deformation, under test poses, leak (max displacement of the still
limb outside the moved joints' zones / r) and torn edges (stretched beyond 3x); and on the shared
assets (WARPDEFORM_ASSETS), agreement with the artists' weights (the bound bone's driving joint
carries >= 0.25 of the vertex's weight). Written as markdown to ``--tables`` (docs/BINDING_TABLES.md).

    python bench/bench_binding.py [--device cpu|cuda:0] [--repeats 3] [--quality] [--tables docs/BINDING_TABLES.md]
"""

from __future__ import annotations

import argparse
import datetime
import glob
import os
import sys
import time

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import machine

import warpdeform as wd
from warpdeform.binding import MeshTopology, bind, binding_report
from warpdeform.deform import AttachmentDeformer
from warpdeform.device import init_warp, resolve_device
from warpdeform.quality import smoothing_zone_mask
from warpdeform.rigs import armpit, creature, crotch, multi_component, rotation_matrix, touching_fingers
from warpdeform.types import BIND_MODES, DEFAULT_BIND_MODE, Skeleton

X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
D = np.pi / 180
CREATURE_SPACING = 0.0215  # ~100 k vertices



def pose(skeleton: Skeleton, rotations: dict) -> np.ndarray:
    """Joint-to-skeleton transforms with {joint name: (axis, radians)} applied in joint-local frames."""
    local = np.empty_like(skeleton.joint_bind)
    for j, p in enumerate(skeleton.joint_parent):
        rest = skeleton.joint_bind[j] if p < 0 else skeleton.joint_bind[j] @ np.linalg.inv(skeleton.joint_bind[p])
        name = skeleton.joint_names[j].split("/")[-1]
        if name in rotations:
            turn = rotation_matrix(*rotations[name])
            turn[3, :3] = 0.0
            rest = turn @ rest
        local[j] = rest
    world = np.empty_like(local)
    for j, p in enumerate(skeleton.joint_parent):
        world[j] = local[j] if p < 0 else local[j] @ world[p]
    return world


# rig -> [(pose name, {joint: (axis, angle)}, limb that must stay still or None)], METHOD.md section 10
POSES = {
    "crotch": [("hip flex 90", {"hipL": (X, -90 * D)}, 2), ("hip flex 120", {"hipL": (X, -120 * D)}, 2),
               ("split", {"hipL": (Z, -45 * D), "hipR": (Z, 45 * D)}, None), ("knee 90", {"kneeL": (X, 90 * D)}, 2)],
    "armpit": [("abduct 90", {"shoulder": (Z, 90 * D)}, 0), ("abduct 150", {"shoulder": (Z, 150 * D)}, 0),
               ("flex 90", {"shoulder": (X, -90 * D)}, 0), ("adduct 10", {"shoulder": (Z, -10 * D)}, 0),
               ("elbow 120", {"elbow": (X, -120 * D)}, 0)],
    "fingers": [("spread 20", {"a1": (Y, 20 * D)}, 2), ("spread -20", {"a1": (Y, -20 * D)}, 2),
                ("curl a", {"a1": (Z, 60 * D), "a2": (Z, 90 * D), "a3": (Z, 70 * D)}, 2)],
    "multi-component": [("bend 90", {"elbow": (Z, 90 * D)}, None)],
    "creature": [("arm up", {"shoulderL": (Z, 80 * D)}, 2), ("hip flex", {"hipL": (X, -90 * D)}, 4),
                 ("fist", {f"fingerL{f}{k}": (Z, -80 * D) for f in range(4) for k in "ab"}, 2)],
}


def rig_quality(rig, mode: str, device) -> dict:
    skeleton = rig.skeleton()
    started = time.perf_counter()
    binding = bind(rig.points, rig.triangles, skeleton, mode=mode, device=device)
    seconds = time.perf_counter() - started
    limb = rig.joint_limb[binding.bones.bone_joint[binding.vertex_bone]]
    labelled = rig.vertex_limb >= 0
    report = binding_report(binding, rig.points, rig.triangles, device=device)
    edges = MeshTopology.build(len(rig.points), rig.triangles).edges
    rest_length = np.linalg.norm(rig.points[edges[:, 0]] - rig.points[edges[:, 1]], axis=1)
    deformer = AttachmentDeformer(skeleton, binding, device=device)
    leak, torn = 0.0, 0
    short = [name.split("/")[-1] for name in skeleton.joint_names]
    for _, rotations, still in POSES[rig.name]:
        deformer.deform(pose(skeleton, rotations))
        posed = deformer.download().astype(np.float64)
        stretch = np.linalg.norm(posed[edges[:, 0]] - posed[edges[:, 1]], axis=1) / rest_length
        torn = max(torn, int((stretch > 3.0).sum()))
        if still is not None:
            outside = (rig.vertex_limb == still) & ~smoothing_zone_mask(binding, [short.index(n) for n in rotations])
            leak = max(leak, float(np.linalg.norm(posed - rig.points, axis=1)[outside].max(initial=0.0)) / rig.radius)
    return {
        "misbound": float(((limb != rig.vertex_limb) & labelled).sum() / labelled.sum()),
        "violations": report.adjacency_violations, "gaps": report.gap_fraction, "flips": report.t_flips,
        "invisible": report.invisible, "leak": leak, "torn": torn, "edges": report.edge_count, "seconds": seconds,
    }


def asset_quality(mode: str, device) -> list[dict]:
    rows = []
    assets = os.environ.get("WARPDEFORM_ASSETS")
    if not assets:
        return rows
    for path in sorted(glob.glob(os.path.join(assets, "*.usdz"))):
        source = wd.SkelStage(path)
        for rig in source.rigs:
            for mesh in rig.meshes:
                binding = wd.bind_mesh(mesh, rig.skeleton, mode=mode, device=device)
                weight = mesh.joint_weight_matrix(rig.skeleton.joint_count)
                driver = binding.bones.bone_joint[binding.vertex_bone]
                report = binding_report(binding, mesh.points_skel, mesh.triangles(), device=device)
                rows.append({"asset": os.path.basename(path), "mesh": mesh.path.split("/")[-1], "points": mesh.point_count,
                             "agreement": float((weight[np.arange(mesh.point_count), driver] >= 0.25).mean()),
                             "violations": report.adjacency_violations, "gaps": report.gap_fraction,
                             "invisible": report.invisible})
    return rows


def bench_speed(device, repeats: int) -> dict:
    from pxr import Gf, UsdSkel, Vt

    started = time.perf_counter()
    rig = creature(CREATURE_SPACING)
    build_seconds = time.perf_counter() - started
    skeleton = rig.skeleton()
    bones = int((rig.joint_parent >= 0).sum())
    print(f"creature.vertices {len(rig.points)}\ncreature.triangles {len(rig.triangles)}\ncreature.bones {bones}\n"
          f"creature.build_s {build_seconds:.2f}")
    results = {}
    for mode in BIND_MODES:
        if mode == "contract":
            continue  # minutes at this size (sparse LU per iteration); measured on the rigs instead
        bind(rig.points, rig.triangles, skeleton, mode=mode, device=device)  # warm-up
        samples = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            bind(rig.points, rig.triangles, skeleton, mode=mode, device=device)
            wp.synchronize_device(device)
            samples.append(time.perf_counter() - t0)
        results[mode] = float(np.median(samples))
        print(f"bind.{mode}.s {results[mode]:.3f} [{min(samples):.3f}-{max(samples):.3f}]")
    # Peer: one UsdSkel LBS frame on the same points, 4 influences (nearest bones' joints).
    binding = bind(rig.points, rig.triangles, skeleton, mode="closest", device=device)
    driver = binding.bones.bone_joint[binding.vertex_bone]
    parent = np.maximum(skeleton.joint_parent[driver], 0)
    indices = np.stack([driver, parent, driver, parent], axis=1).astype(np.int32)
    weights = np.tile(np.array([0.4, 0.3, 0.2, 0.1], np.float32), (len(driver), 1))
    transforms = Vt.Matrix4fArray([Gf.Matrix4f(*m.ravel().tolist()) for m in np.linalg.inv(skeleton.joint_bind)
                                   @ pose(skeleton, {"shoulderL": (Z, 0.5)})])
    vt_indices, vt_weights = Vt.IntArray.FromNumpy(indices.ravel()), Vt.FloatArray.FromNumpy(weights.ravel())
    rest = Vt.Vec3fArray.FromNumpy(rig.points.astype(np.float32))
    samples = []
    for _ in range(max(repeats, 5)):
        points = Vt.Vec3fArray(rest)
        t0 = time.perf_counter()
        UsdSkel.SkinPointsLBS(Gf.Matrix4f(1.0), transforms, vt_indices, vt_weights, 4, points, False)
        samples.append(time.perf_counter() - t0)
    results["usdskel_lbs_frame"] = float(np.median(samples))
    print(f"peer.usdskel_lbs_frame.s {results['usdskel_lbs_frame']:.4f}")
    default = DEFAULT_BIND_MODE
    print(f"ratio.{default}_over_closest {results[default] / results['closest']:.1f}")
    print(f"ratio.{default}_in_usdskel_frames {results[default] / results['usdskel_lbs_frame']:.0f}")
    return results


def profile_phases(device, repeats: int) -> None:
    """Where the default bind spends its time: each phase's seconds as ``bind(..., timings=...)`` records
    them (warpdeform.binding.BIND_PHASES; the device is synchronised around each phase, so the sum
    exceeds the plain timing), median run of ``repeats`` after a warm-up."""
    rig = creature(CREATURE_SPACING)
    skeleton = rig.skeleton()
    for mode in (DEFAULT_BIND_MODE, "smooth"):
        bind(rig.points, rig.triangles, skeleton, mode=mode, device=device)  # warm-up
        per_run = []
        for _ in range(repeats):
            timings: dict[str, float] = {}
            t0 = time.perf_counter()
            bind(rig.points, rig.triangles, skeleton, mode=mode, device=device, timings=timings)
            wp.synchronize_device(device)
            per_run.append((time.perf_counter() - t0, timings))
        per_run.sort(key=lambda item: item[0])
        total, split = per_run[len(per_run) // 2]
        print(f"profile.{mode}.total_s {total:.3f} " + " ".join(f"{k} {v:.3f}" for k, v in split.items()))


def write_tables(path: str, rows: dict, assets: dict, device) -> None:
    today = datetime.date.today().isoformat()
    lines = [
        "# Binding quality, measured",
        "",
        f"Generated by `bench/bench_binding.py --quality` on {today}, device `{device}` ({machine()}).",
        "Rigs from `warpdeform.sdf_rigs` (METHOD.md section 10); metrics of METHOD.md 5.5. *misbound*: labelled",
        "vertices bound to a bone of another limb; *violations*: edges whose bones share no joint; *gaps*:",
        "edges whose attachments are > 3x farther apart than their vertices; *flips*: same-bone edges with t",
        "running backwards; *invisible*: attachments that do not see their vertex; *leak*: under the test",
        "poses, max displacement of the still limb outside the moved joints' zones, / r; *torn*: most edges",
        "stretched beyond 3x in one pose (default deformation settings).",
        "",
    ]
    for name, by_mode in rows.items():
        first = next(iter(by_mode.values()))
        lines += [f"## {name} ({first['edges']} edges)", "",
                  "| mode | misbound | violations | gaps | flips | invisible | leak / r | torn | bind s |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for mode, q in by_mode.items():
            lines.append(f"| {mode} | {100 * q['misbound']:.3f} % | {q['violations']} | {100 * q['gaps']:.2f} % | {q['flips']} | "
                         f"{q['invisible']} | {q['leak']:.2g} | {q['torn']} | {q['seconds']:.2f} |")
        lines.append("")
    if assets:
        lines += ["## Shared assets: agreement with the artists' weights", "",
                  "Fraction of vertices whose bound bone's driving joint carries at least 0.25 of their weight.", "",
                  "| asset | mesh | points | mode | agreement | violations | gaps | invisible |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for mode, table in assets.items():
            for row in table:
                lines.append(f"| {row['asset']} | {row['mesh']} | {row['points']} | {mode} | {100 * row['agreement']:.1f} % | "
                             f"{row['violations']} | {100 * row['gaps']:.2f} % | {row['invisible']} |")
        lines.append("")
    with open(path, "w") as handle:
        handle.write("\n".join(lines))
    print(f"wrote {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quality", action="store_true", help="also measure binding quality per mode and rig")
    parser.add_argument("--tables", default=None, help="write the quality tables here (markdown)")
    parser.add_argument("--skip-speed", action="store_true")
    parser.add_argument("--profile", action="store_true", help="also time each phase of the default and smooth binds")
    args = parser.parse_args()
    init_warp()
    device = resolve_device(args.device)
    print(f"machine {machine()}\ndevice {device}")
    if not args.skip_speed:
        bench_speed(device, args.repeats)
    if args.profile:
        profile_phases(device, args.repeats)
    if args.quality:
        rigs = {"crotch": crotch(), "armpit": armpit(), "fingers": touching_fingers(), "multi-component": multi_component(),
                "creature": creature(CREATURE_SPACING)}
        rows = {}
        for name, rig in rigs.items():
            rows[name] = {}
            for mode in BIND_MODES:
                if mode == "contract" and len(rig.points) > 70_000:
                    continue
                rows[name][mode] = rig_quality(rig, mode, device)
                q = rows[name][mode]
                print(f"quality.{name}.{mode} misbound {100 * q['misbound']:.3f}% violations {q['violations']} gaps "
                      f"{100 * q['gaps']:.2f}% flips {q['flips']} invisible {q['invisible']} leak {q['leak']:.2g} torn {q['torn']} "
                      f"{q['seconds']:.1f}s", flush=True)
        assets = {mode: asset_quality(mode, device) for mode in ("closest", "visibility", "envelope", "repair", "smooth")}
        if args.tables:
            write_tables(args.tables, rows, assets, device)


if __name__ == "__main__":
    main()
