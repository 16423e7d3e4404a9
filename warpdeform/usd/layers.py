"""Layer writers: a new layer of ``over``s on the input, saved atomically (a temporary file beside
the output, renamed onto it only when complete). :class:`BakeLayerWriter` holds a bake's per-frame
points, extents and normals; :class:`BindingLayerWriter` holds each mesh's stored binding (its
attributes are :mod:`warpdeform.usd.stored_binding`'s).

Imports ``pxr``, NumPy, ``warpdeform.types``, ``warpdeform.errors`` and ``warpdeform.usd`` modules
(``values``, ``stage`` for :class:`~warpdeform.usd.stage.StageInfo`, ``stored_binding``).
"""

from __future__ import annotations

import os
import uuid
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Tf, UsdGeom, UsdSkel, Vt

from warpdeform.errors import InputError
from warpdeform.types import AttachmentBinding, Skeleton, SkinnedMesh
from warpdeform.usd.stage import StageInfo
from warpdeform.usd.stored_binding import write_stored_binding
from warpdeform.usd.values import tf_message

__all__ = ["OUTPUT_EXTENSIONS", "BakeLayerWriter", "BindingLayerWriter", "OverLayerWriter"]

OUTPUT_EXTENSIONS = (".usda", ".usdc", ".usd")
"""File extensions an output layer may have (USD picks text or crate from it)."""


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
            raise InputError(f"{folder}: cannot write the output there ({tf_message(error)})") from None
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
            message = tf_message(error) if isinstance(error, Tf.ErrorException) else error.strerror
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


class BindingLayerWriter(OverLayerWriter):
    """A layer over the input holding each mesh's binding as
    :data:`~warpdeform.usd.stored_binding.BINDING_ATTRIBUTES`."""

    def write_binding(self, mesh: SkinnedMesh, skeleton: Skeleton, binding: AttachmentBinding, mode: str) -> None:
        """Author ``binding`` of ``mesh`` (made with bind mode ``mode``) as an over of the mesh prim."""
        write_stored_binding(self.layer, mesh, skeleton, binding, mode)
