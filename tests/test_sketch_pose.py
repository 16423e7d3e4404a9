"""Sketch posing (SKETCH.md 4, 9.1, 9.3): chain selection, the pose solve, knots, several operations.

Strokes are synthesised by projecting a known target pose: the offset stroke is drawn densely along the
target's projected bones, the baseline along the rest pose's; both go through the whole stroke pipeline
(cleaning, knots, Catmull-Rom, resampling). Target poses turn each joint in the image plane, so the
in-plane joint angles are known exactly.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from meshes import write_chain_stage
from tolerances import (
    KNOT_IDEMPOTENCE_RAD,
    POSE_ANGLE_DEGREES,
    POSE_CURVE_PX,
    POSE_EXACT_PX,
    POSE_JOINT_PX,
    POSE_STRETCH_PX,
    POSE_STRETCH_RTOL,
)

from warpdeform.cli import example_path
from warpdeform.errors import InputError
from warpdeform.rigs import translation_matrix, tube_mesh
from warpdeform.sketch.camera import SketchCamera
from warpdeform.sketch.chain import select_chain, select_chain_joints, select_chain_surface, tree_path
from warpdeform.sketch.document import (
    SketchDocument,
    SketchScene,
    evaluate_document,
    pose_from_strokes,
    solve_operation,
)
from warpdeform.sketch.pose import JointPose, PoseOptions, StretchOptions, quat_to_matrix
from warpdeform.sketch.strokes import Operation, Stroke
from warpdeform.usd import author_skinned_stage

TIME = 1.0
ARM_ANGLES = {"shoulder": 25.0, "shoulder/elbow": -50.0}
CHAIN_ANGLES = [15.0, -20.0, 25.0, -10.0, 30.0, -15.0]
# The Y skeleton: a chest (the root) with two 3-joint arms in a T pose along x, 1 unit bones.
Y_NAMES = ["chest", "chest/shoulder_l", "chest/shoulder_l/elbow_l", "chest/shoulder_l/elbow_l/hand_l",
           "chest/shoulder_r", "chest/shoulder_r/elbow_r", "chest/shoulder_r/elbow_r/hand_r"]
Y_PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5])
Y_X = np.array([0.0, -1.0, -2.0, -3.0, 1.0, 2.0, 3.0])
Y_HAND_TO_HAND = [3, 2, 1, 0, 4, 5, 6]
"""hand_l -> elbow_l -> shoulder_l -> chest -> shoulder_r -> elbow_r -> hand_r (chest: the common ancestor)."""
Y_ANGLES = {1: 20.0, 2: -35.0, 4: -25.0, 5: 30.0}
"""Both arms bent at the shoulder and elbow; the chest (which drives both arms) keeps its rotation."""


def in_plane(degrees: float) -> np.ndarray:
    """Quaternion (x, y, z, w) of a turn by ``degrees`` about the camera's forward axis (-Z): positive is
    clockwise on screen (SKETCH.md section 1)."""
    half = np.deg2rad(degrees) / 2.0
    return np.array([0.0, 0.0, -np.sin(half), np.cos(half)])


def drawn(pixels: np.ndarray, per_bone: int = 12) -> np.ndarray:
    """A stroke drawn along a projected joint polyline (K, 2): ``per_bone`` samples per bone."""
    parts = [np.linspace(pixels[i], pixels[i + 1], per_bone, endpoint=False) for i in range(len(pixels) - 1)]
    return np.concatenate([*parts, pixels[-1:]])


def screen_angles(pixels: np.ndarray) -> np.ndarray:
    """(K - 1,) screen direction of every bone of a projected chain, degrees."""
    d = np.diff(pixels, axis=0)
    return np.degrees(np.arctan2(d[:, 1], d[:, 0]))


def wrapped(degrees: np.ndarray) -> np.ndarray:
    return (np.asarray(degrees) + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module")
def arm():
    """The packaged arm (shoulder, elbow, wrist along +x at y = 12), a camera looking at it along -Z."""
    scene = SketchScene(example_path(), device="cpu")
    camera = SketchCamera.look_at([2.3, 12.0, 22.0], [2.3, 12.0, 0.0], size=(1280, 720), fov=0.8)
    return scene, camera


@pytest.fixture(scope="module")
def chain7(tmp_path_factory):
    """A 7-joint chain along +x (1 unit bones) skinned by a tube, and a camera looking at it along -Z."""
    path = write_chain_stage(tmp_path_factory.mktemp("chain7") / "chain7.usda", joint_x=np.arange(7.0), bend=0.0)
    scene = SketchScene(path, device="cpu")
    camera = SketchCamera.look_at([3.0, 0.0, 14.0], [3.0, 0.0, 0.0], size=(1280, 720), fov=0.8)
    return scene, camera


@pytest.fixture(scope="module")
def ychest(tmp_path_factory):
    """The Y skeleton (:data:`Y_NAMES`) skinned rigidly by one tube along x (each vertex to the bone it lies
    on, by x), and a camera looking at it along -Z."""
    path = str(tmp_path_factory.mktemp("ychest") / "ychest.usda")
    positions = np.stack([Y_X, np.zeros(7), np.zeros(7)], axis=1)
    rest_local = np.stack([translation_matrix(positions[j] - (positions[p] if p >= 0 else 0.0))
                           for j, p in enumerate(Y_PARENTS)])
    x = np.linspace(-3.5, 3.5, 43)
    points, counts, indices, _ = tube_mesh(x, np.full_like(x, 0.4), np.full_like(x, 0.4), 16)
    # The bone a point lies on is driven by its proximal joint: chest within a unit of the centre, then the
    # shoulder, the elbow, and the hand's extension beyond x = +-3.
    reach = np.minimum(np.floor(np.abs(points[:, 0])), 3).astype(int)
    left = np.array([0, 1, 2, 3])[reach]
    right = np.array([0, 4, 5, 6])[reach]
    joint_indices = np.where(points[:, 0] < 0, left, right)[:, None].astype(np.int32)
    rotations = np.zeros((1, 7, 4))
    rotations[..., 3] = 1.0
    author_skinned_stage(
        path, root_name="Rig", joint_names=Y_NAMES, joint_bind=np.stack([translation_matrix(p) for p in positions]),
        joint_rest_local=rest_local,
        meshes=[{"name": "Body", "points": points, "face_vertex_counts": counts, "face_vertex_indices": indices,
                 "joint_indices": joint_indices, "joint_weights": np.ones((len(points), 1), np.float32)}],
        animation={"times": np.array([TIME]), "translations": rest_local[None, :, 3, :3], "rotations": rotations,
                   "scales": np.ones((1, 7, 3))},
        meters_per_unit=0.01, time_range=(TIME, TIME),
    )
    scene = SketchScene(path, device="cpu")
    camera = SketchCamera.look_at([0.0, 0.0, 14.0], [0.0, 0.0, 0.0], size=(1280, 720), fov=0.8)
    return scene, camera


def target_pose(scene: SketchScene, angles) -> JointPose:
    pose = scene.input_pose(TIME)
    target = pose.copy()
    items = angles.items() if isinstance(angles, dict) else enumerate(angles)
    for joint, degrees in items:
        index = scene.joint_names.index(joint) if isinstance(joint, str) else joint
        target.rotations[index] = in_plane(degrees)
    return target


def strokes_for(scene, camera, target, pose=None):
    pose = scene.input_pose(TIME) if pose is None else pose
    rest_px, _ = camera.project(scene.joint_world(pose, TIME))
    target_px, _ = camera.project(scene.joint_world(target, TIME))
    return Stroke(drawn(rest_px)), Stroke(drawn(target_px)), rest_px, target_px


def check_recovered(result, target_px, chain):
    joint_error = np.linalg.norm(result.joints_px - target_px[chain], axis=1)
    angle_error = wrapped(screen_angles(result.joints_px) - screen_angles(target_px[chain]))
    assert joint_error.max() < POSE_JOINT_PX, joint_error
    assert np.abs(angle_error).max() < POSE_ANGLE_DEGREES, angle_error
    return joint_error, angle_error


@pytest.mark.parametrize("solver", ["greedy", "lm"])
@pytest.mark.parametrize("depth", ["view_plane", "sphere"])
def test_arm_strokes_recover_the_target_pose(arm, solver, depth):
    scene, camera = arm
    target = target_pose(scene, ARM_ANGLES)
    baseline, offset, _, target_px = strokes_for(scene, camera, target)
    result = pose_from_strokes(scene, camera, baseline, offset, time=TIME,
                               options=PoseOptions(solver=solver, depth=depth), device="cpu")
    assert result.metrics["selection"] == "surface"
    assert result.chain_names == ["shoulder", "shoulder/elbow", "shoulder/elbow/wrist"]
    check_recovered(result, target_px, result.chain)
    # The solved local rotations are the target's in-plane turns (twist is unobservable, and none is added).
    for joint, degrees in ARM_ANGLES.items():
        k = result.chain_names.index(joint)
        dot = abs(float(result.rotations[k] @ in_plane(degrees)))
        assert np.degrees(2 * np.arccos(min(dot, 1.0))) < POSE_ANGLE_DEGREES
    assert result.metrics["bone_len_change_max"] < 1e-9
    if depth == "view_plane":
        assert result.metrics["depth_change_max"] < 1e-9  # the forward axis keeps view depth


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
@pytest.mark.parametrize("solver", ["greedy", "lm"])
def test_seven_joint_chain_recovers_the_target_pose(chain7, projection, solver):
    scene, camera = chain7
    if projection == "orthographic":
        camera = SketchCamera.look_at([3.0, 0.0, 14.0], [3.0, 0.0, 0.0], size=(1280, 720), fov=0.8,
                                      projection="orthographic")
    target = target_pose(scene, CHAIN_ANGLES)
    baseline, offset, _, target_px = strokes_for(scene, camera, target)
    result = pose_from_strokes(scene, camera, baseline, offset, time=TIME, options=PoseOptions(solver=solver))
    assert list(result.chain) == list(range(7))
    assert result.metrics["selection"] == "surface"
    check_recovered(result, target_px, result.chain)
    assert result.metrics["bone_len_change_max"] < 1e-9
    assert result.metrics["depth_change_max"] < 1e-9


def test_curve_metric_scores_against_the_transferred_target(chain7):
    """SKETCH.md 9.1 curve_px: the solved chain against the input chain carried to the offset stroke by the
    same correspondence; a baseline drawn 8 px beside the bones (frame correspondence) is not charged
    those 8 px."""
    scene, camera = chain7
    # The whole chain turned about its root; both strokes drawn 8 px beside the bones (the offset is the
    # baseline turned with the chain).
    target = target_pose(scene, {0: 30.0})
    _, _, rest_px, target_px = strokes_for(scene, camera, target)
    turn = screen_angles(target_px)[0] - screen_angles(rest_px)[0]
    c, s = np.cos(np.deg2rad(turn)), np.sin(np.deg2rad(turn))
    beside = rest_px + np.array([0.0, 8.0])  # below the straight rest chain: along its normal
    turned = (beside - rest_px[0]) @ np.array([[c, s], [-s, c]]) + rest_px[0]
    baseline = Stroke(beside, knots=beside, knot_type="polyline")
    offset = Stroke(turned, knots=turned, knot_type="polyline")
    result = pose_from_strokes(scene, camera, baseline, offset, time=TIME, select="joints")
    assert result.metrics["curve_px_max"] < POSE_CURVE_PX
    assert np.linalg.norm(result.joints_px - target_px, axis=1).max() < POSE_JOINT_PX
    # Scored by raw distance to the offset stroke instead, the same perfect solve would show ~8 px.
    raw = np.min(np.linalg.norm(result.joints_px[1:, None] - offset.resampled()[0][None], axis=2), axis=1)
    assert raw.min() > 7.0


def test_move_root_translates_the_root_at_constant_depth(chain7):
    scene, camera = chain7
    pose = scene.input_pose(TIME)
    target = target_pose(scene, CHAIN_ANGLES)
    baseline, _, _, target_px = strokes_for(scene, camera, target)
    shifted = target_px + np.array([40.0, 25.0])
    offset = Stroke(drawn(shifted))
    result = pose_from_strokes(scene, camera, baseline, offset, time=TIME, select="joints",
                               options=PoseOptions(correspondence="absolute", move_root=True))
    assert np.linalg.norm(result.joints_px - shifted, axis=1).max() < POSE_JOINT_PX
    assert result.metrics["depth_change_max"] < 1e-9
    assert np.linalg.norm(result.translations[0] - pose.translations[0]) > 0.1
    fixed = pose_from_strokes(scene, camera, baseline, offset, time=TIME, select="joints",
                              options=PoseOptions(correspondence="absolute"))
    np.testing.assert_allclose(fixed.joints_px[0], result.joints_px[0] - [40.0, 25.0], rtol=0.0, atol=POSE_JOINT_PX)


def test_view_ray_axis_is_the_spec_form(chain7):
    """SKETCH.md 4.3.1's view-ray axis is available; on a perspective in-plane target it changes depth
    and misses by pixels, which is why the forward axis is the default (see PoseOptions.axis)."""
    scene, _ = chain7
    camera = SketchCamera.look_at([3.0, 0.0, 9.0], [3.0, 0.0, 0.0], size=(1280, 720), fov=0.8)
    target = target_pose(scene, CHAIN_ANGLES)
    baseline, offset, _, target_px = strokes_for(scene, camera, target)
    greedy = dict(solver="greedy")
    ray = pose_from_strokes(scene, camera, baseline, offset, time=TIME, options=PoseOptions(axis="view_ray", **greedy))
    forward = pose_from_strokes(scene, camera, baseline, offset, time=TIME, options=PoseOptions(**greedy))
    ray_error = np.linalg.norm(ray.joints_px - target_px, axis=1).max()
    forward_error = np.linalg.norm(forward.joints_px - target_px, axis=1).max()
    assert ray.metrics["depth_change_max"] > 1e-3
    assert forward_error < POSE_JOINT_PX < ray_error


def test_stroke_rotated_about_the_root_is_matched_exactly(chain7):
    """SKETCH.md 9.3.4: orthographic, the offset stroke is the baseline turned about the chain root."""
    scene, _ = chain7
    camera = SketchCamera.look_at([3.0, 0.0, 14.0], [3.0, 0.0, 0.0], size=(1280, 720), fov=0.8,
                                  projection="orthographic")
    target = target_pose(scene, {0: 30.0})
    baseline, offset, _, target_px = strokes_for(scene, camera, target)
    result = pose_from_strokes(scene, camera, baseline, offset, time=TIME, select="joints",
                               options=PoseOptions(solver="greedy"))
    assert np.linalg.norm(result.joints_px - target_px, axis=1).max() < POSE_EXACT_PX
    assert result.metrics["depth_change_max"] == 0.0


@pytest.mark.parametrize("depth", ["view_plane", "sphere"])
@pytest.mark.parametrize("solver", ["greedy", "lm"])
def test_longer_stroke_is_matched_only_with_stretch(chain7, depth, solver):
    scene, camera = chain7
    pose = scene.input_pose(TIME)
    target = target_pose(scene, CHAIN_ANGLES)
    baseline, _, _, target_px = strokes_for(scene, camera, target)
    # The offset stroke: the target's projected chain scaled by 1.25 about the root, on screen.
    longer_px = target_px[0] + 1.25 * (target_px - target_px[0])
    offset = Stroke(drawn(longer_px))
    options = PoseOptions(correspondence="absolute", solver=solver, depth=depth)
    rigid = pose_from_strokes(scene, camera, baseline, offset, time=TIME, options=options, select="joints")
    assert rigid.metrics["joint_px_max"] > 10.0  # out of reach with rigid bones
    stretched = pose_from_strokes(scene, camera, baseline, offset, time=TIME, select="joints",
                                  options=PoseOptions(correspondence="absolute", solver=solver, depth=depth,
                                                      stretch=StretchOptions(enabled=True)))
    assert stretched.metrics["joint_px_max"] < POSE_STRETCH_PX
    assert np.linalg.norm(stretched.joints_px - longer_px, axis=1).max() < POSE_JOINT_PX
    # Stretch is a translation of the child joints, never a scale.
    np.testing.assert_array_equal(stretched.pose.scales, pose.scales)
    lengths = np.linalg.norm(stretched.pose.translations[1:], axis=1) / np.linalg.norm(pose.translations[1:], axis=1)
    np.testing.assert_allclose(lengths, stretched.stretch[1:], rtol=1e-12, atol=0.0)
    assert np.all(stretched.stretch[1:] > 1.1)
    if depth == "view_plane":  # depth kept: the factors are the stroke's scale
        np.testing.assert_allclose(stretched.stretch[1:], 1.25, rtol=POSE_STRETCH_RTOL, atol=0.0)
        # Bone lengths change by exactly the stretch (rigid bones otherwise).
        assert stretched.metrics["bone_len_change_max"] == pytest.approx(np.abs(stretched.stretch - 1).max(), abs=1e-9)


def test_stretch_stays_within_its_limits(chain7):
    scene, camera = chain7
    baseline, _, _, rest_px = strokes_for(scene, camera, scene.input_pose(TIME))
    offset = Stroke(drawn(rest_px[0] + 3.0 * (rest_px - rest_px[0])))
    result = pose_from_strokes(scene, camera, baseline, offset, time=TIME, select="joints",
                               options=PoseOptions(correspondence="absolute",
                                                   stretch=StretchOptions(enabled=True, min=0.5, max=1.5)))
    assert result.stretch.max() <= 1.5 + 1e-12
    assert result.metrics["joint_px_max"] > 10.0


@pytest.mark.parametrize("solver", ["greedy", "lm"])
def test_knot_moved_away_and_back_reproduces_the_pose(chain7, solver):
    scene, camera = chain7
    target = target_pose(scene, CHAIN_ANGLES)
    baseline, offset, _, _ = strokes_for(scene, camera, target)
    operation = Operation(input_pose=scene.input_pose(TIME).to_local_transforms(), baseline=baseline,
                          offset=offset.with_knots())
    options = PoseOptions(solver=solver)

    def solve(op):
        _, result, _ = solve_operation(scene, camera, op, TIME, options=options)
        return result

    first = solve(operation)
    knot = np.array(operation.offset.knots[2])
    away = operation.with_knot_moved("offset", 2, knot + np.array([40.0, -25.0])).with_warm_start(first.parameters)
    moved = solve(away)
    assert np.abs(moved.parameters - first.parameters).max() > 1e-2  # the edit changed the pose
    back = away.with_knot_moved("offset", 2, knot).with_warm_start(moved.parameters)
    again = solve(back)
    assert np.abs(again.parameters - first.parameters).max() < KNOT_IDEMPOTENCE_RAD
    relative = quat_to_matrix(again.rotations).transpose(0, 2, 1) @ quat_to_matrix(first.rotations)
    angle = np.arccos(np.clip((np.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    assert angle.max() < KNOT_IDEMPOTENCE_RAD


def test_reversed_strokes_give_the_same_pose(chain7):
    """SKETCH.md 9.3.6: strokes drawn tip to root select the same chain and solve the same pose."""
    scene, camera = chain7
    target = target_pose(scene, CHAIN_ANGLES)
    baseline, offset, _, target_px = strokes_for(scene, camera, target)
    forward = pose_from_strokes(scene, camera, baseline, offset, time=TIME)
    backward = pose_from_strokes(scene, camera, Stroke(baseline.points[::-1]), Stroke(offset.points[::-1]), time=TIME)
    assert list(backward.chain) == list(forward.chain)
    np.testing.assert_allclose(backward.joints_px, forward.joints_px, rtol=0.0, atol=POSE_EXACT_PX * 100)
    check_recovered(backward, target_px, backward.chain)


def test_stroke_missing_the_mesh_still_selects_the_chain(arm):
    scene, camera = arm
    target = target_pose(scene, ARM_ANGLES)
    _, _, rest_px, target_px = strokes_for(scene, camera, target)
    # Drawn 30 px above the bones: the arm's silhouette is ~21 px from its axis in this view.
    above = np.array([0.0, -30.0])
    baseline, offset = Stroke(drawn(rest_px + above)), Stroke(drawn(target_px + above))
    surface = scene.surface_points(scene.input_pose(TIME), TIME, camera, baseline.resampled()[0])
    assert not surface.hit.any()
    operation = Operation(input_pose=scene.input_pose(TIME).to_local_transforms(), baseline=baseline, offset=offset)
    selection, result, _ = solve_operation(scene, camera, operation, TIME, options=PoseOptions(correspondence="offset"))
    assert selection.mode == "joints" and selection.fallback is not None
    assert selection.names == ["shoulder", "shoulder/elbow", "shoulder/elbow/wrist"]
    check_recovered(result, target_px, result.chain)  # offset correspondence: the stroke-to-stroke shift


def test_partial_strokes_select_the_joints_under_them(chain7, arm):
    scene, camera = chain7
    rest_px, _ = camera.project(scene.joint_world(scene.input_pose(TIME), TIME))
    part = Stroke(drawn(rest_px[2:6]))
    operation = Operation(input_pose=scene.input_pose(TIME).to_local_transforms(), baseline=part, offset=part)
    selection, _, _ = solve_operation(scene, camera, operation, TIME)
    assert selection.mode == "surface" and list(selection.joints) == [2, 3, 4, 5]
    assert list(select_chain_joints(rest_px, scene.parents, part.resampled()[0])) == [2, 3, 4, 5]
    # On the arm, a stroke along the forearm alone: elbow to wrist.
    arm_scene, arm_camera = arm
    arm_px, _ = arm_camera.project(arm_scene.joint_world(arm_scene.input_pose(TIME), TIME))
    forearm = Stroke(drawn(arm_px[1:3]))
    operation = Operation(input_pose=arm_scene.input_pose(TIME).to_local_transforms(), baseline=forearm, offset=forearm)
    selection, result, _ = solve_operation(arm_scene, arm_camera, operation, TIME)
    assert selection.names == ["shoulder/elbow", "shoulder/elbow/wrist"]
    assert result.metrics["joint_px_max"] < POSE_JOINT_PX


def test_explicit_chain_overrides_selection(chain7):
    scene, camera = chain7
    rest_px, _ = camera.project(scene.joint_world(scene.input_pose(TIME), TIME))
    stroke = Stroke(drawn(rest_px))
    operation = Operation(input_pose=scene.input_pose(TIME).to_local_transforms(), baseline=stroke, offset=stroke)
    names = [scene.joint_names[j] for j in (1, 2, 3)]
    selection, _, _ = solve_operation(scene, camera, operation, TIME, chain=names)
    assert selection.mode == "explicit" and list(selection.joints) == [1, 2, 3]
    with pytest.raises(InputError, match=r"chain\[1\]: no joint 'nope'"):
        solve_operation(scene, camera, operation, TIME, chain=[names[0], "nope"])
    with pytest.raises(InputError, match="not a child"):
        solve_operation(scene, camera, operation, TIME, chain=[scene.joint_names[1], scene.joint_names[3]])


def test_tree_path_goes_through_the_lowest_common_ancestor():
    parents = np.array([-1, 0, 1, 1, 3])
    assert tree_path(parents, 2, 4) == ([2, 1, 3, 4], 1)
    assert tree_path(parents, 0, 4) == ([0, 1, 3, 4], 0)


def document_dict(camera: SketchCamera, skeleton: str, operations: list[dict], **extra) -> dict:
    """A stroke document (SKETCH.md 7.1) with an explicit camera."""
    return {
        "format": "warpdeform-sketch", "version": 1,
        "image": {"width": camera.width, "height": camera.height, "origin": "top_left", "y_axis": "down",
                  "pixel_center": 0.5},
        "time": TIME,
        "camera": {"explicit": {
            "projection": camera.projection,
            "intrinsics_px": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy},
            "camera_to_world": np.asarray(camera.camera_to_world).tolist(),
            "clipping_range": [camera.near, camera.far],
            "matrix_convention": "column_vector_row_major_json"}},
        "skeleton": skeleton,
        "operations": operations,
        **extra,
    }


def test_several_operations_apply_in_order(chain7):
    """SKETCH.md 4.4: the second operation starts from the pose the first left, on its own chain."""
    scene, camera = chain7
    target = target_pose(scene, CHAIN_ANGLES)
    pose = scene.input_pose(TIME)
    rest_px, _ = camera.project(scene.joint_world(pose, TIME))
    # Operation 1 poses joints 0..3; operation 2, drawn over the result, poses joints 3..6.
    first = pose.copy()
    first.rotations[:3] = target.rotations[:3]
    first_px, _ = camera.project(scene.joint_world(first, TIME))
    target_px, _ = camera.project(scene.joint_world(target, TIME))
    operations = [
        {"id": "upper", "type": "pose", "baseline": {"points": drawn(rest_px[:4]).tolist()},
         "offset": {"points": drawn(first_px[:4]).tolist()}},
        {"id": "lower", "type": "pose", "baseline": drawn(first_px[3:]).tolist(),
         "offset": {"points": drawn(target_px[3:]).tolist()}, "options": {"solver": {"type": "greedy"}}},
    ]
    document = SketchDocument.from_dict(document_dict(camera, scene.skeleton.path, operations))
    _, input_pose, final, results = evaluate_document(document, scene)
    assert [list(r.result.chain) for r in results] == [[0, 1, 2, 3], [3, 4, 5, 6]]
    final_px, _ = camera.project(scene.joint_world(final, TIME))
    assert np.linalg.norm(final_px - target_px, axis=1).max() < POSE_JOINT_PX
    np.testing.assert_array_equal(input_pose.rotations, pose.rotations)
    # The second operation's stored input is the first's result.
    np.testing.assert_allclose(results[1].operation.input_pose, results[0].result.pose.to_local_transforms(),
                               rtol=0.0, atol=1e-12)
    document.record_chains(results)
    assert document.to_dict()["operations"][1]["resolved"]["chain"] == [scene.joint_names[j] for j in (3, 4, 5, 6)]


def test_sketch_modules_do_not_load_scipy():
    code = ("import sys, warpdeform.sketch.pose, warpdeform.sketch.chain, warpdeform.sketch.document, "
            "warpdeform.jobs.pose\nprint('scipy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/")
    assert out.stdout.strip() == "False"


def test_document_round_trip_locks_chains_and_topology_hash_unlocks_them(chain7, tmp_path):
    """SKETCH.md 9.3.9: load -> evaluate -> save -> load gives the same operations, the resolved chain now
    locked; a topology_hash that does not match the mesh drops it (re-resolved by selection)."""
    scene, camera = chain7
    target = target_pose(scene, CHAIN_ANGLES)
    baseline, offset, _, target_px = strokes_for(scene, camera, target)
    knots = offset.with_knots().knots
    operations = [{"id": "all", "type": "pose", "baseline": baseline.points.tolist(),
                   "offset": {"points": offset.points.tolist(),
                              "knots": {"type": "catmull_rom_centripetal", "points": knots.tolist()}}}]
    document = SketchDocument.from_dict(document_dict(camera, scene.skeleton.path, operations))
    _, _, first_pose, results = evaluate_document(document, scene)
    assert results[0].selection.mode == "surface"
    document.record_chains(results)
    path = tmp_path / "shot.sketch.json"
    document.save(path)
    loaded = SketchDocument.load(path)
    assert loaded.operations[0].chain == tuple(scene.joint_names)
    np.testing.assert_array_equal(loaded.operations[0].offset.knots, knots)
    _, _, again, results = evaluate_document(loaded, scene)
    assert results[0].selection.mode == "explicit"
    np.testing.assert_allclose(again.rotations, first_pose.rotations, rtol=0.0, atol=1e-12)
    final_px, _ = camera.project(scene.joint_world(again, TIME))
    assert np.linalg.norm(final_px - target_px, axis=1).max() < POSE_JOINT_PX
    stale = loaded.to_dict()
    stale["topology_hash"] = "sha1:" + "0" * 40
    _, _, _, results = evaluate_document(SketchDocument.from_dict(stale), scene)
    assert results[0].selection.mode == "surface"
    stale["topology_hash"] = scene.topology_hash()
    _, _, _, results = evaluate_document(SketchDocument.from_dict(stale), scene)
    assert results[0].selection.mode == "explicit"


def hand_to_hand(scene, camera, target, path=Y_HAND_TO_HAND):
    """Baseline and offset strokes drawn along ``path`` of the rest and target poses, and their projected
    joints (J, 2)."""
    rest_px, _ = camera.project(scene.joint_world(scene.input_pose(TIME), TIME))
    target_px, _ = camera.project(scene.joint_world(target, TIME))
    return Stroke(drawn(rest_px[path])), Stroke(drawn(target_px[path])), rest_px, target_px


@pytest.mark.parametrize("solver", ["greedy", "lm"])
@pytest.mark.parametrize("select", ["surface", "joints"])
def test_hand_to_hand_stroke_splits_at_the_chest(ychest, select, solver):
    """SKETCH.md 4.1 B.4: a stroke from one hand across the chest to the other selects the tree path through
    the chest, split there into two sub-chains anchored at it; both arms reach the target, the chest stays."""
    scene, camera = ychest
    pose = scene.input_pose(TIME)
    target = target_pose(scene, Y_ANGLES)
    baseline, offset, rest_px, target_px = hand_to_hand(scene, camera, target)
    operation = Operation(input_pose=pose.to_local_transforms(), baseline=baseline, offset=offset)
    selection, result, _ = solve_operation(scene, camera, operation, TIME, select=select,
                                           options=PoseOptions(solver=solver))
    assert selection.mode == select and selection.fallback is None
    assert list(selection.joints) == Y_HAND_TO_HAND  # both arms, the chest once, in stroke order
    assert selection.names == [Y_NAMES[j] for j in Y_HAND_TO_HAND]
    assert selection.split and selection.ancestor == 0 and not selection.reversed
    assert [list(c) for c in selection.sub_chains] == [[0, 1, 2, 3], [0, 4, 5, 6]]
    assert list(result.chain) == Y_HAND_TO_HAND
    check_recovered(result, target_px, Y_HAND_TO_HAND)
    # The common ancestor is unmoved: its local transform and its projection.
    np.testing.assert_array_equal(result.pose.rotations[0], pose.rotations[0])
    np.testing.assert_array_equal(result.pose.translations[0], pose.translations[0])
    np.testing.assert_allclose(result.joints_px[3], rest_px[0], rtol=0.0, atol=POSE_EXACT_PX)
    assert result.metrics["bone_len_change_max"] < 1e-9
    assert result.metrics["sub_chains"] == [[Y_NAMES[j] for j in (1, 2, 3)], [Y_NAMES[j] for j in (4, 5, 6)]]
    # Drawn the other way (right hand first) the path runs the other way and solves the same pose.
    back = Operation(input_pose=pose.to_local_transforms(), baseline=Stroke(baseline.points[::-1]),
                     offset=Stroke(offset.points[::-1]))
    selection_back, result_back, _ = solve_operation(scene, camera, back, TIME, select=select,
                                                     options=PoseOptions(solver=solver))
    assert list(selection_back.joints) == Y_HAND_TO_HAND[::-1] and selection_back.ancestor == 0
    check_recovered(result_back, target_px, Y_HAND_TO_HAND[::-1])


def test_recorded_hand_to_hand_path_is_reused(ychest):
    """The resolved path locks into the document like a chain (SKETCH.md 4.1 C) and re-evaluates the same."""
    scene, camera = ychest
    target = target_pose(scene, Y_ANGLES)
    baseline, offset, _, target_px = hand_to_hand(scene, camera, target)
    operations = [{"id": "arms", "type": "pose", "baseline": baseline.points.tolist(),
                   "offset": offset.points.tolist(), "options": {"select": "joints"}}]
    document = SketchDocument.from_dict(document_dict(camera, scene.skeleton.path, operations))
    _, _, first, results = evaluate_document(document, scene)
    assert results[0].selection.split
    document.record_chains(results)
    locked = SketchDocument.from_dict(document.to_dict())
    _, _, again, results = evaluate_document(locked, scene)
    assert results[0].selection.mode == "explicit" and results[0].selection.ancestor == 0
    assert list(results[0].selection.joints) == Y_HAND_TO_HAND
    np.testing.assert_allclose(again.rotations, first.rotations, rtol=0.0, atol=1e-12)
    check_recovered(results[0].result, target_px, Y_HAND_TO_HAND)


def test_joints_mode_picks_the_hand_to_hand_path(ychest):
    scene, camera = ychest
    rest_px, _ = camera.project(scene.joint_world(scene.input_pose(TIME), TIME))
    across = Stroke(drawn(rest_px[Y_HAND_TO_HAND])).resampled()[0]
    assert list(select_chain_joints(rest_px, Y_PARENTS, across)) == Y_HAND_TO_HAND
    assert list(select_chain_joints(rest_px, Y_PARENTS, across[::-1])) == Y_HAND_TO_HAND[::-1]
    # Along one arm only (chest to hand), the monotone chain as before: root first, the stroke reversed.
    arm_only = Stroke(drawn(rest_px[[3, 2, 1, 0]])).resampled()[0]
    selection = select_chain(rest_px, Y_PARENTS, Y_NAMES, arm_only, select="joints")
    assert list(selection.joints) == [0, 1, 2, 3] and selection.reversed and not selection.split
    assert [list(c) for c in selection.sub_chains] == [[0, 1, 2, 3]]


def test_surface_bones_across_the_chest_form_a_split_path():
    """Mode A on synthetic hits (bone ids in stroke order): left forearm, upper arm and chest bone, then the
    right arm's; a single-sample flicker is removed by the majority filter."""
    from types import SimpleNamespace

    # Bones of the Y skeleton: proximal and distal joints (the hands' extension bones: distal -1).
    bone_joint = np.array([0, 1, 2, 3, 0, 4, 5, 6])
    bone_child = np.array([1, 2, 3, -1, 4, 5, 6, -1])

    def hits(sequence):
        count = len(sequence)
        return SimpleNamespace(
            hit=np.ones(count, bool), barycentric=np.tile([[0.8, 0.1]], (count, 1)).astype(np.float32),
            face_vertex_bone=np.repeat(np.array(sequence)[:, None], 3, axis=1).astype(np.int32),
            face_vertex=np.zeros((count, 3), np.int32))

    across = [2] * 10 + [1] * 10 + [0] * 6 + [4] * 6 + [5] * 4 + [1] + [5] * 5 + [6] * 10
    joints, runs, hit_fraction, reason = select_chain_surface(hits(across), bone_joint, bone_child, Y_PARENTS)
    assert reason is None and hit_fraction == 1.0
    assert runs == [2, 1, 0, 4, 5, 6]
    assert list(joints) == Y_HAND_TO_HAND
    # Only the two forearms under the stroke: the bones skipped are filled in by the path through the chest.
    joints, _, _, reason = select_chain_surface(hits([2] * 20 + [6] * 20), bone_joint, bone_child, Y_PARENTS)
    assert reason is None and list(joints) == Y_HAND_TO_HAND
    # The stroke's own direction sets the path's: right forearm first.
    joints, _, _, reason = select_chain_surface(hits([6] * 20 + [2] * 20), bone_joint, bone_child, Y_PARENTS)
    assert reason is None and list(joints) == Y_HAND_TO_HAND[::-1]


@pytest.mark.parametrize("solver", ["greedy", "lm"])
def test_hand_to_hand_with_stretch_and_move_root(ychest, solver):
    """On a split path, stretch lengthens the chest's bones too (each moves only its own arm), and
    move_root translates the chest (carrying both arms) at constant depth; the chest never turns."""
    scene, camera = ychest
    pose = scene.input_pose(TIME)
    target = target_pose(scene, Y_ANGLES)
    _, _, rest_px, target_px = hand_to_hand(scene, camera, target)

    def polyline(px):
        points = drawn(px[Y_HAND_TO_HAND])
        return Stroke(points, knots=points, knot_type="polyline")

    longer = target_px[0] + 1.25 * (target_px - target_px[0])  # scaled about the chest on screen
    options = PoseOptions(correspondence="absolute", solver=solver, stretch=StretchOptions(enabled=True))
    result = pose_from_strokes(scene, camera, polyline(rest_px), polyline(longer), time=TIME, select="joints",
                               options=options)
    assert result.metrics["joint_px_max"] < POSE_STRETCH_PX
    assert np.linalg.norm(result.joints_px - longer[Y_HAND_TO_HAND], axis=1).max() < POSE_JOINT_PX
    stretched = [k for k, j in enumerate(Y_HAND_TO_HAND) if j != 0]
    np.testing.assert_allclose(result.stretch[stretched], 1.25, rtol=POSE_STRETCH_RTOL, atol=0.0)
    np.testing.assert_array_equal(result.pose.scales, pose.scales)
    np.testing.assert_array_equal(result.pose.rotations[0], pose.rotations[0])

    shifted = target_px + np.array([30.0, 20.0])
    moved = pose_from_strokes(scene, camera, polyline(rest_px), polyline(shifted), time=TIME, select="joints",
                              options=PoseOptions(correspondence="absolute", solver=solver, move_root=True))
    assert np.linalg.norm(moved.joints_px - shifted[Y_HAND_TO_HAND], axis=1).max() < POSE_JOINT_PX
    assert moved.metrics["depth_change_max"] < 1e-9
    np.testing.assert_array_equal(moved.pose.rotations[0], pose.rotations[0])
