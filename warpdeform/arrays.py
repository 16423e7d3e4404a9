"""NumPy helpers shared across the package (host arrays only; the NumPy <-> Warp boundary is
:mod:`warpdeform.device`)."""

from __future__ import annotations

import numpy as np

__all__ = ["difference_sorted", "intersection_sorted", "union_sorted", "unique_sorted"]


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
