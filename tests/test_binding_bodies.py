"""The default binding on issue 9's capsule body (warpdeform.rigs.issue9_body): what it gets right today,
pinned so it cannot regress, while the issue's full acceptance (no limb left behind) is still open.

Measured with bench/binding_bodies.py; the open failures (the inner thigh left behind by 0.7 units when
the hip flexes, edges stretched past 3x at the seams) are in the issue's note, not asserted here.
"""

from __future__ import annotations

import numpy as np
import pytest

from warpdeform.binding import bind
from warpdeform.quality import limb_motion, limb_pose
from warpdeform.rigs import issue9_body

FLEX = np.radians(60.0)


@pytest.fixture(scope="module")
def body():
    return issue9_body()


def _repair(body, painting):
    return bind(body.points, body.triangles, body.skeleton(), mode="repair",
                driving_joints=body.driving_joints(painting), device="cpu")


def test_limb_painting_keeps_open_ends_open(body):
    """Verify that with each limb weighted to one joint (the legs to the knees, the arms to the elbows), the
    caps beyond the unweighted leaves stay with their own limb: an envelope is open past a joint that no
    candidate bone continues. Before (ends open only at roots and leaf extensions): 5.6 % misbound and 175
    torso vertices moving up to 0.63 units when the left arm rises 60 degrees; now 0.8 % and 14."""
    binding = _repair(body, "limb")
    skeleton = body.skeleton()
    arm = limb_motion(body, binding, limb_pose(skeleton, {body.joint("shoulderL"): ([0, 0, 1], FLEX)}))
    assert arm.misbound < 0.02
    assert arm.other_moved_count < 50
    assert arm.left_behind_count == 0


def test_hip_flex_moves_no_other_limb(body):
    """Verify flexing the left hip by 60 degrees moves no vertex of another limb (the torso, the right leg,
    the arms) beyond 1e-3 of the body's height when each limb is weighted to one joint. (With one joint
    per bone, one vertex at this spacing still moves 0.006 of the height: part of the open issue.)"""
    pose = limb_pose(body.skeleton(), {body.joint("hipL"): ([1, 0, 0], FLEX)})
    motion = limb_motion(body, _repair(body, "limb"), pose)
    assert motion.other_moved_count == 0
    assert motion.other_moved_max <= 1e-3
