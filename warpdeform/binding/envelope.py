"""Envelopes (METHOD.md 5.2): a limb radius along each bone, so a vertex is scored by its distance
minus the radius there and a thin limb whose axis is nearer does not take the side of a thick torso.

Owns: :func:`bone_open_ends` (where envelopes may extend past a bone's end), :func:`bone_centre_profile`
(where the limb's cross-section centre is, when the bone is off-centre in it: per-group circle fits over
samples sorted by group, kernels of ``kernels/binding/envelope.py``), :func:`bone_radius_profile`
(the fit, sort-and-quantile kernels of the same module), :func:`side_branch_children`
(which bones are side branches: a clavicle beside the neck), :func:`cap_side_branches` (side branches no
wider than the limb they lead to) and :data:`RADIUS_QUANTILE`.
Imports ``device``, ``types``, :mod:`warpdeform.binding.topology` and the kernels.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdeform.binding.topology import bone_adjacency
from warpdeform.device import as_device, resolve_device, to_device, to_host
from warpdeform.kernels.binding.envelope import (
    emit_centre_keys_kernel,
    emit_radius_groups_kernel,
    emit_radius_keys_kernel,
    fit_group_circles_kernel,
    gather_centre_samples_kernel,
    measure_group_spread_kernel,
    pick_group_quantile_kernel,
)
from warpdeform.kernels.records import RADIUS_BINS
from warpdeform.types import Bones, Skeleton

__all__ = ["CENTRE_ROUNDNESS", "RADIUS_QUANTILE", "bone_centre_profile", "bone_open_ends", "bone_radius_profile",
           "cap_side_branches", "side_branch_children"]

RADIUS_QUANTILE = 0.25
"""Quantile of a bone's vertex distances taken as its radius (low: vertices of thicker neighbours that
the previous round put on it inflate the upper quantiles)."""


CENTRE_ROUNDNESS = 0.1
"""Largest RMS deviation of a cross-section's samples from their fitted circle, relative to its radius,
for the circle's centre to be used (a bin spanning a branching limb or a fillet is not round)."""

CENTRE_MIN_OFFSET = 0.3
"""Smallest centre offset used, relative to the fitted radius. Measured on the shared assets, whose
bones sit near their limbs' centres: using every offset above 0.1 r lowered CesiumMan's agreement with
its artist's weights from 98.20 % to 98.14 %, from 0.2 r it is 98.23 %, as from 0.3 r, where R3's gap
edges rise least (0.628 % -> 0.668 %). A bone whose bins agree on the centre may use a smaller offset
(:data:`CENTRE_CONSISTENT_OFFSET`); lowering this floor itself to 0.15 or 0.2 r for every bin nearly
doubled the creature's torn edges (156 -> 283 at spacing 0.04)."""

CENTRE_CONSISTENT_OFFSET = 0.05
"""Smallest centre offset, relative to the radius, used on a bone where :data:`CENTRE_CONSISTENT_BINS`
bins that pass every other gate have centres within :data:`CENTRE_CONSISTENCY` radii of their mean: an
off-centre spine (issue 9's random bodies place it 0-0.45 torso radii towards the back) is the same
offset in every bin, where noise is not. The floor equals that agreement: an offset smaller than the
bins' allowed disagreement cannot be told from the axis. Measured (issue 9's seventh session; 0.15 r
before): body 45's spine sits 0.12 r off its torso's axis, its five torso bins fit round (RMS 0.002 r)
and agree within 0.01 r, but had no centre, so the chest's side under a deep shoulder scored nearer the
upper arm and the repair put 12 of its vertices on the clavicle. Over the family at spacing 0.05 the
vertices of other limbs that move fall from 3 / 21 / 16 to 0 / 4 / 2 (hip, arm, both) and those left
behind from 3 to 0; R3-R6, the creature and the shared assets bind as before."""

CENTRE_CONSISTENT_BINS = 2
"""Bins that must agree for :data:`CENTRE_CONSISTENT_OFFSET`."""

CENTRE_CONSISTENCY = 0.05
"""Largest distance of an agreeing bin's centre from the bins' mean centre, relative to its radius."""

CENTRE_SIBLING_ANGLE = 45.0
"""Degrees: a bone leaving its head joint within this angle of another candidate bone leaving it (fingers
from a palm) gets no centre, as their limbs share a cross-section near the joint."""

CENTRE_EXTEND_SIBLING_ANGLE = 60.0
"""Degrees: a bin whose own samples do not fix a centre takes a fitted neighbour's
(:func:`bone_centre_profile`), except on a bone leaving its head joint within this angle of a sibling:
there the two limbs share their cross-sections (R5's finger connectors, 55 degrees apart; extending into
them raised R5's gap edges from 0.68 % to 0.79 %)."""

SIDE_BRANCH_BINS = int(RADIUS_BINS)
"""Bins, from the head, of a side branch's envelope that :func:`cap_side_branches` narrows: all of them
since issue 9's fourth session, when side branches also stopped fitting a centre (issue 9's third
session capped the first 2; capping all 4 then, with the trunk's centre still on the clavicle, left 3 arm
vertices behind in 2 bodies of the randomised family; with neither the trunk's radius nor its centre on
the clavicle, none)."""

OPEN_HEAD_BACKWARD_ANGLE = 45.0
"""Degrees: a bone's head is not open (:func:`bone_open_ends`) when another candidate bone leaves the same
joint within this angle of the bone's reversed axis. Two hip connectors leaving a root pelvis in opposite
directions each had an open head, so the right one's envelope, carrying the torso's centre and radius,
reached past the pelvis into the left crotch and took its fillet (issue 9's body 39 at spacing 0.05: a
left-thigh vertex then stayed behind through the repair)."""

CENTRE_MIN_SAMPLES = 12
"""Fewest samples of a (bone, t bin) for a centre fit."""

CENTRE_MIN_OCTANTS = 6
"""Fewest of the eight 45-degree sectors around the fitted centre that must hold samples: an arc of a
cross-section (a limb's side shared with another bone) does not fix its centre."""


def _bone_directions(bones: Bones) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per bone its unit axis (bone_count, 3) (0 for zero length) and length (bone_count,), and the
    (bone_count, bone_count) mask of candidate siblings: other candidate bones leaving the same joint."""
    axis = bones.bone_tail - bones.bone_head
    length = np.linalg.norm(axis, axis=1)
    u = np.divide(axis, length[:, None], out=np.zeros_like(axis), where=length[:, None] > 0)
    joint = np.asarray(bones.bone_joint)
    candidate = np.asarray(bones.bone_candidate) != 0
    sibling = (joint[:, None] == joint[None, :]) & candidate[None, :] & ~np.eye(bones.bone_count, dtype=bool)
    return u, length, sibling


class _CentreSamples:
    """The centre fit's samples on the device, sorted by (bone, t bin) group: each group's samples are
    contiguous and in vertex order, so per-group sums run in a fixed order (deterministic on every
    device, and the same sums NumPy's ``bincount`` forms)."""

    def __init__(self, points, vertex_bone, plain_bone, vertex_t, attach, fits, e1, e2, device):
        self.device = device
        self.groups = groups = len(fits) * int(RADIUS_BINS)
        n = len(vertex_bone)
        key = wp.empty(2 * n, dtype=wp.int32, device=device)
        vertex = wp.empty(2 * n, dtype=wp.int32, device=device)
        count = wp.zeros(groups + 1, dtype=wp.int32, device=device)
        wp.launch(emit_centre_keys_kernel, dim=n,
                  inputs=[vertex_bone, plain_bone, vertex_t, to_device(fits.astype(np.int32), wp.int32, device), groups],
                  outputs=[key, vertex, count], device=device)
        wp.utils.radix_sort_pairs(key, vertex, n)
        self.start = wp.empty_like(count)
        wp.utils.array_scan(count, self.start, inclusive=False)
        self.count = count
        self.offset = wp.empty(n, dtype=wp.vec3d, device=device)
        self.x = wp.empty(n, dtype=wp.float64, device=device)
        self.y = wp.empty(n, dtype=wp.float64, device=device)
        wp.launch(gather_centre_samples_kernel, dim=n,
                  inputs=[key, vertex, points, attach, to_device(e1, wp.vec3d, device), to_device(e2, wp.vec3d, device),
                          groups],
                  outputs=[self.offset, self.x, self.y], device=device)
        self.samples = to_host(count)[:groups].astype(np.float64)

    def fit_circles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per group (cx, cy, radius) (groups, 3) of its Kasa circle (0 where singular), the RMS of its
        samples' distances from that circle (groups,) and the sectors around the centre they cover."""
        circle = wp.empty(self.groups, dtype=wp.vec3d, device=self.device)
        rms = wp.empty(self.groups, dtype=wp.float64, device=self.device)
        octants = wp.empty(self.groups, dtype=wp.int32, device=self.device)
        wp.launch(fit_group_circles_kernel, dim=self.groups, inputs=[self.start, self.count, self.x, self.y],
                  outputs=[circle, rms, octants], device=self.device)
        return to_host(circle), to_host(rms), to_host(octants)

    def spread(self, centre: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per proposal and group where ``active`` (k, groups), the mean and the RMS deviation of the
        group's samples' distances from the proposed ``centre`` (k, groups, 3); a group lies on that
        circle when the RMS is within CENTRE_ROUNDNESS of the mean (a group without samples: 0 <= 0)."""
        mean = wp.empty(active.shape, dtype=wp.float64, device=self.device)
        rms = wp.empty(active.shape, dtype=wp.float64, device=self.device)
        wp.launch(measure_group_spread_kernel, dim=active.shape,
                  inputs=[self.start, self.count, self.offset, to_device(centre, wp.vec3d, self.device),
                          to_device(active.astype(np.int32), wp.int32, self.device)],
                  outputs=[mean, rms], device=self.device)
        return to_host(mean), to_host(rms)


def bone_centre_profile(bones: Bones, points, vertex_bone, vertex_t, attach, previous=None, *, plain_bone=None,
                        device=None) -> np.ndarray:
    """Cross-section centre of each bone's limb per bin of t, relative to the bone's axis, (bone_count,
    RADIUS_BINS, 3) float64: an algebraic (Kasa) circle fit, in the plane across the bone, of the
    sampled vertices' offsets from their attachments. 0 (the axis) where the fit is not trusted: fewer
    than :data:`CENTRE_MIN_SAMPLES`, less than :data:`CENTRE_MIN_OCTANTS` sectors covered, not round to
    :data:`CENTRE_ROUNDNESS`, nearer the axis than :data:`CENTRE_MIN_OFFSET` of the radius (than
    :data:`CENTRE_CONSISTENT_OFFSET` on a bone whose bins agree on the centre), and on bones
    that leave their head joint within :data:`CENTRE_SIBLING_ANGLE` of another candidate bone (fingers
    from a palm share one cross-section there, so each sees only a part of it: fitting them too, without
    the offset floor, raised R5's gap edges from 0.63 % to 0.78 %). A spine leaving the pelvis beside two
    hip connectors at right angles keeps its centre: the torso's lower cap then stays with it. Side
    branches (:func:`side_branch_children`: a clavicle beside the neck) get none: their samples near the
    trunk are the trunk's own, whose circle fitted across the clavicle is the torso's top and pulled the
    chest's front onto the clavicle, inside the shoulder's smoothing zone (issue 9's randomised family:
    raising an arm moved chest vertices in 38 of 50 bodies, 22 without it and the cap on every bin).
    Only samples with t strictly inside (0, 1) count, whose offsets are perpendicular to the bone.
    A bin that does not fix a centre itself then takes a trusted neighbour's when its samples lie on
    that circle (:func:`_extend_centres`): the bins of a limb's side the legs or arms cover, and bins
    without samples, follow the rest of the limb.

    The per-sample work (the groups' moments, roundness, sectors and the extensions' spreads) runs in the
    kernels of ``kernels/binding/envelope.py``, one thread per group summing its samples in vertex order
    (deterministic); the gates work on the bone_count x RADIUS_BINS groups on the host.

    Args:
        points: (vertex_count, 3) rest positions (float64; a ``wp.vec3d`` array on ``device`` is used as is).
        vertex_bone: (vertex_count,) the sampled bone per vertex (-1: not sampled).
        vertex_t, attach: (vertex_count,) t and (vertex_count, 3) attachment points of that binding (read
            as float32, as a binding stores them).
        previous: optional (bone_count, RADIUS_BINS, 3) centres of the previous round (0: none); see
            :func:`_keep_previous_centres`.
        plain_bone: optional (vertex_count,) bones; a vertex samples only when its bone equals this one
            (the envelope fit's plain projection). Host arrays or Warp arrays on ``device``.
    """
    device = resolve_device(device)
    bins, count = int(RADIUS_BINS), bones.bone_count
    centre = np.zeros((count, bins, 3))
    if len(vertex_t) == 0 or count == 0:
        return centre
    candidate = np.asarray(bones.bone_candidate) != 0
    u, length, sibling = _bone_directions(bones)
    alongside = (sibling & (u @ u.T >= np.cos(np.radians(CENTRE_SIBLING_ANGLE)))).any(axis=1)
    fits = candidate & (length > 0) & ~alongside
    fits[list(side_branch_children(bones))] = False
    # A frame across each bone: e1 = u x (the world axis least aligned with u), e2 = u x e1.
    pick = np.eye(3)[np.argmin(np.abs(u), axis=1)]
    e1 = np.cross(u, pick)
    e1 /= np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-300)
    e2 = np.cross(u, e1)
    def bones_on_device(values):
        return as_device(values if isinstance(values, wp.array) else np.asarray(values, np.int32), wp.int32, device)

    vertex_bone = bones_on_device(vertex_bone)
    plain = vertex_bone if plain_bone is None else bones_on_device(plain_bone)
    sampled = _CentreSamples(as_device(points, wp.vec3d, device), vertex_bone, plain,
                             as_device(vertex_t, float, device), as_device(attach, wp.vec3, device), fits, e1, e2, device)
    samples = sampled.samples
    if not samples.any():
        return centre
    circle, rms, octants = sampled.fit_circles()
    cx, cy, radius = circle[:, 0], circle[:, 1], circle[:, 2]
    fitted = (samples >= CENTRE_MIN_SAMPLES) & (radius > 0)
    fitted &= rms <= CENTRE_ROUNDNESS * np.maximum(radius, 1e-300)
    fitted &= octants >= CENTRE_MIN_OCTANTS
    # The offset floor: CENTRE_MIN_OFFSET radii, or CENTRE_CONSISTENT_OFFSET where at least
    # CENTRE_CONSISTENT_BINS bins of the bone that pass the other gates agree on the centre.
    offset_r = np.hypot(cx, cy) / np.maximum(radius, 1e-300)
    weak = (fitted & (offset_r >= CENTRE_CONSISTENT_OFFSET)).reshape(count, bins)
    planar = np.stack([cx, cy], -1).reshape(count, bins, 2)
    mean = np.where(weak[..., None], planar, 0.0).sum(axis=1) / np.maximum(weak.sum(axis=1), 1)[:, None]
    spread = np.linalg.norm(planar - mean[:, None, :], axis=2) / np.maximum(radius.reshape(count, bins), 1e-300)
    consistent = (weak.sum(axis=1) >= CENTRE_CONSISTENT_BINS) & (np.where(weak, spread, 0.0).max(axis=1) <= CENTRE_CONSISTENCY)
    fitted &= (offset_r >= CENTRE_MIN_OFFSET) | (np.repeat(consistent, bins) & (offset_r >= CENTRE_CONSISTENT_OFFSET))
    bone_of_group = np.repeat(np.arange(count), bins)
    world = cx[:, None] * e1[bone_of_group] + cy[:, None] * e2[bone_of_group]
    fitted = _extend_centres(world, fitted, sampled, u, bones, fits, bins)
    if previous is not None:
        fitted = _keep_previous_centres(world, fitted, np.asarray(previous, np.float64).reshape(-1, 3), sampled,
                                        fits[bone_of_group])
    centre.reshape(-1, 3)[fitted] = world[fitted]
    return centre


def bone_open_ends(bones: Bones, skeleton: Skeleton) -> np.ndarray:
    """Per bone, bit 1: its head is open (no candidate bone ends at its head joint: a root, or a parent
    bone vertices may not bind to); bit 2: its tail is open (no candidate bone leaves its tail joint: a
    leaf extension, or a joint whose own bones take no vertices). Envelopes extend past open ends only,
    so the cap beyond an unweighted neck or ankle leaf stays with the bone below it instead of scoring
    as if another bone continued there (issue 9's bodies: 312 -> 182 chest vertices off the clavicle).
    A head with a sibling leaving its joint backwards (:data:`OPEN_HEAD_BACKWARD_ANGLE`: the other hip
    connector at a root pelvis) is not open."""
    candidate = bones.bone_candidate != 0
    ends_at = np.zeros(skeleton.joint_count + 1, bool)  # index -1 (a leaf's missing child) reads False
    ends_at[bones.bone_child[candidate & (bones.bone_child >= 0)]] = True
    leaves = np.zeros(skeleton.joint_count + 1, bool)
    leaves[bones.bone_joint[candidate]] = True
    head_open = ~ends_at[bones.bone_joint]
    # A head is not open where a sibling leaves the joint backwards (within OPEN_HEAD_BACKWARD_ANGLE of
    # the bone's reversed axis): past the head lies that sibling's limb, not this bone's cap.
    u, _, sibling = _bone_directions(bones)
    head_open &= ~(sibling & (u @ u.T <= -np.cos(np.radians(OPEN_HEAD_BACKWARD_ANGLE)))).any(axis=1)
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


def _keep_previous_centres(world, fitted, previous, sampled: _CentreSamples, fits) -> np.ndarray:
    """Give each (bone, bin) group without a trusted fit of its own the centre it had in the previous
    round when its samples still lie on that circle (the RMS deviation of their distances from it within
    :data:`CENTRE_ROUNDNESS` of their mean; a group without samples keeps it). A round's projection takes
    vertices off a bin, and with them the coverage its fit needed: on issue 9's body at 100 k vertices
    the pelvis -> hip connectors' first bins, which see the torso's lower cap, fitted the torso's circle
    from the plain projection's samples but not from the second round's (only the cap's lower arc was
    left), lost their centre, scored the inner thigh from the spine's offset axis and took 11 of its
    vertices back from the thigh. Applied after :func:`_extend_centres`, so a kept centre does not travel
    to the neighbouring bins (travelling, a connector's kept torso centre reached the bin at its hip end on
    the randomised family's body 17, and a chest vertex followed the raised arm). ``world`` (groups, 3)
    is modified in place; returns the new trust mask.
    """
    held = ~fitted & fits & (np.linalg.norm(previous, axis=1) > 0)
    if not held.any():
        return fitted
    mean, rms = sampled.spread(previous[None], held[None])
    held &= rms[0] <= CENTRE_ROUNDNESS * mean[0]
    world[held] = previous[held]
    return fitted | held


def _extend_centres(world, fitted, sampled: _CentreSamples, u, bones: Bones, fits, bins: int) -> np.ndarray:
    """Give each (bone, bin) group without a trusted centre of its own the centre of a trusted neighbour
    whose circle its samples lie on: the RMS deviation of their distances from that centre within
    :data:`CENTRE_ROUNDNESS` of their mean (a group without samples has nothing against it). Neighbours:
    the adjacent bins of the same bone and, across a joint, the last bin of the bone a bone continues
    (within :data:`CENTRE_SIBLING_ANGLE`, the only such child) and the first bin of its continuation, that
    centre projected across the receiving bone. Repeated until nothing changes, so a centre travels along
    a bone and its chain. Not into bones outside ``fits`` or leaving their head joint within
    :data:`CENTRE_EXTEND_SIBLING_ANGLE` of a sibling.

    Measured on issue 9's body: the torso's lowest bins see only an arc of the torso (the legs' caps take
    the rest) and the chest -> neck bone's only part of the top cap, so neither had a centre; the crotch's
    cap then went to a thigh and the chest's front to the clavicle.

    Args:
        world: (bone_count * bins, 3) the fitted centres in skeleton space (modified in place).
        fitted: (bone_count * bins,) bool, the groups whose own fit is trusted.
        sampled: the samples, whose spreads about the proposed centres decide.
        u: (bone_count, 3) unit bone axes (0 for zero length).
        fits: (bone_count,) bool, bones that may have a centre.

    Returns:
        The new trust mask.
    """
    count = bones.bone_count
    groups = count * bins
    bone_of_group = np.repeat(np.arange(count), bins)
    bin_of_group = np.tile(np.arange(bins), count)
    index = np.arange(groups)
    sources = [np.where(bin_of_group > 0, index - 1, -1), np.where(bin_of_group < bins - 1, index + 1, -1)]
    # Continuations: child bone c of parent bone p when p's tail joint is c's head joint, within the
    # sibling angle, c the only such child of p.
    child, joint = np.asarray(bones.bone_child), np.asarray(bones.bone_joint)
    continues = (child[:, None] == joint[None, :]) & (child[:, None] >= 0) & fits[:, None] & fits[None, :]
    continues &= (u @ u.T) >= np.cos(np.radians(CENTRE_SIBLING_ANGLE))
    continues[continues.sum(axis=1) != 1] = False
    parent_of, child_of = np.full(count, -1), np.full(count, -1)
    p_index, c_index = np.nonzero(continues)
    parent_of[c_index], child_of[p_index] = p_index, c_index
    first, last = bin_of_group == 0, bin_of_group == bins - 1
    from_parent, from_child = np.full(groups, -1), np.full(groups, -1)
    up = parent_of[bone_of_group[first]]
    from_parent[first] = np.where(up >= 0, up * bins + bins - 1, -1)
    down = child_of[bone_of_group[last]]
    from_child[last] = np.where(down >= 0, down * bins, -1)
    sources += [from_parent, from_child]
    _, _, sibling = _bone_directions(bones)
    narrow = (sibling & (u @ u.T >= np.cos(np.radians(CENTRE_EXTEND_SIBLING_ANGLE)))).any(axis=1)
    eligible = (fits & ~narrow)[bone_of_group]
    trusted = fitted & fits[bone_of_group]
    axis = u[bone_of_group]
    for _ in range(groups):
        # Every source's proposals at once: one launch and one readback per pass.
        active = np.zeros((len(sources), groups), bool)
        proposed = np.zeros((len(sources), groups, 3))
        for k, source in enumerate(sources):
            ok = (source >= 0) & ~trusted & eligible
            ok[ok] = trusted[source[ok]]
            active[k] = ok
            proposed[k] = np.where(ok[:, None], world[np.maximum(source, 0)], 0.0)
            proposed[k] -= np.einsum("ij,ij->i", proposed[k], axis)[:, None] * axis  # across the receiving bone
        if not active.any():
            break
        mean, rms = sampled.spread(proposed, active)
        best_rms = np.full(groups, np.inf)
        best = np.zeros((groups, 3))
        for k in range(len(sources)):
            ok = active[k] & (rms[k] <= CENTRE_ROUNDNESS * mean[k])
            better = ok & (rms[k] < best_rms)
            best_rms[better] = rms[k][better]
            best[better] = proposed[k][better]
        take = np.isfinite(best_rms)
        if not take.any():
            break
        world[take] = best[take]
        trusted |= take
    return trusted | fitted


def side_branch_children(bones: Bones) -> dict[int, np.ndarray]:
    """The side branches among the candidate bones, each with the candidate bones leaving its tail: a bone
    leaving a joint through which its parent bone continues into another bone (within
    :data:`CENTRE_SIBLING_ANGLE`; a clavicle leaving the chest beside the neck). A root's bones (the
    pelvis's) and bones leaving a joint nothing continues (R4's chest) are not side branches.

    Returns:
        ``{bone: (k,) int array of the bones leaving its tail joint}`` (empty for a leaf).
    """
    count = bones.bone_count
    candidate = np.asarray(bones.bone_candidate) != 0
    u, length, _ = _bone_directions(bones)
    joint, child = np.asarray(bones.bone_joint), np.asarray(bones.bone_child)
    usable = candidate & (length > 0)
    cos_limit = np.cos(np.radians(CENTRE_SIBLING_ANGLE))
    # parent[b, p]: usable bone p ends at b's head joint; a branch has exactly one such parent.
    parent = (child[None, :] == joint[:, None]) & usable[None, :] & usable[:, None]
    single = parent.sum(axis=1) == 1
    p = np.argmax(parent, axis=1)
    turns = np.einsum("ij,ij->i", u, u[p]) < cos_limit  # not the trunk's own continuation
    # Another usable bone leaving the same joint continues the parent (not R4's chest, where none does).
    others = (joint[:, None] == joint[None, :]) & usable[None, :] & ~np.eye(count, dtype=bool)
    continued = (others & ((u[p] @ u.T) >= cos_limit)).any(axis=1)
    branches = {}
    for b in np.flatnonzero(single & turns & continued):
        branches[int(b)] = np.flatnonzero((joint == child[b]) & usable) if child[b] >= 0 else np.zeros(0, np.int64)
    return branches


def cap_side_branches(bones: Bones, radius: np.ndarray) -> np.ndarray:
    """Narrow the envelopes of side branches (:func:`side_branch_children`: a clavicle leaving the chest
    beside the neck): in its first :data:`SIDE_BRANCH_BINS` bins (all of them) such a bone keeps a radius
    no larger than the largest first-bin radius of the bones leaving its tail (the upper arm). Near the
    trunk a side branch's samples are the trunk's own vertices, so its fitted radius is the trunk's and it
    took the chest's front, inside the shoulder's smoothing zone (issue 9). Measured on issue 9's
    randomised family (50 bodies, spacing 0.05, an arm raised 60 degrees): capping the first two bins
    (issue 9's third session) left 868 chest vertices moving in 38 bodies; all four bins, with side
    branches fitting no centre (:func:`bone_centre_profile`), 190 in 22, and no arm vertex left behind.

    Args:
        radius: (bone_count, RADIUS_BINS) the fitted envelopes.

    Returns:
        A new (bone_count, RADIUS_BINS) float64 array.
    """
    radius = np.array(radius, np.float64)
    for b, children in side_branch_children(bones).items():
        if len(children):
            radius[b, :SIDE_BRANCH_BINS] = np.minimum(radius[b, :SIDE_BRANCH_BINS], radius[children, 0].max())
    return radius
