"""Binding test rigs with known answers (METHOD.md section 10, R3-R6).

R3-R5 are signed-distance unions of capsules with polynomial smooth-min fillets, polygonised with
Warp's marching cubes. Each vertex is labelled with the limb it belongs to by construction: the
component with the smallest distance before the union, or -1 inside the fillet band where two
components are nearly as close (those vertices have no single right answer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LabelledRig", "armpit", "crotch", "multi_component", "touching_fingers"]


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


def _capsule(points, a, b, radius):
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    t = np.clip((points - a) @ axis / (axis @ axis), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * axis), axis=1) - radius


def _smooth_min(a, b, k):
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def _polygonise(field_fn, lower, upper, spacing):
    """Marching cubes of the zero level of ``field_fn`` (points (k, 3) -> (k,)) on a regular grid."""
    import warp as wp
    from warp.geometry import IsoSurfaceMarchingCubes

    from .device import init_warp

    init_warp()
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    counts = np.ceil((upper - lower) / spacing).astype(int) + 1
    upper = lower + (counts - 1) * spacing
    axes = [np.linspace(lower[i], upper[i], counts[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    # Marching cubes meshes the region where the field is below the threshold as outside; negate so the
    # solid (negative distance) is inside.
    field = field_fn(grid).reshape(counts)
    # Keep grid values off the iso-level (at least a tenth of a cell): marching cubes otherwise places
    # vertices almost on grid corners and emits sliver triangles with near-zero edges.
    floor = 0.1 * spacing
    field = np.where(np.abs(field) < floor, np.where(field < 0, -floor, floor), field).astype(np.float32)
    verts, indices = IsoSurfaceMarchingCubes.extract(
        wp.array(-field, dtype=wp.float32, device="cpu"), 0.0, lower=wp.vec3(*lower), upper=wp.vec3(*upper)
    )
    points = verts.numpy().astype(np.float64)
    triangles = indices.numpy().reshape(-1, 3).astype(np.int32)
    a, b, c = points[triangles[:, 0]], points[triangles[:, 1]], points[triangles[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        triangles = triangles[:, ::-1].copy()
    return points, triangles


def _labels(distances, band):
    """Nearest component per point; -1 where some other component is nearer than ``band[nearest, other]``
    (inside the fillet of two smoothly joined components; plainly joined ones have band 0)."""
    stacked = np.stack(distances, axis=1)
    rows = np.arange(len(stacked))
    nearest = np.argmin(stacked, axis=1)
    excess = stacked - stacked[rows, nearest][:, None]
    within = excess < np.asarray(band)[nearest]
    within[rows, nearest] = False
    return np.where(within.any(axis=1), -1, nearest)


def _fillet_bands(count: int, pairs, width: float) -> np.ndarray:
    """(count, count) band widths: ``width`` for each smoothly joined pair of components, else 0."""
    band = np.zeros((count, count))
    for a, b in pairs:
        band[a, b] = band[b, a] = width
    return band


def _names(parents, leaves):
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
        leg = np.minimum(_capsule(p, *legs[0]), _capsule(p, *legs[1]))
        return _smooth_min(_capsule(p, *torso), leg, k)

    points, triangles = _polygonise(field, (-1.8, -4.8, -1.8), (1.8, 4.6, 1.8), spacing)
    # The legs meet each other plainly (min), the torso with a fillet; the band is twice the blend width.
    labels = _labels([_capsule(points, *torso), _capsule(points, *legs[0]), _capsule(points, *legs[1])],
                     _fillet_bands(3, [(0, 1), (0, 2)], 2 * k))
    parents = np.array([-1, 0, 0, 2, 3, 0, 5, 6], np.int32)
    position = np.array([[0, 0, 0], [0, 3, 0], [-0.6, 0, 0], [-0.6, -2, 0], [-0.6, -4, 0],
                         [0.6, 0, 0], [0.6, -2, 0], [0.6, -4, 0]], float)
    return LabelledRig("crotch", points, triangles,
                       _names(parents, ["pelvis", "spine", "hipL", "kneeL", "ankleL", "hipR", "kneeR", "ankleR"]),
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
        return _smooth_min(_capsule(p, *torso), _capsule(p, *arm), k)

    points, triangles = _polygonise(field, (-1.8, -1.8, -1.8), (3.2, 5.8, 1.8), spacing)
    labels = _labels([_capsule(points, *torso), _capsule(points, *arm)], _fillet_bands(2, [(0, 1)], 2 * k))
    parents = np.array([-1, 0, 1, 2, 3], np.int32)
    position = np.array([[0, 0, 0], [0, 3.3, 0], shoulder, elbow, wrist])
    return LabelledRig("armpit", points, triangles, _names(parents, ["spine", "chest", "shoulder", "elbow", "wrist"]),
                       parents, position, np.array([0, 0, 1, 1, 1]), labels, ["torso", "arm"], 0.45)


def touching_fingers(spacing: float = 0.02) -> LabelledRig:
    """R5: two parallel fingers r 0.4 along x, centres 0.84 apart (gap 0.04), joined at the base by a web
    and a palm stub; three bones each from a common palm joint."""
    palm = ((-1.0, 0, 0), (0.8, 0, 0), 0.6)
    fingers = [((0.8, 0, -0.42), (5.5, 0, -0.42), 0.4), ((0.8, 0, 0.42), (5.5, 0, 0.42), 0.4)]
    web = ((1.1, 0, -0.42), (1.1, 0, 0.42), 0.32)
    k = 0.2

    def field(p):
        finger = np.minimum(_capsule(p, *fingers[0]), _capsule(p, *fingers[1]))
        return _smooth_min(_smooth_min(_capsule(p, *palm), _capsule(p, *web), k), finger, k)

    points, triangles = _polygonise(field, (-1.7, -0.7, -1.0), (6.0, 0.7, 1.0), spacing)
    base = _smooth_min(_capsule(points, *palm), _capsule(points, *web), k)
    # The fingers touch each other plainly (min); each joins the palm and web with a fillet.
    labels = _labels([base, _capsule(points, *fingers[0]), _capsule(points, *fingers[1])],
                     _fillet_bands(3, [(0, 1), (0, 2)], 2 * k))
    xs = [0.8, 2.8, 4.3, 5.5]
    position = [[0.0, 0, 0]] + [[x, 0, -0.42] for x in xs] + [[x, 0, 0.42] for x in xs]
    parents = np.array([-1, 0, 1, 2, 3, 0, 5, 6, 7], np.int32)
    leaves = ["palm", "a1", "a2", "a3", "a4", "b1", "b2", "b3", "b4"]
    return LabelledRig("fingers", points, triangles, _names(parents, leaves), parents, np.array(position, float),
                       np.array([0, 1, 1, 1, 1, 2, 2, 2, 2]), labels, ["palm", "finger a", "finger b"], 0.4)


def multi_component() -> LabelledRig:
    """R6: METHOD.md R1's two-bone cylinder plus an open sleeve shell 0.05 outside it, a disconnected
    sphere inside the upper arm, and duplicated vertices along one seam (a non-manifold mesh)."""
    from .synthetic import tube_mesh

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
    return LabelledRig("multi-component", points, triangles, _names(parents, ["shoulder", "elbow", "wrist"]), parents,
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
