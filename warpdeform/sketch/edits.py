"""Surface edit layers (SKETCH.md 6.6): a sculpted displacement stored per vertex in the vertex's
deformation frame, so it follows every later pose and animation frame.

An edit made at pose f0 on the deformer's output v''(f0) with a displacement d (mesh space) is stored as
delta_v = M_v(f0)^T L(f0)^-1 d_v (:func:`to_local`), where M_v is vertex v's frame rotation in skeleton
space and L the linear part of the skeleton -> mesh transform. At any frame f it is applied as
v_edit(f) = v''(f) + w(f) L(f) M_v(f) delta_v (:class:`SurfaceEdits`, one Warp launch per edit after the
deformer). The frame M_v is, per deformer:

- ``attach``: the rotation the attachment kernel applies to the scale vector s (the bone's rotation,
  twist distribution and joint smoothing; :meth:`AttachmentDeformer.vertex_rotations`), so delta is an
  edit of s and length adjustment / crease rigidity do not scale it (SKETCH.md 6.6 step 4);
- ``lbs``: the normalised weighted blend of the vertex's joints' rotation quaternions (each the polar
  rotation of the joint's 3x3 skinning matrix; signs aligned to the largest-weight joint); the joints'
  stretch and shear are not applied to delta;
- ``dqs``: the normalised real part of the vertex's blended dual quaternion (the joints' scale/shear blend
  is not applied to delta).

Edits add, so their order does not change the result up to float32 rounding; they are applied in the
stored order. The USD form is :mod:`warpdeform.usd.edits`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpdeform.arrays import unique_sorted
from warpdeform.deform.attach import AttachmentDeformer
from warpdeform.deform.base import IDENTITY, Deformer
from warpdeform.deform.skinning import DualQuaternionDeformer, LinearBlendDeformer
from warpdeform.device import RangeLaunch, to_device, to_host, warp_mat44
from warpdeform.errors import InputError
from warpdeform.kernels.deform.edits import (
    apply_surface_edits_kernel,
    make_weighted_frame_kernels,
    pose_joint_rotation_kernel,
)

__all__ = [
    "EDIT_METHODS",
    "FUSED_OVERLAP",
    "SurfaceEditLayer",
    "SurfaceEdits",
    "to_local",
    "vertex_rotation_command",
    "vertex_rotations",
]

EDIT_METHODS = ("attach", "lbs", "dqs")
"""Deformers that give vertex frames for edits."""


@dataclass
class SurfaceEditLayer:
    """One surface edit: offsets of a set of vertices in their deformation frames.

    ``weight`` is the layer weight when ``weight_samples`` is empty; otherwise the weight at a time is
    the samples' linear interpolation, held before the first and after the last (as USD evaluates the
    stored ``warpdeform:edit:<name>:weight``).
    """

    name: str
    """An identifier (letters, digits, underscores; not starting with a digit): part of attribute names."""
    vertices: np.ndarray
    """Vertex ids, (k,) int32, each once."""
    offsets: np.ndarray
    """delta per vertex, (k, 3) float32: the displacement in the vertex's frame at rest (skeleton-space
    units; see the module docstring)."""
    weight: float = 1.0
    weight_samples: tuple[tuple[float, float], ...] = field(default_factory=tuple)
    """(time code, weight) pairs, sorted by time; empty = the constant ``weight``."""
    method: str | None = None
    """The deformer whose frames the offsets are in (``attach``, ``lbs``, ``dqs``), when recorded; a bake
    with another method applies them in its own frames (and says so)."""

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.int32).reshape(-1)
        self.offsets = np.ascontiguousarray(self.offsets, dtype=np.float32).reshape(-1, 3)
        self.weight_samples = tuple(sorted((float(t), float(w)) for t, w in self.weight_samples))

    def weight_at(self, time: float | None) -> float:
        """The layer weight at ``time`` (None: the constant ``weight``)."""
        if not self.weight_samples or time is None:
            return float(self.weight)
        times, values = zip(*self.weight_samples, strict=True)
        return float(np.interp(float(time), times, values))

    def check(self, point_count: int, where: str) -> None:
        """Raise :class:`InputError` (one line starting with ``where``) if the layer does not fit a mesh of
        ``point_count`` points."""
        if not self.name.isidentifier() or not self.name.isascii():
            raise InputError(f"{where}: edit name '{self.name}' is not an identifier (letters, digits, _)")
        k = len(self.vertices)
        if self.offsets.shape != (k, 3):
            raise InputError(f"{where}: edit '{self.name}' has {len(self.offsets)} offsets for {k} vertices")
        if k and (self.vertices.min() < 0 or self.vertices.max() >= point_count):
            raise InputError(f"{where}: edit '{self.name}' names a vertex outside the mesh's {point_count} points")
        if len(unique_sorted(self.vertices)) != k:
            raise InputError(f"{where}: edit '{self.name}' lists a vertex more than once")
        weights = [self.weight] + [w for _, w in self.weight_samples]
        if not (np.all(np.isfinite(self.offsets)) and np.all(np.isfinite(weights))):
            raise InputError(f"{where}: edit '{self.name}' has a NaN or inf offset or weight")
        if self.method is not None and self.method not in EDIT_METHODS:
            raise InputError(f"{where}: edit '{self.name}' names method '{self.method}', not one of "
                             f"{', '.join(EDIT_METHODS)}")


def vertex_rotation_command(deformer: Deformer, vertex_ids: wp.array) -> tuple[RangeLaunch, wp.array]:
    """A recorded launch refreshing the frames of ``vertex_ids`` for the pose of ``deformer``'s last
    ``deform`` (replayed every frame), and the (vertex_count,) wp.quat array it writes.

    Args:
        deformer: an attach, lbs or dqs deformer.
        vertex_ids: (k,) wp.int32 on its device, each vertex once.
    """
    if isinstance(deformer, AttachmentDeformer):
        command = deformer.vertex_rotation_command(vertex_ids)
        return command, deformer._rotation_array()
    if not isinstance(deformer, (LinearBlendDeformer, DualQuaternionDeformer)):
        raise TypeError(f"no vertex frame for a {type(deformer).__name__}")
    device = deformer.device
    # The weight-based deformers keep their influences and per-frame joint data as private buffers; the
    # frame kernels read them where the skinning kernels do, so the per-frame uploads have one owner.
    rotations = deformer.__dict__.get("_edit_rotations")
    if rotations is None:
        identity = np.tile(np.array([[0.0, 0.0, 0.0, 1.0]], np.float32), (deformer.vertex_count, 1))
        rotations = deformer.__dict__["_edit_rotations"] = to_device(identity, wp.quat, device)
    joint_step, joints = _joint_frames(deformer)
    kernel, _ = make_weighted_frame_kernels(deformer.method)
    command = RangeLaunch(kernel, vertex_ids.shape[0],
                          inputs=[vertex_ids, deformer._influence_joint, deformer._influence_weight, joints],
                          outputs=[rotations], device=device)
    return (command if joint_step is None else _LaunchSequence([joint_step, command])), rotations


def _joint_frames(deformer: Deformer):
    """(per-frame joint launch or None, the joint rotations the vertex frames blend) of an lbs or dqs
    deformer: LBS's rotations come from a recorded :func:`pose_joint_rotation_kernel` launch over its
    skinning matrices; DQS blends the real parts its own per-frame joint launch writes."""
    if not isinstance(deformer, LinearBlendDeformer):
        return None, deformer._joint_real
    joints = deformer.__dict__.get("_edit_joint_rotations")
    if joints is None:
        joints = deformer.__dict__["_edit_joint_rotations"] = wp.zeros(deformer._slot_count, dtype=wp.quat,
                                                                       device=deformer.device)
    step = wp.launch(pose_joint_rotation_kernel, dim=deformer._slot_count, inputs=[deformer._joint_matrix.array],
                     outputs=[joints], device=deformer.device, record_cmd=True)
    return step, joints


class _LaunchSequence:
    """Recorded launches replayed in order by one :meth:`launch`."""

    def __init__(self, commands):
        self._commands = list(commands)

    def launch(self) -> None:
        for command in self._commands:
            command.launch()


def vertex_rotations(deformer: Deformer, vertex_ids: wp.array | None = None) -> wp.array:
    """Each vertex's frame rotation (skeleton space) at the pose of ``deformer``'s last ``deform``.

    Args:
        deformer: an attach, lbs or dqs deformer that has deformed at least once.
        vertex_ids: (k,) wp.int32 on its device, the vertices to refresh (each once); None = all.

    Returns:
        (vertex_count,) wp.quat on the deformer's device, reused between calls; only the listed entries
        are current.
    """
    if vertex_ids is None:
        vertex_ids = to_device(np.arange(deformer.vertex_count, dtype=np.int32), wp.int32, deformer.device)
    command, rotations = vertex_rotation_command(deformer, vertex_ids)
    command.launch()
    return rotations


def _rotation_matrices(quats: np.ndarray) -> np.ndarray:
    """(k, 3, 3) column-vector rotation matrices of (k, 4) xyzw unit quaternions, float64."""
    x, y, z, w = np.asarray(quats, dtype=np.float64).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def to_local(
    deformer: Deformer,
    pose: np.ndarray,
    vertices: np.ndarray,
    displacement: np.ndarray,
    *,
    skel_to_mesh: np.ndarray | None = None,
    controls=None,
) -> np.ndarray:
    """The offsets to store for a displacement made at ``pose``: delta_v = M_v^T L^-1 d_v.

    Poses ``deformer`` (its output and rotation-sign history change, as after any ``deform``).

    Args:
        deformer: the deformer whose output was edited (attach, lbs or dqs).
        pose: joint-to-skeleton transforms of the edit's pose, (joint_count, 4, 4) row-vector.
        vertices: the edited vertices, (k,) int.
        displacement: edited minus deformed points at that pose, (k, 3), mesh space (mesh units).
        skel_to_mesh: skeleton -> mesh space at the edit's time, (4, 4) row-vector; None = identity.
        controls: joint controls at the edit's time (attach only).

    Returns:
        (k, 3) float32 offsets in the vertices' frames (:attr:`SurfaceEditLayer.offsets`).
    """
    vertices = np.asarray(vertices, dtype=np.int32).reshape(-1)
    displacement = np.asarray(displacement, dtype=np.float64).reshape(-1, 3)
    if len(displacement) != len(vertices):
        raise ValueError(f"{len(displacement)} displacements for {len(vertices)} vertices")
    deformer.deform(pose, skel_to_mesh, controls)
    ids = to_device(vertices, wp.int32, deformer.device)
    rotation = _rotation_matrices(to_host(vertex_rotations(deformer, ids))[vertices])
    linear = (IDENTITY if skel_to_mesh is None else np.asarray(skel_to_mesh, np.float64))[:3, :3]
    # Row-vector transform: mesh = skel @ linear, so skeleton-space d_skel = d @ linear^-1.
    in_skel = displacement @ np.linalg.inv(linear)
    return np.einsum("kji,kj->ki", rotation, in_skel).astype(np.float32)


FUSED_OVERLAP = 1.25
"""lbs/dqs edits whose vertex lists add up to at most this many times their union blend each frame inside
the apply (one pass); more overlap computes the frames once over the union first (measured on the 100 k
dense arm: one 10 % edit +0.3 ms a frame fused against +0.5 ms in two passes; three edits over every
vertex +9.6 ms fused against +5 ms)."""


class SurfaceEdits:
    """Edit layers of one mesh on the device, applied to its deformer's output every frame.

    Built once: uploads each layer's vertex ids and offsets and records the launches: the frames of the
    union of the edited vertices, then one
    :func:`~warpdeform.kernels.deform.edits.apply_surface_edits_kernel` per layer; or, for ``lbs`` /
    ``dqs`` edits that barely overlap (:data:`FUSED_OVERLAP`, :attr:`fused`), the joints' rotations (LBS)
    and one apply per layer that blends each vertex's frame in place
    (:func:`~warpdeform.kernels.deform.edits.make_weighted_frame_kernels`). :meth:`apply` replays them
    with the frame's weights and transform, skipping layers of weight 0; no device allocation per frame.
    """

    def __init__(self, deformer: Deformer, layers: list[SurfaceEditLayer], *, where: str = "surface edits"):
        self.deformer = deformer
        self.layers = list(layers)
        device = deformer.device
        for layer in self.layers:
            layer.check(deformer.vertex_count, where)
        self._active = [layer for layer in self.layers if len(layer.vertices)]
        self._frames = None
        self._commands: list[RangeLaunch] = []
        self._transform: np.ndarray | None = None  # the output transform the commands hold
        self._weights = [1.0] * len(self._active)  # the weights they hold
        if not self._active:
            return
        self._buffers = []  # the recorded launches hold raw pointers: keep the arrays alive with them
        if not isinstance(deformer, (AttachmentDeformer, LinearBlendDeformer, DualQuaternionDeformer)):
            raise TypeError(f"no vertex frame for a {type(deformer).__name__}")
        union = unique_sorted(np.concatenate([layer.vertices for layer in self._active])).astype(np.int32)
        listed = sum(len(layer.vertices) for layer in self._active)
        # The weight-based frames are cheap blends of per-joint rotations: computed inside each apply when
        # the edits barely overlap (each frame is then blended about once); for overlapping edits, and for
        # attach (whose frame is the attachment kernel's own rotation), once per vertex of their union.
        self.fused = not isinstance(deformer, AttachmentDeformer) and listed <= FUSED_OVERLAP * len(union)
        if self.fused:
            self._frames, joints = _joint_frames(deformer)
            _, kernel = make_weighted_frame_kernels(deformer.method)
            frame_inputs = [deformer._influence_joint, deformer._influence_weight, joints]
        else:
            self._union = to_device(union, wp.int32, device)
            self._frames, rotations = vertex_rotation_command(deformer, self._union)
            kernel, frame_inputs = apply_surface_edits_kernel, [rotations]
        for layer in self._active:
            ids, offsets = to_device(layer.vertices, wp.int32, device), to_device(layer.offsets, wp.vec3, device)
            self._buffers.append((ids, offsets))
            self._commands.append(RangeLaunch(kernel, len(layer.vertices),
                                              inputs=[ids, offsets, 1.0, *frame_inputs, warp_mat44(IDENTITY)],
                                              outputs=[deformer.points], device=device))

    def apply(self, points: wp.array, skel_to_mesh: np.ndarray | None = None, time: float | None = None) -> wp.array:
        """Add every layer to the deformer's output in place: points[v] += w(time) L M_v delta_v.

        Args:
            points: the deformer's output of this frame (``deformer.points``, which the launches are
                recorded on), (vertex_count,) wp.vec3, mesh space.
            skel_to_mesh: the transform that frame was deformed with, (4, 4) row-vector; None = identity.
            time: the time code the layer weights are evaluated at (None: their constant weights).

        Returns:
            ``points``.
        """
        if points.ptr != self.deformer.points.ptr:
            raise ValueError("SurfaceEdits.apply edits the deformer's own output array")
        if not self._active:
            return points
        weights = [layer.weight_at(time) for layer in self._active]
        if not any(weights):
            return points
        if self._frames is not None:
            self._frames.launch()
        matrix = IDENTITY if skel_to_mesh is None else np.asarray(skel_to_mesh)
        # Parameters are set only when they change: a bake's transform and weights are mostly constant.
        changed = self._transform is None or not np.array_equal(matrix, self._transform)
        if changed:
            self._transform = np.array(matrix, dtype=np.float64)
            transform = warp_mat44(matrix)
        for index, (weight, command) in enumerate(zip(weights, self._commands, strict=True)):
            if weight == 0.0:
                continue
            if weight != self._weights[index]:
                command.set_param("weight", float(weight))
                self._weights[index] = weight
            if changed:
                command.set_param("output_transform", transform)
            command.launch()
        return points
