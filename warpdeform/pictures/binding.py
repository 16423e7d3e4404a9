"""What a binding picture marks: the mesh coloured by bone, with the edges of METHOD.md 5.5's adjacency
violations (red) and gaps (yellow) and their vertices picked out, and the legend that counts them.

The edges come from the very kernel the binding report counts them with
(:class:`~warpdeform.binding.report.EdgeMeasure`, ``measure_binding_edges_kernel``), so the picture and
``bind --report`` never disagree; no new per-vertex computation is needed (turning marked edges into
marked vertices is index bookkeeping on the host). The job that renders is
:func:`warpdeform.jobs.sheet.run_binding_picture`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from warpdeform.arrays import unique_sorted
from warpdeform.binding.report import GAP_RATIO, EdgeMeasure
from warpdeform.binding.topology import MeshTopology, bone_adjacency
from warpdeform.device import resolve_device, to_device
from warpdeform.device_model import put_binding, put_bones

__all__ = [
    "GAP_COLOR",
    "VIOLATION_COLOR",
    "BindingMarks",
    "binding_colors",
    "binding_marks",
    "draw_marks",
    "legend_lines",
    "project_points",
]

VIOLATION_COLOR = (230, 0, 0)
"""Adjacency violations: an edge whose two bones are neither equal nor share a joint."""
GAP_COLOR = (255, 215, 0)
"""Gap edges: attachments more than GAP_RATIO times farther apart than the vertices. Yellow, not
orange: the renderer's skeleton overlay draws its joints orange."""
HALO_COLOR = (30, 30, 30)
"""The outline under every mark and legend swatch."""
UNBOUND_COLOR = (128, 128, 128)
"""A vertex bound to no bone (vertex_bone < 0)."""


@dataclass
class BindingMarks:
    """The marked parts of one mesh's binding; edges (k, 2) int32 with u < v, vertices increasing."""

    violation_edges: np.ndarray
    gap_edges: np.ndarray
    gap_ratio: float
    """The ratio above which an edge counts as a gap (:data:`~warpdeform.binding.report.GAP_RATIO`)."""

    @property
    def violation_vertices(self) -> np.ndarray:
        return unique_sorted(self.violation_edges.reshape(-1)).astype(np.int32)

    @property
    def gap_vertices(self) -> np.ndarray:
        return unique_sorted(self.gap_edges.reshape(-1)).astype(np.int32)


def binding_marks(binding, points_skel, triangles, *, device=None) -> BindingMarks:
    """The adjacency-violation and gap edges of ``binding`` on its bind-pose mesh.

    Args:
        binding: an :class:`~warpdeform.types.AttachmentBinding` (skeleton space).
        points_skel: (vertex_count, 3) rest positions in skeleton space, as the binding was made from.
        triangles: (m, 3) vertex indices.
        device: Warp device; None is Warp's default.
    """
    device = resolve_device(device)
    points = np.asarray(points_skel, np.float64).reshape(-1, 3)
    topology = MeshTopology.build(len(points), triangles, device)
    bones = binding.bones
    measure = EdgeMeasure(to_device(points, wp.vec3, device), topology.edges,
                          put_bones(bones, device, adjacent=bone_adjacency(bones)), device)
    gaps, violation, _flip = measure.measure(put_binding(bones, binding.vertex_bone, binding.vertex_t, device))
    edges = np.asarray(topology.edges, np.int32).reshape(-1, 2)
    return BindingMarks(violation_edges=edges[violation], gap_edges=edges[gaps > GAP_RATIO], gap_ratio=float(GAP_RATIO))


def binding_colors(vertex_bone, palette, marks: BindingMarks | None = None) -> np.ndarray:
    """Per-vertex colours: each vertex in its bone's palette colour, then gap vertices yellow and
    violation vertices red on top (a violation matters more than a gap).

    Args:
        vertex_bone: (vertex_count,) int, bone per vertex (< 0: unbound, grey).
        palette: (bone_count, 3) uint8 (``bone_palette``).
        marks: what to mark; None marks nothing.

    Returns:
        (vertex_count, 3) uint8.
    """
    vertex_bone = np.asarray(vertex_bone, np.int64)
    palette = np.asarray(palette, np.uint8).reshape(-1, 3)
    colors = np.tile(np.asarray(UNBOUND_COLOR, np.uint8), (len(vertex_bone), 1))
    bound = (vertex_bone >= 0) & (vertex_bone < len(palette))
    colors[bound] = palette[vertex_bone[bound]]
    if marks is not None:
        colors[marks.gap_vertices] = GAP_COLOR
        colors[marks.violation_vertices] = VIOLATION_COLOR
    return colors


def legend_lines(marks: BindingMarks, bones=()) -> list[tuple[str, tuple]]:
    """The legend as (text, colour) lines: the two kinds of mark with their edge and vertex counts,
    then ``bones``: (name, vertex count, colour) per bone that carries vertices."""
    lines = [
        (f"adjacency violations: {len(marks.violation_edges)} edges, {len(marks.violation_vertices)} vertices",
         VIOLATION_COLOR),
        (f"gap edges (> {marks.gap_ratio:g}x): {len(marks.gap_edges)} edges, {len(marks.gap_vertices)} vertices",
         GAP_COLOR),
    ]
    lines += [(f"{name}: {count} vertices", tuple(int(c) for c in color)) for name, count, color in bones]
    return lines


def project_points(points, camera, size) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates of ``points`` seen through a perspective ``camera``, as VTK projects them.

    Args:
        points: (n, 3) world positions.
        camera: with ``position``, ``focal_point``, ``view_up`` (3-vectors) and ``view_angle_degrees``
            (the vertical field of view, as VTK's ``ViewAngle``).
        size: (width, height) of the image in pixels.

    Returns:
        ((n, 2) float64 pixel x (right) and y (down), (n,) bool in front of the camera).
    """
    width, height = size
    eye = np.asarray(camera.position, np.float64)
    forward = np.asarray(camera.focal_point, np.float64) - eye
    forward /= max(np.linalg.norm(forward), 1e-300)
    right = np.cross(forward, np.asarray(camera.view_up, np.float64))
    right /= max(np.linalg.norm(right), 1e-300)
    up = np.cross(right, forward)
    rel = np.asarray(points, np.float64).reshape(-1, 3) - eye
    depth = rel @ forward
    # The vertical view angle spans the image height; pixels are square, so x uses the same scale.
    scale = (height / 2.0) / np.tan(np.radians(camera.view_angle_degrees) / 2.0)
    safe = np.where(depth > 1e-12, depth, 1e-12)
    x = width / 2.0 + scale * (rel @ right) / safe
    y = height / 2.0 - scale * (rel @ up) / safe
    return np.stack([x, y], axis=1), depth > 1e-12


def draw_marks(image: np.ndarray, points, marks: BindingMarks, camera, *, line_width: int = 3,
               legend: list[tuple[str, tuple]] | None = None) -> np.ndarray:
    """``image`` with the marked edges drawn over it as thick lines (gaps yellow, then violations red on
    top) and the legend in its top-left corner.

    The lines are drawn over the render without depth testing, so a problem on the far side of the
    mesh still shows (a reviewer must see every one; the vertex colours of :func:`binding_colors`
    show which side it is on).

    Args:
        image: (H, W, 3) uint8, rendered through ``camera``.
        points: (vertex_count, 3) world positions the image shows.
        marks: the edges to draw.
        camera: the render's camera (:func:`project_points`).
        line_width: line width in pixels.
        legend: (text, colour) lines (:func:`legend_lines`); None draws none.

    Returns:
        a new (H, W, 3) uint8 image.
    """
    from PIL import Image, ImageDraw

    from warpdeform.pictures.sheet import _font

    height, width = image.shape[:2]
    picture = Image.fromarray(np.ascontiguousarray(image, np.uint8))
    draw = ImageDraw.Draw(picture)
    pixels, in_front = project_points(points, camera, (width, height))
    # Each mark has a dark halo under it: the bone palette takes every hue somewhere, so a mark must
    # read as a mark by its outline, not by its colour alone.
    radius = line_width / 2.0 + 1.0
    for edges, color in ((marks.gap_edges, GAP_COLOR), (marks.violation_edges, VIOLATION_COLOR)):
        edges = np.asarray(edges).reshape(-1, 2)
        vertices = [v for v in unique_sorted(edges.reshape(-1)) if in_front[v]]
        segments = [(tuple(pixels[u]), tuple(pixels[v])) for u, v in edges if in_front[u] and in_front[v]]
        for fill, grow in ((HALO_COLOR, 2), (color, 0)):
            for segment in segments:
                draw.line(list(segment), fill=fill, width=line_width + grow)
            for vertex in vertices:
                x, y = pixels[vertex]
                r = radius + grow / 2.0
                draw.ellipse([x - r, y - r, x + r, y + r], fill=fill)
    if legend:
        font = _font(13)
        y = 8
        for text, color in legend:
            draw.rectangle([8, y + 2, 20, y + 14], fill=tuple(color), outline=HALO_COLOR)
            draw.text((26, y), text, fill=(20, 20, 20), font=font)
            y += 18
    return np.asarray(picture, np.uint8)
