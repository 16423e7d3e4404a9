"""The binding state: a binding being refined on the device, and the steps the modes are made of.

Owns: :class:`BindingState` (visible projection, envelope fit, adjacency repair, B1 smoothing, B2 mesh
smoothing, reprojection, pins; METHOD.md 5.2-5.3), :class:`LaplacianSteps` and the constants of those
steps. Its device records come from :mod:`warpdeform.device_model`. Imports ``device``,
``device_model``, ``types``, the binding modules below it (projection, topology, visibility, envelope,
report) and the kernels.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdeform.binding.envelope import (
    bone_centre_profile,
    bone_open_ends,
    bone_radius_profile,
    cap_side_branches,
)
from warpdeform.binding.projection import project_closest
from warpdeform.binding.report import EdgeMeasure
from warpdeform.binding.topology import MeshTopology, bone_adjacency, bone_hops
from warpdeform.binding.visibility import VISIBILITY_EPSILON, Visibility
from warpdeform.device import RangeLaunch, launch_range, to_device, to_host
from warpdeform.device_model import alloc_binding, put_binding, put_bones
from warpdeform.kernels.binding.envelope import measure_envelope_samples_kernel
from warpdeform.kernels.binding.projection import project_visible_bone_kernel
from warpdeform.kernels.binding.refine import (
    apply_adjacency_repair_kernel,
    propose_adjacency_repair_kernel,
    reproject_attachments_kernel,
    smooth_attachments_kernel,
)
from warpdeform.kernels.records import RADIUS_BINS
from warpdeform.types import Bones, Skeleton

__all__ = [
    "CANDIDATE_BONES",
    "PIN_MARGIN",
    "REPAIR_ROUNDS",
    "SMOOTH_SWITCHES_BONES",
    "BindingState",
    "LaplacianSteps",
]

FAR_VISIBLE_RATIO = 3.0
"""With ``keep_across_joint``, a visible bone whose attachment is more than this many times as far from the
vertex as the best-scoring bone's (hidden) is not taken: the vertex keeps the best-scoring bone, flagged
invisible. Measured on issue 9's body in a T-pose with three fingers, painted one joint per limb (the
fingers carry no weight, so the forearm, open past the wrist, is their only bone): the gaps between the
fingers hide the fingertips from the forearm, while the chest's bone sees them through the inside of the
arm; raising the arm left 52 fingertip vertices behind (and moved 73 torso vertices), now 0 and 0. At 2x
the family's two-limb pose moved 20 hip-cap vertices of body 14 onto a hanging forearm (visibility's own
case); from 3x the family, R3-R6, the creature and the shared assets bind bit-identically."""

CANDIDATE_BONES = 4
"""Bones tried per vertex by visible projection, best envelope score first."""
SEEN_CACHE_SLOTS = 8
"""Rays from a bone's attachment to a vertex that a state remembers per vertex across its projections
(``sees_vertex_from_bone``): the candidates and the keep-across-joint check of a few projections. On the
250 k-point dense arm (the default bind's 3 projections, CPU) remembering them took the projections from
1.03 to 0.54 s."""
PIN_MARGIN = 0.5
"""B1 pins a vertex whose runner-up visible bone scores worse by this fraction of its distance
(METHOD.md's "1.5x farther" when envelopes are 0)."""
SMOOTH_SWITCHES_BONES = False
"""Whether B1's reprojection may move a vertex to another bone of C. Off: measured on the shared assets,
switching lets attachments drift across joints (RiggedSimple's agreement with its artist weights falls
from 100 % to 80 %); bones change only in the adjacency repair, which uses C."""
REPAIR_ROUNDS = 256
"""Upper bound on adjacency-repair rounds (each removes violations; seams need a few rounds per ring)."""


class LaplacianSteps:
    """Two recorded launches that alternate; ``run(count)`` launches them ``count`` times. On a CUDA
    device each count is captured once as a CUDA graph and replayed (one launch instead of ``count``:
    B1 runs 50 steps per round, each a ~0.1 ms kernel on 100 k vertices that Python would launch)."""

    def __init__(self, launches: list[RangeLaunch], device):
        self.launches = launches
        self.device = device
        self.graphs = {}

    def _launch(self, count: int) -> None:
        for k in range(count):
            self.launches[k % 2].launch()

    def run(self, count: int) -> None:
        """Launch ``count`` steps, alternating the two launches, starting with the first."""
        if not self.device.is_cuda or count < 2:
            self._launch(count)
            return
        graph = self.graphs.get(count)
        if graph is None:
            with wp.ScopedCapture(device=self.device) as capture:
                self._launch(count)
            graph = self.graphs[count] = capture.graph
        wp.capture_launch(graph)


class BindingState:
    """A binding being refined on the device, and the steps of the modes (METHOD.md 5.2-5.3).

    Holds device copies of everything the per-vertex binding kernels read (the records of
    ``kernels/records.py``): the surface for visibility rays (``visibility.surface``), mesh adjacency
    (:attr:`mesh`), the bones with their envelopes and skeleton adjacency (:attr:`device_bones`), and the
    current binding (:attr:`current`; :attr:`vertex_bone`, :attr:`vertex_t` and :attr:`attach` are its
    arrays). Every step reads and replaces the current binding; :meth:`host` reads it back.

    Args:
        points: (vertex_count, 3) float64 bind-pose positions, skeleton space.
        skeleton: the skeleton.
        bones: the bones (:func:`~warpdeform.binding.build_bones`).
        tolerance: distance ties, scene units (:func:`~warpdeform.binding.build_bones`).
        topology: the mesh's connectivity.
        visibility: the mesh's visibility BVHs (built on the device the state works on).
        candidate_bones: bones tried per vertex by :meth:`project`, best envelope score first.

    Attributes:
        candidate_bones: bones :meth:`project` tries per vertex (may be changed between projections).
        vertex_visible: (vertex_count,) int32 after :meth:`project`: 1 where the chosen attachment sees the vertex.
        vertex_margin: (vertex_count,) float after :meth:`project` with ``runner_up``: how much worse the
            runner-up visible bone scores, over the chosen distance.
        open_end_host: :func:`~warpdeform.binding.bone_open_ends` of the bones.
        radius_host: the current envelopes, (bone_count, RADIUS_BINS) float64 (0: plain distance).
    """

    def __init__(self, points, skeleton: Skeleton, bones: Bones, tolerance: float, topology: MeshTopology,
                 visibility: Visibility, *, candidate_bones: int = CANDIDATE_BONES):
        device = visibility.device
        self.device = device
        self.points = points
        self.bones = bones
        self.tolerance = float(tolerance)
        self.candidate_bones = int(candidate_bones)
        self.topology = topology
        self.visibility = visibility
        self.vertex_count = n = len(points)
        self.mesh = topology.adjacency(device)
        self.open_end_host = bone_open_ends(bones, skeleton)
        self.device_bones = put_bones(bones, device, adjacent=bone_adjacency(bones), hops=bone_hops(bones),
                                      open_end=self.open_end_host)
        self.radius_host = np.zeros((bones.bone_count, int(RADIUS_BINS)))
        self.centre_host = np.zeros((bones.bone_count, int(RADIUS_BINS), 3))
        # The current binding and a second one the kernels write into (swapped after each pass).
        self.current, self._next, self._proposal = (alloc_binding(n, device) for _ in range(3))
        self.vertex_visible = wp.zeros(n, dtype=wp.int32, device=device)
        self.vertex_margin = wp.zeros(n, dtype=float, device=device)
        # Each vertex's rays cast so far (2 * bone + seen, -1 empty): they depend on the vertex and the
        # bone only, and the bones and the surface are this state's for good.
        self._seen_cache = wp.full((n, SEEN_CACHE_SLOTS), -1, dtype=wp.int32, device=device)
        self._flag = wp.empty(n, dtype=wp.int32, device=device)
        self._gain = wp.empty(n, dtype=wp.int32, device=device)
        self._loss = wp.empty(n, dtype=float, device=device)
        self._moved = wp.empty(n, dtype=float, device=device)
        self._smoothed = wp.empty(n, dtype=wp.vec3, device=device)
        self._smoothed_b = wp.empty(n, dtype=wp.vec3, device=device)
        self._plain_bone = None
        self._points_f64 = to_device(np.asarray(points, np.float64), wp.vec3d, device)  # the centre fit reads float64

    @property
    def vertex_bone(self) -> wp.array:
        """The current bone per vertex, (vertex_count,) int32 on the device."""
        return self.current.vertex_bone

    @property
    def vertex_t(self) -> wp.array:
        """The current t per vertex, (vertex_count,) float on the device."""
        return self.current.vertex_t

    @property
    def attach(self) -> wp.array:
        """The current attachment points a = p + t (c - p), (vertex_count,) vec3 on the device."""
        return self.current.vertex_attach

    def set_radius(self, radius: np.ndarray) -> None:
        """Set the envelopes, (bone_count, RADIUS_BINS) scene units (0: plain distance)."""
        self.radius_host = np.asarray(radius, np.float64)
        self.device_bones.bone_radius = to_device(self.radius_host, float, self.device)

    def set_centre(self, centre: np.ndarray) -> None:
        """Set the envelopes' cross-section centres, (bone_count, RADIUS_BINS, 3) scene units relative to
        each bone's axis (0: the axis)."""
        self.centre_host = np.asarray(centre, np.float64)
        self.device_bones.bone_centre = to_device(self.centre_host, wp.vec3, self.device)

    def set_binding(self, vertex_bone, vertex_t) -> None:
        """Replace the current binding by (bone, t) per vertex; the attachments follow from them."""
        self.current = put_binding(self.bones, vertex_bone, vertex_t, self.device)

    def host(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The current binding on the host: (vertex_bone (vertex_count,) int32, vertex_t (vertex_count,)
        float32, vertex_offset s = v - a (vertex_count, 3) float64)."""
        attach = to_host(self.attach, np.float64)
        return to_host(self.vertex_bone), to_host(self.vertex_t), self.points - attach

    def _swap(self) -> None:
        self.current, self._next = self._next, self.current

    def project(self, keep_across_joint: bool = False, *, runner_up: bool = True) -> None:
        """Visible projection with the current envelopes (METHOD.md 5.2; radius 0 = plain): each vertex
        takes the best-scoring bone, among the :attr:`candidate_bones` best, whose attachment sees it (none
        visible: the best, flagged in :attr:`vertex_visible`). With ``keep_across_joint``, a hidden nearest
        bone that shares a joint with the chosen one is kept when both attachments lie in their bones'
        halves at that joint (visibility decides between limbs only). Without ``runner_up`` the runner-up
        visible bone is not looked for (one ray fewer for most vertices; the binding is the same) and
        :attr:`vertex_margin` is left unmeasured."""
        # Per bone, how far its envelope can bring a score below the plain distance (radius 0 at a closed
        # end, so never less than 0; the interpolated radius and centre are convex combinations of bins').
        reach = self.radius_host.max(axis=1, initial=0.0) + np.sqrt((self.centre_host ** 2).sum(axis=2)).max(
            axis=1, initial=0.0)
        launch_range(
            project_visible_bone_kernel, self.vertex_count,
            inputs=[self.visibility.surface, self.visibility.points, self.device_bones,
                    to_device(reach, float, self.device), int(keep_across_joint), int(runner_up),
                    self.candidate_bones, self.tolerance, VISIBILITY_EPSILON, FAR_VISIBLE_RATIO],
            outputs=[self.current, self.vertex_visible, self.vertex_margin, self._seen_cache],
            device=self.device,
        )

    def fit_envelopes(self) -> None:
        """Envelope radii (:func:`bone_radius_profile`, on the device) from the vertices that are still on
        the bone the plain visible projection gave them, less those clamped past an open end (the cap
        beyond a leaf: measured on issue 9's randomised family, they shrank the torso's top bin to 0.19
        where it measures 0.35; without them an arm raise moves 20 chest vertices in 8 of 50 bodies instead
        of 190 in 22, R5's torn edges fall from 1625 to 956); the first call takes the current binding as
        that projection. Measured: refitting from every vertex let the vertices an envelope had moved inflate
        their new bone (CesiumMan's right clavicle went from radius 0.052 to 0.118 and took 41 neck
        vertices in the next projection)."""
        if self._plain_bone is None:
            self._plain_bone = wp.clone(self.vertex_bone)
        distance = wp.empty(self.vertex_count, dtype=float, device=self.device)
        sample_bone = wp.empty(self.vertex_count, dtype=wp.int32, device=self.device)
        self.set_centre(bone_centre_profile(self.bones, self._points_f64, self.vertex_bone, self.vertex_t, self.attach,
                                            previous=self.centre_host, plain_bone=self._plain_bone,
                                            device=self.device))
        wp.launch(measure_envelope_samples_kernel, dim=self.vertex_count,
                  inputs=[self.visibility.points, self.attach, self.vertex_bone, self.vertex_t, self._plain_bone,
                          self.device_bones.bone_centre, self.device_bones.bone_open_end],
                  outputs=[distance, sample_bone], device=self.device)
        radius = bone_radius_profile(self.bones, sample_bone, self.vertex_t, distance, device=self.device)
        self.set_radius(cap_side_branches(self.bones, radius))

    def repair_adjacency(self, max_rounds: int = REPAIR_ROUNDS) -> int:
        """Move vertices off adjacency violations onto connecting bones (propose, then take the proposals
        no neighbour beats) until nothing moves; returns the rounds used."""
        n = self.vertex_count
        propose = RangeLaunch(
            propose_adjacency_repair_kernel, n,
            [self.visibility.surface, self.visibility.points, self.mesh, self.device_bones, VISIBILITY_EPSILON,
             self.current],
            [self._proposal, self._gain, self._loss], self.device)
        for round_index in range(max_rounds):
            propose.set_param("current", self.current)
            propose.launch()
            launch_range(apply_adjacency_repair_kernel, n,
                         inputs=[self.mesh, self._gain, self._loss, self._proposal, self.current],
                         outputs=[self._next, self._flag], device=self.device)
            self._swap()
            if not to_host(self._flag).any():
                return round_index
        return max_rounds

    def laplacian_steps(self, pinned: wp.array, step: float = 0.5) -> LaplacianSteps:
        """Uniform Laplacian steps (``smooth_attachments_kernel``, ``step`` lambda) of a vector field over
        the mesh that ping-pong between the state's two smoothing buffers; :meth:`relax` runs them.

        Args:
            pinned: (vertex_count,) int32 on the device, non-zero where a vertex holds its value.
        """
        n = self.vertex_count
        return LaplacianSteps([RangeLaunch(smooth_attachments_kernel, n, [a, pinned, self.mesh, step], [b], self.device)
                                for a, b in ((self._smoothed, self._smoothed_b), (self._smoothed_b, self._smoothed))],
                               self.device)

    def relax(self, steps: LaplacianSteps, count: int, start: wp.array | None = None) -> wp.array:
        """``count`` of ``steps`` (:meth:`laplacian_steps`) of the field ``start`` ((vertex_count,) vec3
        on the device, copied in), or with None of the field the previous relax left; returns the buffer
        that holds the result (one of the state's two; valid until the next relax)."""
        if start is not None:
            wp.copy(self._smoothed, start)
        steps.run(count)
        return self._smoothed_b if count % 2 else self._smoothed

    def smooth(self, pinned: np.ndarray, *, rounds: int, substeps: int, step: float = 0.5) -> int:
        """B1 (METHOD.md 5.3): ``substeps`` Laplacian steps of the attachment field between reprojections,
        ``rounds`` times, stopping when no attachment moves by 1e-4 of the mesh diagonal; returns the
        rounds run.

        Args:
            pinned: (vertex_count,) bool, vertices that keep their attachment (:meth:`confident`).
        """
        pinned_a = to_device(np.asarray(pinned, np.int32), wp.int32, self.device)
        limit = 1e-4 * float(np.linalg.norm(self.points.max(0) - self.points.min(0)))
        steps = self.laplacian_steps(pinned_a, step)
        for round_index in range(rounds):
            self.reproject(self.relax(steps, substeps, self.attach), pinned_a, SMOOTH_SWITCHES_BONES)
            if float(to_host(self._moved).max(initial=0.0)) < limit:
                return round_index + 1
        return rounds

    def smooth_mesh(self, *, rounds: int = 10, substeps: int = 3):
        """B2 (METHOD.md 5.3): smooth the mesh ``substeps`` Laplacian steps, project the smoothed points
        onto their closest bones and reproject the attachments towards them (visibility from the original
        vertex); repeat while the gap fraction falls, at most ``rounds`` times. Returns the best binding as
        :meth:`host` gives it."""
        nobody = wp.zeros(self.vertex_count, dtype=wp.int32, device=self.device)
        steps = self.laplacian_steps(nobody)
        edges = EdgeMeasure(self.visibility.points, self.topology.edges, self.device_bones, self.device)
        wp.copy(self._smoothed, self.visibility.points)
        best, best_gaps = self.host(), edges.gap_fraction(self.current)
        for _ in range(rounds):
            smoothed = self.relax(steps, substeps)
            if smoothed is not self._smoothed:
                wp.copy(self._smoothed, smoothed)
            bone_s, t_s, _ = project_closest(to_host(self._smoothed, np.float64), self.bones.bone_head, self.bones.bone_tail,
                                             self.bones.bone_candidate, tie_tolerance=self.tolerance, device=self.device)
            target = self.bones.attachment_points(bone_s, t_s)
            self.reproject(to_device(target, wp.vec3, self.device), nobody)
            gaps = edges.gap_fraction(self.current)
            if gaps >= best_gaps:
                break
            best, best_gaps = self.host(), gaps
        return best

    def reproject(self, target: wp.array, pinned: wp.array, switch_bones: bool = True) -> None:
        """B1's reprojection (``reproject_attachments_kernel``): each unpinned vertex moves its attachment
        to the point of the candidate set C nearest to its ``target`` ((vertex_count,) vec3 on the device)
        that adds no adjacency violation and sees the vertex; with ``switch_bones`` False only its own bone
        is tried. ``pinned``: (vertex_count,) int32 on the device."""
        launch_range(
            reproject_attachments_kernel, self.vertex_count,
            inputs=[self.visibility.surface, self.visibility.points, target, pinned, self.mesh, self.device_bones,
                    int(switch_bones), VISIBILITY_EPSILON, self.current],
            outputs=[self._next, self._moved], device=self.device,
        )
        self._swap()

    def confident(self) -> np.ndarray:
        """B1's pinned vertices: visible, and the runner-up visible bone scoring clearly worse (METHOD.md's
        "1.5x farther", :data:`PIN_MARGIN`). METHOD.md also unpins t outside [0.1, 0.9]; measured
        (docs/BINDING.md), that only lets unambiguous caps and bone ends drift, so it is not done."""
        return (to_host(self.vertex_visible) == 1) & (to_host(self.vertex_margin) >= PIN_MARGIN)
