"""``compare``: joint-quality metrics of attach, lbs and dqs side by side on a USD asset.

For every skinned mesh, every method deforms every sampled frame; the metrics of
:mod:`warpdeform.metrics` are measured in skeleton space against the rest shape, in the joint zones
of the attachment binding (the same zones for every method, so the numbers compare), and summarised
over frames and joints. Nothing is written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from warpdeform.deform import METHODS, make_deformer, resolve_influence
from warpdeform.device import init_warp, resolve_device
from warpdeform.errors import InputError
from warpdeform.quality import joint_zones, measure_pose, self_intersections
from warpdeform.types import AttachmentSettings
from warpdeform.usd import SkelStage

from .bake import check_bind_mode, mesh_binding

__all__ = ["SUMMARY_ROWS", "compare", "format_table"]

# (key, label, reduction over frames and joints, unit)
SUMMARY_ROWS = [
    ("volume_change_min", "whole-mesh volume change, min", "%"),
    ("volume_change_max", "whole-mesh volume change, max", "%"),
    ("zone_volume_worst", "worst joint-zone volume change (/ 2 pi r^3)", "%"),
    ("bulge_max", "max bulge d'/d - 1 in zones", ""),
    ("convex_bulge_max", "max convex-side bulge", ""),
    ("dip_min", "min dip d'/d - 1 in zones", ""),
    ("min_radius_ratio", "min distance-to-bone-axis ratio (candy wrapper)", ""),
    ("thickness_inner_min", "min joint thickness along the inner bisector (/ r)", ""),
    ("convex_crease_max", "max convex crease (tip), degrees", "deg"),
    ("concave_crease_max", "max concave crease, degrees", "deg"),
    ("same_side_max", "new same-side intersecting pairs (folds), max", ""),
    ("cross_joint_max", "new cross-joint intersecting pairs (contact), max", ""),
    ("rigidity_max", "out-of-zone distance from rigid bones, max", ""),
    ("distance_to_lbs_mean", "mean distance to lbs outside joint zones", ""),
]


@dataclass
class MethodSummary:
    method: str
    summary: dict = field(default_factory=dict)
    worst_zone: dict = field(default_factory=dict)
    """Where the worst zone volume change happens: joint name and time."""
    volume_change_per_frame: list[float] = field(default_factory=list)


def compare(
    input_path: str,
    *,
    frames: str | None = None,
    methods: tuple[str, ...] = METHODS,
    device: str | None = "cpu",
    settings: AttachmentSettings | None = None,
    bind_mode: str | None = None,
) -> dict:
    """Measure each method on every skinned mesh of ``input_path``; returns a JSON-ready dict.

    ``bind_mode`` as in :func:`~warpdeform.bake.bake`: None uses stored bindings, else binds afresh."""
    for method in methods:
        if method not in METHODS:
            raise InputError(f"--methods: unknown method {method!r}; choose from {', '.join(METHODS)}")
    check_bind_mode(bind_mode)
    init_warp()
    warp_device = resolve_device(device)
    source = SkelStage(input_path)
    times, frame_range = source.sample_times(frames)
    settings = settings or AttachmentSettings()
    rigid_settings = AttachmentSettings(smoothing="none", split_twist=settings.split_twist, crease_width=0.0,
                                        length_adjust=False, squash=settings.squash)
    report = {"input": input_path, "frame_range": list(frame_range), "sample_count": len(times), "meshes": []}
    for r, rig in enumerate(source.rigs):
        poses = [source.joint_transforms(r, t) for t in times]
        controls = [source.joint_controls(r, t) for t in times]
        for mesh in rig.meshes:
            rest = mesh.points_skel
            triangles = mesh.triangles()
            binding, binding_source = mesh_binding(mesh, rig.skeleton, bind_mode, warp_device)
            deformers = {
                method: make_deformer(method, rig.skeleton, mesh, binding=binding, settings=settings, device=warp_device)
                for method in methods
            }
            rigid = make_deformer("attach", rig.skeleton, mesh, binding=binding, settings=rigid_settings, device=warp_device)
            zones = joint_zones(binding, rig.skeleton, triangles,
                                influence=resolve_influence(rig.skeleton, binding, settings.influence))
            rest_pairs = self_intersections(rest, triangles, device=warp_device)
            in_zone = np.zeros(mesh.point_count, bool)
            for zone in zones:
                in_zone[zone.vertices] = True
            lbs = None
            if mesh.joint_indices.size and "lbs" not in deformers:
                lbs = make_deformer("lbs", rig.skeleton, mesh, device=warp_device)
            results = {m: MethodSummary(m) for m in methods}
            collected = {m: [] for m in methods}
            for ti, pose in enumerate(poses):
                rigid.deform(pose, None, controls[ti])
                rigid_points = rigid.download().copy()
                posed = {}
                for method, deformer in deformers.items():
                    deformer.deform(pose, None, controls[ti])
                    posed[method] = deformer.download().copy()
                reference = posed.get("lbs")
                if reference is None and lbs is not None:
                    lbs.deform(pose)
                    reference = lbs.download().copy()
                for method in methods:
                    metrics = measure_pose(rest, posed[method], triangles, rig.skeleton, binding, pose, zones,
                                           rigid_points=rigid_points, rest_pairs=rest_pairs, device=warp_device)
                    distance = math.nan
                    if reference is not None and (~in_zone).any():
                        distance = float(np.linalg.norm(posed[method][~in_zone] - reference[~in_zone], axis=1).mean())
                    collected[method].append((times[ti], metrics, distance))
            for method in methods:
                results[method] = _summarise(method, collected[method], rig.skeleton)
            report["meshes"].append({
                "path": mesh.path,
                "points": mesh.point_count,
                "binding": binding_source,
                "rest_intersecting_pairs": len(rest_pairs),
                "zones": [{"joint": rig.skeleton.joint_names[z.joint], "radius": z.radius, "influence": z.influence,
                           "vertices": len(z.vertices)} for z in zones],
                "methods": {m: {"summary": s.summary, "worst_zone": s.worst_zone,
                                "volume_change_per_frame": s.volume_change_per_frame} for m, s in results.items()},
            })
    return report


def _nanmax(values):
    values = [v for v in values if v is not None and not math.isnan(v)]
    return max(values) if values else math.nan


def _nanmin(values):
    values = [v for v in values if v is not None and not math.isnan(v)]
    return min(values) if values else math.nan


def _finite_mean(values):
    values = [v for v in values if not math.isnan(v)]
    return float(np.mean(values)) if values else math.nan


def _summarise(method, collected, skeleton) -> MethodSummary:
    out = MethodSummary(method)
    zone_values = [(abs(z.volume_change), z.volume_change, z.joint, t) for t, m, _ in collected for z in m.zones]
    worst = max(zone_values, default=None)
    out.volume_change_per_frame = [float(m.volume_change) for _, m, _ in collected]
    zones = [z for _, m, _ in collected for z in m.zones]
    out.summary = {
        "volume_change_min": 100.0 * min(out.volume_change_per_frame),
        "volume_change_max": 100.0 * max(out.volume_change_per_frame),
        "zone_volume_worst": 100.0 * worst[1] if worst else math.nan,
        "bulge_max": _nanmax([z.bulge for z in zones]),
        "convex_bulge_max": _nanmax([z.convex_bulge for z in zones]),
        "dip_min": _nanmin([z.dip for z in zones]),
        "min_radius_ratio": _nanmin([z.min_radius_ratio for z in zones]),
        "thickness_inner_min": _nanmin([z.thickness_inner for z in zones]),
        "convex_crease_max": _nanmax([z.convex_crease for z in zones]),
        "concave_crease_max": _nanmax([z.concave_crease for z in zones]),
        "same_side_max": max((m.same_side_pairs for _, m, _ in collected), default=0),
        "cross_joint_max": max((m.cross_joint_pairs for _, m, _ in collected), default=0),
        "rigidity_max": max((m.rigidity for _, m, _ in collected), default=0.0),
        "distance_to_lbs_mean": _finite_mean([d for _, _, d in collected]),
    }
    if worst:
        out.worst_zone = {"joint": skeleton.joint_names[worst[2]], "time": worst[3]}
    return out


def format_table(report: dict) -> str:
    """The report as one plain-text table per mesh, methods side by side."""
    lines = [f"{report['input']}: {report['sample_count']} time samples, frames "
             f"{report['frame_range'][0]:g}-{report['frame_range'][1]:g}"]
    for mesh in report["meshes"]:
        methods = list(mesh["methods"])
        lines.append("")
        lines.append(f"{mesh['path']} ({mesh['points']} points, binding {mesh['binding']}, {len(mesh['zones'])} joint zones, "
                     f"{mesh['rest_intersecting_pairs']} triangle pairs intersecting at rest, not counted)")
        width = max(len(label) for _, label, _ in SUMMARY_ROWS)
        lines.append(f"  {'':{width}}  " + "  ".join(f"{m:>10}" for m in methods))
        for key, label, unit in SUMMARY_ROWS:
            cells = []
            for m in methods:
                value = mesh["methods"][m]["summary"].get(key, math.nan)
                if isinstance(value, float) and math.isnan(value):
                    cells.append(f"{'-':>10}")
                elif isinstance(value, int):
                    cells.append(f"{value:>10d}")
                elif unit == "%":
                    cells.append(f"{value:>+9.2f}%")
                elif unit == "deg":
                    cells.append(f"{value:>10.1f}")
                else:
                    cells.append(f"{value:>10.4f}")
            lines.append(f"  {label:{width}}  " + "  ".join(cells))
        for m in methods:
            worst = mesh["methods"][m]["worst_zone"]
            if worst:
                lines.append(f"  worst zone for {m}: joint '{worst['joint']}' at time {worst['time']:g}")
    return "\n".join(lines)
