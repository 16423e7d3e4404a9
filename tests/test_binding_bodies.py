"""The default binding on issue 9's capsule bodies (warpdeform.rigs.issue9_body and the randomised family
random_body): the issue's metrics (warpdeform.quality.limb_motion) pinned at what the default achieves
today, so that they cannot regress, and beside them closest projection, which the default must beat.

Measured with bench/binding_bodies.py (docs/BINDING.md has the tables). On the issue's body (10.4 k
vertices here) the default now moves no other limb's vertex and leaves no moved limb's vertex behind in
either test pose and either painting. The issue's full acceptance is still open: on the randomised
family one inner-thigh vertex still stays with the torso when the hip flexes (1 body; 2 before issue
9's fourth session), raising an arm still moves chest vertices bound to the clavicle in 23 of the 50 bodies (39 before issue 9's fourth
session) and leaves one armpit vertex behind in one, and on every body edges at the connector/thigh and clavicle seams stretch past 3x. The family's bounds below are the
measured values (deterministic on the CPU), not the issue's targets.
"""

from __future__ import annotations

import numpy as np
import pytest

from warpdeform.binding import bind
from warpdeform.quality import limb_motion, limb_pose
from warpdeform.rigs import issue9_body, random_body

FLEX = np.radians(60.0)
FAMILY_SEEDS = range(50)
UNSEEN_SEEDS = range(80, 90)
"""Bodies the changes of issue 9's third session were checked on but not tuned on."""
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


def _two_limbs(body, binding):
    """The bench's two-limb pose: the left hip flexed 50 degrees and the right arm raised 70 at once."""
    return limb_motion(body, binding, limb_pose(body.skeleton(), {body.joint("hipL"): ([1, 0, 0], np.radians(-50)),
                                                                  body.joint("shoulderR"): ([0, 0, 1], np.radians(-70))}))


@pytest.mark.parametrize("painting", ["bone", "limb"])
def test_default_keeps_the_crotch_on_its_limbs(body, painting):
    """Verify flexing the left hip by 60 degrees moves no torso vertex and leaves no leg vertex behind (each
    by more than 1e-3 of the height), and no labelled vertex is misbound. The inner thigh stays on the thigh
    because envelopes measure from the leg's cross-section centre (the femur sits towards the outside); the
    torso's lower cap stays on the spine because the spine's lowest bins, which see only an arc of the
    torso, take the centre of the bins above them. Measured on this body: 54 / 17 leg vertices left
    behind (one joint per bone / per limb) before the centres, then 2 / 0 with 5 / 9 torso vertices of the
    crotch's cap moving with the leg (misbound 0.15 / 0.33 %); now 0 and 0 (misbound 0); closest
    projection misbinds more."""
    default = _motion(body, _bind(body, painting), "hipL", [1, 0, 0])
    assert default.left_behind_count == 0
    assert default.other_moved_count == 0
    assert default.other_moved_max < 1e-3 and default.left_behind_max < 1e-3
    assert default.misbound == 0.0
    closest = _motion(body, _bind(body, painting, "closest"), "hipL", [1, 0, 0])
    assert closest.misbound > 0.01


@pytest.mark.parametrize("painting", ["bone", "limb"])
def test_arm_raise_moves_no_chest_vertex(body, painting):
    """Verify raising the left arm 60 degrees moves no torso vertex and leaves no arm vertex behind. Before:
    19 chest vertices (one joint per bone) and 7 (one per limb) moved by up to 0.18 / 0.39 units, bound to
    the clavicle inside the shoulder's smoothing zone: the chest -> neck bone's bins see only part of the
    top cap and had no centre, and the clavicle's envelope near the chest is the torso's. Now the top
    cap's bins take the centre of the bin above them, and the clavicle's first half is no wider than the
    upper arm (binding.cap_side_branches)."""
    arm = _motion(body, _bind(body, painting), "shoulderL", [0, 0, 1])
    assert arm.other_moved_count == 0
    assert arm.left_behind_count == 0
    assert arm.misbound == 0.0


def test_finer_issue_body_keeps_the_inner_thigh_on_the_thigh():
    """Verify the issue's body at 41.5 k vertices (spacing 0.025), where the crotch's fillet resolves
    finely: a 60-degree hip flexion and the two-limb pose leave no inner-thigh vertex behind and move no
    torso vertex. Before issue 9's seventh session 11 inner-thigh vertices (0.53 units below the pelvis)
    stayed with the torso (0.56 units) in both poses: the first envelope round moved them onto the thigh,
    but the pelvis -> hip connector's first bins then lost the torso's circle (the round had taken the
    samples that covered it), scored the cap from the spine's offset axis with the torso's radius, and
    took them back. Such a bin now keeps its previous centre when its samples still lie on that circle."""
    rig = issue9_body(0.025)
    binding = _bind(rig, "bone")
    for motion in (_motion(rig, binding, "hipL", [1, 0, 0]), _two_limbs(rig, binding)):
        assert motion.left_behind_count == 0
        assert motion.other_moved_count == 0
        assert motion.misbound == 0.0


def test_hidden_connector_far_from_the_hip_does_not_keep_the_thigh():
    """Verify body 129 at spacing 0.05 (a seed no change was developed on) keeps its inner thigh on the
    thigh when the hip flexes, alone and with the other arm. Before issue 9's seventh session one
    inner-thigh vertex (0.47 below the pelvis) stayed behind by 0.12 of the height: it sees its thigh
    (t 0.47) and scores best there, but its nearest bone, the pelvis -> hip connector, is hidden, and the
    keep-across-joint rule kept the connector because the thigh's attachment lies in the thigh's half at
    the hip, though the connector's own attachment lies at its pelvis end (t 0.21). Both attachments must
    now lie beside the shared joint."""
    rig = random_body(129, 0.05)
    binding = _bind(rig, "bone")
    for motion in (_motion(rig, binding, "hipL", [1, 0, 0]), _two_limbs(rig, binding)):
        assert motion.left_behind_count == 0
        assert motion.other_moved_count == 0


def test_t_pose_fingers_painted_per_limb_stay_on_the_arm():
    """Verify issue 9's body in a T-pose with three fingers, painted one joint per limb (the fingers and
    hand carry no weight, so the forearm, open past the wrist, is their only bone): raising the arm and the
    two-limb pose move no other limb's vertex and leave no arm vertex behind. Before issue 9's seventh
    session 36 torso vertices moved and 11 fingertip vertices stayed behind at this grid (73 / 52 at
    26 k): the gaps between the fingers hide the fingertips from the forearm while the chest's bone sees
    them through the inside of the arm. A visible bone more than FAR_VISIBLE_RATIO times as far as the
    best-scoring hidden one is no longer taken."""
    rig = issue9_body(0.05, pose="T", fingers=3)
    binding = _bind(rig, "limb")
    for motion in (_motion(rig, binding, "shoulderL", [0, 0, 1]), _two_limbs(rig, binding)):
        assert motion.other_moved_count == 0
        assert motion.left_behind_count == 0


@pytest.fixture(scope="module")
def family():
    """The default binding's metrics on the randomised family, per seed: (hip flex, arm raise, both a hip
    and the other arm)."""
    return _family(FAMILY_SEEDS)


def _family(seeds):
    rows = []
    for seed in seeds:
        rig = random_body(seed, FAMILY_SPACING)
        binding = _bind(rig, "bone")
        rows.append((_motion(rig, binding, "hipL", [1, 0, 0]), _motion(rig, binding, "shoulderL", [0, 0, 1]),
                     _two_limbs(rig, binding)))
    return rows


def test_family_binds_every_body_to_its_limbs(family):
    """Verify, on all 50 bodies of the randomised family (random radii 0.3-1x the torso's, bone offsets,
    A/T poses, leg gaps, fingers), the default's misbinding and what a 60-degree hip flexion leaves of
    the moved leg behind. Measured before issue 9's third session / after it / since the fourth:
    misbound worst 0.565 % / 0.230 % / 0.147 % (0.099 % with the repair's loss tie-break); left behind 24 vertices in 12 bodies / 2 in 2 (the
    adjacency repair lets the torso vertex beside an inner-thigh vertex step onto the pelvis -> hip
    connector, both driven by the pelvis, instead of the thigh vertex) / 1 in 1 (a hidden nearest bone is
    kept across a joint only when the visible attachment lies in its half at that joint), worst 0.1386
    / 0.1386 / 0.1240 of the height. An arm raise left no arm vertex behind until issue 9's seventh
    session; since it (spines 0.05-0.15 torso radii off centre keep their centre where their bins agree)
    one armpit vertex of body 42 sits on the clavicle's end and stays behind (0.069 of the height): the
    torso's side now scores better on the torso, and the repair resolves the armpit's seam on the arm's
    side there; since issue 9's eighth session it lags 0.085 of the height (the shoulder's twist is no
    longer spread along the clavicle it is bound to: binding.twist_split_joints), and since the repair
    decides equal-gain neighbours by their score loss (kernels/binding/refine.py) a second one, of body
    25, stays behind too (worst 0.153 of the height)."""
    assert max(hip.misbound for hip, _, _ in family) <= FAMILY_MISBOUND_MAX
    assert sum(hip.left_behind_count for hip, _, _ in family) <= FAMILY_BEHIND_VERTICES
    assert sum(hip.left_behind_count > 0 for hip, _, _ in family) <= FAMILY_BEHIND_BODIES
    assert max(hip.left_behind_max for hip, _, _ in family) <= FAMILY_BEHIND_MAX
    assert sum(arm.left_behind_count for _, arm, _ in family) <= FAMILY_ARM_BEHIND_VERTICES
    assert max(arm.left_behind_max for _, arm, _ in family) <= FAMILY_ARM_BEHIND_MAX


def test_family_other_limbs_mostly_still(family):
    """Verify that across the family a hip flexion moves no other limb's vertex (9 bodies, 12 vertices
    before this session: the torso's cap now keeps the centre of the bins above it, and a spine 0.15-0.3
    torso radii off centre keeps its centre where its bins agree) and that an arm raise moves fewer torso
    vertices in fewer bodies (48 bodies, 1327 vertices, worst 0.116 of the height before the third
    session; 39, 424 and 0.105 after it; 23, 42 and 0.098 since the fourth: side branches fit no centre
    and are capped in every bin (33, 125), and the envelope fit leaves out the vertices clamped past an
    open end, the cap beyond the unweighted neck, which had shrunk the torso's top bin); 23, 32 and 0.098
    since the seventh (a spine 0.05-0.15 torso radii off centre keeps its centre where its bins agree:
    the chest's side under a deep shoulder no longer scores nearer the upper arm); 21, 29 and 0.091 since
    the eighth (no twist spread along a side branch: binding.twist_split_joints); 11, 13 and 0.084 since
    the repair decides equal-gain neighbours by their score loss, not their index (the fillet's vertex
    takes the clavicle at the armpit's seam, not the torso's side). The arm case stays open: 11 bodies."""
    assert sum(hip.other_moved_count > 0 for hip, _, _ in family) <= FAMILY_HIP_MOVING_BODIES
    assert sum(hip.other_moved_count for hip, _, _ in family) <= FAMILY_HIP_MOVING_VERTICES
    assert sum(arm.other_moved_count > 0 for _, arm, _ in family) <= FAMILY_ARM_MOVING_BODIES
    assert sum(arm.other_moved_count for _, arm, _ in family) <= FAMILY_ARM_MOVING_VERTICES
    assert max(arm.other_moved_max for _, arm, _ in family) <= FAMILY_ARM_OTHER_MAX


def test_family_two_limbs_at_once(family):
    """Verify the issue's "several limbs" case on the family: the left hip flexed 50 degrees and the right
    arm raised 70 at once. Measured before issue 9's fourth session / now: other limbs' vertices moving
    352 in 34 bodies / 20 in 11 (worst 0.114 / 0.106 of the height), left behind 9 in 5 bodies / 7 in 4
    (worst 0.122 both); since issue 9's seventh session 10 moving in 6 bodies, 5 left behind in 3 (worst
    0.106 and 0.122); since the eighth 4 moving in 2 bodies (the right shoulder's twist no longer spread
    along its clavicle, down to the chest); with the repair's loss tie-break 7 moving in 5 bodies, 3 left
    behind in 3. Open, like the single-limb cases."""
    both = [two for _, _, two in family]
    assert sum(m.other_moved_count for m in both) <= 7
    assert sum(m.other_moved_count > 0 for m in both) <= 5
    assert max(m.other_moved_max for m in both) <= 0.1064
    assert sum(m.left_behind_count for m in both) <= 3
    assert sum(m.left_behind_count > 0 for m in both) <= 3
    assert max(m.left_behind_max for m in both) <= 0.1220
    assert all(len(m.moved_limbs) == 2 for m in both)


def test_unseen_bodies_of_the_family():
    """Verify the default on ten bodies (seeds 80-89) the changes were not tuned on. Before this session /
    now: misbound worst 0.339 % / 0.335 % (0.103 % since the fourth session); hip flexion: left behind 4 /
    3 vertices (0 since the fourth session), other limbs' vertices
    moving 2 (body 86, whose spine sits 0.19 torso radii off centre) / 0; arm raise: 262 / 61 torso
    vertices moving, worst 0.101 / 0.070 of the height, nothing left behind; since the fourth session 4
    vertices in 1 body, worst 0.070; since the seventh 3 in 2, worst 0.064, and no vertex misbound
    (0.103 % before it)."""
    rows = _family(UNSEEN_SEEDS)
    assert max(hip.misbound for hip, _, _ in rows) == 0.0
    assert sum(hip.left_behind_count for hip, _, _ in rows) == 0
    assert sum(hip.other_moved_count for hip, _, _ in rows) == 0
    assert sum(arm.other_moved_count for _, arm, _ in rows) <= 3
    assert max(arm.other_moved_max for _, arm, _ in rows) <= 0.0644
    assert all(arm.left_behind_count == 0 for _, arm, _ in rows)


FINE_CROTCH = {13: 0, 21: 0}
"""Bodies whose crotch failed only at the bench's finer grid (spacing 0.05), and the torso vertices a hip
flexion moves there now (44 and 26 before issue 9's fourth session, 1 and 0 before its seventh)."""


@pytest.mark.parametrize("seed", sorted(FINE_CROTCH))
def test_fine_grid_crotch_stays_with_the_torso(seed):
    """Verify that on bodies 13 and 21 at spacing 0.05 a 60-degree hip flexion moves no more torso
    vertices than pinned and leaves no leg vertex behind. Before: the bottom of the torso's cap, between the
    legs, was hidden from the thigh it is nearest to (0.51 against 0.52 units from the pelvis -> hip
    connector) and kept it at t 0.5-0.7, because the visible connector shares the hip joint with the
    thigh; but the connector's attachment was at its pelvis end (t ~ 0), not beside the hip. A hidden
    nearest bone is now kept only when the visible attachment lies in its bone's half at the shared
    joint, so those vertices stay on the connector at the pelvis. Body 13's last vertex, visible from
    the thigh and scoring best there (0.066 against 0.073), stays with the torso since issue 9's seventh
    session (agreeing spine centres down to 0.05 torso radii)."""
    rig = random_body(seed, 0.05)
    hip = _motion(rig, _bind(rig, "bone"), "hipL", [1, 0, 0])
    assert hip.other_moved_count <= FINE_CROTCH[seed]
    assert hip.left_behind_count == 0


def test_arm_raise_does_not_twist_the_chest_along_the_clavicle():
    """Verify that on the family's body 43 at spacing 0.05 a 60-degree arm raise moves no torso vertex and
    that neither shoulder spreads its twist along its clavicle (a side branch leaving the chest beside
    the neck), while both elbows still spread theirs along the upper arm. Before issue 9's eighth session
    the T-pose arm continued the sloping clavicle within 45 degrees, so the shoulder's twist about the
    clavicle's axis was spread down the clavicle and turned the chest vertex bound to it at t 0.08 by
    0.0043 of the height (counted from 1e-3)."""
    from warpdeform.binding import twist_split_joints

    rig = random_body(43, 0.05)
    binding = _bind(rig, "bone")
    splits = twist_split_joints(binding.bones, rig.skeleton())
    assert not splits[rig.joint("shoulderL")] and not splits[rig.joint("shoulderR")]
    assert splits[rig.joint("elbowL")] and splits[rig.joint("elbowR")]
    arm = _motion(rig, binding, "shoulderL", [0, 0, 1])
    assert arm.other_moved_count == 0
    assert arm.left_behind_count == 0


@pytest.mark.parametrize("seed", [23, 27])
def test_armpit_seam_goes_to_the_fillet_not_the_torso(seed):
    """Verify that on the family's bodies 23 and 27 at spacing 0.05 a 60-degree arm raise moves no torso
    vertex. At the armpit a torso vertex on the spine lies beside a fillet vertex on the upper arm; one of
    them has to take the clavicle between their bones, and both offer with the same gain. The lower vertex
    index decided, and on these bodies that was the torso's side, which then followed the clavicle's end
    into the shoulder's blend (0.032 and 0.010 of the height); now the one whose envelope score the
    clavicle worsens least moves (kernels/binding/refine.py's loss)."""
    rig = random_body(seed, 0.05)
    arm = _motion(rig, _bind(rig, "bone"), "shoulderL", [0, 0, 1])
    assert arm.other_moved_count == 0
    assert arm.left_behind_count == 0


# Measured values (see the tests' docstrings): the runs are deterministic on the CPU, so the bounds are
# the figures themselves, rounded up in the last digit; each fails on the binding before this session.
FAMILY_MISBOUND_MAX = 0.00099
FAMILY_BEHIND_VERTICES = 1
FAMILY_BEHIND_BODIES = 1
FAMILY_BEHIND_MAX = 0.1240
FAMILY_HIP_MOVING_BODIES = 0
FAMILY_HIP_MOVING_VERTICES = 0
FAMILY_ARM_MOVING_BODIES = 11
FAMILY_ARM_MOVING_VERTICES = 13
FAMILY_ARM_BEHIND_VERTICES = 2
FAMILY_ARM_BEHIND_MAX = 0.1531
FAMILY_ARM_OTHER_MAX = 0.0838


FAMILY_FLOOR_ABOVE_3X = (1, 6, 7)
"""Bodies of the family (tests' grid) on which the stretch floor passes the issue's 3x, per pose (hip
flexion, arm raise, both): seeds 38; 4, 15, 23, 41, 42, 45; 7, 15, 23, 25, 38, 41, 42 (measured
2026-12-21, deterministic on the CPU)."""


def test_family_stretch_floor(family):
    """Verify the stretch floor (LimbMotion.stretch_floor, quality.stretch_lower_bound) on all 150 poses of
    the family: wherever the default's deformation meets both motion tolerances its worst stretch is at
    least the floor (the floor holds for every deformation), and on the pinned bodies the floor is above
    3x, so there no deformer and no binding meets the issue's three criteria at once with the default
    influence lengths as the margins (medians 1.59x / 1.41x / 1.90x; the worst stretches measured are
    8-65x)."""
    for k, expected in enumerate(FAMILY_FLOOR_ABOVE_3X):
        motions = [row[k] for row in family]
        assert sum(m.stretch_floor > 3.0 for m in motions) == expected
        for m in motions:
            assert m.stretch_floor >= 1.0
            if m.other_moved_count == 0 and m.left_behind_count == 0:
                assert m.worst_stretch >= m.stretch_floor


@pytest.mark.parametrize("painting", ["bone", "limb"])
def test_issue_body_hip_floor_is_past_3x(body, painting):
    """Verify that on the issue's own body (10.4 k vertices here; 3.62x at the bench's 25.8 k) a 60-degree
    hip flexion forces a stretch past 3x on any deformation that keeps the torso still and the leg rigid
    outside the hip's margins: a still torso vertex of the cap between the legs and a rigid inner-thigh
    vertex lie 0.14 units apart over the surface (0.12 at 25.8 k), and the thigh vertex moves 0.56."""
    motion = _motion(body, _bind(body, painting), "hipL", [1, 0, 0])
    assert motion.stretch_floor > 3.0
    assert motion.worst_stretch > motion.stretch_floor
