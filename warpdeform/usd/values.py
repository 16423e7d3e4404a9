"""Small helpers every usd module shares: a Tf error's message on one line, finiteness checks, and
``Gf.Matrix4d`` values as NumPy arrays. Imports NumPy only.
"""

from __future__ import annotations

import re

import numpy as np

__all__ = ["all_finite", "as_matrix4", "tf_message"]


def tf_message(error: Exception) -> str:
    """The first quoted message of a Tf error, on one line."""
    text = str(error)
    match = re.search(r": '(.*?)'\s*$", text.strip().splitlines()[0] if text.strip() else "")
    if match:
        return match.group(1)
    quoted = re.findall(r"'([^']*)'", text)
    return (quoted[-1] if quoted else text.strip().replace("\n", " "))[:300]


def all_finite(values) -> bool:
    """Whether every entry of ``values`` is finite (no NaN or inf)."""
    return bool(np.all(np.isfinite(values)))


def as_matrix4(value) -> np.ndarray:
    """A ``Gf.Matrix4d`` (or any 16 numbers) as a (4, 4) float64 array, USD's row-vector layout."""
    return np.array(value, dtype=np.float64).reshape(4, 4)
