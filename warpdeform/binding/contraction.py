"""Mesh contraction (Au et al.; METHOD.md 5.4) for the ``contract`` binding mode.

Owns: :func:`contract_mesh`: host NumPy, with SciPy's sparse LU for the solves. The cotangent Laplacian
stays written out: libigl's ``cotmatrix`` does not cap the weights of collapsing triangles as METHOD.md
5.4 asks, so swapping it in would change the bindings.
"""

from __future__ import annotations

import numpy as np

__all__ = ["contract_mesh"]


def contract_mesh(points, triangles, *, max_iterations: int = 60, area_ratio: float = 1e-6) -> np.ndarray:
    """Au et al.'s mesh contraction (METHOD.md 5.4).

    Each iteration solves, in least squares, [W_L L; W_H] X = [0; W_H X_prev] through its normal
    equations with SciPy's sparse LU, L the cotangent Laplacian of the current mesh (weights capped for
    collapsing triangles); W_L starts at 1e-3 sqrt(mean face area) and doubles, W_H_i = sqrt(A_i^0 / A_i).
    Iterations whose step would move no vertex by more than 1e-4 of the mesh diagonal are skipped without
    a solve (the unnormalised Laplacian makes the first ~20 doublings idle on typical meshes). Stops when
    the area falls below ``area_ratio`` of the original, or when it grows (keeping the previous iterate).

    Returns:
        The contracted positions, (n, 3) float64.
    """
    import scipy.sparse as sparse
    import scipy.sparse.linalg as linalg

    x = np.asarray(points, np.float64).copy()
    tris = np.asarray(triangles, np.int64).reshape(-1, 3)
    n = len(x)
    if len(tris) == 0:
        return x

    def areas(p):
        cross = np.cross(p[tris[:, 1]] - p[tris[:, 0]], p[tris[:, 2]] - p[tris[:, 0]])
        face = 0.5 * np.linalg.norm(cross, axis=1)
        ring = np.bincount(tris.ravel(), weights=np.repeat(face, 3), minlength=n) / 3.0
        return face, ring

    def cotangent_laplacian(p):
        rows, cols, values = [], [], []
        for k in range(3):
            i, j, o = tris[:, (k + 1) % 3], tris[:, (k + 2) % 3], tris[:, k]
            u, v = p[i] - p[o], p[j] - p[o]
            cot = np.einsum("ij,ij->i", u, v) / np.maximum(np.linalg.norm(np.cross(u, v), axis=1), 1e-12)
            cot = np.clip(cot, -1e4, 1e4)  # collapsing triangles: cap the weights (METHOD.md 5.4 numerics)
            rows += [i, j]
            cols += [j, i]
            values += [0.5 * cot, 0.5 * cot]
        w = sparse.coo_matrix((np.concatenate(values), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
        return w - sparse.diags(np.asarray(w.sum(axis=1)).ravel())

    face0, ring0 = areas(x)
    total0 = previous_total = face0.sum()
    diagonal = float(np.linalg.norm(x.max(0) - x.min(0)))
    w_l = 1e-3 * np.sqrt(face0.mean())
    w_h = np.ones(n)
    for _ in range(max_iterations):
        lap = cotangent_laplacian(x)
        normal = lap.T @ lap
        # First-order size of this step: W_L^2 L^T L X / W_H^2; skip it while it would not move the mesh.
        if (w_l * w_l) * np.abs(normal @ x).max() / max(w_h.min() ** 2, 1e-30) < 1e-4 * diagonal:
            w_l *= 2.0
            continue
        solve = linalg.factorized(((w_l * w_l) * normal + sparse.diags(w_h * w_h)).tocsc())
        rhs = (w_h * w_h)[:, None] * x
        candidate = np.stack([solve(rhs[:, k]) for k in range(3)], axis=1)
        face, ring = areas(candidate)
        total = face.sum()
        if not np.all(np.isfinite(candidate)) or total > previous_total:
            break
        x, previous_total = candidate, total
        if total < area_ratio * total0:
            break
        w_l *= 2.0
        w_h = np.sqrt(ring0 / np.maximum(ring, 1e-30))
    return x
