"""Deformation quality metrics (METHOD.md section 7), per joint zone and per mesh.

A *joint zone* holds the vertices attached to the bones next to a joint whose rest attachment lies
within 1.5 L_j + 0.5 r_j of it (L_j influence length, r_j local limb radius). The per-vertex and
per-triangle work runs as Warp kernels (``kernels/metrics.py``); this module arranges inputs and
reduces results.

Conventions: points in skeleton space; the convex side of a bent joint is where a posed vertex lies on
the outside of the bend, (v' - x'_j) . normalize(u_P - u_C) > 0, with u_P and u_C the posed parent
and child bone directions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpdeform.binding import default_influence, distal_partners, joint_parent_bones, joint_radius
from warpdeform.device import resolve_device, to_device, to_host
from warpdeform.kernels.quality.metrics import (
    cast_rays_kernel,
    dihedral_angle_kernel,
    distance_to_bone_axis_kernel,
    distance_to_segments_kernel,
    find_intersecting_triangles_kernel,
    triangle_signed_volume_kernel,
)
from warpdeform.rig import pose_bones
from warpdeform.types import AttachmentBinding, Skeleton

__all__ = [
    "JointZone",
    "ZoneMetrics",
    "cast_rays",
    "dihedral_angles",
    "distance_to_bone_axis",
    "distance_to_segments",
    "interior_edges",
    "joint_zones",
    "measure_pose",
    "self_intersections",
    "signed_volume",
    "smoothing_zone_mask",
    "triangle_volumes",
    "turning_angles",
]


# -- primitives --------------------------------------------------------------------------------------


def distance_to_segments(points, heads, tails, *, device="cpu") -> np.ndarray:
    """Distance of each point (n, 3) to the union of segments heads[k] -> tails[k]; (n,) float."""
    device = resolve_device(device)
    out = wp.empty(len(points), dtype=float, device=device)
    wp.launch(distance_to_segments_kernel, dim=len(points),
              inputs=[to_device(points, wp.vec3, device), to_device(heads, wp.vec3, device), to_device(tails, wp.vec3, device)],
              outputs=[out], device=device)
    return to_host(out, np.float64)


def distance_to_bone_axis(points, vertex_bone, heads, tails, *, device="cpu") -> np.ndarray:
    """Distance of each point to the infinite line of its own bone; (n,) float."""
    device = resolve_device(device)
    out = wp.empty(len(points), dtype=float, device=device)
    wp.launch(distance_to_bone_axis_kernel, dim=len(points),
              inputs=[to_device(points, wp.vec3, device), to_device(vertex_bone, wp.int32, device),
                      to_device(heads, wp.vec3, device), to_device(tails, wp.vec3, device)],
              outputs=[out], device=device)
    return to_host(out, np.float64)


def triangle_volumes(points, triangles, reference=None, *, device="cpu") -> np.ndarray:
    """Signed tetrahedron volume (reference, a, b, c) per triangle; reference (m, 3) or None (origin)."""
    device = resolve_device(device)
    if reference is None:
        reference = np.zeros((len(triangles), 3))
    out = wp.empty(len(triangles), dtype=float, device=device)
    wp.launch(triangle_signed_volume_kernel, dim=len(triangles),
              inputs=[to_device(points, wp.vec3, device), to_device(np.asarray(triangles, np.int32), wp.vec3i, device),
                      to_device(reference, wp.vec3, device)],
              outputs=[out], device=device)
    return to_host(out, np.float64)


def signed_volume(points, triangles, *, device="cpu") -> float:
    """Enclosed volume of a closed, consistently oriented triangle mesh (divergence theorem)."""
    return float(np.sum(triangle_volumes(points, triangles, device=device)))


def self_intersections(points, triangles, *, device="cpu", max_pairs: int = 1_000_000) -> np.ndarray:
    """Pairs (i, j), i < j, of non-adjacent triangles that intersect; (k, 2) int, sorted."""
    device = resolve_device(device)
    points_wp = to_device(points, wp.vec3, device)
    tris = np.asarray(triangles, np.int32)
    mesh = wp.Mesh(points=points_wp, indices=to_device(tris.ravel(), wp.int32, device))
    count = wp.zeros(1, dtype=wp.int32, device=device)
    pairs = wp.empty(max_pairs, dtype=wp.vec2i, device=device)
    wp.launch(find_intersecting_triangles_kernel, dim=len(tris),
              inputs=[mesh.id, points_wp, to_device(tris, wp.vec3i, device), max_pairs], outputs=[count, pairs],
              device=device)
    found = int(to_host(count)[0])
    if found > max_pairs:
        raise RuntimeError(f"more than {max_pairs} intersecting triangle pairs")
    result = to_host(pairs)[:found].astype(np.int64)
    return result[np.lexsort((result[:, 1], result[:, 0]))] if found else np.zeros((0, 2), np.int64)


def interior_edges(triangles) -> tuple[np.ndarray, np.ndarray]:
    """Edges shared by exactly two triangles: (edges (k, 2) vertex ids, faces (k, 2) triangle ids)."""
    tris = np.asarray(triangles, np.int64)
    edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    faces = np.tile(np.arange(len(tris)), 3)
    key = np.sort(edges, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, faces = key[order], faces[order]
    same = np.all(key[1:] == key[:-1], axis=1)
    first = np.flatnonzero(same)
    # keep only edges that occur exactly twice
    twice = first[(np.r_[first[1:], -10] != first + 1) & (np.r_[-10, first[:-1]] != first - 1)]
    return key[twice], np.stack([faces[twice], faces[twice + 1]], axis=1)


def dihedral_angles(points, triangles, edge_faces, *, device="cpu") -> np.ndarray:
    """Angle between the face normals across each edge of ``edge_faces`` (k, 2), in degrees."""
    device = resolve_device(device)
    out = wp.empty(len(edge_faces), dtype=float, device=device)
    wp.launch(dihedral_angle_kernel, dim=len(edge_faces),
              inputs=[to_device(points, wp.vec3, device), to_device(np.asarray(triangles, np.int32), wp.vec3i, device),
                      to_device(np.asarray(edge_faces, np.int32), wp.vec2i, device)],
              outputs=[out], device=device)
    return np.degrees(to_host(out, np.float64))


def turning_angles(polyline) -> np.ndarray:
    """Turning angle (degrees) at each interior vertex of a polyline (k, 3): 0 where it runs straight."""
    e = np.diff(np.asarray(polyline, np.float64), axis=0)
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", e[:-1], e[1:]), -1.0, 1.0)))


def cast_rays(points, triangles, origins, directions, *, device="cpu", max_distance: float = 1e6) -> np.ndarray:
    """Distance to the first surface hit along each ray (-1: no hit)."""
    device = resolve_device(device)
    mesh = wp.Mesh(points=to_device(points, wp.vec3, device),
                   indices=to_device(np.asarray(triangles, np.int32).ravel(), wp.int32, device))
    out = wp.empty(len(origins), dtype=float, device=device)
    wp.launch(cast_rays_kernel, dim=len(origins),
              inputs=[mesh.id, to_device(origins, wp.vec3, device), to_device(directions, wp.vec3, device), float(max_distance)],
              outputs=[out], device=device)
    return to_host(out, np.float64)


# -- zones ---------------------------------------------------------------------------------------------


@dataclass
class JointZone:
    """The region of a mesh a joint's deformation acts on (METHOD.md 7)."""

    joint: int
    radius: float
    """Local limb radius r_j (scene units)."""
    influence: float
    """Influence length L_j (scene units)."""
    vertices: np.ndarray
    """Indices of the zone's vertices."""
    triangles: np.ndarray
    """Indices of the triangles whose three vertices are all in the zone."""
    parent_bone: int
    """The bone ending at the joint."""


def smoothing_zone_mask(binding: AttachmentBinding, joints) -> np.ndarray:
    """(vertex_count,) bool: vertices within the influence length of any of ``joints`` along a bone that
    starts or ends there (the joints' smoothing zones, before the kernel's clamp to half a bone: a
    superset, so "outside" is conservative for leak measurements)."""
    bones = binding.bones
    t = binding.vertex_t.astype(np.float64)
    length = bones.bone_length[binding.vertex_bone]
    zone = np.zeros(len(t), bool)
    for j in joints:
        influence = binding.joint_influence[j]
        outgoing = bones.bone_joint[binding.vertex_bone] == j
        incoming = bones.bone_child[binding.vertex_bone] == j
        zone |= (outgoing & (t * length < influence)) | (incoming & ((1 - t) * length < influence))
    return zone


def joint_zones(binding: AttachmentBinding, skeleton: Skeleton, triangles, *, influence=None) -> list[JointZone]:
    """Zones of every joint that has a parent bone (an articulation), in joint order."""
    bones = binding.bones
    influence = default_influence(binding, skeleton) if influence is None else np.asarray(influence, float)
    radius = joint_radius(binding, skeleton)
    parent_bone = joint_parent_bones(bones, skeleton)
    attach = bones.bone_head[binding.vertex_bone] + binding.vertex_t[:, None].astype(np.float64) * (
        bones.bone_tail[binding.vertex_bone] - bones.bone_head[binding.vertex_bone])
    tris = np.asarray(triangles, np.int64)
    zones = []
    for j in range(skeleton.joint_count):
        if parent_bone[j] < 0:
            continue
        adjacent = np.zeros(bones.bone_count, bool)
        adjacent[parent_bone[j]] = True
        adjacent[bones.bone_joint == j] = True
        r = radius[j] if radius[j] > 0 else influence[j] / 1.5
        reach = 1.5 * influence[j] + 0.5 * r
        inside = adjacent[binding.vertex_bone] & (np.linalg.norm(attach - skeleton.joint_position[j], axis=1) <= reach)
        zones.append(JointZone(
            joint=j, radius=float(r), influence=float(influence[j]), vertices=np.flatnonzero(inside),
            triangles=np.flatnonzero(inside[tris].all(axis=1)), parent_bone=int(parent_bone[j]),
        ))
    return zones


# -- one pose ------------------------------------------------------------------------------------------


@dataclass
class ZoneMetrics:
    """Metrics of one joint zone at one pose (NaN where a metric does not apply, e.g. a straight joint)."""

    joint: int
    volume_change: float
    """(V' - V0) / (2 pi r^3) of the zone band, measured about the joint (the issue's normalisation)."""
    volume_change_blend: float
    """(V' - V0) / (pi r^2 2L), METHOD.md's normalisation by the blend zone."""
    bulge: float
    """max over zone vertices of d'/d - 1, d the distance to the (rest, posed) skeleton."""
    dip: float
    """min over zone vertices of d'/d - 1."""
    convex_bulge: float
    """max of d'/d - 1 over the zone's convex-side vertices (NaN for a straight joint)."""
    min_radius_ratio: float
    """min over zone vertices of (distance to own posed bone axis / rest distance): the candy wrapper."""
    convex_crease: float
    """max dihedral angle (degrees) of zone edges on the convex side: the tip."""
    concave_crease: float
    """max dihedral angle (degrees) of zone edges on the concave side: the inner crease."""
    thickness_inner: float
    """Ray distance from the posed joint to the surface along the inner bisector, / r (LBS: cos(theta/2))."""
    thickness_outer: float
    """Along the outer bisector, / r."""
    thickness_axis: float
    """Along the bend axis, / r."""
    same_side_pairs: int
    """Intersecting triangle pairs in the zone whose six vertices hang from one bone: folds."""
    cross_joint_pairs: int
    """Other intersecting pairs in the zone: contact between the limbs meeting at the joint."""


@dataclass
class PoseMetrics:
    zones: list[ZoneMetrics] = field(default_factory=list)
    volume_change: float = 0.0
    """Whole mesh V'/V0 - 1 (meaningful for closed meshes)."""
    same_side_pairs: int = 0
    cross_joint_pairs: int = 0
    rigidity: float = 0.0
    """Max distance of out-of-zone vertices from their bone's rigid motion (scene units)."""


def measure_pose(
    rest_points,
    posed_points,
    triangles,
    skeleton: Skeleton,
    binding: AttachmentBinding,
    joint_skel,
    zones: list[JointZone],
    *,
    rigid_points=None,
    rest_pairs=None,
    device="cpu",
) -> PoseMetrics:
    """All metrics of one posed mesh (points in skeleton space) against its rest shape.

    ``rest_pairs``: triangle pairs that already intersect at rest (:func:`self_intersections` of the rest
    shape); they are not counted, so layered or self-touching assets report what the pose adds.
    """
    rest = np.asarray(rest_points, np.float64)
    posed = np.asarray(posed_points, np.float64)
    tris = np.asarray(triangles, np.int64)
    bones = binding.bones
    pose = pose_bones(bones, skeleton, joint_skel)
    segment = bones.bone_length > 0
    d_rest = distance_to_segments(rest, bones.bone_head[segment], bones.bone_tail[segment], device=device)
    d_posed = distance_to_segments(posed, pose.bone_head[segment], pose.bone_tail[segment], device=device)
    ratio = d_posed / np.maximum(d_rest, 1e-12)
    axis_rest = distance_to_bone_axis(rest, binding.vertex_bone, bones.bone_head, bones.bone_tail, device=device)
    axis_posed = distance_to_bone_axis(posed, binding.vertex_bone, pose.bone_head, pose.bone_tail, device=device)
    pairs = self_intersections(posed, tris, device=device)
    if rest_pairs is not None and len(rest_pairs) and len(pairs):
        known = {(int(a), int(b)) for a, b in rest_pairs}
        pairs = pairs[[(int(a), int(b)) not in known for a, b in pairs]].reshape(-1, 2)
    tri_bone = binding.vertex_bone[tris]
    one_bone = np.all(tri_bone == tri_bone[:, :1], axis=1)
    same = one_bone[pairs[:, 0]] & one_bone[pairs[:, 1]] & (tri_bone[pairs[:, 0], 0] == tri_bone[pairs[:, 1], 0])
    _, edge_faces = interior_edges(tris)
    angle_rest = dihedral_angles(rest, tris, edge_faces, device=device)
    angle_posed = dihedral_angles(posed, tris, edge_faces, device=device)
    partner = distal_partners(binding, skeleton)
    result = PoseMetrics(
        volume_change=signed_volume(posed, tris, device=device) / signed_volume(rest, tris, device=device) - 1.0,
        same_side_pairs=int(same.sum()),
        cross_joint_pairs=int((~same).sum()),
    )
    in_any_zone = np.zeros(len(rest), bool)
    probes = []  # (origin, direction) per zone: inner bisector, outer bisector, bend axis
    for zone in zones:
        j = zone.joint
        in_any_zone[zone.vertices] = True
        tri = tris[zone.triangles]
        ref_rest = np.repeat(skeleton.joint_position[j][None], len(tri), axis=0)
        ref_posed = np.repeat(joint_skel[j, 3, :3][None], len(tri), axis=0)
        v0 = triangle_volumes(rest, tri, ref_rest, device=device).sum()
        v1 = triangle_volumes(posed, tri, ref_posed, device=device).sum()
        r, L = zone.radius, zone.influence
        # Convex side: posed vertex beyond the joint along the outward bisector of its bone pair.
        verts = zone.vertices
        u_parent = _unit(pose.bone_tail[zone.parent_bone] - pose.bone_head[zone.parent_bone])
        own = binding.vertex_bone[verts]
        on_parent = own == zone.parent_bone
        child_bone = np.where(on_parent, partner[verts], own)
        child_vec = pose.bone_tail[np.maximum(child_bone, 0)] - pose.bone_head[np.maximum(child_bone, 0)]
        u_child = _unit(child_vec)
        outward = u_parent[None] - u_child
        bent = np.linalg.norm(outward, axis=1) > 1e-6
        side = np.einsum("ij,ij->i", posed[verts] - joint_skel[j, 3, :3], _unit(outward))
        convex = bent & (side > 0)
        concave = bent & (side < 0)
        in_zone_tri = np.isin(pairs, zone.triangles).any(axis=1) if len(pairs) else np.zeros(0, bool)
        vertex_side = np.zeros(len(rest), np.int8)
        vertex_side[verts[convex]] = 1
        vertex_side[verts[concave]] = -1
        zone_edges = np.isin(edge_faces, zone.triangles).all(axis=1)
        main_child = np.bincount(own[~on_parent], minlength=bones.bone_count).argmax() if (~on_parent).any() else -1
        if main_child >= 0:
            u_main = _unit(pose.bone_tail[main_child] - pose.bone_head[main_child])
            inner = u_main - u_parent
            axis = np.cross(u_parent, u_main)
            if np.linalg.norm(inner) > 1e-6 and np.linalg.norm(axis) > 1e-6:
                origin = joint_skel[j, 3, :3]
                probes.append((len(result.zones), [origin] * 3, [_unit(inner), -_unit(inner), _unit(axis)]))
        edge_side = vertex_side[tris[edge_faces[:, 0], 0]]
        crease = angle_posed - angle_rest
        result.zones.append(ZoneMetrics(
            joint=j,
            volume_change=(v1 - v0) / (2.0 * np.pi * r**3),
            volume_change_blend=(v1 - v0) / (np.pi * r * r * 2.0 * L),
            bulge=float(ratio[verts].max() - 1.0) if len(verts) else np.nan,
            dip=float(ratio[verts].min() - 1.0) if len(verts) else np.nan,
            convex_bulge=float(ratio[verts[convex]].max() - 1.0) if convex.any() else np.nan,
            min_radius_ratio=float((axis_posed[verts] / np.maximum(axis_rest[verts], 1e-12)).min()) if len(verts) else np.nan,
            convex_crease=float(crease[zone_edges & (edge_side == 1)].max(initial=0.0)),
            concave_crease=float(crease[zone_edges & (edge_side == -1)].max(initial=0.0)),
            thickness_inner=np.nan,
            thickness_outer=np.nan,
            thickness_axis=np.nan,
            same_side_pairs=int((same & in_zone_tri).sum()),
            cross_joint_pairs=int((~same & in_zone_tri).sum()),
        ))
    if probes:
        origins = np.array([o for _, origin, _ in probes for o in origin])
        directions = np.array([d for _, _, direction in probes for d in direction])
        hits = cast_rays(posed, tris, origins, directions, device=device).reshape(-1, 3)
        for (index, _, _), hit in zip(probes, hits, strict=True):
            zone_metrics = result.zones[index]
            r = zones[index].radius
            values = [h / r if h >= 0 else np.nan for h in hit]
            zone_metrics.thickness_inner, zone_metrics.thickness_outer, zone_metrics.thickness_axis = values
    if rigid_points is not None:
        outside = ~in_any_zone
        if outside.any():
            result.rigidity = float(np.linalg.norm(posed[outside] - np.asarray(rigid_points, np.float64)[outside], axis=1).max())
    return result


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)
