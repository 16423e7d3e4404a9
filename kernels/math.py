"""Device helpers (``@wp.func``) shared by the kernel modules.

Conventions: column vectors, Warp quaternions stored (x, y, z, w), lengths in scene units.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

# Array element types generic over the float precision (a kernel taking them is compiled per precision it
# is launched with): quaternions and 4x4 matrices of float32 or float64.
FloatQuat = wp.types.quaternion(dtype=wp.Float)
FloatMat44 = wp.types.matrix(shape=(4, 4), dtype=wp.Float)


@wp.func
def closest_t_on_segment(point: wp.vec3, head: wp.vec3, tail: wp.vec3) -> float:
    """Parameter t in [0, 1] of the point of segment head->tail closest to ``point`` (0 for a point bone)."""
    axis = tail - head
    length_sq = wp.dot(axis, axis)
    if length_sq <= 0.0:
        return 0.0
    return wp.clamp(wp.dot(point - head, axis) / length_sq, 0.0, 1.0)


@wp.func
def distance_to_segment(point: wp.vec3, head: wp.vec3, tail: wp.vec3) -> float:
    """Distance from ``point`` to segment head->tail."""
    t = closest_t_on_segment(point, head, tail)
    return wp.length(point - (head + t * (tail - head)))


@wp.func
def beats(distance: float, overshoot: float, best_distance: float, best_overshoot: float, tolerance: float) -> bool:
    """Whether a candidate (distance, overshoot) beats the best so far: nearer by more than ``tolerance``,
    or as near within it and overshooting its bone less (the deterministic tie rule of binding)."""
    if distance < best_distance - tolerance:
        return True
    return distance <= best_distance + tolerance and overshoot < best_overshoot - tolerance


@wp.func
def segment_overshoot(point: wp.vec3, head: wp.vec3, tail: wp.vec3) -> float:
    """Distance along the bone axis by which ``point`` lies beyond either end of the segment (0 inside)."""
    axis = tail - head
    length_sq = wp.dot(axis, axis)
    if length_sq <= 0.0:
        return 0.0
    length = wp.sqrt(length_sq)
    along = wp.dot(point - head, axis) / length
    if along < 0.0:
        return -along
    if along > length:
        return along - length
    return 0.0


@wp.func
def dual_quat_translation(real: wp.quatd, dual: wp.quatd) -> wp.vec3d:
    """Translation 2 * imag(dual * conj(real)) of a unit dual quaternion (float64, as GfDualQuatd)."""
    t = dual * wp.quat_inverse(real)
    return wp.float64(2.0) * wp.vec3d(t[0], t[1], t[2])


@wp.func
def polar_rotation(linear: wp.mat33) -> wp.mat33:
    """Orthogonal polar factor U of ``linear`` = U P (column vectors), a reflection turned into a rotation."""
    u, _sigma, v = wp.svd3(linear)
    rotation = u * wp.transpose(v)
    if wp.determinant(rotation) < 0.0:
        rotation = -rotation
    return rotation


@wp.func
def polar_rotation64(linear: wp.mat33d) -> wp.mat33d:
    """Orthogonal polar factor U of a non-singular ``linear`` = U P (column vectors), in float64, by
    Newton's iteration U <- (U + U^-T) / 2 (Higham), determinant-scaled while far from orthogonal.

    Converges to rounding (~1e-16) in a handful of steps for skinning transforms, where ``wp.svd3`` in
    float32 leaves the factor off by ~1e-6 (it misses UsdSkel by that times the distance from the
    origin). A reflection is turned into a rotation by negating it, as GfMatrix4d::Factor does.
    """
    u = linear
    for _step in range(32):
        inverse_t = wp.transpose(wp.inverse(u))
        gamma = wp.float64(1.0)
        det = wp.abs(wp.determinant(u))
        if wp.abs(det - wp.float64(1.0)) > wp.float64(1.0e-3):
            gamma = wp.pow(det, wp.float64(-1.0 / 3.0))
        nxt = wp.float64(0.5) * (gamma * u + inverse_t / gamma)
        change = wp.float64(0.0)
        for r in range(3):
            for c in range(3):
                change = wp.max(change, wp.abs(nxt[r, c] - u[r, c]))
        u = nxt
        if change < wp.float64(1.0e-14):
            break
    if wp.determinant(u) < wp.float64(0.0):
        u = -u
    return u


@wp.func
def upper_left64(m: wp.mat44d) -> wp.mat33d:
    return wp.mat33d(m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2])


@wp.func
def upper_left(m: wp.mat44) -> wp.mat33:
    return wp.mat33(m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2])


@wp.func
def translation_of(m: wp.mat44) -> wp.vec3:
    return wp.vec3(m[0, 3], m[1, 3], m[2, 3])


@wp.func
def quat_power(q: wp.quat, exponent: float) -> wp.quat:
    """q^exponent for a unit quaternion: the same axis, ``exponent`` times the angle.

    The angle is taken from q's own hemisphere (w < 0 means a rotation past 180 degrees), so a
    temporally coherent sign keeps fractional rotations continuous through half turns.
    """
    v = wp.vec3(q[0], q[1], q[2])
    sin_half = wp.length(v)
    if sin_half < 1.0e-9:
        return wp.quat_identity()
    half = wp.atan2(sin_half, q[3]) * exponent
    axis = v / sin_half
    s = wp.sin(half)
    return wp.quat(axis[0] * s, axis[1] * s, axis[2] * s, wp.cos(half))


@wp.func
def axis_half_angle(q: wp.quat) -> wp.vec4:
    """(axis, half angle) of a unit quaternion, the angle read from q's own hemisphere (see quat_power)."""
    v = wp.vec3(q[0], q[1], q[2])
    sin_half = wp.length(v)
    if sin_half < 1.0e-9:
        return wp.vec4(1.0, 0.0, 0.0, 0.0)
    axis = v / sin_half
    return wp.vec4(axis[0], axis[1], axis[2], wp.atan2(sin_half, q[3]))


@wp.func
def sin_cos(x: float) -> wp.vec2:
    """(sin x, cos x) in float32, inline and branch-free, for the per-vertex rotations.

    The C library's ``sinf``/``cosf`` that ``wp.sin``/``wp.cos`` call on the CPU are opaque calls the
    compiler cannot inline or schedule around (bench/RESULTS.md 2026-12-24, issue 14 item 4). Here:
    Cody-Waite reduction by pi/2 in three parts to r in [-pi/4, pi/4] and Cephes' ``sinf``/``cosf``
    minimax polynomials, the quadrant picked by selects; an angle of 0 gives (0, 1) exactly. Error
    <= 2e-7 absolute for |x| <= 1e4 (``tests/test_kernels.py::test_sin_cos_against_numpy``). Fast only
    where the module contracts to FMA (``kernels/deform/attach.py``'s ``CPU_FLAGS``).
    """
    k = wp.round(x * 0.63661977236758134)
    r = ((x - k * 1.5703125) - k * 4.837512969970703125e-4) - k * 7.54978995489188216e-8
    r2 = r * r
    s = r + r * r2 * (-1.6666654611e-1 + r2 * (8.3321608736e-3 + r2 * -1.9515295891e-4))
    c = 1.0 - 0.5 * r2 + r2 * r2 * (4.166664568298827e-2 + r2 * (-1.388731625493765e-3 + r2 * 2.443315711809948e-5))
    quadrant = int(k) & 3
    sine = wp.where((quadrant & 1) == 0, s, c)
    cosine = wp.where((quadrant & 1) == 0, c, s)
    sine = wp.where(quadrant >= 2, -sine, sine)
    cosine = wp.where(quadrant == 1 or quadrant == 2, -cosine, cosine)
    return wp.vec2(sine, cosine)


@wp.func
def quat_from_axis_half(axis_half: wp.vec4, exponent: float) -> wp.quat:
    """The rotation about axis_half's axis by ``exponent`` times its angle (quat_power, precomputed axis)."""
    sc = sin_cos(axis_half[3] * exponent)
    return wp.quat(axis_half[0] * sc[0], axis_half[1] * sc[0], axis_half[2] * sc[0], sc[1])


@wp.func
def quat_from_axis_angle_fast(axis: wp.vec3, angle: float) -> wp.quat:
    """``wp.quat_from_axis_angle`` for a unit axis, through :func:`sin_cos`."""
    sc = sin_cos(0.5 * angle)
    return wp.quat(axis[0] * sc[0], axis[1] * sc[0], axis[2] * sc[0], sc[1])


@wp.func
def zone_profile(x: float, smooth: int) -> float:
    """Profile S on [0, 1]: linear, or smoothstep 3x^2 - 2x^3 when ``smooth`` is non-zero."""
    x = wp.clamp(x, 0.0, 1.0)
    if smooth != 0:
        return x * x * (3.0 - 2.0 * x)
    return x


@wp.func
def smoothstep01(x: float) -> float:
    x = wp.clamp(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@wp.func
def align_sign(q: wp.quat, reference: wp.quat) -> wp.quat:
    """q or -q, whichever lies in reference's hemisphere (the same rotation, a continuous sign)."""
    if wp.dot(q, reference) < 0.0:
        return -q
    return q
