"""Reading a USD camera prim at a time as a :class:`~warpdeform.sketch.camera.SketchCamera` (SKETCH.md section 1).

``UsdGeom.Camera.GetCamera(time)`` gives the prim's ``Gf.Camera`` (focal length, apertures and their
offsets, clipping range, projection, and the prim's local-to-world transform at ``time``). Intrinsics
follow SKETCH.md section 1:

- perspective: ``fx = focalLength / horizontalAperture * W``, ``fy = focalLength / verticalAperture * H``;
- orthographic: the apertures are the view's size in tenths of a scene unit (``Gf.Camera.APERTURE_UNIT``),
  so ``fx = W / (0.1 * horizontalAperture)``, ``fy = H / (0.1 * verticalAperture)`` pixels per unit;
- both: ``cx = W / 2 - horizontalApertureOffset / horizontalAperture * W`` and
  ``cy = H / 2 + verticalApertureOffset / verticalAperture * H`` (pixel y points down, aperture y up).

**Window conform policy: fit horizontally.** When the image aspect ``W / H`` differs from the aperture
aspect, the horizontal aperture and both offsets are kept and the vertical aperture becomes
``horizontalAperture * H / W`` (CameraUtil's ``MatchHorizontally``), so pixels are square and the
horizontal field of view is the prim's. The camera-to-world matrix is the frustum's
``ComputeViewInverse()`` (rigid: position and rotation, any scale on the prim dropped), transposed to the
column-vector convention. The result matches ``Gf.Frustum.ComputeViewMatrix() * ComputeProjectionMatrix()``
of the (conformed) camera to round-off (``tests/test_sketch_camera.py``).

Imports ``pxr``, NumPy, ``warpdeform.errors``, ``warpdeform.usd.stage`` (:func:`open_stage`) and
``warpdeform.sketch.camera`` (pure NumPy).
"""

from __future__ import annotations

import math

import numpy as np
from pxr import Gf, Usd, UsdGeom

from warpdeform.errors import InputError
from warpdeform.sketch.camera import SketchCamera
from warpdeform.usd.stage import open_stage

__all__ = ["ASPECT_CONFORM_RTOL", "read_camera"]

ASPECT_CONFORM_RTOL = 1e-9
"""Image and aperture aspects closer than this (relative) count as equal: no conform."""


def _stage_of(stage) -> Usd.Stage:
    """A ``Usd.Stage`` from a stage, a :class:`~warpdeform.usd.stage.SkelStage` (its ``.stage``) or a path."""
    if isinstance(stage, Usd.Stage):
        return stage
    if isinstance(getattr(stage, "stage", None), Usd.Stage):
        return stage.stage
    if isinstance(stage, str):
        return open_stage(stage)
    raise InputError(f"camera: expected a Usd.Stage, SkelStage or path, got {type(stage).__name__}")


def read_camera(stage, prim_path: str, width: int, height: int, *, time: float | None = None) -> SketchCamera:
    """The camera prim ``prim_path`` at ``time`` as a :class:`SketchCamera` for a ``width`` x ``height`` image.

    Args:
        stage: a ``Usd.Stage``, a ``SkelStage`` or a USD file path.
        prim_path: the Camera prim's path.
        width, height: image size in pixels; the window is conformed to it by fitting horizontally.
        time: time code (None: the default time, i.e. un-animated values).

    Raises:
        InputError: one line naming the prim: no such prim, not a Camera, or a focal length, aperture or
            clipping range that is not finite and positive.
    """
    usd_stage = _stage_of(stage)
    path = str(prim_path)
    prim = usd_stage.GetPrimAtPath(path) if path.startswith("/") else Usd.Prim()
    if not prim or not prim.IsValid():
        raise InputError(f"{path}: no camera prim (no such prim on the stage)")
    if not prim.IsA(UsdGeom.Camera):
        raise InputError(f"{path}: is a {prim.GetTypeName() or 'typeless prim'}, not a Camera")
    time_code = Usd.TimeCode.Default() if time is None else Usd.TimeCode(float(time))
    camera = UsdGeom.Camera(prim).GetCamera(time_code)
    focal = float(camera.focalLength)
    h_aperture, v_aperture = float(camera.horizontalAperture), float(camera.verticalAperture)
    h_offset, v_offset = float(camera.horizontalApertureOffset), float(camera.verticalApertureOffset)
    clip = camera.clippingRange
    near, far = float(clip.min), float(clip.max)
    orthographic = camera.projection == Gf.Camera.Orthographic
    for name, value in (("horizontalAperture", h_aperture), ("verticalAperture", v_aperture)) + (
            () if orthographic else (("focalLength", focal),)):
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"{path}: {name} {value} is not a positive finite number")
    if not (math.isfinite(h_offset) and math.isfinite(v_offset)):
        raise InputError(f"{path}: aperture offsets ({h_offset}, {v_offset}) are not finite")
    if not (math.isfinite(near) and math.isfinite(far) and far > near and (orthographic or near > 0)):
        raise InputError(f"{path}: clippingRange ({near}, {far}) is not 0 < near < far")
    width, height = int(width), int(height)
    if width < 1 or height < 1:
        raise InputError(f"{path}: image size {width}x{height} pixels, expected at least 1x1")
    if abs((h_aperture / v_aperture) / (width / height) - 1.0) > ASPECT_CONFORM_RTOL:
        # Fit horizontally: the horizontal window (aperture and offset) is kept, the vertical one
        # takes the image's aspect about its own centre (the vertical offset is kept).
        v_aperture = h_aperture * height / width
    if orthographic:
        fx = width / (Gf.Camera.APERTURE_UNIT * h_aperture)
        fy = height / (Gf.Camera.APERTURE_UNIT * v_aperture)
    else:
        fx = focal / h_aperture * width
        fy = focal / v_aperture * height
    cx = width / 2.0 - h_offset / h_aperture * width
    cy = height / 2.0 + v_offset / v_aperture * height
    view_inverse = np.array(camera.frustum.ComputeViewInverse(), dtype=np.float64)
    return SketchCamera(
        width=width,
        height=height,
        fx=fx,
        fy=fy,
        cx=cx,
        cy=cy,
        camera_to_world=view_inverse.T,  # Gf is row-vector: transpose to x_world = M @ x_cam
        projection="orthographic" if orthographic else "perspective",
        near=near,
        far=far,
    )
