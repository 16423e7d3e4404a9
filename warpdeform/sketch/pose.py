"""The pose solve of a sketch operation (SKETCH.md 4.2-4.4): joint targets on the offset stroke, then bones
turned in the view plane (depth kept; the fast default), or onto the target's ray on a sphere
(foreshortening), optionally stretched, optionally refined by a global least-squares solve.

The view-plane turn is about the camera's forward axis through the bone's proximal joint by default,
which keeps every joint's view depth exactly; SKETCH.md 4.3.1's view ray through the joint is
``axis="view_ray"`` (the deviation and its measurement: :class:`PoseOptions`).

Per-joint host numerics in float64 NumPy (chains are at most ~20 bones, SKETCH.md 4.3.3); SciPy is imported
only inside :func:`refine_least_squares`, so ``import warpdeform`` never loads it.

Representation:

- :class:`JointPose`: every joint's *local* transform as UsdSkel decomposes it (rotation quaternion
  (x, y, z, w), translation, scale), float64; ``to_local_transforms`` composes row-vector matrices
  ``diag(scale) R T`` as ``UsdSkel.MakeTransform`` does. Scales are carried, never solved: a stretch
  is a change of the child joint's *translation* (SKETCH.md 4.3.4: a joint scale would scale the child
  frames and every vertex attached to them).
- A chain is an ancestor-to-descendant list of joint indices ``c_0 .. c_{K-1}``; bone k is
  ``c_k -> c_{k+1}``, driven by the local rotation of ``c_k``; its stretch multiplies the local
  translation of ``c_{k+1}``.
- Forward kinematics in world space, column-vector: ``L_k = L_{k-1} R_k diag(S_k)``,
  ``X_k = X_{k-1} + L_{k-1} t_k``; above ``c_0`` the parent's world frame is fixed during a solve.

Sign convention (SKETCH.md section 1): the angle from a to b in pixels is ``atan2(a x b, a . b)``; with y
down a positive angle looks clockwise, a right-handed rotation about the camera's forward axis, so a
bone turns by ``+theta`` about the forward axis, or about the view ray ``normalize(X_k - C)`` (both
pointing away from the viewer).
"""

from __future__ import annotations

import itertools
import time as _time
from dataclasses import dataclass, field, replace

import numpy as np

from warpdeform.errors import InputError
from warpdeform.sketch.camera import SketchCamera
from warpdeform.sketch.strokes import SOLVER_SAMPLES, orient_offset, polyline_frame, resample_polyline

__all__ = [
    "ANGLE_TOLERANCE",
    "AXES",
    "CORRESPONDENCES",
    "DEPTH_MODES",
    "MAX_PASSES",
    "SOLVERS",
    "JointPose",
    "PoseOptions",
    "PoseResult",
    "StretchOptions",
    "chain_world",
    "dense_strokes",
    "joint_parameters",
    "joint_targets",
    "matrix_to_quat",
    "quat_to_matrix",
    "refine_least_squares",
    "rotation_about",
    "rotation_between",
    "solve_chain_pose",
    "solve_path_pose",
    "solve_sphere",
    "solve_view_plane",
    "view_axis_parameters",
]

CORRESPONDENCES = ("frame", "absolute", "offset")
"""Joint-to-stroke target transfer (SKETCH.md 4.2.3); ``surface`` and ``icp`` are not built yet."""
DEPTH_MODES = ("view_plane", "sphere")
"""Rotation about the view ray (depth kept) or onto the target ray at constant bone length (4.3.1, 4.3.2)."""
AXES = ("view_ray", "forward")
"""The rotation axis of ``view_plane`` through the proximal joint: the view ray (SKETCH.md 4.3.1) or the
camera's forward axis (keeps every joint's view depth exactly; see :class:`PoseOptions`)."""
SOLVERS = ("greedy", "lm")
"""Per-bone greedy solve only, or greedy then ``scipy.optimize.least_squares`` (4.3.3)."""

CURVE_SAMPLES = 200
"""Samples of the chain polylines scored by ``curve_px_mean/max`` (SKETCH.md 9.1)."""
ANGLE_TOLERANCE = 1e-6
"""Greedy passes stop once a bone's correction is below this (radians, SKETCH.md 4.3.1 step 5)."""
MAX_PASSES = 8
"""Most greedy passes per bone. Perspective needs more than one (a turn about the ray does not turn the
projected bone by exactly theta); 3-4 reach ANGLE_TOLERANCE on the test rigs, stretch adds a few."""


# ---------------------------------------------------------------------------------------------- rotations

def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) column-vector rotation by ``angle`` radians about the unit ``axis`` (right-handed, Rodrigues)."""
    x, y, z = axis
    c, s = np.cos(angle), np.sin(angle)
    C = 1.0 - c
    return np.array([
        [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
        [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
        [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
    ])


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) minimal-arc rotation taking direction ``a`` to direction ``b`` (both non-zero)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    sine, cosine = np.linalg.norm(axis), float(np.dot(a, b))
    if sine < 1e-15:
        if cosine > 0:
            return np.eye(3)
        # Opposite: half a turn about any axis perpendicular to a.
        helper = np.eye(3)[int(np.argmin(np.abs(a)))]
        axis = np.cross(a, helper)
        return rotation_about(axis / np.linalg.norm(axis), np.pi)
    return rotation_about(axis / sine, np.arctan2(sine, cosine))


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """(n, 3, 3) column-vector rotations of (n, 4) quaternions (x, y, z, w) (normalised first)."""
    q = np.asarray(quat, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


def matrix_to_quat(rotation: np.ndarray) -> np.ndarray:
    """(n, 4) unit quaternions (x, y, z, w), w >= 0, of (n, 3, 3) column-vector rotations (Shepperd's
    method: the largest of the four squared components is solved first, so no branch loses precision)."""
    m = np.asarray(rotation, dtype=np.float64).reshape(-1, 3, 3)
    out = np.empty((len(m), 4))
    for i, r in enumerate(m):
        trace = r[0, 0] + r[1, 1] + r[2, 2]
        choice = int(np.argmax([trace, r[0, 0], r[1, 1], r[2, 2]]))
        if choice == 0:
            w = 0.5 * np.sqrt(max(1.0 + trace, 0.0))
            f = 0.25 / w
            q = [(r[2, 1] - r[1, 2]) * f, (r[0, 2] - r[2, 0]) * f, (r[1, 0] - r[0, 1]) * f, w]
        else:
            a = choice - 1
            b, c = (a + 1) % 3, (a + 2) % 3
            big = 0.5 * np.sqrt(max(1.0 + r[a, a] - r[b, b] - r[c, c], 0.0))
            f = 0.25 / big
            q = [0.0, 0.0, 0.0, (r[c, b] - r[b, c]) * f]
            q[a], q[b], q[c] = big, (r[b, a] + r[a, b]) * f, (r[c, a] + r[a, c]) * f
        out[i] = q
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    out[out[:, 3] < 0] *= -1.0
    return out


def _nearest_rotation(matrix: np.ndarray) -> np.ndarray:
    """The orthogonal polar factor of a (3, 3) matrix, det +1 (a rotation conjugated by a non-uniform
    parent scale is not one; the greedy passes correct what this projection leaves)."""
    u, _, vt = np.linalg.svd(matrix)
    rotation = u @ vt
    if np.linalg.det(rotation) < 0:
        u[:, -1] *= -1.0
        rotation = u @ vt
    return rotation


# ---------------------------------------------------------------------------------------------- poses

@dataclass
class JointPose:
    """Every joint's local transform, decomposed as UsdSkel animations store them.

    Attributes:
        rotations: (joint_count, 4) float64 unit quaternions (x, y, z, w), joint-to-parent.
        translations: (joint_count, 3) float64, the joint's origin in its parent's frame (scene units).
        scales: (joint_count, 3) float64 (carried through, never solved).
    """

    rotations: np.ndarray
    translations: np.ndarray
    scales: np.ndarray

    @classmethod
    def from_local_transforms(cls, local: np.ndarray) -> JointPose:
        """Decompose row-vector ``diag(s) R T`` local transforms (joint_count, 4, 4) (UsdSkel's order;
        shear, which UsdSkel cannot author either, is dropped by the polar factor)."""
        local = np.asarray(local, dtype=np.float64).reshape(-1, 4, 4)
        linear = local[:, :3, :3]
        scales = np.linalg.norm(linear, axis=2)
        if np.any(scales < 1e-12):
            raise InputError("pose: a joint's local transform has a zero scale")
        rows = linear / scales[:, :, None]
        flipped = np.linalg.det(rows) < 0
        scales[flipped, 0] *= -1.0
        rows[flipped, 0] *= -1.0
        rotations = np.stack([_nearest_rotation(r.T) for r in rows])  # row-vector R -> column-vector R^T
        return cls(matrix_to_quat(rotations), local[:, 3, :3].copy(), scales)

    @classmethod
    def from_skel_transforms(cls, joint_skel: np.ndarray, parents: np.ndarray) -> JointPose:
        """From joint-to-skeleton transforms (joint_count, 4, 4) row-vector: local = skel_j inv(skel_parent)."""
        joint_skel = np.asarray(joint_skel, dtype=np.float64)
        local = joint_skel.copy()
        for j, p in enumerate(parents):
            if p >= 0:
                local[j] = joint_skel[j] @ np.linalg.inv(joint_skel[p])
        return cls.from_local_transforms(local)

    @property
    def joint_count(self) -> int:
        return len(self.rotations)

    def copy(self) -> JointPose:
        return JointPose(self.rotations.copy(), self.translations.copy(), self.scales.copy())

    def to_local_transforms(self) -> np.ndarray:
        """(joint_count, 4, 4) row-vector local transforms ``diag(s) R T``."""
        rotation_rows = np.swapaxes(quat_to_matrix(self.rotations), 1, 2)
        local = np.zeros((self.joint_count, 4, 4))
        local[:, :3, :3] = self.scales[:, :, None] * rotation_rows
        local[:, 3, :3] = self.translations
        local[:, 3, 3] = 1.0
        return local

    def to_skel_transforms(self, parents: np.ndarray) -> np.ndarray:
        """(joint_count, 4, 4) row-vector joint-to-skeleton transforms (parents before children)."""
        local = self.to_local_transforms()
        skel = np.empty_like(local)
        for j, p in enumerate(parents):
            skel[j] = local[j] if p < 0 else local[j] @ skel[p]
        return skel


def _parent_world(pose: JointPose, parents: np.ndarray, joint: int, skel_to_world: np.ndarray):
    """World frame (linear (3, 3), origin (3,)) of ``joint``'s parent, column-vector; the skeleton's own
    space for a root."""
    world = np.asarray(skel_to_world, dtype=np.float64).T  # row-vector -> column-vector
    linear, origin = world[:3, :3].copy(), world[:3, 3].copy()
    ancestors = []
    p = int(parents[joint])
    while p >= 0:
        ancestors.append(p)
        p = int(parents[p])
    rotations = quat_to_matrix(pose.rotations[ancestors]) if ancestors else np.zeros((0, 3, 3))
    for index in range(len(ancestors) - 1, -1, -1):
        a = ancestors[index]
        origin = origin + linear @ pose.translations[a]
        linear = linear @ rotations[index] @ np.diag(pose.scales[a])
    return linear, origin


def chain_world(pose: JointPose, chain, parent_linear: np.ndarray, parent_origin: np.ndarray):
    """World positions (K, 3) and linear frames (K, 3, 3) of the chain joints (column-vector FK)."""
    rotations = quat_to_matrix(pose.rotations[chain])
    positions = np.empty((len(chain), 3))
    frames = np.empty((len(chain), 3, 3))
    linear, origin = parent_linear, parent_origin
    for k, j in enumerate(chain):
        origin = origin + linear @ pose.translations[j]
        linear = linear @ rotations[k] @ np.diag(pose.scales[j])
        positions[k], frames[k] = origin, linear
    return positions, frames


class _Projector:
    """The camera's projection with its world-to-camera matrix computed once (the solver projects a
    few points thousands of times)."""

    def __init__(self, camera: SketchCamera, axis: str = "view_ray"):
        self.camera = camera
        self.world_to_camera = np.linalg.inv(camera.camera_to_world)
        self.position = camera.position
        self.forward = camera.forward
        self.perspective = camera.perspective
        self.axis = axis

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cam = points @ self.world_to_camera[:3, :3].T + self.world_to_camera[:3, 3]
        depth = -cam[:, 2]
        if self.perspective:
            x, y = cam[:, 0] / depth, cam[:, 1] / depth
        else:
            x, y = cam[:, 0], cam[:, 1]
        c = self.camera
        return np.stack([c.cx + c.fx * x, c.cy - c.fy * y], axis=1), depth

    def ray(self, pixel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        origins, directions = self.camera.rays(pixel[None, :])
        return origins[0], directions[0]

    def view_axis(self, point: np.ndarray) -> np.ndarray:
        """Unit rotation axis of the greedy solve through ``point``: the view ray (away from the camera), or
        the camera's forward axis when :attr:`axis` is ``"forward"`` (and always for an orthographic camera,
        where the two coincide)."""
        if not self.perspective or self.axis == "forward":
            return self.forward
        axis = point - self.position
        return axis / np.linalg.norm(axis)


# ---------------------------------------------------------------------------------------------- options

@dataclass(frozen=True)
class StretchOptions:
    """Optional bone stretch (SKETCH.md 4.3.1 step 6): per-bone factor on the child's local translation,
    clamped to [min, max] relative to the operation's input; ``weight`` < 1 softens it
    (``sigma <- 1 + weight (sigma - 1)``)."""

    enabled: bool = False
    min: float = 0.5
    max: float = 2.0
    weight: float = 1.0


@dataclass(frozen=True)
class PoseOptions:
    """Options of one pose operation (SKETCH.md 7.1 ``options``).

    Attributes:
        correspondence: ``frame`` (default), ``absolute`` or ``offset`` (:data:`CORRESPONDENCES`).
        parameterization: ``closest`` (s_k = closest point on the baseline, then cummax) or ``proportional``.
        depth: ``view_plane`` (default) or ``sphere`` (:data:`DEPTH_MODES`).
        axis: ``view_plane``'s rotation axis through the proximal joint (:data:`AXES`). Default
            ``forward``, a deliberate deviation from SKETCH.md 4.3.1's view ray: a turn about the camera's
            forward axis keeps every point's view depth exactly, so the projected length of a bone at
            one depth is kept too, which the strokes' arc-length correspondence assumes. Measured on the
            7-joint chain of tests/test_sketch_pose.py (1 unit bones, 1280x720, vertical fov 0.8 rad,
            camera 9 units away, fronto-parallel, in-plane target pose), largest joint error against
            the target: forward 0.033 px greedy (depth change 0), view ray 1.09 px greedy and 0.58 px
            after least squares (depth change 0.034 units); 14 units away: 0.021 px against
            0.29 / 0.16 px. ``view_ray`` is the spec's form. For orthographic cameras the two coincide.
        stretch: :class:`StretchOptions`.
        solver: ``greedy`` or ``lm`` (default; greedy then least squares). Least squares refines the
            ``view_plane`` solve only: ``sphere`` lands each reachable joint on its target's ray exactly.
        max_nfev: least-squares function-evaluation budget.
        tol_px: the solve counts as converged when every joint is this close to its target (reported).
        samples: dense samples per stroke.
        regularization: lambda_r of the least-squares angle regulariser, px^2 / rad^2.
        stretch_regularization: lambda_s of the log-stretch regulariser, px^2.
        move_root: translate the chain root in the view plane onto its own target at constant depth
            (SKETCH.md 4.2.4; a change of the root's local translation), instead of keeping it fixed.
    """

    correspondence: str = "frame"
    parameterization: str = "closest"
    depth: str = "view_plane"
    axis: str = "forward"
    stretch: StretchOptions = field(default_factory=StretchOptions)
    solver: str = "lm"
    max_nfev: int = 100
    tol_px: float = 0.05
    samples: int = SOLVER_SAMPLES
    regularization: float = 1e-3
    stretch_regularization: float = 1.0
    move_root: bool = False

    def __post_init__(self):
        for name, allowed in (("correspondence", CORRESPONDENCES), ("depth", DEPTH_MODES), ("solver", SOLVERS),
                              ("parameterization", ("closest", "proportional")), ("axis", AXES)):
            if getattr(self, name) not in allowed:
                raise InputError(f"options.{name}: {getattr(self, name)!r} is not one of {', '.join(allowed)}")
        s = self.stretch
        if not (0.0 < s.min <= 1.0 <= s.max) or not (0.0 <= s.weight <= 1.0):
            raise InputError(f"options.stretch: expected 0 < min <= 1 <= max and weight in [0, 1], got "
                             f"min={s.min}, max={s.max}, weight={s.weight}")


@dataclass
class PoseResult:
    """The solve of one pose operation (SKETCH.md 4.3.4).

    Attributes:
        chain: (K,) int joint indices, root side first.
        chain_names: the joints' paths.
        pose: the whole skeleton's pose after the solve (:class:`JointPose`).
        input_pose: the pose it started from.
        rotations: (K, 4) float64 new local rotations (x, y, z, w) of the chain joints.
        translations: (K, 3) float64 new local translations of the chain joints.
        stretch: (K,) float64 factor on each chain joint's local translation (1 for the root and rigid bones).
        targets_px: (K, 2) float64 joint targets on the offset stroke, pixels (row 0: the root's own
            projection unless ``move_root``).
        joints_px: (K, 2) float64 projected chain joints after the solve.
        residual_px: (K,) float64 ``|joints_px - targets_px|`` (0 for the root unless ``move_root``).
        parameters: the solve's parameters (view-axis angle per bone, radians, then log stretch per bone
            when stretching; empty for ``sphere``): the next solve's warm start.
        metrics: SKETCH.md 9.1 (``joint_px_mean/max``, ``curve_px_mean/max``, ``bone_len_change_max``,
            ``depth_change_max``, ``iterations``, ``runtime_ms``, ``selected_chain``, ``converged``).
    """

    chain: np.ndarray
    chain_names: list[str]
    pose: JointPose
    input_pose: JointPose
    rotations: np.ndarray
    translations: np.ndarray
    stretch: np.ndarray
    targets_px: np.ndarray
    joints_px: np.ndarray
    residual_px: np.ndarray
    parameters: np.ndarray
    metrics: dict = field(default_factory=dict)

    def residuals_by_joint(self) -> dict[str, float]:
        """Residual per chain joint in pixels, by joint path (the CLI's ``--json``)."""
        return {name: float(r) for name, r in zip(self.chain_names, self.residual_px, strict=True)}


# ---------------------------------------------------------------------------------------------- correspondence

def _closest_parameters(polyline: np.ndarray, sigma: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Normalised arc length (m,) of the closest point on ``polyline`` (n, 2) to each of ``points`` (m, 2)."""
    a, ab = polyline[:-1], np.diff(polyline, axis=0)
    length2 = np.maximum(ab[:, 0] ** 2 + ab[:, 1] ** 2, 1e-300)
    # Components kept apart: (m, n) arrays, several times faster than einsum over (m, n, 2).
    dx, dy = points[:, 0:1] - a[None, :, 0], points[:, 1:2] - a[None, :, 1]
    t = np.clip((dx * ab[:, 0] + dy * ab[:, 1]) / length2, 0.0, 1.0)
    segment = np.argmin((dx - t * ab[:, 0]) ** 2 + (dy - t * ab[:, 1]) ** 2, axis=1)
    rows = np.arange(len(points))
    return sigma[segment] + t[rows, segment] * (sigma[segment + 1] - sigma[segment])


def _polyline_samples(polyline: np.ndarray, count: int) -> np.ndarray:
    """``count`` points at uniform arc length along a polyline (k, 2) (its points when it has no length)."""
    return resample_polyline(polyline, count=count)[0] if np.ptp(polyline, axis=0).max() > 0 else polyline


def _curve_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Symmetric mean and max closest-point distance between two dense polylines (pixels)."""
    squared = (a[:, 0:1] - b[None, :, 0]) ** 2 + (a[:, 1:2] - b[None, :, 1]) ** 2
    both = np.sqrt(np.concatenate([squared.min(axis=1), squared.min(axis=0)]))
    return float(both.mean()), float(both.max())


def joint_parameters(baseline: np.ndarray, sigma: np.ndarray, joints_px: np.ndarray, *,
                     parameterization: str = "closest") -> np.ndarray:
    """Arc-length parameters s_k (K,) of the projected chain joints on the baseline (SKETCH.md 4.2.2):
    the closest point, made non-decreasing along the chain; or ``proportional`` to the cumulative
    projected bone length."""
    if parameterization == "proportional":
        cumulative = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(joints_px, axis=0), axis=1))])
        return cumulative / cumulative[-1] if cumulative[-1] > 0 else np.linspace(0.0, 1.0, len(joints_px))
    return np.maximum.accumulate(_closest_parameters(baseline, sigma, joints_px))


def _at(polyline: np.ndarray, sigma: np.ndarray, s: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(s, sigma, polyline[:, 0]), np.interp(s, sigma, polyline[:, 1])], axis=1)


def joint_targets(baseline: np.ndarray, offset: np.ndarray, sigma: np.ndarray, joints_px: np.ndarray, *,
                  correspondence: str = "frame", parameterization: str = "closest") -> tuple[np.ndarray, np.ndarray]:
    """Targets t_k (K, 2) pixels of the projected chain joints ``joints_px`` (K, 2) (SKETCH.md 4.2.3) and
    their parameters s_k (K,). ``baseline`` and ``offset`` are dense (M, 2) samples at the same
    normalised arc lengths ``sigma`` (M,), the offset oriented like the baseline."""
    s = joint_parameters(baseline, sigma, joints_px, parameterization=parameterization)
    on_baseline, on_offset = _at(baseline, sigma, s), _at(offset, sigma, s)
    if correspondence == "absolute":
        return on_offset, s
    if correspondence == "offset":
        return joints_px + (on_offset - on_baseline), s
    tangent_b, normal_b = polyline_frame(baseline)
    tangent_o, normal_o = polyline_frame(offset)
    tb, nb = _unit(_at(tangent_b, sigma, s)), _unit(_at(normal_b, sigma, s))
    to, no = _unit(_at(tangent_o, sigma, s)), _unit(_at(normal_o, sigma, s))
    relative = joints_px - on_baseline
    along = np.einsum("ij,ij->i", relative, tb)
    across = np.einsum("ij,ij->i", relative, nb)
    return on_offset + along[:, None] * to + across[:, None] * no, s


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return np.where(n > 0, v / np.where(n > 0, n, 1.0), 0.0)


# ---------------------------------------------------------------------------------------------- solvers

class _ChainState:
    """A chain being solved: the pose (chain joints' local rotations and translations edited in place)
    and the fixed frame above its root."""

    def __init__(self, pose: JointPose, parents: np.ndarray, chain: np.ndarray, skel_to_world: np.ndarray):
        self.pose = pose.copy()
        self.chain = np.asarray(chain, dtype=np.int64)
        self.parent_linear, self.parent_origin = _parent_world(pose, parents, int(chain[0]), skel_to_world)
        self.input_translations = pose.translations[self.chain].copy()
        self.stretch = np.ones(len(chain))
        self.rotation = quat_to_matrix(pose.rotations[self.chain])

    def world(self):
        positions = np.empty((len(self.chain), 3))
        frames = np.empty((len(self.chain), 3, 3))
        linear, origin = self.parent_linear, self.parent_origin
        for k, j in enumerate(self.chain):
            origin = origin + linear @ self.pose.translations[j]
            linear = linear @ self.rotation[k] @ np.diag(self.pose.scales[j])
            positions[k], frames[k] = origin, linear
        return positions, frames

    def parent_frame(self, frames: np.ndarray, k: int) -> np.ndarray:
        return self.parent_linear if k == 0 else frames[k - 1]

    def turn(self, k: int, world_rotation: np.ndarray, frames: np.ndarray) -> None:
        """Turn bone k (the subtree of chain joint k) by a world rotation about joint k."""
        parent = self.parent_frame(frames, k)
        local = np.linalg.solve(parent, world_rotation @ parent @ self.rotation[k])
        self.rotation[k] = _nearest_rotation(local)

    def set_stretch(self, k: int, factor: float) -> None:
        """Bone k's stretch: chain joint k + 1's local translation = factor x its input translation."""
        self.stretch[k + 1] = factor
        self.pose.translations[self.chain[k + 1]] = factor * self.input_translations[k + 1]

    def move_root(self, projector: _Projector, pixel: np.ndarray, depth: float) -> None:
        """Put chain joint 0 under ``pixel`` at view ``depth`` (its local translation changes)."""
        goal = projector.camera.unproject(pixel[None, :], depth)[0]
        translation = np.linalg.solve(self.parent_linear, goal - self.parent_origin)
        self.pose.translations[self.chain[0]] = translation
        self.input_translations[0] = translation

    def finish(self) -> JointPose:
        self.pose.rotations[self.chain] = matrix_to_quat(self.rotation)
        return self.pose


def _closest_on_ray(origin: np.ndarray, direction: np.ndarray, line_origin: np.ndarray, line_direction: np.ndarray):
    """Parameter lambda on ``line_origin + lambda line_direction`` of its closest approach to the ray
    (a 2x2 solve; None when they are parallel)."""
    w = line_origin - origin
    a, b, c = line_direction @ line_direction, line_direction @ direction, direction @ direction
    d, e = line_direction @ w, direction @ w
    denominator = a * c - b * b
    if abs(denominator) < 1e-14 * a * c:
        return None
    return (b * e - c * d) / denominator


def _clamped_stretch(current: float, factor: float, stretch: StretchOptions) -> float:
    wanted = current * factor
    wanted = 1.0 + stretch.weight * (wanted - 1.0)
    return float(np.clip(wanted, stretch.min, stretch.max))


def solve_view_plane(state: _ChainState, projector: _Projector, targets: np.ndarray, stretch: StretchOptions,
                     *, max_passes: int = MAX_PASSES) -> tuple[np.ndarray, int]:
    """Greedy view-plane solve (SKETCH.md 4.3.1), in place on ``state``.

    Returns:
        angles: (K - 1,) float64 total turn of each bone about its axis (:attr:`PoseOptions.axis`), radians.
        passes: greedy passes run, over all bones.
    """
    bones = len(state.chain) - 1
    angles = np.zeros(bones)
    passes = 0
    for k in range(bones):
        for _ in range(max_passes):
            positions, frames = state.world()
            pixels, _ = projector.project(positions[k : k + 2])
            current, wanted = pixels[1] - pixels[0], targets[k + 1] - pixels[0]
            theta = float(np.arctan2(current[0] * wanted[1] - current[1] * wanted[0], current @ wanted))
            passes += 1
            changed = abs(theta) >= ANGLE_TOLERANCE
            if changed:
                state.turn(k, rotation_about(projector.view_axis(positions[k]), theta), frames)
                angles[k] += theta
            if stretch.enabled:
                positions, frames = state.world()
                origin, direction = projector.ray(targets[k + 1])
                lam = _closest_on_ray(origin, direction, positions[k], positions[k + 1] - positions[k])
                if lam is not None and lam > 0:
                    factor = _clamped_stretch(state.stretch[k + 1], lam, stretch)
                    if abs(factor - state.stretch[k + 1]) > 1e-12:
                        state.set_stretch(k, factor)
                        changed = True
            if not changed:
                break
    return angles, passes


def solve_sphere(state: _ChainState, projector: _Projector, targets: np.ndarray, stretch: StretchOptions,
                 *, max_passes: int = MAX_PASSES) -> int:
    """Foreshortening solve (SKETCH.md 4.3.2), in place: each bone's child goes onto its target's view ray
    at the bone's length (the root nearest the child's current depth), or the ray's closest point when
    out of reach (then stretched, if enabled). Returns the passes run."""
    passes = 0
    for k in range(len(state.chain) - 1):
        for _ in range(max_passes):
            passes += 1
            positions, frames = state.world()
            head, tail = positions[k], positions[k + 1]
            radius = np.linalg.norm(tail - head)
            origin, direction = projector.ray(targets[k + 1])
            offset = origin - head
            half_b = direction @ offset
            disc = half_b * half_b - (offset @ offset - radius * radius)
            if disc >= 0.0:
                roots = np.array([-half_b - np.sqrt(disc), -half_b + np.sqrt(disc)])
                candidates = origin + roots[:, None] * direction
                depth_now = (tail - projector.position) @ projector.forward
                depths = (candidates - projector.position) @ projector.forward
                goal = candidates[int(np.argmin(np.abs(depths - depth_now)))]
            else:
                goal = origin + max(-half_b, 0.0) * direction
            state.turn(k, rotation_between(tail - head, goal - head), frames)
            done = True
            if stretch.enabled and disc < 0.0 and radius > 0:
                factor = _clamped_stretch(state.stretch[k + 1], np.linalg.norm(goal - head) / radius, stretch)
                if abs(factor - state.stretch[k + 1]) > 1e-12:
                    state.set_stretch(k, factor)
                    done = False
            if done:
                break
    return passes


def view_axis_parameters(state_factory, projector: _Projector, angles: np.ndarray, log_stretch: np.ndarray | None):
    """The chain posed by parameters (SKETCH.md 4.3.3): starting from the input, bone k turns by
    ``angles[k]`` about the view ray through its (already posed) proximal joint, and stretches by
    ``exp(log_stretch[k])``. Returns the :class:`_ChainState`."""
    state = state_factory()
    for k in range(len(angles)):
        if log_stretch is not None:
            state.set_stretch(k, float(np.exp(log_stretch[k])))
        positions, frames = state.world()
        state.turn(k, rotation_about(projector.view_axis(positions[k]), float(angles[k])), frames)
    return state


def refine_least_squares(state_factory, projector: _Projector, targets: np.ndarray, x0_angles: np.ndarray,
                         x0_log_stretch: np.ndarray | None, options: PoseOptions):
    """Global least squares over the view-axis angles (and log stretch) of every bone (SKETCH.md 4.3.3):
    residuals ``pi(X_k) - t_k`` (k >= 1, pixels), ``sqrt(lambda_r) phi`` and ``sqrt(lambda_s) log sigma``;
    ``scipy.optimize.least_squares`` (trf with bounds when stretching, else lm), dense finite-difference
    Jacobian. Returns (state, angles, log_stretch, nfev, njev)."""
    from scipy.optimize import least_squares  # SciPy costs 0.2 s to import: only when asked

    bones = len(x0_angles)
    stretching = x0_log_stretch is not None
    stretch = options.stretch

    def unpack(x):
        return x[:bones], (x[bones:] if stretching else None)

    def residuals(x):
        angles, log_stretch = unpack(x)
        state = view_axis_parameters(state_factory, projector, angles, log_stretch)
        positions, _ = state.world()
        pixels, _ = projector.project(positions[1:])
        parts = [(pixels - targets[1:]).ravel(), np.sqrt(options.regularization) * angles]
        if stretching:
            parts.append(np.sqrt(options.stretch_regularization) * log_stretch)
        return np.concatenate(parts)

    x0 = np.concatenate([x0_angles] + ([x0_log_stretch] if stretching else []))
    if stretching:
        low = np.concatenate([np.full(bones, -np.inf), np.full(bones, np.log(stretch.min))])
        high = np.concatenate([np.full(bones, np.inf), np.full(bones, np.log(stretch.max))])
        x0 = np.clip(x0, low + 1e-12, high - 1e-12)
        fit = least_squares(residuals, x0, bounds=(low, high), method="trf", ftol=1e-10, xtol=1e-12,
                            max_nfev=options.max_nfev)
    else:
        fit = least_squares(residuals, x0, method="lm", ftol=1e-10, xtol=1e-12, max_nfev=max(options.max_nfev, 2))
    angles, log_stretch = unpack(fit.x)
    state = view_axis_parameters(state_factory, projector, angles, log_stretch)
    return state, angles, log_stretch, int(fit.nfev), int(fit.njev or 0)


def solve_chain_pose(
    camera: SketchCamera,
    parents: np.ndarray,
    pose: JointPose,
    chain,
    baseline: np.ndarray,
    offset: np.ndarray,
    sigma: np.ndarray | None = None,
    *,
    skel_to_world: np.ndarray | None = None,
    options: PoseOptions | None = None,
    joint_names: list[str] | None = None,
    warm_start: np.ndarray | None = None,
    targets_px: np.ndarray | None = None,
    device=None,
) -> PoseResult:
    """Solve one pose operation on a chain (SKETCH.md 4.2 and 4.3), from ``pose``.

    Args:
        camera: the view.
        parents: (joint_count,) int parent index per joint, -1 for a root.
        pose: the operation's input pose (never modified).
        chain: (K,) joint indices, each the parent of the next, root side first (K >= 2).
        baseline: (M, 2) dense baseline samples, pixels.
        offset: (M, 2) dense offset samples at the same normalised arc lengths, oriented like the baseline.
        sigma: (M,) normalised arc length of the samples (default: uniform).
        skel_to_world: (4, 4) row-vector skeleton-to-world transform (default identity).
        options: :class:`PoseOptions`.
        joint_names: joint paths, for the result.
        warm_start: the last solution's ``parameters`` for this operation (least-squares start only; a
            converged solve does not depend on it).
        targets_px: (K, 2) joint targets, pixels, computed by the caller (:func:`solve_path_pose` does, for
            a chain hanging off a fixed ancestor); default: from the strokes (SKETCH.md 4.2). The strokes
            still score the curve metrics. Row 0 is replaced by the root's projection unless ``move_root``.
        device: accepted for API uniformity; the solve is host numerics (no kernel).

    Raises:
        InputError: a chain that is not a parent-to-child path, or shorter than 2 joints.
    """
    options = options or PoseOptions()
    chain = np.asarray(chain, dtype=np.int64)
    parents = np.asarray(parents)
    if len(chain) < 2:
        raise InputError(f"chain: needs at least 2 joints (one bone), got {len(chain)}")
    for a, b in itertools.pairwise(chain):
        if int(parents[b]) != int(a):
            raise InputError(f"chain: joint {b} is not a child of joint {a}; give a root-to-tip path")
    baseline = np.asarray(baseline, dtype=np.float64)
    offset = np.asarray(offset, dtype=np.float64)
    if sigma is None:
        sigma = np.linspace(0.0, 1.0, len(baseline))
    skel_to_world = np.eye(4) if skel_to_world is None else np.asarray(skel_to_world, dtype=np.float64)
    names = [joint_names[j] for j in chain] if joint_names is not None else [str(j) for j in chain]
    projector = _Projector(camera, options.axis)

    started = _time.perf_counter()

    positions0, _ = _ChainState(pose, parents, chain, skel_to_world).world()
    joints0_px, depth0 = projector.project(positions0)
    if targets_px is None:
        targets, _ = joint_targets(baseline, offset, sigma, joints0_px, correspondence=options.correspondence,
                                   parameterization=options.parameterization)
    else:
        targets = np.array(targets_px, dtype=np.float64).reshape(len(chain), 2)
    if not options.move_root:
        targets[0] = joints0_px[0]  # the chain root stays where it is (SKETCH.md 4.2.4)

    def fresh():
        """The chain at the input pose (its root already moved with ``move_root``): every solve's start."""
        start = _ChainState(pose, parents, chain, skel_to_world)
        if options.move_root:
            start.move_root(projector, targets[0], depth0[0])
        return start

    state = fresh()
    correspondence_ms = (_time.perf_counter() - started) * 1e3

    solve_started = _time.perf_counter()
    iterations: dict = {}
    if options.depth == "sphere":
        iterations["sphere_passes"] = solve_sphere(state, projector, targets, options.stretch)
        angles = None
    else:
        angles, iterations["greedy_passes"] = solve_view_plane(state, projector, targets, options.stretch)
    log_stretch = np.log(state.stretch[1:]) if options.stretch.enabled else None
    greedy_ms = (_time.perf_counter() - solve_started) * 1e3
    parameters = np.concatenate([angles, log_stretch]) if angles is not None and log_stretch is not None else angles
    lm_ms = 0.0
    if options.solver == "lm" and options.depth == "view_plane":
        lm_started = _time.perf_counter()
        x0_angles, x0_log = angles, log_stretch
        bones = len(chain) - 1
        if warm_start is not None and len(warm_start) == len(parameters):
            x0_angles = np.asarray(warm_start[:bones], dtype=np.float64)
            x0_log = np.asarray(warm_start[bones:], dtype=np.float64) if log_stretch is not None else None
        state, angles, log_stretch, nfev, njev = refine_least_squares(fresh, projector, targets, x0_angles, x0_log, options)
        iterations.update(nfev=nfev, njev=njev)
        parameters = np.concatenate([angles] + ([log_stretch] if log_stretch is not None else []))
        lm_ms = (_time.perf_counter() - lm_started) * 1e3

    positions, _ = state.world()
    joints_px, depth = projector.project(positions)
    solved = state.finish()
    residual = np.linalg.norm(joints_px - targets, axis=1)
    if not options.move_root:
        residual[0] = 0.0
    length_in = np.linalg.norm(np.diff(positions0, axis=0), axis=1)
    length_out = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    metrics = {
        "joint_px_mean": float(residual[1:].mean()),
        "joint_px_max": float(residual[1:].max()),
        "bone_len_change_max": float(np.max(np.abs(length_out / np.maximum(length_in, 1e-300) - 1.0))),
        "depth_change_max": float(np.max(np.abs(depth - depth0))),
        "iterations": iterations,
        "runtime_ms": {"correspondence": correspondence_ms, "greedy": greedy_ms, "least_squares": lm_ms,
                       "solve": greedy_ms + lm_ms},
        "selected_chain": names,
        "converged": bool(residual[1:].max() <= options.tol_px),
        **_curve_metrics(baseline, offset, sigma, joints0_px, joints_px, options),
    }
    return PoseResult(
        chain=chain, chain_names=names, pose=solved, input_pose=pose,
        rotations=solved.rotations[chain].copy(), translations=solved.translations[chain].copy(),
        stretch=state.stretch.copy(), targets_px=targets, joints_px=joints_px, residual_px=residual,
        parameters=np.zeros(0) if parameters is None else np.asarray(parameters, dtype=np.float64),
        metrics=metrics,
    )


def _stroke_part(baseline: np.ndarray, offset: np.ndarray, sigma: np.ndarray, start: float, stop: float, count: int):
    """The strokes between normalised arc lengths ``start`` and ``stop`` (``stop < start`` walks them
    backwards), resampled to ``count`` samples at uniform parameter: ``(baseline (count, 2), offset
    (count, 2), sigma (count,))`` with sigma renormalised to [0, 1] (SKETCH.md 4.1 B.4: each sub-chain
    gets the matching part of B and O, arc length growing away from the common ancestor)."""
    s = start + (stop - start) * np.linspace(0.0, 1.0, count)
    return _at(baseline, sigma, s), _at(offset, sigma, s), np.linspace(0.0, 1.0, count)


def solve_path_pose(
    camera: SketchCamera,
    parents: np.ndarray,
    pose: JointPose,
    path,
    ancestor: int,
    baseline: np.ndarray,
    offset: np.ndarray,
    sigma: np.ndarray | None = None,
    *,
    skel_to_world: np.ndarray | None = None,
    options: PoseOptions | None = None,
    joint_names: list[str] | None = None,
    warm_start: np.ndarray | None = None,
    device=None,
) -> PoseResult:
    """Solve one pose operation on a tree path through a lowest common ancestor (SKETCH.md 4.1 B.4), e.g.
    hand -> chest -> other hand.

    The path is split at the ancestor into two monotone sub-chains, each anchored there; the strokes are
    split at the ancestor's arc-length parameter ``s_a`` (SKETCH.md 4.2.2 over the whole path, so every
    joint before the ancestor has ``s <= s_a`` and every one after ``s >= s_a``), and each sub-chain's part
    is walked away from the ancestor. Each sub-chain's targets come from its own part (4.2.3); the two are
    solved one after the other by :func:`solve_chain_pose`.

    The ancestor stays fixed, rotation included: its rotation drives the first bone of *both* sub-chains,
    so turning it for one would drag the other. The bones from the ancestor to its two path children keep
    their input direction (with stretch enabled each may change length, which moves only its own child);
    those children are the roots of the chains solved. With
    ``move_root`` the ancestor is translated in the view plane at constant depth onto its target on the
    whole strokes first, carrying both branches.

    Args:
        camera, parents, pose, skel_to_world, options, joint_names, device: as :func:`solve_chain_pose`.
        path: (P,) joint indices in stroke order, consecutive joints parent and child, up to ``ancestor``
            and down again (:attr:`~warpdeform.sketch.chain.ChainSelection.joints` of a split selection).
        ancestor: the lowest common ancestor of the path's ends, an interior joint of ``path``.
        baseline, offset: (M, 2) dense strokes, pixels, drawn from ``path[0]``'s end to ``path[-1]``'s.
        sigma: (M,) their normalised arc length (default uniform).
        warm_start: the last solution's ``parameters`` (both sub-solves', concatenated).

    Returns:
        A :class:`PoseResult` over the whole path in stroke order (``chain``, ``targets_px``, ``joints_px``,
        ``residual_px``, ``stretch`` per path joint; the ancestor's residual is 0 unless ``move_root``);
        ``parameters`` the sub-solves' concatenated; ``metrics`` combined (maxima, means over the path's
        joints, iterations and runtimes summed, ``sub_chains`` the solved joint paths).

    Raises:
        InputError: ``path`` is not such a path.
    """
    options = options or PoseOptions()
    path = np.asarray(path, dtype=np.int64)
    parents = np.asarray(parents)
    if ancestor not in path[1:-1]:
        raise InputError(f"chain: joint {ancestor} is not an interior common ancestor of the path")
    i = int(np.flatnonzero(path == ancestor)[0])
    for k, (a, b) in enumerate(itertools.pairwise(path)):
        if int(parents[a if k < i else b]) != int(b if k < i else a):
            raise InputError(f"chain: the path does not go up to joint {ancestor} and down again at {a} -> {b}")
    baseline = np.asarray(baseline, dtype=np.float64)
    offset = np.asarray(offset, dtype=np.float64)
    sigma = np.linspace(0.0, 1.0, len(baseline)) if sigma is None else np.asarray(sigma, dtype=np.float64)
    skel_to_world = np.eye(4) if skel_to_world is None else np.asarray(skel_to_world, dtype=np.float64)
    names = [joint_names[j] for j in path] if joint_names is not None else [str(j) for j in path]
    projector = _Projector(camera, options.axis)

    def project_path(current: JointPose) -> tuple[np.ndarray, np.ndarray]:
        return projector.project(_joint_world(current, parents, path, skel_to_world))

    joints0_px, depth0 = project_path(pose)
    whole_targets, s = joint_targets(baseline, offset, sigma, joints0_px, correspondence=options.correspondence,
                                     parameterization=options.parameterization)
    split_at = float(s[i])
    current = pose
    if options.move_root:
        state = _ChainState(pose, parents, np.array([ancestor]), skel_to_world)
        state.move_root(projector, whole_targets[i], float(depth0[i]))
        current = state.finish()
    sub_options = replace(options, move_root=False)
    halves = [(path[: i + 1][::-1], split_at, 0.0), (path[i:], split_at, 1.0)]
    bones = [len(half) - 2 for half, _, _ in halves]
    per_bone = 0 if options.depth == "sphere" else (2 if options.stretch.enabled else 1)
    warm = [None, None]
    if warm_start is not None and len(warm_start) == per_bone * sum(b for b in bones if b > 0):
        cut = per_bone * max(bones[0], 0)
        warm = [np.asarray(warm_start[:cut]), np.asarray(warm_start[cut:])]
    targets = np.array(joints0_px)
    stretch = np.ones(len(path))
    parameters, results = [], []
    for h, (half, start, stop) in enumerate(halves):
        order = np.arange(i, -1, -1) if h == 0 else np.arange(i, len(path))  # path positions of ``half``
        part_b, part_o, part_sigma = _stroke_part(baseline, offset, sigma, start, stop, len(baseline))
        # Targets from the input pose's projection, as solve_chain_pose does: the baseline was drawn over it
        # (not over the pose move_root or the other half's solve left).
        anchored, _ = joint_targets(part_b, part_o, part_sigma, joints0_px[order],
                                    correspondence=options.correspondence, parameterization=options.parameterization)
        targets[order[1:]] = anchored[1:]
        if options.stretch.enabled:
            # The ancestor's bone may still stretch: that moves only this side's child joint.
            current, stretch[order[1]] = _stretch_bone(current, parents, half[0], half[1], projector, anchored[1],
                                                       options.stretch, skel_to_world)
        if len(half) < 3:
            continue  # only the ancestor's own bone on this side: no rotation to solve
        # The ancestor's bone keeps its direction, so the solved chain starts at its child (a fixed root).
        result = solve_chain_pose(camera, parents, current, half[1:], part_b, part_o, part_sigma,
                                  skel_to_world=skel_to_world, options=sub_options, joint_names=joint_names,
                                  warm_start=warm[h], targets_px=anchored[1:], device=device)
        current = result.pose
        stretch[order[2:]] = result.stretch[1:]
        parameters.append(result.parameters)
        results.append(result)
    joints_px, depth = project_path(current)
    if options.move_root:
        targets[i] = whole_targets[i]
    else:
        targets[i] = joints0_px[i]
    residual = np.linalg.norm(joints_px - targets, axis=1)
    if not options.move_root:
        residual[i] = 0.0
    movable = np.ones(len(path), dtype=bool)
    movable[i] = options.move_root
    length_in = np.linalg.norm(np.diff(_joint_world(pose, parents, path, skel_to_world), axis=0), axis=1)
    length_out = np.linalg.norm(np.diff(_joint_world(current, parents, path, skel_to_world), axis=0), axis=1)
    iterations: dict = {}
    runtime = {"correspondence": 0.0, "greedy": 0.0, "least_squares": 0.0, "solve": 0.0}
    for result in results:
        for key, value in result.metrics["iterations"].items():
            iterations[key] = iterations.get(key, 0) + value
        for key in runtime:
            runtime[key] += result.metrics["runtime_ms"][key]
    metrics = {
        "joint_px_mean": float(residual[movable].mean()),
        "joint_px_max": float(residual[movable].max()),
        "bone_len_change_max": float(np.max(np.abs(length_out / np.maximum(length_in, 1e-300) - 1.0))),
        "depth_change_max": float(np.max(np.abs(depth - depth0))),
        "iterations": iterations,
        "runtime_ms": runtime,
        "selected_chain": names,
        "sub_chains": [r.chain_names for r in results],
        "converged": bool(residual[movable].max() <= options.tol_px),
        "curve_px_mean": float(np.mean([r.metrics["curve_px_mean"] for r in results])) if results else 0.0,
        "curve_px_max": float(max([r.metrics["curve_px_max"] for r in results], default=0.0)),
    }
    return PoseResult(
        chain=path, chain_names=names, pose=current, input_pose=pose,
        rotations=current.rotations[path].copy(), translations=current.translations[path].copy(),
        stretch=stretch, targets_px=targets, joints_px=joints_px, residual_px=residual,
        parameters=np.concatenate(parameters) if parameters else np.zeros(0), metrics=metrics,
    )


def _stretch_bone(pose: JointPose, parents: np.ndarray, joint: int, child: int, projector: _Projector,
                  target: np.ndarray, stretch: StretchOptions, skel_to_world: np.ndarray) -> tuple[JointPose, float]:
    """The bone ``joint -> child`` stretched, direction kept, so ``child`` comes closest to the view ray of
    ``target`` (pixels) (SKETCH.md 4.3.1 step 6, clamped and softened as :class:`StretchOptions` says).
    Returns (the new pose, the factor on the child's translation; 1 when the ray is parallel or behind)."""
    head, tail = _joint_world(pose, parents, [joint, child], skel_to_world)
    origin, direction = projector.ray(np.asarray(target, dtype=np.float64))
    lam = _closest_on_ray(origin, direction, head, tail - head)
    if lam is None or lam <= 0:
        return pose, 1.0
    factor = _clamped_stretch(1.0, lam, stretch)
    stretched = pose.copy()
    stretched.translations[child] = factor * pose.translations[child]
    return stretched, factor


def _joint_world(pose: JointPose, parents: np.ndarray, joints, skel_to_world: np.ndarray) -> np.ndarray:
    """World positions (n, 3) of ``joints`` in ``pose`` (column-vector FK from the skeleton's roots)."""
    return np.array([chain_world(pose, [int(j)], *_parent_world(pose, parents, int(j), skel_to_world))[0][0]
                     for j in joints])


def _curve_metrics(baseline, offset, sigma, joints0_px, joints_px, options: PoseOptions) -> dict:
    """SKETCH.md 9.1 ``curve_px_mean/max``: the solved chain's projected polyline (200 samples) against the
    *transferred target curve*, the input chain's projected polyline (200 samples) carried to the offset
    stroke by the operation's own correspondence (for ``absolute``: the offset stroke between the chain's
    ends). Scored this way, a stroke drawn along a limb's outline is not charged its distance from the bones."""
    before = _polyline_samples(joints0_px, CURVE_SAMPLES)
    transferred, _ = joint_targets(baseline, offset, sigma, before, correspondence=options.correspondence,
                                   parameterization="closest")
    mean, worst = _curve_distance(_polyline_samples(joints_px, CURVE_SAMPLES), transferred)
    return {"curve_px_mean": mean, "curve_px_max": worst}


def dense_strokes(baseline_points: np.ndarray, offset_points: np.ndarray, samples: int = SOLVER_SAMPLES):
    """Baseline and offset polylines (pixels) resampled to ``samples`` at uniform arc length, the offset
    oriented like the baseline: ``(baseline (M, 2), offset (M, 2), sigma (M,))``. For callers holding raw
    polylines rather than :class:`~warpdeform.sketch.strokes.Stroke` objects."""
    b, sigma = resample_polyline(np.asarray(baseline_points, dtype=np.float64), count=samples)
    o, _ = resample_polyline(np.asarray(offset_points, dtype=np.float64), count=samples)
    return b, orient_offset(b, o), sigma

