"""The capsule-union field behind the synthetic binding rigs (kernels/rigs/sdf.py) against a NumPy reference,
and its coarse-to-fine grid evaluation against evaluating every node exactly."""

from __future__ import annotations

import numpy as np
import warp as wp
from reference_rigs import capsule_union
from tolerances import EXACT, KERNEL_ATOL

from warpdeform.device import launch_range, resolve_device, to_device, to_host
from warpdeform.kernels.rigs.sdf import evaluate_capsule_union_kernel
from warpdeform.rigs import capsule_union_field

CAPSULES = [((0.0, 0.0, 0.0), (0.0, 2.0, 0.0), 0.6), ((0.3, 0.0, 0.0), (1.8, -0.4, 0.2), 0.25),
            ((-0.2, 2.0, 0.0), (-1.4, 2.6, 0.1), 0.2)]
BLEND = 0.1


def _kernel(points, device):
    device = resolve_device(device)
    out = wp.empty(len(points), dtype=float, device=device)
    launch_range(evaluate_capsule_union_kernel, len(points),
                 inputs=[to_device(points, wp.vec3, device)] + [to_device(np.array([c[k] for c in CAPSULES], float), dtype, device)
                                                                for k, dtype in ((0, wp.vec3), (1, wp.vec3), (2, float))] + [BLEND],
                 outputs=[out], device=device)
    return to_host(out, np.float64)


def test_capsule_union_kernel_matches_reference(device):
    """Verify the kernel equals the point-by-point smooth-min fold, inside, outside and in the fillets."""
    points = np.random.default_rng(0).uniform((-2.0, -1.0, -1.0), (2.5, 3.5, 1.0), size=(2000, 3))
    expected = capsule_union(points, CAPSULES, BLEND)
    assert (expected < 0).any() and (expected > 0).any()
    np.testing.assert_allclose(_kernel(points, device), expected, rtol=EXACT, atol=KERNEL_ATOL)


def test_coarse_to_fine_field_matches_every_node():
    """Verify the grid field (exact within 6 cells of the surface, from a 4x coarser grid elsewhere) has
    the exact field's sign at every node and its value near the surface, so marching cubes sees the same
    surface."""
    lower, spacing = np.array([-2.0, -1.0, -1.0]), 0.05
    counts = np.array([91, 91, 41])
    field = capsule_union_field(CAPSULES, BLEND)(lower, counts, spacing)
    nodes = lower + spacing * np.indices(counts).reshape(3, -1).T
    exact = _kernel(nodes, "cpu").reshape(tuple(counts))
    np.testing.assert_array_equal(np.sign(field), np.sign(exact))
    near = np.abs(exact) <= 2 * spacing
    assert near.sum() > 1000
    np.testing.assert_array_equal(field[near], exact[near])  # the same kernel at the same nodes
