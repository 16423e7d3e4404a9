"""Comparing deformation methods: per-frame pose metrics summarised over frames and joints, and the
side-by-side table ``warpdeform compare`` prints."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["SUMMARY_ROWS", "MethodSummary", "format_table", "summarise"]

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


def _nanmax(values):
    values = [v for v in values if v is not None and not math.isnan(v)]
    return max(values) if values else math.nan


def _nanmin(values):
    values = [v for v in values if v is not None and not math.isnan(v)]
    return min(values) if values else math.nan


def _finite_mean(values):
    values = [v for v in values if not math.isnan(v)]
    return float(np.mean(values)) if values else math.nan


def summarise(method, collected, skeleton) -> MethodSummary:
    """One method's summary over frames and zones; ``collected`` holds (time, PoseMetrics, distance to LBS) per frame."""
    out = MethodSummary(method)
    zone_values = [(abs(z.volume_change), z.volume_change, z.joint, t) for t, m, _ in collected for z in m.zones]
    worst = max(zone_values, default=None)
    out.volume_change_per_frame = [float(m.volume_change) for _, m, _ in collected]
    zones = [z for _, m, _ in collected for z in m.zones]
    out.summary = {
        "volume_change_min": 100.0 * _nanmin(out.volume_change_per_frame),
        "volume_change_max": 100.0 * _nanmax(out.volume_change_per_frame),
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
