"""Offscreen scene rendering with pyvista: one triangle mesh, optional bones, a ground grid.

``render_image`` is the one drawing entry point; everything that makes pictures (``warpdeform render``,
comparison sheets, binding pictures) calls it. It keeps one pyvista Plotter per image size alive between
calls, because creating a Plotter and its OpenGL context costs 0.5-2 s while redrawing a 100 k-vertex
mesh into a warm one costs about 0.2 s on the CPU (Mesa llvmpipe).

pyvista and VTK are imported lazily inside the functions that draw, so ``import warpdeform`` does not
load them. Before the first import, ``VTK_DEFAULT_OPENGL_WINDOW`` defaults to ``vtkEGLRenderWindow``,
which renders without a display (farm machines, CI); set the variable beforehand to choose another.

Conventions: points are world-space positions in scene units; images are (H, W, 3) uint8 sRGB with row 0
at the top; ``size`` is (width, height) in pixels, as VTK and ``--size WxH`` spell it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

# Clay: a light, slightly warm grey that shows shading gradients (creases, volume) better than white.
_CLAY_RGB = (0.80, 0.76, 0.70)
_GROUND_RGB = (0.93, 0.93, 0.92)
_GRID_RGB = (0.80, 0.80, 0.80)
_BONE_RGB = (0.15, 0.35, 0.85)
_JOINT_RGB = (0.95, 0.55, 0.10)

# Automatic framing leaves this fraction of the half-width/half-height free around the bounds.
_FRAME_MARGIN = 0.08
_DEFAULT_VIEW_ANGLE_DEGREES = 30.0


@dataclass(frozen=True)
class Camera:
    """A pinhole camera in world space, as VTK's vtkCamera holds one.

    position, focal_point: (3,) world-space points in scene units; view_up: (3,) direction that points up
    in the image (need not be exactly orthogonal to the view direction); view_angle_degrees: the
    VERTICAL field of view in degrees (full angle, not half).
    """

    position: tuple[float, float, float]
    focal_point: tuple[float, float, float]
    view_up: tuple[float, float, float]
    view_angle_degrees: float = _DEFAULT_VIEW_ANGLE_DEGREES

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, back) orthonormal (3,) float64 vectors: image x, image y, and the direction from
        the focal point towards the camera (camera space looks down -back)."""
        back = np.asarray(self.position, np.float64) - np.asarray(self.focal_point, np.float64)
        back /= np.linalg.norm(back)
        right = np.cross(np.asarray(self.view_up, np.float64), back)
        right /= np.linalg.norm(right)
        up = np.cross(back, right)
        return right, up, back


def _axis_vector(up_axis: str) -> np.ndarray:
    """(3,) float64 unit vector of a USD up axis name ("Y" or "Z", any case)."""
    axis = up_axis.upper()
    if axis not in ("Y", "Z"):
        raise ValueError(f"up_axis must be 'Y' or 'Z', got {up_axis!r}")
    return np.array([0.0, 1.0, 0.0]) if axis == "Y" else np.array([0.0, 0.0, 1.0])


def frame_camera(bounds, size=(1280, 720), *, azimuth: float = 30.0, elevation: float = 15.0,
                 up_axis: str = "Y", view_angle_degrees: float = _DEFAULT_VIEW_ANGLE_DEGREES,
                 bottom_reserve: float = 0.0) -> Camera:
    """One camera that frames an axis-aligned box, e.g. the bounds of a whole animation.

    bounds: (2, 3) world-space [min, max] corners in scene units. size: (width, height) pixels, for the
    aspect ratio. azimuth / elevation: degrees; azimuth 0 looks along the world's -Z (Y-up) or +Y (Z-up)
    axis, i.e. at the model's front, and turns counter-clockwise seen from above; elevation lifts the
    camera above the horizontal. The distance is the smallest for which all 8 box corners project inside
    the image with a margin of ``_FRAME_MARGIN``, so the box fills the frame without cropping.
    bottom_reserve: fraction of the image height, at the bottom, kept free of the box (room for a
    colour bar); the box is framed into the rest.
    """
    bounds = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    width, height = (int(v) for v in size)
    center = bounds.mean(axis=0)
    world_up = _axis_vector(up_axis)
    # A horizontal "front" direction in the ground plane, and the horizontal axis orthogonal to it.
    front = np.array([0.0, 0.0, 1.0]) if up_axis.upper() == "Y" else np.array([0.0, -1.0, 0.0])
    side = np.cross(world_up, front)
    azimuth_rad, elevation_rad = math.radians(azimuth), math.radians(elevation)
    back = (math.cos(elevation_rad) * (math.cos(azimuth_rad) * front + math.sin(azimuth_rad) * side)
            + math.sin(elevation_rad) * world_up)
    back /= np.linalg.norm(back)
    right = np.cross(world_up, back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)

    if not 0.0 <= bottom_reserve < 0.9:
        raise ValueError(f"frame_camera: bottom_reserve must be in [0, 0.9), got {bottom_reserve}")
    tan_half_full = math.tan(math.radians(view_angle_degrees) / 2.0)
    tan_half_horizontal = tan_half_full * (1.0 - _FRAME_MARGIN) * width / height
    # The box is framed into the upper (1 - reserve) of the height.
    tan_half_vertical = tan_half_full * (1.0 - _FRAME_MARGIN) * (1.0 - bottom_reserve)
    corners = np.array([[bounds[i, 0], bounds[j, 1], bounds[k, 2]]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)]) - center
    # A corner at offset (x right, y up, z back) from the center projects inside when the camera, at
    # distance d along back, satisfies |x| <= (d - z) tan(half angle), i.e. d >= z + |x| / tan.
    along_back = corners @ back
    distance = max(
        float(np.max(along_back + np.abs(corners @ right) / tan_half_horizontal)),
        float(np.max(along_back + np.abs(corners @ up) / tan_half_vertical)),
        1e-6,
    )
    # Aim below the centre so it lands in the middle of the upper part: the view's centre line moves
    # down by reserve * (half the image height at the centre's depth).
    aim = center - up * (bottom_reserve * distance * tan_half_full)
    position = aim + back * distance
    return Camera(position=tuple(position.tolist()), focal_point=tuple(aim.tolist()),
                  view_up=tuple(up.tolist()), view_angle_degrees=float(view_angle_degrees))


def orbit_camera(camera: Camera, degrees: float, *, up_axis: str = "Y") -> Camera:
    """``camera`` turned by ``degrees`` about the world up axis through its focal point (turntables)."""
    axis = _axis_vector(up_axis)
    angle = math.radians(degrees)
    # Rodrigues' rotation about a unit axis.
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    rotation = np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)
    focal = np.asarray(camera.focal_point, np.float64)
    position = focal + rotation @ (np.asarray(camera.position, np.float64) - focal)
    view_up = rotation @ np.asarray(camera.view_up, np.float64)
    return Camera(tuple(position.tolist()), camera.focal_point, tuple(view_up.tolist()),
                  camera.view_angle_degrees)


def _import_pyvista():
    """pyvista, imported on first use with an offscreen-capable OpenGL window class by default."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista

    return pyvista


class SceneRenderer:
    """A reusable offscreen pyvista Plotter of one image size; ``draw`` renders one picture.

    Reuse one renderer for every frame of an animation: the Plotter and its OpenGL context are created
    once. ``close`` releases them.
    """

    def __init__(self, size=(1280, 720)):
        pv = _import_pyvista()
        self.size = (int(size[0]), int(size[1]))
        self._pv = pv
        self._plotter = pv.Plotter(off_screen=True, window_size=list(self.size), lighting="light_kit")
        self._anti_aliasing = None
        self._overlay = None

    def close(self) -> None:
        """Release the Plotter and its OpenGL context."""
        if self._plotter is not None:
            self._plotter.close()
            self._plotter = None

    def _set_anti_aliasing(self, enabled: bool) -> None:
        # Lit pictures get MSAA (FXAA falls back to the 4x costlier SSAA under EGL/OSMesa); unlit ones,
        # used where pixel colours are read back as data, get none so that pixels carry exactly the
        # colour map's colours.
        if enabled == self._anti_aliasing:
            return
        if enabled:
            self._plotter.enable_anti_aliasing("msaa", multi_samples=4)
        else:
            self._plotter.disable_anti_aliasing()
        self._anti_aliasing = enabled

    def _bone_overlay(self):
        """A second renderer layer drawn over the first with the same camera, so bones inside the mesh
        stay visible (the usual skeleton overlay)."""
        if self._overlay is None:
            import vtk

            overlay = vtk.vtkRenderer()
            overlay.SetLayer(1)
            overlay.InteractiveOff()
            overlay.SetActiveCamera(self._plotter.renderer.GetActiveCamera())
            window = self._plotter.render_window
            window.SetNumberOfLayers(2)
            window.AddRenderer(overlay)
            self._overlay = overlay
        return self._overlay

    def draw(self, points, triangles, *, camera=None, point_colors=None, point_scalars=None,
             scalar_range=None, scalar_title=None, cmap="viridis", bones=None, ground=True,
             background=(1, 1, 1), lit=True, up_axis="Y", ground_bounds=None) -> np.ndarray:
        """Render one picture; arguments as ``render_image``. Returns (H, W, 3) uint8."""
        pv = self._pv
        points = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
        triangles = np.ascontiguousarray(triangles, dtype=np.int64).reshape(-1, 3)
        if point_colors is not None and point_scalars is not None:
            raise ValueError("render_image: give point_colors or point_scalars, not both")
        plotter = self._plotter
        # clear_actors, not Plotter.clear: the latter also removes the light kit.
        plotter.renderer.clear_actors()
        plotter.scalar_bars.clear()
        if self._overlay is not None:
            self._overlay.RemoveAllViewProps()
        # Floats: pyvista reads an all-integer tuple as 0-255 components.
        plotter.set_background(tuple(float(c) for c in background))
        self._set_anti_aliasing(lit)

        # VTK's cell array: 3, i, j, k per triangle.
        faces = np.empty((len(triangles), 4), dtype=np.int64)
        faces[:, 0] = 3
        faces[:, 1:] = triangles
        surface = pv.PolyData(points, faces.ravel())
        # render=False everywhere: a warm Plotter otherwise re-renders the whole scene on every add_mesh.
        mesh_options = {"lighting": lit, "smooth_shading": False, "render": False}
        if lit:
            # Point normals (no vertex splitting, no reorientation: the fastest vtkPolyDataNormals path)
            # give Phong-interpolated shading that shows creases and volume.
            surface = surface.compute_normals(cell_normals=False, point_normals=True, split_vertices=False,
                                              consistent_normals=False, auto_orient_normals=False)
            mesh_options.update(smooth_shading=True, specular=0.25, specular_power=20.0, diffuse=0.85,
                                ambient=0.12)
        if point_colors is not None:
            colors = np.asarray(point_colors, dtype=np.uint8).reshape(-1, 3)
            surface.point_data["colors"] = colors
            plotter.add_mesh(surface, scalars="colors", rgb=True, **mesh_options)
        elif point_scalars is not None:
            scalars = np.asarray(point_scalars, dtype=np.float64).reshape(-1)
            surface.point_data["scalars"] = scalars
            if scalar_range is None:
                finite = scalars[np.isfinite(scalars)]
                scalar_range = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
            low, high = float(scalar_range[0]), float(scalar_range[1])
            if not high > low:
                high = low + 1.0
            # interpolate_before_map: the scalar, not the colour, is interpolated across triangles, so
            # every pixel holds a colour of the map (read-back tests rely on it); 256 entries.
            scalar_bar = scalar_title is not None
            plotter.add_mesh(surface, scalars="scalars", cmap=cmap, clim=(low, high), n_colors=256,
                             interpolate_before_map=True, show_scalar_bar=False, **mesh_options)
            if scalar_bar:
                # Horizontal, bottom centre: the title (name and units) has the picture's width to fit in.
                plotter.add_scalar_bar(title=str(scalar_title), vertical=False, position_x=0.25,
                                       position_y=0.03, width=0.5, height=0.09, color="black",
                                       title_font_size=16, label_font_size=13, fmt="%.3g", n_labels=5,
                                       render=False)
        else:
            plotter.add_mesh(surface, color=_CLAY_RGB, **mesh_options)

        bounds = np.stack([points.min(axis=0), points.max(axis=0)]) if len(points) else np.zeros((2, 3))
        if ground:
            self._add_ground(bounds if ground_bounds is None else np.asarray(ground_bounds, np.float64).reshape(2, 3),
                             up_axis)
        if bones is not None and len(bones):
            self._add_bones(np.asarray(bones, dtype=np.float32).reshape(-1, 2, 3))

        if camera is None:
            camera = frame_camera(bounds, self.size, up_axis=up_axis)
        # Through pyvista's camera_position, which marks the camera as set: otherwise the first render
        # of a Plotter replaces it with pyvista's default isometric view.
        plotter.camera_position = [camera.position, camera.focal_point, camera.view_up]
        plotter.camera.view_angle = float(camera.view_angle_degrees)
        plotter.renderer.ResetCameraClippingRange()
        # An explicit render: screenshot() re-renders only a Plotter that was never rendered, so a warm
        # one would return the previous picture.
        plotter.render()
        image = plotter.screenshot(return_img=True)
        return np.ascontiguousarray(image[:, :, :3], dtype=np.uint8)

    def _add_ground(self, bounds: np.ndarray, up_axis: str) -> None:
        """A light plane just under the bounds' lowest point along the up axis, with a faint grid, sized
        to three times the bounds' footprint so the model's contact and motion read against it."""
        pv = self._pv
        up = _axis_vector(up_axis)
        up_index = int(np.argmax(up))
        plane_axes = [i for i in range(3) if i != up_index]
        center = bounds.mean(axis=0)
        extent = float(max(np.max(bounds[1, plane_axes] - bounds[0, plane_axes]), 1e-6))
        half = 1.5 * extent
        # Grid spacing: a round number (1, 2 or 5 times a power of ten) near a tenth of the extent.
        raw = extent / 5.0
        power = 10.0 ** math.floor(math.log10(raw))
        spacing = min((m * power for m in (1.0, 2.0, 5.0, 10.0)), key=lambda s: abs(s - raw))
        height = float(bounds[0, up_index]) - 1e-3 * extent

        a_axis, b_axis = plane_axes
        ticks_a = spacing * np.arange(math.floor((center[a_axis] - half) / spacing),
                                      math.ceil((center[a_axis] + half) / spacing) + 1)
        ticks_b = spacing * np.arange(math.floor((center[b_axis] - half) / spacing),
                                      math.ceil((center[b_axis] + half) / spacing) + 1)
        # The plane spans the grid exactly; unlit so its tone does not depend on the light kit and the
        # grid lines stay faint but visible against it.
        corner_low, corner_a, corner_b = np.zeros(3), np.zeros(3), np.zeros(3)
        for corner, a, b in ((corner_low, ticks_a[0], ticks_b[0]), (corner_a, ticks_a[-1], ticks_b[0]),
                             (corner_b, ticks_a[0], ticks_b[-1])):
            corner[a_axis], corner[b_axis], corner[up_index] = a, b, height
        plane = pv.PolyData(np.array([corner_low, corner_a, corner_a + corner_b - corner_low, corner_b]),
                            np.array([4, 0, 1, 2, 3]))
        self._plotter.add_mesh(plane, color=_GROUND_RGB, lighting=False, render=False)
        # Grid lines lie a hair above the plane so they win the depth test without z-fighting.
        lift = 2e-4 * extent
        segments = []
        for a in ticks_a:
            p0, p1 = np.zeros(3), np.zeros(3)
            p0[a_axis] = p1[a_axis] = a
            p0[b_axis], p1[b_axis] = ticks_b[0], ticks_b[-1]
            segments.append((p0, p1))
        for b in ticks_b:
            p0, p1 = np.zeros(3), np.zeros(3)
            p0[b_axis] = p1[b_axis] = b
            p0[a_axis], p1[a_axis] = ticks_a[0], ticks_a[-1]
            segments.append((p0, p1))
        line_points = np.array([p for segment in segments for p in segment])
        line_points[:, up_index] = height + lift
        lines = np.hstack([np.full((len(segments), 1), 2), np.arange(2 * len(segments)).reshape(-1, 2)])
        grid = pv.PolyData(line_points, lines=lines.ravel())
        self._plotter.add_mesh(grid, color=_GRID_RGB, lighting=False, line_width=1.0, render=False)

    def _add_bones(self, bones: np.ndarray) -> None:
        """Bones as thick lines and joints as spheres (screen-space sized), on the overlay layer."""
        import vtk

        pv = self._pv
        overlay = self._bone_overlay()
        segment_points = bones.reshape(-1, 3)
        lines = np.hstack([np.full((len(bones), 1), 2), np.arange(2 * len(bones)).reshape(-1, 2)])
        line_data = pv.PolyData(segment_points, lines=lines.ravel())
        joints = pv.PolyData(np.unique(segment_points, axis=0))
        for data, rgb, as_lines in ((line_data, _BONE_RGB, True), (joints, _JOINT_RGB, False)):
            mapper = vtk.vtkPolyDataMapper()
            mapper.SetInputData(data)
            actor = vtk.vtkActor()
            actor.SetMapper(mapper)
            prop = actor.GetProperty()
            prop.SetColor(*rgb)
            if as_lines:
                prop.SetLineWidth(max(2.0, self.size[1] / 180.0))
                prop.SetRenderLinesAsTubes(True)
            else:
                prop.SetRepresentationToPoints()
                prop.SetPointSize(max(5.0, self.size[1] / 70.0))
                prop.SetRenderPointsAsSpheres(True)
            overlay.AddActor(actor)


_SHARED_RENDERERS: dict[tuple[int, int], SceneRenderer] = {}


def shared_renderer(size=(1280, 720)) -> SceneRenderer:
    """The process's reusable SceneRenderer for one image size (created on first use)."""
    key = (int(size[0]), int(size[1]))
    renderer = _SHARED_RENDERERS.get(key)
    if renderer is None:
        renderer = SceneRenderer(key)
        _SHARED_RENDERERS[key] = renderer
    return renderer


def close_renderers() -> None:
    """Close every shared renderer (frees their OpenGL contexts)."""
    while _SHARED_RENDERERS:
        _, renderer = _SHARED_RENDERERS.popitem()
        renderer.close()


def render_image(points, triangles, *, size=(1280, 720), camera: Camera | None = None, point_colors=None,
                 point_scalars=None, scalar_range=None, scalar_title=None, cmap="viridis", bones=None,
                 ground=True, background=(1, 1, 1), lit=True, up_axis="Y", ground_bounds=None) -> np.ndarray:
    """Render a triangle mesh offscreen; returns the picture as (H, W, 3) uint8 sRGB, row 0 at the top.

    points: (n, 3) float world-space positions (scene units). triangles: (m, 3) int vertex indices.
    size: (width, height) pixels. camera: a ``Camera``, or None to frame these points' bounds with
    ``frame_camera`` (pass one ``frame_camera`` of a whole animation's bounds to keep the view fixed).
    point_colors: (n, 3) uint8 per-vertex colours (interpolated across triangles), or None.
    point_scalars: (n,) float per-vertex values mapped through ``cmap`` (256 entries) over
    ``scalar_range`` = (low, high) (None: the values' finite min / max); the scalar is interpolated
    before mapping, so every pixel shows a colour of the map. scalar_title: the colour bar's title, with
    units (e.g. "edge strain (%)"); None draws no colour bar. bones: optional (k, 2, 3) world-space bone
    segments drawn as lines with joint spheres over the mesh. ground: a plane with a faint grid under the
    points' lowest point along ``up_axis``. background: RGB in [0, 1]. lit: False renders flat unlit
    colours with no anti-aliasing (for pictures whose pixels are read back as data). up_axis: the stage's
    up axis, "Y" or "Z". ground_bounds: (2, 3) world-space box the ground is placed under and sized to
    (None: these points' bounds); pass a whole animation's bounds so the ground stays put between frames.
    """
    renderer = shared_renderer(size)
    return renderer.draw(points, triangles, camera=camera, point_colors=point_colors,
                         point_scalars=point_scalars, scalar_range=scalar_range, scalar_title=scalar_title,
                         cmap=cmap, bones=bones, ground=ground, background=background, lit=lit,
                         up_axis=up_axis, ground_bounds=ground_bounds)
