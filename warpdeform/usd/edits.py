"""Surface edit layers stored on a Mesh prim (SKETCH.md 6.6): their attribute names, reading them back
with checks, and authoring them into a layer.

Per edit ``<name>`` (an identifier), in the order of ``warpdeform:edits``:

- ``primvars:warpdeform:edit:<name>:vertices`` (int[], constant): the edited vertex ids, each once;
- ``primvars:warpdeform:edit:<name>:offsets`` (vector3f[], constant): one offset per listed vertex, in the
  vertex's deformation frame (:mod:`warpdeform.sketch.edits`);
- ``warpdeform:edit:<name>:weight`` (float, may be time-sampled; default 1): the layer weight;
- ``warpdeform:edit:<name>:method`` (token, uniform, optional): the deformer whose frames hold the
  offsets (``attach``, ``lbs`` or ``dqs``; ``warpdeform sculpt`` writes it).

``warpdeform bake`` applies them after the deformer. Imports ``pxr``, NumPy, ``warpdeform.errors`` and
:class:`~warpdeform.sketch.edits.SurfaceEditLayer`.
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from warpdeform.arrays import unique_sorted
from warpdeform.errors import InputError
from warpdeform.sketch.edits import EDIT_METHODS, SurfaceEditLayer

__all__ = ["EDITS_ATTRIBUTE", "edit_attributes", "read_mesh_edits", "read_surface_edits", "write_surface_edits"]

EDITS_ATTRIBUTE = "warpdeform:edits"
"""token[] on the Mesh: the names of its surface edits, in the order they are applied."""


def edit_attributes(name: str) -> dict[str, str]:
    """The attribute names of edit ``name``: ``vertices``, ``offsets``, ``weight`` and ``method``."""
    return {
        "vertices": f"primvars:warpdeform:edit:{name}:vertices",
        "offsets": f"primvars:warpdeform:edit:{name}:offsets",
        "weight": f"warpdeform:edit:{name}:weight",
        "method": f"warpdeform:edit:{name}:method",
    }


def read_mesh_edits(source, mesh) -> list[SurfaceEditLayer]:
    """The edits stored on a mesh of a :class:`~warpdeform.usd.stage.SkelStage` (``mesh``: its
    :class:`~warpdeform.types.SkinnedMesh`), checked against its point count; [] when it has none."""
    prim = source.stage.GetPrimAtPath(mesh.path)
    return read_surface_edits(prim, mesh.point_count, f"{source.path}: mesh {mesh.path}")


def read_surface_edits(prim: Usd.Prim, point_count: int, where: str) -> list[SurfaceEditLayer]:
    """The edits of ``prim`` in ``warpdeform:edits`` order, [] if it lists none.

    Raises:
        InputError: one line starting with ``where`` and naming the attribute: a missing attribute, a
            value of the wrong type, offsets and vertices of different lengths, a vertex outside the
            ``point_count`` points or listed twice, NaN/inf, a repeated or invalid edit name.
    """
    order_attr = prim.GetAttribute(EDITS_ATTRIBUTE)
    if not order_attr or not order_attr.HasAuthoredValue():
        return []
    if order_attr.GetTypeName() != Sdf.ValueTypeNames.TokenArray:
        raise InputError(f"{where}: {EDITS_ATTRIBUTE} is {order_attr.GetTypeName()}, not token[]")
    names = [str(n) for n in order_attr.Get() or []]
    if len(set(names)) != len(names):
        raise InputError(f"{where}: {EDITS_ATTRIBUTE} lists an edit more than once ({', '.join(names)})")
    edits = []
    for name in names:
        if not Sdf.Path.IsValidIdentifier(name):
            raise InputError(f"{where}: {EDITS_ATTRIBUTE} names '{name}', which is not an identifier")
        attrs = edit_attributes(name)
        vertices = _array(prim, attrs["vertices"], Sdf.ValueTypeNames.IntArray, where)
        offsets = _array(prim, attrs["offsets"], Sdf.ValueTypeNames.Vector3fArray, where)
        vertices = np.asarray(vertices, dtype=np.int64)
        offsets = np.asarray(offsets, dtype=np.float32).reshape(-1, 3)
        if len(offsets) != len(vertices):
            raise InputError(f"{where}: {attrs['offsets']} has {len(offsets)} values for the "
                             f"{len(vertices)} vertices of {attrs['vertices']}")
        if len(vertices) and (vertices.min() < 0 or vertices.max() >= point_count):
            raise InputError(f"{where}: {attrs['vertices']} names a vertex outside the mesh's {point_count} points")
        if len(unique_sorted(vertices)) != len(vertices):
            raise InputError(f"{where}: {attrs['vertices']} lists a vertex more than once")
        if not np.all(np.isfinite(offsets)):
            raise InputError(f"{where}: {attrs['offsets']} contains NaN or inf")
        weight, samples = _weight(prim, attrs["weight"], where)
        edits.append(SurfaceEditLayer(name, vertices.astype(np.int32), offsets, weight=weight, weight_samples=samples,
                                      method=_method(prim, attrs["method"], where)))
    return edits


def _array(prim: Usd.Prim, name: str, type_name: Sdf.ValueTypeName, where: str):
    attr = prim.GetAttribute(name)
    if not attr or not attr.HasAuthoredValue():
        raise InputError(f"{where}: lacks {name}, which {EDITS_ATTRIBUTE} requires")
    # Compare the value type, not the role: a float3[] of offsets is read like a vector3f[].
    if attr.GetTypeName().type != type_name.type:
        raise InputError(f"{where}: {name} is {attr.GetTypeName()}, not {type_name}")
    value = attr.Get()
    if value is None:
        raise InputError(f"{where}: {name} has no value")
    return value


def _weight(prim: Usd.Prim, name: str, where: str) -> tuple[float, tuple[tuple[float, float], ...]]:
    """The constant weight (default 1) and the (time, weight) samples of a weight attribute."""
    attr = prim.GetAttribute(name)
    if not attr or not attr.HasAuthoredValue():
        return 1.0, ()
    if attr.GetTypeName() not in (Sdf.ValueTypeNames.Float, Sdf.ValueTypeNames.Double):
        raise InputError(f"{where}: {name} is {attr.GetTypeName()}, not float")
    default = attr.Get(Usd.TimeCode.Default())
    samples = tuple((float(t), float(attr.Get(t))) for t in attr.GetTimeSamples())
    weight = 1.0 if default is None else float(default)
    if not (np.isfinite(weight) and all(np.isfinite(w) for _, w in samples)):
        raise InputError(f"{where}: {name} is NaN or inf")
    return weight, samples


def _method(prim: Usd.Prim, name: str, where: str) -> str | None:
    """The recorded frame method of an edit, None when unauthored."""
    attr = prim.GetAttribute(name)
    if not attr or not attr.HasAuthoredValue():
        return None
    if attr.GetTypeName() not in (Sdf.ValueTypeNames.Token, Sdf.ValueTypeNames.String):
        raise InputError(f"{where}: {name} is {attr.GetTypeName()}, not token")
    value = str(attr.Get())
    if value not in EDIT_METHODS:
        raise InputError(f"{where}: {name} is '{value}', not one of {', '.join(EDIT_METHODS)}")
    return value


def write_surface_edits(layer: Sdf.Layer, mesh_path: str, edits: list[SurfaceEditLayer]) -> None:
    """Author ``edits`` (the mesh's complete list, in order) on an over of ``mesh_path`` in ``layer``.

    Raises:
        InputError: an edit name is not an identifier, or two edits share one.
    """
    names = [edit.name for edit in edits]
    for name in names:
        if not Sdf.Path.IsValidIdentifier(name):
            raise InputError(f"{mesh_path}: edit name '{name}' is not an identifier (letters, digits, _)")
    if len(set(names)) != len(names):
        raise InputError(f"{mesh_path}: two edits share a name ({', '.join(names)})")
    prim = Sdf.CreatePrimInLayer(layer, Sdf.Path(mesh_path))
    types = Sdf.ValueTypeNames
    order = Sdf.AttributeSpec(prim, EDITS_ATTRIBUTE, types.TokenArray, variability=Sdf.VariabilityUniform)
    order.custom = True
    order.default = Vt.TokenArray(names)
    for edit in edits:
        attrs = edit_attributes(edit.name)
        vertices = Sdf.AttributeSpec(prim, attrs["vertices"], types.IntArray)
        vertices.SetInfo("interpolation", UsdGeom.Tokens.constant)
        vertices.default = Vt.IntArray.FromNumpy(np.ascontiguousarray(edit.vertices, np.int32))
        offsets = Sdf.AttributeSpec(prim, attrs["offsets"], types.Vector3fArray)
        offsets.SetInfo("interpolation", UsdGeom.Tokens.constant)
        offsets.default = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(edit.offsets, np.float32).reshape(-1, 3))
        weight = Sdf.AttributeSpec(prim, attrs["weight"], types.Float)
        weight.custom = True
        weight.default = float(edit.weight)
        for time, value in edit.weight_samples:
            layer.SetTimeSample(weight.path, time, float(value))
        if edit.method is not None:
            method = Sdf.AttributeSpec(prim, attrs["method"], types.Token, variability=Sdf.VariabilityUniform)
            method.custom = True
            method.default = edit.method
