"""The raster query: a G-buffer of the deformed mesh by ray casting, and stroke samples -> surface points
(SKETCH.md sections 5.2 and 5.4).

:class:`RasterQuery` owns the ``wp.Mesh`` (its BVH) of one triangle mesh. After each deformation,
:meth:`RasterQuery.update` writes the new points into the mesh's own point array in place and *refits* the
BVH (``wp.Mesh.refit``; the topology never changes, so no rebuild). :meth:`RasterQuery.render` ray-casts
one ray per pixel centre (:mod:`warpdeform.kernels.sketch.gbuffer`) into a :class:`GBuffer`, whose host
arrays are read back on demand. Queries on it:

- :meth:`GBuffer.lookup`: stroke samples (float pixels) -> :class:`SurfacePoints`: face, Warp
  barycentrics, position, view depth, hit mask, the face's vertex ids and, given a binding's
  ``vertex_bone``, the bones those vertices hang from. Two modes (SKETCH.md 5.4): ``"ray"`` (default)
  casts the exact sub-pixel ray through each float sample position against the mesh as it is now (no
  quantisation; the recommended form); ``"texel"`` reads the G-buffer entry of the pixel containing the
  sample (``floor(u), floor(v)``, the poster's texture lookup; a sample outside the image misses).
- :meth:`GBuffer.silhouette_pixels`: hit pixels next to a miss, or next to another face turned the other
  way relative to the view at no smaller depth (for the silhouette matching of the next issue).

CPU and CUDA run the same kernels; on the CPU the per-pixel kernels are split over threads
(:class:`warpdeform.device.RangeLaunch`). All host <-> device copies go through :mod:`warpdeform.device`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from warpdeform.arrays import unique_sorted
from warpdeform.device import Staging, as_device, launch_range, resolve_device, to_device, to_host, warp_mat44
from warpdeform.errors import InputError, WarpdeformError
from warpdeform.kernels.sketch.gbuffer import (
    BACKGROUND_DEPTH,
    DeviceCamera,
    find_silhouette_kernel,
    query_surface_kernel,
    render_gbuffer_kernel,
    render_pixel_face_kernel,
    sample_gbuffer_kernel,
)
from warpdeform.sketch.camera import SketchCamera

__all__ = ["BACKGROUND_DEPTH", "LOOKUP_MODES", "GBuffer", "RasterQuery", "SurfacePoints", "put_camera"]

LOOKUP_MODES = ("ray", "texel")
""":meth:`GBuffer.lookup` modes: exact sub-pixel ray cast, or the G-buffer texel containing the sample."""

BACKGROUND_DEPTH = float(BACKGROUND_DEPTH)


def put_camera(camera: SketchCamera) -> DeviceCamera:
    """The camera as the kernels read it (float32; the matrix as a column-vector ``wp.mat44``)."""
    record = DeviceCamera()
    record.width, record.height = camera.width, camera.height
    record.fx, record.fy, record.cx, record.cy = camera.fx, camera.fy, camera.cx, camera.cy
    # warp_mat44 takes USD's row-vector layout and transposes it back to column-vector.
    record.camera_to_world = warp_mat44(camera.camera_to_world.T)
    record.orthographic = int(not camera.perspective)
    record.near, record.far = camera.near, camera.far
    return record


@dataclass(frozen=True)
class SurfacePoints:
    """Surface points under stroke samples (SKETCH.md 5.4): topological (face, barycentrics), so they stay
    valid under any later deformation (:meth:`evaluate`). Rows of misses hold face -1, zeros, depth
    :data:`BACKGROUND_DEPTH` and vertex / bone -1.

    Attributes:
        pixels: (k, 2) float64 sample positions, pixels.
        face: (k,) int32 triangle id, -1 where the sample misses the mesh.
        barycentric: (k, 2) float32 Warp barycentrics (u, v): ``p = u v0 + v v1 + (1 - u - v) v2``.
        position: (k, 3) float32 world position, scene units.
        depth: (k,) float32 view depth ``-z_cam``.
        hit: (k,) bool, ``face >= 0``.
        face_vertex: (k, 3) int32 the face's vertex ids in index order.
        face_vertex_bone: (k, 3) int32 the bone each of those vertices is attached to (the binding's
            ``vertex_bone``), or None when no ``vertex_bone`` was given.
    """

    pixels: np.ndarray
    face: np.ndarray
    barycentric: np.ndarray
    position: np.ndarray
    depth: np.ndarray
    hit: np.ndarray
    face_vertex: np.ndarray
    face_vertex_bone: np.ndarray | None

    @property
    def attached_bones(self) -> np.ndarray:
        """Sorted unique bones touched by the hit samples' vertices (empty without ``vertex_bone``)."""
        if self.face_vertex_bone is None:
            return np.zeros(0, np.int32)
        bones = self.face_vertex_bone[self.hit].ravel()
        return unique_sorted(bones[bones >= 0]).astype(np.int32)

    def evaluate(self, points) -> np.ndarray:
        """(k, 3) float64 positions of the hit samples' (face, u, v) on a mesh with ``points`` (n, 3) and the
        same topology (NaN rows for misses): how a stroke's surface points follow a deformation."""
        points = np.asarray(points, dtype=np.float64)
        corners = points[np.maximum(self.face_vertex, 0)]
        u = self.barycentric[:, 0:1].astype(np.float64)
        v = self.barycentric[:, 1:2].astype(np.float64)
        positions = u * corners[:, 0] + v * corners[:, 1] + (1.0 - u - v) * corners[:, 2]
        positions[~self.hit] = np.nan
        return positions


class RasterQuery:
    """The ``wp.Mesh`` of one triangle mesh, refit after every deformation, and its G-buffer renders.

    Args:
        points: (n, 3) vertex positions (world space, scene units), NumPy or a ``wp.array`` of vec3.
        faces: (m, 3) int triangle vertex ids (polygons triangulated first).
        device: Warp device (None: Warp's default).
        bvh_constructor: ``wp.Mesh``'s BVH builder (None: Warp's default, SAH on CPU, LBVH on CUDA).

    Raises:
        InputError: faces not (m, 3), an index outside the points, or points not (n, 3) finite.
    """

    def __init__(self, points, faces, *, device=None, bvh_constructor: str | None = None):
        self.device = resolve_device(device)
        faces = np.asarray(faces)
        point_count = int(points.shape[0]) if isinstance(points, wp.array) else len(np.asarray(points))
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise InputError(f"faces: expected shape (m, 3) with m > 0, got {faces.shape}")
        if not np.issubdtype(faces.dtype, np.integer) or faces.min() < 0 or faces.max() >= point_count:
            raise InputError(f"faces: vertex ids must be integers from 0 to {point_count - 1}")
        self.point_count = point_count
        self.face_count = len(faces)
        self.faces = np.ascontiguousarray(faces, dtype=np.int32)
        self._staging = Staging(point_count, wp.vec3, self.device)
        self._write_points(points)
        self._indices = to_device(self.faces.ravel(), wp.int32, self.device)
        # The mesh keeps the staging array itself as its points: update() writes into it and refits.
        self.mesh = wp.Mesh(points=self._staging.array, indices=self._indices, bvh_constructor=bvh_constructor)
        self.revision = 0
        """How many times :meth:`update` has run (a :class:`GBuffer` remembers the revision it shows)."""
        self._last: GBuffer | None = None

    def _write_points(self, points) -> None:
        if isinstance(points, wp.array):
            if points.shape[0] != self.point_count:
                raise InputError(f"points: expected {self.point_count} points, got {points.shape[0]}")
            wp.copy(self._staging.array, points)
            return
        values = np.asarray(points, dtype=np.float64)
        if values.shape != (self.point_count, 3) or not np.all(np.isfinite(values)):
            raise InputError(f"points: expected finite shape ({self.point_count}, 3), got {values.shape}")
        self._staging.upload(values)

    def update(self, points) -> None:
        """Write the deformed ``points`` (n, 3) into the mesh in place and refit its BVH (no rebuild)."""
        self._write_points(points)
        self.mesh.refit()
        self.revision += 1

    def render(self, camera: SketchCamera, *, out: GBuffer | None = None) -> GBuffer:
        """Ray-cast the G-buffer of ``camera``'s image (one ray per pixel centre).

        Args:
            camera: the view.
            out: a G-buffer of the same image size to overwrite (no allocation), e.g. per frame.
        """
        if out is None:
            out = GBuffer(self, camera)
        else:
            out._reset(camera)
        launch_range(render_gbuffer_kernel, camera.width * camera.height, [self.mesh.id, out._device_camera],
                     [out.face_array, out.barycentric_array, out.depth_array, out.position_array,
                      out.normal_array], self.device)
        self._last = out
        return out

    def render_faces(self, camera: SketchCamera, out: wp.array | None = None) -> wp.array:
        """Only the per-pixel face ids ((height * width,) int32 device array, -1 = miss): the same rays as
        :meth:`render` without its other outputs (a benchmark peer, and a cheap coverage mask)."""
        count = camera.width * camera.height
        if out is None:
            out = wp.empty(count, dtype=wp.int32, device=self.device)
        launch_range(render_pixel_face_kernel, count, [self.mesh.id, put_camera(camera)], [out], self.device)
        return out

    def cast(self, camera: SketchCamera, pixels, *, vertex_bone=None) -> SurfacePoints:
        """Surface points under stroke samples by exact rays of ``camera`` against the mesh as it is now,
        without rendering a G-buffer (what :meth:`GBuffer.lookup`'s ``"ray"`` mode gives, for a few hundred
        samples instead of every pixel). Arguments as :meth:`GBuffer.lookup`."""
        return _surface_lookup(self, pixels, vertex_bone, query_surface_kernel, [self.mesh.id, put_camera(camera)])

    def _latest(self) -> GBuffer:
        if self._last is None:
            raise WarpdeformError("no G-buffer yet: call render(camera) first")
        return self._last

    def lookup(self, pixels, *, vertex_bone=None, mode: str = "ray") -> SurfacePoints:
        """:meth:`GBuffer.lookup` on the latest :meth:`render`."""
        return self._latest().lookup(pixels, vertex_bone=vertex_bone, mode=mode)

    def silhouette_pixels(self) -> np.ndarray:
        """:meth:`GBuffer.silhouette_pixels` of the latest :meth:`render`."""
        return self._latest().silhouette_pixels()


class GBuffer:
    """One render of a :class:`RasterQuery`: flat device buffers of ``height * width`` pixels (row-major,
    pixel (x, y) at ``y * width + x``) and their host arrays on demand, shaped (height, width, ...).

    Device arrays: ``face_array`` int32 (-1 = miss), ``barycentric_array`` vec2 (Warp u, v),
    ``depth_array`` float32 (view depth, :data:`BACKGROUND_DEPTH` = miss), ``position_array`` vec3
    (world), ``normal_array`` vec3 (unit geometric normal in the face's winding order, not flipped
    towards the viewer; zeros = miss).
    """

    def __init__(self, query: RasterQuery, camera: SketchCamera):
        self.query = query
        self.device = query.device
        count = camera.width * camera.height
        self.face_array = wp.empty(count, dtype=wp.int32, device=self.device)
        self.barycentric_array = wp.empty(count, dtype=wp.vec2, device=self.device)
        self.depth_array = wp.empty(count, dtype=float, device=self.device)
        self.position_array = wp.empty(count, dtype=wp.vec3, device=self.device)
        self.normal_array = wp.empty(count, dtype=wp.vec3, device=self.device)
        self._reset(camera)

    def _reset(self, camera: SketchCamera) -> None:
        if camera.width * camera.height != self.face_array.shape[0]:
            raise InputError(f"out: a G-buffer of {self.face_array.shape[0]} pixels cannot hold a "
                             f"{camera.width}x{camera.height} image")
        self.camera = camera
        self.width, self.height = camera.width, camera.height
        self._device_camera = put_camera(camera)
        self.revision = self.query.revision
        self._host: dict[str, np.ndarray] = {}

    def _read(self, name: str, array: wp.array, shape: tuple) -> np.ndarray:
        if name not in self._host:
            self._host[name] = to_host(array).reshape(shape)
        return self._host[name]

    @property
    def pixel_face(self) -> np.ndarray:
        """(height, width) int32 triangle id, -1 = miss."""
        return self._read("face", self.face_array, (self.height, self.width))

    @property
    def pixel_barycentric(self) -> np.ndarray:
        """(height, width, 2) float32 Warp barycentrics (u, v)."""
        return self._read("barycentric", self.barycentric_array, (self.height, self.width, 2))

    @property
    def view_depth(self) -> np.ndarray:
        """(height, width) float32 view depth ``-z_cam``, :data:`BACKGROUND_DEPTH` = miss."""
        return self._read("depth", self.depth_array, (self.height, self.width))

    @property
    def world_position(self) -> np.ndarray:
        """(height, width, 3) float32 world position of the hit, scene units."""
        return self._read("position", self.position_array, (self.height, self.width, 3))

    @property
    def pixel_normal(self) -> np.ndarray:
        """(height, width, 3) float32 unit geometric normal (face winding order)."""
        return self._read("normal", self.normal_array, (self.height, self.width, 3))

    @property
    def hit_mask(self) -> np.ndarray:
        """(height, width) bool, where a ray hit the mesh."""
        return self.pixel_face >= 0

    @property
    def stale(self) -> bool:
        """Whether the mesh was updated since this render."""
        return self.revision != self.query.revision

    def lookup(self, pixels, *, vertex_bone=None, mode: str = "ray") -> SurfacePoints:
        """Surface points under stroke samples.

        Args:
            pixels: (k, 2) float sample positions in pixels (SKETCH.md section 1).
            vertex_bone: (n,) int bone of each vertex (a binding's ``vertex_bone``), to report the bones
                the hit faces' vertices are attached to; None: ``face_vertex_bone`` is None.
            mode: ``"ray"`` (default): the exact ray through each float position, against the mesh as
                this render saw it (refused once the mesh was updated: render again); ``"texel"``: the
                G-buffer entry of the pixel containing the sample (``floor``), misses outside the image.

        Raises:
            InputError: pixels not (k, 2) finite, a vertex_bone of the wrong length, an unknown mode.
            WarpdeformError: ``"ray"`` on a stale render.
        """
        if mode not in LOOKUP_MODES:
            raise InputError(f"lookup mode: {mode!r} is not one of {', '.join(LOOKUP_MODES)}")
        if mode == "ray" and self.stale:
            raise WarpdeformError("lookup: the mesh was updated after this G-buffer was rendered; render again")
        if mode == "ray":
            return _surface_lookup(self.query, pixels, vertex_bone, query_surface_kernel,
                                   [self.query.mesh.id, self._device_camera])
        return _surface_lookup(self.query, pixels, vertex_bone, sample_gbuffer_kernel,
                               [self.query.mesh.id, self.width, self.height, self.face_array, self.barycentric_array,
                                self.depth_array, self.position_array])

    def silhouette_mask(self) -> np.ndarray:
        """(height, width) bool silhouette pixels (:mod:`warpdeform.kernels.sketch.gbuffer`'s rule: a hit pixel
        whose 4-neighbour inside the image misses, or shows another face turned the other way relative
        to the view at no smaller depth)."""
        if "silhouette" not in self._host:
            count = self.width * self.height
            mask = wp.empty(count, dtype=wp.int32, device=self.device)
            launch_range(find_silhouette_kernel, count,
                         [self._device_camera, self.face_array, self.depth_array, self.normal_array], [mask],
                         self.device)
            self._host["silhouette"] = to_host(mask).reshape(self.height, self.width).astype(bool)
        return self._host["silhouette"]

    def silhouette_pixels(self) -> np.ndarray:
        """(s, 2) int32 (x, y) pixel indices of :meth:`silhouette_mask`, row-major order (centres at +0.5)."""
        ys, xs = np.nonzero(self.silhouette_mask())
        return np.stack([xs, ys], axis=1).astype(np.int32)


def _surface_lookup(query: RasterQuery, pixels, vertex_bone, kernel, leading_inputs: list) -> SurfacePoints:
    """Validate stroke samples (and ``vertex_bone``) and launch a lookup ``kernel`` (the exact-ray or the
    texel one) whose inputs are ``leading_inputs`` then the samples and the bones."""
    samples = np.asarray(pixels, dtype=np.float64).reshape(-1, 2) if np.size(pixels) else np.zeros((0, 2))
    if not np.all(np.isfinite(samples)):
        raise InputError("lookup: stroke sample positions must be finite")
    count = len(samples)
    device = query.device
    if vertex_bone is None:
        bones = np.zeros(0, np.int32)
    else:
        bones = vertex_bone if isinstance(vertex_bone, wp.array) else np.asarray(vertex_bone, np.int32)
    if vertex_bone is not None and len(bones) != query.point_count:
        raise InputError(f"vertex_bone: expected {query.point_count} entries, got {len(bones)}")
    outputs = [
        wp.empty(count, dtype=wp.int32, device=device),
        wp.empty(count, dtype=wp.vec2, device=device),
        wp.empty(count, dtype=wp.vec3, device=device),
        wp.empty(count, dtype=float, device=device),
        wp.empty((count, 3), dtype=wp.int32, device=device),
        wp.empty((count, 3), dtype=wp.int32, device=device),
    ]
    if count:
        inputs = [*leading_inputs, to_device(samples, wp.vec2, device), as_device(bones, wp.int32, device)]
        wp.launch(kernel, dim=count, inputs=inputs, outputs=outputs, device=device)
    face, barycentric, position, depth, face_vertex, face_bone = (to_host(a) for a in outputs)
    return SurfacePoints(
        pixels=samples,
        face=face,
        barycentric=barycentric.reshape(count, 2),
        position=position.reshape(count, 3),
        depth=depth,
        hit=face >= 0,
        face_vertex=face_vertex.reshape(count, 3),
        face_vertex_bone=None if vertex_bone is None else face_bone.reshape(count, 3),
    )
