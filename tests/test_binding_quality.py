"""Binding quality on the failure rigs of METHOD.md section 10 (R3-R6), whose every vertex's limb is known
by construction: the default mode binds every labelled vertex to its limb with no adjacency
violation, rotating one hip moves nothing of the other leg, and closest projection fails where the
issue says it does."""

from __future__ import annotations

import numpy as np
import pytest
from meshes import pose_local_rotations
from shared_assets import asset_path
from tolerances import CONTRACTION_SLACK

import warpdeform as wd
from warpdeform.binding import bind, binding_report, contract_mesh
from warpdeform.deform import AttachmentDeformer
from warpdeform.quality import smoothing_zone_mask
from warpdeform.rigs import armpit, crotch, multi_component, touching_fingers, tube_mesh
from warpdeform.types import DEFAULT_BIND_MODE

RIGS = {"crotch": crotch, "armpit": armpit, "fingers": touching_fingers, "multi-component": multi_component}
LEAK_RELATIVE = 1e-4
"""METHOD.md 11.9: unmoved limbs move by less than 1e-4 of the limb radius."""



@pytest.fixture(scope="module")
def rigs():
    return {name: make() for name, make in RIGS.items()}


def _misbound(rig, binding):
    """Labelled vertices bound to a bone of another limb, as a fraction of the labelled ones."""
    limb = rig.joint_limb[binding.bones.bone_joint[binding.vertex_bone]]
    labelled = rig.vertex_limb >= 0
    return float(((limb != rig.vertex_limb) & labelled).sum() / labelled.sum())


@pytest.mark.parametrize("name", list(RIGS))
def test_default_mode_binds_every_vertex_to_its_limb(rigs, name):
    """Verify the default mode misbinds no labelled vertex and leaves no adjacency violation."""
    rig = rigs[name]
    assert (rig.vertex_limb >= 0).mean() > 0.7  # the fillet bands leave most vertices labelled
    binding = bind(rig.points, rig.triangles, rig.skeleton(), device="cpu")
    assert _misbound(rig, binding) == 0.0
    report = binding_report(binding, rig.points, rig.triangles, device="cpu")
    assert report.adjacency_violations == 0
    assert sum(report.vertices_per_bone.values()) == len(rig.points)


def test_closest_projection_fails_on_the_same_rigs(rigs):
    """Verify the remedy matters: closest projection puts torso vertices on the legs and arm (R3, R4) and
    binds the finger web across the fingers (R5), which the default mode does not."""
    closest = {name: bind(rig.points, rig.triangles, rig.skeleton(), mode="closest", device="cpu") for name, rig in rigs.items()
               if name != "multi-component"}
    assert _misbound(rigs["crotch"], closest["crotch"]) > 0.05
    assert _misbound(rigs["armpit"], closest["armpit"]) > 0.05
    fingers = binding_report(closest["fingers"], rigs["fingers"].points, rigs["fingers"].triangles, device="cpu")
    assert fingers.adjacency_violations > 100
    armpit_report = binding_report(closest["armpit"], rigs["armpit"].points, rigs["armpit"].triangles, device="cpu")
    assert armpit_report.invisible > 1000  # torso side attached to the arm's axis, through the arm's skin


def test_each_remedy_on_its_own(rigs):
    """Verify what each step adds: visibility alone fixes the armpit but not the crotch (a Euclidean
    error inside one blob), the limb envelopes fix the crotch, the adjacency repair (what ``bind`` does
    when no mode is given) and ``smooth`` remove the violations the envelope step leaves."""
    rig = rigs["armpit"]
    assert _misbound(rig, bind(rig.points, rig.triangles, rig.skeleton(), mode="visibility", device="cpu")) == 0.0
    rig = rigs["crotch"]
    skeleton = rig.skeleton()
    assert _misbound(rig, bind(rig.points, rig.triangles, skeleton, mode="visibility", device="cpu")) > 0.05
    envelope = bind(rig.points, rig.triangles, skeleton, mode="envelope", device="cpu")
    assert _misbound(rig, envelope) == 0.0
    assert binding_report(envelope, rig.points, rig.triangles, device="cpu").adjacency_violations > 100
    repair = bind(rig.points, rig.triangles, skeleton, mode="repair", device="cpu")
    assert _misbound(rig, repair) == 0.0
    assert binding_report(repair, rig.points, rig.triangles, device="cpu").adjacency_violations == 0
    default = bind(rig.points, rig.triangles, skeleton, device="cpu")
    np.testing.assert_array_equal(default.vertex_bone, repair.vertex_bone)
    np.testing.assert_array_equal(default.vertex_t, repair.vertex_t)
    smooth = bind(rig.points, rig.triangles, skeleton, mode="smooth", device="cpu")
    assert _misbound(rig, smooth) == 0.0
    assert binding_report(smooth, rig.points, rig.triangles, device="cpu").adjacency_violations == 0


def test_rotating_one_hip_moves_no_vertex_of_the_other_leg(rigs):
    """Verify leak = 0 on R3: flexing (90, 120 degrees) or abducting (45) the left hip, or bending its
    knee, moves no vertex of the right leg by 1e-4 of the leg radius."""
    rig = rigs["crotch"]
    skeleton = rig.skeleton()
    binding = bind(rig.points, rig.triangles, skeleton, device="cpu")
    deformer = AttachmentDeformer(skeleton, binding, device="cpu")
    hip, knee = rig.joint_names.index("pelvis/hipL"), rig.joint_names.index("pelvis/hipL/kneeL")
    right_leg = rig.vertex_limb == 2
    moved_left = rig.vertex_limb == 1
    for rotation in ({hip: ((1, 0, 0), -np.pi / 2)}, {hip: ((1, 0, 0), -2 * np.pi / 3)}, {hip: ((0, 0, 1), -np.pi / 4)},
                     {knee: ((1, 0, 0), np.pi / 2)}):
        deformer.deform(pose_local_rotations(skeleton, rotation))
        moved = np.linalg.norm(deformer.download() - rig.points, axis=1)
        assert moved[right_leg].max() < LEAK_RELATIVE * rig.radius
        assert moved[moved_left].max() > 0.5 * rig.radius  # the pose does move the left leg


def test_moving_the_arm_moves_no_torso_vertex_outside_the_shoulder(rigs):
    """Verify leak = 0 on R4: abducting (90, 150 degrees), flexing (90) or adducting (10) the shoulder moves
    no torso vertex outside the shoulder's zone by 1e-4 of the arm radius. Flexion is a rotation about the
    chest -> shoulder bone's axis: before twist was split only where the child continues the parent bone
    (binding.twist_split_joints), it twisted the torso's top by up to 2.8 r."""
    rig = rigs["armpit"]
    skeleton = rig.skeleton()
    binding = bind(rig.points, rig.triangles, skeleton, device="cpu")
    deformer = AttachmentDeformer(skeleton, binding, device="cpu")
    shoulder = rig.joint_names.index("spine/chest/shoulder")
    torso = (rig.vertex_limb == 0) & ~smoothing_zone_mask(binding, [shoulder])
    arm = rig.vertex_limb == 1
    for rotation in ({shoulder: ((0, 0, 1), np.pi / 2)}, {shoulder: ((0, 0, 1), 5 * np.pi / 6)},
                     {shoulder: ((1, 0, 0), -np.pi / 2)}, {shoulder: ((0, 0, 1), -np.pi / 18)}):
        deformer.deform(pose_local_rotations(skeleton, rotation))
        moved = np.linalg.norm(deformer.download() - rig.points, axis=1)
        assert moved[torso].max() < LEAK_RELATIVE * rig.radius
        assert moved[arm].max() > 0.1 * rig.radius


def test_contraction_collapses_a_tube_onto_its_axis():
    """Verify contract_mesh shrinks a closed tube (r 1, length 8) to near its axis: mean distance from
    the axis below 0.1 r and the area below 5 % of the original."""
    points, counts, indices, _ = tube_mesh(np.linspace(-4, 4, 41), np.ones(41), np.ones(41), 24, caps=True)
    triangles = []
    start = 0
    for c in counts:
        face = indices[start:start + c]
        triangles += [[face[0], face[k], face[k + 1]] for k in range(1, c - 1)]
        start += c
    triangles = np.array(triangles)
    contracted = contract_mesh(points, triangles)

    def area(p):
        return 0.5 * np.linalg.norm(np.cross(p[triangles[:, 1]] - p[triangles[:, 0]], p[triangles[:, 2]] - p[triangles[:, 0]]), axis=1).sum()

    assert area(contracted) < 0.05 * area(points)
    assert np.linalg.norm(contracted[:, 1:], axis=1).mean() < 0.1
    assert np.abs(contracted[:, 0]).max() <= 4.0 + CONTRACTION_SLACK  # it contracts, it does not spread


def test_contraction_mode_beats_closest_projection_on_the_crotch():
    """Verify the contracted points choose better bones than the vertices themselves on a coarse R3."""
    rig = crotch(spacing=0.08)
    skeleton = rig.skeleton()
    contract = _misbound(rig, bind(rig.points, rig.triangles, skeleton, mode="contract", device="cpu"))
    closest = _misbound(rig, bind(rig.points, rig.triangles, skeleton, mode="closest", device="cpu"))
    assert contract < 0.5 * closest


def test_envelopes_do_not_feed_back_on_cesium_man():
    """Verify the envelope refit samples only vertices still on their plain visible bone: on CesiumMan
    the default binding then agrees with the artist's weights on at least 98.6 % of the vertices (97.6 %
    when the refit sampled every vertex, which grew the right clavicle's radius 0.052 -> 0.118 and gave
    it 41 neck vertices; 98.2 % before issue 9's third session), and no vertex whose top artist joint is a
    neck joint ends on a clavicle (27 with the old refit, 9 before the clavicles' first half was capped at
    the upper arm's radius, binding.cap_side_branches; 0 with closest projection)."""
    rig = wd.SkelStage(asset_path("CesiumMan.usdz")).rigs[0]
    mesh, skeleton = rig.meshes[0], rig.skeleton
    binding = wd.bind_mesh(mesh, skeleton, mode=DEFAULT_BIND_MODE, device="cpu")
    weight = mesh.joint_weight_matrix(skeleton.joint_count)
    bound_joint_weight = weight[np.arange(mesh.point_count), binding.bones.bone_joint[binding.vertex_bone]]
    assert float((bound_joint_weight >= 0.25).mean()) >= 0.986
    names = [name.split("/")[-1] for name in skeleton.joint_names]
    top = np.array([names[j] for j in weight.argmax(axis=1)])
    child = binding.bones.bone_child[binding.vertex_bone]
    on_clavicle = np.isin([names[c] if c >= 0 else "" for c in child], ["Skeleton_arm_joint_R", "Skeleton_arm_joint_L__4_"])
    neck = np.char.startswith(top.astype(str), "Skeleton_neck_joint")
    assert (neck & on_clavicle).sum() == 0


BODY_RELATIVE = 1e-3
"""Issue 9: in a test pose, vertices of unmoved limbs move, and a moved limb's vertices away from its
joint leave its bone's rigid motion, by at most 1e-3 of the body's height."""


def test_a_leg_weighted_only_to_its_knee_keeps_its_thigh(rigs):
    """Verify item 3 of issue 9 on R3 weighted one joint per limb (torso to the pelvis, each whole leg to
    its knee): the thigh bones stay candidates, the default mode misbinds nothing, and flexing the left hip
    60 degrees moves the left leg below the hip rigidly with it and leaves the right leg still."""
    rig = rigs["crotch"]
    skeleton = rig.skeleton()
    names = rig.joint_names
    weighted = np.array([names.index("pelvis"), names.index("pelvis/hipL/kneeL"), names.index("pelvis/hipR/kneeR")])
    binding = bind(rig.points, rig.triangles, skeleton, driving_joints=weighted, device="cpu")
    bones = binding.bones
    for hip in ("pelvis/hipL", "pelvis/hipR"):
        thigh = [b for b in range(bones.bone_count) if names[bones.bone_joint[b]] == hip and bones.bone_child[b] >= 0]
        assert len(thigh) == 1 and bones.bone_candidate[thigh[0]] == 1, hip
    assert _misbound(rig, binding) == 0.0
    hip = names.index("pelvis/hipL")
    posed = pose_local_rotations(skeleton, {hip: ((1, 0, 0), -np.pi / 3)})
    deformer = AttachmentDeformer(skeleton, binding, device="cpu")
    deformer.deform(posed)
    moved = deformer.download().astype(np.float64)
    rigid = np.linalg.inv(skeleton.joint_bind[hip]) @ posed[hip]
    height = np.ptp(rig.points[:, 1])
    below_hip = (rig.vertex_limb == 1) & (rig.points[:, 1] < -0.7)
    left = np.linalg.norm(moved - (rig.points @ rigid[:3, :3] + rigid[3, :3]), axis=1)[below_hip]
    assert left.max() < BODY_RELATIVE * height
    assert np.linalg.norm(moved - rig.points, axis=1)[rig.vertex_limb == 2].max() < BODY_RELATIVE * height


def _flagged(report) -> np.ndarray:
    """Indices of the vertices any doubtful flag names."""
    return np.unique(np.concatenate([np.asarray(v, np.int64) for v in report.doubtful_vertices.values()]))


def test_report_flags_the_doubtful_vertices_of_the_crotch(rigs):
    """Verify item 4 of issue 9 on R3: closest projection's report flags thousands of vertices, every
    misbound one among them, with all three flags present; the default mode's flags all lie between the
    hips and the bottom of the torso (y in [-1.5, 0.1]: the torso cap reaches y = -1.3)."""
    rig = rigs["crotch"]
    skeleton = rig.skeleton()
    closest = bind(rig.points, rig.triangles, skeleton, mode="closest", device="cpu")
    report = binding_report(closest, rig.points, rig.triangles, device="cpu")
    assert report.doubtful > 4000
    assert min(report.doubtful_clamped, report.doubtful_runner_up, report.doubtful_neighbour) > 100
    flagged = np.zeros(len(rig.points), bool)
    flagged[_flagged(report)] = True
    assert flagged.sum() == report.doubtful
    limb = rig.joint_limb[closest.bones.bone_joint[closest.vertex_bone]]
    misbound = (limb != rig.vertex_limb) & (rig.vertex_limb >= 0)
    assert misbound.sum() > 1000 and flagged[misbound].all()
    assert sum(report.doubtful_per_bone.values()) == report.doubtful
    default = bind(rig.points, rig.triangles, skeleton, device="cpu")
    report = binding_report(default, rig.points, rig.triangles, device="cpu")
    y = rig.points[_flagged(report), 1]
    assert report.doubtful > 1000 and y.min() > -1.5 and y.max() < 0.1


@pytest.mark.parametrize("mode", ["closest", DEFAULT_BIND_MODE])
@pytest.mark.parametrize("joints", [[[0, 0, 0], [2, 0, 0], [4, 0, 0]], [[0, 0, 0], [2, 0, 0], [3.5, 0.5, 0], [5, 0, 0]]])
def test_report_flags_nothing_on_a_clean_tube(mode, joints):
    """Verify a tube around a straight or bent chain has no doubtful vertex."""
    from meshes import chain_mesh, chain_skeleton

    skeleton = chain_skeleton(joints)
    mesh = chain_mesh(skeleton)
    binding = bind(mesh.points_skel, mesh.triangles(), skeleton, mode=mode, device="cpu")
    report = binding_report(binding, mesh.points_skel, mesh.triangles(), device="cpu")
    assert report.doubtful == 0 and report.doubtful_per_bone == {}
    assert report.doubtful_vertices == {"clamped": [], "runner_up": [], "neighbour": [], "seam": []}
