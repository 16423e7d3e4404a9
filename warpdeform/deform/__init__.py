"""Deformation per frame: the attachment, linear-blend and dual-quaternion deformers, and the normals and
extents of deformed frames. Imports ``binding`` (to bind a mesh that has no binding), ``rig``, ``device``,
``types``, ``errors`` and ``warpdeform.kernels.deform`` / ``warpdeform.kernels.rig``.
"""

from .attach import AttachmentDeformer, bone_influence_fractions, resolve_influence
from .base import IDENTITY, Deformer, JointPoseInputs
from .factory import make_deformer, mesh_binding
from .geometry import MeshGeometry, normal_groups
from .skinning import DualQuaternionDeformer, LinearBlendDeformer

__all__ = [
    "IDENTITY",
    "AttachmentDeformer",
    "Deformer",
    "DualQuaternionDeformer",
    "JointPoseInputs",
    "LinearBlendDeformer",
    "MeshGeometry",
    "bone_influence_fractions",
    "make_deformer",
    "mesh_binding",
    "normal_groups",
    "resolve_influence",
]
