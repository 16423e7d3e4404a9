"""All USD reading and writing (usd-core): rigs in, baked layers out, synthetic rigs authored.

Reading goes through UsdSkel's own queries: ``UsdSkel.Cache`` finds every SkelRoot's skeleton bindings
and skinned meshes, ``SkeletonQuery`` maps the animation's joint order onto the skeleton's and computes
joint transforms per time, ``SkinningQuery`` gives influences, the mesh's own ``skel:joints`` order and
``geomBindTransform``. Skinned points live in skeleton space; they reach the mesh's own space through
skeleton-to-world and then world-to-mesh (what ``UsdSkel.BakeSkinning`` does), so meshes and skeletons
with different transforms come out right.

Writing produces a new layer that sublayers the input and holds only ``over``s.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import uuid
from dataclasses import dataclass, field

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, UsdUtils, Vt

from warpdeform.errors import InputError
from warpdeform.types import AttachmentBinding, Bones, JointControls, NormalsSpec, Rig, Skeleton, SkinnedMesh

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

OUTPUT_EXTENSIONS = (".usda", ".usdc", ".usd")

# Per-joint attributes warpdeform reads from a Skeleton prim (float[], one value per joint, joint order).
INFLUENCE_ATTRIBUTE = "warpdeform:influence"
"""Influence length of each joint's smoothing zone (scene units); <= 0 keeps the automatic value."""
CONTROL_ATTRIBUTES = {
    "thickness": "warpdeform:thickness",
    "bulge": "warpdeform:bulge",
    "bulge_center": "warpdeform:bulgeCenter",
    "bulge_width": "warpdeform:bulgeWidth",
}
"""Animatable shape controls (see :class:`~warpdeform.types.JointControls`); time samples are baked."""

# A stored attachment binding on a Mesh prim (``warpdeform bind`` writes it; bake, compare read it).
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


def _tf_message(error: Exception) -> str:
    """The first quoted message of a Tf error, on one line."""
    text = str(error)
    match = re.search(r": '(.*?)'\s*$", text.strip().splitlines()[0] if text.strip() else "")
    if match:
        return match.group(1)
    quoted = re.findall(r"'([^']*)'", text)
    return (quoted[-1] if quoted else text.strip().replace("\n", " "))[:300]


def open_stage(path: str) -> Usd.Stage:
    """Open ``path`` read-only as a stage.

    Raises:
        InputError: missing file, a folder, or not a USD file.
    """
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    if os.path.isdir(path):
        raise InputError(f"{path}: is a folder, not a USD file")
    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Tf.ErrorException as error:
        raise InputError(f"{path}: not a USD file ({_tf_message(error)})") from None
    if stage is None:
        raise InputError(f"{path}: not a USD file")
    return stage


def parse_frame_spec(spec: str) -> list[float]:
    """Time codes of a usdrecord-style FRAMESPEC (``10``, ``1:48``, ``1:48x0.5``).

    Raises:
        InputError: the spec does not parse.
    """
    try:
        frame_range = UsdUtils.TimeCodeRange.CreateFromFrameSpec(spec)
    except Tf.ErrorException as error:
        raise InputError(f"--frames {spec!r}: {_tf_message(error)}") from None
    if not frame_range.IsValid():
        raise InputError(f"--frames {spec!r}: not a valid frame range (use START:END or START:ENDxSTEP)")
    return [code.GetValue() for code in frame_range]


@dataclass
class StageInfo:
    """Stage metadata a baked layer copies so that consumers read it the same way."""

    up_axis: str
    meters_per_unit: float
    time_codes_per_second: float
    frames_per_second: float
    start_time_code: float
    end_time_code: float
    has_time_range: bool
    default_prim: str


def _finite(values) -> bool:
    return bool(np.all(np.isfinite(values)))


def _matrix(value) -> np.ndarray:
    return np.array(value, dtype=np.float64).reshape(4, 4)


def _xform_time_samples(prim: Usd.Prim) -> list[float]:
    """Time samples of the transforms of ``prim`` and all its ancestors."""
    times: list[float] = []
    while prim and not prim.IsPseudoRoot():
        if prim.IsA(UsdGeom.Xformable):
            times.extend(UsdGeom.Xformable(prim).GetTimeSamples())
        prim = prim.GetParent()
    return times


@dataclass
class _RigQueries:
    skel_query: UsdSkel.SkeletonQuery
    skel_prim: Usd.Prim
    mesh_prims: list[Usd.Prim]
    skel_root_prim: Usd.Prim


class SkelStage:
    """A stage opened for deformation: its rigs, metadata and per-time transforms.

    Attributes:
        path: the file it was opened from.
        stage: the composed ``Usd.Stage`` (never saved).
        rigs: one :class:`~warpdeform.types.Rig` per skeleton binding, over every SkelRoot.
        info: stage metadata.
        warnings: one-line notes about prims that were skipped or features that were not applied.
    """

    def __init__(self, path: str):
        self.path = path
        self.stage = open_stage(path)
        self.warnings: list[str] = []
        self.info = self._read_info()
        self.rigs: list[Rig] = []
        self._queries: list[_RigQueries] = []
        self._xform_cache = UsdGeom.XformCache()
        self._read_rigs()

    # -- reading --------------------------------------------------------------------------------

    def _read_info(self) -> StageInfo:
        stage = self.stage
        default_prim = stage.GetDefaultPrim()
        return StageInfo(
            up_axis=str(UsdGeom.GetStageUpAxis(stage)),
            meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
            time_codes_per_second=float(stage.GetTimeCodesPerSecond()),
            frames_per_second=float(stage.GetFramesPerSecond()),
            start_time_code=float(stage.GetStartTimeCode()),
            end_time_code=float(stage.GetEndTimeCode()),
            has_time_range=bool(stage.HasAuthoredTimeCodeRange()),
            default_prim=default_prim.GetName() if default_prim else "",
        )

    def _read_rigs(self) -> None:
        label = self.path
        predicate = Usd.TraverseInstanceProxies()
        roots = [p for p in self.stage.Traverse(predicate) if p.IsA(UsdSkel.Root)]
        if not roots:
            raise InputError(f"{label}: no SkelRoot prim, so nothing is skinned")
        cache = UsdSkel.Cache()
        seen_meshes: set[str] = set()
        for root_prim in roots:
            root = UsdSkel.Root(root_prim)
            cache.Populate(root, predicate)
            for binding in cache.ComputeSkelBindings(root, predicate):
                skel = binding.GetSkeleton()
                skel_query = cache.GetSkelQuery(skel)
                if not skel_query:
                    raise InputError(f"{label}: skeleton {skel.GetPath()} is not valid (check skel:joints order)")
                skeleton = self._read_skeleton(skel_query)
                meshes, prims = [], []
                for target in binding.GetSkinningTargets():
                    prim = target.GetPrim()
                    key = str(prim.GetPath())
                    if key in seen_meshes:
                        continue
                    if not prim.IsA(UsdGeom.Mesh):
                        self.warnings.append(f"{key}: skinned {prim.GetTypeName()} is not a Mesh; left as is")
                        continue
                    if prim.IsInstanceProxy():
                        raise InputError(f"{label}: mesh {key} is inside an instance; its points cannot be overridden")
                    meshes.append(self._read_mesh(target, skeleton))
                    prims.append(prim)
                    seen_meshes.add(key)
                if not meshes:
                    continue
                anim_query = skel_query.GetAnimQuery()
                key_times = list(anim_query.GetJointTransformTimeSamples()) if anim_query else []
                key_times += _xform_time_samples(skel.GetPrim())
                for attribute in CONTROL_ATTRIBUTES.values():
                    attr = skel.GetPrim().GetAttribute(attribute)
                    if attr:
                        key_times += attr.GetTimeSamples()
                for prim in prims:
                    key_times += _xform_time_samples(prim)
                self.rigs.append(
                    Rig(
                        skel_root_path=str(root_prim.GetPath()),
                        skeleton=skeleton,
                        meshes=meshes,
                        animation_path=str(anim_query.GetPrim().GetPath()) if anim_query else None,
                        key_times=sorted(set(key_times)),
                    )
                )
                self._queries.append(_RigQueries(skel_query, skel.GetPrim(), prims, root_prim))
        if not self.rigs:
            raise InputError(f"{label}: no skinned mesh under SkelRoot {', '.join(str(r.GetPath()) for r in roots)}")

    def _read_skeleton(self, skel_query: UsdSkel.SkeletonQuery) -> Skeleton:
        path = str(skel_query.GetSkeleton().GetPath())
        names = [str(n) for n in skel_query.GetJointOrder()]
        parents = np.array(skel_query.GetTopology().GetParentIndices(), dtype=np.int32).reshape(-1)
        bind = np.array(skel_query.GetJointWorldBindTransforms(), dtype=np.float64).reshape(-1, 4, 4)
        if len(names) == 0:
            raise InputError(f"{self.path}: skeleton {path} has no joints")
        if bind.shape[0] != len(names):
            raise InputError(f"{self.path}: skeleton {path} has {bind.shape[0]} bindTransforms for {len(names)} joints")
        bad = np.flatnonzero(~np.isfinite(bind).all(axis=(1, 2)))
        if len(bad):
            raise InputError(f"{self.path}: skeleton {path}: joint '{names[bad[0]]}' has a non-finite bind transform")
        singular = np.flatnonzero(np.abs(np.linalg.det(bind[:, :3, :3])) < 1e-12)
        if len(singular):
            raise InputError(f"{self.path}: skeleton {path}: joint '{names[singular[0]]}' has a singular bind transform")
        influence = self._read_joint_floats(skel_query.GetSkeleton().GetPrim(), INFLUENCE_ATTRIBUTE, len(names), None)
        rest = None
        if skel_query.HasRestPose():
            rest = np.array(skel_query.ComputeJointLocalTransforms(Usd.TimeCode.Default(), True), dtype=np.float64)
            rest = rest.reshape(-1, 4, 4) if rest.size == len(names) * 16 else None
        return Skeleton(path=path, joint_names=names, joint_parent=parents, joint_bind=bind, joint_rest=rest,
                        joint_influence=influence)

    def _read_joint_floats(self, prim: Usd.Prim, name: str, count: int, time) -> np.ndarray | None:
        """A per-joint float[] attribute of a Skeleton at ``time`` (None: default), or None if unauthored."""
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            return None
        value = attr.Get(Usd.TimeCode.Default() if time is None else Usd.TimeCode(time))
        values = np.array(value if value is not None else [], dtype=np.float64).reshape(-1)
        if len(values) != count:
            raise InputError(f"{self.path}: {attr.GetPath()} has {len(values)} values for {count} joints")
        if not _finite(values):
            raise InputError(f"{self.path}: {attr.GetPath()} contains NaN or inf")
        return values

    def joint_controls(self, rig_index: int, time: float) -> JointControls | None:
        """The skeleton's authored shape controls at ``time`` (neutral where unauthored), or None if none are."""
        rig = self.rigs[rig_index]
        prim = self._queries[rig_index].skel_prim
        count = rig.skeleton.joint_count
        values = {key: self._read_joint_floats(prim, name, count, time) for key, name in CONTROL_ATTRIBUTES.items()}
        if all(v is None for v in values.values()):
            return None
        neutral = JointControls.neutral(count)
        return JointControls(**{
            key: (getattr(neutral, key) if v is None else v.astype(np.float32)) for key, v in values.items()
        })

    def _read_mesh(self, target: UsdSkel.SkinningQuery, skeleton: Skeleton) -> SkinnedMesh:
        prim = target.GetPrim()
        path = str(prim.GetPath())
        where = f"{self.path}: mesh {path}"
        mesh = UsdGeom.Mesh(prim)
        points_attr = mesh.GetPointsAttr()
        points = points_attr.Get(Usd.TimeCode.Default())
        if points is None:
            samples = points_attr.GetTimeSamples()
            points = points_attr.Get(samples[0]) if samples else None
        if points is None or len(points) == 0:
            raise InputError(f"{where}: has no points")
        if points_attr.GetNumTimeSamples() > 1:
            self.warnings.append(f"{path}: points are time-sampled; the first sample is used as the rest shape")
        points = np.array(points, dtype=np.float32).reshape(-1, 3)
        if not _finite(points):
            raise InputError(f"{where}: points contain NaN or inf")
        counts = np.array(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int32)
        indices = np.array(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int32)
        if counts.sum() != len(indices) or (len(indices) and (indices.min() < 0 or indices.max() >= len(points))):
            raise InputError(f"{where}: faceVertexCounts/faceVertexIndices do not match its {len(points)} points")
        if len(counts) and counts.min() < 3:
            raise InputError(f"{where}: has a face with fewer than 3 vertices")
        left_handed = mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded

        geom_bind = _matrix(target.GetGeomBindTransform())
        if not _finite(geom_bind):
            raise InputError(f"{where}: geomBindTransform contains NaN or inf")

        point_count = len(points)
        influence_count = int(target.GetNumInfluencesPerComponent())
        joint_indices, joint_weights = target.ComputeJointInfluences()
        joint_indices = np.array(joint_indices, dtype=np.int64)
        joint_weights = np.array(joint_weights, dtype=np.float32)
        rigid = target.IsRigidlyDeformed()
        expected = influence_count if rigid else point_count * influence_count
        if len(joint_indices) != expected or len(joint_weights) != expected:
            raise InputError(
                f"{where}: has {len(joint_indices)} joint indices and {len(joint_weights)} weights; "
                f"{expected} expected ({influence_count} per {'prim' if rigid else 'point'})"
            )
        mesh_joint_order = target.GetJointOrder()
        mesh_joints = [str(j) for j in mesh_joint_order] if mesh_joint_order else skeleton.joint_names
        bad = np.flatnonzero((joint_indices < 0) | (joint_indices >= len(mesh_joints)))
        if len(bad):
            first = int(bad[0])
            point = first if rigid else first // max(influence_count, 1)
            owner = "its skel:joints" if mesh_joint_order else f"skeleton {skeleton.path}"
            raise InputError(
                f"{where}: joint index {int(joint_indices[first])} (point {point}) is out of range: "
                f"{owner} has {len(mesh_joints)} joints"
            )
        if not _finite(joint_weights):
            raise InputError(f"{where}: jointWeights contain NaN or inf")
        skel_index = {name: i for i, name in enumerate(skeleton.joint_names)}
        missing = skeleton.joint_count  # identity slot, as UsdSkel's mapper uses for unmapped joints
        remap = np.array([skel_index.get(name, missing) for name in mesh_joints], dtype=np.int32)
        joint_indices = remap[joint_indices].reshape(-1, influence_count)
        joint_weights = joint_weights.reshape(-1, influence_count)
        if rigid:
            joint_indices = np.repeat(joint_indices, point_count, axis=0)
            joint_weights = np.repeat(joint_weights, point_count, axis=0)
        if target.HasBlendShapes():
            self.warnings.append(f"{path}: blend shapes are not applied")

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
            normals=self._read_normals(mesh, point_count, counts),
        )
        try:
            skinned.binding = self._read_binding(prim, skinned, skeleton, where)
        except InputError as problem:
            skinned.binding_problem = str(problem)
        return skinned

    def _read_binding(self, prim: Usd.Prim, mesh: SkinnedMesh, skeleton: Skeleton, where: str) -> AttachmentBinding | None:
        """The binding stored on ``prim`` (:data:`BINDING_ATTRIBUTES`), or None; refuses one that no longer
        fits the mesh (topology, point count) or the skeleton (joints, bind pose)."""
        names = BINDING_ATTRIBUTES
        if not prim.HasAttribute(names["bone"]):
            return None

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
        if not (_finite(vertex_t) and _finite(vertex_offset) and _finite(bone_head) and _finite(bone_tail)):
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
        attach = bone_head[vertex_bone] + vertex_t[:, None].astype(np.float64) * (bone_tail[vertex_bone] - bone_head[vertex_bone])
        drift = np.abs(attach + vertex_offset - mesh.points_skel).max()
        diagonal = max(float(np.linalg.norm(np.ptp(mesh.points_skel, axis=0))), 1e-12)
        if drift > 1e-4 * diagonal:
            self.warnings.append(f"{mesh.path}: points moved by up to {drift:.3g} since the binding was made; "
                                 "the binding's rest shape is used (bind again to follow the new points)")
        return binding

    def _read_normals(self, mesh: UsdGeom.Mesh, point_count: int, counts: np.ndarray) -> NormalsSpec | None:
        expected = {
            "vertex": point_count,
            "varying": point_count,
            "faceVarying": int(counts.sum()),
            "uniform": len(counts),
        }
        primvar = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar("normals")
        if primvar and primvar.HasAuthoredValue():
            spec = NormalsSpec(
                attribute="primvars:normals",
                interpolation=str(primvar.GetInterpolation()),
                indexed=bool(primvar.IsIndexed()),
                rest_normals=np.array(primvar.ComputeFlattened() or [], dtype=np.float32).reshape(-1, 3),
            )
        elif mesh.GetNormalsAttr().HasAuthoredValue():
            spec = NormalsSpec(
                attribute="normals",
                interpolation=str(mesh.GetNormalsInterpolation()),
                indexed=False,
                rest_normals=np.array(mesh.GetNormalsAttr().Get() or [], dtype=np.float32).reshape(-1, 3),
            )
        else:
            return None
        if expected.get(spec.interpolation) != len(spec.rest_normals):
            # Unusable as authored (constant, or the wrong count): recompute per point and say so.
            self.warnings.append(
                f"{mesh.GetPath()}: {spec.attribute} ({spec.interpolation}, {len(spec.rest_normals)} values) "
                "is rewritten as vertex normals"
            )
            spec = NormalsSpec(spec.attribute, "vertex", spec.indexed, np.zeros((0, 3), np.float32))
        return spec

    # -- sampling -------------------------------------------------------------------------------

    def sample_times(self, frame_spec: str | None = None) -> tuple[list[float], tuple[float, float]]:
        """Time codes to bake and the frame range they cover.

        Every frame of ``frame_spec`` (default: the stage's start to end time code, step 1) plus every
        key time of the animations and transforms inside that range, because points interpolate
        linearly between samples while skinned motion does not.
        """
        info = self.info
        if frame_spec:
            frames = parse_frame_spec(frame_spec)
        elif info.has_time_range:
            count = math.floor(info.end_time_code - info.start_time_code + 1e-9) + 1
            frames = [info.start_time_code + i for i in range(max(count, 1))]
        else:
            keys = sorted({t for rig in self.rigs for t in rig.key_times})
            frames = [keys[0], keys[-1]] if keys else [0.0]
        low, high = min(frames), max(frames)
        times = set(frames)
        for rig in self.rigs:
            times.update(t for t in rig.key_times if low - 1e-9 <= t <= high + 1e-9)
        merged: list[float] = []
        for t in sorted(times):
            if not merged or t - merged[-1] > 1e-9:
                merged.append(float(t))
        return merged, (float(low), float(high))

    def joint_transforms(self, rig_index: int, time: float) -> np.ndarray:
        """Joint-to-skeleton-space transforms of rig ``rig_index`` at ``time``, (joint_count, 4, 4).

        Raises:
            InputError: the animation yields NaN or inf for a joint.
        """
        query = self._queries[rig_index]
        rig = self.rigs[rig_index]
        xforms = np.array(query.skel_query.ComputeJointSkelTransforms(Usd.TimeCode(time)), dtype=np.float64)
        xforms = xforms.reshape(-1, 4, 4)
        if xforms.shape[0] != rig.skeleton.joint_count:
            raise InputError(f"{self.path}: skeleton {rig.skeleton.path}: joint transforms unavailable at time {time:g}")
        bad = np.flatnonzero(~np.isfinite(xforms).all(axis=(1, 2)))
        if len(bad):
            source = rig.animation_path or rig.skeleton.path
            raise InputError(
                f"{self.path}: animation {source}: joint '{rig.skeleton.joint_names[bad[0]]}' has a "
                f"non-finite (NaN or inf) transform at time {time:g}"
            )
        return xforms

    def skel_to_mesh(self, rig_index: int, mesh_index: int, time: float) -> np.ndarray:
        """Skeleton space -> mesh space at ``time``: skelLocalToWorld * inverse(meshLocalToWorld)."""
        query = self._queries[rig_index]
        self._xform_cache.SetTime(Usd.TimeCode(time))
        skel_to_world = _matrix(self._xform_cache.GetLocalToWorldTransform(query.skel_prim))
        mesh_prim = query.mesh_prims[mesh_index]
        mesh_to_world = _matrix(self._xform_cache.GetLocalToWorldTransform(mesh_prim))
        if not (_finite(skel_to_world) and _finite(mesh_to_world)) or abs(np.linalg.det(mesh_to_world)) < 1e-300:
            raise InputError(f"{self.path}: mesh {mesh_prim.GetPath()} has a non-finite or singular transform at time {time:g}")
        return skel_to_world @ np.linalg.inv(mesh_to_world)

    def mesh_to_root(self, rig_index: int, mesh_index: int, time: float) -> np.ndarray:
        """Mesh space -> SkelRoot space at ``time``."""
        query = self._queries[rig_index]
        self._xform_cache.SetTime(Usd.TimeCode(time))
        mesh_to_world = _matrix(self._xform_cache.GetLocalToWorldTransform(query.mesh_prims[mesh_index]))
        root_to_world = _matrix(self._xform_cache.GetLocalToWorldTransform(query.skel_root_prim))
        return mesh_to_world @ np.linalg.inv(root_to_world)

    def root_has_authored_extent(self, rig_index: int) -> bool:
        root = UsdGeom.Boundable(self._queries[rig_index].skel_root_prim)
        return bool(root.GetExtentAttr().HasAuthoredValue())


# -- writing ------------------------------------------------------------------------------------


@dataclass
class _MeshSpecs:
    points: Sdf.Path
    extent: Sdf.Path
    normals: Sdf.Path | None


@dataclass
class OverLayerWriter:
    """A new layer of ``over``s on the input, written to a temporary file beside the output and renamed
    onto it on :meth:`commit`. It sublayers the input (by a relative path when one exists) and copies
    the stage metadata (up axis, meters per unit, default prim, time codes)."""

    output_path: str
    input_path: str
    info: StageInfo
    time_range: tuple[float, float] | None
    """Start and end time codes to author; None authors none (the input's, if any, still compose)."""
    custom_data: dict = field(default_factory=dict)

    def __post_init__(self):
        self.output_path = os.path.abspath(self.output_path)
        folder, name = os.path.split(self.output_path)
        extension = os.path.splitext(name)[1]
        self.temp_path = os.path.join(folder, f".{name}.{uuid.uuid4().hex[:12]}.tmp{extension}")
        try:
            layer = Sdf.Layer.CreateNew(self.temp_path)
        except Tf.ErrorException as error:
            raise InputError(f"{folder}: cannot write the output there ({_tf_message(error)})") from None
        if layer is None:
            raise InputError(f"{folder}: cannot write the output there")
        self.layer = layer
        try:
            relative = os.path.relpath(os.path.abspath(self.input_path), folder)
        except ValueError:  # another drive (Windows): no relative path exists
            relative = os.path.abspath(self.input_path)
        layer.subLayerPaths.append(relative.replace(os.sep, "/"))
        info = self.info
        root = layer.pseudoRoot
        root.SetInfo(UsdGeom.Tokens.upAxis, info.up_axis)
        root.SetInfo(UsdGeom.Tokens.metersPerUnit, info.meters_per_unit)
        if info.default_prim:
            layer.defaultPrim = info.default_prim
        layer.timeCodesPerSecond = info.time_codes_per_second
        layer.framesPerSecond = info.frames_per_second
        if self.time_range is not None:
            layer.startTimeCode, layer.endTimeCode = self.time_range
        if self.custom_data:
            layer.customLayerData = self.custom_data

    def commit(self) -> None:
        """Save the temporary file and rename it onto the output path."""
        try:
            if not self.layer.Save():
                raise InputError(f"{os.path.dirname(self.output_path)}: saving the output failed")
            os.replace(self.temp_path, self.output_path)
        except (OSError, Tf.ErrorException) as error:
            self.abort()
            message = _tf_message(error) if isinstance(error, Tf.ErrorException) else error.strerror
            raise InputError(f"{self.output_path}: cannot write the output ({message})") from None
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        """Remove the temporary file, if any."""
        try:
            os.remove(self.temp_path)
        except OSError:
            pass


class BakeLayerWriter(OverLayerWriter):
    """The bake's layer: per baked mesh ``points`` and ``extent`` time samples, normals where the source
    authored them, and an empty ``skel:skeleton`` so no UsdSkel-aware consumer skins the baked points a
    second time."""

    def __post_init__(self):
        super().__post_init__()
        self._meshes: list[_MeshSpecs] = []
        self._roots: list[Sdf.Path] = []

    def add_mesh(self, mesh: SkinnedMesh) -> int:
        """Declare the overs of one baked mesh; returns its index for :meth:`write_mesh`."""
        prim_path = Sdf.Path(mesh.path)
        prim = Sdf.CreatePrimInLayer(self.layer, prim_path)
        points = Sdf.AttributeSpec(prim, UsdGeom.Tokens.points, Sdf.ValueTypeNames.Point3fArray)
        extent = Sdf.AttributeSpec(prim, UsdGeom.Tokens.extent, Sdf.ValueTypeNames.Float3Array)
        normals_path = None
        if mesh.normals is not None:
            normals = Sdf.AttributeSpec(prim, mesh.normals.attribute, Sdf.ValueTypeNames.Normal3fArray)
            if not len(mesh.normals.rest_normals):  # rewritten as vertex normals (see SkelStage)
                normals.SetInfo("interpolation", UsdGeom.Tokens.vertex)
            if mesh.normals.indexed:
                # Flat values are written per frame; block the source's indices so they cannot apply.
                indices = Sdf.AttributeSpec(prim, mesh.normals.attribute + ":indices", Sdf.ValueTypeNames.IntArray)
                indices.default = Sdf.ValueBlock()
            if mesh.normals.attribute == "primvars:normals":
                # primvars:normals wins over normals; block the weaker one too so it cannot go stale.
                weaker = Sdf.AttributeSpec(prim, UsdGeom.Tokens.normals, Sdf.ValueTypeNames.Normal3fArray)
                weaker.default = Sdf.ValueBlock()
            normals_path = normals.path
        skeleton = Sdf.RelationshipSpec(prim, UsdSkel.Tokens.skelSkeleton, custom=False)
        skeleton.targetPathList.ClearEditsAndMakeExplicit()
        self._meshes.append(_MeshSpecs(points.path, extent.path, normals_path))
        return len(self._meshes) - 1

    def add_root_extent(self, skel_root_path: str) -> int:
        """Declare extent samples for a SkelRoot whose source authored an extent (else it would go stale)."""
        prim = Sdf.CreatePrimInLayer(self.layer, Sdf.Path(skel_root_path))
        extent = Sdf.AttributeSpec(prim, UsdGeom.Tokens.extent, Sdf.ValueTypeNames.Float3Array)
        self._roots.append(extent.path)
        return len(self._roots) - 1

    def write_mesh(self, index: int, time: float, points: np.ndarray, extent: np.ndarray, normals=None) -> None:
        specs = self._meshes[index]
        self.layer.SetTimeSample(specs.points, time, Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points)))
        self.layer.SetTimeSample(specs.extent, time, Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(extent)))
        if specs.normals is not None and normals is not None:
            self.layer.SetTimeSample(specs.normals, time, Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(normals)))

    def write_root_extent(self, index: int, time: float, extent: np.ndarray) -> None:
        self.layer.SetTimeSample(self._roots[index], time, Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(extent, np.float32)))


# -- stored bindings ---------------------------------------------------------------------------------


def topology_fingerprint(mesh: SkinnedMesh) -> str:
    """``points=N faces=F sha1=...`` of the mesh's point count, faceVertexCounts and faceVertexIndices."""
    digest = hashlib.sha1()
    digest.update(np.int64(mesh.point_count).tobytes())
    digest.update(np.ascontiguousarray(mesh.face_vertex_counts, dtype="<i4").tobytes())
    digest.update(np.ascontiguousarray(mesh.face_vertex_indices, dtype="<i4").tobytes())
    return f"points={mesh.point_count} faces={len(mesh.face_vertex_counts)} sha1={digest.hexdigest()}"


class BindingLayerWriter(OverLayerWriter):
    """A layer over the input holding each mesh's binding as :data:`BINDING_ATTRIBUTES`."""

    def write_binding(self, mesh: SkinnedMesh, skeleton: Skeleton, binding: AttachmentBinding, mode: str) -> None:
        names = BINDING_ATTRIBUTES
        prim = Sdf.CreatePrimInLayer(self.layer, Sdf.Path(mesh.path))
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


# -- authoring synthetic rigs -------------------------------------------------------------------


def _set_xform(prim: Usd.Prim, matrix: np.ndarray | None) -> None:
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
