"""USD in and out: the only package that imports ``pxr``.

Owns: opening stages and reading rigs through UsdSkel (skeletons, skinned meshes, animation, joint
controls), the stored binding's primvars and topology fingerprint, the bake and binding layer writers
with their atomic save, and authoring the project's synthetic stages. Imports ``warpdeform.types`` and
``warpdeform.errors`` only.
"""

from .stage import (
    BINDING_ATTRIBUTES,
    CONTROL_ATTRIBUTES,
    INFLUENCE_ATTRIBUTE,
    OUTPUT_EXTENSIONS,
    BakeLayerWriter,
    BindingLayerWriter,
    SkelStage,
    StageInfo,
    author_skinned_stage,
    open_stage,
    parse_frame_spec,
)

__all__ = [
    "BINDING_ATTRIBUTES",
    "CONTROL_ATTRIBUTES",
    "INFLUENCE_ATTRIBUTE",
    "OUTPUT_EXTENSIONS",
    "BakeLayerWriter",
    "BindingLayerWriter",
    "SkelStage",
    "StageInfo",
    "author_skinned_stage",
    "open_stage",
    "parse_frame_spec",
]
