"""Metrics of one posed mesh against its rest shape (METHOD.md section 7), per joint zone and per mesh.

:class:`PoseMeasure` computes everything that depends only on the rest shape once (rest distances,
rest dihedral angles and volumes, the mesh on the device) and then measures any number of poses,
uploading only the posed points; :func:`measure_pose` is the one-pose shortcut.

Conventions: points in skeleton space; the convex side of a bent joint is where a posed vertex lies on
the outside of the bend, (v' - x'_j) . normalize(u_P - u_C) > 0, with u_P and u_C the posed parent
and child bone directions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpdeform.binding import distal_partners
from warpdeform.device import resolve_device, to_device
from warpdeform.device_model import put_binding
from warpdeform.quality.primitives import (
    SurfaceMesh,
    dihedral_angles,
    distance_to_bone_axis,
    distance_to_segments,
    interior_edges,
    signed_volume,
    triangle_volumes,
)
from warpdeform.quality.zones import JointZone
from warpdeform.rig import pose_bones
from warpdeform.types import AttachmentBinding, Skeleton

__all__ = ["PoseMeasure", "PoseMetrics", "ZoneMetrics", "measure_pose"]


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


class PoseMeasure:
    """Measures poses of one mesh against its rest shape; the rest-pose data stays on the device.

    Args:
        rest_points: rest positions, skeleton space, (vertex_count, 3).
        triangles: (triangle_count, 3) vertex indices.
        skeleton, binding: the rig and the attachment binding whose bones and zones are measured.
        zones: the joint zones (:func:`~warpdeform.quality.zones.joint_zones`).
        rest_pairs: triangle pairs that already intersect at rest
            (:func:`~warpdeform.quality.primitives.self_intersections` of the rest shape); they are not
            counted, so layered or self-touching assets report what the pose adds.
        device: Warp device (None: Warp's default).
    """

    def __init__(self, rest_points, triangles, skeleton: Skeleton, binding: AttachmentBinding,
                 zones: list[JointZone], *, rest_pairs=None, device=None):
        self.device = device = resolve_device(device)
        self.skeleton, self.binding, self.zones = skeleton, binding, zones
        self.rest = rest = np.asarray(rest_points, np.float64)
        self.tris = tris = np.asarray(triangles, np.int64)
        bones = binding.bones
        self.segment = segment = bones.bone_length > 0
        self.triangles = to_device(tris.astype(np.int32), wp.vec3i, device)
        self.binding_device = put_binding(bones, binding.vertex_bone, binding.vertex_t, device, attach=False)
        self.surface = SurfaceMesh(rest, tris, device=device)
        rest_device = self.surface.points
        self.d_rest = distance_to_segments(rest_device, bones.bone_head[segment], bones.bone_tail[segment], device=device)
        self.axis_rest = distance_to_bone_axis(rest_device, self.binding_device.vertex_bone, bones.bone_head, bones.bone_tail,
                                               device=device)
        self.known_pairs = {(int(a), int(b)) for a, b in rest_pairs} if rest_pairs is not None else set()
        tri_bone = binding.vertex_bone[tris]
        self.tri_bone = tri_bone
        self.one_bone = np.all(tri_bone == tri_bone[:, :1], axis=1)
        _, self.edge_faces = interior_edges(tris)
        self.edge_faces_device = to_device(self.edge_faces.astype(np.int32), wp.vec2i, device)
        self.angle_rest = dihedral_angles(rest_device, self.triangles, self.edge_faces_device, device=device)
        self.partner = distal_partners(binding, skeleton)
        self.rest_volume = signed_volume(rest_device, self.triangles, device=device)
        self.zone_triangles = [to_device(tris[zone.triangles].astype(np.int32), wp.vec3i, device) for zone in zones]
        self.zone_rest_volume = [
            triangle_volumes(rest_device, zone_tris, np.repeat(skeleton.joint_position[zone.joint][None], len(zone.triangles), axis=0),
                             device=device).sum()
            for zone, zone_tris in zip(zones, self.zone_triangles, strict=True)
        ]

    def measure(self, posed_points, joint_skel, *, rigid_points=None) -> PoseMetrics:
        """All metrics of one pose.

        Args:
            posed_points: posed positions, skeleton space, (vertex_count, 3).
            joint_skel: the pose's joint-to-skeleton transforms, (joint_count, 4, 4) float64 row-vector.
            rigid_points: the same pose deformed with rigid bones (no smoothing), for the rigidity metric.
        """
        device, skeleton, binding, zones = self.device, self.skeleton, self.binding, self.zones
        rest, tris, segment = self.rest, self.tris, self.segment
        posed = np.asarray(posed_points, np.float64)
        bones = binding.bones
        pose = pose_bones(bones, skeleton, joint_skel)
        self.surface.update(posed)
        posed_device = self.surface.points
        d_posed = distance_to_segments(posed_device, pose.bone_head[segment], pose.bone_tail[segment], device=device)
        ratio = d_posed / np.maximum(self.d_rest, 1e-12)
        axis_rest = self.axis_rest
        axis_posed = distance_to_bone_axis(posed_device, self.binding_device.vertex_bone, pose.bone_head, pose.bone_tail, device=device)
        pairs = self.surface.intersecting_pairs()
        if self.known_pairs and len(pairs):
            known = self.known_pairs
            pairs = pairs[[(int(a), int(b)) not in known for a, b in pairs]].reshape(-1, 2)
        tri_bone, one_bone = self.tri_bone, self.one_bone
        same = one_bone[pairs[:, 0]] & one_bone[pairs[:, 1]] & (tri_bone[pairs[:, 0], 0] == tri_bone[pairs[:, 1], 0])
        edge_faces = self.edge_faces
        angle_rest = self.angle_rest
        angle_posed = dihedral_angles(posed_device, self.triangles, self.edge_faces_device, device=device)
        partner = self.partner
        result = PoseMetrics(
            # A flat or open sheet (a cape, a plane) encloses no volume: its change is undefined (NaN).
            volume_change=(signed_volume(posed_device, self.triangles, device=device) / self.rest_volume - 1.0
                           if self.rest_volume != 0.0 else math.nan),
            same_side_pairs=int(same.sum()),
            cross_joint_pairs=int((~same).sum()),
        )
        in_any_zone = np.zeros(len(rest), bool)
        probes = []  # (origin, direction) per zone: inner bisector, outer bisector, bend axis
        for zone, zone_tris, v0 in zip(zones, self.zone_triangles, self.zone_rest_volume, strict=True):
            j = zone.joint
            in_any_zone[zone.vertices] = True
            ref_posed = np.repeat(joint_skel[j, 3, :3][None], len(zone.triangles), axis=0)
            v1 = triangle_volumes(posed_device, zone_tris, ref_posed, device=device).sum()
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
            hits = self.surface.cast_rays(origins, directions).reshape(-1, 3)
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
    device=None,
) -> PoseMetrics:
    """All metrics of one posed mesh (points in skeleton space) against its rest shape: a
    :class:`PoseMeasure` for one pose (build the measure once to measure many)."""
    measure = PoseMeasure(rest_points, triangles, skeleton, binding, zones, rest_pairs=rest_pairs, device=device)
    return measure.measure(posed_points, joint_skel, rigid_points=rigid_points)


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)
