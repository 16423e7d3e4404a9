"""warpdeform: attachment-based character deformation (Toothman & Neff, SCA 2017) on NVIDIA Warp.

Typical use::

    import warpdeform as wd

    wd.bind_layer("hero.usd", "hero.binding.usda")       # optional: store the binding for TDs to inspect
    report = wd.bake("hero.binding.usda", "hero.baked.usdc", frames="1:48", method="attach", device="cpu")

    source = wd.SkelStage("hero.usd")                  # rigs, read through UsdSkel
    rig = source.rigs[0]
    mesh = rig.meshes[0]
    deformer = wd.make_deformer("attach", rig.skeleton, mesh, device="cuda:0")
    points = deformer.deform(source.joint_transforms(0, 12.0), source.skel_to_mesh(0, 0, 12.0))
    host_points = deformer.download()                  # (point_count, 3) float32, mesh space
"""

__version__ = "0.1.0"

from .binding import (
    BindingReport,
    bind,
    bind_closest,
    bind_mesh,
    binding_report,
    default_influence,
    project_closest,
)
from .deform import (
    METHODS,
    AttachmentDeformer,
    Deformer,
    DualQuaternionDeformer,
    LinearBlendDeformer,
    make_deformer,
)
from .errors import InputError, WarpdeformError
from .jobs import BakeReport, BindReport, bake, bind_layer, compare, default_output_path
from .rig import pose_bones, skinning_transforms
from .types import (
    BIND_MODES,
    DEFAULT_BIND_MODE,
    AttachmentBinding,
    AttachmentSettings,
    BonePose,
    Bones,
    JointControls,
    NormalsSpec,
    Rig,
    Skeleton,
    SkinnedMesh,
)
from .usd import SkelStage, StageInfo, open_stage, parse_frame_spec

__all__ = [
    "BIND_MODES",
    "DEFAULT_BIND_MODE",
    "METHODS",
    "AttachmentBinding",
    "AttachmentDeformer",
    "AttachmentSettings",
    "BakeReport",
    "BindReport",
    "BindingReport",
    "BonePose",
    "Bones",
    "Deformer",
    "DualQuaternionDeformer",
    "InputError",
    "JointControls",
    "LinearBlendDeformer",
    "NormalsSpec",
    "Rig",
    "SkelStage",
    "Skeleton",
    "SkinnedMesh",
    "StageInfo",
    "WarpdeformError",
    "__version__",
    "bake",
    "bind",
    "bind_closest",
    "bind_layer",
    "bind_mesh",
    "binding_report",
    "compare",
    "default_influence",
    "default_output_path",
    "make_deformer",
    "open_stage",
    "parse_frame_spec",
    "pose_bones",
    "project_closest",
    "skinning_transforms",
]
