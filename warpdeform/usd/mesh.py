"""Reading one skinned Mesh prim into a :class:`~warpdeform.types.SkinnedMesh`: rest points and
topology, joint influences remapped from the mesh's ``skel:joints`` order onto the skeleton's,
``geomBindTransform``, authored normals, and the binding stored on it.

:class:`~warpdeform.usd.stage.SkelStage` calls it for every skinning target UsdSkel finds. Imports
``pxr``, NumPy, ``warpdeform.types``, ``warpdeform.errors``, ``warpdeform.usd.values`` and
``warpdeform.usd.stored_binding``.
"""

from __future__ import annotations

import numpy as np
from pxr import UsdGeom, UsdSkel

from warpdeform.errors import InputError
from warpdeform.types import NormalsSpec, Skeleton, SkinnedMesh
from warpdeform.usd.stored_binding import read_stored_binding
from warpdeform.usd.validate import check_skinning, checked_array, value_type
from warpdeform.usd.values import all_finite, as_matrix4

__all__ = ["read_normals", "read_skinned_mesh"]

# Value types whose normals are read (UsdGeom's normal3f[] and its other precisions).
_VEC3_ARRAYS = ("float3[]", "double3[]", "half3[]")


def read_skinned_mesh(
    target: UsdSkel.SkinningQuery, skeleton: Skeleton, label: str, warnings: list[str]
) -> SkinnedMesh:
    """The mesh ``target`` skins with ``skeleton``, with its stored binding if it has one.

    A stored binding that no longer fits is kept as ``binding_problem`` (a message), not raised.

    Args:
        target: UsdSkel's skinning query of a Mesh prim.
        skeleton: the skeleton it binds to (joint order for the influences).
        label: the start of every error message (the stage's path).
        warnings: gets one-line notes about features that are not applied or were rewritten.

    Raises:
        InputError: the mesh's points, faces, influences or geomBindTransform are unusable.
    """
    prim = target.GetPrim()
    path = str(prim.GetPath())
    where = f"{label}: mesh {path}"
    mesh = UsdGeom.Mesh(prim)
    points_attr = mesh.GetPointsAttr()
    points = checked_array(points_attr, "vec3[]", where, width=3)
    if points is None or len(points) == 0:
        raise InputError(f"{where}: has no points")
    if points_attr.GetNumTimeSamples() > 1:
        warnings.append(f"{path}: points are time-sampled; the first sample is used as the rest shape")
    points = points.astype(np.float32)
    if not all_finite(points):
        raise InputError(f"{where}: points contain NaN or inf")
    # (points == first point) in one pass: a per-axis np.ptp over axis 0 costs ~90 ms at 1 M points.
    if len(points) > 1 and (points == points[0]).all():
        # Every size the deformers and metrics scale by (bounding diagonal, bone radii) would be zero.
        raise InputError(f"{where}: all {len(points)} points coincide (the mesh has no extent)")
    counts = checked_array(mesh.GetFaceVertexCountsAttr(), "int[]", where)
    indices = checked_array(mesh.GetFaceVertexIndicesAttr(), "int[]", where)
    counts = np.zeros(0, np.int32) if counts is None else counts.astype(np.int32)
    indices = np.zeros(0, np.int32) if indices is None else indices.astype(np.int32)
    if counts.sum() != len(indices) or (len(indices) and (indices.min() < 0 or indices.max() >= len(points))):
        raise InputError(f"{where}: faceVertexCounts/faceVertexIndices do not match its {len(points)} points")
    if len(counts) and counts.min() < 3:
        raise InputError(f"{where}: has a face with fewer than 3 vertices")
    left_handed = mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded

    point_count = len(points)
    mesh_joint_order = target.GetJointOrder()
    mesh_joints = [str(j) for j in mesh_joint_order] if mesh_joint_order else skeleton.joint_names
    owner = "its skel:joints" if mesh_joint_order else f"skeleton {skeleton.path}"
    # The authored influences first: UsdSkel returns None (and warns) for lengths that disagree.
    check_skinning(target, point_count, len(mesh_joints), owner, where)

    geom_bind = as_matrix4(target.GetGeomBindTransform())
    if not all_finite(geom_bind):
        raise InputError(f"{where}: geomBindTransform contains NaN or inf")

    influence_count = int(target.GetNumInfluencesPerComponent())
    influences = target.ComputeJointInfluences()
    if influences is None:
        raise InputError(f"{where}: UsdSkel could not read its joint influences")
    joint_indices, joint_weights = influences
    joint_indices = np.array(joint_indices, dtype=np.int64)
    joint_weights = np.array(joint_weights, dtype=np.float32)
    rigid = target.IsRigidlyDeformed()
    expected = influence_count if rigid else point_count * influence_count
    if len(joint_indices) != expected or len(joint_weights) != expected:
        raise InputError(
            f"{where}: has {len(joint_indices)} joint indices and {len(joint_weights)} weights; "
            f"{expected} expected ({influence_count} per {'prim' if rigid else 'point'})"
        )
    skel_index = {name: i for i, name in enumerate(skeleton.joint_names)}
    missing = skeleton.joint_count  # identity slot, as UsdSkel's mapper uses for unmapped joints
    remap = np.array([skel_index.get(name, missing) for name in mesh_joints], dtype=np.int32)
    joint_indices = remap[joint_indices].reshape(-1, influence_count)
    joint_weights = joint_weights.reshape(-1, influence_count)
    if rigid:
        joint_indices = np.repeat(joint_indices, point_count, axis=0)
        joint_weights = np.repeat(joint_weights, point_count, axis=0)
    if target.HasBlendShapes():
        warnings.append(f"{path}: blend shapes are not applied")

    skinned = SkinnedMesh(
        path=path,
        points=points,
        face_vertex_counts=counts,
        face_vertex_indices=indices,
        left_handed=left_handed,
        geom_bind=geom_bind,
        joint_indices=joint_indices.astype(np.int32),
        joint_weights=joint_weights,
        skinning_method=str(target.GetSkinningMethod()),
        normals=read_normals(mesh, point_count, counts, warnings),
    )
    try:
        skinned.binding = read_stored_binding(prim, skinned, skeleton, where, warnings)
    except InputError as problem:
        skinned.binding_problem = str(problem)
    return skinned


def read_normals(mesh: UsdGeom.Mesh, point_count: int, counts: np.ndarray, warnings: list[str]) -> NormalsSpec | None:
    """How ``mesh`` authors normals (``primvars:normals`` wins over ``normals``), or None if it does not.

    Normals that cannot be used as authored (constant, or the wrong count for their interpolation)
    come back as vertex normals to recompute, with a note in ``warnings``.
    """
    expected = {
        "vertex": point_count,
        "varying": point_count,
        "faceVarying": int(counts.sum()),
        "uniform": len(counts),
    }
    primvar = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar("normals")
    if primvar and primvar.HasAuthoredValue():
        attribute, read = "primvars:normals", primvar.ComputeFlattened
        interpolation, indexed = str(primvar.GetInterpolation()), bool(primvar.IsIndexed())
    elif mesh.GetNormalsAttr().HasAuthoredValue():
        attribute, read = "normals", mesh.GetNormalsAttr().Get
        interpolation, indexed = str(mesh.GetNormalsInterpolation()), False
    else:
        return None
    value = read()
    # The value's own type: USD reports a schema attribute's type even where a layer authors another.
    usable = value is not None and value_type(value) in _VEC3_ARRAYS
    rest_normals = np.array(value if usable else [], dtype=np.float32).reshape(-1, 3)
    spec = NormalsSpec(attribute=attribute, interpolation=interpolation, indexed=indexed, rest_normals=rest_normals)
    if not usable or expected.get(spec.interpolation) != len(spec.rest_normals) or not all_finite(spec.rest_normals):
        # Unusable as authored (another type, constant, the wrong count, NaN or inf): recompute per
        # point and say so.
        warnings.append(
            f"{mesh.GetPath()}: {spec.attribute} ({spec.interpolation}, {len(spec.rest_normals)} values"
            f"{'' if usable or value is None else ', ' + value_type(value)}) "
            "is rewritten as vertex normals"
        )
        spec = NormalsSpec(spec.attribute, "vertex", spec.indexed, np.zeros((0, 3), np.float32))
    return spec
