"""Joint quality: the attachment kernel against its NumPy reference, the issue's targets on the capped
two-bone cylinder, continuity at joints, twist coherence, stretch, thickness controls, influences."""

import numpy as np
import pytest
from meshes import chain_skeleton, limb_skeleton, pose_local_rotations, random_pose, triangulated
from reference_binding import twist_split_joints as reference_splits
from reference_deform import attachment_full
from tolerances import (
    EXACT,
    FLOAT32_ATOL,
    INFLUENCE_RTOL,
    KERNEL_ATOL,
    KERNEL_CHAIN_ATOL,
    KERNEL_RTOL,
    REST_POSE_RELATIVE,
)

import warpdeform as wd
from warpdeform.binding import bind, bind_closest, distal_partners, joint_parent_bones
from warpdeform.deform import AttachmentDeformer, resolve_influence
from warpdeform.quality import joint_zones, measure_pose, turning_angles
from warpdeform.rigs import capped_cylinder, finger, limb_rig, rotation_matrix, tapered_elliptic_arm
from warpdeform.types import JointControls

Z = (0.0, 0.0, 1.0)
X = (1.0, 0.0, 0.0)

SETTINGS = {
    "default": wd.AttachmentSettings(),
    "s1": wd.AttachmentSettings(smoothing="s1"),
    "smoothstep-no-split": wd.AttachmentSettings(profile="smoothstep", split_twist=False),
    "no-la-no-crease": wd.AttachmentSettings(length_adjust=False, crease_width=0.0),
    "clamp-squash": wd.AttachmentSettings(concave_clamp=True, squash=True, crease_width=0.5),
}


def _small_limb():
    rig = limb_rig([2.0, 1.5, 1.5], ([0.0, 5.0], [0.45, 0.35]), segments=12, ring_spacing=0.1)
    skel = limb_skeleton(rig)
    skel.joint_bind[2, 3, :3] = [3.5, 0.3, 0.0]  # a kinked chain: joints not on one line
    return rig, skel


@pytest.mark.parametrize("mode", ["closest", "smooth"])
@pytest.mark.parametrize("name", list(SETTINGS))
def test_attachment_kernel_matches_reference(device, name, mode):
    """Verify the vertex kernel equals the slow NumPy model over a sequence of stretched random poses, for
    a closest-projection binding and a smoothed one (scale vectors with an axial part)."""
    rig, skel = _small_limb()
    settings = SETTINGS[name]
    binding = bind(rig["points"], triangulated(rig), skel, mode=mode, device=device)
    deformer = AttachmentDeformer(skel, binding, settings=settings, device=device)
    influence = resolve_influence(skel, binding, settings.influence)
    partner = distal_partners(binding, skel)
    parent_bone = joint_parent_bones(binding.bones, skel)
    controls = JointControls.neutral(skel.joint_count)
    controls.thickness[1] = 1.3
    controls.bulge[2], controls.bulge_center[2], controls.bulge_width[2] = 0.25, 0.5, 0.3
    rng = np.random.default_rng(7)
    output = rotation_matrix([0, 1, 0], 0.4)
    previous = None
    for _ in range(3):
        pose = random_pose(skel, rng, max_angle=1.0, stretch=True)
        deformer.deform(pose, output, controls)
        expected, previous = attachment_full(skel, binding, pose, settings, influence, partner, parent_bone,
                                             controls=controls, output=output, previous=previous)
        np.testing.assert_allclose(deformer.download(), expected, rtol=KERNEL_RTOL, atol=KERNEL_CHAIN_ATOL)


@pytest.mark.parametrize("name", list(SETTINGS))
def test_rest_pose_is_identity_for_every_setting(device, name):
    """Verify the bind pose reproduces the mesh within 1e-6 of its diagonal with every option."""
    rig = capped_cylinder()
    skel = limb_skeleton(rig)
    deformer = AttachmentDeformer(skel, bind_closest(rig["points"], skel, device=device), settings=SETTINGS[name],
                                     device=device)
    deformer.deform(skel.joint_bind)
    diag = np.linalg.norm(rig["points"].max(0) - rig["points"].min(0))
    assert np.abs(deformer.download() - rig["points"]).max() <= REST_POSE_RELATIVE * diag


# -- the targets on METHOD.md's capped two-bone cylinder (r = 1, bones 4 long) -----------------

TARGETS = {
    # pose: (rotations, max |zone volume|, max convex bulge, max bulge, max tip degrees)
    "bend90": ({1: (Z, np.pi / 2)}, 0.02, 0.01, 0.05, 8.0),
    "bend135": ({1: (Z, 3 * np.pi / 4)}, 0.04, 0.01, 0.05, 8.0),
}


@pytest.fixture(scope="module")
def cylinder():
    rig = capped_cylinder()
    skel = limb_skeleton(rig)
    triangles = triangulated(rig)
    binding = bind(rig["points"], triangles, skel, device="cpu")  # bake's default binding
    return rig, skel, binding, triangles, joint_zones(binding, skel, triangles)


def _bake_pose(cylinder, rotations, settings=None):
    rig, skel, binding, triangles, zones = cylinder
    pose = pose_local_rotations(skel, rotations)
    deformer = AttachmentDeformer(skel, binding, settings=settings, device="cpu")
    deformer.deform(pose)
    posed = deformer.download().copy()
    rigid = AttachmentDeformer(skel, binding, settings=wd.AttachmentSettings(smoothing="none"), device="cpu")
    rigid.deform(pose)
    return pose, posed, measure_pose(rig["points"], posed, triangles, skel, binding, pose, zones,
                                     rigid_points=rigid.download())


def _convex_profile_tip(rig, posed, zone):
    """Max turning angle of the bend-plane profile on the outside of the bend (rest line y = -r, z = 0)."""
    points = rig["points"]
    line = np.zeros(len(points), bool)
    line[zone.vertices] = True
    line &= (np.abs(points[:, 2]) < 1e-9) & (points[:, 1] < 0)
    order = np.argsort(points[line, 0])
    return turning_angles(posed[line][order]).max()


@pytest.mark.parametrize("pose_name", list(TARGETS))
def test_bend_targets_with_default_settings(cylinder, pose_name):
    """Verify zone volume, convex and overall bulge, tip angle and folds meet the issue's bend targets."""
    rotations, volume, convex_bulge, bulge, tip = TARGETS[pose_name]
    _, posed, metrics = _bake_pose(cylinder, rotations)
    zone = metrics.zones[0]
    assert zone.joint == 1
    assert abs(zone.volume_change) <= volume, zone.volume_change
    assert zone.convex_bulge <= convex_bulge
    assert zone.bulge <= bulge
    assert _convex_profile_tip(cylinder[0], posed, cylinder[4][0]) <= tip
    assert zone.same_side_pairs == 0 and metrics.same_side_pairs == 0
    assert metrics.rigidity < 1e-5  # outside the zone every vertex moves rigidly with its bone


def test_twist_targets_with_default_settings(cylinder):
    """Verify a 180 degree twist keeps volume (1 %), radius (0.98) and shape (bulge 0.01), no folds."""
    _, _, metrics = _bake_pose(cylinder, {1: (X, np.radians(179.9))})
    zone = metrics.zones[0]
    assert abs(zone.volume_change) <= 0.01
    assert zone.bulge <= 0.01
    assert zone.min_radius_ratio >= 0.98
    assert metrics.same_side_pairs == 0


def test_rigid_limbs_lose_the_tip_that_length_adjustment_removes(cylinder):
    """Verify the tip METHOD.md predicts for S2 (about 60 degrees at 90) and that LA-out removes it."""
    s2 = wd.AttachmentSettings(length_adjust=False, crease_width=0.0)
    _, posed, metrics = _bake_pose(cylinder, {1: (Z, np.pi / 2)}, s2)
    predicted = np.degrees(2 * np.arctan(np.sin(np.pi / 4) / (np.cos(np.pi / 4) + np.pi / 2 / (2 * 1.5))))
    assert abs(_convex_profile_tip(cylinder[0], posed, cylinder[4][0]) - predicted) <= 3.0  # METHOD.md 11.7
    assert metrics.zones[0].volume_change < -0.1  # and S2 alone loses a lot of volume
    _, posed_la, _ = _bake_pose(cylinder, {1: (Z, np.pi / 2)}, wd.AttachmentSettings(crease_width=0.0))
    assert _convex_profile_tip(cylinder[0], posed_la, cylinder[4][0]) <= 8.0


# -- continuity, coherence, stretch, controls -----------------------------------------------------------


def _both_sides_of_joint(skel, binding, joint, points):
    """Bindings of the vertices lying in the plane of ``joint`` to its parent bone (t=1) and child bone (t=0)."""
    bones = binding.bones
    parent = joint_parent_bones(bones, skel)[joint]
    child = int(np.flatnonzero((bones.bone_joint == joint) & (bones.bone_candidate == 1))[0])
    axis = bones.bone_tail[parent] - bones.bone_head[parent]
    on_plane = np.flatnonzero(np.abs((points - skel.joint_position[joint]) @ axis / np.linalg.norm(axis)) < 1e-6)
    assert len(on_plane) > 0
    sides = []
    for bone, t in ((parent, 1.0), (child, 0.0)):
        copy = wd.AttachmentBinding(bones, binding.vertex_bone.copy(), binding.vertex_t.copy(), binding.vertex_offset.copy(),
                                    binding.joint_influence)
        copy.vertex_bone[on_plane] = bone
        copy.vertex_t[on_plane] = t
        copy.vertex_offset[on_plane] = points[on_plane] - skel.joint_position[joint]
        sides.append(copy)
    return on_plane, sides


@pytest.mark.parametrize("rig_name", ["cylinder", "finger", "tapered"])
def test_joint_plane_vertices_agree_from_both_sides(device, rig_name):
    """Verify a joint-plane vertex lands on the same point whether bound to the parent or the child bone."""
    rig = {"cylinder": capped_cylinder, "finger": finger, "tapered": tapered_elliptic_arm}[rig_name]()
    skel = limb_skeleton(rig)
    binding = bind_closest(rig["points"], skel, device=device)
    rng = np.random.default_rng(3)
    joints = range(1, skel.joint_count - 1)
    for joint in joints:
        on_plane, (parent_side, child_side) = _both_sides_of_joint(skel, binding, joint, rig["points"].astype(float))
        for _ in range(3):
            rotations = {j: (rng.normal(size=3), rng.uniform(-2.4, 2.4)) for j in joints}
            pose = pose_local_rotations(skel, rotations)
            results = []
            for side in (parent_side, child_side):
                deformer = AttachmentDeformer(skel, side, device=device)
                deformer.deform(pose)
                results.append(deformer.download()[on_plane].copy())
            np.testing.assert_allclose(results[0], results[1], rtol=EXACT, atol=FLOAT32_ATOL)


def test_branching_joint_is_continuous_with_every_child(device):
    """Verify at a pelvis-like joint with two child bones both child surfaces meet the parent surface: a
    joint-ring vertex pairs with the child bone nearest its rest position (distal_partners) and lands on
    the same point bound to the parent bone (t = 1) or to either child bone (t = 0)."""
    positions = [[0, 3, 0], [0, 0, 0], [-1, -3, 0], [1, -3, 0]]
    skel = chain_skeleton(positions, parents=[-1, 0, 1, 1])
    rng = np.random.default_rng(5)
    points = rng.normal(size=(400, 3)) * 0.4 + rng.choice([[0, 1.5, 0], [-0.5, -1.5, 0], [0.5, -1.5, 0]], 400)
    binding = bind_closest(points, skel, device=device)
    pose = pose_local_rotations(skel, {1: (Z, 0.4), 2: (Z, 0.9), 3: ((1, 0, 0), -0.7)})
    bones = binding.bones
    parent_bone = joint_parent_bones(bones, skel)[1]
    child_bones = {child: int(np.flatnonzero((bones.bone_joint == 1) & (bones.bone_child == child))[0]) for child in (2, 3)}
    offset = 0.5 * np.array([0.3, 0.0, 1.0])  # leaning towards child 3 (+x)

    def one_vertex(bone, t):
        return wd.AttachmentBinding(bones, np.array([bone], np.int32), np.array([t], np.float32),
                                    offset[None].astype(np.float32), binding.joint_influence)

    def posed(bone, t):
        deformer = AttachmentDeformer(skel, one_vertex(bone, t), device=device)
        deformer.deform(pose)
        return deformer.download()[0].copy()

    assert distal_partners(one_vertex(parent_bone, 1.0), skel)[0] == child_bones[3]
    parent_side = posed(parent_bone, 1.0)
    for child_bone in child_bones.values():
        np.testing.assert_allclose(parent_side, posed(child_bone, 0.0), rtol=EXACT, atol=FLOAT32_ATOL)


def test_twist_through_half_turns_has_no_flip(cylinder):
    """Verify animating a twist from 0 to 360 degrees moves every vertex smoothly (no jump at 180)."""
    _, skel, binding, _, _ = cylinder
    deformer = AttachmentDeformer(skel, binding, device="cpu")
    previous = None
    worst = 0.0
    for degrees in np.arange(0.0, 361.0, 4.0):
        deformer.deform(pose_local_rotations(skel, {1: (X, np.radians(degrees))}))
        current = deformer.download().copy()
        if previous is not None:
            worst = max(worst, np.linalg.norm(current - previous, axis=1).max())
        previous = current
    # 4 degrees of twist move a point at radius 1 by 0.07; a flip would move some by ~2.
    assert worst < 0.1
    # Without the history (every frame on its own), the half-angle blend does flip at 180 degrees.
    jumps = []
    for degrees in (178.0, 182.0):
        deformer.reset_history()
        deformer.deform(pose_local_rotations(skel, {1: (X, np.radians(degrees))}))
        jumps.append(deformer.download().copy())
    assert np.linalg.norm(jumps[1] - jumps[0], axis=1).max() > 0.5


def test_stretch_keeps_cross_sections_and_squash_preserves_volume(cylinder):
    """Verify outside zones a stretched bone keeps its radius, and with squash shrinks it by k^-1/2."""
    rig, skel, binding, _, _ = cylinder
    pose = skel.joint_bind.copy()
    pose[2, 3, 0] = 8.0  # the forearm (4 long) stretches to 8: k = 2
    middle = (binding.vertex_bone == 1) & (np.abs(rig["points"][:, 0] - 2.0) < 0.5)
    for squash, expected_radius in ((False, 1.0), (True, 2.0 ** -0.5)):
        deformer = AttachmentDeformer(skel, binding, settings=wd.AttachmentSettings(squash=squash), device="cpu")
        deformer.deform(pose)
        posed = deformer.download()
        np.testing.assert_allclose(np.linalg.norm(posed[middle, 1:], axis=1), expected_radius, rtol=EXACT, atol=KERNEL_ATOL)
        assert np.abs(posed[:, 0].max() - 8.0) < KERNEL_ATOL  # the cap moved with the joint: no explosion


def test_thickness_and_bulge_controls(cylinder):
    """Verify thickness scales the bone it drives, blends at the joint, and a bulge peaks where asked."""
    rig, skel, binding, _, _ = cylinder
    deformer = AttachmentDeformer(skel, binding, device="cpu")
    controls = JointControls.neutral(skel.joint_count)
    controls.thickness[1] = 1.4  # joint 1 drives the forearm
    deformer.deform(skel.joint_bind, controls=controls)
    posed = deformer.download()
    radius = np.linalg.norm(posed[:, 1:], axis=1)
    x = rig["points"][:, 0]
    ring = np.abs(x) < 1e-6
    np.testing.assert_allclose(radius[(x > 1.6) & (x < 2.4)], 1.4, rtol=EXACT, atol=KERNEL_ATOL)  # between the elbow and wrist zones
    np.testing.assert_allclose(radius[x < -2.0], 1.0, rtol=EXACT, atol=KERNEL_ATOL)
    np.testing.assert_allclose(radius[ring], np.sqrt(1.4), rtol=EXACT, atol=KERNEL_ATOL)  # geometric mean at the joint plane
    controls = JointControls.neutral(skel.joint_count)
    controls.bulge[0], controls.bulge_center[0], controls.bulge_width[0] = 0.2, 0.5, 0.25
    deformer.deform(skel.joint_bind, controls=controls)
    radius = np.linalg.norm(deformer.download()[:, 1:], axis=1)
    assert radius[np.abs(x + 2.0) < 1e-6].min() == pytest.approx(1.2, abs=KERNEL_ATOL)  # t = 0.5 of the upper arm
    np.testing.assert_allclose(radius[x > -0.9], 1.0, rtol=EXACT, atol=KERNEL_ATOL)  # zero beyond the bulge's width


def test_default_influence_follows_the_limb_radius():
    """Verify L_j = 1.5 r_j from the local radius and that overrides by joint name win."""
    rig = limb_rig([4.0, 4.0], ([-4.0, 4.0], [2.0, 2.0]), segments=24, ring_spacing=0.1, start=-4.0)
    skel = limb_skeleton(rig)
    binding = bind_closest(rig["points"], skel, device="cpu")
    np.testing.assert_allclose(binding.joint_influence[1], 3.0, rtol=INFLUENCE_RTOL, atol=EXACT)
    overridden = resolve_influence(skel, binding, {"j1": 1.25})
    assert overridden[1] == 1.25 and overridden[0] == binding.joint_influence[0]
    with pytest.raises(wd.InputError, match="no joint 'elbow'"):
        resolve_influence(skel, binding, {"elbow": 1.0})


def test_twist_splits_only_where_the_child_continues_the_parent_bone():
    """Verify binding.twist_split_joints equals the reference rule on R4 and the 50-bone figure: the A-pose
    shoulder (its arm leaves the chest -> shoulder bone at about 70 degrees) does not split, the elbow
    and wrist (straight at rest) do."""
    from warpdeform.binding import bind, twist_split_joints
    from warpdeform.rigs import armpit, creature

    for rig in (armpit(), creature(0.08)):
        skeleton = rig.skeleton()
        bones = bind(rig.points, rig.triangles, skeleton, device="cpu").bones
        splits = twist_split_joints(bones, skeleton)
        np.testing.assert_array_equal(splits, reference_splits(bones, skeleton))
        if rig.name == "armpit":
            by_name = dict(zip([n.split("/")[-1] for n in rig.joint_names], splits, strict=True))
            assert not by_name["shoulder"] and by_name["elbow"] and by_name["wrist"]
        else:
            assert 0 < splits.sum() < len(splits)


def test_twist_split_rule_on_a_hand_made_chain():
    """Verify the rule's three cases on a three-joint chain: a straight middle joint splits, one whose
    child leaves at 90 degrees does not, and an end joint with no bone of its own (a zero-length leaf,
    a sleeve's wrist) splits; the root has no parent bone and never does."""
    from warpdeform.binding import twist_split_joints
    from warpdeform.rigs import translation_matrix
    from warpdeform.types import Bones, Skeleton

    for bent in (False, True):
        joints = np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0] if bent else [4, 0, 0]], float)
        skeleton = Skeleton("/chain", ["a", "a/b", "a/b/c"], np.array([-1, 0, 1]),
                            np.stack([translation_matrix(p) for p in joints]))
        bones = Bones(bone_joint=np.array([0, 1, 2], np.int32), bone_child=np.array([1, 2, -1], np.int32),
                      bone_head=joints.copy(), bone_tail=np.array([joints[1], joints[2], joints[2]]),
                      bone_candidate=np.array([1, 1, 0], np.int32), bone_name=["b", "c", "c (leaf)"])
        np.testing.assert_array_equal(twist_split_joints(bones, skeleton), [False, not bent, True])
