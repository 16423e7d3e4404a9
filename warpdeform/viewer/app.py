"""``warpdeform view``: open the viewer on a stage, interactively or scripted.

Scripted use (``--strokes DOC.json --screenshot OUT.png``): everything is checked before the window
opens (input, device, document, camera prim, output path), the window plays the frames of ``--frames``
once (timing them), replays the document's operations through
:meth:`~warpdeform.viewer.window.ViewerWindow.apply_operation` (the path of mouse strokes), writes the
screenshot through a temporary file renamed onto OUT.png, and closes. Without a display the window draws
offscreen (EGL).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field

import numpy as np

from warpdeform.errors import InputError

__all__ = ["ViewReport", "view"]


@dataclass
class ViewReport:
    """What a scripted ``view`` did; :meth:`summary` is its line."""

    input: str
    screenshot: str | None
    frames: int
    operations: int
    time: float
    method: str
    device: str
    deform_ms: float
    query_ms: float
    draw_ms: float
    solve_ms: float | None = None
    saved: list[str] = field(default_factory=list)

    def summary(self) -> str:
        solve = f", {self.operations} operations solved in {self.solve_ms:.0f} ms" if self.operations else ""
        shot = f" -> {self.screenshot}" if self.screenshot else ""
        return (f"played {self.frames} frames with {self.method} on {self.device} (median deform {self.deform_ms:.1f} "
                f"ms, query {self.query_ms:.1f} ms, draw {self.draw_ms:.1f} ms){solve}{shot}")

    def to_json_dict(self) -> dict:
        return asdict(self)


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def view(
    input_path: str,
    *,
    device: str | None = None,
    camera: str | None = None,
    time: float | None = None,
    method: str = "attach",
    frames: str | None = None,
    strokes: str | None = None,
    screenshot: str | None = None,
    size=(960, 540),
    color: str = "none",
    save_strokes: str | None = None,
    save_layer: str | None = None,
    force: bool = False,
    interactive: bool | None = None,
) -> ViewReport:
    """Open the viewer (module docstring).

    Args:
        input_path: a UsdSkel file (never modified).
        device: Warp device of the deformation and the G-buffer.
        camera: a Camera prim to look (and sketch) through.
        time: the first frame (default: the document's time, else the range's start).
        method: ``attach``, ``lbs`` or ``dqs``.
        frames: the playback range (usdrecord's spelling; default the stage's range).
        strokes: a stroke document to load (replayed through the stroke path).
        screenshot: scripted use: write this PNG after the replay and close.
        size: (width, height) of the window (a document's image size wins).
        color: ``none``, ``bone`` or ``metric:NAME``.
        save_strokes, save_layer: where saving writes (the ``x`` key; in scripted use, written when given).
        force: replace existing outputs.
        interactive: run the event loop (default: when no screenshot is asked for).

    Raises:
        InputError: bad input, device, document, camera prim, colouring or output; nothing is written.
    """
    from warpdeform.jobs.common import check_output_path
    from warpdeform.jobs.render import parse_color, parse_size
    from warpdeform.sketch.document import SketchDocument
    from warpdeform.viewer.session import ViewerSession
    from warpdeform.viewer.window import ViewerWindow

    interactive = screenshot is None if interactive is None else interactive
    size = parse_size(size)
    parse_color(color)
    if time is not None and not np.isfinite(time):
        raise InputError(f"--time {time}: expected a finite time code")
    shot = check_output_path(input_path, screenshot, force=force, extensions=(".png",), option="--screenshot") \
        if screenshot is not None else None
    document = SketchDocument.load(strokes) if strokes is not None else None
    if interactive and not has_display():
        raise InputError("no display (DISPLAY is unset): run under X11 or Xvfb, or give --screenshot OUT.png")
    session = ViewerSession(input_path, device=device, method=method)
    session.play_range(frames)
    if document is not None:
        size = (document.width, document.height)
        for name, check in (("skeleton", lambda: session.source.rig_index(document.skeleton)),
                            ("mesh", lambda: document.mesh is None
                             or session.source.mesh_index(document.skeleton, document.mesh))):
            try:
                check()
            except InputError as error:
                raise InputError(f"{document.label}: {name}: {error}") from None
        session.scene().camera(document.camera, document.width, document.height, document.time, label=document.label)
    if save_strokes is not None or save_layer is not None:
        from warpdeform.viewer.session import default_strokes_path

        check_output_path(input_path, save_strokes or default_strokes_path(input_path), force=force,
                          extensions=(".json",), option="--save-strokes")
        if save_layer is not None:
            check_output_path(input_path, save_layer, force=force)
    start = time if time is not None else (document.time if document is not None else None)
    window = ViewerWindow(session, size=size, off_screen=not has_display(), camera_prim=camera, time=start,
                          color=color, strokes_path=save_strokes, layer_path=save_layer, force=force)
    try:
        if not interactive:
            first = window.frame
            for index in range(len(window.times)):
                window.step(1) if index else window.show_frame()
            window.show_frame(first)
        if document is not None:
            window.replay(document)
        saved = []
        if not interactive and (save_strokes is not None or save_layer is not None):
            strokes_written, layer_report = window.save()
            saved = [strokes_written, layer_report.output]
        if shot is not None:
            import imageio.v3 as imageio_v3

            from warpdeform.files import atomic_output

            image = window.screenshot()
            with atomic_output(shot, extension=".png") as temporary:
                imageio_v3.imwrite(temporary, image, extension=".png")
        history = np.array(window.timing.history) if window.timing.history else np.zeros((1, 3))
        report = ViewReport(input=os.path.abspath(input_path), screenshot=shot, frames=len(window.times),
                            operations=len(session.operations), time=window.time, method=session.method,
                            device=str(session.device), deform_ms=float(np.median(history[:, 0])),
                            query_ms=float(np.median(history[:, 1])), draw_ms=float(np.median(history[:, 2])),
                            solve_ms=window.solve_ms, saved=saved)
        if interactive:
            window.run()
        return report
    finally:
        window.close()
