"""Code-generated test geometry: skeleton chains, tubes around them, poses, and small USD stages."""

from __future__ import annotations

import numpy as np

from warpdeform.binding import bind_closest
from warpdeform.rigs import limb_weights, quat_axis_angle, rotation_matrix, translation_matrix, tube_mesh
from warpdeform.types import Skeleton, SkinnedMesh
from warpdeform.usd import author_skinned_stage


def chain_skeleton(positions, names=None, parents=None, path="/Rig/Skeleton") -> Skeleton:
    """A skeleton with identity-oriented joints at ``positions`` (a chain unless ``parents`` is given)."""
    positions = np.asarray(positions, dtype=np.float64)
    count = len(positions)
    if parents is None:
        parents = np.arange(-1, count - 1)
    if names is None:
        names, paths = [], {}
        for j, p in enumerate(parents):
            paths[j] = f"j{j}" if p < 0 else f"{paths[p]}/j{j}"
            names.append(paths[j])
    bind = np.stack([translation_matrix(p) for p in positions])
    return Skeleton(path=path, joint_names=list(names), joint_parent=np.asarray(parents, np.int32), joint_bind=bind)


def tube_around_chain(x_stops, radius=0.5, rings_per_unit=6, segments=16):
    """Points, counts, indices of a capped tube along +x from x_stops[0] to x_stops[-1]."""
    length = x_stops[-1] - x_stops[0]
    x = np.linspace(x_stops[0], x_stops[-1], max(int(length * rings_per_unit), 2) + 1)
    r = np.full_like(x, radius)
    points, counts, indices, _ = tube_mesh(x, r, r, segments)
    return points, counts, indices


def smooth_weights(points_x, joint_x, half_width=0.5):
    """Two influences per point, smoothstep across +-half_width of each joint of a chain along x."""
    return limb_weights(points_x, joint_x, np.full(len(joint_x), half_width))


def chain_mesh(skeleton: Skeleton, radius=0.5, path="/Rig/Mesh") -> SkinnedMesh:
    """A tube skinned to a chain along x (bind pose in skeleton space, identity geomBind)."""
    joint_x = skeleton.joint_position[:, 0]
    points, counts, indices = tube_around_chain([joint_x[0] - 0.5, joint_x[-1] + 1.0], radius=radius)
    ji, jw = smooth_weights(points[:, 0], joint_x)
    return SkinnedMesh(
        path=path, points=points.astype(np.float32), face_vertex_counts=counts, face_vertex_indices=indices,
        left_handed=False, geom_bind=np.eye(4), joint_indices=ji, joint_weights=jw,
    )


def local_to_skel(parents, local):
    """Concatenate joint-local row-vector transforms down the hierarchy."""
    skel = np.empty_like(local)
    for j, p in enumerate(parents):
        skel[j] = local[j] if p < 0 else local[j] @ skel[p]
    return skel


def random_pose(skeleton: Skeleton, rng, max_angle=1.2, stretch=False):
    """Joint-to-skeleton transforms of a random pose (random local rotations, optional bone stretch)."""
    parents = skeleton.joint_parent
    bind = skeleton.joint_bind
    local = np.empty_like(bind)
    for j, p in enumerate(parents):
        rest_local = bind[j] if p < 0 else bind[j] @ np.linalg.inv(bind[p])
        axis = rng.normal(size=3)
        rot = rotation_matrix(axis, rng.uniform(-max_angle, max_angle))
        rest_local = rest_local.copy()
        if stretch and p >= 0:
            rest_local[3, :3] *= rng.uniform(0.6, 1.6)
        local[j] = rot @ rest_local
    return local_to_skel(parents, local)


def branching_pose_case(rng, scale=False):
    """(skeleton, bones, pose): a chain whose joint 1 branches into two children, the bones closest
    projection builds for 200 random points around it, and a random pose with stretched bones (joint 1
    also scaled by (1.4, 0.7, 1.1) when ``scale``)."""
    skel = chain_skeleton([[0, 0, 0], [2, 0, 0], [3.5, 0.5, 0], [3.5, 2.0, 0.5]], parents=[-1, 0, 1, 1])
    bones = bind_closest(rng.normal(size=(200, 3)) + np.array([2, 0.5, 0]), skel, device="cpu").bones
    pose = random_pose(skel, rng, stretch=True)
    if scale:
        pose[1] = np.diag([1.4, 0.7, 1.1, 1.0]) @ pose[1]
    return skel, bones, pose


def write_chain_stage(path, *, joint_x=(0.0, 2.0, 4.0), times=(1.0, 2.0, 3.0), bend=np.pi / 3,
                      mesh_xform=None, skeleton_xform=None, rotations=None, translations=None, root_name="Rig"):
    """A small UsdSkel stage: a chain along x, a tube skinned to it, an elbow bend animation."""
    joint_x = np.asarray(joint_x, float)
    positions = np.stack([joint_x, np.zeros_like(joint_x), np.zeros_like(joint_x)], axis=1)
    names = []
    for j in range(len(joint_x)):
        names.append("j0" if j == 0 else f"{names[-1]}/j{j}")
    bind = np.stack([translation_matrix(p) for p in positions])
    rest_local = np.stack([translation_matrix(positions[0])] + [translation_matrix(positions[j] - positions[j - 1]) for j in range(1, len(positions))])
    points, counts, indices = tube_around_chain([joint_x[0] - 0.5, joint_x[-1] + 1.0])
    ji, jw = smooth_weights(points[:, 0], joint_x)
    geom_bind = np.eye(4)
    local_points = points
    if mesh_xform is not None:
        # Author points in the mesh's own frame: mesh-to-skeleton = mesh_xform * inv(skeleton_xform).
        skel_xf = np.eye(4) if skeleton_xform is None else skeleton_xform
        geom_bind = mesh_xform @ np.linalg.inv(skel_xf)
        inv = np.linalg.inv(geom_bind)
        local_points = points @ inv[:3, :3] + inv[3, :3]
    times = np.asarray(times, float)
    if rotations is None:
        rotations = np.zeros((len(times), len(joint_x), 4))
        rotations[..., 3] = 1.0
        for i, t in enumerate(times):
            f = (t - times[0]) / max(times[-1] - times[0], 1.0)
            rotations[i, 1] = quat_axis_angle([0, 0, 1], bend * f)
    if translations is None:
        translations = np.repeat(rest_local[None, :, 3, :3], len(times), axis=0)
    author_skinned_stage(
        str(path), root_name=root_name, joint_names=names, joint_bind=bind, joint_rest_local=rest_local,
        meshes=[{
            "name": "Tube", "points": local_points, "face_vertex_counts": counts, "face_vertex_indices": indices,
            "joint_indices": ji, "joint_weights": jw, "geom_bind": geom_bind, "xform": mesh_xform,
        }],
        animation={"times": times, "translations": np.asarray(translations), "rotations": np.asarray(rotations),
                   "scales": np.ones((len(times), len(joint_x), 3))},
        skeleton_xform=skeleton_xform, meters_per_unit=0.01, time_range=(float(times[0]), float(times[-1])),
    )
    return str(path)


def limb_skeleton(rig: dict) -> Skeleton:
    """The chain skeleton of a ``warpdeform.synthetic.limb_rig`` dict."""
    return chain_skeleton(rig["joint_position"])


def triangulated(rig: dict) -> np.ndarray:
    """Fan triangulation of a synthetic rig's polygons, (m, 3)."""
    mesh = SkinnedMesh("/m", np.asarray(rig["points"], np.float32), rig["face_vertex_counts"], rig["face_vertex_indices"],
                       False, np.eye(4), np.zeros((0, 0), np.int32), np.zeros((0, 0), np.float32))
    return mesh.triangles()


def pose_local_rotations(skeleton: Skeleton, rotations: dict) -> np.ndarray:
    """Joint-to-skeleton transforms with ``rotations`` {joint: (axis, radians)} applied to joint-local frames."""
    from warpdeform.quality import limb_pose

    return limb_pose(skeleton, rotations)


def write_two_rig_stage(folder) -> str:
    """A stage whose root layer sublayers two chain stages, SkelRoots /A (3 joints) and /B (4 joints)."""
    from pxr import Sdf

    write_chain_stage(folder / "a.usda", root_name="A")
    write_chain_stage(folder / "b.usda", root_name="B", joint_x=(0.0, 1.0, 2.0, 3.0), bend=1.0)
    layer = Sdf.Layer.CreateNew(str(folder / "both.usda"))
    layer.subLayerPaths.append("a.usda")
    layer.subLayerPaths.append("b.usda")
    layer.Save()
    return str(folder / "both.usda")


def usdskel_queries(stage, root="/Rig", mesh="/Rig/Tube", skeleton="/Rig/Skeleton"):
    """UsdSkel's own (SkinningQuery, SkelQuery) of a mesh and its skeleton, through a populated UsdSkel.Cache."""
    from pxr import Usd, UsdSkel

    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath(root)), Usd.PrimDefaultPredicate)
    query = cache.GetSkinningQuery(stage.GetPrimAtPath(mesh))
    return query, cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(skeleton)))



def sphere_mesh(center=(0.0, 0.0, 0.0), radius=1.0, rings=24, segments=32):
    """A closed UV sphere: (points (n, 3) float64, triangles (m, 3) int32, outward facing)."""
    polar = np.linspace(0.0, np.pi, rings + 1)[1:-1]
    azimuth = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.sin(polar)[:, None] * np.cos(azimuth), np.repeat(np.cos(polar)[:, None], segments, 1),
                     np.sin(polar)[:, None] * np.sin(azimuth)], axis=-1).reshape(-1, 3)
    points = np.concatenate([[[0.0, 1.0, 0.0]], ring, [[0.0, -1.0, 0.0]]]) * radius + np.asarray(center, float)
    last = len(points) - 1
    triangles = []
    for b in range(segments):
        triangles.append([0, 1 + (b + 1) % segments, 1 + b])
        base = 1 + (rings - 2) * segments
        triangles.append([last, base + b, base + (b + 1) % segments])
    for r in range(rings - 2):
        for b in range(segments):
            a0, a1 = 1 + r * segments + b, 1 + r * segments + (b + 1) % segments
            triangles += [[a0, a1, a1 + segments], [a0, a1 + segments, a0 + segments]]
    return points, np.asarray(triangles, np.int32)
