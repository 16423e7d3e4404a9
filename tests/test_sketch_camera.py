"""Sketch camera: project / unproject / rays (SKETCH.md section 1) and USD camera prims, checked against Gf.Frustum."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom
from tolerances import EXACT, FRUSTUM_PIXEL_ATOL, HOST_ATOL

from warpdeform.errors import InputError
from warpdeform.sketch import SketchCamera
from warpdeform.usd import read_camera


def _camera_stage(*, projection="perspective", h_aperture=36.0, v_aperture=24.0, h_offset=1.5, v_offset=-0.8):
    """An in-memory stage with an animated /World/Cam (translate and rotate keyed at times 1 and 4)
    and an Xform /World/NotACamera."""
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.Xform.Define(stage, "/World")
    camera = UsdGeom.Camera.Define(stage, "/World/Cam")
    camera.CreateProjectionAttr(projection)
    camera.CreateFocalLengthAttr(35.0)
    camera.CreateHorizontalApertureAttr(h_aperture)
    camera.CreateVerticalApertureAttr(v_aperture)
    camera.CreateHorizontalApertureOffsetAttr(h_offset)
    camera.CreateVerticalApertureOffsetAttr(v_offset)
    camera.CreateClippingRangeAttr(Gf.Vec2f(0.5, 200.0))
    translate = camera.AddTranslateOp()
    rotate = camera.AddRotateXYZOp()
    translate.Set(Gf.Vec3d(1.0, 2.0, 10.0), 1.0)
    translate.Set(Gf.Vec3d(-2.0, 3.0, 12.0), 4.0)
    rotate.Set(Gf.Vec3f(-10.0, 20.0, 5.0), 1.0)
    rotate.Set(Gf.Vec3f(-25.0, 35.0, -5.0), 4.0)
    UsdGeom.Xform.Define(stage, "/World/NotACamera")
    return stage


def _points_in_view(count: int, seed: int = 0) -> np.ndarray:
    """World points around the origin, in front of the stage's camera at every keyed time."""
    return np.random.default_rng(seed).uniform(-3.0, 3.0, size=(count, 3))


def _frustum_pixels(gf_camera: Gf.Camera, points: np.ndarray, width: int, height: int):
    """Pixels and view depths of ``points`` by ``ComputeViewMatrix() * ComputeProjectionMatrix()`` (row
    vectors), NDC -> pixel as SKETCH.md section 1 says."""
    frustum = gf_camera.frustum
    view = np.array(frustum.ComputeViewMatrix())
    view_projection = np.array(frustum.ComputeViewMatrix() * frustum.ComputeProjectionMatrix())
    homogeneous = np.c_[points, np.ones(len(points))]
    clip = homogeneous @ view_projection
    ndc = clip[:, :3] / clip[:, 3:4]
    pixels = np.stack([(ndc[:, 0] + 1.0) / 2.0 * width, (1.0 - ndc[:, 1]) / 2.0 * height], axis=1)
    depth = -(homogeneous @ view)[:, 2]
    return pixels, depth


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
@pytest.mark.parametrize("time", [1.0, 2.5])
def test_usd_camera_matches_gf_frustum(projection, time):
    """Verify a USD camera prim (apertures with offsets, animated transform) projects as Gf.Frustum does."""
    stage = _camera_stage(projection=projection)
    width, height = 960, 640  # the aperture aspect 36 / 24: no conform
    camera = read_camera(stage, "/World/Cam", width, height, time=time)
    gf_camera = UsdGeom.Camera(stage.GetPrimAtPath("/World/Cam")).GetCamera(Usd.TimeCode(time))
    points = _points_in_view(200)
    expected_pixels, expected_depth = _frustum_pixels(gf_camera, points, width, height)
    pixels, depth = camera.project(points)
    assert camera.projection == projection
    assert (camera.near, camera.far) == (0.5, 200.0)
    assert np.all(expected_depth > 0)
    np.testing.assert_allclose(pixels, expected_pixels, rtol=EXACT, atol=FRUSTUM_PIXEL_ATOL)
    np.testing.assert_allclose(depth, expected_depth, rtol=EXACT, atol=HOST_ATOL)


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_usd_camera_conforms_by_fitting_horizontally(projection):
    """Verify a square image of a 3:2 aperture keeps the horizontal window and gets square pixels."""
    stage = _camera_stage(projection=projection)
    camera = read_camera(stage, "/World/Cam", 800, 800, time=1.0)
    gf_camera = UsdGeom.Camera(stage.GetPrimAtPath("/World/Cam")).GetCamera(Usd.TimeCode(1.0))
    # Fit horizontally: the vertical aperture follows the image aspect, offsets are kept.
    gf_camera.verticalAperture = gf_camera.horizontalAperture * 800 / 800
    points = _points_in_view(100, seed=1)
    expected_pixels, _ = _frustum_pixels(gf_camera, points, 800, 800)
    np.testing.assert_allclose(camera.project(points)[0], expected_pixels, rtol=EXACT, atol=FRUSTUM_PIXEL_ATOL)
    np.testing.assert_allclose(camera.fy, camera.fx, rtol=EXACT, atol=HOST_ATOL)
    unconformed = read_camera(stage, "/World/Cam", 960, 640, time=1.0)
    # The horizontal mapping is the prim's own, whatever the image height.
    np.testing.assert_allclose(camera.fx / 800, unconformed.fx / 960, rtol=EXACT, atol=HOST_ATOL)


@pytest.mark.parametrize("path, words", [("/World/Missing", "no camera prim"), ("/World/NotACamera", "Xform"),
                                         ("relative/Path", "no camera prim")])
def test_usd_camera_refuses_missing_or_other_prims(path, words):
    """Verify a missing or non-camera prim is one InputError line naming the prim."""
    with pytest.raises(InputError) as raised:
        read_camera(_camera_stage(), path, 640, 480)
    message = str(raised.value)
    assert path in message and words in message and "\n" not in message


def test_usd_camera_reads_a_file_path(tmp_path):
    """Verify a camera read through a USD file path equals the one read from the open stage."""
    path = str(tmp_path / "camera.usda")
    stage = _camera_stage()  # held: a stage dropped mid-expression takes its layer with it
    stage.GetRootLayer().Export(path)
    from_file = read_camera(path, "/World/Cam", 960, 640, time=2.5)
    from_stage = read_camera(stage, "/World/Cam", 960, 640, time=2.5)
    np.testing.assert_allclose(from_file.camera_to_world, from_stage.camera_to_world, rtol=EXACT, atol=HOST_ATOL)
    assert (from_file.fx, from_file.cx, from_file.cy) == (from_stage.fx, from_stage.cx, from_stage.cy)


def _cameras():
    """A perspective and an orthographic camera, off-centre principal points, a rotated pose."""
    pose = SketchCamera.look_at([3.0, 2.0, 8.0], [0.2, -0.1, 0.0], [0.1, 1.0, 0.0]).camera_to_world
    return [
        SketchCamera.from_intrinsics(640, 480, 700.0, 650.0, 300.0, 260.0, camera_to_world=pose),
        SketchCamera.from_intrinsics(640, 480, 80.0, 90.0, 330.0, 220.0, camera_to_world=pose,
                                     projection="orthographic"),
    ]


@pytest.mark.parametrize("camera", _cameras(), ids=["perspective", "orthographic"])
def test_unproject_inverts_project_and_rays_pass_through_points(camera):
    """Verify unproject(project(x)) = x and the ray through project(x) passes through x at x's depth."""
    points = np.random.default_rng(2).uniform(-2.0, 2.0, size=(300, 3))
    pixels, depth = camera.project(points)
    np.testing.assert_allclose(camera.unproject(pixels, depth), points, rtol=EXACT, atol=HOST_ATOL)
    origins, directions = camera.rays(pixels)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0, rtol=EXACT, atol=HOST_ATOL)
    t = np.einsum("ij,ij->i", points - origins, directions)
    np.testing.assert_allclose(origins + t[:, None] * directions, points, rtol=EXACT, atol=HOST_ATOL)
    # View depth along the ray: t * cos(angle to the axis) (1 for orthographic rays).
    np.testing.assert_allclose(t * (directions @ camera.forward), depth, rtol=EXACT, atol=HOST_ATOL)


def test_look_at_centres_the_target_with_up_on_top():
    """Verify look_at puts the target on the principal point and +up above it (smaller pixel y)."""
    camera = SketchCamera.look_at([0.0, 1.0, 5.0], [0.0, 1.0, 0.0], (0.0, 1.0, 0.0), np.pi / 2, (200, 100))
    pixels, depth = camera.project([[0.0, 1.0, 0.0], [0.0, 2.0, 0.0], [1.0, 1.0, 0.0]])
    np.testing.assert_allclose(pixels[0], [100.0, 50.0], rtol=EXACT, atol=HOST_ATOL)
    assert pixels[1, 1] < 50.0 and pixels[2, 0] > 100.0  # up is up, +x is right
    np.testing.assert_allclose(depth, 5.0, rtol=EXACT, atol=HOST_ATOL)
    # A 90 degree vertical field of view: the image's top edge is at 45 degrees.
    np.testing.assert_allclose(camera.fy, 50.0, rtol=EXACT, atol=HOST_ATOL)


def test_camera_refuses_bad_values():
    """Verify impossible intrinsics are one-line InputErrors."""
    for kwargs in ({"fx": 0.0}, {"projection": "fisheye"}, {"near": 2.0, "far": 1.0}):
        arguments = {"width": 64, "height": 48, "fx": 50.0, "fy": 50.0} | kwargs
        with pytest.raises(InputError):
            SketchCamera.from_intrinsics(**arguments)
