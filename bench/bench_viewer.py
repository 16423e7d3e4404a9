"""The interactive viewer's frame rate and stroke latency (``warpdeform view``, issue 16).

Per case, one offscreen viewer window (``ViewerWindow``, EGL, 960x540) plays frames with live attach
deformation, and each frame is timed in its three parts, as the HUD shows them: *deform* (the scene's
deformer and edit layers on the Warp device, synchronised), *query* (the G-buffer's ``wp.Mesh`` refit to
the new points on the device, plus the host read-back of the points) and *draw* (the copy into the VTK
points array and the render, Mesa llvmpipe here). ``fps_deform_query`` is 1000 / (deform + query) ms: the
issue's target; ``fps`` is the whole frame. Then the stroke-to-pose latency: a baseline and an offset
stroke along a limb, injected as mouse press / move / release events, timed from the offset's release
event to the solved pose drawn (the document rebuilt and validated, chain selection, the solve, the
redraw; ``solve_ms`` is the document's evaluation alone); median of ``--repeats`` strokes, each undone
before the next.

Cases: CesiumMan (if WARPDEFORM_ASSETS is set) and the dense packaged arm of ``bench_bake.dense_arm``
at 100 k and 1 M points (``--sizes``). Prints ``name.metric value`` lines.

    WARPDEFORM_ASSETS=../shared/assets python bench/bench_viewer.py [--device cpu|cuda:0] [--sizes 100000,1000000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_bake import dense_arm
from common import machine

from warpdeform.device import init_warp

SIZE = (960, 540)


def frames_for(points: int) -> int:
    return int(np.clip(2_000_000 // max(points, 1), 6, 48))


def drag(window, pixels, on_release=None) -> None:
    """A mouse drag through document ``pixels`` (``ViewerWindow.inject_drag``)."""
    window.inject_drag(pixels, on_release=on_release)


def along(pixels: np.ndarray, per_bone: int = 12) -> np.ndarray:
    parts = [np.linspace(pixels[i], pixels[i + 1], per_bone, endpoint=False) for i in range(len(pixels) - 1)]
    return np.concatenate([*parts, pixels[-1:]])


def rotated(pixels: np.ndarray, degrees: float) -> np.ndarray:
    """The polyline turned on screen about its first point."""
    angle = np.radians(degrees)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return pixels[0] + (pixels - pixels[0]) @ rotation.T


def bench_case(name: str, path: str, chain: list[int], args) -> None:
    from warpdeform.viewer import ViewerSession
    from warpdeform.viewer.window import ViewerWindow

    started = time.perf_counter()
    session = ViewerSession(path, device=args.device)
    session.play_range(None)
    window = ViewerWindow(session, size=SIZE, off_screen=True)
    points = session.scene().mesh.point_count
    print(f"viewer.{name}.points {points}")
    print(f"viewer.{name}.open_s {time.perf_counter() - started:.2f}")
    try:
        count = min(frames_for(points), len(window.times))
        window.step(1)  # warm-up: kernels loaded, first render done
        window.timing.history.clear()
        for _ in range(count):
            window.step(1)
        history = np.array(window.timing.history)
        deform, query, draw = (float(np.median(history[:, i])) for i in range(3))
        print(f"viewer.{name}.frames {count}")
        print(f"viewer.{name}.deform_ms {deform:.3f}")
        print(f"viewer.{name}.query_ms {query:.3f}")
        print(f"viewer.{name}.draw_ms {draw:.3f}")
        print(f"viewer.{name}.fps_deform_query {1000.0 / (deform + query):.1f}")
        print(f"viewer.{name}.fps {1000.0 / (deform + query + draw):.1f}")

        scene = session.scene()
        window.show_frame(0)
        camera = window.current_camera()
        joints, _ = camera.project(scene.joint_world(scene.input_pose(window.time), window.time))
        baseline = along(joints[chain])
        offset = rotated(baseline, -35.0)
        window.set_mode("baseline")
        latencies, solves = [], []
        for repeat in range(args.repeats + 1):  # the first loads SciPy's optimiser (0.5 s): not timed
            drag(window, baseline[::2])
            released = []
            drag(window, offset[::2], on_release=lambda stamps=released: stamps.append(time.perf_counter()))
            if len(session.operations) != 1:
                raise SystemExit(f"{name}: the stroke did not solve ({window.message})")
            if repeat:
                latencies.append(time.perf_counter() - released[0])
                solves.append(session.solution.seconds)
            window.undo()
        chain_names = [n.split("/")[-1] for n in session.scene().joint_names]
        print(f"viewer.{name}.stroke_chain {'>'.join(chain_names[j] for j in chain)}")
        print(f"viewer.{name}.release_to_pose_ms {statistics.median(latencies) * 1e3:.1f}")
        print(f"viewer.{name}.solve_ms {statistics.median(solves) * 1e3:.1f}")
    finally:
        window.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sizes", default="100000,1000000", help="dense-arm point counts")
    parser.add_argument("--repeats", type=int, default=3, help="strokes timed per case")
    args = parser.parse_args()
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    init_warp()
    print(f"machine {machine()}")
    print(f"device {args.device}")
    assets = os.environ.get("WARPDEFORM_ASSETS")
    if assets and os.path.isfile(os.path.join(assets, "CesiumMan.usdz")):
        bench_case("cesiumman", os.path.join(assets, "CesiumMan.usdz"), [5, 6, 7], args)  # the left arm
    with tempfile.TemporaryDirectory() as folder:
        for size in (int(s) for s in args.sizes.split(",") if s):
            path = dense_arm(folder, size, name=f"dense_arm_{size}")
            bench_case(f"dense{size // 1000}k", path, [0, 1, 2], args)  # shoulder > elbow > wrist
    return 0


if __name__ == "__main__":
    sys.exit(main())
