"""The binding modes (METHOD.md 5.1-5.4) and their dispatch: which steps each mode runs, in order.

Modes (:class:`~warpdeform.types.BindMode`), each building on the one before up to ``smooth``:

- ``closest``: the nearest bone (Toothman & Neff);
- ``visibility``: the nearest bone whose attachment sees the vertex: the segment between them crosses no
  face of the vertex's own connected component (libigl's ``bone_visible`` semantics, per component so a
  sleeve or an eyeball neither hides nor is hidden), among the four nearest bones;
- ``envelope``: bones are scored by distance minus the limb radius fitted along each bone, so a thin
  limb whose axis is nearer does not take the side of a thick torso; visibility decides between limbs
  but not across one joint (a hidden nearest bone beside the chosen one is kept when the chosen
  attachment is in its half at the shared joint: the zone blends them);
- ``repair`` (the default): envelope, then every vertex on an adjacency violation moves to a bone that
  connects its neighbours' bones, so each seam between limbs runs through the bones that join them;
- ``smooth``: repair, then METHOD.md's B1: interleaved Laplacian smoothing of the attachment field and
  reprojection (visible, adding no violation), then repair again;
- ``smooth-mesh``: B2 on top of envelope: smooth the mesh, reproject, keep it while the gaps fall;
- ``contract``: Au et al.'s mesh contraction; the contracted point chooses the bone, the vertex gives t.

docs/BINDING.md has the measurements that chose the default. Owns :func:`check_mode`, :func:`bind`,
:func:`bind_mesh`, :func:`bind_mesh_with_report` and :data:`BIND_PHASES` (the phase names a ``timings``
dict receives). Imports ``device``, ``types`` and the binding modules it dispatches to.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
import warp as wp

from warpdeform.binding.contraction import contract_mesh
from warpdeform.binding.projection import (
    bind_closest,
    build_bones,
    driving_joints,
    finish_binding,
    project_closest,
)
from warpdeform.binding.report import BindingReport, surface_report
from warpdeform.binding.state import BindingState
from warpdeform.binding.topology import MeshTopology
from warpdeform.binding.visibility import Visibility
from warpdeform.device import resolve_device
from warpdeform.types import DEFAULT_BIND_MODE, AttachmentBinding, BindMode, Bones, Skeleton, SkinnedMesh

__all__ = [
    "BIND_PHASES",
    "ENVELOPE_ROUNDS",
    "SMOOTH_ROUNDS",
    "SMOOTH_SUBSTEPS",
    "bind",
    "bind_mesh",
    "bind_mesh_with_report",
    "check_mode",
]

ENVELOPE_ROUNDS = 2
"""Envelope refits after the first (plain) visible projection."""
SMOOTH_ROUNDS = 10
SMOOTH_SUBSTEPS = 50
"""B1 schedule: reprojections, and Laplacian steps (lambda 0.5) of the attachment field before each."""

BIND_PHASES = ("closest", "topology", "bvh", "bones", "state", "project", "envelopes", "repair", "pins",
               "smooth", "smooth-mesh", "contract", "readback", "influences", "report")
"""Phases a ``timings`` dict of :func:`bind` / :func:`bind_mesh_with_report` receives, those the mode runs:
``closest`` (the whole closest mode), ``topology`` (:meth:`MeshTopology.build`), ``bvh``
(:class:`~warpdeform.binding.Visibility`), ``bones`` (:func:`build_bones`), ``state``
(:class:`~warpdeform.binding.BindingState`), then its steps ``project``, ``envelopes``, ``repair``,
``pins`` (:meth:`~BindingState.confident`), ``smooth`` (B1), ``smooth-mesh`` (B2), ``contract``
(contraction and its projection), ``readback`` (:meth:`~BindingState.host`), ``influences``
(:func:`finish_binding`) and ``report``."""


@contextlib.contextmanager
def _phase(timings: dict | None, label: str, device):
    """Add the seconds the body takes to ``timings[label]``, the device synchronised before and after it
    (so a phase's launches are counted in it); with ``timings`` None, nothing (no synchronisation)."""
    if timings is None:
        yield
        return
    wp.synchronize_device(device)
    started = time.perf_counter()
    yield
    wp.synchronize_device(device)
    timings[label] = timings.get(label, 0.0) + time.perf_counter() - started


def check_mode(mode: str, option: str = "--mode") -> None:
    """Raise InputError, naming ``option``, unless ``mode`` is one of :class:`~warpdeform.types.BindMode`."""
    BindMode.parse(mode, option)


def bind(
    points_skel: np.ndarray,
    triangles: np.ndarray,
    skeleton: Skeleton,
    *,
    mode: str = DEFAULT_BIND_MODE,
    driving_joints: np.ndarray | None = None,
    device=None,
    timings: dict[str, float] | None = None,
) -> AttachmentBinding:
    """Bind a mesh to a skeleton with ``mode`` (one of :data:`BIND_MODES`; default :data:`DEFAULT_BIND_MODE`).

    Args:
        points_skel: bind-pose vertex positions in skeleton space, (vertex_count, 3).
        triangles: triangles of the mesh (its polygons fanned), (face_count, 3), for visibility rays and
            mesh adjacency. Open, non-manifold and multi-component meshes are fine.
        skeleton: the skeleton.
        driving_joints: joints allowed to drive the vertices (see :func:`~warpdeform.binding.build_bones`).
        device: Warp device.
        timings: optional profile: the seconds of each phase the mode runs (:data:`BIND_PHASES`) are added
            to it by name. Each phase is then bracketed by device synchronisations, so the phases add up
            to a little more than an unprofiled bind; the binding is the same.

    Returns:
        The binding with default influences, skeleton space.
    """
    check_mode(mode)
    device = resolve_device(device)
    points = np.asarray(points_skel, np.float64).reshape(-1, 3)
    if mode == "closest":
        with _phase(timings, "closest", device):
            return bind_closest(points, skeleton, driving_joints=driving_joints, device=device)
    topology, visibility = _surface(points, triangles, device, timings)
    return _bind(points, skeleton, mode, driving_joints, topology, visibility, timings)


def _surface(points: np.ndarray, triangles, device, timings) -> tuple[MeshTopology, Visibility]:
    """A mesh's connectivity and its visibility BVHs, built once for a bind and its report."""
    with _phase(timings, "topology", device):
        topology = MeshTopology.build(len(points), triangles, device)
    with _phase(timings, "bvh", device):
        visibility = Visibility(points, topology, device)
    return topology, visibility


def _bind(points: np.ndarray, skeleton: Skeleton, mode: str, driving_joints, topology: MeshTopology,
          visibility: Visibility, timings: dict | None) -> AttachmentBinding:
    """:func:`bind` for every mode but ``closest``, on a prebuilt surface."""
    device = visibility.device

    def phase(label: str):
        return _phase(timings, label, device)

    def finish() -> AttachmentBinding:
        with phase("readback"):
            vertex_bone, vertex_t, vertex_offset = state.host()
        with phase("influences"):
            return finish_binding(skeleton, bones, vertex_bone, vertex_t, vertex_offset)

    with phase("bones"):
        bones, tolerance = build_bones(points, skeleton, driving_joints=driving_joints, sees=visibility.sees,
                                       crossings=visibility.ray_crossings, device=device)
    with phase("state"):
        state = BindingState(points, skeleton, bones, tolerance, topology, visibility)
    runner_up = mode == "smooth"  # only B1's pins read the runner-up's margin; other modes skip its rays
    with phase("project"):
        state.project(keep_across_joint=mode != "visibility", runner_up=runner_up)
    if mode == "visibility":
        return finish()
    if mode == "contract":
        # The contracted point picks the bone, the original vertex gives t (METHOD.md 5.4 hybrid).
        with phase("contract"):
            contracted = contract_mesh(points, topology.triangles)
            vertex_bone, _, _ = project_closest(contracted, bones.bone_head, bones.bone_tail, bones.bone_candidate,
                                                tie_tolerance=tolerance, device=device)
            state.set_binding(vertex_bone, _project_t(points, bones, vertex_bone))
        edges = topology.edges
        disagree = np.zeros(len(points), bool)
        split = vertex_bone[edges[:, 0]] != vertex_bone[edges[:, 1]]
        disagree[edges[split].ravel()] = True
        with phase("smooth"):
            state.smooth(~disagree, rounds=2, substeps=1)
        return finish()
    for _ in range(ENVELOPE_ROUNDS):
        with phase("envelopes"):
            state.fit_envelopes()
        with phase("project"):
            state.project(keep_across_joint=True, runner_up=runner_up)
    if mode == "envelope":
        return finish()
    if mode == "repair":
        with phase("repair"):
            state.repair_adjacency()
        return finish()
    if mode == "smooth":
        with phase("pins"):
            pinned = state.confident()
        with phase("repair"):
            state.repair_adjacency()
        with phase("smooth"):
            state.smooth(pinned, rounds=SMOOTH_ROUNDS, substeps=SMOOTH_SUBSTEPS)
        with phase("repair"):
            state.repair_adjacency()
        return finish()
    with phase("smooth-mesh"):  # B2
        vertex_bone, vertex_t, vertex_offset = state.smooth_mesh()
    with phase("influences"):
        return finish_binding(skeleton, bones, vertex_bone, vertex_t, vertex_offset)


def bind_mesh(mesh: SkinnedMesh, skeleton: Skeleton, *, mode: str | None = None, device=None,
              timings: dict[str, float] | None = None) -> AttachmentBinding:
    """Bind a skinned mesh with ``mode`` (default :data:`DEFAULT_BIND_MODE`) to the bones of the joints
    that carry skin weight on it, using its own (fanned) faces for visibility and adjacency; ``timings``
    as for :func:`bind`."""
    return bind(mesh.points_skel, mesh.triangles(), skeleton, mode=mode or DEFAULT_BIND_MODE,
                driving_joints=driving_joints(mesh, skeleton.joint_count), device=device, timings=timings)


def bind_mesh_with_report(mesh: SkinnedMesh, skeleton: Skeleton, *, mode: str | None = None, device=None,
                          timings: dict[str, float] | None = None) -> tuple[AttachmentBinding, BindingReport]:
    """:func:`bind_mesh` and its :func:`~warpdeform.binding.binding_report`, building the mesh's
    connectivity and visibility BVHs once for both; ``timings`` as for :func:`bind`."""
    mode = mode or DEFAULT_BIND_MODE
    check_mode(mode)
    device = resolve_device(device)
    points = np.asarray(mesh.points_skel, np.float64).reshape(-1, 3)
    topology, visibility = _surface(points, mesh.triangles(), device, timings)
    joints = driving_joints(mesh, skeleton.joint_count)
    if mode == "closest":
        with _phase(timings, "closest", device):
            binding = bind_closest(points, skeleton, driving_joints=joints, device=device)
    else:
        binding = _bind(points, skeleton, mode, joints, topology, visibility, timings)
    with _phase(timings, "report", device):
        return binding, surface_report(binding, points, topology, visibility)


def _project_t(points, bones: Bones, vertex_bone) -> np.ndarray:
    """t of each point's closest point on its bone ``vertex_bone`` (0 on a zero-length bone), float64."""
    head, tail = bones.bone_head[vertex_bone], bones.bone_tail[vertex_bone]
    axis = tail - head
    length_sq = np.einsum("ij,ij->i", axis, axis)
    t = np.einsum("ij,ij->i", points - head, axis) / np.maximum(length_sq, 1e-300)
    return np.where(length_sq > 0, np.clip(t, 0.0, 1.0), 0.0)
