"""``bind``: compute an attachment binding for every skinned mesh of a stage and store it in a new layer.

The data's path: USD stage -> rigs (``warpdeform.usd``) -> per mesh, bones, binding and its quality
report (``warpdeform.binding.bind_mesh_with_report``: one connectivity and BVH build for both) -> a
layer of ``over``s holding the binding as primvars (``warpdeform.usd``), renamed into place only when
complete. ``bake`` and ``compare`` then use the
stored binding instead of binding again; a TD can inspect or edit it like any primvar.
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import asdict, dataclass, field

from warpdeform import __version__
from warpdeform.binding import bind_mesh_with_report
from warpdeform.jobs.common import default_binding_path, progress_bar, start_job
from warpdeform.types import DEFAULT_BIND_MODE, BindMode
from warpdeform.usd import BindingLayerWriter

__all__ = ["BindReport", "bind_layer"]


@dataclass
class BindReport:
    """What a bind did; ``asdict(report)`` is the CLI's ``--json`` object."""

    input: str
    output: str
    mode: str
    device: str
    meshes: list[dict] = field(default_factory=list)
    """Per mesh: ``path``, ``points``, ``seconds`` and ``quality`` (METHOD.md 5.5, see
    :class:`~warpdeform.binding.BindingReport`, with ``vertices_per_bone``, the doubtful-vertex counts,
    ``doubtful_per_bone`` and ``doubtful_vertices``: vertex indices per flag)."""
    point_count: int = 0
    seconds: float = 0.0
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> str:
        meshes = len(self.meshes)
        return (f"bound {meshes} mesh{'es' if meshes != 1 else ''}, {self.point_count} points with {self.mode} "
                f"on {self.device} in {self.seconds:.2f} s -> {self.output}")

    def table(self) -> str:
        """The binding-quality report as text, one block per mesh."""
        lines = []
        for mesh in self.meshes:
            q = mesh["quality"]
            lines.append(f"{mesh['path']}  ({mesh['points']} points, {q['edge_count']} edges)")
            lines.append(f"  gap edges (>{q['gap_threshold']:g}x)  {100 * q['gap_fraction']:.3f} %   max gap ratio {q['gap_max']:.3g}")
            lines.append(f"  adjacency violations  {q['adjacency_violations']}")
            lines.append(f"  t-ordering flips      {q['t_flips']}")
            lines.append(f"  invisible attachments {q['invisible']}")
            lines.append(f"  doubtful vertices     {q['doubtful']}   (clamped t at an inner joint {q['doubtful_clamped']}, "
                         f"runner-up of another limb {q['doubtful_runner_up']}, neighbour on another limb {q['doubtful_neighbour']}, "
                         f"seam at a joint's zone {q['doubtful_seam']})")
            lines.append("  vertices per bone (doubtful):")
            width = max((len(name) for name in q["vertices_per_bone"]), default=0)
            for name, count in q["vertices_per_bone"].items():
                doubtful = q["doubtful_per_bone"].get(name, 0)
                lines.append(f"    {name:<{width}}  {count}" + (f"  ({doubtful})" if doubtful else ""))
        return "\n".join(lines)


def bind_layer(
    input_path: str,
    output_path: str | None = None,
    *,
    mode: BindMode | str = DEFAULT_BIND_MODE,
    device: str | None = None,
    force: bool = False,
    progress: bool = False,
) -> BindReport:
    """Bind every skinned mesh of ``input_path`` with ``mode`` and write the bindings to a new layer.

    Args:
        input_path: a USD file with at least one SkelRoot and skinned Mesh (never modified).
        output_path: ``.usda``, ``.usdc`` or ``.usd`` file to create; default ``<stem>.binding.usda``.
        mode: a :class:`~warpdeform.types.BindMode`.
        device: Warp device; None is Warp's default device.
        force: replace an existing output.
        progress: show a progress bar over the meshes on stderr.

    Raises:
        InputError: bad input, mode or output; nothing is written.
    """
    started = _time.perf_counter()
    mode = BindMode.parse(mode, "--mode").value
    job = start_job(input_path, device=device, output_path=output_path or default_binding_path(input_path), force=force)
    source, warp_device, output = job.source, job.device, job.output
    report = BindReport(input=os.path.abspath(input_path), output=output, mode=mode, device=str(warp_device),
                        warnings=list(source.warnings))
    results = []
    with progress_bar(progress, sum(len(rig.meshes) for rig in source.rigs), "bind", "mesh") as bar:
        for rig in source.rigs:
            for mesh in rig.meshes:
                mesh_started = _time.perf_counter()
                binding, quality = bind_mesh_with_report(mesh, rig.skeleton, mode=mode, device=warp_device)
                seconds = _time.perf_counter() - mesh_started
                results.append((mesh, rig.skeleton, binding))
                report.meshes.append({"path": mesh.path, "points": mesh.point_count, "seconds": seconds,
                                      "quality": asdict(quality)})
                report.point_count += mesh.point_count
                bar.update(1)
    info = source.info
    writer = BindingLayerWriter(output, input_path, info, (info.start_time_code, info.end_time_code) if info.has_time_range else None,
                                custom_data={"warpdeform": {"version": __version__, "binding": mode}})
    report.warnings += [f"removed {path}, a temporary left by a run that was killed" for path in writer.removed_stale]
    try:
        for mesh, skeleton, binding in results:
            writer.write_binding(mesh, skeleton, binding, mode)
        writer.commit()
    except BaseException:
        writer.abort()
        raise
    report.seconds = _time.perf_counter() - started
    return report
