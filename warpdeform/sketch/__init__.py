"""Sketch interface, first half (SKETCH.md): the camera, the raster query (G-buffer) and strokes.

Modules: ``camera`` (:class:`SketchCamera`: project, unproject, pixel rays; USD camera prims are read by
:func:`warpdeform.usd.read_camera`), ``gbuffer`` (:class:`RasterQuery`: the refit ``wp.Mesh``, its
G-buffer renders and stroke lookups, kernels in ``warpdeform.kernels.sketch``) and ``strokes``
(:class:`Stroke`, knots, resampling and the :class:`Operation` that stores its input pose).
"""

from warpdeform.sketch.camera import PROJECTIONS, SketchCamera
from warpdeform.sketch.gbuffer import BACKGROUND_DEPTH, LOOKUP_MODES, GBuffer, RasterQuery, SurfacePoints
from warpdeform.sketch.strokes import (
    CATMULL_ROM_ALPHA,
    Operation,
    SolveInput,
    Stroke,
    catmull_rom,
    catmull_rom_parameters,
    clean_polyline,
    fit_knots,
    orient_offset,
    polyline_frame,
    resample_polyline,
)

__all__ = [
    "BACKGROUND_DEPTH",
    "CATMULL_ROM_ALPHA",
    "LOOKUP_MODES",
    "PROJECTIONS",
    "GBuffer",
    "Operation",
    "RasterQuery",
    "SketchCamera",
    "SolveInput",
    "Stroke",
    "SurfacePoints",
    "catmull_rom",
    "catmull_rom_parameters",
    "clean_polyline",
    "fit_knots",
    "orient_offset",
    "polyline_frame",
    "resample_polyline",
]
