"""Quality: deformation metrics (METHOD.md section 7: joint zones, volumes, bulges, creases, candy
wrapper, self-intersections). Imports ``binding``, ``rig``, ``device``, ``types`` and
``warpdeform.kernels.quality``.
"""

from .metrics import (
    JointZone,
    ZoneMetrics,
    cast_rays,
    dihedral_angles,
    distance_to_bone_axis,
    distance_to_segments,
    interior_edges,
    joint_zones,
    measure_pose,
    self_intersections,
    signed_volume,
    smoothing_zone_mask,
    triangle_volumes,
    turning_angles,
)

__all__ = [
    "JointZone",
    "ZoneMetrics",
    "cast_rays",
    "dihedral_angles",
    "distance_to_bone_axis",
    "distance_to_segments",
    "interior_edges",
    "joint_zones",
    "measure_pose",
    "self_intersections",
    "signed_volume",
    "smoothing_zone_mask",
    "triangle_volumes",
    "turning_angles",
]
