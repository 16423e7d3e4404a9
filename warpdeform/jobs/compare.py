"""``compare``: joint-quality metrics of attach, lbs and dqs side by side on a USD asset.

For every skinned mesh, every method deforms every sampled frame; the metrics of
:mod:`warpdeform.quality` are measured in skeleton space against the rest shape, in the joint zones
of the attachment binding (the same zones for every method, so the numbers compare), and summarised
over frames and joints. Nothing is written.
"""

from __future__ import annotations

import math

import numpy as np

from warpdeform.deform import make_deformer, mesh_binding, resolve_influence
from warpdeform.errors import InputError
from warpdeform.jobs.common import start_job
from warpdeform.jobs.times import DEFAULT_MAX_SAMPLES, job_times
from warpdeform.quality import MethodSummary, PoseMeasure, joint_zones, self_intersections, summarise
from warpdeform.types import METHODS, AttachmentSettings, BindMode, Method

__all__ = ["compare"]


def compare(
    input_path: str,
    *,
    frames: str | None = None,
    methods: tuple[Method | str, ...] = METHODS,
    device: str | None = None,
    settings: AttachmentSettings | None = None,
    bind_mode: BindMode | str | None = None,
    max_samples: int = DEFAULT_MAX_SAMPLES,
) -> dict:
    """Measure each method on every skinned mesh of ``input_path``; returns a JSON-ready dict.

    ``methods``: :class:`~warpdeform.types.Method` values; ``bind_mode`` as in
    :func:`~warpdeform.jobs.bake.bake`: None uses stored bindings, else binds afresh. ``device``: None is
    Warp's default device. ``frames`` and ``max_samples`` as in :func:`~warpdeform.jobs.bake.bake`.

    Raises:
        InputError: bad input, no or repeated methods, or over ``max_samples``."""
    methods = tuple(Method.parse(method, "--methods").value for method in methods)
    if not methods:
        raise InputError("--methods: names no method (choose from attach, lbs, dqs)")
    repeated = sorted({m for m in methods if methods.count(m) > 1})
    if repeated:
        raise InputError(f"--methods: names {', '.join(repeated)} more than once")
    bind_mode = BindMode.parse(bind_mode, "--bind").value if bind_mode is not None else None
    job = start_job(input_path, device=device)
    source, warp_device = job.source, job.device
    times, frame_range, _estimate = job_times(source, frames, max_samples, writes=False)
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
            binding, binding_source = mesh_binding(mesh, rig.skeleton, bind_mode, device=warp_device)
            deformers = {
                method: make_deformer(method, rig.skeleton, mesh, binding=binding, settings=settings, device=warp_device)
                for method in methods
            }
            rigid = make_deformer("attach", rig.skeleton, mesh, binding=binding, settings=rigid_settings, device=warp_device)
            zones = joint_zones(binding, rig.skeleton, triangles,
                                influence=resolve_influence(rig.skeleton, binding, settings.influence))
            rest_pairs = self_intersections(rest, triangles, device=warp_device)
            measure = PoseMeasure(rest, triangles, rig.skeleton, binding, zones, rest_pairs=rest_pairs, device=warp_device)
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
                    metrics = measure.measure(posed[method], pose, rigid_points=rigid_points)
                    distance = math.nan
                    if reference is not None and (~in_zone).any():
                        distance = float(np.linalg.norm(posed[method][~in_zone] - reference[~in_zone], axis=1).mean())
                    collected[method].append((times[ti], metrics, distance))
            for method in methods:
                results[method] = summarise(method, collected[method], rig.skeleton)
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
