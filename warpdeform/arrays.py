"""NumPy helpers shared across the package (host arrays only; the NumPy <-> Warp boundary is
:mod:`warpdeform.device`)."""

from __future__ import annotations

import numpy as np

__all__ = ["difference_sorted", "intersection_sorted", "lexicographic_groups", "union_sorted", "unique_sorted"]


def unique_sorted(values) -> np.ndarray:
    """The distinct values of ``values`` (flattened; integers, or floats without NaN, which ``np.unique``
    would merge into one) in increasing order, as ``np.unique(values)`` returns them, by one sort. NumPy 2.3 and later find the distinct values of ``np.unique`` (without its
    ``return_*`` options) with a hash table first; on many distinct int64 values that measured 28x slower
    than sorting (0.96 s against 0.035 s for the 1.5 M edge keys of a 250 k-vertex mesh, NumPy 2.4.6)."""
    ordered = np.sort(np.asarray(values).ravel())
    if len(ordered) < 2:
        return ordered
    first = np.empty(len(ordered), bool)
    first[0] = True
    np.not_equal(ordered[1:], ordered[:-1], out=first[1:])
    return ordered[first]


def difference_sorted(values, removed) -> np.ndarray:
    """``np.setdiff1d(values, removed)``: the distinct values of ``values`` not in ``removed``, increasing
    (its unique of both inputs takes the slow path :func:`unique_sorted` avoids: 0.76 s for 1 M ids)."""
    distinct = unique_sorted(values)
    return distinct[~np.isin(distinct, np.asarray(removed).ravel())]


def intersection_sorted(values, kept) -> np.ndarray:
    """``np.intersect1d(values, kept)``: the distinct values of ``values`` also in ``kept``, increasing."""
    distinct = unique_sorted(values)
    return distinct[np.isin(distinct, np.asarray(kept).ravel())]


def union_sorted(first, second) -> np.ndarray:
    """``np.union1d(first, second)``: the distinct values of both, increasing."""
    return unique_sorted(np.concatenate([np.asarray(first).ravel(), np.asarray(second).ravel()]))


_KEY_LIMIT = 1 << 62
"""Distinct values a packed int64 key of :func:`lexicographic_groups` may take."""


def lexicographic_groups(rows: np.ndarray) -> np.ndarray:
    """Each row's group among the distinct rows of ``rows`` ((n, k) integers), numbered in the rows'
    lexicographic order: ``np.unique(rows, axis=0, return_inverse=True)[1]``, int64 (n,).

    The columns are packed into one int64 key that keeps their lexicographic order (each offset by its
    minimum and scaled by the span of the columns after it; the key so far, or a column, is replaced by
    its dense rank where the product would pass 2**62), so a few 1-D sorts replace NumPy's sort of rows
    (10.8 s against 1.4 s for the 4 M face corners of a million-point mesh: the smoothing groups of
    :func:`warpdeform.deform.normal_groups`)."""
    rows = np.asarray(rows, dtype=np.int64)
    if rows.ndim != 2:
        raise ValueError(f"rows must be (n, k), got shape {rows.shape}")
    if len(rows) == 0:
        return np.zeros(0, np.int64)
    key = np.zeros(len(rows), np.int64)
    key_span = 1
    for column in rows.T:
        low = int(column.min())
        span = int(column.max()) - low + 1
        if span >= _KEY_LIMIT:  # a column too wide on its own: its dense rank
            column = np.unique(column, return_inverse=True)[1].ravel().astype(np.int64)
            low, span = 0, int(column.max()) + 1
        if key_span * span >= _KEY_LIMIT:  # the key so far as its dense rank (n values at most)
            key = np.unique(key, return_inverse=True)[1].ravel().astype(np.int64)
            key_span = int(key.max()) + 1
        key = key * span + (column - low)
        key_span *= span
    return np.unique(key, return_inverse=True)[1].ravel().astype(np.int64)
