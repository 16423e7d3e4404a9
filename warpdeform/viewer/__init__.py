"""The interactive viewer (``warpdeform view``): the character deformed live in a pyvista (VTK) window,
with playback, the method switch, joint-control sliders, skeleton overlay, binding and metric colouring,
and the sketch interface (baseline, offset and surface strokes, knot handles, undo / redo, saving as a
stroke document and a pose or sculpt layer).

Modules: ``session`` (:class:`ViewerSession`: the operation list, solved through the stroke-document
code of :mod:`warpdeform.sketch.document`; no window), ``camera`` (VTK camera <-> :class:`SketchCamera`,
display <-> document pixels), ``window`` (:class:`ViewerWindow`: the Plotter, events, drawing) and
``app`` (:func:`view`, the command). pyvista and VTK load when a window is made, not on import.
"""

from warpdeform.viewer.app import ViewReport, view
from warpdeform.viewer.session import ViewerSession, camera_spec, default_strokes_path

__all__ = ["ViewReport", "ViewerSession", "camera_spec", "default_strokes_path", "view"]


def __getattr__(name):
    if name == "ViewerWindow":
        from warpdeform.viewer.window import ViewerWindow

        return ViewerWindow
    raise AttributeError(name)
