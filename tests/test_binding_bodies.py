"""The default binding on issue 9's capsule bodies (warpdeform.rigs.issue9_body and the randomised family
random_body): the issue's metrics (warpdeform.quality.limb_motion) pinned at what the default achieves
today, so that they cannot regress, and beside them closest projection, which the default must beat.

Measured with bench/binding_bodies.py (docs/BINDING.md has the tables). The issue's full acceptance is
still open: a few torso vertices at the crotch's front move with a flexed hip, the chest's front moves
with a raised arm, and edges at the connector/thigh and clavicle seams stretch past 3x; the bounds
below are the measured values with a small allowance, not the issue's targets.
"""

from __future__ import annotations

import numpy as np
import pytest

from warpdeform.binding import bind
from warpdeform.quality import limb_motion, limb_pose
from warpdeform.rigs import issue9_body, random_body

FLEX = np.radians(60.0)
FAMILY_SEEDS = range(50)
FAMILY_SPACING = 0.08
"""Coarser than the bench's 0.05 so that the 50 bodies bind in CI time (1.5-6 k vertices each)."""


@pytest.fixture(scope="module")
def body():
    return issue9_body()


def _bind(body, painting, mode="repair"):
    return bind(body.points, body.triangles, body.skeleton(), mode=mode,
                driving_joints=body.driving_joints(painting), device="cpu")


def _motion(body, binding, leaf, axis):
    """The bench's poses (bench/binding_bodies.py): the hip flexes forward, the arm rises sideways."""
    angle = -FLEX if leaf.startswith("hip") else FLEX
    return limb_motion(body, binding, limb_pose(body.skeleton(), {body.joint(leaf): (axis, angle)}))


@pytest.mark.parametrize("painting", ["bone", "limb"])
def test_default_keeps_the_inner_thigh_with_its_leg(body, painting):
    """Verify flexing the left hip by 60 degrees leaves (almost) no leg vertex behind: the envelope measures
    from the leg's cross-section centre, not from the femur the rig places towards the outside, so the
    inner thigh stays on the thigh bone. Before the centres (measured on this body, 10.4 k vertices): 54
    vertices left behind by up to 0.18 of the height with one joint per bone, 17 with one per limb; now
    at most 2, by at most 0.15; closest projection leaves more behind."""
    default = _motion(body, _bind(body, painting), "hipL", [1, 0, 0])
    assert default.left_behind_count <= 2
    assert default.left_behind_max <= 0.15
    assert default.misbound <= 0.004  # before: 1.5 % (bone), 0.8 % (limb)
    # Five to nine torso vertices at the front of the crotch's cap (its fillet with the thigh) go with the
    # leg: the known cost of the centres (0 and 1 before), pinned so it cannot grow.
    assert default.other_moved_count <= 9
    closest = _motion(body, _bind(body, painting, "closest"), "hipL", [1, 0, 0])
    assert closest.misbound > 2 * default.misbound


def test_limb_painting_keeps_open_ends_open(body):
    """Verify that with each limb weighted to one joint (the legs to the knees, the arms to the elbows), the
    caps beyond the unweighted leaves stay with their own limb: an envelope is open past a joint that no
    candidate bone continues. Before (ends open only at roots and leaf extensions): 5.6 % misbound and 175
    torso vertices moving up to 0.63 units when the left arm rises 60 degrees; with open ends 0.8 % and
    14; with the centres 0.33 % and 7."""
    arm = _motion(body, _bind(body, "limb"), "shoulderL", [0, 0, 1])
    assert arm.misbound < 0.004
    assert arm.other_moved_count <= 10
    assert arm.left_behind_count == 0


def test_arm_raise_moves_fewer_chest_vertices(body):
    """Verify raising the left arm 60 degrees with one joint per bone moves at most 19 torso vertices (71
    before the centres): chest vertices bound to the clavicle inside the shoulder's smoothing zone, the
    remaining failure of the issue's arm case."""
    arm = _motion(body, _bind(body, "bone"), "shoulderL", [0, 0, 1])
    assert arm.other_moved_count <= 19
    assert arm.left_behind_count == 0


@pytest.fixture(scope="module")
def family():
    """The default binding's metrics on the randomised family, per seed: (misbound, hip flex, arm raise)."""
    rows = []
    for seed in FAMILY_SEEDS:
        rig = random_body(seed, FAMILY_SPACING)
        binding = _bind(rig, "bone")
        rows.append((_motion(rig, binding, "hipL", [1, 0, 0]), _motion(rig, binding, "shoulderL", [0, 0, 1])))
    return rows


def test_family_binds_every_body_to_its_limbs(family):
    """Verify, on all 50 bodies of the randomised family (random radii 0.3-1x the torso's, bone offsets,
    A/T poses, leg gaps, fingers), the default's misbinding and what a 60-degree hip flexion leaves of
    the moved leg behind. Measured before the cross-section centres / now: misbound worst 1.27 % /
    0.56 %; left behind 235 / 24 vertices in 24 / 12 bodies, worst 0.210 / 0.139 of the height; no
    arm left behind (2 bodies before)."""
    assert max(hip.misbound for hip, _ in family) < FAMILY_MISBOUND_MAX
    assert sum(hip.left_behind_count for hip, _ in family) <= FAMILY_BEHIND_VERTICES
    assert max(hip.left_behind_max for hip, _ in family) < FAMILY_BEHIND_MAX
    assert all(arm.left_behind_count == 0 for _, arm in family)


def test_family_other_limbs_mostly_still(family):
    """Verify that across the family a hip flexion moves other limbs' vertices in few bodies (12 bodies,
    32 vertices before the centres; 9 and 12 now) and that an arm raise moves torso vertices by less
    than 0.125 of the height (0.135 before; the chest/clavicle failure that remains open: 48 bodies)."""
    assert sum(hip.other_moved_count > 0 for hip, _ in family) <= FAMILY_HIP_MOVING_BODIES
    assert sum(hip.other_moved_count for hip, _ in family) <= FAMILY_HIP_MOVING_VERTICES
    assert max(arm.other_moved_max for _, arm in family) < FAMILY_ARM_OTHER_MAX


# Measured values (see the tests' docstrings) with a small allowance; each fails on the binding before
# the cross-section centres.
FAMILY_MISBOUND_MAX = 0.007
FAMILY_BEHIND_VERTICES = 30
FAMILY_BEHIND_MAX = 0.15
FAMILY_HIP_MOVING_BODIES = 10
FAMILY_HIP_MOVING_VERTICES = 16
FAMILY_ARM_OTHER_MAX = 0.125
