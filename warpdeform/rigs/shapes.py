"""Building blocks of the generated rigs: row-vector transforms, quaternions (x, y, z, w) and tube meshes."""

from __future__ import annotations

import numpy as np

__all__ = ["quat_axis_angle", "quat_multiply", "rotation_matrix", "smoothstep", "translation_matrix", "tube_mesh"]


def translation_matrix(offset) -> np.ndarray:
    """Row-vector 4x4 translation."""
    m = np.eye(4)
    m[3, :3] = offset
    return m


def rotation_matrix(axis, angle: float) -> np.ndarray:
    """Row-vector 4x4 rotation by ``angle`` radians about ``axis`` (right-handed)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    x, y, z = axis
    c, s = np.cos(angle), np.sin(angle)
    column = np.array([
        [c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
        [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
        [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)],
    ])
    m = np.eye(4)
    m[:3, :3] = column.T
    return m


def quat_axis_angle(axis, angle: float) -> np.ndarray:
    """Quaternion (x, y, z, w) of a rotation by ``angle`` radians about ``axis``."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([np.sin(angle / 2) * axis, [np.cos(angle / 2)]])


def quat_multiply(a, b):
    """Hamilton product a * b of quaternions (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])


def tube_mesh(x_positions: np.ndarray, radius_y: np.ndarray, radius_z: np.ndarray, segments: int, *, caps: bool = True):
    """A tube along +x with elliptic rings, as quads plus one n-gon cap per end.

    Returns:
        points (rings * segments, 3) float64, face_vertex_counts, face_vertex_indices (int32),
        and the outward radial direction of every point (its smooth normal ignoring taper).
    """
    rings = len(x_positions)
    angle = 2.0 * np.pi * np.arange(segments) / segments
    cy, sz = np.cos(angle), np.sin(angle)
    points = np.zeros((rings, segments, 3))
    points[..., 0] = x_positions[:, None]
    points[..., 1] = radius_y[:, None] * cy[None]
    points[..., 2] = radius_z[:, None] * sz[None]
    radial = np.zeros((rings, segments, 3))
    radial[..., 1] = cy[None] / radius_y[:, None]
    radial[..., 2] = sz[None] / radius_z[:, None]
    radial /= np.linalg.norm(radial, axis=2, keepdims=True)
    ring = np.arange(rings - 1)[:, None]
    seg = np.arange(segments)[None, :]
    a = ring * segments + seg
    b = ring * segments + (seg + 1) % segments
    quads = np.stack([a, b, b + segments, a + segments], axis=-1).reshape(-1, 4)
    counts = [np.full(len(quads), 4)]
    indices = [quads.ravel()]
    if caps:
        # Caps face outwards: the start cap winds backwards, the end cap forwards (right-handed).
        counts += [np.array([segments]), np.array([segments])]
        indices += [np.arange(segments)[::-1], (rings - 1) * segments + np.arange(segments)]
    return (
        points.reshape(-1, 3),
        np.concatenate(counts).astype(np.int32),
        np.concatenate(indices).astype(np.int32),
        radial.reshape(-1, 3),
    )


def smoothstep(x):
    """3x^2 - 2x^3 of x clamped to [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)
