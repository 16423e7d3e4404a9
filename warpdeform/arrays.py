"""NumPy helpers shared across the package (host arrays only; the NumPy <-> Warp boundary is
:mod:`warpdeform.device`)."""

from __future__ import annotations

import numpy as np

__all__ = ["unique_sorted"]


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
