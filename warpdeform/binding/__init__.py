"""Binding: which bone each vertex hangs from, where along it (t) and with which scale vector (s).

The facade of the binding stage; every name below is importable as ``from warpdeform.binding import X``.
Its rooms, each a module of one job:

- :mod:`~warpdeform.binding.projection`: closest projection, the bones vertices may bind to, ``closest``;
- :mod:`~warpdeform.binding.influence`: per-joint influence lengths, twist split, distal partners;
- :mod:`~warpdeform.binding.topology`: mesh connectivity (CSR, built on the device) and bone adjacency;
- :mod:`~warpdeform.binding.visibility`: the visibility BVHs and ray test;
- :mod:`~warpdeform.binding.envelope`: limb radius profiles along the bones;
- :mod:`~warpdeform.binding.state`: the binding being refined on the device and the steps of the modes;
- :mod:`~warpdeform.binding.contraction`: mesh contraction (``contract``);
- :mod:`~warpdeform.binding.report`: the binding-quality metrics (METHOD.md 5.5);
- :mod:`~warpdeform.binding.modes`: the mode dispatch (``bind``, ``bind_mesh``, ...).

Imports ``rig``, ``device``, ``device_model``, ``types``, ``errors`` and ``warpdeform.kernels.binding``.
"""

from warpdeform.binding.contraction import contract_mesh
from warpdeform.binding.envelope import (
    RADIUS_QUANTILE,
    bone_centre_profile,
    bone_open_ends,
    bone_radius_profile,
    cap_side_branches,
    side_branch_children,
)
from warpdeform.binding.influence import (
    INFLUENCE_PER_RADIUS,
    TWIST_SPLIT_MAX_ANGLE,
    bone_influence_fractions,
    default_influence,
    distal_partners,
    joint_parent_bones,
    joint_radius,
    smoothing_zone_mask,
    twist_split_joints,
)
from warpdeform.binding.modes import BIND_PHASES, bind, bind_mesh, bind_mesh_with_report, check_mode
from warpdeform.binding.projection import (
    LEAF_INSIDE_MARGIN,
    bind_closest,
    build_bones,
    driven_bones,
    driving_joints,
    finish_binding,
    project_closest,
)
from warpdeform.binding.report import GAP_RATIO, BindingReport, binding_report
from warpdeform.binding.state import BindingState
from warpdeform.binding.topology import MeshTopology, bone_adjacency, bone_hops, mesh_edges
from warpdeform.binding.visibility import VISIBILITY_EPSILON, Visibility
from warpdeform.types import BIND_MODES, DEFAULT_BIND_MODE

__all__ = [
    "BIND_MODES",
    "BIND_PHASES",
    "DEFAULT_BIND_MODE",
    "GAP_RATIO",
    "INFLUENCE_PER_RADIUS",
    "LEAF_INSIDE_MARGIN",
    "RADIUS_QUANTILE",
    "TWIST_SPLIT_MAX_ANGLE",
    "VISIBILITY_EPSILON",
    "BindingReport",
    "BindingState",
    "MeshTopology",
    "Visibility",
    "bind",
    "bind_closest",
    "bind_mesh",
    "bind_mesh_with_report",
    "binding_report",
    "bone_adjacency",
    "bone_centre_profile",
    "bone_hops",
    "bone_influence_fractions",
    "bone_open_ends",
    "bone_radius_profile",
    "build_bones",
    "cap_side_branches",
    "check_mode",
    "contract_mesh",
    "default_influence",
    "distal_partners",
    "driven_bones",
    "driving_joints",
    "finish_binding",
    "joint_parent_bones",
    "joint_radius",
    "mesh_edges",
    "project_closest",
    "side_branch_children",
    "smoothing_zone_mask",
    "twist_split_joints",
]
