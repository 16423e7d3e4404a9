"""Every Warp kernel against its NumPy reference (tests/reference_*.py), on every test device."""

import numpy as np
import pytest
import warp as wp
from meshes import branching_pose_case
from reference_binding import closest_projection, twist_split_joints
from reference_deform import (
    attachment_deform,
    dual_quaternion_blend,
    face_normals,
    linear_blend,
    vertex_normals,
)
from reference_rig import joint_dual_quaternions, joint_frames, pose_bone_ends, skinning_matrices
from tolerances import (
    EXACT,
    FLOAT64_ROUNDING_ATOL,
    HOST_ATOL,
    KERNEL_ATOL,
    KERNEL_RTOL,
    NORMAL_ATOL,
    SIN_COS_ATOL,
)

from warpdeform.device import column_matrices, launch_range, warp_mat44
from warpdeform.kernels.binding.projection import project_closest_bone_kernel
from warpdeform.kernels.deform.attach import make_deform_attachment_kernel
from warpdeform.kernels.deform.geometry import (
    compute_extent_part_kernel,
    compute_face_normal_kernel,
    expand_normal_kernel,
    gather_normal_kernel,
    make_compute_face_normal_kernel,
)
from warpdeform.kernels.deform.skinning import make_skin_dqs_kernel, make_skin_lbs_kernel, skin_dqs_kernel
from warpdeform.kernels.math import (
    closest_t_on_segment,
    quat_from_axis_angle_fast,
    segment_overshoot,
    sin_cos,
)
from warpdeform.kernels.rig.pose import (
    pose_bone_ends_kernel,
    pose_dual_quaternion_kernel,
    pose_joint_rotations_kernel,
)
from warpdeform.rig import polar_decompose, quat_from_rotation
from warpdeform.rigs import rotation_matrix, translation_matrix

# Rigid bones: the specialised fast path, and the general path with every option that is a no-op here.
RIGID_KERNEL = make_deform_attachment_kernel(0, 0, False, True, True, False, False, False)
GENERAL_KERNEL = make_deform_attachment_kernel(0, 0, True, True, True, True, True, True)


def _random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _random_affine(rng, n, scale=False):
    mats = []
    for _ in range(n):
        m = rotation_matrix(rng.normal(size=3), rng.uniform(-np.pi, np.pi)) @ translation_matrix(rng.normal(size=3))
        if scale:
            s = np.eye(4)
            s[:3, :3] = np.diag(rng.uniform(0.5, 1.5, size=3))
            m = s @ m
        mats.append(m)
    return np.stack(mats)


def test_segment_funcs_from_python():
    """Verify the @wp.func helpers give the clamped parameter and the axial overshoot."""
    head, tail = wp.vec3(0.0, 0.0, 0.0), wp.vec3(2.0, 0.0, 0.0)
    assert closest_t_on_segment(wp.vec3(1.0, 5.0, 0.0), head, tail) == pytest.approx(0.5)
    assert closest_t_on_segment(wp.vec3(-3.0, 0.0, 0.0), head, tail) == 0.0
    assert closest_t_on_segment(wp.vec3(9.0, 0.0, 0.0), head, tail) == 1.0
    assert closest_t_on_segment(wp.vec3(9.0, 0.0, 0.0), head, head) == 0.0  # point bone
    assert segment_overshoot(wp.vec3(3.5, 1.0, 0.0), head, tail) == pytest.approx(1.5)
    assert segment_overshoot(wp.vec3(-0.25, 1.0, 0.0), head, tail) == pytest.approx(0.25)
    assert segment_overshoot(wp.vec3(1.0, 1.0, 0.0), head, tail) == 0.0


@wp.kernel(module="unique", enable_backward=False)
def _sin_cos_kernel(axis: wp.vec3, angle: wp.array[float], sine_cosine: wp.array[wp.vec2], rotation: wp.array[wp.quat]):
    """A test harness for the math helpers the attach kernels inline (not product code)."""
    i = wp.tid()
    sine_cosine[i] = sin_cos(angle[i])
    rotation[i] = quat_from_axis_angle_fast(axis, angle[i])


def test_sin_cos_against_numpy(device):
    """The inline sine/cosine pair and the axis-angle quaternion built on it, against float64 NumPy over
    the whole reduction range: every quadrant, exact zeros, and arguments up to 1e4 (twist unwrapping
    lets the per-vertex twist angle grow past pi)."""
    rng = np.random.default_rng(3)
    angle = np.concatenate([
        np.linspace(-7.0, 7.0, 20001), rng.uniform(-1.0e4, 1.0e4, 20000),
        np.pi / 4 * np.arange(-16, 17), [0.0, -0.0, 1e-30, -1e-30],
    ]).astype(np.float32)
    axis = np.array([0.48, -0.6, 0.64], np.float32)  # unit
    sine_cosine = wp.empty(len(angle), dtype=wp.vec2, device=device)
    rotation = wp.empty(len(angle), dtype=wp.quat, device=device)
    wp.launch(_sin_cos_kernel, dim=len(angle), inputs=[wp.vec3(*axis), wp.array(angle, dtype=float, device=device)],
              outputs=[sine_cosine, rotation], device=device)
    x = angle.astype(np.float64)
    got = sine_cosine.numpy()
    np.testing.assert_allclose(got[:, 0], np.sin(x), rtol=EXACT, atol=SIN_COS_ATOL)
    np.testing.assert_allclose(got[:, 1], np.cos(x), rtol=EXACT, atol=SIN_COS_ATOL)
    # A zero angle gives the identity exactly: the attach kernels rely on it to leave vertices outside
    # every zone untouched.
    zero = np.flatnonzero(angle == 0.0)
    np.testing.assert_array_equal(np.abs(got[zero]), [[0.0, 1.0]] * len(zero))
    half = x / 2
    expected = np.column_stack([np.outer(np.sin(half), axis), np.cos(half)])
    np.testing.assert_allclose(rotation.numpy(), expected, rtol=EXACT, atol=SIN_COS_ATOL)


def _project_closest(points, head, tail, candidate, device, tie_tolerance=1e-6):
    """One launch of project_closest_bone_kernel; its (bone, t, s) output arrays."""
    bone_out = wp.empty(len(points), dtype=wp.int32, device=device)
    t_out = wp.empty(len(points), dtype=float, device=device)
    s_out = wp.empty(len(points), dtype=wp.vec3, device=device)
    wp.launch(
        project_closest_bone_kernel, dim=len(points),
        inputs=[0, wp.array(points, dtype=wp.vec3, device=device), wp.array(head, dtype=wp.vec3, device=device),
                wp.array(tail, dtype=wp.vec3, device=device), wp.array(candidate, dtype=wp.int32, device=device),
                tie_tolerance],
        outputs=[bone_out, t_out, s_out], device=device,
    )
    return bone_out, t_out, s_out


def test_project_closest_bone_kernel(device):
    """Verify closest projection (bone, t, s) against the brute-force reference, ties included."""
    rng = np.random.default_rng(0)
    head = rng.normal(size=(7, 3))
    tail = head + rng.normal(size=(7, 3))
    tail[3] = head[3]  # a point bone
    candidate = np.array([1, 1, 0, 1, 1, 1, 1], np.int32)
    points = rng.normal(size=(300, 3)) * 2.0
    bone_out, t_out, s_out = _project_closest(points, head, tail, candidate, device)
    ref_bone, ref_t, ref_s = closest_projection(points, head, tail, candidate)
    np.testing.assert_array_equal(bone_out.numpy(), ref_bone)
    np.testing.assert_allclose(t_out.numpy(), ref_t, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    np.testing.assert_allclose(s_out.numpy(), ref_s, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    assert not np.any(bone_out.numpy() == 2)


def test_project_closest_bone_kernel_ties(device):
    """Verify equidistant points behind a joint go to the bone they overshoot least, then the lower index."""
    head = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    tail = np.array([[1.0, 0, 0], [1.0, 1, 0]])
    # All four are exactly as far from both bones (their closest point is the joint at (1, 0, 0)).
    points = np.array([[1.3, -0.1, 0.0], [1.1, -0.3, 0.0], [1.2, -0.2, 0.0], [1.2, -0.2, 0.5]])
    bone_out, t_out, _ = _project_closest(points, head, tail, np.ones(2, np.int32), device)
    np.testing.assert_array_equal(bone_out.numpy(), [1, 0, 0, 0])
    np.testing.assert_array_equal(closest_projection(points, head, tail, np.ones(2))[0], [1, 0, 0, 0])
    np.testing.assert_array_equal(t_out.numpy(), [0.0, 1.0, 1.0, 1.0])


def _rigid_attachment_inputs(rng, n, b, device, frames=1):
    """Inputs of deform_attachment_kernel for random bones with smoothing and twist split off, posed at
    ``frames`` frames of a block (data's head, tail and rotation: (frames, b, ...))."""
    from warpdeform.device_model import put_binding, put_bones
    from warpdeform.kernels.deform.attach import AttachmentJoints, AttachmentOptions
    from warpdeform.types import Bones

    head, tail = rng.normal(size=(frames, b, 3)), rng.normal(size=(frames, b, 3))
    rotation = _random_quats(rng, frames * b).reshape(frames, b, 4)
    data = {
        "vertex_bone": rng.integers(0, b, n).astype(np.int32),
        "vertex_t": rng.uniform(0, 1, n).astype(np.float32),
        "vertex_offset": rng.normal(size=(n, 3)).astype(np.float32),
        "head": head, "tail": tail, "rotation": rotation,
    }
    # Bone k driven by joint k; unposed records, so the kernel reads these ends as the posed ones.
    host_bones = Bones(bone_joint=np.arange(b, dtype=np.int32), bone_child=np.full(b, -1, np.int32), bone_head=head[0],
                       bone_tail=tail[0], bone_candidate=np.ones(b, np.int32), bone_name=[f"b{k}" for k in range(b)])
    bones = put_bones(host_bones, device, influence_fractions=(np.full(b, 0.3), np.full(b, 0.3)))
    # The posed ends of every frame, one frame after another (the rest fields keep frame 0's).
    bones.bone_head = wp.array(head.reshape(-1, 3), dtype=wp.vec3, device=device)
    bones.bone_tail = wp.array(tail.reshape(-1, 3), dtype=wp.vec3, device=device)
    joints = AttachmentJoints()
    joints.joint_parent_bone = wp.array(np.full(b, -1, np.int32), dtype=wp.int32, device=device)
    joints.joint_rotation = wp.array(rotation.reshape(-1, 4), dtype=wp.quat, device=device)
    no_turn = np.tile([1.0, 0.0, 0.0, 0.0], (frames * b, 1))  # (axis, half angle 0)
    joints.joint_relative_power = wp.array(no_turn, dtype=wp.vec4, device=device)
    joints.joint_swing_power = wp.array(no_turn, dtype=wp.vec4, device=device)
    joints.joint_twist_angle = wp.zeros(frames * b, dtype=float, device=device)
    joints.joint_thickness = wp.array(np.ones(frames * b, np.float32), dtype=float, device=device)
    joints.joint_bulge = wp.zeros(frames * b, dtype=float, device=device)
    joints.joint_bulge_center = wp.array(np.full(frames * b, 0.5, np.float32), dtype=float, device=device)
    joints.joint_bulge_width = wp.zeros(frames * b, dtype=float, device=device)
    options = AttachmentOptions()
    options.smoothing = 0
    options.smooth_profile = 0
    options.split_twist = 0
    options.length_adjust = 1
    options.concave_clamp = 0
    options.crease_width = 0.3
    options.squash = 0
    options.scaled = 0
    options.bulged = 0
    binding = put_binding(host_bones, data["vertex_bone"], data["vertex_t"], device, vertex_offset=data["vertex_offset"],
                          vertex_partner=np.full(n, -1, np.int32), attach=False)
    arrays = [binding, bones, joints, options, wp.zeros(n, dtype=wp.int32, device=device), 1]  # one mesh
    return data, arrays


@pytest.mark.parametrize("kernel", [RIGID_KERNEL, GENERAL_KERNEL], ids=["rigid", "general"])
def test_deform_attachment_kernel_rigid(device, kernel):
    """Verify with smoothing off the kernel is v' = p' + t (c' - p') + Q s, then the output transform, at
    every frame of a 3-frame block (each frame its own bones, rotations and output transform)."""
    rng = np.random.default_rng(1)
    frames, n = 3, 500
    data, inputs = _rigid_attachment_inputs(rng, n, 6, device, frames=frames)
    output = _random_affine(rng, frames)
    out = wp.empty(frames * n, dtype=wp.vec3, device=device)
    wp.launch(kernel, dim=(frames, n), inputs=[0, *inputs, wp.array(column_matrices(output), dtype=wp.mat44, device=device),
                                               warp_mat44(np.eye(4))], outputs=[out], device=device)
    for f in range(frames):
        expected = attachment_deform(data["vertex_bone"], data["vertex_t"], data["vertex_offset"],
                                     data["head"][f].astype(np.float32).astype(float),
                                     data["tail"][f].astype(np.float32).astype(float), data["rotation"][f], output[f])
        np.testing.assert_allclose(out.numpy()[f * n:(f + 1) * n], expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    # The one-frame form (a 1-D launch, frame 0, the transform as a parameter): frame 0's bits.
    one_frame = make_deform_attachment_kernel(0, 0, kernel is GENERAL_KERNEL, True, True, kernel is GENERAL_KERNEL,
                                              kernel is GENERAL_KERNEL, kernel is GENERAL_KERNEL, False)
    single = wp.empty(n, dtype=wp.vec3, device=device)
    wp.launch(one_frame, dim=n, inputs=[0, *inputs, wp.array(column_matrices(output), dtype=wp.mat44, device=device),
                                        warp_mat44(output[0])], outputs=[single], device=device)
    np.testing.assert_array_equal(single.numpy(), out.numpy()[:n])


def test_launch_split_matches_single_launch():
    """Verify a CPU launch split over threads gives exactly the single-launch result."""
    rng = np.random.default_rng(2)
    n = 200_000
    _, inputs = _rigid_attachment_inputs(rng, n, 4, "cpu", frames=2)
    device = wp.get_device("cpu")
    args = [*inputs, wp.array(column_matrices(_random_affine(rng, 2)), dtype=wp.mat44, device=device), warp_mat44(np.eye(4))]
    single = wp.empty(2 * n, dtype=wp.vec3, device=device)
    split = wp.empty(2 * n, dtype=wp.vec3, device=device)
    launch_range(RIGID_KERNEL, n, args, [single], device, threads=1, frames=2)
    launch_range(RIGID_KERNEL, n, args, [split], device, threads=4, frames=2)
    np.testing.assert_array_equal(split.numpy(), single.numpy())


def _launch_skin_lbs(device, rest, ji, jw, skinning, slots, output, vertex_mesh=None, mesh_count=1) -> np.ndarray:
    """skin_lbs_kernel's block form over ``output``'s frames: (frames * n, 3). ``skinning`` (frames, slots,
    4, 4) and ``output`` (frames * mesh_count, 4, 4) row-vector; ``vertex_mesh`` None: one mesh (the
    kernel's one-mesh form), else the grouped form."""
    n, frames = len(rest), len(skinning)
    out = wp.empty(frames * n, dtype=wp.vec3, device=device)
    wp.launch(
        make_skin_lbs_kernel(True, vertex_mesh is not None), dim=(frames, n),
        inputs=[0, wp.array(rest, dtype=wp.vec3, device=device), wp.array(ji, dtype=wp.int32, device=device),
                wp.array(jw, dtype=float, device=device),
                wp.array(column_matrices(skinning.reshape(-1, 4, 4)), dtype=wp.mat44, device=device), slots,
                wp.array(np.zeros(n, np.int32) if vertex_mesh is None else vertex_mesh, dtype=wp.int32, device=device),
                mesh_count, wp.array(column_matrices(output), dtype=wp.mat44, device=device), warp_mat44(np.eye(4))],
        outputs=[out], device=device,
    )
    return out.numpy()


def _launch_skin_dqs(device, rest, ji, jw, poses, flags, stride, output, vertex_mesh=None, mesh_count=1) -> np.ndarray:
    """skin_dqs_kernel's block form over ``poses``' frames (each joint_dual_quaternions' (real, dual,
    stretch, _)): (frames * n, 3). ``flags``: per frame and mesh; ``output`` (frames * mesh_count, 4, 4);
    ``vertex_mesh`` None: one mesh (the kernel's one-mesh form), else the grouped form."""
    n, frames = len(rest), len(poses)
    out = wp.empty(frames * n, dtype=wp.vec3, device=device)
    wp.launch(
        make_skin_dqs_kernel(True, vertex_mesh is not None), dim=(frames, n),
        inputs=[0, wp.array(rest, dtype=wp.vec3, device=device), wp.array(ji, dtype=wp.int32, device=device),
                wp.array(jw, dtype=float, device=device),
                wp.array(np.concatenate([p[0] for p in poses]), dtype=wp.quat, device=device),
                wp.array(np.concatenate([p[1] for p in poses]), dtype=wp.quat, device=device),
                wp.array(np.concatenate([p[2] for p in poses]).astype(np.float32), dtype=wp.mat33, device=device),
                wp.array(np.ravel(flags).astype(np.int32), dtype=wp.int32, device=device), stride,
                wp.array(np.zeros(n, np.int32) if vertex_mesh is None else vertex_mesh, dtype=wp.int32, device=device),
                mesh_count, wp.array(column_matrices(output), dtype=wp.mat44, device=device), warp_mat44(np.eye(4))],
        outputs=[out], device=device,
    )
    return out.numpy()


def test_skin_lbs_kernel(device):
    """Verify LBS (zero weights skipped, no renormalisation) against the reference."""
    rng = np.random.default_rng(3)
    n, joints, k = 400, 9, 4
    rest = rng.normal(size=(n, 3))
    ji = rng.integers(0, joints, (n, k)).astype(np.int32)
    jw = rng.uniform(0, 1, (n, k)).astype(np.float32)
    jw[:, 3] = 0.0
    jw[:50] *= 0.7  # not normalised: must not be renormalised
    # A block of 2 frames, each its own joints (and a spare slot past them, as the deformer lays them out).
    frames, slots = 2, joints + 1
    skinning = np.stack([_random_affine(rng, slots, scale=True) for _ in range(frames)])
    output = _random_affine(rng, frames)
    out = _launch_skin_lbs(device, rest, ji, jw, skinning, slots, output)
    for f in range(frames):
        expected = linear_blend(rest.astype(np.float32).astype(float), ji, jw.astype(float), skinning[f], output[f])
        np.testing.assert_allclose(out[f * n:(f + 1) * n], expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    single = wp.empty(n, dtype=wp.vec3, device=device)
    wp.launch(make_skin_lbs_kernel(False), dim=n,
              inputs=[0, wp.array(rest, dtype=wp.vec3, device=device), wp.array(ji, dtype=wp.int32, device=device),
                      wp.array(jw, dtype=float, device=device),
                      wp.array(column_matrices(skinning.reshape(-1, 4, 4)), dtype=wp.mat44, device=device), slots,
                      wp.zeros(n, dtype=wp.int32, device=device), 1,
                      wp.array(column_matrices(output), dtype=wp.mat44, device=device), warp_mat44(output[0])],
              outputs=[single], device=device)
    np.testing.assert_array_equal(single.numpy(), out[:n])  # the one-frame form: frame 0's bits


@pytest.mark.parametrize("with_scale", [False, True])
def test_skin_dqs_kernel(device, with_scale):
    """Verify DQS (pivot sign alignment, stretch blended first) against the reference."""
    rng = np.random.default_rng(4)
    n, joints, k = 400, 7, 3
    rest = rng.normal(size=(n, 3))
    ji = rng.integers(0, joints, (n, k)).astype(np.int32)
    jw = rng.uniform(0, 1, (n, k)).astype(np.float32)
    jw /= jw.sum(1, keepdims=True)
    # A block of 2 frames: the second has no stretch (the flag is per frame), each its own output transform.
    frames = 2
    poses = [joint_dual_quaternions(_random_affine(rng, joints, scale=with_scale)),
             joint_dual_quaternions(_random_affine(rng, joints))]
    assert poses[0][3] == with_scale and not poses[1][3]
    for real, dual, _, _ in poses:
        real[::2] *= -1.0  # signs are arbitrary; the kernel must align them to the pivot
        dual[::2] *= -1.0
    output = _random_affine(rng, frames)
    out = _launch_skin_dqs(device, rest, ji, jw, poses, [int(p[3]) for p in poses], joints, output)
    for f, (real, dual, stretch, has_stretch) in enumerate(poses):
        expected = dual_quaternion_blend(rest.astype(np.float32).astype(float), ji, jw.astype(float), real, dual, stretch,
                                         has_stretch, output[f])
        np.testing.assert_allclose(out[f * n:(f + 1) * n], expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)


def test_dqs_of_rigid_joint_is_rigid(device):
    """Verify a point with one influence moves exactly by that joint's rigid transform."""
    rng = np.random.default_rng(5)
    skinning = _random_affine(rng, 2)
    real, dual, stretch, has_stretch = joint_dual_quaternions(skinning)
    rest = rng.normal(size=(20, 3))
    ji = np.zeros((20, 2), np.int32)
    jw = np.zeros((20, 2), np.float32)
    jw[:, 0] = 1.0
    out = wp.empty(20, dtype=wp.vec3, device=device)
    wp.launch(
        skin_dqs_kernel, dim=(1, 20),
        inputs=[0, wp.array(rest, dtype=wp.vec3, device=device), wp.array(ji, dtype=wp.int32, device=device),
                wp.array(jw, dtype=float, device=device), wp.array(real, dtype=wp.quat, device=device),
                wp.array(dual, dtype=wp.quat, device=device), wp.array(stretch.astype(np.float32), dtype=wp.mat33, device=device),
                wp.array([int(has_stretch)], dtype=wp.int32, device=device), 2,
                wp.zeros(20, dtype=wp.int32, device=device), 1,
                wp.array(column_matrices(np.eye(4)[None]), dtype=wp.mat44, device=device), warp_mat44(np.eye(4))],
        outputs=[out], device=device,
    )
    expected = rest @ skinning[0, :3, :3] + skinning[0, 3, :3]
    np.testing.assert_allclose(out.numpy(), expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)


def _polygon_mesh():
    """A bumpy grid of quads plus one pentagon and one triangle fan, with a non-planar quad."""
    rng = np.random.default_rng(6)
    gx, gy = np.meshgrid(np.arange(5.0), np.arange(4.0), indexing="ij")
    points = np.stack([gx.ravel(), gy.ravel(), 0.2 * rng.normal(size=gx.size)], axis=1)
    quads = []
    for i in range(4):
        for j in range(3):
            a = i * 4 + j
            quads.append([a, a + 4, a + 5, a + 1])
    counts = [4] * len(quads)
    indices = [v for q in quads for v in q]
    points = np.concatenate([points, [[2.0, -1.0, 0.1], [1.0, -1.5, 0.0]]])
    counts += [5, 3]
    indices += [0, 4, 8, 20, 21][::-1] + [0, 21, 20][::-1]
    return points, np.array(counts, np.int32), np.array(indices, np.int32)


@pytest.mark.parametrize("left_handed", [False, True])
def test_face_and_vertex_normal_kernels(device, left_handed):
    """Verify Newell face normals and gathered vertex normals against the reference, both orientations."""
    # A block of 2 frames: the mesh and a moved copy of it, one after the other.
    first, counts, indices = _polygon_mesh()
    frames = [first, first @ rotation_matrix(np.array([1.0, 2.0, 0.5]), 0.7)[:3, :3] + [0.3, -1.0, 2.0]]
    n, face_count = len(first), len(counts)
    face_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    face_normal = wp.empty(2 * face_count, dtype=wp.vec3, device=device)
    wp.launch(
        compute_face_normal_kernel, dim=(2, face_count),
        inputs=[0, wp.array(np.concatenate(frames), dtype=wp.vec3, device=device), n,
                wp.array(face_start, dtype=wp.int32, device=device),
                wp.array(indices, dtype=wp.int32, device=device), -1.0 if left_handed else 1.0],
        outputs=[face_normal], device=device,
    )
    for f, points in enumerate(frames):
        np.testing.assert_allclose(face_normal.numpy()[f * face_count:(f + 1) * face_count],
                                   face_normals(points, counts, indices, left_handed), rtol=KERNEL_RTOL, atol=KERNEL_ATOL)

    face_of_corner = np.repeat(np.arange(len(counts)), counts)
    order = np.argsort(indices, kind="stable")
    start = np.concatenate([[0], np.cumsum(np.bincount(indices, minlength=n))]).astype(np.int32)
    normals = wp.empty(2 * n, dtype=wp.vec3, device=device)
    wp.launch(
        gather_normal_kernel, dim=(2, n),
        inputs=[0, face_normal, face_count, wp.array(start, dtype=wp.int32, device=device),
                wp.array(face_of_corner[order].astype(np.int32), dtype=wp.int32, device=device),
                wp.zeros(n, dtype=wp.vec3, device=device)],
        outputs=[normals], device=device,
    )
    for f, points in enumerate(frames):
        np.testing.assert_allclose(normals.numpy()[f * n:(f + 1) * n], vertex_normals(points, counts, indices, left_handed),
                                   rtol=EXACT, atol=NORMAL_ATOL)


@pytest.mark.parametrize("corners", [3, 4])
@pytest.mark.parametrize("block", [True, False])
def test_unrolled_face_normals_equal_the_polygon_loop(device, corners, block):
    """Verify the fixed-arity face normal kernels (all triangles, all quads) and the loop's quad branch
    against the reference and bit for bit against the plain loop over any polygon, on random faces
    (degenerate ones with zero and -0.0 components among them), a block of 3 frames and one frame, both
    orientations."""
    rng = np.random.default_rng(corners)
    point_count, face_count, frames = 400, 700, 3 if block else 1
    points = rng.normal(size=(frames * point_count, 3)).astype(np.float32)
    points[::7] = 0.0
    points[1::11] = -0.0
    indices = rng.integers(0, point_count, size=face_count * corners).astype(np.int32)
    indices[: 4 * corners] = 0  # four faces with every corner on one point: a zero normal
    counts = np.full(face_count, corners, np.int32)
    face_start = wp.array(np.arange(0, face_count * corners + 1, corners, dtype=np.int32), dtype=wp.int32, device=device)
    arrays = [wp.array(points, dtype=wp.vec3, device=device), point_count, face_start,
              wp.array(indices, dtype=wp.int32, device=device)]
    dim = (frames, face_count) if block else face_count
    for sign in (1.0, -1.0):
        normals = {}
        for arity, quad_branch in ((0, False), (0, True), (corners, False)):
            out = wp.empty(frames * face_count, dtype=wp.vec3, device=device)
            wp.launch(make_compute_face_normal_kernel(block, arity, quad_branch), dim=dim, inputs=[0, *arrays, sign],
                      outputs=[out], device=device)
            normals[arity, quad_branch] = out.numpy()
        assert normals[corners, False].tobytes() == normals[0, False].tobytes()
        assert normals[0, True].tobytes() == normals[0, False].tobytes()
        for f in range(frames):
            np.testing.assert_allclose(normals[corners, False][f * face_count:(f + 1) * face_count],
                                       face_normals(points[f * point_count:(f + 1) * point_count], counts, indices, sign < 0),
                                       rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    with pytest.raises(ValueError, match="corners"):
        make_compute_face_normal_kernel(block, 5)


def test_gather_normal_kernel_falls_back_for_degenerate_elements(device):
    """Verify an element whose faces cancel (or that has none) gets its fallback normal."""
    face_normal = wp.array(np.array([[0, 0, 1], [0, 0, -1]], np.float32), dtype=wp.vec3, device=device)
    start = wp.array(np.array([0, 2, 2], np.int32), dtype=wp.int32, device=device)
    faces = wp.array(np.array([0, 1], np.int32), dtype=wp.int32, device=device)
    fallback = np.array([[1, 0, 0], [0, 1, 0]], np.float32)
    out = wp.empty(2, dtype=wp.vec3, device=device)
    wp.launch(gather_normal_kernel, dim=(1, 2),
              inputs=[0, face_normal, 2, start, faces, wp.array(fallback, dtype=wp.vec3, device=device)],
              outputs=[out], device=device)
    np.testing.assert_array_equal(out.numpy(), fallback)


def test_expand_normal_kernel(device):
    """Verify face corners take their smoothing group's normal per frame of a block, and their own
    fallback where the group's normal is zero (its faces cancel)."""
    rng = np.random.default_rng(8)
    groups, corners, frames = 30, 100, 3
    group_normal = rng.normal(size=(frames, groups, 3)).astype(np.float32)
    group_normal[:, ::7] = 0.0
    element_group = rng.integers(0, groups, corners).astype(np.int32)
    fallback = rng.normal(size=(corners, 3)).astype(np.float32)
    out = wp.empty(frames * corners, dtype=wp.vec3, device=device)
    wp.launch(expand_normal_kernel, dim=(frames, corners),
              inputs=[0, wp.array(group_normal.reshape(-1, 3), dtype=wp.vec3, device=device), groups,
                      wp.array(element_group, dtype=wp.int32, device=device), wp.array(fallback, dtype=wp.vec3, device=device)],
              outputs=[out], device=device)
    expected = group_normal[:, element_group]
    zero = ~expected.any(axis=2)
    assert zero.any() and not zero.all()
    expected[zero] = np.broadcast_to(fallback, expected.shape)[zero]
    np.testing.assert_array_equal(out.numpy().reshape(frames, corners, 3), expected)


@pytest.mark.parametrize(("count", "part"), [(1, 4096), (4095, 4096), (4096, 4096), (10_001, 4096), (10_001, 256)])
def test_compute_extent_part_kernel(device, count, part):
    """Verify each part's min/max equals NumPy's over its points, for partial and exact parts, per frame of
    a 3-frame block."""
    rng = np.random.default_rng(count)
    points = (rng.normal(size=(3, count, 3)) * 10 * np.array([1.0, 2.0, 0.5])[:, None, None]).astype(np.float32)
    parts = (count + part - 1) // part
    low = wp.empty(3 * parts, dtype=wp.vec3, device=device)
    high = wp.empty(3 * parts, dtype=wp.vec3, device=device)
    wp.launch(compute_extent_part_kernel, dim=(3, parts),
              inputs=[0, wp.array(points.reshape(-1, 3), dtype=wp.vec3, device=device), count,
                      wp.array(np.append(np.arange(0, count, part), count).astype(np.int32), dtype=wp.int32, device=device)],
              outputs=[low, high],
              device=device)
    for f in range(3):
        for k in range(parts):
            chunk = points[f, k * part:(k + 1) * part]
            np.testing.assert_array_equal(low.numpy()[f * parts + k], chunk.min(0))
            np.testing.assert_array_equal(high.numpy()[f * parts + k], chunk.max(0))


def test_polar_decompose_and_quaternions_match_gf():
    """Verify the host rotation extraction matches Gf's Factor/ExtractRotationQuat on scaled matrices."""
    from pxr import Gf

    rng = np.random.default_rng(7)
    mats = _random_affine(rng, 10, scale=True)
    rotation, stretch = polar_decompose(mats[:, :3, :3])
    np.testing.assert_allclose(stretch @ rotation, mats[:, :3, :3], rtol=EXACT, atol=FLOAT64_ROUNDING_ATOL)
    quats = quat_from_rotation(rotation)
    for m, q in zip(mats, quats, strict=True):
        ok, _r, _s, u, _t, _p = Gf.Matrix4d(m.tolist()).Factor()
        assert ok
        u.Orthonormalize()
        gq = u.ExtractRotationQuat()
        gfq = np.array([*gq.GetImaginary(), gq.GetReal()])
        gfq *= np.sign(gfq[3]) if gfq[3] != 0 else 1.0
        np.testing.assert_allclose(q, gfq, rtol=EXACT, atol=HOST_ATOL)


@pytest.mark.parametrize("split_twist", [False, True])
def test_pose_joint_rotations_and_bone_ends_kernels(device, split_twist):
    """Verify joint rotations, relative rotations, swing/twist and posed bone ends against the references."""
    rng = np.random.default_rng(20 + split_twist)
    skel, bones, pose = branching_pose_case(rng, scale=True)
    splits = twist_split_joints(bones, skel)
    assert splits.any() and not splits.all()
    n = skel.joint_count
    rotation, relative, swing = (wp.empty(n, dtype=wp.quat, device=device) for _ in range(3))
    twist, relative_power, swing_power = (wp.empty(n, dtype=float, device=device),
                                          wp.empty(n, dtype=wp.vec4, device=device), wp.empty(n, dtype=wp.vec4, device=device))
    history = [wp.array(np.tile([0, 0, 0, 1.0], (n, 1)), dtype=wp.quat, device=device) for _ in range(2)]
    twist_history = wp.zeros(n, dtype=float, device=device)
    joint_skel = wp.array(column_matrices(pose), dtype=wp.mat44, device=device)
    inverse = wp.array(column_matrices(skel.joint_bind_inverse), dtype=wp.mat44, device=device)
    parents = wp.array(skel.joint_parent, dtype=wp.int32, device=device)
    wp.launch(pose_joint_rotations_kernel, dim=n,
              inputs=[joint_skel, inverse, parents, wp.array(splits.astype(np.int32), dtype=wp.int32, device=device),
                      int(split_twist), 0, 1, history[0], history[1], twist_history],
              outputs=[rotation, relative, swing, twist, relative_power, swing_power, history[0], history[1], twist_history],
              device=device)
    expected = joint_frames(skel, pose, splits, split_twist)
    sign = np.where(np.sum(rotation.numpy() * expected["rotation"], axis=1) < 0, -1.0, 1.0)[:, None]
    np.testing.assert_allclose(rotation.numpy() * sign, expected["rotation"], rtol=EXACT, atol=KERNEL_ATOL)
    np.testing.assert_allclose(relative.numpy(), expected["relative"], rtol=EXACT, atol=KERNEL_ATOL)
    np.testing.assert_allclose(swing.numpy(), expected["swing"], rtol=EXACT, atol=KERNEL_ATOL)
    np.testing.assert_allclose(twist.numpy(), expected["twist_angle"], rtol=EXACT, atol=KERNEL_ATOL)
    # (axis, half angle): rebuilding the quaternion gives the relative rotation back.
    power = relative_power.numpy()
    rebuilt = np.concatenate([power[:, :3] * np.sin(power[:, 3:]), np.cos(power[:, 3:])], axis=1)
    np.testing.assert_allclose(rebuilt, expected["relative"], rtol=EXACT, atol=KERNEL_ATOL)

    # Bone ends as a block of 2 frames: this pose, then the pose moved as a whole (the relative rotations,
    # which only point bones read, stay those of the first).
    moved = pose @ (rotation_matrix(np.array([0.3, 1.0, -0.2]), 0.9) @ translation_matrix(np.array([1.0, -2.0, 0.5])))
    poses = [pose, moved]
    block_skel = wp.array(column_matrices(np.concatenate(poses)), dtype=wp.mat44, device=device)
    block_relative = wp.array(np.concatenate([relative.numpy()] * 2), dtype=wp.quat, device=device)
    b = bones.bone_count
    heads, tails, axes = (wp.empty(2 * b, dtype=wp.vec3, device=device) for _ in range(3))
    wp.launch(pose_bone_ends_kernel, dim=(2, b),
              inputs=[block_skel, inverse, parents, block_relative,
                      wp.array(bones.bone_joint, dtype=wp.int32, device=device),
                      wp.array(bones.bone_child, dtype=wp.int32, device=device),
                      wp.array(bones.bone_tail.astype(np.float32), dtype=wp.vec3, device=device)],
              outputs=[heads, tails, axes], device=device)
    for f, frame_pose in enumerate(poses):
        head_ref, tail_ref, _ = pose_bone_ends(bones.bone_joint, bones.bone_child, bones.bone_tail, skel.joint_bind, frame_pose)
        rows = slice(f * b, (f + 1) * b)
        np.testing.assert_allclose(heads.numpy()[rows], head_ref, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
        np.testing.assert_allclose(tails.numpy()[rows], tail_ref, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
        positive = np.linalg.norm(tail_ref - head_ref, axis=1) > 0
        assert positive.any() and (bones.bone_child < 0).any()  # pair bones and a leaf bone
        unit = (tail_ref - head_ref)[positive] / np.linalg.norm((tail_ref - head_ref)[positive], axis=1, keepdims=True)
        np.testing.assert_allclose(axes.numpy()[rows][positive], unit, rtol=EXACT, atol=KERNEL_ATOL)


@pytest.mark.parametrize("split_twist", [False, True])
def test_pose_joint_rotations_block_equals_frame_by_frame(device, split_twist):
    """Verify a block of frames in one launch gives, bit for bit, what one launch per frame gives: each
    frame continues from the one before (signs, twist unwrapping), and the history holds the last."""
    rng = np.random.default_rng(40 + split_twist)
    skel, bones, pose = branching_pose_case(rng, scale=False)
    splits = wp.array(twist_split_joints(bones, skel).astype(np.int32), dtype=wp.int32, device=device)
    n, frames = skel.joint_count, 5
    # A twisting animation: each frame turns every joint further, past a half turn by the end.
    poses = [np.einsum("jab,jbc->jac", np.stack([rotation_matrix(np.array([0.2, 1.0, 0.1]), 0.8 * f * (j % 3 + 1) / 3)
                                                  for j in range(n)]), pose) for f in range(frames)]
    inverse = wp.array(column_matrices(skel.joint_bind_inverse), dtype=wp.mat44, device=device)
    parents = wp.array(skel.joint_parent, dtype=wp.int32, device=device)

    def run(block_poses, coherent, state):
        count = len(block_poses) * n
        outs = [wp.empty(count, dtype=wp.quat, device=device) for _ in range(3)]
        outs += [wp.empty(count, dtype=float, device=device), wp.empty(count, dtype=wp.vec4, device=device),
                 wp.empty(count, dtype=wp.vec4, device=device)]
        wp.launch(pose_joint_rotations_kernel, dim=n,
                  inputs=[wp.array(column_matrices(np.concatenate(block_poses)), dtype=wp.mat44, device=device), inverse,
                          parents, splits, int(split_twist), coherent, len(block_poses), *state],
                  outputs=[*outs, *state], device=device)
        return [o.numpy() for o in outs]

    def fresh_state():
        return [wp.array(np.tile([0, 0, 0, 1.0], (n, 1)), dtype=wp.quat, device=device) for _ in range(2)] + [
            wp.zeros(n, dtype=float, device=device)]

    block_state, frame_state = fresh_state(), fresh_state()
    block = run(poses, 0, block_state)
    single = [run([p], int(f > 0), frame_state) for f, p in enumerate(poses)]
    for k in range(6):
        np.testing.assert_array_equal(block[k], np.concatenate([s[k] for s in single]))
    for a, b in zip(block_state, frame_state, strict=True):
        np.testing.assert_array_equal(a.numpy(), b.numpy())


@pytest.mark.parametrize("layout", ["frames", "meshes"])
@pytest.mark.parametrize("scale", [False, True])
def test_pose_dual_quaternion_kernel(device, scale, layout):
    """Verify per-joint dual quaternions, stretch and the stretch flag against the SciPy reference: the
    pose, then the bind pose (no stretch), as 2 frames of one mesh or as one frame of a two-mesh group
    (mesh 1's joints after mesh 0's): one flag per frame and mesh either way."""
    rng = np.random.default_rng(30 + scale)
    skel, _, pose = branching_pose_case(rng, scale)
    real_ref, dual_ref, stretch_ref, any_ref = joint_dual_quaternions(skinning_matrices(skel.joint_bind, pose))
    n = skel.joint_count
    frames, meshes = (2, 1) if layout == "frames" else (1, 2)
    real = wp.empty(2 * n, dtype=wp.quat, device=device)
    dual = wp.empty(2 * n, dtype=wp.quat, device=device)
    stretch = wp.empty(2 * n, dtype=wp.mat33, device=device)
    flag = wp.zeros(2, dtype=wp.int32, device=device)
    wp.launch(
        pose_dual_quaternion_kernel, dim=(frames, meshes * n),
        inputs=[wp.array(column_matrices(np.concatenate([pose, skel.joint_bind])), dtype=wp.mat44, device=device),
                wp.array(column_matrices(np.concatenate([skel.joint_bind_inverse] * meshes)), dtype=wp.mat44, device=device),
                wp.array(np.repeat(np.arange(meshes, dtype=np.int32), n), dtype=wp.int32, device=device), meshes, 1e-6],
        outputs=[real, dual, stretch, flag], device=device,
    )
    sign = np.where(np.sum(real.numpy()[:n] * real_ref, axis=1) < 0, -1.0, 1.0)[:, None]
    np.testing.assert_allclose(real.numpy()[:n] * sign, real_ref, rtol=EXACT, atol=KERNEL_ATOL)
    np.testing.assert_allclose(dual.numpy()[:n] * sign, dual_ref, rtol=EXACT, atol=KERNEL_ATOL)
    np.testing.assert_allclose(stretch.numpy()[:n], stretch_ref, rtol=EXACT, atol=KERNEL_ATOL)
    assert bool(flag.numpy()[0]) == any_ref == scale
    # The bind pose: identity rotations (up to sign), no translation, no stretch.
    np.testing.assert_allclose(np.abs(real.numpy()[n:]), np.tile([0, 0, 0, 1.0], (n, 1)), rtol=EXACT, atol=KERNEL_ATOL)
    np.testing.assert_allclose(dual.numpy()[n:], 0.0, rtol=EXACT, atol=KERNEL_ATOL)
    assert flag.numpy()[1] == 0


# -- groups of meshes (issue 14, item 3): several meshes' vertices and joints one after another ----------

GROUP_SIZES = (150, 250)
"""Vertices of the two meshes of a group in the tests below (uneven, so the ranges are not symmetric)."""


def _group_vertex_mesh() -> np.ndarray:
    """The mesh of each vertex of a two-mesh group, (n,) int32."""
    return np.repeat(np.arange(len(GROUP_SIZES), dtype=np.int32), GROUP_SIZES)


def test_skin_lbs_kernel_moves_each_mesh_of_a_group_by_its_own_transform(device):
    """Verify LBS over a two-mesh group (mesh 1's joints after mesh 0's in each frame's rows) equals the
    reference per mesh, each mesh through its own output transform at each frame of a 2-frame block."""
    rng = np.random.default_rng(40)
    n, joints, k, frames = sum(GROUP_SIZES), (5, 4), 3, 2
    vertex_mesh = _group_vertex_mesh()
    first_joint = np.array([0, joints[0]])[vertex_mesh]
    ji = (rng.integers(0, np.array(joints)[vertex_mesh][:, None], (n, k)) + first_joint[:, None]).astype(np.int32)
    jw = rng.uniform(0, 1, (n, k)).astype(np.float32)
    rest = rng.normal(size=(n, 3))
    slots = sum(joints) + 1
    skinning = np.stack([_random_affine(rng, slots, scale=True) for _ in range(frames)])
    output = _random_affine(rng, frames * 2).reshape(frames, 2, 4, 4)  # frame f, mesh m
    out = _launch_skin_lbs(device, rest, ji, jw, skinning, slots, output.reshape(-1, 4, 4), vertex_mesh, 2)
    for f in range(frames):
        for m in range(2):
            rows = vertex_mesh == m
            expected = linear_blend(rest[rows].astype(np.float32).astype(float), ji[rows], jw[rows].astype(float),
                                    skinning[f], output[f, m])
            np.testing.assert_allclose(out[f * n:(f + 1) * n][rows], expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)


def test_skin_dqs_kernel_takes_each_mesh_of_a_group_its_own_stretch_flag(device):
    """Verify DQS over a two-mesh group equals the reference per mesh with the stretch flag of its own
    (frame, mesh) entry: frame 0 stretches mesh 0 only, frame 1 mesh 1 only."""
    rng = np.random.default_rng(41)
    n, joints, k, frames = sum(GROUP_SIZES), 6, 3, 2
    vertex_mesh = _group_vertex_mesh()
    ji = (rng.integers(0, joints, (n, k)) + np.where(vertex_mesh == 1, joints, 0)[:, None]).astype(np.int32)
    jw = rng.uniform(0, 1, (n, k)).astype(np.float32)
    jw /= jw.sum(1, keepdims=True)
    rest = rng.normal(size=(n, 3))
    poses = [joint_dual_quaternions(_random_affine(rng, 2 * joints, scale=True)) for _ in range(frames)]
    flags = np.array([[1, 0], [0, 1]], np.int32)  # (frame, mesh)
    output = _random_affine(rng, frames * 2).reshape(frames, 2, 4, 4)
    out = _launch_skin_dqs(device, rest, ji, jw, poses, flags, 2 * joints, output.reshape(-1, 4, 4), vertex_mesh, 2)
    for f, (real, dual, stretch, _) in enumerate(poses):
        for m in range(2):
            rows = vertex_mesh == m
            expected = dual_quaternion_blend(rest[rows].astype(np.float32).astype(float), ji[rows], jw[rows].astype(float),
                                             real, dual, stretch, bool(flags[f, m]), output[f, m])
            np.testing.assert_allclose(out[f * n:(f + 1) * n][rows], expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)


@pytest.mark.parametrize("general", [False, True], ids=["rigid", "general"])
def test_deform_attachment_kernel_moves_each_mesh_of_a_group_by_its_own_transform(device, general):
    """Verify the attachment kernel over a two-mesh group (its bones and joints as one record) is the
    rigid reference per mesh, each mesh through its own output transform at each frame of a 2-frame block."""
    rng = np.random.default_rng(42)
    frames, n = 2, sum(GROUP_SIZES)
    data, inputs = _rigid_attachment_inputs(rng, n, 6, device, frames=frames)
    vertex_mesh = _group_vertex_mesh()
    output = _random_affine(rng, frames * 2).reshape(frames, 2, 4, 4)
    out = wp.empty(frames * n, dtype=wp.vec3, device=device)
    # The grouped forms of RIGID_KERNEL and GENERAL_KERNEL.
    kernel = make_deform_attachment_kernel(0, 0, general, True, True, general, general, general, True, True)
    wp.launch(kernel, dim=(frames, n),
              inputs=[0, *inputs[:-2], wp.array(vertex_mesh, dtype=wp.int32, device=device), 2,
                      wp.array(column_matrices(output.reshape(-1, 4, 4)), dtype=wp.mat44, device=device),
                      warp_mat44(np.eye(4))], outputs=[out], device=device)
    for f in range(frames):
        for m in range(2):
            rows = vertex_mesh == m
            expected = attachment_deform(data["vertex_bone"][rows], data["vertex_t"][rows], data["vertex_offset"][rows],
                                         data["head"][f].astype(np.float32).astype(float),
                                         data["tail"][f].astype(np.float32).astype(float), data["rotation"][f],
                                         output[f, m])
            np.testing.assert_allclose(out.numpy()[f * n:(f + 1) * n][rows], expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)


def test_compute_extent_part_kernel_stops_parts_at_mesh_boundaries(device):
    """Verify parts of uneven lengths (each mesh's parts from its own first point: 7 points, 4096 + 3, a
    single point) hold NumPy's bounds of exactly their points, per frame of a 2-frame block."""
    rng = np.random.default_rng(44)
    part_start = np.array([0, 7, 4103, 4106, 4107], np.int32)
    count = int(part_start[-1])
    points = (rng.normal(size=(2, count, 3)) * 10).astype(np.float32)
    parts = len(part_start) - 1
    low = wp.empty(2 * parts, dtype=wp.vec3, device=device)
    high = wp.empty(2 * parts, dtype=wp.vec3, device=device)
    wp.launch(compute_extent_part_kernel, dim=(2, parts),
              inputs=[0, wp.array(points.reshape(-1, 3), dtype=wp.vec3, device=device), count,
                      wp.array(part_start, dtype=wp.int32, device=device)], outputs=[low, high], device=device)
    for f in range(2):
        for k in range(parts):
            chunk = points[f, part_start[k]:part_start[k + 1]]
            np.testing.assert_array_equal(low.numpy()[f * parts + k], chunk.min(0))
            np.testing.assert_array_equal(high.numpy()[f * parts + k], chunk.max(0))
