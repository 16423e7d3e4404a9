"""Rigs the project generates itself: the packaged example and METHOD.md's test rigs (``synthetic``,
built from the transforms and tube meshes of ``shapes``), and the binding failure rigs with each vertex's
limb known by construction (``sdf``). Imports ``usd`` (to author stages), ``device``, ``types`` and
``warpdeform.kernels.rigs``.
"""

from .sdf import (
    LabelledRig,
    armpit,
    capsule_union_field,
    creature,
    crotch,
    multi_component,
    touching_fingers,
)
from .shapes import (
    quat_axis_angle,
    quat_multiply,
    rotation_matrix,
    smoothstep,
    translation_matrix,
    tube_mesh,
)
from .synthetic import (
    CYLINDER_POSES,
    EXAMPLES,
    FINGER_POSES,
    TAPERED_POSES,
    capped_cylinder,
    cylinder_elbow,
    finger,
    finger_rig,
    limb_rig,
    limb_stage,
    limb_weights,
    tapered_arm,
    tapered_elliptic_arm,
    twisting_arm,
    write_examples,
)

__all__ = [
    "CYLINDER_POSES",
    "EXAMPLES",
    "FINGER_POSES",
    "TAPERED_POSES",
    "LabelledRig",
    "armpit",
    "capped_cylinder",
    "capsule_union_field",
    "creature",
    "crotch",
    "cylinder_elbow",
    "finger",
    "finger_rig",
    "limb_rig",
    "limb_stage",
    "limb_weights",
    "multi_component",
    "quat_axis_angle",
    "quat_multiply",
    "rotation_matrix",
    "smoothstep",
    "tapered_arm",
    "tapered_elliptic_arm",
    "touching_fingers",
    "translation_matrix",
    "tube_mesh",
    "twisting_arm",
    "write_examples",
]
