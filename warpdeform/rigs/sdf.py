"""Binding test rigs with known answers (METHOD.md section 10, R3-R6).

R3-R5 are signed-distance unions of capsules with polynomial smooth-min fillets, polygonised with
Warp's marching cubes. Each vertex is labelled with the limb it belongs to by construction: the
component with the smallest distance before the union, or -1 inside the fillet band where two
components are nearly as close (those vertices have no single right answer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from warpdeform.rigs.shapes import translation_matrix
from warpdeform.types import Skeleton

__all__ = ["LabelledRig", "armpit", "capsule_distance", "capsule_union_field", "creature", "crotch", "fillet_bands",
           "joint_paths", "limb_labels", "multi_component", "polygonise", "touching_fingers"]


@dataclass
class LabelledRig:
    """A triangle mesh, its skeleton and the limb of every vertex (ground truth for binding tests)."""

    name: str
    points: np.ndarray
    """(n, 3) float64."""
    triangles: np.ndarray
    """(m, 3) int32, outward facing."""
    joint_names: list[str]
    joint_parent: np.ndarray
    joint_position: np.ndarray
    """(joint_count, 3) bind-pose positions (joints carry no rotation)."""
    joint_limb: np.ndarray
    """Limb id of the bones each joint drives, (joint_count,)."""
    vertex_limb: np.ndarray
    """Limb id per vertex, -1 in fillet bands, (n,)."""
    limb_names: list[str]
    radius: float
    """Typical limb radius (for leak tolerances)."""

    def skeleton(self) -> Skeleton:
        """The rig's skeleton (bind transforms are the joint positions: the joints carry no rotation)."""
        return Skeleton(f"/{self.name}", self.joint_names, self.joint_parent,
                        np.stack([translation_matrix(p) for p in self.joint_position]))


def capsule_distance(points, a, b, radius):
    """Signed distance of ``points`` (k, 3) to the capsule of axis ``a`` -> ``b`` and ``radius``, (k,) float64."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    t = np.clip((points - a) @ axis / (axis @ axis), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * axis), axis=1) - radius


def _smooth_min(a, b, k):
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def capsule_union_field(capsules, blend):
    """The signed distance of a smooth union of capsules on a regular grid, as marching cubes needs it.

    The capsules are smooth-unioned in order (polynomial smooth min of width ``blend``, the fold of
    ``kernels/rigs/sdf.py``'s ``evaluate_capsule_union_kernel``). The returned function evaluates the
    kernel on a grid four times coarser, then exactly at every fine node whose nearest coarse value is
    within six fine cells of the surface, and keeps the coarse value elsewhere: the distance is
    1-Lipschitz, so a coarse node farther than a coarse cell from the surface has the sign of the fine
    nodes around it, and marching cubes needs only the signs there. This is the ``grid_field`` the SDF rigs hand to marching cubes (``creature``).

    Args:
        capsules: sequence of (head (3,), tail (3,), radius) capsules.
        blend: width of the smooth-min fillet between consecutive capsules, > 0.

    Returns:
        A function ``field(lower, counts, spacing)`` of the grid's lower corner (3,), its node counts
        per axis (3,) and its node spacing, returning the field as a float64 array of shape ``counts``
        (node ``(i, j, k)`` at ``lower + spacing * (i, j, k)``). It runs on the CPU.
    """

    def evaluate(lower, counts, spacing):
        import warp as wp

        from warpdeform.device import launch_range, resolve_device, to_device, to_host
        from warpdeform.kernels.rigs.sdf import evaluate_capsule_union_kernel

        device = resolve_device("cpu")
        heads, tails, radii = (to_device(np.array([c[i] for c in capsules], float), dtype, device)
                               for i, dtype in ((0, wp.vec3), (1, wp.vec3), (2, float)))

        def distances(points):
            out = wp.empty(len(points), dtype=float, device=device)
            launch_range(evaluate_capsule_union_kernel, len(points),
                         inputs=[to_device(points, wp.vec3, device), heads, tails, radii, float(blend)],
                         outputs=[out], device=device)
            return to_host(out, np.float64)

        def nodes(origin, step, shape, index=None):
            if index is None:
                index = np.indices(shape).reshape(3, -1).T
            return np.asarray(origin) + step * index

        factor = 4
        coarse_shape = (np.asarray(counts) - 1) // factor + 2
        coarse = distances(nodes(lower, spacing * factor, coarse_shape)).reshape(coarse_shape)
        fine_index = np.indices(counts).reshape(3, -1).T
        near = np.rint(fine_index / factor).astype(np.int64)
        field = coarse[near[:, 0], near[:, 1], near[:, 2]]
        active = np.abs(field) <= 1.5 * factor * spacing
        field[active] = distances(nodes(lower, spacing, counts, fine_index[active]))
        return field.reshape(counts)

    return evaluate


def polygonise(field_fn, lower, upper, spacing, *, grid_field=None):
    """Marching cubes of the zero level of a signed distance on a regular grid.

    Args:
        field_fn: signed distance of points (k, 3) -> (k,), negative inside; None when ``grid_field`` is given.
        lower, upper: corners of the grid's box (upper is rounded up to a whole number of cells).
        spacing: node spacing.
        grid_field: optional ``grid_field(lower, counts, spacing)`` evaluating the whole grid at once
            (:func:`capsule_union_field`).

    Returns:
        ``(points (n, 3) float64, triangles (m, 3) int32)``, outward facing.
    """
    import warp as wp
    from warp.geometry import IsoSurfaceMarchingCubes

    from warpdeform.device import init_warp, resolve_device, to_device, to_host

    init_warp()
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    counts = np.ceil((upper - lower) / spacing).astype(int) + 1
    upper = lower + (counts - 1) * spacing
    if grid_field is not None:
        field = grid_field(lower, counts, spacing)
    else:
        axes = [np.linspace(lower[i], upper[i], counts[i]) for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        field = field_fn(grid).reshape(counts)
    # Marching cubes meshes the region where the field is below the threshold as outside; negate so the
    # solid (negative distance) is inside.
    # Keep grid values off the iso-level (at least a tenth of a cell): marching cubes otherwise places
    # vertices almost on grid corners and emits sliver triangles with near-zero edges.
    floor = 0.1 * spacing
    field = np.where(np.abs(field) < floor, np.where(field < 0, -floor, floor), field).astype(np.float32)
    verts, indices = IsoSurfaceMarchingCubes.extract(
        to_device(-field, wp.float32, resolve_device("cpu")), 0.0, lower=wp.vec3(*lower), upper=wp.vec3(*upper)
    )
    points = to_host(verts, np.float64)
    triangles = to_host(indices).reshape(-1, 3).astype(np.int32)
    a, b, c = points[triangles[:, 0]], points[triangles[:, 1]], points[triangles[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        triangles = triangles[:, ::-1].copy()
    return points, triangles


def limb_labels(distances, band):
    """Nearest component per point; -1 where some other component is nearer than ``band[nearest, other]``
    (inside the fillet of two smoothly joined components; plainly joined ones have band 0).

    Args:
        distances: one (k,) signed distance per component.
        band: (components, components) band widths (:func:`fillet_bands`).

    Returns:
        (k,) int64 component index or -1.
    """
    stacked = np.stack(distances, axis=1)
    rows = np.arange(len(stacked))
    nearest = np.argmin(stacked, axis=1)
    excess = stacked - stacked[rows, nearest][:, None]
    within = excess < np.asarray(band)[nearest]
    within[rows, nearest] = False
    return np.where(within.any(axis=1), -1, nearest)


def fillet_bands(count: int, pairs, width: float) -> np.ndarray:
    """(count, count) band widths: ``width`` for each smoothly joined pair of components, else 0."""
    band = np.zeros((count, count))
    for a, b in pairs:
        band[a, b] = band[b, a] = width
    return band


def joint_paths(parents, leaves):
    """UsdSkel joint paths ("pelvis/hipL/kneeL") from parent indices (parents first) and leaf names."""
    names = []
    for j, p in enumerate(parents):
        names.append(leaves[j] if p < 0 else f"{names[p]}/{leaves[j]}")
    return names


def crotch(spacing: float = 0.04) -> LabelledRig:
    """R3: torso capsule r 1.3 (y 0..3) and two legs r 0.55 hanging 4 from hips at x = +-0.6 (surface gap
    0.1 between the legs), torso and legs joined with a 0.15 fillet; thigh and shin 2 each."""
    torso = ((0, 0, 0), (0, 3, 0), 1.3)
    legs = [((-0.6, 0, 0), (-0.6, -4, 0), 0.55), ((0.6, 0, 0), (0.6, -4, 0), 0.55)]
    k = 0.15

    def field(p):
        leg = np.minimum(capsule_distance(p, *legs[0]), capsule_distance(p, *legs[1]))
        return _smooth_min(capsule_distance(p, *torso), leg, k)

    points, triangles = polygonise(field, (-1.8, -4.8, -1.8), (1.8, 4.6, 1.8), spacing)
    # The legs meet each other plainly (min), the torso with a fillet; the band is twice the blend width.
    labels = limb_labels([capsule_distance(points, *torso), capsule_distance(points, *legs[0]), capsule_distance(points, *legs[1])],
                     fillet_bands(3, [(0, 1), (0, 2)], 2 * k))
    parents = np.array([-1, 0, 0, 2, 3, 0, 5, 6], np.int32)
    position = np.array([[0, 0, 0], [0, 3, 0], [-0.6, 0, 0], [-0.6, -2, 0], [-0.6, -4, 0],
                         [0.6, 0, 0], [0.6, -2, 0], [0.6, -4, 0]], float)
    return LabelledRig("crotch", points, triangles,
                       joint_paths(parents, ["pelvis", "spine", "hipL", "kneeL", "ankleL", "hipR", "kneeR", "ankleR"]),
                       parents, position, np.array([0, 0, 1, 1, 1, 2, 2, 2]), labels, ["torso", "left leg", "right leg"], 0.55)


def armpit(spacing: float = 0.04) -> LabelledRig:
    """R4: torso capsule r 1.5 (y 0..4), an A-pose arm r 0.45 from the shoulder (1.6, 3.3, 0) at 15 degrees
    from vertical, its inner side narrowing to about 0.1 from the torso below the armpit; fillet 0.2."""
    direction = np.array([np.sin(np.radians(15)), -np.cos(np.radians(15)), 0.0])
    shoulder = np.array([1.6, 3.3, 0.0])
    elbow, wrist = shoulder + 1.8 * direction, shoulder + 3.6 * direction
    torso = ((0, 0, 0), (0, 4, 0), 1.5)
    arm = (shoulder, wrist, 0.45)
    k = 0.2

    def field(p):
        return _smooth_min(capsule_distance(p, *torso), capsule_distance(p, *arm), k)

    points, triangles = polygonise(field, (-1.8, -1.8, -1.8), (3.2, 5.8, 1.8), spacing)
    labels = limb_labels([capsule_distance(points, *torso), capsule_distance(points, *arm)], fillet_bands(2, [(0, 1)], 2 * k))
    parents = np.array([-1, 0, 1, 2, 3], np.int32)
    position = np.array([[0, 0, 0], [0, 3.3, 0], shoulder, elbow, wrist])
    return LabelledRig("armpit", points, triangles, joint_paths(parents, ["spine", "chest", "shoulder", "elbow", "wrist"]),
                       parents, position, np.array([0, 0, 1, 1, 1]), labels, ["torso", "arm"], 0.45)


def touching_fingers(spacing: float = 0.02) -> LabelledRig:
    """R5: two parallel fingers r 0.4 along x, centres 0.84 apart (gap 0.04), joined at the base by a web
    and a palm stub; three bones each from a common palm joint."""
    palm = ((-1.0, 0, 0), (0.8, 0, 0), 0.6)
    fingers = [((0.8, 0, -0.42), (5.5, 0, -0.42), 0.4), ((0.8, 0, 0.42), (5.5, 0, 0.42), 0.4)]
    web = ((1.1, 0, -0.42), (1.1, 0, 0.42), 0.32)
    k = 0.2

    def field(p):
        finger = np.minimum(capsule_distance(p, *fingers[0]), capsule_distance(p, *fingers[1]))
        return _smooth_min(_smooth_min(capsule_distance(p, *palm), capsule_distance(p, *web), k), finger, k)

    points, triangles = polygonise(field, (-1.7, -0.7, -1.0), (6.0, 0.7, 1.0), spacing)
    base = _smooth_min(capsule_distance(points, *palm), capsule_distance(points, *web), k)
    # The fingers touch each other plainly (min); each joins the palm and web with a fillet.
    labels = limb_labels([base, capsule_distance(points, *fingers[0]), capsule_distance(points, *fingers[1])],
                     fillet_bands(3, [(0, 1), (0, 2)], 2 * k))
    xs = [0.8, 2.8, 4.3, 5.5]
    position = [[0.0, 0, 0]] + [[x, 0, -0.42] for x in xs] + [[x, 0, 0.42] for x in xs]
    parents = np.array([-1, 0, 1, 2, 3, 0, 5, 6, 7], np.int32)
    leaves = ["palm", "a1", "a2", "a3", "a4", "b1", "b2", "b3", "b4"]
    return LabelledRig("fingers", points, triangles, joint_paths(parents, leaves), parents, np.array(position, float),
                       np.array([0, 1, 1, 1, 1, 2, 2, 2, 2]), labels, ["palm", "finger a", "finger b"], 0.4)


def multi_component() -> LabelledRig:
    """R6: METHOD.md R1's two-bone cylinder plus an open sleeve shell 0.05 outside it, a disconnected
    sphere inside the upper arm, and duplicated vertices along one seam (a non-manifold mesh)."""
    from warpdeform.rigs.shapes import tube_mesh

    def tube(x, r, caps, segments=48):
        pts, counts, idx, _ = tube_mesh(x, np.full(len(x), r), np.full(len(x), r), segments, caps=caps)
        return pts, _fan(counts, idx)

    body, body_tris = tube(np.linspace(-4, 4, 81), 1.0, True)
    # Split the body along the seam at angle 0: the first ring column gets duplicate vertices.
    seam = np.arange(0, len(body), 48)
    duplicate = len(body) + np.arange(len(seam))
    body = np.concatenate([body, body[seam]])
    remap = np.arange(len(body))
    uses_seam = np.isin(body_tris, seam) & np.isin(body_tris, seam + 47).any(axis=1, keepdims=True)
    body_tris = body_tris.copy()
    for i, s in enumerate(seam):
        body_tris[(body_tris == s) & uses_seam] = duplicate[i]
    del remap
    sleeve, sleeve_tris = tube(np.linspace(-2.5, 1.5, 41), 1.05, False)
    angle = np.linspace(0, np.pi, 9)[1:-1]
    ring = [(np.cos(a), np.sin(a) * np.cos(b), np.sin(a) * np.sin(b)) for a in angle for b in np.linspace(0, 2 * np.pi, 17)[:-1]]
    sphere = np.concatenate([[[1.0, 0, 0]], ring, [[-1.0, 0, 0]]]) * 0.3 + np.array([-2.0, 0.0, 0.0])
    sphere_tris = _sphere_triangles(len(angle), 16)
    points = np.concatenate([body, sleeve, sphere])
    triangles = np.concatenate([body_tris, sleeve_tris + len(body), sphere_tris + len(body) + len(sleeve)]).astype(np.int32)
    labels = np.where(points[:, 0] < 0, 0, 1)
    labels[np.abs(points[:, 0]) < 0.3] = -1
    parents = np.array([-1, 0, 1], np.int32)
    return LabelledRig("multi-component", points, triangles, joint_paths(parents, ["shoulder", "elbow", "wrist"]), parents,
                       np.array([[-4.0, 0, 0], [0, 0, 0], [4.0, 0, 0]]), np.array([0, 1, 1]), labels,
                       ["upper arm", "forearm"], 1.0)


def _fan(counts, indices):
    tris, start = [], 0
    for c in counts:
        face = indices[start:start + c]
        tris += [[face[0], face[k], face[k + 1]] for k in range(1, c - 1)]
        start += c
    return np.array(tris, np.int32)


def _sphere_triangles(rings, segments):
    """Triangles of a UV sphere: pole 0, ``rings`` rings of ``segments``, pole last."""
    tris = []
    last = 1 + rings * segments
    for s in range(segments):
        tris.append([0, 1 + (s + 1) % segments, 1 + s])
    for r in range(rings - 1):
        for s in range(segments):
            a, b = 1 + r * segments + s, 1 + r * segments + (s + 1) % segments
            tris += [[a, b, b + segments], [a, b + segments, a + segments]]
    base = 1 + (rings - 1) * segments
    for s in range(segments):
        tris.append([base + s, base + (s + 1) % segments, last])
    return np.array(tris, np.int32)


def creature(spacing: float = 0.03) -> LabelledRig:
    """A 50-bone figure for binding at scale (the bench's 100 k-vertex case at the default spacing):
    spine of 5 bones to the head, two T-pose arms of clavicle, upper arm, forearm and a hand of four
    three-bone fingers, two legs of 4 bones, a 5-bone tail; capsules joined with a 0.05 fillet.
    Limbs: 0 torso (spine, neck, head), 1/2 left/right arm, 3/4 left/right leg, 5 tail."""
    joints: list[tuple[str, int, tuple[float, float, float], int]] = []  # name, parent, position, limb

    def add(name, parent, position, limb):
        joints.append((name, parent, tuple(float(c) for c in position), limb))
        return len(joints) - 1

    pelvis = add("pelvis", -1, (0, 0, 0), 0)
    spine = pelvis
    for k, y in enumerate((0.8, 1.6, 2.4, 3.0, 3.6), 1):
        spine = add(f"spine{k}", spine, (0, y, 0), 0)
    chest = 3  # spine3, where the clavicles start
    radii = {}
    for side, sign, limb in (("L", 1.0, 1), ("R", -1.0, 2)):
        clavicle = add(f"clavicle{side}", chest, (sign * 0.7, 2.5, 0), limb)
        shoulder = add(f"shoulder{side}", clavicle, (sign * 1.0, 2.5, 0), limb)
        elbow = add(f"elbow{side}", shoulder, (sign * 2.0, 2.5, 0), limb)
        wrist = add(f"wrist{side}", elbow, (sign * 2.9, 2.5, 0), limb)
        radii.update({clavicle: 0.28, shoulder: 0.26, elbow: 0.22, wrist: 0.12})
        for f, z in enumerate((-0.24, -0.08, 0.08, 0.24)):  # 0.09 apart: 4 cells at the bench spacing
            knuckle = add(f"finger{side}{f}a", wrist, (sign * 3.25, 2.5, z), limb)
            middle = add(f"finger{side}{f}b", knuckle, (sign * 3.45, 2.5, z), limb)
            add(f"finger{side}{f}c", middle, (sign * 3.6, 2.5, z), limb)
            radii.update({knuckle: 0.035, middle: 0.03})
    for side, sign, limb in (("L", 1.0, 3), ("R", -1.0, 4)):
        hip = add(f"hip{side}", pelvis, (sign * 0.35, -0.1, 0), limb)
        knee = add(f"knee{side}", hip, (sign * 0.4, -1.6, 0), limb)
        ankle = add(f"ankle{side}", knee, (sign * 0.4, -3.0, 0), limb)
        add(f"toe{side}", ankle, (sign * 0.4, -3.2, 0.5), limb)
        radii.update({hip: 0.3, knee: 0.22, ankle: 0.12})
    tail = pelvis
    for k in range(5):
        tail = add(f"tail{k}", tail, (0, -0.1 - 0.1 * k, -0.5 - 0.45 * k), 5)
        radii[tail] = 0.16 - 0.025 * k
    parents = np.array([j[1] for j in joints], np.int32)
    position = np.array([j[2] for j in joints])
    joint_limb = np.array([j[3] for j in joints])
    # A capsule per bone (parent joint -> joint), radius from the parent joint's entry or the torso's.
    capsules, capsule_limb = [], []
    for j in range(len(joints)):
        p = parents[j]
        if p < 0:
            continue
        # A bone into another limb (pelvis -> hip, chest -> clavicle) is as thick as that limb's start.
        radius = radii.get(p, 0.5) if joint_limb[p] == joint_limb[j] else radii[j]
        if joints[j][0] == "spine5":
            radius = 0.45  # the head
        capsules.append((position[p], position[j], radius))
        capsule_limb.append(joint_limb[p])  # the flesh of a bone moves with the joint that drives it
    k = 0.05
    points, triangles = polygonise(None, (-3.8, -3.5, -2.9), (3.8, 4.1, 0.8), spacing,
                                    grid_field=capsule_union_field(capsules, k))
    limbs = sorted(set(capsule_limb))
    per_limb = [np.min([capsule_distance(points, *c) for c, owner in zip(capsules, capsule_limb, strict=True) if owner == limb], axis=0)
                for limb in limbs]
    # Every limb meets the torso with the fillet; limbs meet each other only through it.
    labels = limb_labels(per_limb, fillet_bands(len(limbs), [(0, limb) for limb in limbs[1:]], 2 * k))
    return LabelledRig("creature", points, triangles, joint_paths(parents, [j[0] for j in joints]), parents, position,
                       joint_limb, labels, ["torso", "left arm", "right arm", "left leg", "right leg", "tail"], 0.3)
