"""Joint-quality tables: attachment variants, LBS and DQS on the synthetic rigs and CesiumMan.

Writes the measured tables of docs/JOINTS.md (``--output``, default stdout). Every number comes from
running the product's deformers and ``warpdeform.quality`` on the rigs of ``warpdeform.rigs.synthetic``
(METHOD.md R1, R1b, R2; LBS/DQS weights blend across +-1 limb radius, METHOD.md's baselines) and,
when WARPDEFORM_ASSETS is set, on CesiumMan's walk.

    python bench/joint_quality.py [--output docs/JOINTS_TABLES.md] [--device cpu]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from datetime import date

import numpy as np

import warpdeform as wd
from warpdeform.binding import bind_closest
from warpdeform.deform import AttachmentDeformer, resolve_influence
from warpdeform.device import init_warp
from warpdeform.quality import joint_zones, measure_pose, self_intersections, turning_angles
from warpdeform.rigs import (
    CYLINDER_POSES,
    FINGER_POSES,
    TAPERED_POSES,
    cylinder_elbow,
    finger_rig,
    tapered_arm,
)

S = wd.AttachmentSettings
VARIANTS = {
    "attach (default)": S(),
    "attach S2+LA, no crease": S(crease_width=0.0),
    "attach S2": S(crease_width=0.0, length_adjust=False),
    "attach S1+LA": S(smoothing="s1", crease_width=0.0),
    "attach rigid": S(smoothing="none", split_twist=False, length_adjust=False, crease_width=0.0),
}


def _build(spec):
    from warpdeform.types import Skeleton, SkinnedMesh

    mesh = spec["meshes"][0]
    names = spec["joint_names"]
    parents = np.array([-1] + [names.index(n.rsplit("/", 1)[0]) for n in names[1:]], np.int32)
    skeleton = Skeleton("/Rig/Skeleton", names, parents, spec["joint_bind"])
    skinned = SkinnedMesh("/Rig/Skin", np.asarray(mesh["points"], np.float32), mesh["face_vertex_counts"],
                          mesh["face_vertex_indices"], False, np.eye(4), mesh["joint_indices"], mesh["joint_weights"])
    return skeleton, skinned


def _pose(spec, frame):
    """Joint-to-skeleton transforms of a synthetic stage's frame (index into its animation)."""
    from warpdeform.rigs import rotation_matrix

    anim = spec["animation"]
    names = spec["joint_names"]
    parents = [-1] + [names.index(n.rsplit("/", 1)[0]) for n in names[1:]]
    skel = np.empty((len(names), 4, 4))
    for j, p in enumerate(parents):
        x, y, z, w = anim["rotations"][frame][j]
        angle = 2 * math.atan2(math.sqrt(x * x + y * y + z * z), w)
        local = rotation_matrix([x, y, z], angle) if angle != 0 else np.eye(4)
        local[3, :3] = anim["translations"][frame][j]
        skel[j] = local if p < 0 else local @ skel[p]
    return skel


def _convex_tip(points, posed, zone, bend_axis):
    """Turning angle of the bend-plane profile on the outside of a bend about z (rest line y = -r, z = 0)."""
    if bend_axis != "z":
        return math.nan
    line = np.zeros(len(points), bool)
    line[zone.vertices] = True
    line &= (np.abs(points[:, 2]) < 1e-9) & (points[:, 1] < 0)
    if line.sum() < 3:
        return math.nan
    order = np.argsort(points[line, 0])
    return float(turning_angles(posed[line][order]).max())


def rig_rows(spec, poses, methods, device, bend_axes):
    skeleton, mesh = _build(spec)
    rest = mesh.points.astype(np.float64)
    triangles = mesh.triangles()
    binding = bind_closest(rest, skeleton, device=device)
    zones = joint_zones(binding, skeleton, triangles, influence=resolve_influence(skeleton, binding, {}))
    rest_pairs = self_intersections(rest, triangles, device=device)
    rows = []
    for method, settings in methods.items():
        if method in ("lbs", "dqs"):
            deformer = wd.make_deformer(method, skeleton, mesh, device=device)
        else:
            deformer = wd.make_deformer("attach", skeleton, mesh, binding=binding, settings=settings, device=device)
        for frame, pose_name in enumerate(poses):
            if pose_name == "rest":
                continue
            pose = _pose(spec, frame)
            if hasattr(deformer, "reset_history"):
                deformer.reset_history()
            deformer.deform(pose)
            posed = deformer.download().astype(np.float64).copy()
            metrics = measure_pose(rest, posed, triangles, skeleton, binding, pose, zones, rest_pairs=rest_pairs,
                                   device=device)
            moved = [z for z in metrics.zones if np.abs(pose[z.joint] - skeleton.joint_bind[z.joint] @ np.linalg.inv(
                skeleton.joint_bind[skeleton.joint_parent[z.joint]]) @ pose[skeleton.joint_parent[z.joint]]).max() > 1e-9]
            moved = moved or metrics.zones
            worst = max(moved, key=lambda z: abs(z.volume_change))
            tips = [_convex_tip(rest, posed, next(zz for zz in zones if zz.joint == z.joint), bend_axes.get(pose_name, ""))
                    for z in moved]
            rows.append({
                "method": method, "pose": pose_name, "zone_volume": worst.volume_change,
                "convex_bulge": max((z.convex_bulge for z in moved), default=math.nan),
                "bulge": max(z.bulge for z in moved), "min_radius": min(z.min_radius_ratio for z in moved),
                "tip": max((t for t in tips if not math.isnan(t)), default=math.nan),
                "convex_crease": max(z.convex_crease for z in moved),
                "same_side": metrics.same_side_pairs, "cross_joint": metrics.cross_joint_pairs,
            })
    return rows


def _fmt(value, kind):
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if kind == "pct":
        return f"{100 * value:+.2f} %"
    if kind == "deg":
        return f"{value:.1f}"
    if kind == "int":
        return f"{int(value)}"
    return f"{value:+.3f}" if kind == "signed" else f"{value:.3f}"


COLUMNS = [("zone_volume", "zone volume (/ 2 pi r^3)", "pct"), ("convex_bulge", "convex bulge", "signed"),
           ("bulge", "bulge anywhere", "signed"), ("min_radius", "min radius ratio", "plain"),
           ("tip", "tip turning (deg)", "deg"), ("convex_crease", "convex crease (deg)", "deg"),
           ("same_side", "same-side folds", "int"), ("cross_joint", "cross-joint contact", "int")]


def table(rows, poses):
    lines = ["| pose | method | " + " | ".join(label for _, label, _ in COLUMNS) + " |",
             "| --- | --- | " + " | ".join("---" for _ in COLUMNS) + " |"]
    for pose in poses:
        for row in (r for r in rows if r["pose"] == pose):
            lines.append(f"| {pose} | {row['method']} | " + " | ".join(_fmt(row[key], kind) for key, _, kind in COLUMNS) + " |")
    return "\n".join(lines)


def crease_sweep(device):
    spec = cylinder_elbow()
    skeleton, mesh = _build(spec)
    rest = mesh.points.astype(np.float64)
    triangles = mesh.triangles()
    binding = bind_closest(rest, skeleton, device=device)
    zones = joint_zones(binding, skeleton, triangles)
    from warpdeform.rigs import rotation_matrix

    lines = ["| crease width | " + " | ".join(f"bend {a}" for a in (30, 60, 90, 120, 135, 150)) + " |",
             "| --- | " + " | ".join("---" for _ in range(6)) + " |"]
    for width in (0.0, 0.15, 0.2, 0.25, 0.3, 0.4, 0.6, 1.0):
        deformer = AttachmentDeformer(skeleton, binding, settings=S(crease_width=width), device=device)
        cells = []
        for angle in (30, 60, 90, 120, 135, 150):
            pose = skeleton.joint_bind.copy()
            rot = rotation_matrix([0, 0, 1], math.radians(angle))
            pose[1] = rot @ skeleton.joint_bind[1]
            pose[1][3, :3] = skeleton.joint_bind[1][3, :3]
            pose[2] = skeleton.joint_bind[2] @ np.linalg.inv(skeleton.joint_bind[1]) @ pose[1]
            deformer.reset_history()
            deformer.deform(pose)
            m = measure_pose(rest, deformer.download().astype(np.float64), triangles, skeleton, binding, pose, zones,
                             device=device)
            z = m.zones[0]
            cells.append(f"{100 * z.volume_change:+.2f} % / {m.cross_joint_pairs} / {m.same_side_pairs}")
        lines.append(f"| {width:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def cesiumman(device):
    folder = os.environ.get("WARPDEFORM_ASSETS")
    if not folder or not os.path.isfile(os.path.join(folder, "CesiumMan.usdz")):
        return None
    from warpdeform.jobs import compare, format_table

    report = compare(os.path.join(folder, "CesiumMan.usdz"), device=device)
    mesh = report["meshes"][0]
    lines = ["| method | whole-mesh volume change per frame: min | max | mean | std | mean distance to lbs outside zones |",
             "| --- | --- | --- | --- | --- | --- |"]
    for method, data in mesh["methods"].items():
        v = 100 * np.array(data["volume_change_per_frame"])
        lines.append(f"| {method} | {v.min():+.2f} % | {v.max():+.2f} % | {v.mean():+.2f} % | {v.std():.2f} % | "
                     f"{data['summary']['distance_to_lbs_mean']:.5f} |")
    return "\n".join(lines), format_table(report)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--output")
    args = parser.parse_args()
    init_warp()
    methods = {**VARIANTS, "lbs": None, "dqs": None}
    out = [f"<!-- generated by bench/joint_quality.py on {date.today().isoformat()}; do not edit by hand -->", ""]
    z = {"bend 90": "z", "bend 135": "z", "bend 90 (wide axis)": "z", "bend 135 (wide axis)": "z"}
    out += ["### Capped two-bone cylinder (METHOD.md R1: r = 1, bones 4 long, L = 1.5 r by default)", "",
            table(rig_rows(cylinder_elbow(), list(CYLINDER_POSES), methods, args.device, z), list(CYLINDER_POSES)[1:]), ""]
    out += ["### Tapered elliptic arm (R1b: section 1.0 x 0.6, radius 1 -> 0.6)", "",
            table(rig_rows(tapered_arm(), list(TAPERED_POSES), methods, args.device, z), list(TAPERED_POSES)[1:]), ""]
    out += ["### Three-bone finger (R2: phalanges 2.2 / 1.5 / 1.1, radius 0.5 -> 0.4); worst moved joint per pose", "",
            table(rig_rows(finger_rig(), list(FINGER_POSES), methods, args.device, {}), list(FINGER_POSES)[1:]), ""]
    out += ["### Crease width sweep on the cylinder: zone volume / cross-joint contact pairs / same-side folds", "",
            crease_sweep(args.device), ""]
    cesium = cesiumman(args.device)
    if cesium:
        out += ["### CesiumMan walk (48 frames)", "", cesium[0], "", "`warpdeform compare CesiumMan.usdz`:", "", "```",
                cesium[1], "```", ""]
    text = "\n".join(out)
    if args.output:
        with open(args.output, "w") as handle:
            handle.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
