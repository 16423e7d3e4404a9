"""Dual quaternion skinning where joints carry scale and shear: parity with UsdSkel's own dualQuaternion
skinning through usd-core, and the kernels against a NumPy reference of UsdSkel's algorithm
(``reference_dqs``).

The rigs' skinning transforms carry a glTF export's ~3e-5 departure from orthonormal (near the skeleton's
origin and far from it), a clearly non-rigid 1.3 scale with shear, a mirror (negative determinant), a
joint collapsed to a point (singular: UsdSkel's Factor fails), and stretch just below and above UsdSkel's
1e-6 threshold under weights that sum to 0.8 (where that threshold decides the result).
"""

import numpy as np
import pytest
import warp as wp
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt
from reference_dqs import usdskel_joint_dual_quaternions, usdskel_skin_points_dqs
from tolerances import HOST_ATOL, KERNEL_ATOL, KERNEL_RTOL, USDSKEL_PARITY_RELATIVE

from warpdeform import bake, make_deformer
from warpdeform.device import column_matrices, warp_mat44
from warpdeform.kernels.deform.skinning import make_skin_dqs_kernel
from warpdeform.kernels.rig.pose import pose_dual_quaternion_kernel
from warpdeform.rig import dual_quaternion_pose
from warpdeform.types import Skeleton, SkinnedMesh
from warpdeform.usd import author_skinned_stage

CASES = ("gltf", "gltf_far", "scale_shear", "mirrored", "collapsed", "below_threshold", "above_threshold")


def _rotation(axis, angle: float) -> np.ndarray:
    """Row-vector rotation matrix (p' = p R) about ``axis`` by ``angle`` radians."""
    axis = np.asarray(axis, dtype=np.float64)
    x, y, z = axis / np.linalg.norm(axis)
    c, s = np.cos(angle), np.sin(angle)
    column = np.array([
        [c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
        [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
        [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)],
    ])
    return column.T


def _shear(amount: float) -> np.ndarray:
    shear = np.eye(3)
    shear[1, 0] = amount
    shear[2, 1] = -0.6 * amount
    return shear


def _rig(case: str, seed: int = 0):
    """A five-joint chain along x bent at every joint, and 4-influence points around it.

    Returns:
        (skeleton, mesh, joint_skel): joint_skel the posed joint-to-skeleton transforms (5, 4, 4).
    """
    rng = np.random.default_rng(seed)
    count = 5
    offset = np.array([40.0, -25.0, 10.0]) if case == "gltf_far" else np.zeros(3)
    position = np.stack([np.arange(count, dtype=np.float64), np.zeros(count), np.zeros(count)], axis=1) + offset
    bind = np.repeat(np.eye(4)[None], count, axis=0)
    pose = np.repeat(np.eye(4)[None], count, axis=0)
    turn = np.eye(3)
    head = position[0].copy()
    for j in range(count):
        bind[j, :3, :3] = _rotation(rng.normal(size=3), rng.uniform(-0.4, 0.4))
        bind[j, 3, :3] = position[j]
        if j > 0:
            head = head + (position[j] - position[j - 1]) @ turn
            turn = _rotation(rng.normal(size=3), rng.uniform(0.5, 1.6)) @ turn
        pose[j, :3, :3] = bind[j, :3, :3] @ turn
        pose[j, 3, :3] = head
    # The non-rigid part, in the joint's own frame (applied before its rotation, row vectors).
    for j in range(count):
        if case in ("gltf", "gltf_far"):
            bind[j, :3, :3] = (np.eye(3) + 3e-5 * rng.uniform(-1, 1, (3, 3))) @ bind[j, :3, :3]
        elif case == "scale_shear":
            bind[j, :3, :3] = _shear(0.2) @ bind[j, :3, :3]
            pose[j, :3, :3] = np.diag([1.3, 0.9, 1.1 + 0.05 * j]) @ _shear(0.35) @ pose[j, :3, :3]
        elif case == "mirrored" and j in (1, 3):
            pose[j, :3, :3] = np.diag([-1.2, 1.0, 0.9]) @ _shear(0.1) @ pose[j, :3, :3]
        elif case == "collapsed":
            if j == 3:
                pose[j, :3, :3] = 1e-4 * pose[j, :3, :3]  # det 1e-12 < 1e-10: UsdSkel's Factor fails
            elif j == 1:
                pose[j, :3, :3] = np.diag([1.2, 1.0, 1.0]) @ pose[j, :3, :3]
        elif case == "below_threshold":
            pose[j, :3, :3] = (np.eye(3) + 4e-7 * rng.uniform(-1, 1, (3, 3))) @ pose[j, :3, :3]
        elif case == "above_threshold":
            pose[j, :3, :3] = (np.eye(3) + 3e-6 * rng.uniform(-1, 1, (3, 3))) @ pose[j, :3, :3]
    skeleton = Skeleton(
        path="/Rig/Skeleton",
        joint_names=["/".join(f"j{k}" for k in range(j + 1)) for j in range(count)],
        joint_parent=np.arange(-1, count - 1, dtype=np.int32),
        joint_bind=bind,
    )
    n = 2000
    along = rng.uniform(-0.5, count - 0.5, n)
    around = rng.normal(size=(n, 2)) * 0.3
    points = np.stack([along, around[:, 0], around[:, 1]], axis=1) + offset
    near = np.argsort(np.abs(along[:, None] - np.arange(count)[None]), axis=1)[:, :4]
    weight = np.exp(-4.0 * (along[:, None] - near) ** 2)
    weight /= weight.sum(axis=1, keepdims=True)
    if case in ("below_threshold", "above_threshold"):
        weight *= 0.8  # as authored: UsdSkel does not renormalise, so the scale blend's switch shows
    mesh = SkinnedMesh(
        path="/Rig/Skin",
        points=points.astype(np.float32),
        face_vertex_counts=np.zeros(0, np.int32),
        face_vertex_indices=np.zeros(0, np.int32),
        left_handed=False,
        geom_bind=np.eye(4),
        joint_indices=near.astype(np.int32),
        joint_weights=weight.astype(np.float32),
    )
    return skeleton, mesh, pose


def _diagonal(points: np.ndarray) -> float:
    return float(np.linalg.norm(points.max(0) - points.min(0)))


def _usdskel_dqs(skeleton: Skeleton, mesh: SkinnedMesh, joint_skel: np.ndarray) -> np.ndarray:
    """UsdSkel.SkinPoints(dualQuaternion) of the mesh at this pose (skeleton space, identity geomBind)."""
    xforms = Vt.Matrix4dArray([Gf.Matrix4d(m.tolist()) for m in skeleton.joint_bind_inverse @ joint_skel])
    points = Vt.Vec3fArray.FromNumpy(mesh.points)
    assert UsdSkel.SkinPoints(UsdSkel.Tokens.dualQuaternion, Gf.Matrix4d(1.0), xforms,
                              Vt.IntArray.FromNumpy(mesh.joint_indices.ravel()),
                              Vt.FloatArray.FromNumpy(mesh.joint_weights.ravel()), mesh.joint_indices.shape[1], points)
    return np.array(points, dtype=np.float64)


def _xyzw(quaternions_wxyz: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.roll(quaternions_wxyz, -1, axis=1))


@pytest.mark.parametrize("case", CASES)
def test_reference_is_usdskel(case):
    """Verify the NumPy reference of UsdSkel's algorithm reproduces UsdSkel.SkinPoints on every rig."""
    skeleton, mesh, pose = _rig(case)
    expected = _usdskel_dqs(skeleton, mesh, pose)
    ours = usdskel_skin_points_dqs(mesh.points, skeleton.joint_bind_inverse @ pose, mesh.joint_indices, mesh.joint_weights)
    assert np.abs(ours - expected).max() <= USDSKEL_PARITY_RELATIVE * _diagonal(expected)


@pytest.mark.parametrize("case", CASES)
def test_deformer_matches_usdskel(device, case):
    """Verify the dqs deformer equals UsdSkel's dual quaternion skinning within 1e-5 of the diagonal."""
    skeleton, mesh, pose = _rig(case)
    expected = _usdskel_dqs(skeleton, mesh, pose)
    deformer = make_deformer("dqs", skeleton, mesh, device=device)
    deformer.deform(pose)
    ours = deformer.download().astype(np.float64)
    assert np.abs(ours - expected).max() <= USDSKEL_PARITY_RELATIVE * _diagonal(expected)


@pytest.mark.parametrize("case", CASES)
def test_pose_kernel_matches_reference(device, case):
    """Verify the pose kernel's dual quaternions, scale matrices and scale flag against the reference's
    factorisation (the host's dual_quaternion_pose too)."""
    skeleton, _, pose = _rig(case)
    xforms = skeleton.joint_bind_inverse @ pose
    real_ref, dual_ref, scale_ref, has_scale_ref = usdskel_joint_dual_quaternions(xforms)
    real_ref, dual_ref = _xyzw(real_ref), _xyzw(dual_ref)
    stretch_ref = np.swapaxes(scale_ref, -1, -2)  # column vectors
    n = skeleton.joint_count
    real = wp.empty(n, dtype=wp.quatd, device=device)
    dual = wp.empty(n, dtype=wp.quatd, device=device)
    stretch = wp.empty(n, dtype=wp.mat33, device=device)
    flag = wp.zeros(1, dtype=wp.int32, device=device)
    wp.launch(
        pose_dual_quaternion_kernel, dim=(1, n),
        inputs=[wp.array(np.ascontiguousarray(np.swapaxes(pose, -1, -2)), dtype=wp.mat44d, device=device),
                wp.array(np.ascontiguousarray(np.swapaxes(skeleton.joint_bind_inverse, -1, -2)), dtype=wp.mat44d,
                         device=device), wp.zeros(n, dtype=wp.int32, device=device), 1, 1e-6],
        outputs=[real, dual, stretch, flag], device=device,
    )
    host = dual_quaternion_pose(xforms)
    for name, (r, d, s, f) in {"kernel": (real.numpy(), dual.numpy(), stretch.numpy(), bool(flag.numpy()[0])),
                               "host": host}.items():
        sign = np.where(np.sum(r * real_ref, axis=1) < 0, -1.0, 1.0)[:, None]
        np.testing.assert_allclose(r * sign, real_ref, rtol=0, atol=HOST_ATOL, err_msg=name)
        np.testing.assert_allclose(d * sign, dual_ref, rtol=0, atol=HOST_ATOL, err_msg=name)
        np.testing.assert_allclose(s, stretch_ref, rtol=KERNEL_RTOL, atol=KERNEL_ATOL, err_msg=name)
        assert f == has_scale_ref, name
    assert has_scale_ref == (case != "below_threshold")  # each rig is on the side of UsdSkel's switch it means


@pytest.mark.parametrize("case", CASES)
def test_skin_kernel_matches_reference(device, case):
    """Verify the vertex kernel, given the reference's joint dual quaternions and scales, skins as the
    reference (scale blend in float32 before a float64 dual quaternion blend)."""
    skeleton, mesh, pose = _rig(case)
    xforms = skeleton.joint_bind_inverse @ pose
    real, dual, scale, has_scale = usdskel_joint_dual_quaternions(xforms)
    expected = usdskel_skin_points_dqs(mesh.points, xforms, mesh.joint_indices, mesh.joint_weights).astype(np.float64)
    out = wp.empty(mesh.point_count, dtype=wp.vec3, device=device)
    wp.launch(
        make_skin_dqs_kernel(False), dim=mesh.point_count,
        inputs=[0, wp.array(mesh.points, dtype=wp.vec3, device=device),
                wp.array(mesh.joint_indices, dtype=wp.int32, device=device),
                wp.array(mesh.joint_weights, dtype=float, device=device),
                wp.array(_xyzw(real), dtype=wp.quatd, device=device), wp.array(_xyzw(dual), dtype=wp.quatd, device=device),
                wp.array(np.ascontiguousarray(np.swapaxes(scale, -1, -2)), dtype=wp.mat33, device=device),
                wp.array([int(has_scale)], dtype=wp.int32, device=device), len(real),
                wp.zeros(mesh.point_count, dtype=wp.int32, device=device), 1,
                wp.array(column_matrices(np.eye(4)[None]), dtype=wp.mat44, device=device), warp_mat44(np.eye(4))],
        outputs=[out], device=device,
    )
    np.testing.assert_allclose(out.numpy(), expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)


def _scaled_stage(path: str) -> None:
    """A UsdSkel chain whose bind transforms carry shear and a glTF export's 3e-5 noise and whose
    animation scales joints non-uniformly (shear in skeleton space below a rotated, scaled parent)."""
    skeleton, mesh, _ = _rig("gltf")
    rng = np.random.default_rng(7)
    bind = skeleton.joint_bind.copy()
    for j in range(len(bind)):
        bind[j, :3, :3] = _shear(0.15 * (j % 2)) @ bind[j, :3, :3]
    rest_local = np.repeat(np.eye(4)[None], len(bind), axis=0)
    rest_local[0, 3, :3] = bind[0, 3, :3]
    rest_local[1:, 3, 0] = 1.0
    times = np.arange(1.0, 5.0)
    frames = len(times)
    rotations = np.zeros((frames, len(bind), 4))
    rotations[..., 3] = 1.0
    scales = np.ones((frames, len(bind), 3))
    for f in range(1, frames):
        axis = rng.normal(size=(len(bind), 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        half = 0.5 * rng.uniform(0.3, 1.2, len(bind))
        rotations[f, :, :3] = axis * np.sin(half)[:, None]
        rotations[f, :, 3] = np.cos(half)
        scales[f] = [[1.3, 0.8, 1.1], [1.0, 1.25, 0.9], [0.85, 1.0, 1.2], [1.1, 1.1, 0.7], [1.0, 1.0, 1.0]][: len(bind)]
    author_skinned_stage(
        path,
        root_name="Rig",
        joint_names=skeleton.joint_names,
        joint_bind=bind,
        joint_rest_local=rest_local,
        meshes=[{"name": "Skin", "points": mesh.points, "face_vertex_counts": [3],
                 "face_vertex_indices": [0, 1, 2], "joint_indices": mesh.joint_indices,
                 "joint_weights": mesh.joint_weights}],
        animation={"times": times, "translations": np.repeat(rest_local[None, :, 3, :3], frames, axis=0),
                   "rotations": rotations, "scales": scales},
        time_range=(1.0, float(frames)),
    )


def test_bake_dqs_of_scaled_stage_matches_usdskel(tmp_path):
    """Verify ``bake --method dqs`` of a usd-core stage whose joints carry scale and shear equals UsdSkel's
    dual quaternion skinning of it at every time code, within 1e-5 of the diagonal."""
    source = str(tmp_path / "scaled.usda")
    _scaled_stage(source)
    output = str(tmp_path / "scaled.baked.usda")
    bake(source, output, method="dqs", device="cpu")
    stage, baked = Usd.Stage.Open(source), Usd.Stage.Open(output)
    skel_cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/Rig"))
    skel_cache.Populate(root, Usd.PrimDefaultPredicate)
    (binding,) = skel_cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    skel_query = skel_cache.GetSkelQuery(binding.GetSkeleton())
    (query,) = binding.GetSkinningTargets()
    rest = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/Rig/Skin")).GetPointsAttr().Get(), dtype=np.float64)
    attr = UsdGeom.Mesh(baked.GetPrimAtPath("/Rig/Skin")).GetPointsAttr()
    times = attr.GetTimeSamples()
    assert len(times) == 4
    worst = 0.0
    for time in times:
        xforms = skel_query.ComputeSkinningTransforms(time)
        indices, weights = query.ComputeJointInfluences(time)
        points = Vt.Vec3fArray(UsdGeom.Mesh(stage.GetPrimAtPath("/Rig/Skin")).GetPointsAttr().Get(time))
        assert UsdSkel.SkinPoints(UsdSkel.Tokens.dualQuaternion, query.GetGeomBindTransform(time), xforms, indices,
                                  weights, query.GetNumInfluencesPerComponent(), points)
        worst = max(worst, np.abs(np.array(attr.Get(time), dtype=np.float64) - np.array(points, dtype=np.float64)).max())
    assert worst <= USDSKEL_PARITY_RELATIVE * _diagonal(rest)
