"""The skeleton on the host (NumPy, float64): bones from joints and their rules, joint and bone poses,
quaternions and dual quaternions. Imports ``warpdeform.types`` and ``warpdeform.errors`` only.
"""

from .bones import (
    LEAF_CENTROID_FRACTION,
    ZERO_LENGTH_TOLERANCE,
    joint_pair_bones,
    leaf_extension,
    rig_scale,
)
from .pose import (
    dual_quaternion_pose,
    polar_decompose,
    pose_bones,
    quat_from_rotation,
    quat_multiply,
    skinning_transforms,
)

__all__ = [
    "LEAF_CENTROID_FRACTION",
    "ZERO_LENGTH_TOLERANCE",
    "dual_quaternion_pose",
    "joint_pair_bones",
    "leaf_extension",
    "polar_decompose",
    "pose_bones",
    "quat_from_rotation",
    "quat_multiply",
    "rig_scale",
    "skinning_transforms",
]
