"""Issue 9 (c), research: post-deformation seam blends, measured against the issue's three criteria.

None of these is part of warpdeform; docs/BINDING.md ("Fifth session") says why. Each runs after the
default attachment deformation, uses no limb labels, and finds *seams*: mesh edges between two different
bones that a probe pose (every non-root joint turned 60 degrees about x, y and z, both signs) stretches
past ``--threshold``. Variants:

- ``nearest-zone``: each vertex of a joint zone near a seam is pulled towards the rigid continuation
  v'_k + R_k (x_i - x_k) of its nearest seam vertex k across the seam, by a weight that falls off over the
  influence length of the joint whose probe opened the seam most;
- ``nearest-both``: the same on both sides of the seam (half each where both are in zones), over the
  probe's jump instead;
- ``lbs-diffused``: near seams, the deformation blends into linear blend skinning whose per-vertex joint
  weights are the bound bones' driving joints diffused 20 steps over the mesh, faded out over 0.3 units;
- ``harmonic``: per joint, the jump of each seam its probe opens (shared among the joints that open it by
  their rotation this frame) is spread harmonically (uniform Laplacian, SciPy's sparse LU) over that
  joint's smoothing zone, zero at the zone's edge;
- ``harmonic-wide``: the same with the zone widened by the probe's jump around the seam;
- ``gradient``: a gradient-domain correction (no probe). Every edge between two bones is a seam whose
  target vector is its rest vector turned by the mean of its two vertices' rotations; the vertices in
  the smoothing zones of the joints that turn this frame are solved so that every edge keeps the
  deformed vector it has (seam edges: the target) in least squares (edge weights 1 / rest length), the
  rest of the mesh held where the deformation put it. One sparse factorisation per set of turning joints.
- ``gradient-all``: the same with every joint's zone free, one factorisation (rejected: the correction
  spreads through still zones into still limbs);
- ``relax``: what landed, ``warpdeform.deform.SeamRelaxation``: each joint's zone solved alone, its
  neighbours held, the seams between two zones shared by the joints' turning angles and ramped in over
  the first 10 degrees of a joint's turn; one factorisation for every pose.

Prints, per body and pose, the worst edge stretch before and after and the counts of limb_motion (other
limbs' vertices moving, moved limb's vertices left behind, beyond 1e-3 of the height).

    python bench/seam_blends.py [--seeds 0,1,4] [--spacing 0.05] [--variants nearest-zone,...]
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components, dijkstra

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from binding_bodies import POSES
from common import machine

from warpdeform.binding import bind, mesh_edges
from warpdeform.deform import AttachmentDeformer, SeamRelaxation
from warpdeform.device import init_warp
from warpdeform.quality import limb_motion, limb_pose, smoothing_zone_mask
from warpdeform.rigs import random_body

VARIANTS = ("nearest-zone", "nearest-both", "lbs-diffused", "harmonic", "harmonic-wide", "gradient", "gradient-all", "relax")
PROBE_ANGLE = np.radians(60.0)


def quat_matrices(q: np.ndarray) -> np.ndarray:
    """(n, 4) x, y, z, w unit quaternions as (n, 3, 3) rotation matrices (column vectors)."""
    x, y, z, w = q.T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], 1)


def graph(points, edges, weights=None):
    n = len(points)
    w = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1) if weights is None else weights
    return sp.coo_matrix((np.r_[w, w], (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
                         shape=(n, n)).tocsr()


class Probe:
    """Per edge and probed joint: the worst stretch and the largest length gain over the probe poses."""

    def __init__(self, rig, binding, edges):
        skeleton = rig.skeleton()
        rest = np.asarray(rig.points, np.float64)
        rest_length = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
        poses, pose_joint = [], []
        for j in range(skeleton.joint_count):
            if skeleton.joint_parent[j] < 0:
                continue
            for axis in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
                for sign in (1.0, -1.0):
                    poses.append(limb_pose(skeleton, {j: (axis, sign * PROBE_ANGLE)}))
                    pose_joint.append(j)
        self.joints = np.unique(pose_joint)
        self.stretch = np.ones((len(edges), len(self.joints)))
        self.jump = np.zeros((len(edges), len(self.joints)))
        deformer = AttachmentDeformer(skeleton, binding, device="cpu", frames=64)
        for first in range(0, len(poses), 64):
            block = np.array(poses[first:first + 64])
            deformer.reset_history()
            deformer.deform_block(block)
            posed = deformer.download_block(len(block)).astype(np.float64)
            for k in range(len(block)):
                length = np.linalg.norm(posed[k][edges[:, 0]] - posed[k][edges[:, 1]], axis=1)
                c = np.searchsorted(self.joints, pose_joint[first + k])
                self.stretch[:, c] = np.maximum(self.stretch[:, c], length / rest_length)
                self.jump[:, c] = np.maximum(self.jump[:, c], length - rest_length)
        same = binding.vertex_bone[edges[:, 0]] == binding.vertex_bone[edges[:, 1]]
        self.stretch[same], self.jump[same] = 1.0, 0.0


def rigid_continuation(posed, rotation, rest, i, k):
    """Where vertex k's own rigid motion would put vertex i: v'_k + R_k (x_i - x_k)."""
    return posed[k] + np.einsum("nij,nj->ni", rotation[k], rest[i] - rest[k])


def nearest_blend(rig, binding, edges, probe, influence, threshold, both_sides):
    rest = np.asarray(rig.points, np.float64)
    n = len(rest)
    worst = probe.stretch.max(axis=1)
    seam = worst > threshold
    joint = probe.joints[np.argmax(probe.stretch, axis=1)]
    jump = probe.jump.max(axis=1)
    if both_sides:
        flexible = np.ones(n, bool)
    else:
        flexible = smoothing_zone_mask(replace(binding, joint_influence=influence), np.arange(len(influence)))
    sources, partners, seam_weight, width = [], [], [], []
    for e in np.nonzero(seam)[0]:
        i, k = edges[e]
        for a, b in ((i, k), (k, i)):
            if flexible[a]:
                sources.append(a)
                partners.append(b)
                seam_weight.append(0.5 if flexible[b] else 1.0)
                width.append(jump[e] if both_sides else influence[joint[e]])
    if not sources:
        return lambda posed, rotation, pose: posed
    sources, partners, seam_weight, width = map(np.asarray, (sources, partners, seam_weight, width))
    keep = ~seam & flexible[edges[:, 0]] & flexible[edges[:, 1]]
    unique, first = np.unique(sources, return_index=True)
    distance, _, nearest = dijkstra(graph(rest, edges[keep]), directed=False, indices=unique, min_only=True,
                                    return_predecessors=True, limit=width.max())
    vertex = np.nonzero(np.isfinite(distance))[0]
    row = first[np.searchsorted(unique, nearest[vertex])]
    x = np.clip(distance[vertex] / width[row], 0.0, 1.0)
    weight = seam_weight[row] * (1.0 - x * x * (3.0 - 2.0 * x))
    partner = partners[row]

    def apply(posed, rotation, pose):
        out = posed.copy()
        target = rigid_continuation(posed, rotation, rest, vertex, partner)
        out[vertex] = (1.0 - weight[:, None]) * posed[vertex] + weight[:, None] * target
        return out
    return apply


def diffused_lbs_blend(rig, binding, edges, probe, threshold, steps=20, fade=0.3):
    rest = np.asarray(rig.points, np.float64)
    n = len(rest)
    skeleton = rig.skeleton()
    adjacency = graph(rest, edges, np.ones(len(edges)))
    walk = sp.diags(1.0 / np.maximum(np.asarray(adjacency.sum(axis=1)).ravel(), 1.0)) @ adjacency
    driving = binding.bones.bone_joint[binding.vertex_bone]
    joints = np.unique(driving)
    weight = np.zeros((n, len(joints)))
    weight[np.arange(n), np.searchsorted(joints, driving)] = 1.0
    for _ in range(steps):
        weight = 0.5 * weight + 0.5 * (walk @ weight)
    seam_vertices = np.unique(edges[probe.stretch.max(axis=1) > threshold].ravel())
    distance = dijkstra(graph(rest, edges), directed=False, indices=seam_vertices, min_only=True)
    x = np.clip(distance / fade, 0.0, 1.0)
    gamma = (1.0 - x * x * (3.0 - 2.0 * x))[:, None]
    homogeneous = np.concatenate([rest, np.ones((n, 1))], axis=1)

    def apply(posed, rotation, pose):
        skinning = np.einsum("jab,jbc->jac", np.linalg.inv(skeleton.joint_bind), pose)[joints]
        lbs = np.einsum("nj,njc->nc", weight, np.einsum("na,jac->njc", homogeneous, skinning))[:, :3]
        return (1.0 - gamma) * posed + gamma * lbs
    return apply


def joint_angles(skeleton, pose) -> np.ndarray:
    """Each joint's rotation angle relative to its parent against the bind pose (radians)."""
    angle = np.zeros(skeleton.joint_count)
    for j, p in enumerate(skeleton.joint_parent):
        if p >= 0:
            bind_local = skeleton.joint_bind[j] @ np.linalg.inv(skeleton.joint_bind[p])
            local = pose[j] @ np.linalg.inv(pose[p])
            turn = local[:3, :3] @ bind_local[:3, :3].T
            angle[j] = np.arccos(np.clip((np.trace(turn) - 1.0) / 2.0, -1.0, 1.0))
    return angle


def harmonic_blend(rig, binding, edges, probe, influence, threshold, widen):
    rest = np.asarray(rig.points, np.float64)
    n = len(rest)
    skeleton = rig.skeleton()
    seam = (probe.stretch > threshold).any(axis=1)
    adjacency = graph(rest, edges[~seam], np.ones(int((~seam).sum())))
    laplacian = (sp.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency).tocsr()
    distances = graph(rest, edges)
    with_influence = replace(binding, joint_influence=influence)
    parts = []
    for c, joint in enumerate(probe.joints):
        mine = np.nonzero(seam & (probe.stretch[:, c] > threshold))[0]
        if len(mine) == 0:
            continue
        zone = smoothing_zone_mask(with_influence, [joint])
        ends = edges[mine].ravel()
        if widen:
            starts = np.unique(ends[zone[ends]]) if zone[ends].any() else np.unique(ends)
            zone = zone | np.isfinite(dijkstra(distances, directed=False, indices=starts, min_only=True,
                                               limit=probe.jump[mine, c].max()))
        fixed = np.zeros(n, bool)
        fixed[ends] = True
        fixed &= zone
        if not fixed.any():
            continue
        members = np.nonzero(zone)[0]
        _, component = connected_components(laplacian[members][:, members] != 0, directed=False)
        band = np.zeros(n, bool)
        band[members[np.isin(component, np.unique(component[fixed[members]]))]] = True
        inner, dirichlet = np.nonzero(band & ~fixed)[0], np.nonzero(fixed)[0]
        row_of = {v: r for r, v in enumerate(dirichlet)}
        rows = []
        for e in mine:
            i, k = edges[e]
            if zone[i]:
                rows.append((row_of[i], i, k, 1.0 if not zone[k] else 0.5, e))
            if zone[k]:
                rows.append((row_of[k], k, i, 1.0 if not zone[i] else 0.5, e))
        solve = spla.factorized(laplacian[inner][:, inner].tocsc()) if len(inner) else None
        parts.append((c, joint, dirichlet, inner, np.array(rows, dtype=object), solve, laplacian[inner][:, dirichlet]))

    def apply(posed, rotation, pose):
        out = posed.copy()
        angle = joint_angles(skeleton, pose)
        share = np.maximum(probe.stretch - 1.0, 0.0) * angle[probe.joints][None, :]
        total = share.sum(axis=1)
        for c, _joint, dirichlet, inner, rows, solve, coupling in parts:
            correction = np.zeros((len(dirichlet), 3))
            count = np.zeros(len(dirichlet))
            for r, i, k, w, e in rows:
                count[r] += 1
                if total[e] > 0.0:
                    target = posed[k] + rotation[k] @ (rest[i] - rest[k])
                    correction[r] += w * share[e, c] / total[e] * (target - posed[i])
            correction /= np.maximum(count, 1.0)[:, None]
            out[dirichlet] += correction
            if solve is not None:
                rhs = -(coupling @ correction)
                out[inner] += np.stack([solve(rhs[:, a]) for a in range(3)], axis=1)
        return out
    return apply


def gradient_blend(rig, binding, edges, influence, every_zone=False):
    rest = np.asarray(rig.points, np.float64)
    n = len(rest)
    skeleton = rig.skeleton()
    rest_vector = rest[edges[:, 0]] - rest[edges[:, 1]]
    weight = 1.0 / np.maximum(np.linalg.norm(rest_vector, axis=1), 1e-9)
    seam = binding.vertex_bone[edges[:, 0]] != binding.vertex_bone[edges[:, 1]]
    with_influence = replace(binding, joint_influence=influence)
    zones = {j: smoothing_zone_mask(with_influence, [j]) for j in range(skeleton.joint_count) if skeleton.joint_parent[j] >= 0}
    adjacency = graph(rest, edges, weight)
    laplacian = (sp.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency).tocsr()
    solvers = {}

    def apply(posed, rotation, pose):
        angle = joint_angles(skeleton, pose)
        turning = tuple(j for j in zones if every_zone or angle[j] > 1e-6)
        if turning not in solvers:
            free = np.zeros(n, bool)
            for j in turning:
                free |= zones[j]
            members = np.nonzero(free)[0]
            solvers[turning] = (members, spla.factorized(laplacian[members][:, members].tocsc()) if len(members) else None)
        members, solve = solvers[turning]
        if solve is None:
            return posed
        # Least squares over the free vertices of sum w |x_i - x_j - g_ij|^2 with g the deformed edge
        # (seams: the target) is the deformation plus L_FF^-1 of the seams' mismatches.
        target = np.einsum("nij,nj->ni", 0.5 * (rotation[edges[:, 0]] + rotation[edges[:, 1]]), rest_vector)
        mismatch = np.where(seam[:, None], target - (posed[edges[:, 0]] - posed[edges[:, 1]]), 0.0) * weight[:, None]
        divergence = np.zeros((n, 3))
        np.add.at(divergence, edges[:, 0], mismatch)
        np.add.at(divergence, edges[:, 1], -mismatch)
        out = posed.copy()
        out[members] += np.stack([solve(divergence[members, a]) for a in range(3)], axis=1)
        return out
    return apply



def relax_blend(rig, binding):
    """The landed form (warpdeform.deform.SeamRelaxation, ``bake --seam-relax``) run on a CPU deformer."""
    deformer = AttachmentDeformer(rig.skeleton(), binding, device="cpu")
    relax = SeamRelaxation(deformer, rig.triangles)

    def apply(posed, rotation, pose):
        deformer.deform(pose)
        relax.apply(deformer.points, pose)
        return deformer.download().astype(np.float64)
    return apply

def make_blend(variant, rig, binding, edges, probe, influence):
    """The blend of ``variant`` (one of :data:`VARIANTS`): a function (posed, rotations, pose) -> points."""
    if variant.startswith("nearest"):
        return nearest_blend(rig, binding, edges, probe, influence, 2.0, both_sides=variant == "nearest-both")
    if variant == "relax":
        return relax_blend(rig, binding)
    if variant.startswith("gradient"):
        return gradient_blend(rig, binding, edges, influence, every_zone=variant == "gradient-all")
    if variant == "lbs-diffused":
        return diffused_lbs_blend(rig, binding, edges, probe, 2.0)
    return harmonic_blend(rig, binding, edges, probe, influence, 1.5, widen=variant == "harmonic-wide")


def measure(rig, binding, pose, blend):
    """limb_motion of the default deformation at ``pose``, after ``blend`` (None: as it is)."""
    if blend is None:
        return limb_motion(rig, binding, pose)
    skeleton = rig.skeleton()
    deformer = AttachmentDeformer(skeleton, binding, device="cpu")
    deformer.deform(pose)
    posed = deformer.download().astype(np.float64)
    rotation = quat_matrices(deformer.vertex_rotations().numpy().astype(np.float64))
    return limb_motion(rig, binding, pose, posed=blend(posed, rotation, pose))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,4")
    parser.add_argument("--spacing", type=float, default=0.05)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    args = parser.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        parser.error(f"--variants: unknown {unknown}; choose from {', '.join(VARIANTS)}")
    init_warp()
    print(f"# seam_blends: {machine()}\n")
    print("| seed | variant | " + " | ".join(f"{p}: stretch (other, behind)" for p in POSES) + " |")
    print("| --- | --- |" + " --- |" * len(POSES))
    for seed in (int(s) for s in args.seeds.split(",")):
        rig = random_body(seed, args.spacing)
        skeleton = rig.skeleton()
        binding = bind(rig.points, rig.triangles, skeleton, driving_joints=rig.driving_joints("bone"), device="cpu")
        influence = AttachmentDeformer(skeleton, binding, device="cpu").joint_influence
        edges = mesh_edges(rig.triangles)
        probe = Probe(rig, binding, edges) if any(not v.startswith("gradient") and v != "relax" for v in variants) else None
        poses = {name: limb_pose(skeleton, {rig.joint(leaf): turn for leaf, turn in rotations.items()})
                 for name, rotations in POSES.items()}
        for variant in ["none", *variants]:
            blend = None if variant == "none" else make_blend(variant, rig, binding, edges, probe, influence)
            cells = []
            for pose in poses.values():
                m = measure(rig, binding, pose, blend)
                cells.append(f"{m.worst_stretch:.1f}x ({m.other_moved_count}, {m.left_behind_count})")
            print(f"| {seed} | {variant} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
