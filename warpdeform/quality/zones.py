"""Joint zones (METHOD.md section 7): the region of a mesh each joint's deformation acts on.

A *joint zone* holds the vertices attached to the bones next to a joint whose rest attachment lies
within 1.5 L_j + 0.5 r_j of it (L_j influence length, r_j local limb radius).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from warpdeform.binding import default_influence, joint_parent_bones, joint_radius, smoothing_zone_mask
from warpdeform.types import AttachmentBinding, Skeleton

__all__ = ["JointZone", "joint_zones", "smoothing_zone_mask"]


@dataclass
class JointZone:
    """The region of a mesh a joint's deformation acts on (METHOD.md 7)."""

    joint: int
    radius: float
    """Local limb radius r_j (scene units)."""
    influence: float
    """Influence length L_j (scene units)."""
    vertices: np.ndarray
    """Indices of the zone's vertices."""
    triangles: np.ndarray
    """Indices of the triangles whose three vertices are all in the zone."""
    parent_bone: int
    """The bone ending at the joint."""


def joint_zones(binding: AttachmentBinding, skeleton: Skeleton, triangles, *, influence=None) -> list[JointZone]:
    """Zones of every joint that has a parent bone (an articulation), in joint order."""
    bones = binding.bones
    influence = default_influence(binding, skeleton) if influence is None else np.asarray(influence, float)
    radius = joint_radius(binding, skeleton)
    parent_bone = joint_parent_bones(bones, skeleton)
    attach = binding.attachment_points()
    tris = np.asarray(triangles, np.int64)
    zones = []
    for j in range(skeleton.joint_count):
        if parent_bone[j] < 0:
            continue
        adjacent = np.zeros(bones.bone_count, bool)
        adjacent[parent_bone[j]] = True
        adjacent[bones.bone_joint == j] = True
        r = radius[j] if radius[j] > 0 else influence[j] / 1.5
        reach = 1.5 * influence[j] + 0.5 * r
        inside = adjacent[binding.vertex_bone] & (np.linalg.norm(attach - skeleton.joint_position[j], axis=1) <= reach)
        zones.append(JointZone(
            joint=j, radius=float(r), influence=float(influence[j]), vertices=np.flatnonzero(inside),
            triangles=np.flatnonzero(inside[tris].all(axis=1)), parent_bone=int(parent_bone[j]),
        ))
    return zones
