"""Signed distance of a union of capsules, for the synthetic binding rigs (METHOD.md section 10)."""

import warp as wp

from warpdeform.kernels.math import distance_to_segment

wp.set_module_options({"enable_backward": False})


@wp.func
def smooth_min(a: float, b: float, k: float) -> float:
    """Polynomial smooth minimum: min(a, b) rounded over a band of width k (k > 0)."""
    h = wp.max(k - wp.abs(a - b), 0.0) / k
    return wp.min(a, b) - h * h * k * 0.25


@wp.kernel
def evaluate_capsule_union_kernel(
    first_point: int,
    point: wp.array[wp.vec3],
    capsule_head: wp.array[wp.vec3],
    capsule_tail: wp.array[wp.vec3],
    capsule_radius: wp.array[float],
    blend: float,
    # outputs
    distance: wp.array[float],
):
    # Signed distance of capsule 0 smooth-unioned with each further capsule in order (the same fold as
    # the NumPy builders in warpdeform.rigs.sdf).
    i = first_point + wp.tid()
    p = point[i]
    value = float(0.0)
    for c in range(capsule_head.shape[0]):
        d = distance_to_segment(p, capsule_head[c], capsule_tail[c]) - capsule_radius[c]
        if c == 0:
            value = d
        else:
            value = smooth_min(value, d, blend)
    distance[i] = value
