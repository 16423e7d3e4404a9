"""Host NumPy helpers (warpdeform.arrays) against the NumPy functions they stand in for."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from warpdeform.arrays import lexicographic_groups, unique_sorted

_VALUES = st.one_of(
    st.lists(st.integers(-5, 5), max_size=60).map(lambda v: np.array(v, np.int32)),
    st.lists(st.integers(-(1 << 63), (1 << 63) - 1), max_size=60).map(lambda v: np.array(v, np.int64)),
    st.lists(st.floats(allow_nan=False, width=64), max_size=60).map(lambda v: np.array(v, np.float64)),
)


@settings(max_examples=300, deadline=None)
@given(values=_VALUES)
def test_unique_sorted_equals_numpys_unique(values):
    """Verify unique_sorted gives np.unique's values and dtype: repeated small ints, the whole int64 range,
    floats with infinities and signed zeros, empty and one-element arrays."""
    got = unique_sorted(values)
    expected = np.unique(values)
    assert got.dtype == expected.dtype and got.tobytes() == expected.tobytes()


def test_unique_sorted_flattens_like_numpy():
    """Verify a 2-D input is flattened, as np.unique does without an axis."""
    values = np.array([[3, 1], [1, 2]], np.int64)
    assert unique_sorted(values).tolist() == [1, 2, 3]


_IDS = st.lists(st.integers(0, 30), max_size=50).map(lambda v: np.array(v, np.int64))


@settings(max_examples=300, deadline=None)
@given(first=_IDS, second=_IDS)
def test_set_operations_equal_numpys(first, second):
    """Verify difference_sorted, intersection_sorted and union_sorted give np.setdiff1d, np.intersect1d and
    np.union1d's values on random vertex id lists with repeats (empty lists included)."""
    from warpdeform.arrays import difference_sorted, intersection_sorted, union_sorted

    assert difference_sorted(first, second).tolist() == np.setdiff1d(first, second).tolist()
    assert intersection_sorted(first, second).tolist() == np.intersect1d(first, second).tolist()
    assert union_sorted(first, second).tolist() == np.union1d(first, second).tolist()


@settings(max_examples=200, deadline=None)
@given(rows=st.integers(0, 40).flatmap(lambda n: st.integers(1, 6).flatmap(lambda k: st.lists(
    st.lists(st.one_of(st.integers(-3, 3), st.integers(-(1 << 62), 1 << 62), st.sampled_from([-(1 << 63), (1 << 63) - 1])),
             min_size=k, max_size=k), min_size=n, max_size=n).map(lambda r: np.array(r, np.int64).reshape(n, k)))))
def test_lexicographic_groups_equal_numpys_unique_rows(rows):
    """Verify the smoothing groups' numbering (packed keys) equals np.unique(rows, axis=0)'s inverse on
    random integer rows: repeated small values, values across the whole int64 range (the packed key's
    rank fallbacks), one to six columns, no rows."""
    expected = np.unique(rows, axis=0, return_inverse=True)[1].ravel() if len(rows) else np.zeros(0, np.int64)
    assert np.array_equal(lexicographic_groups(rows), expected)
