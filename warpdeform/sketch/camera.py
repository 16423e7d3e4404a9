"""The sketch camera: pinhole or orthographic intrinsics plus a camera-to-world matrix (SKETCH.md section 1).

Conventions (binding, SKETCH.md section 1):

- the camera looks down its local -Z axis with +Y up; ``camera_to_world`` is a column-vector matrix
  (``x_world = camera_to_world @ x_cam``), float64;
- pixels: origin at the image's top-left corner, +x right, +y down; pixel (i, j) has its centre at
  (i + 0.5, j + 0.5); stroke coordinates are floats in pixels;
- view depth ``d = -z_cam`` (> 0 in front of the camera);
- perspective: ``u = cx + fx * x_c / d``, ``v = cy - fy * y_c / d`` (fx, fy in pixels);
- orthographic: ``u = cx + fx * x_c``, ``v = cy - fy * y_c`` (fx, fy in pixels per scene unit, so the
  view covers ``width / fx`` by ``height / fy`` scene units: :attr:`SketchCamera.ortho_extent`);
- pixel rays: perspective rays start at the camera position with direction
  ``R @ normalize(((u - cx) / fx, -(v - cy) / fy, -1))``; orthographic rays share the direction
  ``R @ (0, 0, -1)`` and start on the camera's z = 0 plane at ``((u - cx) / fx, -(v - cy) / fy, 0)``.

Everything here is host-side float64 NumPy; :mod:`warpdeform.sketch.gbuffer` carries the camera to the
device. Reading a USD camera prim is :func:`warpdeform.usd.camera.read_camera`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from warpdeform.errors import InputError

__all__ = ["PROJECTIONS", "SketchCamera"]

PROJECTIONS = ("perspective", "orthographic")
"""The projections a :class:`SketchCamera` supports."""


def _rows(values, columns: int, what: str) -> np.ndarray:
    """``values`` as an (n, columns) float64 array (a single row is accepted and kept 2-D)."""
    array = np.asarray(values, dtype=np.float64)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != columns:
        raise InputError(f"{what}: expected shape (n, {columns}), got {np.shape(values)}")
    return array


@dataclass(frozen=True)
class SketchCamera:
    """A camera for sketching: image size, intrinsics, camera-to-world pose, projection and clipping.

    Attributes:
        width: image width in pixels.
        height: image height in pixels.
        fx: horizontal focal length in pixels (perspective) or pixels per scene unit (orthographic).
        fy: vertical focal length, as ``fx``.
        cx: principal point x in pixels (``width / 2`` for a centred camera).
        cy: principal point y in pixels, measured down from the top (``height / 2`` centred).
        camera_to_world: (4, 4) float64, column-vector, rigid (rotation and translation only).
        projection: ``"perspective"`` or ``"orthographic"``.
        near: near clipping distance, view depth (scene units, > 0 for perspective).
        far: far clipping distance, view depth (scene units, > near).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    camera_to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    projection: str = "perspective"
    near: float = 0.01
    far: float = 1.0e6

    def __post_init__(self):
        matrix = np.array(self.camera_to_world, dtype=np.float64)
        if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
            raise InputError(f"camera_to_world: expected a finite (4, 4) matrix, got shape {matrix.shape}")
        matrix.setflags(write=False)  # a frozen camera: nobody edits the pose behind its back
        object.__setattr__(self, "camera_to_world", matrix)
        if self.projection not in PROJECTIONS:
            raise InputError(f"projection: {self.projection!r} is not one of {', '.join(PROJECTIONS)}")
        if int(self.width) < 1 or int(self.height) < 1:
            raise InputError(f"image size: {self.width}x{self.height} pixels, expected at least 1x1")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        for name in ("fx", "fy", "cx", "cy", "near", "far"):
            value = float(getattr(self, name))
            if not np.isfinite(value):
                raise InputError(f"{name}: {value} is not finite")
            object.__setattr__(self, name, value)
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"focal lengths: fx={self.fx}, fy={self.fy}, expected > 0")
        if not self.far > self.near or (self.perspective and self.near <= 0):
            raise InputError(f"clipping range: near={self.near}, far={self.far}, expected 0 < near < far")

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_intrinsics(
        cls,
        width: int,
        height: int,
        fx: float,
        fy: float,
        cx: float | None = None,
        cy: float | None = None,
        *,
        camera_to_world=None,
        projection: str = "perspective",
        near: float = 0.01,
        far: float = 1.0e6,
    ) -> SketchCamera:
        """A camera from explicit intrinsics (principal point default: the image centre) and a
        column-vector (4, 4) camera-to-world matrix (default: identity, at the origin looking down -Z)."""
        return cls(
            width=width,
            height=height,
            fx=fx,
            fy=fy,
            cx=width / 2.0 if cx is None else cx,
            cy=height / 2.0 if cy is None else cy,
            camera_to_world=np.eye(4) if camera_to_world is None else camera_to_world,
            projection=projection,
            near=near,
            far=far,
        )

    @classmethod
    def look_at(
        cls,
        eye,
        target,
        up=(0.0, 1.0, 0.0),
        fov: float = np.pi / 3.0,
        size: tuple[int, int] = (640, 480),
        *,
        projection: str = "perspective",
        ortho_height: float | None = None,
        near: float = 0.01,
        far: float = 1.0e6,
    ) -> SketchCamera:
        """A centred camera at ``eye`` looking at ``target`` with ``up`` towards the image's top.

        Args:
            eye: (3,) camera position, scene units.
            target: (3,) point on the optical axis.
            up: (3,) approximate up direction (not parallel to target - eye).
            fov: vertical field of view in radians (perspective).
            size: (width, height) in pixels.
            projection: ``"perspective"`` or ``"orthographic"``.
            ortho_height: orthographic only: the view's height in scene units (default: the height
                the perspective view would cover at the target's distance).
            near, far: clipping range, view depth.
        """
        eye = np.asarray(eye, dtype=np.float64)
        forward = np.asarray(target, dtype=np.float64) - eye
        distance = np.linalg.norm(forward)
        if distance == 0:
            raise InputError("look_at: eye and target coincide")
        forward /= distance
        right = np.cross(forward, np.asarray(up, dtype=np.float64))
        if np.linalg.norm(right) < 1e-12:
            raise InputError("look_at: up is parallel to the viewing direction")
        right /= np.linalg.norm(right)
        true_up = np.cross(right, forward)
        matrix = np.eye(4)
        # Columns are the camera's axes in world space: +X right, +Y up, +Z backwards (it looks down -Z).
        matrix[:3, 0], matrix[:3, 1], matrix[:3, 2], matrix[:3, 3] = right, true_up, -forward, eye
        width, height = int(size[0]), int(size[1])
        if projection == "orthographic":
            extent = 2.0 * distance * np.tan(fov / 2.0) if ortho_height is None else float(ortho_height)
            focal = height / extent
        else:
            focal = height / (2.0 * np.tan(fov / 2.0))
        return cls.from_intrinsics(width, height, focal, focal, camera_to_world=matrix, projection=projection,
                                   near=near, far=far)

    # ------------------------------------------------------------------ derived values

    @property
    def perspective(self) -> bool:
        return self.projection == "perspective"

    @property
    def world_to_camera(self) -> np.ndarray:
        """(4, 4) float64 inverse of :attr:`camera_to_world`."""
        return np.linalg.inv(self.camera_to_world)

    @property
    def position(self) -> np.ndarray:
        """(3,) camera position in world space."""
        return self.camera_to_world[:3, 3].copy()

    @property
    def forward(self) -> np.ndarray:
        """(3,) unit viewing direction in world space (the camera's -Z axis)."""
        axis = -self.camera_to_world[:3, 2]
        return axis / np.linalg.norm(axis)

    @property
    def ortho_extent(self) -> tuple[float, float]:
        """Orthographic view size (width, height) in scene units: ``(width / fx, height / fy)``."""
        return self.width / self.fx, self.height / self.fy

    @property
    def intrinsic_matrix(self) -> np.ndarray:
        """(3, 3) float64 ``K`` with the y flip folded in: ``(u, v, 1) ~ K @ (x_c, y_c, -z_c)`` up to the
        perspective divide by ``-z_c`` (perspective) or exactly, with the last row (0, 0, 1) (orthographic:
        apply to ``(x_c, y_c, 1)``)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, -self.fy, self.cy], [0.0, 0.0, 1.0]])

    # ------------------------------------------------------------------ mappings

    def to_camera(self, points) -> np.ndarray:
        """World points (n, 3) as camera-space points (n, 3), float64."""
        points = _rows(points, 3, "points")
        matrix = self.world_to_camera
        return points @ matrix[:3, :3].T + matrix[:3, 3]

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Project world points.

        Args:
            points: (n, 3) world positions, scene units.

        Returns:
            pixels: (n, 2) float64 (u, v) in pixels (top-left origin, y down).
            depth: (n,) float64 view depth ``-z_cam`` (scene units); points behind a perspective camera
                (depth <= 0) project through the divide as they fall, so callers check depth.
        """
        camera_points = self.to_camera(points)
        depth = -camera_points[:, 2]
        if self.perspective:
            with np.errstate(divide="ignore", invalid="ignore"):
                x, y = camera_points[:, 0] / depth, camera_points[:, 1] / depth
        else:
            x, y = camera_points[:, 0], camera_points[:, 1]
        pixels = np.stack([self.cx + self.fx * x, self.cy - self.fy * y], axis=1)
        return pixels, depth

    def unproject(self, pixels, depth) -> np.ndarray:
        """World points (n, 3) at view ``depth`` (n,) under ``pixels`` (n, 2): the inverse of :meth:`project`."""
        pixels = _rows(pixels, 2, "pixels")
        depth = np.broadcast_to(np.asarray(depth, dtype=np.float64), (len(pixels),))
        x = (pixels[:, 0] - self.cx) / self.fx
        y = -(pixels[:, 1] - self.cy) / self.fy
        if self.perspective:
            x, y = x * depth, y * depth
        camera_points = np.stack([x, y, -depth], axis=1)
        return camera_points @ self.camera_to_world[:3, :3].T + self.camera_to_world[:3, 3]

    def rays(self, pixels) -> tuple[np.ndarray, np.ndarray]:
        """World rays through ``pixels`` (n, 2) (float positions; pixel centres are (i + 0.5, j + 0.5)).

        Returns:
            origins: (n, 3) float64; the camera position (perspective) or the pixel's point on the
                camera's z = 0 plane (orthographic).
            directions: (n, 3) float64 unit vectors. The view depth of ``origin + t * direction`` is
                ``t * dot(direction, forward)`` (perspective) or ``t`` (orthographic).
        """
        pixels = _rows(pixels, 2, "pixels")
        x = (pixels[:, 0] - self.cx) / self.fx
        y = -(pixels[:, 1] - self.cy) / self.fy
        rotation = self.camera_to_world[:3, :3]
        if self.perspective:
            camera_directions = np.stack([x, y, -np.ones_like(x)], axis=1)
            origins = np.broadcast_to(self.position, (len(pixels), 3)).copy()
        else:
            camera_directions = np.broadcast_to([0.0, 0.0, -1.0], (len(pixels), 3))
            origins = np.stack([x, y, np.zeros_like(x)], axis=1) @ rotation.T + self.camera_to_world[:3, 3]
        directions = camera_directions @ rotation.T
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        return origins, directions

    def pixel_centres(self) -> np.ndarray:
        """(height * width, 2) float64 centres of every pixel, row-major (y slowest), as the G-buffer stores them."""
        ys, xs = np.mgrid[0 : self.height, 0 : self.width]
        return np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1).astype(np.float64)
