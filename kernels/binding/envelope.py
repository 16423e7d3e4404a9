"""Envelopes (METHOD.md 5.2): a limb radius per bone and bin of t, fitted from a binding and read by
the envelope score of visible projection and adjacency repair.

Fit (``warpdeform.binding.envelope.bone_radius_profile``): per (bone, t bin) and per bone, a quantile of
the vertices' distances from their attachments. Sorting by distance, then stably by group, leaves every
group's distances contiguous and ascending, so each quantile is one lookup.
"""

import warp as wp

from warpdeform.kernels.records import RADIUS_BINS

wp.set_module_options({"enable_backward": False})


@wp.func
def envelope_radius(bone_radius: wp.array2d[float], bone_open_end: wp.array[wp.int32], b: int, t: float) -> float:
    """Limb radius of bone ``b`` at ``t``: linear between the centres of its RADIUS_BINS bins. Beyond an
    end that another bone continues (t clamped to 0 below a parent bone, to 1 above a child) it is 0:
    the region past a joint belongs to the bones on the far side, not to this bone's envelope."""
    if t <= 0.0 and (bone_open_end[b] & 1) == 0:
        return 0.0
    if t >= 1.0 and (bone_open_end[b] & 2) == 0:
        return 0.0
    x = wp.clamp(t * float(RADIUS_BINS) - 0.5, 0.0, float(RADIUS_BINS - 1))
    k = wp.min(int(x), RADIUS_BINS - 2)
    f = x - float(k)
    return bone_radius[b, k] * (1.0 - f) + bone_radius[b, k + 1] * f


@wp.func
def envelope_centre(bone_centre: wp.array2d[wp.vec3], b: int, t: float) -> wp.vec3:
    """Cross-section centre of bone ``b``'s limb at ``t``, relative to the axis: linear between the
    centres of its RADIUS_BINS bins (the end bins' values past the ends)."""
    x = wp.clamp(t * float(RADIUS_BINS) - 0.5, 0.0, float(RADIUS_BINS - 1))
    k = wp.min(int(x), RADIUS_BINS - 2)
    f = x - float(k)
    return bone_centre[b, k] * (1.0 - f) + bone_centre[b, k + 1] * f


@wp.func
def envelope_score(bone_radius: wp.array2d[float], bone_centre: wp.array2d[wp.vec3],
                   bone_open_end: wp.array[wp.int32], b: int, v: wp.vec3, attach: wp.vec3, t: float) -> float:
    """The envelope score of vertex ``v`` on bone ``b`` at attachment ``attach`` (parameter ``t``): its
    distance from the limb's cross-section centre there minus the limb's radius (both 0: the plain
    distance |v - a|). Measuring from the centre rather than the axis is what keeps a thigh whose femur
    sits towards the outside of the leg from losing its inner side to the pelvis (issue 9)."""
    closed = (t <= 0.0 and (bone_open_end[b] & 1) == 0) or (t >= 1.0 and (bone_open_end[b] & 2) == 0)
    if closed:
        # Past an end another bone continues: the plain distance to the joint (radius 0, no centre).
        return wp.length(v - attach)
    return wp.length(v - attach - envelope_centre(bone_centre, b, t)) - envelope_radius(bone_radius, bone_open_end, b, t)


@wp.func
def group_bone(b: int, unused_bone: int) -> int:
    """The envelope-fit group of a vertex on bone ``b``: ``unused_bone`` when it is on none (-1)."""
    if b < 0:
        return unused_bone
    return b


@wp.func
def radius_bin(t: float) -> int:
    """The RADIUS_BINS bin of t in [0, 1]."""
    return wp.min(int(t * float(RADIUS_BINS)), RADIUS_BINS - 1)


@wp.kernel
def measure_envelope_samples_kernel(
    vertex_position: wp.array[wp.vec3],
    attach: wp.array[wp.vec3],
    vertex_bone: wp.array[wp.int32],
    vertex_t: wp.array[float],
    plain_bone: wp.array[wp.int32],
    bone_centre: wp.array2d[wp.vec3],
    bone_open_end: wp.array[wp.int32],
    # outputs
    vertex_distance: wp.array[float],
    sample_bone: wp.array[wp.int32],
):
    # What an envelope fit samples: the distance from the cross-section centre (|v - a| while the centres
    # are 0) of the vertices still on the bone the plain visible projection gave them (-1 for the others:
    # a vertex an envelope moved must not inflate its new bone's radius), except those clamped past an
    # open end: beyond a leaf (the top of the torso's cap past an unweighted neck) the distances fall
    # towards the cap's tip and pulled the end bin's radius below the limb's (issue 9: 0.19 where the
    # torso's top measures 0.35), so the chest's top went to the clavicle beside it.
    i = wp.tid()
    b = vertex_bone[i]
    centre = wp.vec3(0.0, 0.0, 0.0)
    if b >= 0:
        centre = envelope_centre(bone_centre, b, vertex_t[i])
    vertex_distance[i] = wp.length(vertex_position[i] - attach[i] - centre)
    if b != plain_bone[i]:
        b = -1
    if b >= 0:
        t = vertex_t[i]
        if (t <= 0.0 and (bone_open_end[b] & 1) != 0) or (t >= 1.0 and (bone_open_end[b] & 2) != 0):
            b = -1
    sample_bone[i] = b


@wp.kernel
def emit_radius_keys_kernel(
    vertex_bone: wp.array[wp.int32],
    vertex_t: wp.array[float],
    vertex_distance: wp.array[float],
    unused_bone: int,
    # outputs
    distance_key: wp.array[float],
    distance_vertex: wp.array[wp.int32],
    bin_count: wp.array[wp.int32],
    bone_count: wp.array[wp.int32],
):
    # Sort keys (distance, vertex) and the group sizes: bin b * RADIUS_BINS + k, bone b; vertices on no
    # bone (-1) go to the last group, ``unused_bone``, which sorts last and is not read.
    i = wp.tid()
    b = group_bone(vertex_bone[i], unused_bone)
    distance_key[i] = vertex_distance[i]
    distance_vertex[i] = i
    wp.atomic_add(bin_count, b * RADIUS_BINS + radius_bin(vertex_t[i]), 1)
    wp.atomic_add(bone_count, b, 1)


@wp.kernel
def emit_radius_groups_kernel(
    distance_key: wp.array[float],
    distance_vertex: wp.array[wp.int32],
    vertex_bone: wp.array[wp.int32],
    vertex_t: wp.array[float],
    unused_bone: int,
    # outputs
    bin_key: wp.array[wp.int32],
    bin_value: wp.array[float],
    bone_key: wp.array[wp.int32],
    bone_value: wp.array[float],
):
    # In ascending distance order: each distance keyed by its bin and by its bone, for the stable group sorts.
    k = wp.tid()
    i = distance_vertex[k]
    b = group_bone(vertex_bone[i], unused_bone)
    bin_key[k] = b * RADIUS_BINS + radius_bin(vertex_t[i])
    bin_value[k] = distance_key[k]
    bone_key[k] = b
    bone_value[k] = distance_key[k]


@wp.kernel
def pick_group_quantile_kernel(
    group_start: wp.array[wp.int32],
    group_count: wp.array[wp.int32],
    sorted_value: wp.array[float],
    quantile: float,
    # outputs
    group_value: wp.array[float],
):
    # Linear-interpolated quantile of each group's ascending values (numpy's default method); 0 when empty.
    g = wp.tid()
    count = group_count[g]
    group_value[g] = 0.0
    if count > 0:
        position = quantile * float(count - 1)
        low = wp.min(int(position), count - 1)
        high = wp.min(low + 1, count - 1)
        f = position - float(low)
        start = group_start[g]
        group_value[g] = sorted_value[start + low] * (1.0 - f) + sorted_value[start + high] * f


# Centre fit (``warpdeform.binding.envelope.bone_centre_profile``): the samples sorted by (bone, t bin)
# group, stably, so each group's samples are contiguous and in vertex order; one thread per group then
# sums them in that order, in float64 (the same sums, in the same order, as NumPy's ``bincount``: results
# do not depend on thread scheduling, as float atomics would).


@wp.kernel
def emit_centre_keys_kernel(
    vertex_bone: wp.array[wp.int32],
    plain_bone: wp.array[wp.int32],
    vertex_t: wp.array[float],
    bone_fits: wp.array[wp.int32],
    unused_group: int,
    # outputs
    sample_key: wp.array[wp.int32],
    sample_vertex: wp.array[wp.int32],
    group_count: wp.array[wp.int32],
):
    # A vertex samples its bone's bin when it is still on its plain bone, the bone may fit a centre and t
    # is strictly inside (0, 1) (its offset is then perpendicular to the bone); the others go to
    # ``unused_group``, which sorts last and is not read.
    i = wp.tid()
    b = vertex_bone[i]
    t = vertex_t[i]
    group = unused_group
    if b >= 0:
        if b == plain_bone[i] and t > 0.0 and t < 1.0 and bone_fits[b] != 0:
            group = b * RADIUS_BINS + radius_bin(t)
    sample_key[i] = group
    sample_vertex[i] = i
    wp.atomic_add(group_count, group, 1)


@wp.kernel
def gather_centre_samples_kernel(
    sample_key: wp.array[wp.int32],
    sample_vertex: wp.array[wp.int32],
    vertex_position: wp.array[wp.vec3d],
    attach: wp.array[wp.vec3],
    bone_e1: wp.array[wp.vec3d],
    bone_e2: wp.array[wp.vec3d],
    unused_group: int,
    # outputs
    sample_offset: wp.array[wp.vec3d],
    sample_x: wp.array[wp.float64],
    sample_y: wp.array[wp.float64],
):
    # In group order: each sample's offset v - a and its coordinates in the plane across its bone.
    k = wp.tid()
    group = sample_key[k]
    if group >= unused_group:
        return
    i = sample_vertex[k]
    b = group // RADIUS_BINS
    offset = vertex_position[i] - wp.vec3d(attach[i])
    e1 = bone_e1[b]
    e2 = bone_e2[b]
    sample_offset[k] = offset
    sample_x[k] = offset[0] * e1[0] + offset[1] * e1[1] + offset[2] * e1[2]
    sample_y[k] = offset[0] * e2[0] + offset[1] * e2[1] + offset[2] * e2[2]


@wp.func
def circle_octant(dx: wp.float64, dy: wp.float64) -> int:
    """The 45-degree sector of (dx, dy), floor((atan2(dy, dx) + pi) / (pi / 4)) clipped to 7, by
    comparisons (signed zeros read as +0)."""
    ax = wp.abs(dx)
    ay = wp.abs(dy)
    if dy == wp.float64(0.0):
        if dx < wp.float64(0.0):
            return 7
        return 4
    if dy < wp.float64(0.0):
        if dx < wp.float64(0.0):
            if ay >= ax:
                return 1
            return 0
        if ay > ax:
            return 2
        return 3
    if dx > wp.float64(0.0):
        if ay >= ax:
            return 5
        return 4
    if ay > ax:
        return 6
    return 7


@wp.kernel
def fit_group_circles_kernel(
    group_start: wp.array[wp.int32],
    group_count: wp.array[wp.int32],
    sample_x: wp.array[wp.float64],
    sample_y: wp.array[wp.float64],
    # outputs
    group_circle: wp.array[wp.vec3d],
    group_rms: wp.array[wp.float64],
    group_octants: wp.array[wp.int32],
):
    # An algebraic (Kasa) circle per group: x^2 + y^2 + D x + E y + F = 0 in least squares, from the
    # group's moments; (cx, cy, radius) = (-D/2, -E/2, sqrt(cx^2 + cy^2 - F)), 0 where the normal
    # equations are singular. Then the RMS of the samples' distances from the circle and the number of
    # the eight sectors around the centre that hold samples.
    g = wp.tid()
    start = group_start[g]
    end = start + group_count[g]
    zero = wp.float64(0.0)
    group_circle[g] = wp.vec3d(zero, zero, zero)
    group_rms[g] = zero
    group_octants[g] = 0
    sn = zero
    sx = zero
    sy = zero
    sxx = zero
    sxy = zero
    syy = zero
    sxz = zero
    syz = zero
    sz = zero
    for k in range(start, end):
        x = sample_x[k]
        y = sample_y[k]
        z = x * x + y * y
        sn += wp.float64(1.0)
        sx += x
        sy += y
        sxx += x * x
        sxy += x * y
        syy += y * y
        sxz += x * z
        syz += y * z
        sz += z
    normal = wp.mat33d(sxx, sxy, sx, sxy, syy, sy, sx, sy, sn)
    det = wp.determinant(normal)
    if not (wp.abs(det) > wp.float64(1.0e-300)):
        return
    solution = wp.inverse(normal) * wp.vec3d(-sxz, -syz, -sz)
    cx = wp.float64(-0.5) * solution[0]
    cy = wp.float64(-0.5) * solution[1]
    radius = wp.sqrt(wp.max(cx * cx + cy * cy - solution[2], zero))
    square = zero
    sectors = int(0)
    for k in range(start, end):
        dx = sample_x[k] - cx
        dy = sample_y[k] - cy
        residual = wp.sqrt(dx * dx + dy * dy) - radius
        square += residual * residual
        sectors = sectors | (1 << circle_octant(dx, dy))
    covered = int(0)
    for s in range(8):
        covered += (sectors >> s) & 1
    group_circle[g] = wp.vec3d(cx, cy, radius)
    group_rms[g] = wp.sqrt(square / wp.max(sn, wp.float64(1.0)))
    group_octants[g] = covered


@wp.kernel
def measure_group_spread_kernel(
    group_start: wp.array[wp.int32],
    group_count: wp.array[wp.int32],
    sample_offset: wp.array[wp.vec3d],
    proposed_centre: wp.array2d[wp.vec3d],
    proposed: wp.array2d[wp.int32],
    # outputs
    spread_mean: wp.array2d[wp.float64],
    spread_rms: wp.array2d[wp.float64],
):
    # Per (proposal, group) where ``proposed``: the mean and the RMS deviation of the group's samples'
    # distances from the proposed centre (a group without samples: 0 and 0).
    p, g = wp.tid()
    zero = wp.float64(0.0)
    spread_mean[p, g] = zero
    spread_rms[p, g] = zero
    if proposed[p, g] == 0:
        return
    start = group_start[g]
    end = start + group_count[g]
    n = wp.max(wp.float64(group_count[g]), wp.float64(1.0))
    centre = proposed_centre[p, g]
    total = zero
    for k in range(start, end):
        total += wp.length(sample_offset[k] - centre)
    mean = total / n
    square = zero
    for k in range(start, end):
        deviation = wp.length(sample_offset[k] - centre) - mean
        square += deviation * deviation
    spread_mean[p, g] = mean
    spread_rms[p, g] = wp.sqrt(square / n)
