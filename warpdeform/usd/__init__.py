"""USD in and out: the only package that imports ``pxr``.

Owns: opening stages and reading rigs through UsdSkel (skeletons, skinned meshes, animation, joint
controls), the stored binding's primvars and topology fingerprint, the bake and binding layer writers
with their atomic save, and authoring the project's synthetic stages. Imports ``warpdeform.types`` and
``warpdeform.errors`` only.

Modules, one job each: ``stage`` (open a stage, read its rigs, per-time transforms), ``mesh`` (one
skinned Mesh prim), ``stored_binding`` (the binding's attributes, fingerprint, reading and authoring
it), ``layers`` (the layer writers and their atomic save), ``author`` (synthetic stages), ``validate``
(checks of every array and setting read, before any work, and the capture of USD's own diagnostics),
``values`` (small helpers they share), ``edits`` (surface edit layers on a mesh, SKETCH.md 6.6, importing
``warpdeform.sketch.edits``) and ``camera`` (a Camera prim as a sketch camera, importing
``warpdeform.sketch.camera``).
"""

from warpdeform.usd.author import author_crowd_stage, author_skinned_stage
from warpdeform.usd.camera import read_camera
from warpdeform.usd.edits import EDITS_ATTRIBUTE, read_mesh_edits, read_surface_edits, write_surface_edits
from warpdeform.usd.layers import OUTPUT_EXTENSIONS, BakeLayerWriter, BindingLayerWriter
from warpdeform.usd.stage import (
    CONTROL_ATTRIBUTES,
    INFLUENCE_ATTRIBUTE,
    SkelStage,
    StageInfo,
    open_stage,
    parse_frame_spec,
)
from warpdeform.usd.stored_binding import BINDING_ATTRIBUTES

__all__ = [
    "BINDING_ATTRIBUTES",
    "CONTROL_ATTRIBUTES",
    "EDITS_ATTRIBUTE",
    "INFLUENCE_ATTRIBUTE",
    "OUTPUT_EXTENSIONS",
    "BakeLayerWriter",
    "BindingLayerWriter",
    "SkelStage",
    "StageInfo",
    "author_crowd_stage",
    "author_skinned_stage",
    "open_stage",
    "parse_frame_spec",
    "read_camera",
    "read_mesh_edits",
    "read_surface_edits",
    "write_surface_edits",
]
