"""The packaged example is what warpdeform.synthetic generates (numerically, attribute by attribute)."""

from pathlib import Path

import numpy as np
from pxr import Usd
from tolerances import EXACT, GENERATED_EXAMPLE_ATOL

from warpdeform.cli import example_path
from warpdeform.rigs import EXAMPLES, write_examples


def _values(attr):
    values = {"default": attr.Get()}
    for time in attr.GetTimeSamples():
        values[time] = attr.Get(time)
    return values


def _same(a, b, where):
    try:
        np.testing.assert_allclose(np.array(a, dtype=np.float64), np.array(b, dtype=np.float64), rtol=EXACT,
                                   atol=GENERATED_EXAMPLE_ATOL, err_msg=where)
    except (TypeError, ValueError):
        assert a == b, where


def test_committed_examples_match_the_generator(tmp_path):
    """Verify regenerating usd_examples/ reproduces the committed (and installed) files."""
    written = write_examples(str(tmp_path))
    assert sorted(Path(p).name for p in written) == sorted(EXAMPLES)
    installed = Path(example_path()).parent
    for name in EXAMPLES:
        fresh = Usd.Stage.Open(str(tmp_path / name))
        committed = Usd.Stage.Open(str(installed / name))
        fresh_prims = [p.GetPath() for p in fresh.Traverse()]
        assert fresh_prims == [p.GetPath() for p in committed.Traverse()]
        for path in fresh_prims:
            a, b = fresh.GetPrimAtPath(path), committed.GetPrimAtPath(path)
            assert a.GetTypeName() == b.GetTypeName() and a.GetAppliedSchemas() == b.GetAppliedSchemas()
            assert sorted(x.GetName() for x in a.GetAttributes()) == sorted(x.GetName() for x in b.GetAttributes())
            for attr in a.GetAttributes():
                va, vb = _values(attr), _values(b.GetAttribute(attr.GetName()))
                assert va.keys() == vb.keys(), attr.GetPath()
                for key in va:
                    _same(va[key], vb[key], f"{attr.GetPath()} @ {key}")
            for rel in a.GetRelationships():
                assert rel.GetTargets() == b.GetRelationship(rel.GetName()).GetTargets()
        for key in ("upAxis", "metersPerUnit", "startTimeCode", "endTimeCode", "timeCodesPerSecond"):
            assert fresh.GetMetadata(key) == committed.GetMetadata(key), key
