"""Reading rigs through UsdSkel: open a stage, find its rigs, and answer per-time questions about them.

``UsdSkel.Cache`` finds every SkelRoot's skeleton bindings and skinned meshes, ``SkeletonQuery`` maps
the animation's joint order onto the skeleton's and computes joint transforms per time,
``SkinningQuery`` gives influences, the mesh's own ``skel:joints`` order and ``geomBindTransform``
(read in :mod:`warpdeform.usd.mesh`). Skinned points live in skeleton space; they reach the mesh's own
space through skeleton-to-world and then world-to-mesh (what ``UsdSkel.BakeSkinning`` does), so meshes
and skeletons with different transforms come out right. Rigs and meshes are addressed by index or by
prim path.

Owns :func:`open_stage`, :func:`parse_frame_spec`, :class:`StageInfo`, :class:`SkelStage` and the
per-joint attributes read from a Skeleton prim. Every authored array it reads is checked first by
:mod:`warpdeform.usd.validate`, and everything USD reports while reading is captured there, so bad
input is one :class:`~warpdeform.errors.InputError` line before any work. Imports ``pxr``, NumPy,
``warpdeform.types``, ``warpdeform.errors`` and ``warpdeform.usd`` modules (``values``, ``mesh``,
``validate``).
"""

from __future__ import annotations

import operator
import os
import stat
from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSkel

from warpdeform.errors import InputError
from warpdeform.types import JointControls, Rig, Skeleton
from warpdeform.usd.frames import frame_range
from warpdeform.usd.mesh import read_skinned_mesh
from warpdeform.usd.validate import (
    UsdDiagnostics,
    capture_usd_diagnostics,
    check_animation,
    check_binding_targets,
    check_composition,
    check_metadata,
    check_skeleton,
    check_unskinned,
    checked_array,
    trapped_usd_call,
)
from warpdeform.usd.values import all_finite, as_matrix4, tf_message

__all__ = [
    "CONTROL_ATTRIBUTES",
    "INFLUENCE_ATTRIBUTE",
    "SkelStage",
    "StageInfo",
    "open_stage",
    "parse_frame_spec",
]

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


def open_stage(path: str) -> Usd.Stage:
    """Open ``path`` read-only as a stage, with every payload loaded.

    USD's own diagnostics are captured (:func:`~warpdeform.usd.validate.capture_usd_diagnostics`), never
    printed: a refusal folds the first into its line and carries them all in ``InputError.details``.

    Raises:
        InputError: missing file, a folder, not a USD file, or a sublayer, reference or payload that
            could not be opened.
    """
    usd = UsdDiagnostics()
    try:
        with capture_usd_diagnostics(usd):
            stage = _open(path)
            check_composition(stage, path)
    except InputError as error:
        raise usd.refusal(error) from None
    return stage


def _open(path: str) -> Usd.Stage:
    """:func:`open_stage` without its diagnostics capture and composition check."""
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    if os.path.isdir(path):
        raise InputError(f"{path}: is a folder, not a USD file")
    try:
        _refuse_special_layer_files(path)
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Tf.ErrorException as error:
        raise InputError(f"{path}: not a USD file ({tf_message(error)})") from None
    if stage is None:
        raise InputError(f"{path}: not a USD file")
    return stage


def _refuse_special_layer_files(path: str) -> None:
    """Refuse a stage one of whose sublayers, references or payloads (at any depth) is a FIFO, device,
    socket or folder, before USD opens it: opening a FIFO blocks until a writer appears (a hang). Each
    layer is read on its own (``Sdf.Layer.FindOrOpen``, no composition; the stage reuses the layers
    from the registry) and its dependencies are checked by ``stat`` only. Missing ones are left to
    :func:`~warpdeform.usd.validate.check_composition`, which names them.

    Raises:
        InputError: names the dependency, what it is, and the layer that asks for it.
    """
    seen, pending = set(), [(os.path.abspath(path), None, None)]
    while pending:
        layer_path, asset, parent = pending.pop()
        if layer_path in seen:
            continue
        seen.add(layer_path)
        try:
            mode = os.stat(layer_path).st_mode
        except OSError:
            continue  # missing, or inside a package (name.usdz[...]): not a file of its own
        if not stat.S_ISREG(mode):
            kind = "a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else "not a regular file"
            where = f"layer @{asset}@ of {parent}" if parent is not None else "the file"
            raise InputError(f"{path}: {where} is {kind}, not a USD file")
        layer = Sdf.Layer.FindOrOpen(layer_path)
        if layer is None:
            continue  # USD's own open reports it (not a USD file)
        pending.extend((layer.ComputeAbsolutePath(dependency), dependency, layer.identifier)
                       for dependency in layer.GetCompositionAssetDependencies())


def parse_frame_spec(spec: str) -> list[float]:
    """Time codes of a usdrecord-style FRAMESPEC (``10``, ``1:48``, ``1:48x0.5``).

    Raises:
        InputError: the spec does not parse.
    """
    return [code.GetValue() for code in frame_range(spec)]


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


def _xform_time_samples(prim: Usd.Prim) -> list[float]:
    """Time samples of the transforms of ``prim`` and all its ancestors."""
    times: list[float] = []
    while prim and not prim.IsPseudoRoot():
        if prim.IsA(UsdGeom.Xformable):
            times.extend(UsdGeom.Xformable(prim).GetTimeSamples())
        prim = prim.GetParent()
    return times


def _checked_index(index, count: int, what: str) -> int:
    """``index`` into ``count`` items as a non-negative int (negative counts from the end)."""
    position = operator.index(index)
    if not -count <= position < count:
        raise IndexError(f"{what} index {position} is out of range (0 to {count - 1})")
    return position % count


@dataclass
class _RigQueries:
    skel_query: UsdSkel.SkeletonQuery
    skel_prim: Usd.Prim
    mesh_prims: list[Usd.Prim]
    skel_root_prim: Usd.Prim


class SkelStage:
    """A stage opened for deformation: its rigs, metadata and per-time transforms.

    ``source`` is a file path (opened read-only with every payload loaded, see :func:`open_stage`) or
    an already open ``Usd.Stage``, used as it is composed and loaded. Methods that take a ``rig``
    accept its index into :attr:`rigs` or the prim path of its Skeleton or SkelRoot; those that take a
    ``mesh`` accept its index into that rig's ``meshes`` or its Mesh prim path (see :meth:`rig_index`
    and :meth:`mesh_index`).

    Attributes:
        path: the file it was opened from; for a stage passed in, its root layer's identifier.
        stage: the composed ``Usd.Stage`` (never saved).
        rigs: one :class:`~warpdeform.types.Rig` per skeleton binding, over every SkelRoot.
        info: stage metadata.
        warnings: one-line notes about prims that were skipped or features that were not applied.
        diagnostics: USD's own warnings and errors while the stage was read, one line each (the first
            is also summarised in ``warnings``); for a ``--verbose`` CLI.

    Raises:
        InputError: the file cannot be opened, a layer of it is missing, its metadata, a rig's arrays
            or relationships are malformed (see :mod:`warpdeform.usd.validate`), or the stage holds no
            usable skinned mesh. Its ``details`` hold USD's diagnostics.
    """

    def __init__(self, source: str | os.PathLike | Usd.Stage):
        self.warnings: list[str] = []
        self.diagnostics: list[str] = []
        self.rigs: list[Rig] = []
        self._queries: list[_RigQueries] = []
        self._xform_cache = UsdGeom.XformCache()
        self.path = source.GetRootLayer().identifier if isinstance(source, Usd.Stage) else os.fspath(source)
        usd = UsdDiagnostics()
        try:
            # Everything USD reports while the stage is opened and its rigs are read is captured, so a
            # refusal is one line and USD's warnings never come before it.
            with capture_usd_diagnostics(usd):
                self.stage = source if isinstance(source, Usd.Stage) else _open(self.path)
                check_composition(self.stage, self.path)
                check_metadata(self.stage, self.path)
                self.info = self._read_info()
                self._read_rigs()
        except InputError as error:
            raise usd.refusal(error) from None
        except Tf.ErrorException as error:
            # A Tf error from a read the checks did not foresee is still about the input.
            raise usd.refusal(InputError(f"{self.path}: USD could not read the stage ({tf_message(error)})")) from None
        self.diagnostics = list(usd.messages)
        if usd.messages:
            more = f" (and {len(usd.messages) - 1} more)" if len(usd.messages) > 1 else ""
            self.warnings.append(f"USD reported while reading the stage: {usd.messages[0]}{more}")

    # -- addressing -----------------------------------------------------------------------------

    def rig_index(self, rig: int | str | Sdf.Path) -> int:
        """The index into :attr:`rigs` of ``rig``: an index (negative counts from the end), or the prim
        path of the rig's Skeleton or of its SkelRoot (a SkelRoot holding several rigs is ambiguous).

        Raises:
            InputError: no rig has that path, or the path names several rigs.
            IndexError: the index is out of range.
        """
        if not isinstance(rig, (str, Sdf.Path)):
            return _checked_index(rig, len(self.rigs), f"{self.path}: rig")
        key = str(rig)
        matches = [i for i, r in enumerate(self.rigs) if r.skeleton.path == key]
        matches = matches or [i for i, r in enumerate(self.rigs) if r.skel_root_path == key]
        if len(matches) == 1:
            return matches[0]
        if matches:
            named = ", ".join(f"{self.rigs[i].skeleton.path} under {self.rigs[i].skel_root_path}" for i in matches)
            raise InputError(f"{self.path}: {key} names {len(matches)} rigs ({named}); use a Skeleton path or an index")
        known = ", ".join(r.skeleton.path for r in self.rigs)
        raise InputError(f"{self.path}: no rig has a SkelRoot or Skeleton at {key} (skeletons: {known})")

    def mesh_index(self, rig: int | str | Sdf.Path, mesh: int | str | Sdf.Path) -> int:
        """The index into ``rigs[rig].meshes`` of ``mesh``: an index (negative counts from the end) or
        the Mesh's prim path; ``rig`` as for :meth:`rig_index`.

        Raises:
            InputError: the rig skins no mesh at that path (or ``rig`` is unknown).
            IndexError: an index is out of range.
        """
        owner = self.rigs[self.rig_index(rig)]
        if not isinstance(mesh, (str, Sdf.Path)):
            return _checked_index(mesh, len(owner.meshes), f"{self.path}: rig {owner.skeleton.path}: mesh")
        key = str(mesh)
        for i, candidate in enumerate(owner.meshes):
            if candidate.path == key:
                return i
        others = [r.skeleton.path for r in self.rigs if r is not owner and any(m.path == key for m in r.meshes)]
        where = f"; skeleton {others[0]} skins it" if others else ""
        raise InputError(f"{self.path}: skeleton {owner.skeleton.path} skins no mesh at {key}{where}")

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
            check_binding_targets(root_prim, label, predicate)
            root = UsdSkel.Root(root_prim)
            cache.Populate(root, predicate)
            for binding in cache.ComputeSkelBindings(root, predicate):
                skel = binding.GetSkeleton()
                # The authored arrays first: UsdSkel would warn and fall back on a malformed skeleton.
                joint_names = check_skeleton(skel, label)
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
                    meshes.append(read_skinned_mesh(target, skeleton, self.path, self.warnings))
                    prims.append(prim)
                    seen_meshes.add(key)
                if not meshes:
                    continue
                anim_query = skel_query.GetAnimQuery()
                if anim_query and anim_query.GetPrim().IsA(UsdSkel.Animation):
                    check_animation(UsdSkel.Animation(anim_query.GetPrim()), skeleton.path, joint_names, label)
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
            check_unskinned(root_prim, seen_meshes, label, predicate)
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
        values = checked_array(attr, "real[]", f"{self.path}: skeleton {prim.GetPath()}",
                               time="default" if time is None else time)
        values = np.zeros(0) if values is None else values.astype(np.float64).reshape(-1)
        if len(values) != count:
            raise InputError(f"{self.path}: {attr.GetPath()} has {len(values)} values for {count} joints")
        if not all_finite(values):
            raise InputError(f"{self.path}: {attr.GetPath()} contains NaN or inf")
        return values

    def joint_controls(self, rig: int | str | Sdf.Path, time: float) -> JointControls | None:
        """The skeleton's authored shape controls at ``time`` (neutral where unauthored), or None if none are."""
        index = self.rig_index(rig)
        prim = self._queries[index].skel_prim
        count = self.rigs[index].skeleton.joint_count
        values = {key: self._read_joint_floats(prim, name, count, time) for key, name in CONTROL_ATTRIBUTES.items()}
        if all(v is None for v in values.values()):
            return None
        neutral = JointControls.neutral(count)
        return JointControls(**{
            key: (getattr(neutral, key) if v is None else v.astype(np.float32)) for key, v in values.items()
        })

    # -- sampling -------------------------------------------------------------------------------

    def joint_transforms(self, rig: int | str | Sdf.Path, time: float) -> np.ndarray:
        """Joint-to-skeleton-space transforms of ``rig`` at ``time``, (joint_count, 4, 4).

        Raises:
            InputError: the animation yields NaN or inf for a joint.
        """
        index = self.rig_index(rig)
        query = self._queries[index]
        rig = self.rigs[index]
        # UsdSkel warns and falls back to the rest pose where it cannot pose the skeleton: refused.
        xforms = trapped_usd_call(f"{self.path}: skeleton {rig.skeleton.path}: joint transforms at time {time:g}",
                                  query.skel_query.ComputeJointSkelTransforms, Usd.TimeCode(time))
        xforms = np.array(xforms, dtype=np.float64)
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

    def joint_transform_samples(self, rig: int | str | Sdf.Path, times) -> np.ndarray:
        """:meth:`joint_transforms` at every time of ``times``, (len(times), joint_count, 4, 4): the same
        values and refusals, with USD's diagnostics trapped and the arrays checked once for all times."""
        index = self.rig_index(rig)
        skel_query = self._queries[index].skel_query
        joint_count = self.rigs[index].skeleton.joint_count
        with Tf.DiagnosticTrap() as trap:
            samples = [skel_query.ComputeJointSkelTransforms(Usd.TimeCode(t)) for t in times]
            trapped = bool(trap.GetErrors() or trap.GetWarnings())
            trap.Clear()
        if trapped or any(len(sample) != joint_count for sample in samples):
            # Some time is refused: the one-time path finds the first and words it.
            return np.stack([self.joint_transforms(index, t) for t in times])
        xforms = np.array(samples, dtype=np.float64).reshape(len(samples), joint_count, 4, 4)
        if not np.isfinite(xforms).all():
            for t in times:
                self.joint_transforms(index, t)  # raises at the first time with a non-finite joint
        return xforms

    def joint_control_samples(self, rig: int | str | Sdf.Path, times) -> list[JointControls | None]:
        """:meth:`joint_controls` at every time of ``times`` (all None, read once, when none is authored)."""
        index = self.rig_index(rig)
        prim = self._queries[index].skel_prim
        if not any((attr := prim.GetAttribute(name)) and attr.HasAuthoredValue() for name in CONTROL_ATTRIBUTES.values()):
            return [None] * len(times)
        return [self.joint_controls(index, t) for t in times]

    def _transform_might_vary(self, prim: Usd.Prim) -> bool:
        """Whether the local-to-world transform of ``prim`` might differ between times (its own or an
        ancestor's xform ops are animated, by samples, clips or splines)."""
        while prim and not prim.IsPseudoRoot():
            if prim.IsA(UsdGeom.Xformable) and UsdGeom.Xformable(prim).TransformMightBeTimeVarying():
                return True
            prim = prim.GetParent()
        return False

    def skel_to_mesh_samples(self, rig: int | str | Sdf.Path, mesh: int | str | Sdf.Path, times) -> np.ndarray:
        """:meth:`skel_to_mesh` at every time of ``times``, (len(times), 4, 4); computed once (at the first
        time) when neither the skeleton's nor the mesh's transform might vary."""
        index = self.rig_index(rig)
        query = self._queries[index]
        mesh_index = self.mesh_index(index, mesh)
        if times and not (self._transform_might_vary(query.skel_prim)
                          or self._transform_might_vary(query.mesh_prims[mesh_index])):
            return np.repeat(self.skel_to_mesh(index, mesh_index, times[0])[None], len(times), axis=0)
        return np.stack([self.skel_to_mesh(index, mesh_index, t) for t in times]).reshape(len(times), 4, 4)

    def mesh_to_root_samples(self, rig: int | str | Sdf.Path, mesh: int | str | Sdf.Path, times) -> np.ndarray:
        """:meth:`mesh_to_root` at every time of ``times``, (len(times), 4, 4); computed once when neither
        the mesh's nor the SkelRoot's transform might vary."""
        index = self.rig_index(rig)
        query = self._queries[index]
        mesh_index = self.mesh_index(index, mesh)
        if times and not (self._transform_might_vary(query.mesh_prims[mesh_index])
                          or self._transform_might_vary(query.skel_root_prim)):
            return np.repeat(self.mesh_to_root(index, mesh_index, times[0])[None], len(times), axis=0)
        return np.stack([self.mesh_to_root(index, mesh_index, t) for t in times]).reshape(len(times), 4, 4)

    def skel_to_mesh(self, rig: int | str | Sdf.Path, mesh: int | str | Sdf.Path, time: float) -> np.ndarray:
        """Skeleton space -> mesh space at ``time``: skelLocalToWorld * inverse(meshLocalToWorld)."""
        index = self.rig_index(rig)
        query = self._queries[index]
        mesh_prim = query.mesh_prims[self.mesh_index(index, mesh)]
        self._xform_cache.SetTime(Usd.TimeCode(time))
        skel_to_world = as_matrix4(self._xform_cache.GetLocalToWorldTransform(query.skel_prim))
        mesh_to_world = as_matrix4(self._xform_cache.GetLocalToWorldTransform(mesh_prim))
        if not (all_finite(skel_to_world) and all_finite(mesh_to_world)) or abs(np.linalg.det(mesh_to_world)) < 1e-300:
            raise InputError(f"{self.path}: mesh {mesh_prim.GetPath()} has a non-finite or singular transform at time {time:g}")
        return skel_to_world @ np.linalg.inv(mesh_to_world)

    def mesh_to_root(self, rig: int | str | Sdf.Path, mesh: int | str | Sdf.Path, time: float) -> np.ndarray:
        """Mesh space -> SkelRoot space at ``time``."""
        index = self.rig_index(rig)
        query = self._queries[index]
        mesh_prim = query.mesh_prims[self.mesh_index(index, mesh)]
        self._xform_cache.SetTime(Usd.TimeCode(time))
        mesh_to_world = as_matrix4(self._xform_cache.GetLocalToWorldTransform(mesh_prim))
        root_to_world = as_matrix4(self._xform_cache.GetLocalToWorldTransform(query.skel_root_prim))
        return mesh_to_world @ np.linalg.inv(root_to_world)

    def root_has_authored_extent(self, rig: int | str | Sdf.Path) -> bool:
        """Whether the SkelRoot of ``rig`` authors an ``extent`` (a bake must then keep it current)."""
        root = UsdGeom.Boundable(self._queries[self.rig_index(rig)].skel_root_prim)
        return bool(root.GetExtentAttr().HasAuthoredValue())


