"""Deformation per frame: the attachment, linear-blend and dual-quaternion deformers, and the normals and
extents of deformed frames, each of one mesh or of a group of meshes concatenated (``MeshRanges``; which
meshes a bake groups: ``group_key``); the optional seam relaxation after attachment deformation
(``SeamRelaxation``, one mesh). Imports ``binding`` (to bind a mesh that has no binding), ``rig``, ``device``,
``types``, ``errors`` and ``warpdeform.kernels.deform`` / ``warpdeform.kernels.rig``.
"""

from .attach import AttachmentDeformer, GroupBinding, bone_influence_fractions, resolve_influence
from .base import IDENTITY, Deformer, JointPoseInputs, MeshRanges
from .factory import binding_input_key, group_key, make_deformer, mesh_binding
from .geometry import MeshGeometry, geometry_key, indexes_normals, normal_groups, normal_indices
from .seams import SeamRelaxation
from .skinning import DualQuaternionDeformer, LinearBlendDeformer

__all__ = [
    "IDENTITY",
    "AttachmentDeformer",
    "Deformer",
    "DualQuaternionDeformer",
    "GroupBinding",
    "JointPoseInputs",
    "LinearBlendDeformer",
    "MeshGeometry",
    "MeshRanges",
    "SeamRelaxation",
    "binding_input_key",
    "bone_influence_fractions",
    "geometry_key",
    "group_key",
    "indexes_normals",
    "make_deformer",
    "mesh_binding",
    "normal_groups",
    "normal_indices",
    "resolve_influence",
]
