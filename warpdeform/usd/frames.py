"""A usdrecord FRAMESPEC read as its start, end and step, without listing its time codes (so a runaway
spec such as ``1:10x0.000001`` costs nothing to read; :mod:`warpdeform.jobs.times` decides what to do
with it). Imports ``pxr`` and ``warpdeform.errors``, ``warpdeform.usd.values``.
"""

from __future__ import annotations

from pxr import Tf, UsdUtils

from warpdeform.errors import InputError
from warpdeform.usd.values import tf_message

__all__ = ["frame_range", "frame_spec_range"]


def frame_range(spec: str) -> UsdUtils.TimeCodeRange:
    """USD's ``TimeCodeRange`` of a FRAMESPEC, refusing what USD cannot parse. usd-core 26.11's
    ``CreateFromFrameSpec`` crashes the process (SIGSEGV) on a spec ending in ``:`` after a number
    (``1:``, found by tests/test_fuzz.py), so that is refused before USD sees it.

    Raises:
        InputError: the spec does not parse or is not a valid range.
    """
    what = f"--frames {spec!r}"
    if spec.rstrip().endswith(":"):
        raise InputError(f"{what}: END is missing (use START:END or START:ENDxSTEP)")
    try:
        parsed = UsdUtils.TimeCodeRange.CreateFromFrameSpec(spec)
    except Tf.ErrorException as error:
        raise InputError(f"{what}: {tf_message(error)}") from None
    if not parsed.IsValid():
        raise InputError(f"{what}: not a valid frame range (use START:END or START:ENDxSTEP)")
    return parsed


def frame_spec_range(spec: str) -> tuple[float, float, float]:
    """``(start, end, stride)`` of a FRAMESPEC (``10``, ``1:48``, ``1:48x0.5``, ``10:1``), time codes, as
    ``UsdUtils.TimeCodeRange`` parses it (a reversed range gets a negative stride).

    Raises:
        InputError: the spec does not parse (the message names ``--frames`` and the spec).
    """
    parsed = frame_range(spec)
    return parsed.startTimeCode.GetValue(), parsed.endTimeCode.GetValue(), float(parsed.stride)
