"""Quality: deformation metrics (METHOD.md section 7: joint zones, volumes, bulges, creases, candy
wrapper, self-intersections) and limb-level binding robustness under pose (``limbs``, issue 9). Imports
``binding``, ``rig``, ``rigs.shapes`` (rotations), ``device``, ``types`` and ``warpdeform.kernels.quality``; ``limb_motion`` also
imports ``deform`` (at call time) to pose the mesh.
"""

from .compare import (
    SUMMARY_ROWS,
    MethodSummary,
    format_table,
    summarise,
)
from .limbs import (
    LimbMotion,
    StretchBound,
    limb_bones,
    limb_motion,
    limb_pose,
    limb_roots,
    limb_stretch_bound,
    stretch_lower_bound,
    worst_edge_stretch,
)
from .pose import (
    PoseMeasure,
    PoseMetrics,
    ZoneMetrics,
    measure_pose,
)
from .primitives import (
    SurfaceMesh,
    cast_rays,
    dihedral_angles,
    distance_to_bone_axis,
    distance_to_segments,
    interior_edges,
    self_intersections,
    signed_volume,
    triangle_volumes,
    turning_angles,
)
from .zones import JointZone, joint_zones, smoothing_zone_mask

__all__ = [
    "SUMMARY_ROWS",
    "JointZone",
    "LimbMotion",
    "MethodSummary",
    "PoseMeasure",
    "PoseMetrics",
    "StretchBound",
    "SurfaceMesh",
    "ZoneMetrics",
    "cast_rays",
    "dihedral_angles",
    "distance_to_bone_axis",
    "distance_to_segments",
    "format_table",
    "interior_edges",
    "joint_zones",
    "limb_bones",
    "limb_motion",
    "limb_pose",
    "limb_roots",
    "limb_stretch_bound",
    "measure_pose",
    "self_intersections",
    "signed_volume",
    "smoothing_zone_mask",
    "stretch_lower_bound",
    "summarise",
    "triangle_volumes",
    "turning_angles",
    "worst_edge_stretch",
]
