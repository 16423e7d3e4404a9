"""Issue 9's capsule bodies (warpdeform.rigs.bodies) and the limb-motion measurement
(warpdeform.quality.limb_motion): the generator's limb labels are right by construction, the randomised
family meshes into valid closed surfaces, the measurement matches a slow NumPy reference, and closest
projection shows the issue's failure on the issue's body (the regression anchor; the default binding's
pass is issue 9 item 2, not pinned here)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.csgraph
from reference_limbs import limb_motion_reference
from tolerances import EXACT, HOST_ATOL, MARCHING_CUBES_SURFACE_CELLS

from warpdeform.binding import bind
from warpdeform.quality import limb_motion, limb_pose, limb_roots
from warpdeform.rigs import BODY_LIMBS, issue9_body, random_body
from warpdeform.rigs.sdf import capsule_distance

SEEDS = range(50)
HIP_FLEX = ("hipL", (1, 0, 0), np.radians(-60))
ARM_RAISE = ("shoulderL", (0, 0, 1), np.radians(60))


def _pose(rig, *rotations):
    return limb_pose(rig.skeleton(), {rig.joint(leaf): (axis, angle) for leaf, axis, angle in rotations})


def _limb_distances(rig, points):
    """(k, limbs) signed distance of points to each limb's capsules."""
    return np.stack([np.min([capsule_distance(points, *c) for c, owner in zip(rig.capsules, rig.capsule_limb, strict=True)
                             if owner == limb], axis=0) for limb in range(len(BODY_LIMBS))], axis=1)


@pytest.fixture(scope="module")
def issue_body():
    return issue9_body()


def test_issue_body_is_built_as_the_issue_says(issue_body):
    """Verify the issue's body: 3.9 tall, limbs 0.3-1x the torso's radius, hip joints level with the torso
    capsule's bottom end and outside their leg's axis, humeri outside their arm's axis, the torso's lower
    cap reaching between the legs."""
    rig, q = issue_body, issue_body.parameters
    assert abs(np.ptp(rig.points[:, 1]) - 3.9) < rig.spacing
    assert 0.3 <= q.leg_radius / q.torso_radius <= 1.0 and 0.3 <= q.arm_radius / q.torso_radius <= 1.0
    torso_bottom = rig.capsules[0][0][1]
    for side, sign in (("L", 1), ("R", -1)):
        hip, leg_axis = rig.joint_position[rig.joint(f"hip{side}")], rig.capsules[1 if sign > 0 else 3][0]
        np.testing.assert_allclose(hip[1], torso_bottom, rtol=EXACT, atol=HOST_ATOL)
        assert sign * (hip[0] - leg_axis[0]) > 0.5 * q.leg_radius
        shoulder, elbow = rig.joint_position[rig.joint(f"shoulder{side}")], rig.joint_position[rig.joint(f"elbow{side}")]
        arm = next(c for c, owner in zip(rig.capsules, rig.capsule_limb, strict=True) if owner == (3 if sign > 0 else 4))
        # Off the arm's axis towards its upper-outer side.
        axis = (arm[1] - arm[0]) / np.linalg.norm(arm[1] - arm[0])
        off = (shoulder - arm[0]) - ((shoulder - arm[0]) @ axis) * axis
        assert off[1] > 0 and np.linalg.norm(off) > 0.3 * q.arm_radius
        assert np.linalg.norm(np.cross(elbow - arm[0], axis)) > 0.3 * q.arm_radius
    torso = rig.points[rig.vertex_limb == 0]
    between = np.abs(torso[:, 0]) < 0.5 * q.leg_gap + 0.1 * q.leg_radius
    assert torso[between, 1].min() < torso_bottom - 0.8 * q.torso_radius


@pytest.mark.parametrize("variant", ["issue", "T-pose, legs touching, fingers", "seed 3", "seed 7"])
def test_labels_are_right_by_construction(variant):
    """Verify every labelled vertex lies within half a grid cell of its own limb's capsules' surface and
    is farther from every other limb by at least the smooth union's width, the fillet bands hold under a
    tenth of the vertices, and every limb has labelled vertices."""
    rig = {"issue": lambda: issue9_body(), "T-pose, legs touching, fingers": lambda: issue9_body(pose="T", legs_touching=True, fingers=3),
           "seed 3": lambda: random_body(3), "seed 7": lambda: random_body(7)}[variant]()
    labelled = rig.vertex_limb >= 0
    assert labelled.mean() > 0.85
    assert (np.bincount(rig.vertex_limb[labelled], minlength=len(BODY_LIMBS)) > 50).all()
    distance = _limb_distances(rig, rig.points[labelled])
    rows = np.arange(len(distance))
    own = distance[rows, rig.vertex_limb[labelled]]
    assert np.abs(own).max() <= MARCHING_CUBES_SURFACE_CELLS * rig.spacing
    distance[rows, rig.vertex_limb[labelled]] = np.inf
    assert (distance.min(axis=1) - own).min() >= rig.parameters.blend


def test_random_bodies_are_valid_closed_meshes():
    """Verify 50 bodies of the randomised family are closed two-manifold surfaces (every edge in two
    triangles) of one piece, facing outwards, with every joint inside its own limb, most vertices
    labelled and every limb present; A- and T-poses, fingers and nearly touching legs all occur."""
    t_poses = fingers = narrow = 0
    for seed in SEEDS:
        rig = random_body(seed)
        q = rig.parameters
        tris = rig.triangles.astype(np.int64)
        edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
        _, uses = np.unique(edges, axis=0, return_counts=True)
        assert (uses == 2).all(), seed
        n = len(rig.points)
        assert np.array_equal(np.unique(tris), np.arange(n)), seed
        graph = scipy.sparse.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
        assert scipy.sparse.csgraph.connected_components(graph, directed=False)[0] == 1, seed
        a, b, c = (rig.points[tris[:, k]] for k in range(3))
        assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0, seed
        inside = _limb_distances(rig, rig.joint_position)[np.arange(len(rig.joint_position)), rig.joint_limb]
        assert (inside < 0).all(), seed
        labelled = rig.vertex_limb >= 0
        assert labelled.mean() > 0.8, seed
        assert (np.bincount(rig.vertex_limb[labelled], minlength=len(BODY_LIMBS)) > 20).all(), seed
        assert 0.3 <= q.leg_radius / q.torso_radius <= 1.0 and 0.3 <= q.arm_radius / q.torso_radius <= 1.0
        t_poses += q.arm_angle == 90.0
        fingers += q.fingers > 0
        narrow += q.leg_gap < 0.15
    assert min(t_poses, fingers, narrow) >= 5


def test_paintings():
    """Verify the one-joint-per-bone painting weights every labelled vertex to a joint of its own limb,
    and the one-joint-per-limb painting weights each limb to its one joint (the knees, the elbows, the
    spine)."""
    rig = issue9_body(spacing=0.08)
    labelled = rig.vertex_limb >= 0
    for painting in ("bone", "limb"):
        indices, weights = rig.skin_weights(painting)
        assert indices.shape == weights.shape == (len(rig.points), 1)
        np.testing.assert_array_equal(weights, 1.0)
        assert (rig.joint_limb[indices[labelled, 0]] == rig.vertex_limb[labelled]).all()
    indices, _ = rig.skin_weights("limb")
    np.testing.assert_array_equal(indices[labelled, 0], rig.limb_joint[rig.vertex_limb[labelled]])
    leaves = sorted(rig.joint_names[j].split("/")[-1] for j in rig.driving_joints("limb"))
    assert leaves == ["elbowL", "elbowR", "kneeL", "kneeR", "spine"]
    bone = rig.driving_joints("bone")
    assert {rig.joint("hipL"), rig.joint("kneeL"), rig.joint("shoulderL"), rig.joint("elbowL")} <= set(bone.tolist())


@pytest.mark.parametrize("mode", ["closest", "repair"])
def test_limb_motion_matches_reference(mode):
    """Verify limb_motion's six numbers against the vertex-by-vertex reference, with the hip flexed and the
    arm raised at once, on a coarse issue body; and that the rest pose measures nothing."""
    rig = issue9_body(spacing=0.08)
    skeleton = rig.skeleton()
    binding = bind(rig.points, rig.triangles, skeleton, mode=mode, device="cpu")
    pose = _pose(rig, HIP_FLEX, ARM_RAISE)
    measured = limb_motion(rig, binding, pose)
    assert measured.moved_limbs == [1, 3]
    from warpdeform.deform import AttachmentDeformer

    influence = AttachmentDeformer(skeleton, binding, device="cpu").joint_influence
    expected = limb_motion_reference(rig, binding, pose, measured.posed, influence, rig.height, measured.tolerance)
    got = (measured.other_moved_max, measured.other_moved_count, measured.left_behind_max, measured.left_behind_count,
           measured.worst_stretch, measured.misbound)
    assert got[1] == expected[1] and got[3] == expected[3]
    np.testing.assert_allclose(np.array(got)[[0, 2, 4, 5]], np.array(expected)[[0, 2, 4, 5]], rtol=EXACT, atol=HOST_ATOL)
    # The coarse body must show something for the comparison to mean it: closest projection's failures;
    # the default moves no other limb and leaves none behind there since issue 9's third session, so its
    # stretched seams (and the zero counts) are what it compares.
    assert max(got[0], got[2]) > 0.01 if mode == "closest" else got[4] > 3.0
    rest = limb_motion(rig, binding, skeleton.joint_bind)
    assert rest.moved_limbs == [] and rest.other_moved_count == 0 and rest.left_behind_count == 0
    assert rest.other_moved_max < 1e-6


def test_limb_roots(issue_body):
    """Verify each limb's root is the joint that hangs it from the torso (the pelvis roots the torso)."""
    names = [issue_body.joint_names[j].split("/")[-1] for j in limb_roots(issue_body)]
    assert names == ["pelvis", "hipL", "hipR", "shoulderL", "shoulderR"]


def test_closest_projection_fails_on_the_issue_body(issue_body):
    """Regression anchor for issue 9: closest projection moves torso vertices far outside the shoulder
    when the arm is raised 60 degrees (0.75 units, 77 vertices at the default spacing) and leaves inner
    thigh vertices behind when the hip flexes 60 degrees (0.59 units)."""
    rig = issue_body
    binding = bind(rig.points, rig.triangles, rig.skeleton(), mode="closest", device="cpu")
    arm = limb_motion(rig, binding, _pose(rig, ARM_RAISE))
    assert arm.other_moved_max * rig.height > 0.3 and arm.other_moved_count > 20
    hip = limb_motion(rig, binding, _pose(rig, HIP_FLEX))
    assert hip.left_behind_max * rig.height > 0.3
    assert arm.misbound > 0.01
