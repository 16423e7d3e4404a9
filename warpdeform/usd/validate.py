"""Checks of every UsdSkel array and setting a command reads, before any work, and capture of USD's own
diagnostics so that a refusal is one line.

UsdSkel answers a malformed rig with warnings on stderr and a fallback (the rest pose for short
``rotations``, ``None`` from ``ComputeJointInfluences`` for short ``jointIndices``, a motionless mesh for
an animation that maps no joint), which gives silently wrong bakes or tracebacks. So the reader
(:class:`~warpdeform.usd.stage.SkelStage`) checks the authored attributes here first, with one
:class:`~warpdeform.errors.InputError` line naming the file, the prim and the attribute, and runs every
USD call inside :func:`capture_usd_diagnostics` so that nothing USD prints can come before that line.

Every check is a few NumPy reductions over arrays USD already holds in memory. Measured on the shared
CesiumMan asset (3273 points, 19 joints, 48 animation samples, 2-core machine): about 1.7-1.9 ms per
stage read (a first read takes about 27 ms, a bake of it about 1.1 s), of which the animation's 144
samples take 0.75 ms; the per-frame trap of :func:`trapped_usd_call` adds about 2-3 us a sample.

Imports ``pxr``, NumPy, ``warpdeform.errors`` and ``warpdeform.usd.values``.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import sys
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
from pxr import Pcp, Sdf, Tf, Usd, UsdGeom, UsdSkel

from warpdeform.errors import InputError
from warpdeform.usd.values import all_finite

__all__ = [
    "UsdDiagnostics",
    "capture_usd_diagnostics",
    "check_animation",
    "check_binding_targets",
    "check_composition",
    "check_metadata",
    "check_skeleton",
    "check_skinning",
    "check_unskinned",
    "checked_array",
    "trapped_usd_call",
    "value_type",
]

# How much of USD's first diagnostic a refusal line carries (the rest is in InputError.details).
_FOLDED_CHARS = 200

# "Warning: in Func at line 12 of /path/file.cpp -- message" (what Tf prints for a diagnostic it did not
# hand to a trap, e.g. one issued on a worker thread): keep the message.
_TF_PREFIX = re.compile(r"^(?:[A-Za-z ]*(?:Warning|Error)):\s*in \S+ at line \d+ of \S+ -- ")
# Object addresses USD puts in some messages ("stage @a.usda@ <0x55c9c9fe9a10>"): dropped, so that a
# refusal reads the same on every run.
_ADDRESS = re.compile(r"\s*<0x[0-9a-fA-F]+>")


@dataclass
class UsdDiagnostics:
    """USD's diagnostics (warnings and errors) captured by :func:`capture_usd_diagnostics`, one line each."""

    messages: list[str] = field(default_factory=list)

    def add(self, text: str) -> None:
        line = " ".join(_ADDRESS.sub("", _TF_PREFIX.sub("", text.strip())).split())
        if line and line not in self.messages:
            self.messages.append(line)

    def fold(self, message: str) -> str:
        """``message`` with USD's first diagnostic (shortened) and the count of the others appended."""
        if not self.messages:
            return message
        first = self.messages[0]
        if len(first) > _FOLDED_CHARS:
            first = first[: _FOLDED_CHARS - 3] + "..."
        more = f"; {len(self.messages) - 1} more" if len(self.messages) > 1 else ""
        return f"{message} [USD: {first}{more}]"

    def refusal(self, error: InputError) -> InputError:
        """``error`` as an :class:`InputError` whose message folds these diagnostics in and whose
        ``details`` holds them all."""
        return InputError(self.fold(str(error)), details=(*error.details, *self.messages))


@contextlib.contextmanager
def capture_usd_diagnostics(into: UsdDiagnostics | None = None) -> Iterator[UsdDiagnostics]:
    """Collect what USD reports inside the block instead of letting it reach stderr.

    ``Tf.DiagnosticTrap`` takes the warnings and errors issued on this thread (they are cleared, so Tf
    never prints them); file descriptor 2 is pointed at a temporary file meanwhile, because Tf prints
    diagnostics issued on its worker threads, and the C++ library prints some notes, straight to the
    process's stderr. Python exceptions USD raises (``Tf.ErrorException``) still propagate. The messages
    are complete only once the block has exited.

    Not for use while another thread of the process writes to stderr: its output would be folded into
    the diagnostics too.
    """
    diagnostics = into if into is not None else UsdDiagnostics()
    with contextlib.ExitStack() as stack:
        redirected = _redirect_stderr(stack)
        try:
            with Tf.DiagnosticTrap() as trap:
                try:
                    yield diagnostics
                finally:
                    for item in (*trap.GetErrors(), *trap.GetWarnings()):
                        diagnostics.add(item.commentary)
                    trap.Clear()
        finally:
            if redirected is not None:
                for line in redirected().splitlines():
                    if not line.startswith("Status:"):
                        diagnostics.add(line)


def _redirect_stderr(stack: contextlib.ExitStack):
    """Point file descriptor 2 at a temporary file until ``stack`` closes; returns a function that
    restores it and returns what was written, or None where no temporary file or descriptor can be had
    (a full disk, a closed stderr): then only the trap captures."""
    try:
        sink = stack.enter_context(tempfile.TemporaryFile())
        saved = os.dup(2)
    except OSError:
        return None
    if sys.stderr is not None:
        sys.stderr.flush()
    os.dup2(sink.fileno(), 2)
    restored = False

    def restore() -> str:
        nonlocal restored
        if not restored:
            restored = True
            if sys.stderr is not None:
                sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
        sink.seek(0)
        return sink.read().decode("utf-8", errors="replace")

    stack.callback(restore)  # also when the body raises before the caller reads it
    return restore


def trapped_usd_call(where: str, call, *args):
    """``call(*args)`` with USD's warnings and errors on this thread trapped: any there was is raised
    as an :class:`InputError` starting with ``where`` (UsdSkel warns, then falls back to the rest pose).

    Cheaper than :func:`capture_usd_diagnostics` (no file descriptors), for calls made once per frame.
    """
    with Tf.DiagnosticTrap() as trap:
        result = call(*args)
        messages = [item.commentary for item in (*trap.GetErrors(), *trap.GetWarnings())]
        trap.Clear()
    if messages:
        diagnostics = UsdDiagnostics()
        for message in messages:
            diagnostics.add(message)
        raise InputError(diagnostics.fold(f"{where}: USD could not compute it"), details=diagnostics.messages)
    return result


# -- typed arrays --------------------------------------------------------------------------------------

# The value types (Sdf names) each kind of array may hold.
_ACCEPTED = {
    "int[]": ("int[]",),
    "float[]": ("float[]",),
    "token[]": ("token[]",),
    "matrix4d[]": ("matrix4d[]",),
    "quatf[]": ("quatf[]",),
    "float3[]": ("float3[]",),
    "half3[]": ("half3[]",),
    # Points and normals: UsdGeom's roles of float3[], read in double and half precision as well.
    "vec3[]": ("float3[]", "double3[]", "half3[]"),
    "real[]": ("float[]", "double[]", "half[]"),
}
_SHOWN = {"vec3[]": "float3[] (point3f[], normal3f[], vector3f[])", "real[]": "float[] or double[]"}


def value_type(value) -> str:
    """The Sdf type name of a value as read (``"double[]"``), without its role."""
    found = Sdf.GetValueTypeNameForValue(value)
    return str(found.scalarType.arrayType if found.isArray else found.scalarType) if found else type(value).__name__


def checked_array(
    attr: Usd.Attribute, expected: str, where: str, *, time=None, width: int | None = None
) -> np.ndarray | None:
    """The value of ``attr`` at ``time`` as a NumPy array, or None when it has none.

    The type is checked on the value read, not on ``attr.GetTypeName()``: for an attribute a schema
    defines, USD reports the schema's type even where a layer authors another, and then hands back
    the authored value (UsdSkel then fails with a warning).

    Args:
        attr: the attribute.
        expected: the kind of array, a key of the accepted types (``"int[]"``, ``"vec3[]"``, ...).
        where: the start of the error message (``"<file>: mesh <path>"``).
        time: a time code; ``"default"`` the default value; None the default value, or the first time
            sample without one.
        width: entries per element (3 for ``vec3[]``, 4 for ``quatf[]``), for the array's shape.

    Raises:
        InputError: the value has another type.
    """
    if time is None or time == "default":
        value = attr.Get(Usd.TimeCode.Default())
        if value is None and time is None:
            samples = attr.GetTimeSamples()
            value = attr.Get(samples[0]) if samples else None
    else:
        value = attr.Get(Usd.TimeCode(time))
    if value is None:
        return None
    found = value_type(value)
    if found not in _ACCEPTED[expected]:
        raise InputError(f"{where}: {attr.GetName()} has type {found}; {_SHOWN.get(expected, expected)} expected")
    if expected == "token[]":
        return np.array([str(v) for v in value], dtype=object)
    array = np.asarray(value)
    if width is not None:
        array = array.reshape(len(value), width)
    return array


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


# -- the stage -----------------------------------------------------------------------------------------

# Composition errors that lose opinions the bake needs (a sublayer, reference or payload that did not
# load): refused. Other composition errors are left to USD's own handling.
_LOST_LAYERS = (Pcp.ErrorInvalidSublayerPath, Pcp.ErrorInvalidAssetPath, Pcp.ErrorSublayerCycle, Pcp.ErrorArcCycle)


def check_composition(stage: Usd.Stage, label: str) -> None:
    """Refuse a stage that composed without one of its layers (a missing or unreadable sublayer,
    reference or payload, or a cycle), naming the layer.

    Raises:
        InputError: ``"<file>: sublayer @missing.usda@ of layer @shot.usda@ could not be opened"``.
    """
    for error in stage.GetCompositionErrors():
        if isinstance(error, _LOST_LAYERS):
            text = " ".join(str(error).split())
            found = re.match(r"Could not load sublayer (@[^@]*@) of layer (@[^@]*@)", text)
            if found:
                raise InputError(f"{label}: sublayer {found[1]} of layer {found[2]} could not be opened "
                                 "(missing or not a USD file); nothing is baked from a partial stage")
            raise InputError(f"{label}: {text}")


def check_metadata(stage: Usd.Stage, label: str) -> None:
    """Refuse stage metadata no frame range can be made from.

    Raises:
        InputError: timeCodesPerSecond or framesPerSecond not positive and finite; startTimeCode or
            endTimeCode not finite; startTimeCode after endTimeCode.
    """
    for name, value in (("timeCodesPerSecond", stage.GetTimeCodesPerSecond()),
                        ("framesPerSecond", stage.GetFramesPerSecond())):
        if not (math.isfinite(value) and value > 0.0):
            raise InputError(f"{label}: the stage's {name} is {value:g}; a positive finite rate is expected")
    if stage.HasAuthoredTimeCodeRange():
        start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
        if not (math.isfinite(start) and math.isfinite(end)):
            raise InputError(f"{label}: the stage's time range {start:g} to {end:g} is not finite")
        if start > end:
            raise InputError(f"{label}: the stage's startTimeCode {start:g} is after its endTimeCode {end:g}")


def check_binding_targets(root: Usd.Prim, label: str, predicate) -> None:
    """Refuse a ``skel:skeleton`` or ``skel:animationSource`` under ``root`` that targets no prim of the
    right type (UsdSkel skips such a mesh or animation without a word).

    Raises:
        InputError: ``"<file>: /Rig/Tube.skel:skeleton targets /Rig/Nope, which is not a Skeleton"``.
    """
    stage = root.GetStage()
    wanted = (("skel:skeleton", UsdSkel.Skeleton, "Skeleton"), ("skel:animationSource", UsdSkel.Animation, "SkelAnimation"))
    for prim in Usd.PrimRange(root, predicate):
        if not prim.HasAPI(UsdSkel.BindingAPI):
            continue
        for name, schema, type_name in wanted:
            rel = prim.GetRelationship(name)
            if not rel:
                continue
            for target in rel.GetForwardedTargets():
                found = stage.GetPrimAtPath(target)
                if not (found and found.IsA(schema)):
                    what = f"a {found.GetTypeName() or 'typeless'} prim" if found else "no prim"
                    raise InputError(f"{label}: {rel.GetPath()} targets {target}, which is {what}, not a {type_name}")


# -- skeletons -----------------------------------------------------------------------------------------


def check_skeleton(skel: UsdSkel.Skeleton, label: str) -> list[str]:
    """Check a Skeleton's ``joints``, ``bindTransforms`` and ``restTransforms``; returns its joint names.

    Raises:
        InputError: no joints, an empty or duplicate joint name, a bind or rest transform count other
            than the joint count, NaN or inf in either, or a wrong type.
    """
    where = f"{label}: skeleton {skel.GetPath()}"
    joints = checked_array(skel.GetJointsAttr(), "token[]", where)
    names = [] if joints is None else list(joints)
    if not names:
        raise InputError(f"{where}: joints is empty or unauthored; a skeleton needs at least one joint")
    first_index: dict[str, int] = {}
    for i, name in enumerate(names):
        if not name:
            raise InputError(f"{where}: joints entry {i} is an empty name")
        if name in first_index:
            raise InputError(f"{where}: joints names '{name}' twice (entries {first_index[name]} and {i}); "
                             "joint names must be unique")
        first_index[name] = i
    for attr, required in ((skel.GetBindTransformsAttr(), True), (skel.GetRestTransformsAttr(), False)):
        if not required and not attr.HasAuthoredValue():
            continue
        matrices = checked_array(attr, "matrix4d[]", where)
        count = 0 if matrices is None else len(matrices)
        if count != len(names):
            raise InputError(f"{where}: {attr.GetName()} has {count} matrices for its {_count(len(names), 'joint')}")
        bad = np.flatnonzero(~np.isfinite(matrices.reshape(count, 16)).all(axis=1))
        if len(bad):
            raise InputError(f"{where}: {attr.GetName()} of joint '{names[bad[0]]}' contains NaN or inf")
    return names


def check_animation(anim: UsdSkel.Animation, skeleton_path: str, skeleton_joints: Sequence[str], label: str) -> None:
    """Check a SkelAnimation a skeleton reads: its ``joints`` (unique, at least one of them a joint of the
    skeleton) and, at its default and at every time sample, ``translations``, ``rotations`` and
    ``scales`` (one finite value per joint, the types UsdSkel reads).

    Raises:
        InputError: names the animation, the attribute and the time at fault.
    """
    where = f"{label}: animation {anim.GetPath()}"
    joints = checked_array(anim.GetJointsAttr(), "token[]", where)
    names = [] if joints is None else list(joints)
    if len(set(names)) != len(names):
        seen: set[str] = set()
        twice = next(n for n in names if n in seen or seen.add(n))
        raise InputError(f"{where}: joints names '{twice}' twice; joint names must be unique")
    if not names:
        raise InputError(f"{where}: joints is empty or unauthored, so it would move nothing")
    if not set(names) & set(skeleton_joints):
        shown = ", ".join(f"'{n}'" for n in names[:3]) + (", ..." if len(names) > 3 else "")
        raise InputError(
            f"{where}: none of its {_count(len(names), 'joint')} ({shown}) names a joint of skeleton "
            f"{skeleton_path}, so it would move nothing"
        )
    count = len(names)
    components = (
        (anim.GetTranslationsAttr(), "float3[]", 3),
        (anim.GetRotationsAttr(), "quatf[]", 4),
        (anim.GetScalesAttr(), "half3[]", 3),
    )
    for attr, expected, width in components:
        if not attr.HasAuthoredValue():
            raise InputError(f"{where}: {attr.GetName()} is unauthored; UsdSkel then poses nothing with this animation")
        default = attr.Get(Usd.TimeCode.Default())
        times = ([None] if default is not None else []) + list(attr.GetTimeSamples())
        values = [default if time is None else attr.Get(Usd.TimeCode(time)) for time in times]
        for time, value in zip(times, values, strict=True):
            at = "" if time is None else f" at time {time:g}"
            if value is None:
                raise InputError(f"{where}: {attr.GetName()} is blocked (no value){at}")
            if value_type(value) != expected:
                raise InputError(f"{where}: {attr.GetName()} has type {value_type(value)}{at}; {expected} expected")
        sizes = np.array([0 if v is None else len(v) for v in values])
        wrong = np.flatnonzero(sizes != count)
        if len(wrong):
            time = times[wrong[0]]
            at = "" if time is None else f" at time {time:g}"
            raise InputError(f"{where}: {attr.GetName()} has {_count(int(sizes[wrong[0]]), 'value')}{at} for its "
                             f"{_count(count, 'joint')}")
        if not values:
            continue
        # One finiteness test over every sample (samples x joints x width).
        stacked = np.stack([np.asarray(v) for v in values]).reshape(len(values), count, width)
        bad = np.argwhere(~np.isfinite(stacked).all(axis=2))
        if len(bad):
            sample, joint = bad[0]
            at = "" if times[sample] is None else f" at time {times[sample]:g}"
            raise InputError(f"{where}: {attr.GetName()} of joint '{names[joint]}' is non-finite (NaN or inf){at}")


# -- skinned meshes ------------------------------------------------------------------------------------


def check_skinning(query: UsdSkel.SkinningQuery | UsdSkel.BindingAPI, point_count: int, joint_count: int, owner: str, where: str) -> None:
    """Check a mesh's ``primvars:skel:jointIndices`` and ``primvars:skel:jointWeights`` before UsdSkel
    reads them: types, element sizes, interpolation, lengths, index range and finite weights.

    Args:
        query: UsdSkel's skinning query of the mesh, or its BindingAPI (the same primvar accessors).
        point_count: the mesh's point count.
        joint_count: how many joints the indices may address (``skel:joints`` or the skeleton's).
        owner: what owns those joints, for the message (``"its skel:joints"``, ``"skeleton /Rig/Skel"``).
        where: the start of every message (``"<file>: mesh <path>"``).

    Raises:
        InputError: names the mesh and the primvar at fault.
    """
    indices_pv, weights_pv = query.GetJointIndicesPrimvar(), query.GetJointWeightsPrimvar()
    arrays = []
    for primvar, expected in ((indices_pv, "int[]"), (weights_pv, "float[]")):
        attr = primvar.GetAttr()
        name = attr.GetName() if attr else ("primvars:skel:jointIndices" if expected == "int[]" else "primvars:skel:jointWeights")
        values = checked_array(attr, expected, where) if attr else None
        if values is None or len(values) == 0:
            raise InputError(f"{where}: {name} is empty or unauthored; a skinned mesh needs joint influences")
        size = primvar.GetElementSize()
        if size < 1:
            raise InputError(f"{where}: {name} has elementSize {size}; it must be at least 1")
        interpolation = primvar.GetInterpolation()
        if interpolation not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.constant):
            raise InputError(f"{where}: {name} has {interpolation} interpolation; vertex or constant expected")
        arrays.append((name, values, size, interpolation))
    (i_name, indices, i_size, i_interp), (w_name, weights, w_size, w_interp) = arrays
    if (i_size, i_interp) != (w_size, w_interp):
        raise InputError(f"{where}: {i_name} ({i_interp}, elementSize {i_size}) and {w_name} ({w_interp}, "
                         f"elementSize {w_size}) disagree")
    if len(indices) != len(weights):
        raise InputError(f"{where}: {i_name} has {len(indices)} values and {w_name} {len(weights)}; they must match")
    expected = i_size if i_interp == UsdGeom.Tokens.constant else point_count * i_size
    if len(indices) != expected:
        per = "for the whole prim (constant)" if i_interp == UsdGeom.Tokens.constant else f"per point, {point_count} points"
        raise InputError(f"{where}: {i_name} has {len(indices)} values; {expected} expected ({i_size} {per})")
    bad = np.flatnonzero((indices < 0) | (indices >= joint_count))
    if len(bad):
        first = int(bad[0])
        point = 0 if i_interp == UsdGeom.Tokens.constant else first // i_size
        raise InputError(f"{where}: joint index {int(indices[first])} (point {point}) is out of range: "
                         f"{owner} has {_count(joint_count, 'joint')}")
    if not all_finite(weights):
        raise InputError(f"{where}: {w_name} contain NaN or inf")
    geom_bind = query.GetGeomBindTransformAttr()
    value = geom_bind.Get() if geom_bind else None
    if value is not None and value_type(value) != "matrix4d":
        raise InputError(f"{where}: {geom_bind.GetName()} has type {value_type(value)}; matrix4d expected")


def check_unskinned(root: Usd.Prim, skinned: set[str], label: str, predicate) -> None:
    """Refuse a Mesh under ``root`` that binds a skeleton and authors joint influences but that UsdSkel
    does not skin (it drops such a mesh with a warning, for mismatched element sizes or interpolations),
    so that a bake never leaves one mesh of a character behind in silence.

    Args:
        root: a SkelRoot prim.
        skinned: prim paths of the meshes UsdSkel does skin.

    Raises:
        InputError: names the mesh and, where :func:`check_skinning` finds it, the primvar at fault.
    """
    for prim in Usd.PrimRange(root, predicate):
        if not prim.IsA(UsdGeom.Mesh) or str(prim.GetPath()) in skinned or not prim.HasAPI(UsdSkel.BindingAPI):
            continue
        binding = UsdSkel.BindingAPI(prim)
        if not binding.GetJointIndicesPrimvar().HasAuthoredValue():
            continue
        skeleton = binding.GetInheritedSkeleton()
        if not skeleton:
            continue
        where = f"{label}: mesh {prim.GetPath()}"
        points = UsdGeom.Mesh(prim).GetPointsAttr().Get()
        order = binding.GetJointsAttr().Get()
        joints = order if order else skeleton.GetJointsAttr().Get()
        owner = "its skel:joints" if order else f"skeleton {skeleton.GetPath()}"
        with contextlib.suppress(TypeError):  # unusable points or joints: the generic refusal below
            check_skinning(binding, len(points), len(joints), owner, where)
        raise InputError(f"{where} binds skeleton {skeleton.GetPath()} and authors joint influences, but UsdSkel "
                         "does not skin it")
