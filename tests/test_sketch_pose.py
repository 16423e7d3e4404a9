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
from warpdeform.sketch.camera import SketchCamera
from warpdeform.sketch.chain import select_chain_joints, tree_path
from warpdeform.sketch.document import (
    SketchDocument,
    SketchScene,
    evaluate_document,
    pose_from_strokes,
    solve_operation,
)
from warpdeform.sketch.pose import JointPose, PoseOptions, StretchOptions, quat_to_matrix
from warpdeform.sketch.strokes import Operation, Stroke

TIME = 1.0
ARM_ANGLES = {"shoulder": 25.0, "shoulder/elbow": -50.0}
CHAIN_ANGLES = [15.0, -20.0, 25.0, -10.0, 30.0, -15.0]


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
