"""The stored attachment binding: its attribute names on a Mesh prim, the topology fingerprint that
ties it to a mesh, reading it back (refusing one that no longer fits) and authoring it into a layer.

``warpdeform bind`` writes it (through :class:`~warpdeform.usd.layers.BindingLayerWriter`); bake and
compare read it (through :class:`~warpdeform.usd.stage.SkelStage`). Imports ``pxr``, NumPy,
``warpdeform.types``, ``warpdeform.errors`` and ``warpdeform.usd.values``.
"""

from __future__ import annotations

import hashlib

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from warpdeform.errors import InputError
from warpdeform.types import AttachmentBinding, Bones, Skeleton, SkinnedMesh
from warpdeform.usd.values import all_finite

__all__ = ["BINDING_ATTRIBUTES", "read_stored_binding", "topology_fingerprint", "write_stored_binding"]

BINDING_ATTRIBUTES = {
    "bone": "primvars:warpdeform:bone",
    "t": "primvars:warpdeform:t",
    "scale": "primvars:warpdeform:scale",
    "bone_joints": "warpdeform:boneJoints",
    "bone_children": "warpdeform:boneChildren",
    "bone_heads": "warpdeform:boneHeads",
    "bone_tails": "warpdeform:boneTails",
    "bone_candidates": "warpdeform:boneCandidates",
    "joints": "warpdeform:joints",
    "joint_influence": "warpdeform:jointInfluence",
    "topology": "warpdeform:bindingTopology",
    "mode": "warpdeform:bindingMode",
}
"""Vertex primvars: ``bone`` (int, index into the mesh's bone table), ``t`` (float in [0, 1]), ``scale``
(vector3f, rest scale vector s = v - a in skeleton space). Bone table, one entry per bone: driving
joint and distal joint paths (token; "" for a leaf extension), bind-pose head and tail (double3,
skeleton space), whether vertices may bind to it (bool). ``joints`` (token[]) and ``jointInfluence``
(double[], scene units) give each joint's influence length; ``bindingTopology`` fingerprints the
mesh's point count and faces; ``bindingMode`` records how the binding was made."""


def topology_fingerprint(mesh: SkinnedMesh) -> str:
    """``points=N faces=F sha1=...`` of the mesh's point count, faceVertexCounts and faceVertexIndices."""
    digest = hashlib.sha1()
    digest.update(np.int64(mesh.point_count).tobytes())
    digest.update(np.ascontiguousarray(mesh.face_vertex_counts, dtype="<i4").tobytes())
    digest.update(np.ascontiguousarray(mesh.face_vertex_indices, dtype="<i4").tobytes())
    return f"points={mesh.point_count} faces={len(mesh.face_vertex_counts)} sha1={digest.hexdigest()}"


def read_stored_binding(
    prim: Usd.Prim, mesh: SkinnedMesh, skeleton: Skeleton, where: str, warnings: list[str]
) -> AttachmentBinding | None:
    """The binding stored on ``prim`` (:data:`BINDING_ATTRIBUTES`), or None if it has none.

    Args:
        prim: the Mesh prim ``mesh`` was read from.
        mesh: the mesh as read now (its points and topology).
        skeleton: the skeleton that drives it.
        where: the start of every error message (``"<file>: mesh <path>"``).
        warnings: gets a one-line note if the points moved since the binding was made.

    Raises:
        InputError: the stored binding is incomplete or no longer fits the mesh (topology, point count)
            or the skeleton (joints, bind pose).
    """
    if not prim.HasAttribute(BINDING_ATTRIBUTES["bone"]):
        return None
    try:
        return _read(prim, mesh, skeleton, where, warnings)
    except (ValueError, TypeError, IndexError) as error:
        # A stored attribute re-authored with another type or shape: as unusable as a missing one.
        raise InputError(f"{where}: stored binding has a value of the wrong type or shape "
                         f"({' '.join(str(error).split())[:200]}); bind it again with warpdeform bind") from None


def _read(prim: Usd.Prim, mesh: SkinnedMesh, skeleton: Skeleton, where: str, warnings: list[str]) -> AttachmentBinding:
    """:func:`read_stored_binding` of a prim that has one; NumPy raises on values of the wrong type."""
    names = BINDING_ATTRIBUTES

    def get(key):
        attr = prim.GetAttribute(names[key])
        value = attr.Get() if attr else None
        if value is None:
            raise InputError(f"{where}: stored binding lacks {names[key]}")
        return value

    fingerprint = topology_fingerprint(mesh)
    if str(get("topology")) != fingerprint:
        raise InputError(
            f"{where}: its stored binding ({names['topology']}) was made for another topology "
            f"({get('topology')}, now {fingerprint}); bind it again with warpdeform bind"
        )
    vertex_bone = np.array(get("bone"), dtype=np.int32)
    vertex_t = np.array(get("t"), dtype=np.float32)
    vertex_offset = np.array(get("scale"), dtype=np.float32).reshape(-1, 3)
    n = mesh.point_count
    if not (len(vertex_bone) == len(vertex_t) == len(vertex_offset) == n):
        raise InputError(f"{where}: stored binding has {len(vertex_bone)} bones, {len(vertex_t)} t and "
                         f"{len(vertex_offset)} scale values for {n} points")
    joint_index = {name: i for i, name in enumerate(skeleton.joint_names)}

    def joint(name, allow_empty=False):
        if allow_empty and name == "":
            return -1
        if name not in joint_index:
            raise InputError(f"{where}: stored binding names joint '{name}', which skeleton {skeleton.path} lacks")
        return joint_index[name]

    bone_joint = np.array([joint(str(j)) for j in get("bone_joints")], dtype=np.int32)
    bone_child = np.array([joint(str(j), allow_empty=True) for j in get("bone_children")], dtype=np.int32)
    bone_head = np.array(get("bone_heads"), dtype=np.float64).reshape(-1, 3)
    bone_tail = np.array(get("bone_tails"), dtype=np.float64).reshape(-1, 3)
    bone_candidate = np.array(get("bone_candidates"), dtype=bool).astype(np.int32)
    bone_count = len(bone_joint)
    if not (len(bone_child) == len(bone_head) == len(bone_tail) == len(bone_candidate) == bone_count) or bone_count == 0:
        raise InputError(f"{where}: stored binding's bone table is inconsistent ({bone_count} bones)")
    if vertex_bone.min() < 0 or vertex_bone.max() >= bone_count:
        raise InputError(f"{where}: stored binding's {names['bone']} refers to a bone outside its {bone_count} bones")
    if not (all_finite(vertex_t) and all_finite(vertex_offset) and all_finite(bone_head) and all_finite(bone_tail)):
        raise InputError(f"{where}: stored binding contains NaN or inf")
    scale = max(float(np.linalg.norm(np.ptp(skeleton.joint_position, axis=0))), 1e-12)
    moved = np.linalg.norm(bone_head - skeleton.joint_position[bone_joint], axis=1)
    if moved.max() > 1e-5 * scale:
        b = int(np.argmax(moved))
        raise InputError(f"{where}: joint '{skeleton.joint_names[bone_joint[b]]}' has moved in the bind pose since "
                         "the binding was made; bind it again with warpdeform bind")
    bones = Bones(
        bone_joint=bone_joint, bone_child=bone_child, bone_head=bone_head, bone_tail=bone_tail,
        bone_candidate=bone_candidate,
        bone_name=[f"{skeleton.joint_names[j]} -> {skeleton.joint_names[c]}" if c >= 0 else f"{skeleton.joint_names[j]} (leaf)"
                   for j, c in zip(bone_joint, bone_child, strict=True)],
    )
    influence = np.zeros(skeleton.joint_count)
    for name, value in zip(get("joints"), get("joint_influence"), strict=False):
        influence[joint(str(name))] = float(value)
    binding = AttachmentBinding(bones, vertex_bone, vertex_t, vertex_offset, joint_influence=influence)
    drift = np.abs(binding.rest_points() - mesh.points_skel).max()
    # Column by column: np.ptp over axis 0 of an (n, 3) array is ~15x slower (~90 ms at 1 M points).
    diagonal = max(float(np.linalg.norm([np.ptp(mesh.points_skel[:, k]) for k in range(3)])), 1e-12)
    if drift > 1e-4 * diagonal:
        warnings.append(f"{mesh.path}: points moved by up to {drift:.3g} since the binding was made; "
                        "the binding's rest shape is used (bind again to follow the new points)")
    return binding


def write_stored_binding(
    layer: Sdf.Layer, mesh: SkinnedMesh, skeleton: Skeleton, binding: AttachmentBinding, mode: str
) -> None:
    """Author ``binding`` of ``mesh`` into ``layer`` as :data:`BINDING_ATTRIBUTES` on an over of the mesh
    prim; ``mode`` is recorded as how it was made."""
    names = BINDING_ATTRIBUTES
    prim = Sdf.CreatePrimInLayer(layer, Sdf.Path(mesh.path))
    types = Sdf.ValueTypeNames
    bones = binding.bones

    def attribute(key, type_name, value, *, primvar=False):
        spec = Sdf.AttributeSpec(prim, names[key], type_name, variability=Sdf.VariabilityVarying if primvar else Sdf.VariabilityUniform)
        if primvar:
            spec.SetInfo("interpolation", UsdGeom.Tokens.vertex)
        spec.custom = not primvar
        spec.default = value

    attribute("bone", types.IntArray, Vt.IntArray.FromNumpy(np.ascontiguousarray(binding.vertex_bone, np.int32)), primvar=True)
    attribute("t", types.FloatArray, Vt.FloatArray.FromNumpy(np.ascontiguousarray(binding.vertex_t, np.float32)), primvar=True)
    attribute("scale", types.Vector3fArray, Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(binding.vertex_offset, np.float32)),
              primvar=True)
    joint_names = skeleton.joint_names
    attribute("bone_joints", types.TokenArray, [joint_names[j] for j in bones.bone_joint])
    attribute("bone_children", types.TokenArray, [joint_names[c] if c >= 0 else "" for c in bones.bone_child])
    attribute("bone_heads", types.Double3Array, Vt.Vec3dArray.FromNumpy(np.ascontiguousarray(bones.bone_head, np.float64)))
    attribute("bone_tails", types.Double3Array, Vt.Vec3dArray.FromNumpy(np.ascontiguousarray(bones.bone_tail, np.float64)))
    attribute("bone_candidates", types.BoolArray, [bool(c) for c in bones.bone_candidate])
    attribute("joints", types.TokenArray, list(joint_names))
    influence = binding.joint_influence if binding.joint_influence is not None else np.zeros(skeleton.joint_count)
    attribute("joint_influence", types.DoubleArray, Vt.DoubleArray.FromNumpy(np.ascontiguousarray(influence, np.float64)))
    attribute("topology", types.String, topology_fingerprint(mesh))
    attribute("mode", types.Token, mode)
