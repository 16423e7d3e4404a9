"""The window's VTK camera and the stroke document's :class:`~warpdeform.sketch.SketchCamera`, both ways.

VTK's display coordinates have their origin at the bottom-left and pixel ``i`` spans ``[i, i + 1)``; the
document's pixels have their origin at the top-left, y down, pixel centres at +0.5 (SKETCH.md section 1).
So a mouse event at integer display position ``(x, y)`` is the document pixel
``(x + 0.5, H - y - 0.5)``, and a continuous display point ``(X, Y)`` is ``(X, H - Y)``.

The VTK camera's view angle is vertical (``UseHorizontalViewAngle`` off), pixels are square, and the
window centre ``(wx, wy)`` (VTK moves the view window by it, so the principal point moves the other way:
``cx = (1 - wx) W / 2``, ``cy = (1 + wy) H / 2``) gives the principal point.
"""

from __future__ import annotations

import math

import numpy as np

from warpdeform.errors import InputError
from warpdeform.sketch.camera import SketchCamera

__all__ = ["SQUARE_PIXEL_RTOL", "apply_sketch_camera", "display_to_pixels", "event_to_pixel", "pixels_to_display",
           "sketch_camera_from_vtk"]

SQUARE_PIXEL_RTOL = 1e-6
"""A camera shown in the window must have ``fx == fy`` within this relative tolerance (VTK draws square
pixels)."""


def event_to_pixel(x: int, y: int, height: int) -> np.ndarray:
    """(2,) document pixel of the centre of display pixel ``(x, y)`` (a mouse event's position)."""
    return np.array([x + 0.5, height - y - 0.5], dtype=np.float64)


def pixels_to_display(pixels, height: int) -> np.ndarray:
    """(n, 2) continuous display coordinates of document pixels (n, 2)."""
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    return np.stack([pixels[:, 0], height - pixels[:, 1]], axis=1)


def display_to_pixels(display, height: int) -> np.ndarray:
    """Inverse of :func:`pixels_to_display`."""
    return pixels_to_display(display, height)


def sketch_camera_from_vtk(camera, size) -> SketchCamera:
    """The :class:`SketchCamera` of a ``vtkCamera`` drawing into a ``size`` = (width, height) window."""
    width, height = int(size[0]), int(size[1])
    position = np.array(camera.GetPosition(), dtype=np.float64)
    forward = np.array(camera.GetDirectionOfProjection(), dtype=np.float64)
    forward /= np.linalg.norm(forward)
    up = np.array(camera.GetViewUp(), dtype=np.float64)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    matrix = np.eye(4)
    matrix[:3, 0], matrix[:3, 1], matrix[:3, 2], matrix[:3, 3] = right, up, -forward, position
    wx, wy = camera.GetWindowCenter()
    cx, cy = (1.0 - wx) / 2.0 * width, (1.0 + wy) / 2.0 * height
    near, far = camera.GetClippingRange()
    if camera.GetParallelProjection():
        focal = (height / 2.0) / camera.GetParallelScale()
        return SketchCamera(width, height, focal, focal, cx, cy, camera_to_world=matrix, projection="orthographic",
                            near=float(near), far=float(far))
    focal = (height / 2.0) / math.tan(math.radians(camera.GetViewAngle()) / 2.0)
    return SketchCamera(width, height, focal, focal, cx, cy, camera_to_world=matrix, near=float(near), far=float(far))


def apply_sketch_camera(camera, sketch: SketchCamera, *, distance: float = 1.0) -> None:
    """Point a ``vtkCamera`` as ``sketch`` (window of the same size); the focal point lies ``distance``
    scene units ahead. Clipping is left to the renderer (``ResetCameraClippingRange``).

    Raises:
        InputError: ``sketch`` has non-square pixels (``fx != fy``), which VTK cannot draw."""
    if abs(sketch.fx / sketch.fy - 1.0) > SQUARE_PIXEL_RTOL:
        raise InputError(f"camera: fx {sketch.fx:g} and fy {sketch.fy:g} px differ; the viewer draws square pixels")
    matrix = np.asarray(sketch.camera_to_world, dtype=np.float64)
    position, up, back = matrix[:3, 3], matrix[:3, 1], matrix[:3, 2]
    camera.SetPosition(*position)
    camera.SetFocalPoint(*(position - back * distance))
    camera.SetViewUp(*up)
    camera.SetWindowCenter(1.0 - 2.0 * sketch.cx / sketch.width, 2.0 * sketch.cy / sketch.height - 1.0)
    if sketch.perspective:
        camera.ParallelProjectionOff()
        camera.SetViewAngle(math.degrees(2.0 * math.atan((sketch.height / 2.0) / sketch.fy)))
    else:
        camera.ParallelProjectionOn()
        camera.SetParallelScale((sketch.height / 2.0) / sketch.fy)
