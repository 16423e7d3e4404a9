"""Strokes, knots and operations (SKETCH.md section 3) against NumPy references and formulas."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from tolerances import EXACT, FLOAT64_ROUNDING_ATOL, HOST_ATOL, STROKE_SPACING_RTOL

from warpdeform.errors import InputError
from warpdeform.sketch import (
    CATMULL_ROM_ALPHA,
    Operation,
    Stroke,
    catmull_rom,
    catmull_rom_parameters,
    clean_polyline,
    fit_knots,
    orient_offset,
    polyline_frame,
    resample_polyline,
)


def drawn_arc(count: int = 400, *, seed: int = 0, jitter: float = 0.0) -> np.ndarray:
    """A half circle of radius 100 px drawn left to right (top-left origin, so it bulges upwards with
    decreasing y), densely and unevenly sampled, optionally jittered."""
    rng = np.random.default_rng(seed)
    angle = np.sort(rng.uniform(0.0, np.pi, count))
    angle[0], angle[-1] = 0.0, np.pi
    points = np.stack([200.0 - 100.0 * np.cos(angle), 150.0 - 100.0 * np.sin(angle)], axis=1)
    return points + rng.normal(scale=jitter, size=points.shape)


def test_clean_drops_near_duplicates_and_keeps_the_endpoints():
    """Verify points under 0.25 px from the last kept one are dropped, the ends kept, smoothing pins the ends."""
    points = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1], [1.0, 0.0], [1.2, 0.0], [2.0, 0.0], [2.05, 0.0]])
    cleaned = clean_polyline(points)
    np.testing.assert_array_equal(cleaned, [[0.0, 0.0], [1.0, 0.0], [2.05, 0.0]])
    assert np.all(np.linalg.norm(np.diff(cleaned, axis=0), axis=1) >= 0.25)
    jittered = drawn_arc(jitter=0.6)
    smoothed = clean_polyline(jittered, smooth_sigma=1.5)
    np.testing.assert_array_equal(smoothed[[0, -1]], jittered[[0, -1]])
    # Smoothing removes jitter: the smoothed points are closer to the true circle (radius 100 about (200, 150)).
    def radius_error(p):
        return np.abs(np.linalg.norm(p[1:-1] - [200.0, 150.0], axis=1) - 100.0).mean()
    assert radius_error(smoothed) < 0.5 * radius_error(clean_polyline(jittered))


@pytest.mark.parametrize("spacing", [None, 1.0, 3.7])
def test_resampling_is_uniform_in_arc_length(spacing):
    """Verify resampled points are equally spaced along the polyline and sigma runs 0..1 evenly."""
    points = drawn_arc()
    if spacing is None:
        samples, sigma = resample_polyline(points, count=256)
        assert len(samples) == 256
    else:
        samples, sigma = resample_polyline(points, spacing=spacing)
    steps = np.linalg.norm(np.diff(samples, axis=0), axis=1)
    length = np.linalg.norm(np.diff(points, axis=0), axis=1).sum()
    expected = length / (len(samples) - 1)
    if spacing is not None:
        assert expected <= spacing and len(samples) == int(np.ceil(length / spacing)) + 1
    # Chords of a finely drawn circle: uniform within the chord-to-arc deficit of the polyline's corners.
    np.testing.assert_allclose(steps, expected, rtol=STROKE_SPACING_RTOL, atol=EXACT)
    np.testing.assert_allclose(sigma, np.linspace(0.0, 1.0, len(samples)), rtol=EXACT, atol=FLOAT64_ROUNDING_ATOL)
    np.testing.assert_array_equal(samples[[0, -1]], points[[0, -1]])


def test_resampling_a_straight_polyline_matches_linear_interpolation():
    """Verify resampling equals np.interp over the arc length on an unevenly sampled polyline."""
    points = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0], [9.0, 12.0], [10.0, 12.0]])
    samples, _ = resample_polyline(points, count=17)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    keep = np.r_[True, np.diff(s) > 0]
    target = np.linspace(0.0, s[-1], 17)
    expected = np.stack([np.interp(target, s[keep], points[keep, k]) for k in range(2)], axis=1)
    np.testing.assert_allclose(samples, expected, rtol=EXACT, atol=HOST_ATOL)


def test_centripetal_parameters_follow_the_formula():
    """Verify t_{i+1} = t_i + |P_{i+1} - P_i|^0.5 over the knots padded with reflected phantom knots."""
    knots = np.array([[10.0, 10.0], [40.0, 12.0], [55.0, 60.0], [90.0, 64.0], [91.0, 100.0]])
    padded = np.concatenate([[2 * knots[0] - knots[1]], knots, [2 * knots[-1] - knots[-2]]])
    expected = [0.0]
    for a, b in itertools.pairwise(padded):
        expected.append(expected[-1] + np.hypot(*(b - a)) ** 0.5)
    np.testing.assert_allclose(catmull_rom_parameters(knots), expected, rtol=EXACT, atol=FLOAT64_ROUNDING_ATOL)
    assert CATMULL_ROM_ALPHA == 0.5


def reference_centripetal_point(p0, p1, p2, p3, fraction, alpha=0.5):
    """One point of the centripetal Catmull-Rom segment p1 -> p2 (Barry-Goldman written out longhand)."""
    t0 = 0.0
    t1 = t0 + np.linalg.norm(p1 - p0) ** alpha
    t2 = t1 + np.linalg.norm(p2 - p1) ** alpha
    t3 = t2 + np.linalg.norm(p3 - p2) ** alpha
    t = t1 + fraction * (t2 - t1)
    a1 = (t1 - t) / (t1 - t0) * p0 + (t - t0) / (t1 - t0) * p1
    a2 = (t2 - t) / (t2 - t1) * p1 + (t - t1) / (t2 - t1) * p2
    a3 = (t3 - t) / (t3 - t2) * p2 + (t - t2) / (t3 - t2) * p3
    b1 = (t2 - t) / (t2 - t0) * a1 + (t - t0) / (t2 - t0) * a2
    b2 = (t3 - t) / (t3 - t1) * a2 + (t - t1) / (t3 - t1) * a3
    return (t2 - t) / (t2 - t1) * b1 + (t - t1) / (t2 - t1) * b2


def test_catmull_rom_passes_through_its_knots_and_matches_the_reference():
    """Verify the curve hits every knot exactly and equals the longhand centripetal formula in between."""
    knots = np.array([[10.0, 10.0], [40.0, 12.0], [55.0, 60.0], [90.0, 64.0], [91.0, 100.0]])
    per_segment = 16
    curve = catmull_rom(knots, samples_per_segment=per_segment)
    assert len(curve) == (len(knots) - 1) * per_segment + 1
    np.testing.assert_array_equal(curve[::per_segment], knots)
    padded = np.concatenate([[2 * knots[0] - knots[1]], knots, [2 * knots[-1] - knots[-2]]])
    for segment in range(len(knots) - 1):
        for k in range(1, per_segment):
            expected = reference_centripetal_point(*padded[segment : segment + 4], k / per_segment)
            np.testing.assert_allclose(curve[segment * per_segment + k], expected, rtol=EXACT, atol=HOST_ATOL)
    # Centripetal: no loop on a sharp, uneven turn; the uniform form (alpha 0) loops out by 6.6-7.7 px.
    sharp = np.array([[0.0, 0.0], [100.0, 0.0], [101.0, 1.0], [101.0, 100.0]])
    def overshoot(curve):
        return max(curve[:, 0].max() - 101.0, -curve[:, 1].min())
    assert overshoot(catmull_rom(sharp, samples_per_segment=64)) < 1.5
    assert overshoot(catmull_rom(sharp, samples_per_segment=64, alpha=0.0)) > 5.0


def test_fit_knots_keeps_endpoints_and_clamps_the_count():
    """Verify RDP knots include both ends, lie on the stroke and number 4..16; a line gets 4."""
    arc = drawn_arc()
    knots = fit_knots(arc)
    assert 4 <= len(knots) <= 16
    np.testing.assert_array_equal(knots[[0, -1]], arc[[0, -1]])
    np.testing.assert_allclose(np.linalg.norm(knots - [200.0, 150.0], axis=1), 100.0, rtol=EXACT, atol=HOST_ATOL)
    # The Catmull-Rom curve through them stays within RDP's 2 px of the drawn arc.
    curve = catmull_rom(knots)
    assert np.abs(np.linalg.norm(curve - [200.0, 150.0], axis=1) - 100.0).max() < 2.0
    line = np.stack([np.linspace(0.0, 90.0, 50), np.linspace(5.0, 50.0, 50)], axis=1)
    line_knots = fit_knots(line)
    assert len(line_knots) == 4
    np.testing.assert_allclose(line_knots, [line[0], line[0] + (line[-1] - line[0]) / 3,
                                            line[0] + 2 * (line[-1] - line[0]) / 3, line[-1]],
                               rtol=EXACT, atol=HOST_ATOL)
    zigzag = np.stack([np.arange(200.0) * 3.0, np.where(np.arange(200) % 2, 30.0, 0.0)], axis=1)
    assert len(fit_knots(zigzag)) <= 16


def test_frame_and_orientation():
    """Verify tangents are unit and along the stroke, normals are T rotated, and a reversed offset is flipped."""
    samples, _ = resample_polyline(drawn_arc(), count=64)
    tangent, normal = polyline_frame(samples)
    np.testing.assert_allclose(np.linalg.norm(tangent, axis=1), 1.0, rtol=EXACT, atol=HOST_ATOL)
    np.testing.assert_allclose(normal, np.stack([-tangent[:, 1], tangent[:, 0]], axis=1), rtol=EXACT, atol=EXACT)
    assert tangent[0, 1] < -0.99  # the arc starts going up the screen (y down)
    offset = samples + np.array([0.0, -20.0])
    np.testing.assert_array_equal(orient_offset(samples, offset[::-1]), offset)
    np.testing.assert_array_equal(orient_offset(samples, offset), offset)


def _operation() -> Operation:
    baseline = Stroke(drawn_arc())
    offset = Stroke(drawn_arc(seed=1) + np.array([5.0, -30.0]))
    pose = np.tile(np.eye(4), (5, 1, 1))
    return Operation(input_pose=pose, baseline=baseline, offset=offset, options={"mode": "rotate"})


def test_moving_a_knot_away_and_back_reproduces_the_solve_input():
    """Verify a knot moved away and back (any path) gives the identical dense strokes and input pose."""
    operation = _operation()
    assert operation.offset.knots is None  # drawn strokes: the knots are fitted, the first edit stores them
    original = operation.solve_input()
    knot = operation.offset.control_knots()[2].copy()
    edited = operation
    for step in ([12.0, -7.0], [30.0, 4.0], [-3.0, 25.0]):  # a drag path
        edited = edited.with_knot_moved("offset", 2, knot + step).with_warm_start(np.full(5, len(step)))
    moved = edited.solve_input()
    assert np.abs(moved.offset - original.offset).max() > 1.0  # the edit changed the stroke
    back = edited.with_knot_moved("offset", 2, knot).solve_input()
    np.testing.assert_array_equal(back.offset, original.offset)
    np.testing.assert_array_equal(back.baseline, original.baseline)
    np.testing.assert_array_equal(back.sigma, original.sigma)
    assert back.input_pose is operation.input_pose  # the stored input, never a previous result
    assert not back.input_pose.flags.writeable and dict(back.options) == {"mode": "rotate"}
    # The knot curve passes through the moved knot.
    curve = edited.offset.curve()
    assert np.min(np.linalg.norm(curve - (knot + np.array([-3.0, 25.0])), axis=1)) == 0.0


def test_stroke_validation_and_knot_edits():
    """Verify bad strokes are InputErrors and knot insertion / removal edit the authoritative knots."""
    with pytest.raises(InputError):
        Stroke(np.zeros((5, 3)))
    with pytest.raises(InputError):
        Stroke(np.zeros((5, 2)), pressure=np.ones(4))
    stroke = Stroke(drawn_arc()).with_knots()
    count = len(stroke.knots)
    inserted = stroke.with_knot_inserted(1, (stroke.knots[0] + stroke.knots[1]) / 2)
    assert len(inserted.knots) == count + 1
    np.testing.assert_array_equal(inserted.with_knot_removed(1).knots, stroke.knots)
    with pytest.raises(InputError):
        stroke.with_knot_moved(count, (0.0, 0.0))
    polyline = Stroke(drawn_arc(), knots=stroke.knots, knot_type="polyline")
    np.testing.assert_array_equal(polyline.curve(), stroke.knots)
