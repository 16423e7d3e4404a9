"""Surface edit layers (SKETCH.md 6.6): the vertex frames of each deformer, the apply kernel against NumPy,
the USD form, and bakes that carry an edit through an animation in the limb's frame."""

import numpy as np
import pytest
import warp as wp
from meshes import chain_mesh, chain_skeleton, random_pose, write_chain_stage
from pxr import Sdf, Usd, UsdGeom
from tolerances import (
    EDIT_BAKE_ATOL,
    EDIT_FRAME_ATOL,
    EDIT_SKIN_FRAME_ATOL,
    EXACT,
    KERNEL_ATOL,
    KERNEL_RTOL,
)

from warpdeform import bake
from warpdeform.deform import make_deformer
from warpdeform.errors import InputError
from warpdeform.kernels.deform.edits import apply_surface_edits_kernel
from warpdeform.rigs import rotation_matrix, translation_matrix
from warpdeform.sketch.edits import SurfaceEditLayer, SurfaceEdits, to_local, vertex_rotations
from warpdeform.types import AttachmentSettings
from warpdeform.usd import SkelStage, read_surface_edits, write_surface_edits
from warpdeform.usd.edits import edit_attributes


def _matrices(quats):
    """(k, 3, 3) column-vector rotations of (k, 4) xyzw quaternions (scipy's convention)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(quats, np.float64)).as_matrix()


def _chain():
    skeleton = chain_skeleton([[0, 0, 0], [2, 0, 0], [4, 0, 0]])
    return skeleton, chain_mesh(skeleton)


@pytest.mark.parametrize("smoothing,split_twist,profile", [
    ("s2", True, "linear"), ("s2", False, "smoothstep"), ("s1", False, "linear"), ("none", True, "linear"),
    ("none", False, "linear"),
])
def test_attachment_frame_reproduces_the_kernels_rotation(smoothing, split_twist, profile):
    """Verify a' + R s, with R from AttachmentDeformer.vertex_rotations, is the attachment kernel's own
    output when nothing moves the point after the rotation (length adjustment, crease and clamp off), and
    that computing the frames leaves the deformer's output bit-identical."""
    skeleton, mesh = _chain()
    settings = AttachmentSettings(smoothing=smoothing, split_twist=split_twist, profile=profile, length_adjust=False,
                                  crease_width=0.0, concave_clamp=False)
    deformer = make_deformer("attach", skeleton, mesh, settings=settings, device="cpu")
    untouched = make_deformer("attach", skeleton, mesh, settings=settings, device="cpu")
    rng = np.random.default_rng(3)
    for _ in range(3):
        pose = random_pose(skeleton, rng, stretch=True)
        posed = deformer.deform(pose).numpy().copy()
        rotation = _matrices(deformer.vertex_rotations().numpy())
        bones = deformer._vertex_inputs[1]
        binding = deformer.binding
        head, tail = bones.bone_head.numpy()[binding.vertex_bone], bones.bone_tail.numpy()[binding.vertex_bone]
        attach = head + binding.vertex_t[:, None] * (tail - head)
        rebuilt = attach + np.einsum("kij,kj->ki", rotation, binding.vertex_offset)
        np.testing.assert_allclose(posed, rebuilt, rtol=EXACT, atol=EDIT_FRAME_ATOL)
        np.testing.assert_array_equal(deformer.deform(pose).numpy(), posed)
        np.testing.assert_array_equal(untouched.deform(pose).numpy(), posed)


def test_apply_kernel_matches_numpy():
    """Verify apply_surface_edits_kernel adds w L (R delta) to the listed points only, against float64
    NumPy, with a skeleton -> mesh transform that rotates, scales and translates."""
    rng = np.random.default_rng(5)
    n, k = 200, 37
    points = rng.normal(size=(n, 3)).astype(np.float32)
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    ids = rng.choice(n, size=k, replace=False).astype(np.int32)
    offsets = rng.normal(scale=0.2, size=(k, 3)).astype(np.float32)
    to_mesh = rotation_matrix([1, 2, 3], 0.7) @ np.diag([1.5, 1.5, 1.5, 1.0]) @ translation_matrix([1, -2, 0.5])
    weight = 0.625
    out = wp.array(points, dtype=wp.vec3, device="cpu")
    from warpdeform.device import warp_mat44

    wp.launch(apply_surface_edits_kernel, dim=k,
              inputs=[0, wp.array(ids, dtype=wp.int32, device="cpu"), wp.array(offsets, dtype=wp.vec3, device="cpu"), weight,
                      wp.array(quats.astype(np.float32), dtype=wp.quat, device="cpu"), warp_mat44(to_mesh)],
              outputs=[out], device="cpu")
    expected = points.astype(np.float64)
    turned = np.einsum("kij,kj->ki", _matrices(quats[ids]), offsets)
    expected[ids] += weight * turned @ to_mesh[:3, :3]
    result = out.numpy()
    np.testing.assert_allclose(result, expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    outside = np.setdiff1d(np.arange(n), ids)
    np.testing.assert_array_equal(result[outside], points[outside])


def _weighted_reference(skeleton, mesh, pose, method):
    """Float64 NumPy frames of the weight-based deformers: the normalised, pivot-aligned weighted blend of
    the joints' polar rotations (lbs, through an SVD per joint) and of the joints' real parts (dqs, rigid
    joints only)."""
    from scipy.spatial.transform import Rotation

    skinning = np.einsum("jab,jbc->jac", skeleton.joint_bind_inverse, pose)
    linear = np.swapaxes(skinning[:, :3, :3], 1, 2)  # column-vector 3x3 per joint
    frames = []
    for i in range(mesh.point_count):
        joints, weights = mesh.joint_indices[i], mesh.joint_weights[i].astype(np.float64)
        if method == "lbs":
            polar = []
            for matrix in linear[joints]:
                u, _, vt = np.linalg.svd(matrix)
                polar.append(u @ vt)
            real = Rotation.from_matrix(np.stack(polar)).as_quat()
            pivot = real[np.argmax(weights)]
            signs = np.where(real @ pivot < 0, -1.0, 1.0)
            blend = (weights * signs) @ real
            frames.append(Rotation.from_quat(blend / np.linalg.norm(blend)).as_matrix())
        else:
            real = Rotation.from_matrix(linear[joints] / np.linalg.norm(linear[joints][:, :, 0], axis=1)[:, None, None]).as_quat()
            pivot = real[np.argmax(weights)]
            signs = np.where(real @ pivot < 0, -1.0, 1.0)
            blend = (weights * signs) @ real
            frames.append(Rotation.from_quat(blend / np.linalg.norm(blend)).as_matrix())
    return np.stack(frames)


@pytest.mark.parametrize("method,stretch", [("lbs", True), ("dqs", False)])
def test_weighted_frames_match_numpy(method, stretch):
    """Verify the LBS frame (blend of the joints' polar rotations, here with stretched bones and a scaled
    elbow joint) and the DQS frame (normalised blended real part) against float64 NumPy/SciPy on random
    poses."""
    skeleton, mesh = _chain()
    deformer = make_deformer(method, skeleton, mesh, device="cpu")
    rng = np.random.default_rng(11)
    for _ in range(2):
        pose = random_pose(skeleton, rng, stretch=stretch)
        if stretch:
            pose[1] = np.diag([1.3, 0.8, 1.1, 1.0]) @ pose[1]
        deformer.deform(pose)
        frames = _matrices(vertex_rotations(deformer).numpy())
        expected = _weighted_reference(skeleton, mesh, pose, method)
        np.testing.assert_allclose(frames, expected, rtol=EXACT, atol=EDIT_SKIN_FRAME_ATOL)


@pytest.mark.parametrize("overlap", [False, True])
@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_weighted_apply_kernels_match_numpy(method, overlap):
    """Verify make_weighted_frame_kernels' apply kernel for lbs and dqs (the frame blended inside the
    apply, through SurfaceEdits) and, for overlapping edits, the frame pass then apply_surface_edits_kernel,
    add w L (R delta) with R the float64 NumPy frame, and touch nothing else."""
    skeleton, mesh = _chain()
    deformer = make_deformer(method, skeleton, mesh, device="cpu")
    rng = np.random.default_rng(9)
    pose = random_pose(skeleton, rng)
    to_mesh = rotation_matrix([1, 2, 3], 0.7) @ np.diag([1.5, 1.5, 1.5, 1.0]) @ translation_matrix([1, -2, 0.5])
    ids = np.sort(rng.choice(mesh.point_count, size=40, replace=False)).astype(np.int32)
    offsets = rng.normal(scale=0.2, size=(len(ids), 3)).astype(np.float32)
    plain = deformer.deform(pose, to_mesh).numpy().copy()
    layers = [SurfaceEditLayer("bump", ids, offsets, weight=0.625)]
    if overlap:
        layers.append(SurfaceEditLayer("again", ids, -2.0 * offsets, weight=0.25))
    edits = SurfaceEdits(deformer, layers)
    assert edits.fused == (not overlap)
    edited = edits.apply(deformer.points, to_mesh).numpy()
    frames = _weighted_reference(skeleton, mesh, pose, method)[ids]
    expected = plain.astype(np.float64)
    total = 0.625 - (0.5 if overlap else 0.0)
    expected[ids] += total * np.einsum("kij,kj->ki", frames, offsets) @ to_mesh[:3, :3]
    np.testing.assert_allclose(edited, expected, rtol=EXACT, atol=EDIT_FRAME_ATOL)
    outside = np.setdiff1d(np.arange(mesh.point_count), ids)
    np.testing.assert_array_equal(edited[outside], plain[outside])


@pytest.mark.parametrize("method", ["attach", "lbs", "dqs"])
def test_to_local_then_apply_restores_the_displacement(method):
    """Verify an offset made by to_local at a pose, applied at that pose with weight 1 through a
    skeleton -> mesh transform, moves exactly the ROI by the displacement, and leaves the rest bit-identical."""
    skeleton, mesh = _chain()
    deformer = make_deformer(method, skeleton, mesh, device="cpu")
    rng = np.random.default_rng(2)
    pose = random_pose(skeleton, rng)
    to_mesh = rotation_matrix([0, 1, 1], -0.4) @ np.diag([2.0, 2.0, 2.0, 1.0]) @ translation_matrix([3, 0, 1])
    roi = np.flatnonzero(np.abs(mesh.points[:, 0] - 2.0) < 0.6).astype(np.int32)
    displacement = rng.normal(scale=0.1, size=(len(roi), 3))
    offsets = to_local(deformer, pose, roi, displacement, skel_to_mesh=to_mesh)
    plain = deformer.deform(pose, to_mesh).numpy().copy()
    edits = SurfaceEdits(deformer, [SurfaceEditLayer("bump", roi, offsets)])
    edited = edits.apply(deformer.points, to_mesh).numpy()
    expected = plain.astype(np.float64)
    expected[roi] += displacement
    np.testing.assert_allclose(edited, expected, rtol=EXACT, atol=EDIT_FRAME_ATOL)
    outside = np.setdiff1d(np.arange(mesh.point_count), roi)
    np.testing.assert_array_equal(edited[outside], plain[outside])


def _sample_edits():
    rng = np.random.default_rng(7)
    return [
        SurfaceEditLayer("bump", np.array([3, 10, 11], np.int32), rng.normal(size=(3, 3)), weight=0.5),
        SurfaceEditLayer("corrective", np.array([0, 1], np.int32), rng.normal(size=(2, 3)),
                         weight_samples=((1.0, 0.0), (3.0, 1.0))),
    ]


@pytest.mark.parametrize("extension", [".usda", ".usdc"])
def test_edits_round_trip_through_usd(tmp_path, extension):
    """Verify written edits read back equal (ids, float32 offsets, constant and time-sampled weights, order),
    with the documented attribute names, types and constant interpolation."""
    path = str(tmp_path / f"edits{extension}")
    layer = Sdf.Layer.CreateNew(path)
    stage_prim = Sdf.CreatePrimInLayer(layer, Sdf.Path("/Mesh"))
    stage_prim.specifier = Sdf.SpecifierDef
    stage_prim.typeName = "Mesh"
    edits = _sample_edits()
    write_surface_edits(layer, "/Mesh", edits)
    layer.Save()
    del layer, stage_prim  # read back from the file, not the layer still in memory
    assert Sdf.Layer.Find(path) is None
    stage = Usd.Stage.Open(path)
    prim = stage.GetPrimAtPath("/Mesh")
    read = read_surface_edits(prim, 20, "test")
    assert [e.name for e in read] == ["bump", "corrective"]
    for original, back in zip(edits, read, strict=True):
        np.testing.assert_array_equal(back.vertices, original.vertices)
        np.testing.assert_array_equal(back.offsets, original.offsets)
        assert back.weight == original.weight
        assert back.weight_samples == original.weight_samples
    assert read[1].weight_at(2.0) == 0.5 and read[1].weight_at(0.0) == 0.0 and read[1].weight_at(9.0) == 1.0
    names = edit_attributes("bump")
    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar(names["offsets"].removeprefix("primvars:"))
    assert primvar.GetInterpolation() == UsdGeom.Tokens.constant
    assert prim.GetAttribute(names["offsets"]).GetTypeName() == Sdf.ValueTypeNames.Vector3fArray
    assert prim.GetAttribute(names["vertices"]).GetTypeName() == Sdf.ValueTypeNames.IntArray
    assert prim.GetAttribute(names["weight"]).GetTypeName() == Sdf.ValueTypeNames.Float


@pytest.mark.parametrize("change,message", [
    (lambda p: p.GetAttribute(edit_attributes("bump")["offsets"]).Set([(0, 0, 0)]), "offsets has 1 values for the 3"),
    (lambda p: (p.RemoveProperty(edit_attributes("bump")["vertices"]),
                p.CreateAttribute(edit_attributes("bump")["vertices"], Sdf.ValueTypeNames.FloatArray).Set([1.0, 2.0, 3.0])),
     "vertices is float[], not int[]"),
    (lambda p: p.GetAttribute(edit_attributes("bump")["vertices"]).Set([3, 10, 99]), "outside the mesh's 20 points"),
    (lambda p: p.GetAttribute(edit_attributes("bump")["vertices"]).Set([3, 3, 4]), "more than once"),
    (lambda p: p.GetAttribute("warpdeform:edits").Set(["bump", "bump"]), "lists an edit more than once"),
    (lambda p: p.GetAttribute("warpdeform:edits").Set(["bump", "missing"]), "lacks primvars:warpdeform:edit:missing"),
    (lambda p: p.GetAttribute(edit_attributes("bump")["weight"]).Set(float("nan")), "weight is NaN"),
])
def test_bad_stored_edits_are_one_line_errors(change, message):
    """Verify each malformed stored edit raises one InputError line naming the prim and the attribute."""
    stage = Usd.Stage.CreateInMemory()
    stage.DefinePrim("/Mesh", "Mesh")
    write_surface_edits(stage.GetRootLayer(), "/Mesh", _sample_edits())
    prim = stage.GetPrimAtPath("/Mesh")
    change(prim)
    with pytest.raises(InputError, match=message) as error:
        read_surface_edits(prim, 20, "shot.usda: mesh /Mesh")
    assert str(error.value).startswith("shot.usda: mesh /Mesh: ") and "\n" not in str(error.value)


TIMES = (1.0, 2.0, 3.0, 4.0, 5.0)
EDIT_TIME = 3.0


@pytest.fixture(scope="module")
def chain_stage(tmp_path_factory):
    """A chain whose elbow bends over five frames, authored in a rotated, moved mesh frame."""
    folder = tmp_path_factory.mktemp("edits")
    mesh_xform = rotation_matrix([0, 0, 1], 0.3) @ translation_matrix([0.5, 1.0, -2.0])
    return folder, write_chain_stage(folder / "chain.usda", times=TIMES, bend=1.2, mesh_xform=mesh_xform)


def _edited_stage(folder, source, method, weight_samples=()):
    """A layer over ``source`` holding one edit: a bump around the elbow made at EDIT_TIME with ``method``."""
    stage = SkelStage(source)
    skeleton, mesh = stage.rigs[0].skeleton, stage.rigs[0].meshes[0]
    deformer = make_deformer(method, skeleton, mesh, device="cpu")
    x = mesh.points_skel[:, 0]
    roi = np.flatnonzero(np.abs(x - 2.0) < 0.8).astype(np.int32)
    falloff = 1.0 - np.abs(x[roi] - 2.0) / 0.8
    rest_normal = mesh.points_skel[roi] * np.array([0.0, 1.0, 1.0])
    displacement = 0.2 * falloff[:, None] * rest_normal  # outwards; the frame rotates it into place
    to_mesh = stage.skel_to_mesh(0, 0, EDIT_TIME)
    offsets = to_local(deformer, stage.joint_transforms(0, EDIT_TIME), roi, displacement @ to_mesh[:3, :3],
                       skel_to_mesh=to_mesh)
    edit = SurfaceEditLayer("elbow_bump", roi, offsets, weight_samples=weight_samples)
    path = str(folder / f"edited_{method}_{len(weight_samples)}.usda")
    layer = Sdf.Layer.CreateNew(path)
    layer.subLayerPaths.append(source)
    source_layer = Sdf.Layer.FindOrOpen(source)
    for key in ("upAxis", "metersPerUnit"):
        layer.pseudoRoot.SetInfo(key, source_layer.pseudoRoot.GetInfo(key))
    layer.startTimeCode, layer.endTimeCode = TIMES[0], TIMES[-1]
    write_surface_edits(layer, mesh.path, [edit])
    layer.Save()
    return path, edit


def _baked_points(path, time):
    stage = Usd.Stage.Open(path)
    return np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/Rig/Tube")).GetPointsAttr().Get(time), dtype=np.float32)


def _assert_edit_layered(source, method, base_out, edited_out, edit) -> list[np.ndarray]:
    """Assert that on every frame of TIMES the edited bake equals the base bake outside the edit's
    vertices bit for bit, and that on them (edited - base), taken back into skeleton space and into each
    vertex's frame R^T L^-1 of ``method``'s deformer, is the stored offset. Returns the per-frame
    mesh-space displacements of the edited vertices."""
    stage = SkelStage(source)
    deformer = make_deformer(method, stage.rigs[0].skeleton, stage.rigs[0].meshes[0], device="cpu")
    outside = np.setdiff1d(np.arange(deformer.vertex_count), edit.vertices)
    moved = []
    for time in TIMES:
        base, edited = _baked_points(base_out, time), _baked_points(edited_out, time)
        np.testing.assert_array_equal(edited[outside], base[outside])
        to_mesh = stage.skel_to_mesh(0, 0, time)
        deformer.deform(stage.joint_transforms(0, time), to_mesh)
        frames = _matrices(vertex_rotations(deformer).numpy()[edit.vertices])
        in_skel = (edited[edit.vertices].astype(np.float64) - base[edit.vertices]) @ np.linalg.inv(to_mesh[:3, :3])
        local = np.einsum("kji,kj->ki", frames, in_skel)
        np.testing.assert_allclose(local, edit.offsets, rtol=EXACT, atol=EDIT_BAKE_ATOL)
        moved.append(edited[edit.vertices] - base[edit.vertices])
    return moved


@pytest.mark.parametrize("method", ["attach", "lbs", "dqs"])
def test_baked_edit_keeps_its_shape_in_the_limbs_frame(chain_stage, method):
    """Verify a bake applies the stored edit on every frame: read back in that frame's vertex frames,
    R^T L^-1 (p_edited - p_plain) equals the stored offset on all five frames (the elbow bends by 1.2 rad),
    points outside the ROI are bit-identical to the plain bake, and the report names the edit."""
    folder, source = chain_stage
    edited_path, edit = _edited_stage(folder, source, method)
    plain_out, edited_out = str(folder / f"plain_{method}.usdc"), str(folder / f"edited_{method}.usdc")
    bake(source, plain_out, method=method, device="cpu", frames="1:5x1", force=True)
    report = bake(edited_path, edited_out, method=method, device="cpu", frames="1:5x1", force=True)
    assert report.meshes[0]["edits"] == ["elbow_bump"]
    moved = _assert_edit_layered(source, method, plain_out, edited_out, edit)
    # The mesh-space displacement itself turns with the forearm (so the check above is not vacuous).
    assert np.abs(moved[-1] - moved[0]).max() > 0.05


def test_animated_weight_scales_the_edit_and_zero_weight_bakes_bit_identical(chain_stage):
    """Verify a keyed weight (0 at frame 1, 1 at frame 5) scales the applied offset by w(f) on each frame,
    and that at w = 0 (frame 1) the baked points are bit-identical to a bake without edits."""
    folder, source = chain_stage
    edited_path, edit = _edited_stage(folder, source, "attach", weight_samples=((1.0, 0.0), (5.0, 1.0)))
    plain_out, edited_out = str(folder / "plain_w.usdc"), str(folder / "edited_w.usdc")
    bake(source, plain_out, device="cpu", frames="1:5x1", force=True)
    bake(edited_path, edited_out, device="cpu", frames="1:5x1", force=True)
    stage = SkelStage(source)
    deformer = make_deformer("attach", stage.rigs[0].skeleton, stage.rigs[0].meshes[0], device="cpu")
    np.testing.assert_array_equal(_baked_points(edited_out, 1.0), _baked_points(plain_out, 1.0))
    for time in TIMES[1:]:
        to_mesh = stage.skel_to_mesh(0, 0, time)
        deformer.deform(stage.joint_transforms(0, time), to_mesh)
        frames = _matrices(vertex_rotations(deformer).numpy()[edit.vertices])
        diff = _baked_points(edited_out, time)[edit.vertices].astype(np.float64) - _baked_points(plain_out, time)[edit.vertices]
        local = np.einsum("kji,kj->ki", frames, diff @ np.linalg.inv(to_mesh[:3, :3]))
        np.testing.assert_allclose(local, (time - 1.0) / 4.0 * edit.offsets, rtol=EXACT, atol=EDIT_BAKE_ATOL)


def test_bake_without_edits_equals_the_deformer_output(chain_stage):
    """Verify a bake of a stage without stored edits writes the deformer's output bit for bit (the edit
    path adds nothing) and its report has no edits entry."""
    folder, source = chain_stage
    out = str(folder / "no_edits.usdc")
    report = bake(source, out, device="cpu", frames="1:5x1", force=True)
    assert "edits" not in report.meshes[0]
    stage = SkelStage(source)
    deformer = make_deformer("attach", stage.rigs[0].skeleton, stage.rigs[0].meshes[0], device="cpu")
    for time in TIMES:
        deformer.deform(stage.joint_transforms(0, time), stage.skel_to_mesh(0, 0, time))
        np.testing.assert_array_equal(_baked_points(out, time), deformer.download())


@pytest.mark.parametrize("method", ["attach", "lbs"])
def test_sculpt_layer_stores_a_displacement_that_bakes_back(chain_stage, method):
    """Verify sculpt_layer turns a mesh-space displacement made at one time into a stored edit: baking its
    output reproduces plain + displacement at that time (the ROI is the moved vertices only), a second
    sculpt keeps the first edit and adds its own in order, and a repeated name or a wrong shape is refused
    before any output exists."""
    from warpdeform.jobs.sculpt import sculpt_layer

    folder, source = chain_stage
    stage = SkelStage(source)
    n = stage.rigs[0].meshes[0].point_count
    rng = np.random.default_rng(4)
    displacement = np.zeros((n, 3))
    roi = rng.choice(n, size=40, replace=False)
    displacement[roi] = rng.normal(scale=0.05, size=(40, 3))
    first = str(folder / f"sculpt1_{method}.usda")
    report = sculpt_layer(source, displacement, first, name="dent", time=EDIT_TIME, method=method, device="cpu", force=True)
    assert report.roi_size == 40 and report.edits == ["dent"]
    second = str(folder / f"sculpt2_{method}.usda")
    report = sculpt_layer(first, displacement * 0.5, second, name="dent2", time=EDIT_TIME, method=method, device="cpu",
                          force=True)
    assert report.edits == ["dent", "dent2"]
    plain_out, edited_out = str(folder / f"sp_{method}.usdc"), str(folder / f"se_{method}.usdc")
    bake(source, plain_out, method=method, device="cpu", frames="3", force=True)
    bake(second, edited_out, method=method, device="cpu", frames="3", force=True)
    expected = _baked_points(plain_out, EDIT_TIME) + 1.5 * displacement
    np.testing.assert_allclose(_baked_points(edited_out, EDIT_TIME), expected, rtol=EXACT, atol=EDIT_BAKE_ATOL)
    with pytest.raises(InputError, match="already holds an edit named 'dent'"):
        sculpt_layer(first, displacement, str(folder / "never.usda"), name="dent", time=EDIT_TIME, method=method)
    with pytest.raises(InputError, match="displacement must be finite with shape"):
        sculpt_layer(source, displacement[:5], str(folder / "never.usda"), name="x", time=EDIT_TIME, method=method)
    assert not (folder / "never.usda").exists()


def test_edits_layer_on_top_of_the_seam_relaxation(chain_stage):
    """Verify a bake with ``seam_relax`` and a stored edit writes the relaxed deformation plus the edit:
    the edited minus the relaxed-only bake is exactly the edit's L R delta (the edit is layered on top
    of the relaxed points, not relaxed itself), and outside its vertices the two bakes are bit-equal."""
    folder, source = chain_stage
    edited_path, edit = _edited_stage(folder, source, "attach")
    relaxed_out, both_out = str(folder / "relaxed.usdc"), str(folder / "relaxed_edited.usdc")
    bake(source, relaxed_out, method="attach", device="cpu", frames="1:5x1", force=True, seam_relax=True)
    bake(edited_path, both_out, method="attach", device="cpu", frames="1:5x1", force=True, seam_relax=True)
    plain_out = str(folder / "plain_for_relax.usdc")
    bake(source, plain_out, method="attach", device="cpu", frames="1:5x1", force=True)
    # The relaxation moves the edited vertices (so layering on top of it is what is checked).
    assert np.abs(_baked_points(relaxed_out, 5.0) - _baked_points(plain_out, 5.0))[edit.vertices].max() > 1e-4
    _assert_edit_layered(source, "attach", relaxed_out, both_out, edit)
