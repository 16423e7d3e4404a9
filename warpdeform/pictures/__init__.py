"""Pictures: offscreen renders of deformed meshes (stills, animations, turntables, heat maps).

Everything draws through ``render_image`` (``warpdeform.pictures.scene``), which wraps one reusable
offscreen pyvista Plotter per image size. pyvista and VTK load on the first picture, not on
``import warpdeform``. Images are (H, W, 3) uint8 sRGB arrays, row 0 at the top; sizes are
(width, height) pixels.

- ``render_image(points, triangles, ...)``: one picture of a mesh (clay, per-vertex colours or a colour
  map with a colour bar), optional bones and ground grid.
- ``Camera``, ``frame_camera(bounds, size)``, ``orbit_camera``: pinhole cameras and automatic framing of
  a whole animation's bounds.
- ``bone_palette(count)``: a stable colour per bone index.

Modules imported on demand (not by this package): ``metrics`` (per-vertex heat-map metrics, Warp
kernels in ``warpdeform.kernels.pictures``), ``sheet`` (method comparison sheets) and ``binding``
(binding pictures). The jobs that use them are ``warpdeform.jobs.render`` and ``warpdeform.jobs.sheet``.
"""

from warpdeform.pictures.colors import bone_palette
from warpdeform.pictures.scene import (
    Camera,
    SceneRenderer,
    close_renderers,
    frame_camera,
    orbit_camera,
    render_image,
    shared_renderer,
)

__all__ = [
    "Camera",
    "SceneRenderer",
    "bone_palette",
    "close_renderers",
    "frame_camera",
    "orbit_camera",
    "render_image",
    "shared_renderer",
]
