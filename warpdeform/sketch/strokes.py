"""Strokes, control knots and sketch operations (SKETCH.md section 3). Host-side float64 NumPy.

Processing (SKETCH.md 3.2), one function per step:

1. :func:`clean_polyline`: drop consecutive points closer than 0.25 px; optionally a light Gaussian
   pre-smoothing over arc length (sigma ~ 1.5 px) with both endpoints kept where they were drawn.
2. :func:`fit_knots`: Ramer-Douglas-Peucker (epsilon 2 px, endpoints kept), the knot count clamped to
   [4, 16] (below: uniform arc-length knots added; above: epsilon raised).
3. :func:`catmull_rom`: the centripetal Catmull-Rom spline through the knots (alpha = 0.5,
   Barry-Goldman evaluation), ends padded with reflected phantom knots ``2 P0 - P1``; the curve
   passes through every knot.
4. :func:`resample_polyline`: uniform arc-length resampling to N points or a spacing, with the
   normalised arc length sigma in [0, 1] of every sample.
5. :func:`polyline_frame`: unit tangents by central differences and normals ``(-T_y, T_x)``.
6. :func:`orient_offset`: reverse an offset stroke drawn against its baseline.

Knot editing (SKETCH.md 3.3): a :class:`Stroke` is immutable; editing a knot returns a new stroke whose
knots are authoritative, and its dense polyline is a pure function of those knots. An
:class:`Operation` stores its *input* pose (read-only) together with its strokes and options; editing a
knot returns a new operation with the same input and the edited stroke, so whatever solves it (the pose
solve, a later helper) starts from :meth:`Operation.solve_input`, which depends only on the input and
the current knots, never on the editing path.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from warpdeform.errors import InputError

__all__ = [
    "CATMULL_ROM_ALPHA",
    "DUPLICATE_DISTANCE_PX",
    "KNOT_TYPES",
    "SOLVER_SAMPLES",
    "Operation",
    "SolveInput",
    "Stroke",
    "arc_length",
    "catmull_rom",
    "catmull_rom_parameters",
    "clean_polyline",
    "fit_knots",
    "orient_offset",
    "polyline_frame",
    "resample_polyline",
]

CATMULL_ROM_ALPHA = 0.5
"""Centripetal parameterisation: knot intervals |P_{i+1} - P_i| ** alpha (SKETCH.md 3.2.3)."""
KNOT_TYPES = ("catmull_rom_centripetal", "polyline")
DUPLICATE_DISTANCE_PX = 0.25
"""Consecutive points closer than this are duplicates (SKETCH.md 3.2.1)."""
SOLVER_SAMPLES = 256
"""Dense samples per stroke for the solvers (SKETCH.md 3.2.4)."""


def _points(values, what: str = "points") -> np.ndarray:
    array = np.array(values, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 2:
        raise InputError(f"{what}: expected shape (n, 2) pixels, got {np.shape(values)}")
    if not np.all(np.isfinite(array)):
        raise InputError(f"{what}: pixel coordinates must be finite")
    return array


def _read_only(array: np.ndarray) -> np.ndarray:
    """A read-only float64 copy (an array that already is one, owning its data, is kept: edits share it)."""
    if (isinstance(array, np.ndarray) and array.dtype == np.float64 and not array.flags.writeable
            and array.flags.owndata):
        return array
    array = np.array(array, dtype=np.float64)
    array.setflags(write=False)
    return array


def arc_length(points) -> np.ndarray:
    """(n,) float64 cumulative arc length of a polyline (n, 2), starting at 0."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def clean_polyline(points, *, min_distance: float = DUPLICATE_DISTANCE_PX,
                   smooth_sigma: float | None = None) -> np.ndarray:
    """Drop near-duplicate consecutive points and optionally smooth (SKETCH.md 3.2.1).

    Args:
        points: (n, 2) pixels as drawn.
        min_distance: a point closer than this (pixels) to the last kept point is dropped; the last
            drawn point is always kept (it replaces the last kept one when they are that close).
        smooth_sigma: None: no smoothing. Else a Gaussian over arc length with this sigma (pixels,
            ~1.5 to remove tablet jitter); interior points only, so the endpoints stay where drawn.

    Returns:
        (m, 2) float64, m <= n.
    """
    points = _points(points)
    if len(points) < 2:
        return points
    kept = [points[0]]
    for point in points[1:]:
        if np.linalg.norm(point - kept[-1]) >= min_distance:
            kept.append(point)
    if np.linalg.norm(points[-1] - kept[-1]) > 0:
        if len(kept) > 1:
            kept[-1] = points[-1]
        else:
            kept.append(points[-1])
    cleaned = np.array(kept)
    if smooth_sigma is not None and smooth_sigma > 0 and len(cleaned) > 2:
        s = arc_length(cleaned)
        weights = np.exp(-0.5 * ((s[:, None] - s[None, :]) / smooth_sigma) ** 2)
        smoothed = weights @ cleaned / weights.sum(axis=1, keepdims=True)
        smoothed[0], smoothed[-1] = cleaned[0], cleaned[-1]
        cleaned = smoothed
    return cleaned


def resample_polyline(points, *, count: int | None = None, spacing: float | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Resample a polyline at uniform arc length (SKETCH.md 3.2.4), endpoints included.

    Args:
        points: (n, 2) pixels, n >= 1.
        count: number of samples (>= 2).
        spacing: target spacing in pixels (> 0) instead of ``count``: ``count = ceil(L / spacing) + 1``
            so the actual spacing ``L / (count - 1)`` is the largest uniform one not above it.

    Returns:
        samples: (count, 2) float64, equally spaced along the polyline's arc length.
        sigma: (count,) float64 normalised arc length in [0, 1] (0 ... 1 evenly; zeros for a zero-length
            polyline).
    """
    points = _points(points)
    if (count is None) == (spacing is None):
        raise InputError("resample: give exactly one of count and spacing")
    s = arc_length(points)
    total = s[-1] if len(s) else 0.0
    if spacing is not None:
        if not spacing > 0:
            raise InputError(f"resample: spacing {spacing} px must be > 0")
        count = int(np.ceil(total / spacing - 1e-9)) + 1
    count = max(2, int(count))
    if len(points) == 1 or total == 0.0:
        return np.repeat(points[:1], count, axis=0), np.zeros(count)
    sigma = np.linspace(0.0, 1.0, count)
    target = sigma * total
    # Segment of each target along the polyline; repeated points (zero-length segments) are skipped by
    # searching the strictly increasing arc length.
    segment = np.clip(np.searchsorted(s, target, side="right") - 1, 0, len(points) - 2)
    length = s[segment + 1] - s[segment]
    fraction = np.where(length > 0, (target - s[segment]) / np.where(length > 0, length, 1.0), 0.0)
    samples = points[segment] + fraction[:, None] * (points[segment + 1] - points[segment])
    samples[0], samples[-1] = points[0], points[-1]
    return samples, sigma


def polyline_frame(samples) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents (central differences, one-sided at the ends) and normals ``N = (-T_y, T_x)``, each
    (n, 2) float64 (SKETCH.md 3.2.5). In pixel coordinates (y down), N points to the right of T on screen."""
    samples = _points(samples, "samples")
    tangent = np.gradient(samples, axis=0) if len(samples) > 1 else np.zeros_like(samples)
    norms = np.linalg.norm(tangent, axis=1, keepdims=True)
    tangent = np.where(norms > 0, tangent / np.where(norms > 0, norms, 1.0), 0.0)
    return tangent, np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)


def orient_offset(baseline, offset) -> np.ndarray:
    """``offset`` (m, 2), reversed when it was drawn the other way from ``baseline`` (n, 2): when
    ``|O0 - B0| + |O1 - B1| > |O0 - B1| + |O1 - B0|`` (SKETCH.md 3.2.6)."""
    baseline, offset = _points(baseline, "baseline"), _points(offset, "offset")
    same = np.linalg.norm(offset[0] - baseline[0]) + np.linalg.norm(offset[-1] - baseline[-1])
    swapped = np.linalg.norm(offset[0] - baseline[-1]) + np.linalg.norm(offset[-1] - baseline[0])
    return offset[::-1].copy() if same > swapped else offset


def _rdp(points: np.ndarray, epsilon: float) -> np.ndarray:
    """Indices kept by Ramer-Douglas-Peucker (iterative, endpoints kept)."""
    keep = np.zeros(len(points), bool)
    keep[0] = keep[-1] = True
    stack = [(0, len(points) - 1)]
    while stack:
        first, last = stack.pop()
        if last - first < 2:
            continue
        chord = points[last] - points[first]
        offsets = points[first + 1 : last] - points[first]
        chord_length = np.linalg.norm(chord)
        if chord_length > 0:
            distance = np.abs(chord[0] * offsets[:, 1] - chord[1] * offsets[:, 0]) / chord_length
        else:
            distance = np.linalg.norm(offsets, axis=1)
        worst = int(np.argmax(distance))
        if distance[worst] > epsilon:
            index = first + 1 + worst
            keep[index] = True
            stack += [(first, index), (index, last)]
    return np.flatnonzero(keep)


def fit_knots(points, *, epsilon: float = 2.0, min_knots: int = 4, max_knots: int = 16) -> np.ndarray:
    """Control knots for a cleaned polyline (SKETCH.md 3.2.2).

    Ramer-Douglas-Peucker with ``epsilon`` pixels keeps both endpoints; above ``max_knots`` epsilon is
    raised (x 1.5 per try); below ``min_knots`` knots at uniform arc length are added (merged with the RDP
    ones by arc length). A polyline shorter than ``min_knots`` distinct points keeps its points.

    Returns:
        (k, 2) float64 knots, in stroke order.
    """
    points = clean_polyline(points)
    if len(points) <= min_knots:
        return points
    while True:
        kept = _rdp(points, epsilon)
        if len(kept) <= max_knots:
            break
        epsilon *= 1.5
    if len(kept) >= min_knots:
        return points[kept]
    # Too few: add knots at uniform arc length (min_knots of them, endpoints included), merged with the
    # RDP knots in arc-length order; one already at an RDP knot's arc length is not added twice.
    s = arc_length(points)
    uniform, sigma = resample_polyline(points, count=min_knots)
    knot_s, knot_points = list(s[kept]), list(points[kept])
    for value, point in zip(sigma * s[-1], uniform, strict=True):
        if np.min(np.abs(np.asarray(knot_s) - value)) > 1e-9 * max(s[-1], 1.0):
            knot_s.append(value)
            knot_points.append(point)
    return np.array(knot_points)[np.argsort(knot_s, kind="stable")]


def catmull_rom_parameters(knots, alpha: float = CATMULL_ROM_ALPHA) -> np.ndarray:
    """(k + 2,) float64 knot parameters of the padded knot sequence (phantom knots ``2 P0 - P1`` and
    ``2 P_{k-1} - P_{k-2}`` at both ends): ``t_0 = 0``, ``t_{i+1} = t_i + |P_{i+1} - P_i| ** alpha``."""
    padded = _padded(_points(knots, "knots"))
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(padded, axis=0), axis=1) ** alpha)])


def _padded(knots: np.ndarray) -> np.ndarray:
    return np.concatenate([2.0 * knots[:1] - knots[1:2], knots, 2.0 * knots[-1:] - knots[-2:-1]])


def catmull_rom(knots, *, samples_per_segment: int = 32, alpha: float = CATMULL_ROM_ALPHA) -> np.ndarray:
    """The centripetal Catmull-Rom curve through ``knots`` (k, 2), k >= 2, sampled densely.

    Each segment P_i -> P_{i+1} is evaluated by the Barry-Goldman pyramid over the padded knots
    P_{i-1} .. P_{i+2} with :func:`catmull_rom_parameters`; consecutive duplicate knots must be removed
    first (their interval is zero). Two knots give the straight segment.

    Returns:
        ((k - 1) * samples_per_segment + 1, 2) float64; every knot is a sample (segment starts, and the
        last point), exactly.
    """
    knots = _points(knots, "knots")
    if len(knots) < 2:
        raise InputError(f"knots: a curve needs at least 2 knots, got {len(knots)}")
    if np.any(np.linalg.norm(np.diff(knots, axis=0), axis=1) == 0):
        raise InputError("knots: two consecutive knots coincide (clean them first)")
    padded = _padded(knots)
    t = catmull_rom_parameters(knots, alpha)
    fractions = np.arange(samples_per_segment) / samples_per_segment
    curve = []
    for i in range(1, len(padded) - 2):
        p0, p1, p2, p3 = padded[i - 1 : i + 3]
        t0, t1, t2, t3 = t[i - 1 : i + 3]
        s = (t1 + fractions * (t2 - t1))[:, None]
        a1 = (t1 - s) / (t1 - t0) * p0 + (s - t0) / (t1 - t0) * p1
        a2 = (t2 - s) / (t2 - t1) * p1 + (s - t1) / (t2 - t1) * p2
        a3 = (t3 - s) / (t3 - t2) * p2 + (s - t2) / (t3 - t2) * p3
        b1 = (t2 - s) / (t2 - t0) * a1 + (s - t0) / (t2 - t0) * a2
        b2 = (t3 - s) / (t3 - t1) * a2 + (s - t1) / (t3 - t1) * a3
        segment = (t2 - s) / (t2 - t1) * b1 + (s - t1) / (t2 - t1) * b2
        segment[0] = p1  # the pyramid gives P1 at s = t1 up to round-off; make the knot exact
        curve.append(segment)
    curve.append(knots[-1:])
    return np.concatenate(curve)


@dataclass(frozen=True)
class Stroke:
    """A stroke in pixels (SKETCH.md 3.1). Immutable: edits return new strokes.

    Attributes:
        points: (n, 2) float64 raw samples as drawn, pixels (SKETCH.md section 1: top-left origin, y down).
        pressure: (n,) float64 in [0, 1], or None.
        time_ms: (n,) float64, or None.
        knots: (k, 2) float64 control knots, or None; when present they are authoritative (the curve
            is built from them, not from ``points``).
        knot_type: ``"catmull_rom_centripetal"`` (default) or ``"polyline"`` (straight segments).
    """

    points: np.ndarray
    pressure: np.ndarray | None = None
    time_ms: np.ndarray | None = None
    knots: np.ndarray | None = None
    knot_type: str = "catmull_rom_centripetal"

    def __post_init__(self):
        object.__setattr__(self, "points", _read_only(_points(self.points)))
        for name in ("pressure", "time_ms"):
            values = getattr(self, name)
            if values is not None:
                values = np.asarray(values, dtype=np.float64)
                if values.shape != (len(self.points),):
                    raise InputError(f"{name}: expected {len(self.points)} values, got shape {values.shape}")
                object.__setattr__(self, name, _read_only(values))
        if self.knots is not None:
            object.__setattr__(self, "knots", _read_only(_points(self.knots, "knots")))
        if self.knot_type not in KNOT_TYPES:
            raise InputError(f"knot_type: {self.knot_type!r} is not one of {', '.join(KNOT_TYPES)}")

    def cleaned(self, *, smooth_sigma: float | None = None) -> np.ndarray:
        """:func:`clean_polyline` of the raw points."""
        return clean_polyline(self.points, smooth_sigma=smooth_sigma)

    def control_knots(self) -> np.ndarray:
        """The knots: the stored ones, else :func:`fit_knots` of the cleaned points."""
        return self.knots if self.knots is not None else fit_knots(self.points)

    def with_knots(self, knots=None) -> Stroke:
        """This stroke with ``knots`` made authoritative (default: the fitted ones)."""
        return dataclasses.replace(self, knots=self.control_knots() if knots is None else knots)

    def with_knot_moved(self, index: int, position) -> Stroke:
        """A new stroke with knot ``index`` at ``position`` (2,) pixels (knots fitted first if none)."""
        knots = np.array(self.control_knots())
        if not -len(knots) <= index < len(knots):
            raise InputError(f"knot {index}: the stroke has {len(knots)} knots")
        knots[index] = np.asarray(position, dtype=np.float64)
        return dataclasses.replace(self, knots=knots)

    def with_knot_inserted(self, index: int, position) -> Stroke:
        """A new stroke with a knot inserted before knot ``index``."""
        knots = np.insert(np.array(self.control_knots()), index, np.asarray(position, dtype=np.float64), axis=0)
        return dataclasses.replace(self, knots=knots)

    def with_knot_removed(self, index: int) -> Stroke:
        """A new stroke without knot ``index`` (at least 2 knots stay)."""
        knots = np.array(self.control_knots())
        if len(knots) <= 2:
            raise InputError("knots: a stroke keeps at least 2 knots")
        return dataclasses.replace(self, knots=np.delete(knots, index, axis=0))

    def curve(self, *, samples_per_segment: int = 32) -> np.ndarray:
        """(m, 2) dense curve through the knots (Catmull-Rom, or the knot polyline for ``"polyline"``);
        the cleaned points themselves when the stroke has no stored knots and is too short to fit."""
        knots = clean_polyline(self.control_knots(), min_distance=1e-9)
        if len(knots) < 2:
            return knots
        if self.knot_type == "polyline":
            return knots
        return catmull_rom(knots, samples_per_segment=samples_per_segment)

    def resampled(self, count: int = SOLVER_SAMPLES, *, spacing: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
        """The dense polyline (SKETCH.md 3.2.4): :meth:`curve` resampled to ``count`` samples (or at
        ``spacing`` pixels), with sigma in [0, 1]. A pure function of the knots (or raw points)."""
        if spacing is not None:
            return resample_polyline(self.curve(), spacing=spacing)
        return resample_polyline(self.curve(), count=count)


@dataclass(frozen=True)
class SolveInput:
    """What a solve of one operation reads: its stored input and its strokes as dense polylines.

    Attributes:
        input_pose: the operation's stored input pose (read-only), as :class:`Operation` holds it.
        baseline: (M, 2) float64 dense baseline samples, pixels.
        offset: (M, 2) float64 dense offset samples, oriented like the baseline (:func:`orient_offset`).
        sigma: (M,) float64 normalised arc length of the samples.
        options: the operation's options (read-only mapping).
    """

    input_pose: np.ndarray
    baseline: np.ndarray
    offset: np.ndarray
    sigma: np.ndarray
    options: Mapping


@dataclass(frozen=True)
class Operation:
    """One sketch operation of a document (SKETCH.md 0.1 and 3.3): a pure function
    ``(input pose, camera, strokes, options) -> result`` once solved.

    Attributes:
        input_pose: the pose the operation starts from, stored read-only (the solver's choice of
            representation, e.g. joint-local transforms (joint_count, 4, 4) float64). Every knot edit
            keeps it: the solve always restarts from here, never from the last result.
        baseline: the stroke that selects the chain.
        offset: the stroke that gives the target pose (None for operations with one stroke).
        options: solver options (mode, stretch limits, chain override, ...), read-only.
        kind: ``"pose"`` (the posing of SKETCH.md section 4) or another operation's name.
        warm_start: the last solution's parameters, or None. Only a starting guess for the next solve:
            it is not part of the operation's input (a converged solve does not depend on it).
    """

    input_pose: np.ndarray
    baseline: Stroke
    offset: Stroke | None = None
    options: Mapping = field(default_factory=dict)
    kind: str = "pose"
    warm_start: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "input_pose", _read_only(self.input_pose))
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))
        if self.warm_start is not None:
            object.__setattr__(self, "warm_start", _read_only(self.warm_start))

    def _stroke(self, which: str) -> Stroke:
        if which not in ("baseline", "offset") or getattr(self, which) is None:
            raise InputError(f"stroke {which!r}: the operation has no such stroke")
        return getattr(self, which)

    def with_knot_moved(self, which: str, index: int, position) -> Operation:
        """A new operation with knot ``index`` of stroke ``which`` (``"baseline"`` or ``"offset"``) moved
        to ``position``; the input pose is kept, the warm start too (a guess, not an input)."""
        return dataclasses.replace(self, **{which: self._stroke(which).with_knot_moved(index, position)})

    def with_stroke(self, which: str, stroke: Stroke) -> Operation:
        """A new operation with stroke ``which`` replaced (a redrawn portion spliced in by the caller)."""
        self._stroke(which)
        return dataclasses.replace(self, **{which: stroke})

    def with_warm_start(self, parameters) -> Operation:
        """The same operation remembering ``parameters`` as the next solve's starting guess."""
        return dataclasses.replace(self, warm_start=parameters)

    def solve_input(self, samples: int = SOLVER_SAMPLES) -> SolveInput:
        """The stored input pose and the dense strokes: everything a solve depends on, a pure function
        of the input pose, the current knots and the options."""
        baseline, sigma = self.baseline.resampled(samples)
        offset = None
        if self.offset is not None:
            offset = orient_offset(baseline, self.offset.resampled(samples)[0])
        return SolveInput(input_pose=self.input_pose, baseline=baseline, offset=offset, sigma=sigma,
                          options=self.options)
