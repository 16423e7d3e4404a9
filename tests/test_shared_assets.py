"""Third-party UsdSkel characters (../shared/assets via WARPDEFORM_ASSETS): the asset lookup's policy,
parity, validation, rest pose."""

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdSkel, Vt
from shared_assets import ASSET_NAMES, ASSET_VARIABLE, asset_folder, asset_path
from tolerances import REST_POSE_RELATIVE, USDSKEL_PARITY_RELATIVE
from usd_checks import file_hash, skinning_targets, validation_issues

from warpdeform import SkelStage, bake, make_deformer


def usdskel_points(stage, mesh_path, time, method):
    """UsdSkel.SkinPoints of a mesh at ``time``, moved from skeleton space to the mesh's own space."""
    prim = stage.GetPrimAtPath(mesh_path)
    cache = UsdSkel.Cache()
    root = UsdSkel.Root.Find(prim)
    cache.Populate(root, Usd.TraverseInstanceProxies())
    for binding in cache.ComputeSkelBindings(root, Usd.TraverseInstanceProxies()):
        for query in binding.GetSkinningTargets():
            if query.GetPrim().GetPath() != prim.GetPath():
                continue
            skel_query = cache.GetSkelQuery(binding.GetSkeleton())
            xforms = skel_query.ComputeSkinningTransforms(time)
            if query.GetJointMapper() and not query.GetJointMapper().IsNull():
                xforms = query.GetJointMapper().RemapTransforms(xforms)
            indices, weights = query.ComputeJointInfluences(time)
            points = Vt.Vec3fArray(UsdGeom.Mesh(prim).GetPointsAttr().Get(time))
            if query.IsRigidlyDeformed():
                indices = Vt.IntArray(list(indices) * len(points))
                weights = Vt.FloatArray(list(weights) * len(points))
            token = UsdSkel.Tokens.classicLinear if method == "lbs" else UsdSkel.Tokens.dualQuaternion
            assert UsdSkel.SkinPoints(token, query.GetGeomBindTransform(time), xforms, indices, weights,
                                      query.GetNumInfluencesPerComponent(), points)
            xf = UsdGeom.XformCache(time)
            to_mesh = np.array(xf.GetLocalToWorldTransform(binding.GetSkeleton().GetPrim())) @ np.linalg.inv(
                np.array(xf.GetLocalToWorldTransform(prim)))
            return np.array(points, dtype=np.float64) @ to_mesh[:3, :3] + to_mesh[3, :3]
    raise AssertionError(f"{mesh_path} is not skinned")


def test_asset_lookup_skips_only_when_the_variable_is_unset(tmp_path, monkeypatch):
    """Verify the lookup skips when WARPDEFORM_ASSETS is unset, and fails when it is set but names no
    folder, or a folder where an expected asset is missing or renamed."""
    monkeypatch.delenv(ASSET_VARIABLE, raising=False)
    with pytest.raises(pytest.skip.Exception, match="is not set"):
        asset_path("CesiumMan.usdz")
    monkeypatch.setenv(ASSET_VARIABLE, str(tmp_path / "nowhere"))
    with pytest.raises(pytest.fail.Exception, match="is not a folder"):
        asset_path("CesiumMan.usdz")
    for name in ASSET_NAMES:
        (tmp_path / name.lower()).write_bytes(b"")  # every asset renamed
    monkeypatch.setenv(ASSET_VARIABLE, str(tmp_path))
    for name in ASSET_NAMES:
        with pytest.raises(pytest.fail.Exception, match=rf"{name} is missing.*{name.lower()}"):
            asset_path(name)
    (tmp_path / "CesiumMan.usdz").write_bytes(b"")
    assert asset_path("CesiumMan.usdz") == str(tmp_path / "CesiumMan.usdz")


def test_every_expected_asset_is_a_skinned_usd_stage():
    """Verify the asset folder holds each expected character and each opens with a SkelRoot and a skinned
    mesh (skips only when WARPDEFORM_ASSETS is unset)."""
    folder = asset_folder()
    assert {p.name for p in folder.glob("*.usdz")} >= set(ASSET_NAMES)
    for name in ASSET_NAMES:
        stage = Usd.Stage.Open(asset_path(name))
        roots = [prim for prim in stage.Traverse() if prim.IsA(UsdSkel.Root)]
        assert roots, name
        assert SkelStage(asset_path(name)).rigs[0].meshes, name


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_bake_matches_usdskel_at_every_time_code(shared_asset, method, tmp_path):
    """Verify lbs/dqs bakes equal UsdSkel.SkinPoints within 1e-5 x bbox diagonal at every time code."""
    output = str(tmp_path / "out.usdc")
    report = bake(shared_asset, output, method=method)
    source = Usd.Stage.Open(shared_asset)
    baked = Usd.Stage.Open(output)
    assert report.meshes
    worst = 0.0
    for mesh in report.meshes:
        rest = np.array(UsdGeom.Mesh(source.GetPrimAtPath(mesh["path"])).GetPointsAttr().Get(), dtype=np.float64)
        diag = np.linalg.norm(rest.max(0) - rest.min(0))
        attr = UsdGeom.Mesh(baked.GetPrimAtPath(mesh["path"])).GetPointsAttr()
        times = attr.GetTimeSamples()
        assert len(times) == report.sample_count
        for time in times:
            error = np.abs(np.array(attr.Get(time), dtype=np.float64) - usdskel_points(source, mesh["path"], time, method)).max()
            worst = max(worst, error / diag)
    assert worst <= USDSKEL_PARITY_RELATIVE


def test_bake_samples_every_frame_and_key(shared_asset, tmp_path):
    """Verify the bake samples the stage's frames (RiggedFigure: 2 keys, 31 frames)."""
    report = bake(shared_asset, str(tmp_path / "out.usdc"))
    stage = Usd.Stage.Open(shared_asset)
    frames = int(stage.GetEndTimeCode() - stage.GetStartTimeCode()) + 1
    assert report.sample_count == frames


@pytest.mark.parametrize("method", ["attach", "lbs", "dqs"])
def test_bake_validates_and_switches_skinning_off(shared_asset, method, tmp_path):
    """Verify every validator finds nothing new, UsdSkel skins nothing, and the input is unchanged."""
    before = file_hash(shared_asset)
    output = str(tmp_path / "out.usda")
    bake(shared_asset, output, method=method)
    assert validation_issues(output) - validation_issues(shared_asset) == set()
    assert skinning_targets(output) == []
    assert file_hash(shared_asset) == before


def test_attach_rest_pose_reproduces_each_asset(shared_asset):
    """Verify attachment deformation at the bind pose reproduces every mesh within 1e-6 of its diagonal."""
    source = SkelStage(shared_asset)
    assert source.rigs and all(rig.meshes for rig in source.rigs)
    for rig in source.rigs:
        for mesh in rig.meshes:
            deformer = make_deformer("attach", rig.skeleton, mesh, device="cpu")
            deformer.deform(rig.skeleton.joint_bind, np.linalg.inv(mesh.geom_bind))
            diag = np.linalg.norm(mesh.points.max(0) - mesh.points.min(0))
            assert np.abs(deformer.download() - mesh.points).max() <= REST_POSE_RELATIVE * diag
