"""Seam relaxation (warpdeform.deform.seams, kernels/deform/seams.py): the kernels and the whole pass
against slow NumPy references (tests/reference_seams.py), its invariants (rest pose and still joints
untouched, continuity in time), its effect on issue 9's body family, and ``bake --seam-relax``."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from meshes import write_chain_stage
from pxr import Usd, UsdGeom
from reference_rig import quat_rotate
from reference_seams import edge_weight, relaxed_points, seam_divergence, zone_owner
from tolerances import EXACT, KERNEL_ATOL, KERNEL_RTOL

from warpdeform import bake
from warpdeform.binding import bind, mesh_edges
from warpdeform.cli import main
from warpdeform.deform import AttachmentDeformer, SeamRelaxation, make_deformer
from warpdeform.deform.seams import MIN_EDGE_FRACTION, TURN_RAMP, joint_turn_angles
from warpdeform.deform.seams import zone_owner as owner_of
from warpdeform.device import to_host, warp_mat44
from warpdeform.kernels.deform.seams import add_vertex_offsets_kernel, gather_seam_divergence_kernel
from warpdeform.quality import limb_motion, limb_pose, worst_edge_stretch
from warpdeform.rigs import random_body, rotation_matrix, translation_matrix
from warpdeform.usd import SkelStage

SPACING = 0.08
"""The family's grid in the tests (tests/test_binding_bodies.py): 2-5 k vertices a body."""
POSES = {
    "hip flexed 60": {"hipL": ([1.0, 0.0, 0.0], np.radians(-60.0))},
    "arm raised 60": {"shoulderL": ([0.0, 0.0, 1.0], np.radians(60.0))},
    "hip 50, arm 70": {"hipL": ([1.0, 0.0, 0.0], np.radians(-50.0)), "shoulderR": ([0.0, 0.0, 1.0], np.radians(-70.0))},
}
"""bench/binding_bodies.py's test poses."""


def _unit_quats(rng, count):
    q = rng.normal(size=(count, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_gather_kernel_matches_numpy():
    """Verify gather_seam_divergence_kernel sums w (L (R_i d + R_k d) / 2 - (p_i - p_k)) over each row's
    CSR entries, against a float64 loop, with a transform that rotates, scales and translates (the
    translation must not enter: edges are vectors)."""
    rng = np.random.default_rng(3)
    n, rows = 120, 40
    rest, points = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    quats = _unit_quats(rng, n)
    row_vertex = rng.choice(n, size=rows, replace=False)
    counts = rng.integers(0, 6, size=rows)  # rows without entries included
    other = rng.integers(0, n, size=int(counts.sum()))
    weight = rng.uniform(0.1, 3.0, size=len(other))
    start = np.r_[0, np.cumsum(counts)]
    to_mesh = rotation_matrix([1, 2, 3], 0.7) @ np.diag([1.5, 1.5, 1.5, 1.0]) @ translation_matrix([1, -2, 0.5])

    def put(values, dtype):
        return wp.array(np.asarray(values), dtype=dtype, device="cpu")

    out = wp.zeros(rows, dtype=wp.vec3, device="cpu")
    wp.launch(gather_seam_divergence_kernel, dim=rows,
              inputs=[0, put(row_vertex.astype(np.int32), wp.int32), put(start.astype(np.int32), wp.int32),
                      put(other.astype(np.int32), wp.int32), put(weight.astype(np.float32), float),
                      put(rest.astype(np.float32), wp.vec3), put(quats.astype(np.float32), wp.quat),
                      put(points.astype(np.float32), wp.vec3), warp_mat44(to_mesh)],
              outputs=[out], device="cpu")
    expected = np.zeros((rows, 3))
    for r, i in enumerate(row_vertex):
        for e in range(start[r], start[r + 1]):
            k = other[e]
            d = rest[i] - rest[k]
            target = 0.5 * (quat_rotate(quats[i], d) + quat_rotate(quats[k], d)) @ to_mesh[:3, :3]
            expected[r] += weight[e] * (target - (points[i] - points[k]))
    np.testing.assert_allclose(out.numpy(), expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    assert np.all(out.numpy()[counts == 0] == 0.0)


def test_add_offsets_kernel_matches_numpy():
    """Verify add_vertex_offsets_kernel adds each listed vertex's offset and leaves the others' bits."""
    rng = np.random.default_rng(4)
    points = rng.normal(size=(90, 3)).astype(np.float32)
    ids = rng.choice(90, size=31, replace=False).astype(np.int32)
    offsets = rng.normal(size=(31, 3)).astype(np.float32)
    out = wp.array(points, dtype=wp.vec3, device="cpu")
    wp.launch(add_vertex_offsets_kernel, dim=31,
              inputs=[0, wp.array(ids, dtype=wp.int32, device="cpu"), wp.array(offsets, dtype=wp.vec3, device="cpu")],
              outputs=[out], device="cpu")
    expected = points.astype(np.float64)
    expected[ids] += offsets
    np.testing.assert_allclose(out.numpy(), expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    untouched = np.setdiff1d(np.arange(90), ids)
    np.testing.assert_array_equal(out.numpy()[untouched], points[untouched])


@pytest.fixture(scope="module")
def family():
    """Twelve bodies of issue 9's family at the tests' grid, bound with the default mode."""
    bodies = []
    for seed in range(12):
        rig = random_body(seed, SPACING)
        skeleton = rig.skeleton()
        binding = bind(rig.points, rig.triangles, skeleton, driving_joints=rig.driving_joints("bone"), device="cpu")
        bodies.append((rig, skeleton, binding))
    return bodies


def _pose(rig, skeleton, name):
    return limb_pose(skeleton, {rig.joint(leaf): turn for leaf, turn in POSES[name].items()})


@pytest.mark.parametrize("seed", [0, 4])
def test_zone_owner_matches_a_per_vertex_loop(family, seed):
    """Verify zone_owner against a loop over vertices with the deformer's clamped zone fractions."""
    _rig, skeleton, binding = family[seed]
    influence = AttachmentDeformer(skeleton, binding, device="cpu").joint_influence
    bones = binding.bones
    expected = zone_owner(binding.vertex_bone, binding.vertex_t.astype(np.float64), bones.bone_joint, bones.bone_child,
                          bones.bone_length, skeleton.joint_parent, influence)
    got = owner_of(binding, skeleton, influence)
    np.testing.assert_array_equal(got, expected)
    assert (got >= 0).sum() > 0.1 * len(got)  # the zones hold a real share of the body


def test_turn_angles_measure_the_joint_rotation(family):
    """Verify joint_turn_angles gives each posed joint's angle relative to its parent (0 elsewhere), with
    the joint's children carried along and with a uniform scale on the turned joint."""
    rig, skeleton, _ = family[0]
    pose = _pose(rig, skeleton, "hip 50, arm 70")
    angle = joint_turn_angles(skeleton, pose)
    hip, shoulder = rig.joint("hipL"), rig.joint("shoulderR")
    np.testing.assert_allclose(angle[[hip, shoulder]], np.radians([50.0, 70.0]), rtol=EXACT, atol=1e-9)
    others = np.setdiff1d(np.arange(skeleton.joint_count), [hip, shoulder])
    np.testing.assert_allclose(angle[others], 0.0, rtol=EXACT, atol=1e-7)
    scaled = pose.copy()
    scaled[hip, :3, :3] *= 1.3
    np.testing.assert_allclose(joint_turn_angles(skeleton, scaled)[hip], np.radians(50.0), rtol=EXACT, atol=1e-7)


@pytest.mark.parametrize("seed,pose_name", [(0, "hip flexed 60"), (4, "hip 50, arm 70")])
def test_relaxation_matches_the_dense_reference(family, seed, pose_name, device):
    """Verify a whole relaxation (frames, divergence, solve, add) against the float64 reference: zone
    owners by loop, divergence by loop over edges with the shares of SeamRelaxation.entry_weights'
    rule, dense solve; in a moved, scaled mesh frame. Tolerance KERNEL_ATOL on unit-height bodies (the
    float32 divergence is the error: 3e-7 measured). On every test device (the solve stays on the host)."""
    rig, skeleton, binding = family[seed]
    deformer = AttachmentDeformer(skeleton, binding, device=device)
    relax = SeamRelaxation(deformer, rig.triangles)
    pose = _pose(rig, skeleton, pose_name)
    to_mesh = rotation_matrix([0, 1, 0], 0.4) @ np.diag([2.0, 2.0, 2.0, 1.0]) @ translation_matrix([1.0, 0.0, -3.0])
    deformer.deform(pose, to_mesh)
    posed = deformer.download().astype(np.float64)
    rotation = to_host(deformer.vertex_rotations()).astype(np.float64)
    relax.apply(deformer.points, pose, to_mesh)
    got = deformer.download().astype(np.float64)

    bones = binding.bones
    owner = zone_owner(binding.vertex_bone, binding.vertex_t.astype(np.float64), bones.bone_joint, bones.bone_child,
                       bones.bone_length, skeleton.joint_parent, deformer.joint_influence)
    angle = joint_turn_angles(skeleton, pose)

    def share(i, k):
        own, other = owner[i], owner[k]
        ramp = min(angle[own] / TURN_RAMP, 1.0)
        if other < 0 or other == own:
            return ramp
        total = angle[own] + angle[other]
        return ramp * (angle[own] / total if total > 0 else 1.0)

    edges = mesh_edges(rig.triangles)
    rest = binding.rest_points()
    weight = edge_weight(edges, rest, MIN_EDGE_FRACTION)
    divergence = seam_divergence(edges, binding.vertex_bone, owner, rest, rotation, posed, to_mesh[:3, :3], share, weight)
    expected = relaxed_points(edges, owner, posed, divergence, weight)
    assert np.abs(expected - posed).max() > 0.05  # the pose gives the relaxation something to do
    np.testing.assert_allclose(got, expected, rtol=EXACT, atol=KERNEL_ATOL)


def test_rest_pose_and_still_joints_are_untouched(family):
    """Verify the relaxation leaves the bind pose bit for bit, and in a hip flexion every vertex outside
    the turning hip's zone (the held zones of still joints included)."""
    rig, skeleton, binding = family[1]
    deformer = AttachmentDeformer(skeleton, binding, device="cpu")
    relax = SeamRelaxation(deformer, rig.triangles)
    rest_pose = np.asarray(skeleton.joint_bind, np.float64)
    before = deformer.deform(rest_pose).numpy().copy()
    relax.apply(deformer.points, rest_pose)
    np.testing.assert_array_equal(deformer.download(), before)

    pose = _pose(rig, skeleton, "hip flexed 60")
    before = deformer.deform(pose).numpy().copy()
    relax.apply(deformer.points, pose)
    after = deformer.download()
    hip_zone = relax.vertex_owner == rig.joint("hipL")
    np.testing.assert_array_equal(after[~hip_zone], before[~hip_zone])
    assert np.abs(after[hip_zone] - before[hip_zone]).max() > 0.05


def test_relaxation_is_continuous_in_time(family):
    """Verify a hip flexing from 0 to 40 degrees in 0.5-degree steps never jumps: the relaxed points move
    at most 3x as far per step as the deformation alone does (a switch of the free set at a threshold,
    or at the first degree, would jump by a whole correction, 0.1-0.3 units here), and the correction
    is zero at 0 degrees."""
    rig, skeleton, binding = family[0]
    deformer = AttachmentDeformer(skeleton, binding, device="cpu")
    relax = SeamRelaxation(deformer, rig.triangles)
    plain, relaxed = [], []
    for degrees in np.arange(0.0, 40.25, 0.5):
        pose = limb_pose(skeleton, {rig.joint("hipL"): ([1.0, 0.0, 0.0], np.radians(-degrees))})
        plain.append(deformer.deform(pose).numpy().copy())
        relax.apply(deformer.points, pose)
        relaxed.append(deformer.download().copy())
    plain, relaxed = np.array(plain, np.float64), np.array(relaxed, np.float64)
    np.testing.assert_array_equal(relaxed[0], plain[0])
    step_plain = np.linalg.norm(np.diff(plain, axis=0), axis=2).max()
    step_relaxed = np.linalg.norm(np.diff(relaxed, axis=0), axis=2).max()
    assert np.abs(relaxed[-1] - plain[-1]).max() > 0.1
    assert step_relaxed <= 3.0 * step_plain, (step_relaxed, step_plain)


def test_family_keeps_the_criteria_and_lowers_the_stretch(family):
    """Verify on 12 bodies x 3 poses (issue 9's metrics, limb_motion): the relaxation moves no vertex the
    criteria count that the default did not (other limbs moving, moved limb left behind), raises no more
    than one pose's worst edge stretch, by at most 5 %, and lowers the median of the 36 worst stretches
    (measured 2026-12-24 on the CPU: 13.75x -> 9.24x; 27 of 36 poses more than 5 % lower; bounds 0.70x
    and 24 poses). Least squares does not bound the maximum: none rose until issue 9's eighth session,
    whose repair tie-break gives one body's arm raise a relaxed worst edge of 15.61x where the plain
    deformation has 15.11x (+3.3 %)."""
    before, after = [], []
    for rig, skeleton, binding in family:
        deformer = AttachmentDeformer(skeleton, binding, device="cpu")
        relax = SeamRelaxation(deformer, rig.triangles)
        for name in POSES:
            pose = _pose(rig, skeleton, name)
            plain = limb_motion(rig, binding, pose)
            deformer.deform(pose)
            relax.apply(deformer.points, pose)
            relaxed = limb_motion(rig, binding, pose, posed=deformer.download())
            assert relaxed.other_moved_count <= plain.other_moved_count, (rig.name, name)
            assert relaxed.left_behind_count <= plain.left_behind_count, (rig.name, name)
            before.append(plain.worst_stretch)
            after.append(relaxed.worst_stretch)
    before, after = np.array(before), np.array(after)
    raised = after > before * (1.0 + 1e-6)
    assert raised.sum() <= 1, after / before
    assert (after <= 1.05 * before).all(), after / before
    lower = int((after < 0.95 * before).sum())
    assert np.median(after) <= 0.70 * np.median(before), (np.median(before), np.median(after))
    assert lower >= 24, lower


def test_bake_with_seam_relax_equals_the_relaxed_deformer(tmp_path):
    """Verify ``bake --seam-relax`` writes, at every time code, the attachment deformation relaxed by
    SeamRelaxation (bit for bit, in the mesh's own moved frame), differs from the plain bake where the
    elbow bends, and records the option in the report and the layer."""
    mesh_xform = rotation_matrix([0, 0, 1], 0.3) @ translation_matrix([0.5, 1.0, -2.0])
    times = (1.0, 2.0, 3.0, 4.0)
    source = write_chain_stage(tmp_path / "chain.usda", times=times, bend=1.3, mesh_xform=mesh_xform)
    relaxed_path, plain_path = str(tmp_path / "relaxed.usda"), str(tmp_path / "plain.usda")
    report = bake(source, relaxed_path, method="attach", device="cpu", seam_relax=True)
    bake(source, plain_path, method="attach", device="cpu")
    assert report.settings["seam_relax"] is True
    stage = SkelStage(source)
    skeleton, mesh = stage.rigs[0].skeleton, stage.rigs[0].meshes[0]
    deformer = make_deformer("attach", skeleton, mesh, device="cpu")
    relax = SeamRelaxation(deformer, mesh.triangles())
    assert relax.active
    baked, plain = Usd.Stage.Open(relaxed_path), Usd.Stage.Open(plain_path)
    assert baked.GetRootLayer().customLayerData["warpdeform"]["settings"]["seam_relax"] is True
    differs = 0.0
    for t in times:
        pose, to_mesh = stage.joint_transforms(0, t), stage.skel_to_mesh(0, 0, t)
        deformer.deform(pose, to_mesh)
        relax.apply(deformer.points, pose, to_mesh)
        got = np.array(UsdGeom.Mesh(baked.GetPrimAtPath(mesh.path)).GetPointsAttr().Get(t), np.float32)
        np.testing.assert_array_equal(got, deformer.download())
        flat = np.array(UsdGeom.Mesh(plain.GetPrimAtPath(mesh.path)).GetPointsAttr().Get(t), np.float32)
        differs = max(differs, float(np.abs(got - flat).max()))
    assert differs > 1e-3


def test_seam_relax_with_weights_is_refused(tmp_path, capsys):
    """Verify ``bake --seam-relax --method lbs`` exits 2 with one line naming the option, writing nothing."""
    source = write_chain_stage(tmp_path / "chain.usda")
    output = tmp_path / "out.usda"
    assert main(["bake", source, "-o", str(output), "--method", "lbs", "--seam-relax", "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seam-relax" in err[0], err
    assert not output.exists()


def test_relaxed_bake_in_clips_equals_the_single_layer(tmp_path):
    """Verify a seam-relaxed bake of a two-rig stage written as value clips of 2 samples composes to the
    single-layer bake bit for bit (every mesh relaxed, each alone and a frame at a time), and that the
    relaxation changed both rigs' points."""
    from meshes import write_two_rig_stage
    from test_bake_clips import assert_same_composed_values

    source = write_two_rig_stage(tmp_path / "two.usda")
    single, clips, plain = (str(tmp_path / name) for name in ("single.usdc", "clips.usdc", "plain.usdc"))
    report = bake(source, single, device="cpu", seam_relax=True)
    bake(source, clips, device="cpu", seam_relax=True, clip_frames=2)
    bake(source, plain, device="cpu")
    assert assert_same_composed_values(single, clips) > 0
    relaxed_stage, plain_stage = Usd.Stage.Open(single), Usd.Stage.Open(plain)
    for mesh in report.meshes:
        attribute = relaxed_stage.GetAttributeAtPath(f"{mesh['path']}.points")
        other = plain_stage.GetAttributeAtPath(f"{mesh['path']}.points")
        gap = max(np.abs(np.asarray(attribute.Get(t)) - np.asarray(other.Get(t))).max() for t in attribute.GetTimeSamples())
        assert gap > 1e-4, mesh["path"]


ASSET_STRETCH_RATIO = {"CesiumMan.usdz": 0.42, "RiggedFigure.usdz": 0.65, "RiggedSimple.usdz": 1.0}
"""Bounds on relaxed / plain worst edge stretch over each asset's animation (measured 2026-12-24,
bench/bench_seams.py: CesiumMan 8.32x -> 2.31x, RiggedFigure 2.05x -> 1.15x, RiggedSimple 1.034x ->
1.025x). Since issue 9's eighth session (no twist spread along a side branch, the repair's score
tie-break) CesiumMan's plain deformation peaks at 5.62x, relaxed still 2.31x (ratio 0.41)."""


def test_shared_assets_relax_without_popping(shared_asset):
    """Verify on each shared asset's whole animation (artists' rigs, not built for this method): the
    relaxed deformation's worst edge stretch is at most ASSET_STRETCH_RATIO of the plain one's, and its
    largest frame-to-frame vertex step is no larger than the plain deformation's (within 2 %): the
    correction switches on and off with the joints' turning without jumps."""
    import os

    source = SkelStage(shared_asset)
    stage = source.stage
    rig, mesh = source.rigs[0], source.rigs[0].meshes[0]
    deformer = make_deformer("attach", rig.skeleton, mesh, device="cpu")
    relax = SeamRelaxation(deformer, mesh.triangles())
    edges = mesh_edges(mesh.triangles())
    rest = mesh.points.astype(np.float64)
    worst, step, previous = np.zeros(2), np.zeros(2), None
    for t in np.arange(stage.GetStartTimeCode(), stage.GetEndTimeCode() + 0.5, 1.0):
        pose, to_mesh = source.joint_transforms(0, t), source.skel_to_mesh(0, 0, t)
        plain = deformer.deform(pose, to_mesh).numpy().astype(np.float64)
        relax.apply(deformer.points, pose, to_mesh)
        relaxed = deformer.download().astype(np.float64)
        scale = float(np.cbrt(abs(np.linalg.det(to_mesh[:3, :3]))))
        for k, points in enumerate((plain, relaxed)):
            worst[k] = max(worst[k], worst_edge_stretch(rest, points, edges, scale=scale, min_fraction=1e-9))
            if previous is not None:
                step[k] = max(step[k], float(np.linalg.norm(points - previous[k], axis=1).max()))
        previous = (plain, relaxed)
    name = os.path.basename(shared_asset)
    assert worst[1] <= ASSET_STRETCH_RATIO[name] * worst[0] + 1e-6, (name, worst)
    assert step[1] <= 1.02 * step[0], (name, step)


def test_degenerate_and_odd_meshes(family):
    """Verify the relaxation on inputs nobody models on purpose: a zero-length seam edge (a duplicated
    vertex on another bone joined by a degenerate face) gives finite points and no larger worst stretch
    on the other edges; a mesh without faces, or one whose every vertex hangs from one bone, has nothing
    to relax (``active`` False, the points untouched); triangles naming a missing vertex and a group
    deformer are refused."""
    from dataclasses import replace

    rig, skeleton, binding = family[2]
    edges = mesh_edges(rig.triangles)
    seam = edges[binding.vertex_bone[edges[:, 0]] != binding.vertex_bone[edges[:, 1]]]
    i, k = (int(v) for v in seam[len(seam) // 2])
    n = len(rig.points)
    # The duplicate of i sits on i but hangs from k's bone, joined to both by one degenerate face.
    bone = int(binding.vertex_bone[k])
    head, tail = binding.bones.bone_head[bone], binding.bones.bone_tail[bone]
    t = float(np.clip((rig.points[i] - head) @ (tail - head) / ((tail - head) @ (tail - head)), 0.0, 1.0))
    duplicated = replace(binding, vertex_bone=np.r_[binding.vertex_bone, bone].astype(binding.vertex_bone.dtype),
                         vertex_t=np.r_[binding.vertex_t, t].astype(binding.vertex_t.dtype),
                         vertex_offset=np.r_[binding.vertex_offset, [rig.points[i] - (head + t * (tail - head))]])
    triangles = np.r_[np.asarray(rig.triangles), [[i, n, k]]]
    deformer = AttachmentDeformer(skeleton, duplicated, device="cpu")
    relax = SeamRelaxation(deformer, triangles)
    pose = _pose(rig, skeleton, "hip 50, arm 70")
    plain = deformer.deform(pose).numpy().astype(np.float64)
    relax.apply(deformer.points, pose)
    relaxed = deformer.download().astype(np.float64)
    assert np.all(np.isfinite(relaxed))
    rest = duplicated.rest_points()
    assert worst_edge_stretch(rest, relaxed, edges) <= worst_edge_stretch(rest, plain, edges) * (1.0 + 1e-6)

    faceless = SeamRelaxation(AttachmentDeformer(skeleton, binding, device="cpu"), np.zeros((0, 3), np.int64))
    assert not faceless.active
    one_bone = replace(binding, vertex_bone=np.zeros_like(binding.vertex_bone))
    single = AttachmentDeformer(skeleton, one_bone, device="cpu")
    before = single.deform(pose).numpy().copy()
    alone = SeamRelaxation(single, rig.triangles)
    assert not alone.active
    alone.apply(single.points, pose)
    np.testing.assert_array_equal(single.download(), before)
    with pytest.raises(ValueError, match="name vertex"):
        SeamRelaxation(AttachmentDeformer(skeleton, binding, device="cpu"), np.array([[0, 1, n + 5]]))
    group = AttachmentDeformer([skeleton, skeleton], [binding, binding], device="cpu")
    with pytest.raises(TypeError, match="one-mesh attachment deformer"):
        SeamRelaxation(group, rig.triangles)
