"""Seam relaxation: an opt-in post-pass of the attachment deformer that spreads the jump across bone seams
over the turning joints' smoothing zones (issue 9 (c); measured in docs/BINDING.md).

The attachment blend runs along bones, so where two neighbouring vertices hang from different bones (a
*seam*: the thigh beside the pelvis's connector, the clavicle beside the chest) their motions can differ
by far more than their distance, and the edge between them stretches. Each seam edge (i, k) gets a
target, its rest vector d = r_i - r_k (skeleton space) turned by the mean of its two ends' attachment
frames and mapped to mesh space, L (R_i + R_k) d / 2; every other edge keeps its deformed vector. The
vertices of the joints' smoothing zones are moved, in least squares with edge weights 1 / |d|, to meet
those targets; every other vertex stays where the deformer put it:

    minimise  sum over edges  w_ik | (p_i + c_i) - (p_k + c_k) - g_ik |^2   over c of the zone vertices,

whose normal equations are L_ZZ c_Z = div_Z (L the weighted graph Laplacian, div_i the weighted sum of
i's seam mismatches g_ik - (p_i - p_k)).

Each joint's zone is solved alone, its neighbouring zones held: a vertex belongs to the nearer joint
whose zone (as the deformer clamps it, at most half a bone) holds it (:func:`zone_owner`), the Laplacian
keeps only the edges inside one owner's zone (one sparse factorisation at set-up, block-diagonal), and
a vertex's seam mismatches count in proportion to its joint's turning angle this frame
(:func:`joint_turn_angles`), ramped in over the first :data:`TURN_RAMP` and, on a seam between two
zones, shared by the two joints' angles. A still joint's zone therefore stays where the deformer put
it, and the correction grows continuously as a joint starts to turn (no free set switching per
frame). Measured on issue 9's body family, the criteria's counts are unchanged while the worst edge
stretch drops (docs/BINDING.md, "Seam relaxation"). Two alternatives measured worse: all zones solved as
one system lets the correction of a turning joint's seams spread through still zones into still limbs
(thousands of vertices); the unclamped zones (a whole short connector in the hip's zone) move torso
vertices at the connector's far end.

Per frame: the attachment frames of the seam vertices (the deformer's recorded rotation launch), the
divergence per free seam vertex (``gather_seam_divergence_kernel``), a host solve of three right-hand
sides in the zones of the joints that turn (SciPy's sparse LU, one per zone; the only per-frame
download, k x 3 floats), and one upload and launch adding
the correction (``add_vertex_offsets_kernel``).

Limits: the targets turn rest vectors and do not stretch them, so at the seams of a bone that the pose
stretches (sketched stretch, ``squash``) the relaxation pulls towards rest lengths; thickness and bulge
controls are likewise not in the targets. Vertices of a separate shell bound wholly inside one zone have
nothing to be relaxed against and are held.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdeform.arrays import unique_sorted
from warpdeform.binding import bone_influence_fractions, mesh_edges
from warpdeform.deform.attach import AttachmentDeformer
from warpdeform.deform.base import IDENTITY
from warpdeform.device import RangeLaunch, Staging, to_device, to_host, warp_mat44
from warpdeform.errors import InputError
from warpdeform.kernels.deform.seams import add_vertex_offsets_kernel, gather_seam_divergence_kernel
from warpdeform.types import AttachmentBinding, Skeleton

__all__ = ["MIN_EDGE_FRACTION", "TURN_RAMP", "SeamRelaxation", "check_seam_relax", "joint_turn_angles", "zone_owner"]

MIN_EDGE_FRACTION = 1e-2
"""Rest edges shorter than this fraction of the median edge weigh as if they were that long."""

TURN_RAMP = float(np.radians(10.0))
"""A zone is relaxed in proportion to its joint's turning angle up to this angle (radians), fully beyond:
a still joint's zone is held (relaxing it lets the correction of a turning neighbour's seams spread
into still limbs), and the correction grows continuously as a joint starts to turn."""


def check_seam_relax(method: str) -> None:
    """Raise :class:`~warpdeform.errors.InputError` (one line) when ``--seam-relax`` is asked of a method
    other than ``attach``, whose attachment frames it relaxes."""
    if method != "attach":
        raise InputError(f"--seam-relax does nothing with --method {method} (it relaxes attachment deformation)")


def zone_owner(binding: AttachmentBinding, skeleton: Skeleton, influence: np.ndarray) -> np.ndarray:
    """Per vertex, the articulation joint (a joint with a parent) whose smoothing zone holds it, or -1.

    The zones are those the deformer blends over: a vertex on bone b at t is in the zone of b's proximal
    joint when t < rho+_b, of its distal joint when 1 - t < rho-_b
    (:func:`~warpdeform.binding.bone_influence_fractions`: influence over bone length, clamped to
    [0.05, 0.5]); in both, the nearer end owns it (the proximal on a tie).

    Args:
        binding: the binding deformed.
        skeleton: its skeleton.
        influence: influence length per joint, (joint_count,) scene units (the deformer's
            ``joint_influence``).

    Returns:
        (vertex_count,) int64 joint index or -1.
    """
    bones = binding.bones
    t = binding.vertex_t.astype(np.float64)
    rho_plus, rho_minus = bone_influence_fractions(bones, np.asarray(influence, np.float64))
    bone = binding.vertex_bone
    owner = np.full(len(t), -1, np.int64)
    best = np.full(len(t), np.inf)
    for end, distance, fraction in ((bones.bone_joint[bone], t, rho_plus[bone]),
                                    (bones.bone_child[bone], 1.0 - t, rho_minus[bone])):
        end = end.astype(np.int64)
        articulation = (end >= 0) & (skeleton.joint_parent[np.maximum(end, 0)] >= 0)
        inside = articulation & (distance < fraction) & (distance < best)
        owner[inside] = end[inside]
        best[inside] = distance[inside]
    return owner


def joint_turn_angles(skeleton: Skeleton, joint_skel: np.ndarray) -> np.ndarray:
    """Each joint's rotation relative to its parent, against the bind pose, in radians ((joint_count,)
    float64; 0 for roots). ``joint_skel``: (joint_count, 4, 4) row-vector joint-to-skeleton transforms.
    Scale is divided out of each local matrix's rows (exact for uniform scale)."""
    joint_skel = np.asarray(joint_skel, np.float64)
    parent = np.asarray(skeleton.joint_parent)
    child = np.nonzero(parent >= 0)[0]
    angle = np.zeros(skeleton.joint_count)
    if len(child) == 0:
        return angle
    bind = np.asarray(skeleton.joint_bind, np.float64)
    local = joint_skel[child] @ np.linalg.inv(joint_skel[parent[child]])
    bind_local = bind[child] @ np.linalg.inv(bind[parent[child]])

    def rotation(m):
        r = m[:, :3, :3]
        return r / np.maximum(np.linalg.norm(r, axis=2, keepdims=True), 1e-12)

    turn = rotation(local) @ np.swapaxes(rotation(bind_local), 1, 2)
    angle[child] = np.arccos(np.clip((np.trace(turn, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    return angle


class SeamRelaxation:
    """The seam relaxation of one mesh's :class:`AttachmentDeformer`, applied to its output every frame.

    Built once (set-up: the seam edges, the zone owners and one sparse LU per zone of the zones'
    Laplacian; the device lists and the recorded launches). :meth:`apply` relaxes the deformer's output in place.

    Args:
        deformer: a one-mesh attachment deformer.
        triangles: the mesh's triangles, (triangle_count, 3) int (polygons triangulated as the geometry
            does; only their edges are used).
    """

    def __init__(self, deformer: AttachmentDeformer, triangles: np.ndarray):
        # SciPy costs ~0.2 s of every command's start: imported here, where it is needed (tests/test_packaging.py).
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla
        from scipy.sparse.csgraph import connected_components

        if not isinstance(deformer, AttachmentDeformer) or deformer.mesh_count != 1:
            raise TypeError("seam relaxation needs a one-mesh attachment deformer")
        self.deformer = deformer
        device = deformer.device
        binding, skeleton = deformer.binding, deformer.skeleton
        n = deformer.vertex_count
        edges = mesh_edges(triangles)
        if len(edges) and edges.max() >= n:
            raise ValueError(f"triangles name vertex {int(edges.max())} of a {n}-point mesh")
        rest = binding.rest_points()
        a, b = edges[:, 0], edges[:, 1]
        length = np.linalg.norm(rest[a] - rest[b], axis=1)
        # Degenerate (zero-length) edges would weigh 1 / 0: they count as MIN_EDGE_FRACTION of the median
        # edge, which keeps the blocks' condition near the mesh's own.
        floor = MIN_EDGE_FRACTION * (float(np.median(length)) if len(length) else 1.0)
        weight = 1.0 / np.maximum(length, max(floor, 1e-12))
        owner = zone_owner(binding, skeleton, deformer.joint_influence)
        is_seam = binding.vertex_bone[a] != binding.vertex_bone[b]
        degree = np.bincount(a, weight, n) + np.bincount(b, weight, n)
        within = (owner[a] >= 0) & (owner[a] == owner[b])
        if is_seam.any() and (owner >= 0).any():
            # A zone's block is singular where a connected part of it has no edge leaving it (a separate
            # shell bound wholly inside one zone): such parts have nothing to be relaxed against and are held.
            parts = sp.coo_matrix((np.ones(int(within.sum())), (a[within], b[within])), shape=(n, n))
            _, part = connected_components(parts, directed=False)
            leaving = np.bincount(part[a[~within]], minlength=n) + np.bincount(part[b[~within]], minlength=n)
            owner = np.where(leaving[part] > 0, owner, -1)
            within = (owner[a] >= 0) & (owner[a] == owner[b])
        self.vertex_owner = owner
        """Per vertex, the joint whose zone it is solved in, or -1 (never moved), (vertex_count,) int64."""
        members = self.zone_vertices = np.nonzero(owner >= 0)[0]
        """The vertices the relaxation may move, (m,) int64."""
        self.seam_edges = edges[is_seam]
        """Edges between two bones, (seam_count, 2) int64."""
        self._skeleton = skeleton
        self._transform: np.ndarray | None = None
        self.active = bool(np.any(owner[self.seam_edges] >= 0))
        """False where there is nothing to relax (no seam edge touches a zone): :meth:`apply` returns at once."""
        if not self.active:
            return
        row = np.full(n, -1, np.int64)
        row[members] = np.arange(len(members))
        m = len(members)
        laplacian = sp.coo_matrix(
            (np.r_[degree[members], -weight[within], -weight[within]],
             (np.r_[np.arange(m), row[a[within]], row[b[within]]], np.r_[np.arange(m), row[b[within]], row[a[within]]])),
            shape=(m, m)).tocsc()
        # One LU per joint's zone (the matrix is block-diagonal by owner): a frame solves only the zones
        # of joints that turn, whose right-hand sides are the only non-zero ones.
        member_owner = owner[members]
        self._blocks = []
        for joint in np.unique(member_owner):
            rows = np.nonzero(member_owner == joint)[0]
            # The blocks are symmetric positive definite: SuperLU's symmetric mode (minimum degree on
            # A + A^T, diagonal pivots) fills 35 % less than its default and solves 26 % faster
            # (bench/RESULTS.md, "Seam relaxation").
            self._blocks.append((int(joint), rows, spla.splu(laplacian[rows][:, rows].tocsc(), permc_spec="MMD_AT_PLUS_A",
                                                             diag_pivot_thresh=0.0, options={"SymmetricMode": True})))
        self._row = row

        # CSR over the free seam vertices of their incident seam edges (both directions).
        seam = self.seam_edges
        seam_weight = weight[is_seam]
        start_v = np.r_[seam[:, 0], seam[:, 1]]
        other_v = np.r_[seam[:, 1], seam[:, 0]]
        edge_w = np.r_[seam_weight, seam_weight]
        keep = owner[start_v] >= 0
        start_v, other_v, edge_w = start_v[keep], other_v[keep], edge_w[keep]
        order = np.lexsort((other_v, start_v))
        start_v, other_v, edge_w = start_v[order], other_v[order], edge_w[order]
        seam_vertex, counts = np.unique(start_v, return_counts=True)
        self.seam_vertices = seam_vertex
        """Zone vertices with a seam edge: the rows of the divergence, (k,) int64."""
        # A seam edge between two zones gives each end its owner's share of the turning: the share of
        # the row's vertex is stored per entry as (own joint, other joint) and evaluated per frame.
        self._entry_joints = (owner[start_v], owner[other_v])
        self._entry_weight = edge_w
        frame_vertices = unique_sorted(np.r_[seam_vertex, other_v]).astype(np.int32)
        self._frame_ids = to_device(frame_vertices, wp.int32, device)
        self._rotations_command = deformer.vertex_rotation_command(self._frame_ids)
        rotations = deformer._rotation_array()
        self._weight = Staging(len(edge_w), float, device)
        self._divergence = wp.zeros(len(seam_vertex), dtype=wp.vec3, device=device)
        self._correction = Staging(m, wp.vec3, device)
        self._buffers = [
            to_device(seam_vertex.astype(np.int32), wp.int32, device),
            to_device(np.r_[0, np.cumsum(counts)].astype(np.int32), wp.int32, device),
            to_device(other_v.astype(np.int32), wp.int32, device),
            to_device(rest, wp.vec3, device),
            to_device(members.astype(np.int32), wp.int32, device),
        ]
        seam_ids, seam_start, seam_other, rest_points, member_ids = self._buffers
        self._gather = RangeLaunch(
            gather_seam_divergence_kernel, len(seam_vertex),
            inputs=[seam_ids, seam_start, seam_other, self._weight.array, rest_points, rotations, deformer.points,
                    warp_mat44(IDENTITY)],
            outputs=[self._divergence], device=device)
        self._add = RangeLaunch(add_vertex_offsets_kernel, m, inputs=[member_ids, self._correction.array],
                                outputs=[deformer.points], device=device)

    def entry_weights(self, joint_skel: np.ndarray) -> np.ndarray:
        """Each divergence entry's weight at a pose, (entries,) float64: w_ik times the row vertex's share
        of the edge, ramp(theta_own) (1 within a zone or against a vertex outside every zone; across two
        zones, theta_own / (theta_own + theta_other)), where theta is a joint's turning angle
        (:func:`joint_turn_angles`) and ramp(theta) = min(1, theta / :data:`TURN_RAMP`)."""
        return self._weights_at(joint_turn_angles(self._skeleton, joint_skel))

    def _weights_at(self, angle: np.ndarray) -> np.ndarray:
        own, other = self._entry_joints
        across = (other >= 0) & (other != own)
        turn_own = angle[own]
        turn_other = np.where(other >= 0, angle[np.maximum(other, 0)], 0.0)
        total = turn_own + turn_other
        share = np.where(across, turn_own / np.where(total > 0.0, total, 1.0), 1.0)
        return self._entry_weight * np.minimum(turn_own / TURN_RAMP, 1.0) * share

    def apply(self, points: wp.array, joint_skel: np.ndarray, skel_to_mesh: np.ndarray | None = None) -> wp.array:
        """Relax the deformer's output of this frame in place.

        Args:
            points: ``deformer.points`` after its ``deform`` of this frame, (vertex_count,) wp.vec3, mesh space.
            joint_skel: that frame's joint-to-skeleton transforms, (joint_count, 4, 4) row-vector.
            skel_to_mesh: the transform that frame was deformed with, (4, 4) row-vector; None = identity.

        Returns:
            ``points``.
        """
        if points.ptr != self.deformer.points.ptr:
            raise ValueError("SeamRelaxation.apply relaxes the deformer's own output array")
        if not self.active:
            return points
        matrix = IDENTITY if skel_to_mesh is None else np.asarray(skel_to_mesh, np.float64)
        if self._transform is None or not np.array_equal(matrix, self._transform):
            self._transform = np.array(matrix)
            self._gather.set_param("output_transform", warp_mat44(matrix))
        turn = joint_turn_angles(self._skeleton, joint_skel)
        if not any(turn[joint] > 0.0 for joint, _, _ in self._blocks):
            return points  # no zone's joint turns: every correction is zero
        self._weight.upload(self._weights_at(turn).astype(np.float32))
        self._rotations_command.launch()
        self._gather.launch()
        divergence = to_host(self._divergence, np.float64)
        rhs = np.zeros((len(self.zone_vertices), 3))
        rhs[self._row[self.seam_vertices]] = divergence
        correction = np.zeros_like(rhs)
        for joint, rows, factor in self._blocks:
            if turn[joint] > 0.0:
                correction[rows] = factor.solve(rhs[rows])
        self._correction.upload(correction.astype(np.float32))
        self._add.launch()
        return points
