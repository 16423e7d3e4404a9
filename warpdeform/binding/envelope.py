"""Envelopes (METHOD.md 5.2): a limb radius along each bone, so a vertex is scored by its distance
minus the radius there and a thin limb whose axis is nearer does not take the side of a thick torso.

Owns: :func:`bone_open_ends` (where envelopes may extend past a bone's end), :func:`bone_radius_profile`
(the fit, sort-and-quantile kernels of ``kernels/binding/envelope.py``) and :data:`RADIUS_QUANTILE`.
Imports ``device``, ``types``, :mod:`warpdeform.binding.topology` and the kernels.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdeform.binding.topology import bone_adjacency
from warpdeform.device import resolve_device, to_device, to_host
from warpdeform.kernels.binding.envelope import (
    emit_radius_groups_kernel,
    emit_radius_keys_kernel,
    pick_group_quantile_kernel,
)
from warpdeform.kernels.records import RADIUS_BINS
from warpdeform.types import Bones, Skeleton

__all__ = ["RADIUS_QUANTILE", "bone_open_ends", "bone_radius_profile"]

RADIUS_QUANTILE = 0.25
"""Quantile of a bone's vertex distances taken as its radius (low: vertices of thicker neighbours that
the previous round put on it inflate the upper quantiles)."""


def bone_open_ends(bones: Bones, skeleton: Skeleton) -> np.ndarray:
    """Per bone, bit 1: its head is open (no candidate bone ends at its head joint: a root, or a parent
    bone vertices may not bind to); bit 2: its tail is open (no candidate bone leaves its tail joint: a
    leaf extension, or a joint whose own bones take no vertices). Envelopes extend past open ends only,
    so the cap beyond an unweighted neck or ankle leaf stays with the bone below it instead of scoring
    as if another bone continued there (issue 9's bodies: 312 -> 182 chest vertices off the clavicle)."""
    candidate = bones.bone_candidate != 0
    ends_at = np.zeros(skeleton.joint_count + 1, bool)  # index -1 (a leaf's missing child) reads False
    ends_at[bones.bone_child[candidate & (bones.bone_child >= 0)]] = True
    leaves = np.zeros(skeleton.joint_count + 1, bool)
    leaves[bones.bone_joint[candidate]] = True
    head_open = ~ends_at[bones.bone_joint]
    tail_open = ~leaves[bones.bone_child]
    return (head_open.astype(np.int32) | (tail_open.astype(np.int32) << 1)).astype(np.int32)


def bone_radius_profile(bones: Bones, vertex_bone, vertex_t, vertex_distance, *, device=None) -> np.ndarray:
    """Limb radius along each bone from a binding, (bone_count, RADIUS_BINS) float64: per bin of t the
    :data:`RADIUS_QUANTILE` of the distances of the bone's vertices in it (at least 8, else of all the
    bone's vertices); bones with no vertices take the mean of their skeleton neighbours'.

    Args:
        vertex_bone, vertex_t, vertex_distance: per vertex its bone (-1: not sampled), t and distance
            |v - a| from its attachment (scene units); host arrays or Warp arrays on ``device``.
    """
    device = resolve_device(device)
    vertex_bone = vertex_bone if isinstance(vertex_bone, wp.array) else to_device(np.asarray(vertex_bone, np.int32), wp.int32, device)
    vertex_t = vertex_t if isinstance(vertex_t, wp.array) else to_device(vertex_t, float, device)
    vertex_distance = (vertex_distance if isinstance(vertex_distance, wp.array)
                       else to_device(vertex_distance, float, device))
    # One extra group, after the bones, collects the vertices that are not sampled.
    bins, n, groups = int(RADIUS_BINS), len(vertex_bone), bones.bone_count + 1
    bin_count = wp.zeros(groups * bins, dtype=wp.int32, device=device)
    bone_count = wp.zeros(groups, dtype=wp.int32, device=device)
    bin_radius = wp.zeros(groups * bins, dtype=float, device=device)
    bone_radius = wp.zeros(groups, dtype=float, device=device)
    if n:
        # Sort by distance, then stably by group: each group's distances end up contiguous and ascending.
        distance_key = wp.empty(2 * n, dtype=float, device=device)
        distance_vertex = wp.empty(2 * n, dtype=wp.int32, device=device)
        wp.launch(emit_radius_keys_kernel, dim=n, inputs=[vertex_bone, vertex_t, vertex_distance, bones.bone_count],
                  outputs=[distance_key, distance_vertex, bin_count, bone_count], device=device)
        wp.utils.radix_sort_pairs(distance_key, distance_vertex, n)
        bin_key, bone_key = (wp.empty(2 * n, dtype=wp.int32, device=device) for _ in range(2))
        bin_value, bone_value = (wp.empty(2 * n, dtype=float, device=device) for _ in range(2))
        wp.launch(emit_radius_groups_kernel, dim=n, inputs=[distance_key, distance_vertex, vertex_bone, vertex_t, bones.bone_count],
                  outputs=[bin_key, bin_value, bone_key, bone_value], device=device)
        for key, value, count, radius in ((bin_key, bin_value, bin_count, bin_radius),
                                          (bone_key, bone_value, bone_count, bone_radius)):
            wp.utils.radix_sort_pairs(key, value, n)
            start = wp.empty_like(count)
            wp.utils.array_scan(count, start, inclusive=False)
            wp.launch(pick_group_quantile_kernel, dim=len(count), inputs=[start, count, value, RADIUS_QUANTILE],
                      outputs=[radius], device=device)
    # The fallbacks work on bone_count x RADIUS_BINS numbers: on the host.
    bin_count, bone_count = to_host(bin_count).reshape(-1, bins)[:-1], to_host(bone_count)[:-1]
    profile = np.where(bin_count >= 8, to_host(bin_radius, np.float64).reshape(-1, bins)[:-1],
                       to_host(bone_radius, np.float64)[:-1, None])
    profile[bone_count == 0] = np.nan
    adjacent = bone_adjacency(bones)
    for _ in range(bones.bone_count):
        missing = np.isnan(profile[:, 0])
        if not missing.any():
            break
        for b in np.nonzero(missing)[0]:
            known = adjacent[b] & ~missing
            if known.any():
                profile[b] = profile[known].mean(axis=0)
    return np.nan_to_num(profile, nan=0.0)
