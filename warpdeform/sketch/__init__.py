"""Sketch posing (SKETCH.md): the camera, the raster query (G-buffer), strokes, chain selection, the pose
solve and the stroke document.

Modules, in the data's order: ``camera`` (:class:`SketchCamera`: project, unproject, pixel rays; USD
camera prims are read by :func:`warpdeform.usd.read_camera`), ``gbuffer`` (:class:`RasterQuery`: the
refit ``wp.Mesh``, its G-buffer renders and stroke lookups, kernels in ``warpdeform.kernels.sketch``),
``strokes`` (:class:`Stroke`, knots, resampling and the :class:`Operation` that stores its input pose),
``chain`` (:func:`select_chain`: baseline stroke -> joints), ``pose`` (:func:`solve_chain_pose`; :func:`solve_path_pose` for a path through a common ancestor) and
``document`` (:class:`SketchDocument`, the JSON file; :class:`SketchScene`, a stage ready to solve on;
:func:`evaluate_document`). ``warpdeform pose`` (``warpdeform.jobs.pose``) writes the result as a layer.
"""

from warpdeform.sketch.camera import PROJECTIONS, SketchCamera
from warpdeform.sketch.chain import SELECT_MODES, ChainSelection, select_chain
from warpdeform.sketch.document import (
    OUTPUT_MODES,
    OperationResult,
    SketchDocument,
    SketchScene,
    SurfaceOperationResult,
    SurfaceOperationSpec,
    evaluate_document,
    pose_from_strokes,
    solve_operation,
    solve_surface_operation,
)
from warpdeform.sketch.edits import SurfaceEditLayer, SurfaceEdits, to_local, vertex_rotations
from warpdeform.sketch.gbuffer import BACKGROUND_DEPTH, LOOKUP_MODES, GBuffer, RasterQuery, SurfacePoints
from warpdeform.sketch.pose import (
    AXES,
    CORRESPONDENCES,
    DEPTH_MODES,
    SOLVERS,
    JointPose,
    PoseOptions,
    PoseResult,
    StretchOptions,
    solve_chain_pose,
    solve_path_pose,
)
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
from warpdeform.sketch.surface import (
    SURFACE_METHODS,
    RoiSolver,
    SilhouettePart,
    StrokeMapping,
    SurfaceEdit,
    extract_silhouettes,
    geodesic_roi,
    handles_and_targets,
    match_stroke,
    stroke_silhouette_distance,
    surface_edit,
)

__all__ = [
    "AXES",
    "BACKGROUND_DEPTH",
    "CATMULL_ROM_ALPHA",
    "CORRESPONDENCES",
    "DEPTH_MODES",
    "LOOKUP_MODES",
    "OUTPUT_MODES",
    "PROJECTIONS",
    "SELECT_MODES",
    "SOLVERS",
    "SURFACE_METHODS",
    "ChainSelection",
    "GBuffer",
    "JointPose",
    "Operation",
    "OperationResult",
    "PoseOptions",
    "PoseResult",
    "RasterQuery",
    "RoiSolver",
    "SilhouettePart",
    "SketchCamera",
    "SketchDocument",
    "SketchScene",
    "SolveInput",
    "StretchOptions",
    "Stroke",
    "StrokeMapping",
    "SurfaceEdit",
    "SurfaceEditLayer",
    "SurfaceEdits",
    "SurfaceOperationResult",
    "SurfaceOperationSpec",
    "SurfacePoints",
    "catmull_rom",
    "catmull_rom_parameters",
    "clean_polyline",
    "evaluate_document",
    "extract_silhouettes",
    "fit_knots",
    "geodesic_roi",
    "handles_and_targets",
    "match_stroke",
    "orient_offset",
    "polyline_frame",
    "pose_from_strokes",
    "resample_polyline",
    "select_chain",
    "solve_chain_pose",
    "solve_operation",
    "solve_path_pose",
    "solve_surface_operation",
    "stroke_silhouette_distance",
    "surface_edit",
    "to_local",
    "vertex_rotations",
]
