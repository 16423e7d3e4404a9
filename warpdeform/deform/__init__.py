"""Deformation per frame: the attachment, linear-blend and dual-quaternion deformers, and the normals and
extents of deformed frames. Imports ``binding`` (to bind a mesh that has no binding), ``rig``, ``device``,
``types``, ``errors`` and ``warpdeform.kernels.deform`` / ``warpdeform.kernels.rig``.
"""

from .deformers import (
    METHODS,
    AttachmentDeformer,
    Deformer,
    DualQuaternionDeformer,
    LinearBlendDeformer,
    bone_influence_fractions,
    driving_joints,
    make_deformer,
    resolve_influence,
)
from .geometry import MeshGeometry, normal_groups

__all__ = [
    "METHODS",
    "AttachmentDeformer",
    "Deformer",
    "DualQuaternionDeformer",
    "LinearBlendDeformer",
    "MeshGeometry",
    "bone_influence_fractions",
    "driving_joints",
    "make_deformer",
    "normal_groups",
    "resolve_influence",
]
