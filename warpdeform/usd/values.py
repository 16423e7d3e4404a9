"""Small helpers every usd module shares: a Tf error's message on one line, finiteness checks, and
``Gf.Matrix4d`` values as NumPy arrays. Imports NumPy only.
"""

from __future__ import annotations

import re

import numpy as np

__all__ = ["all_finite", "as_matrix4", "tf_message"]


def tf_message(error: Exception) -> str:
    """The most specific message of a Tf error, on one line.

    A ``Tf.ErrorException`` joins every error USD posted (``Error in 'func' at line N in file F :
    'message'``), the cause first and the consequence ("Failed to open layer") last: the first
    message that carries a ``file:line:column`` location wins, then the first that is not a mere
    consequence, then the last.
    """
    text = str(error)
    messages = [m.strip() for m in re.findall(r"Error in '[^']*' at line \d+ in file \S+ : '(.*?)'\s*(?=\n\s*Error in |\Z)",
                                              text, flags=re.DOTALL)]
    messages = [" ".join(m.split()) for m in messages if m]
    if messages:
        located = [m for m in messages if re.search(r":\d+:\d+: ", m)]
        causes = [m for m in messages if not m.startswith("Failed to open layer")]
        return (located or causes or messages[-1:])[0][:300]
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
