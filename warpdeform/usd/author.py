"""Authoring synthetic UsdSkel stages: a SkelRoot with one Skeleton, its meshes (points, topology,
influences, optional normals) and an optional animation, saved as a new file.

The project's example and test rigs (``warpdeform.rigs``, ``tests/meshes.py``) and the benchmarks build
their stages with it. Imports ``pxr`` and NumPy only.
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

__all__ = ["author_crowd_stage", "author_skinned_stage"]


def _set_xform(prim: Usd.Prim, matrix: np.ndarray | None) -> None:
    """Give ``prim`` one transform op holding ``matrix`` ((4, 4), row-vector); None authors none."""
    if matrix is None:
        return
    UsdGeom.Xformable(prim).AddTransformOp().Set(Gf.Matrix4d(np.asarray(matrix, dtype=np.float64).tolist()))


def author_skinned_stage(
    path: str,
    *,
    root_name: str,
    joint_names: list[str],
    joint_bind: np.ndarray,
    joint_rest_local: np.ndarray,
    meshes: list[dict],
    animation: dict | None,
    skel_root_xform: np.ndarray | None = None,
    skeleton_xform: np.ndarray | None = None,
    up_axis: str = "Y",
    meters_per_unit: float = 0.01,
    time_codes_per_second: float = 24.0,
    time_range: tuple[float, float] | None = None,
    comment: str = "",
) -> None:
    """Author a UsdSkel character: ``/<root_name>`` (SkelRoot) with a Skeleton, meshes and an animation.

    Args:
        path: file to create (overwritten).
        root_name: name of the SkelRoot, which is also the default prim.
        joint_names: joint paths (``"a"``, ``"a/b"``), parents before children.
        joint_bind: joint-to-skeleton-space bind transforms, (joint_count, 4, 4), row-vector.
        joint_rest_local: joint-to-parent rest transforms, (joint_count, 4, 4).
        meshes: dicts with ``name``, ``points`` (n, 3), ``face_vertex_counts``, ``face_vertex_indices``,
            ``joint_indices`` and ``joint_weights`` (n, k), optional ``xform`` (4, 4) local transform,
            ``geom_bind`` (4, 4), ``normals`` (m, 3) with ``normals_interpolation`` and
            ``normals_primvar`` (bool, author ``primvars:normals`` indexed by ``normals_indices``),
            ``constant_influences`` (bool, one influence set for the whole mesh) and ``display_color``.
        animation: dict with ``times`` (T,), ``translations`` (T, J, 3), ``rotations`` (T, J, 4) as
            (x, y, z, w) and ``scales`` (T, J, 3), all joint-local; None for no animation.
        skel_root_xform, skeleton_xform: local transforms of the SkelRoot and the Skeleton.
    """
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    stage.SetTimeCodesPerSecond(time_codes_per_second)
    stage.SetFramesPerSecond(time_codes_per_second)
    if time_range is not None:
        stage.SetStartTimeCode(time_range[0])
        stage.SetEndTimeCode(time_range[1])
    if comment:
        stage.GetRootLayer().comment = comment
    root = UsdSkel.Root.Define(stage, f"/{root_name}")
    stage.SetDefaultPrim(root.GetPrim())
    _set_xform(root.GetPrim(), skel_root_xform)

    skeleton = UsdSkel.Skeleton.Define(stage, f"/{root_name}/Skeleton")
    _set_xform(skeleton.GetPrim(), skeleton_xform)
    skeleton.CreateJointsAttr(joint_names)
    skeleton.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(m.tolist()) for m in joint_bind]))
    skeleton.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(m.tolist()) for m in joint_rest_local]))
    skel_binding = UsdSkel.BindingAPI.Apply(skeleton.GetPrim())

    if animation is not None:
        anim = UsdSkel.Animation.Define(stage, f"/{root_name}/Skeleton/Animation")
        anim.CreateJointsAttr(joint_names)
        translations = anim.CreateTranslationsAttr()
        rotations = anim.CreateRotationsAttr()
        scales = anim.CreateScalesAttr()
        for i, time in enumerate(animation["times"]):
            translations.Set(Vt.Vec3fArray.FromNumpy(np.asarray(animation["translations"][i], np.float32)), time)
            quats = [Gf.Quatf(float(q[3]), float(q[0]), float(q[1]), float(q[2])) for q in animation["rotations"][i]]
            rotations.Set(Vt.QuatfArray(quats), time)
            scales.Set(Vt.Vec3hArray([Gf.Vec3h(*map(float, s)) for s in animation["scales"][i]]), time)
        skel_binding.CreateAnimationSourceRel().SetTargets([anim.GetPath()])

    for spec in meshes:
        mesh = UsdGeom.Mesh.Define(stage, f"/{root_name}/{spec['name']}")
        _set_xform(mesh.GetPrim(), spec.get("xform"))
        points = np.asarray(spec["points"], np.float32)
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(spec["face_vertex_counts"], np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(spec["face_vertex_indices"], np.int32)))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([points.min(0), points.max(0)])))
        if "display_color" in spec:
            mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(*spec["display_color"])]))
        if "normals" in spec:
            values = Vt.Vec3fArray.FromNumpy(np.asarray(spec["normals"], np.float32))
            if spec.get("normals_primvar"):
                primvar = UsdGeom.PrimvarsAPI(mesh.GetPrim()).CreatePrimvar(
                    "normals", Sdf.ValueTypeNames.Normal3fArray, spec["normals_interpolation"]
                )
                primvar.Set(values)
                if "normals_indices" in spec:
                    primvar.SetIndices(Vt.IntArray.FromNumpy(np.asarray(spec["normals_indices"], np.int32)))
            else:
                mesh.CreateNormalsAttr(values)
                mesh.SetNormalsInterpolation(spec["normals_interpolation"])
        binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
        binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
        joint_indices = np.asarray(spec["joint_indices"], np.int32)
        influence_count = joint_indices.shape[1]
        constant = bool(spec.get("constant_influences", False))
        binding.CreateJointIndicesPrimvar(constant, influence_count).Set(Vt.IntArray.FromNumpy(joint_indices.ravel()))
        binding.CreateJointWeightsPrimvar(constant, influence_count).Set(
            Vt.FloatArray.FromNumpy(np.asarray(spec["joint_weights"], np.float32).ravel())
        )
        geom_bind = spec.get("geom_bind", np.eye(4))
        binding.CreateGeomBindTransformAttr(Gf.Matrix4d(np.asarray(geom_bind, np.float64).tolist()))
    stage.GetRootLayer().Save()


def author_crowd_stage(path: str, character: str, count: int, *, offset=(10.0, 0.0, 0.0),
                       time_range: tuple[float, float] = (1.0, 48.0), time_codes_per_second: float = 24.0,
                       up_axis: str = "Y") -> None:
    """Author a crowd: ``/Crowd/c<i>`` for i < ``count``, each an untyped prim referencing the default prim
    of ``character`` (a path as the new layer should store it, e.g. relative to ``path``) and translated
    by ``i * offset`` (so each is its own SkelRoot, skeleton and animation, where its reference puts it).
    The stage gets ``time_range`` and ``time_codes_per_second`` (frames per second the same)."""
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, up_axis)
    stage.SetStartTimeCode(time_range[0])
    stage.SetEndTimeCode(time_range[1])
    stage.SetTimeCodesPerSecond(time_codes_per_second)
    stage.SetFramesPerSecond(time_codes_per_second)
    stage.DefinePrim("/Crowd", "Xform")
    width = len(str(max(count - 1, 0)))
    for i in range(count):
        prim = stage.DefinePrim(f"/Crowd/c{i:0{width}d}")  # untyped: the reference's SkelRoot type composes
        prim.GetReferences().AddReference(character)
        UsdGeom.Xformable(prim).AddTranslateOp(opSuffix="crowd").Set(Gf.Vec3d(*(float(c) * i for c in offset)))
    stage.GetRootLayer().Save()
