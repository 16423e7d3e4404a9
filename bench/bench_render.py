"""Stills: ``warpdeform.render`` of a 1280x720 picture of a ~100 k-point mesh against plain pyvista.

Case: the dense arm of bench_bake.py (the packaged arm's skeleton and animation around one tube,
``--points``, default 100 k), generated into a temporary folder; frame 24 (the elbow bent).

Ours, timed in process after a warm-up call (kernel modules loaded, the offscreen Plotter created), so
process start and the first OpenGL context are excluded:
- ``render_lbs``: the whole job ``warpdeform.render(path, frames="24", size=(1280, 720), method="lbs")``:
  option checks, stage read, deformation, clay picture with ground grid and light kit, MSAA;
- ``render_attach_stored``: the same with ``attach`` on a layer holding the binding (made once by
  ``warpdeform.bind_layer``, not timed), as a TD's later shots do;
- ``render_baked``: ``method="baked"`` on a baked layer of frame 24 (made once, not timed);
- ``draw``: the picture alone (``SceneRenderer.draw`` of the deformed points into the warm Plotter).
Peers, the same world-space mesh (frame 24, LBS), timed in the same run:
- ``pyvista_cold``: plain pyvista as a script would do it: ``Plotter(off_screen=True)`` + ``add_mesh`` +
  ``screenshot`` + ``close`` per picture;
- ``pyvista_warm``: one Plotter reused: ``clear_actors`` + ``add_mesh`` + ``render`` + ``screenshot``.
Prints ``name.metric value`` lines (median [min-max] of ``--repeats``) and the ratios ours / peer (< 1:
ours faster). The target (issue 11) is a 1280x720 still of a 100 k-point mesh in <= 1 s on the CPU.

    python bench/bench_render.py [--points 100000] [--repeats 7]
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

# Before pyvista loads (the package does the same): EGL renders without a display.
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import warpdeform as wd

SIZE = (1280, 720)
FRAME = 24.0


def timed(fn, repeats: int) -> dict:
    samples = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - started)
    return {"median": statistics.median(samples), "min": min(samples), "max": max(samples)}


def world_mesh(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Frame 24's LBS points in world space and the fan triangles, as the peers draw them."""
    from pxr import Usd, UsdGeom

    from warpdeform.deform import make_deformer

    source = wd.SkelStage(path)
    rig = source.rigs[0]
    mesh = rig.meshes[0]
    deformer = make_deformer("lbs", rig.skeleton, mesh, device="cpu")
    deformer.deform(source.joint_transforms(0, FRAME), None)
    to_world = np.array(UsdGeom.XformCache(Usd.TimeCode(FRAME)).GetLocalToWorldTransform(
        source.stage.GetPrimAtPath(rig.skeleton.path)))
    points = deformer.download().astype(np.float64) @ to_world[:3, :3] + to_world[3, :3]
    return points.astype(np.float32), mesh.triangles()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    print(f"machine: {machine()}")

    import pyvista as pv

    from warpdeform.pictures import shared_renderer

    with tempfile.TemporaryDirectory() as scratch:
        path = dense_arm(scratch, args.points)
        stored = os.path.join(scratch, "dense_arm.binding.usdc")
        wd.bind_layer(path, stored, device="cpu")
        baked = os.path.join(scratch, "dense_arm.baked.usdc")
        wd.bake(path, baked, frames="24", method="lbs", device="cpu")
        points, triangles = world_mesh(path)
        print(f"mesh: {len(points)} points, {len(triangles)} triangles, {SIZE[0]}x{SIZE[1]}")

        results = {}
        cases = {
            "render_lbs": lambda: wd.render(path, frames="24", size=SIZE, method="lbs", device="cpu"),
            "render_attach_stored": lambda: wd.render(stored, frames="24", size=SIZE, method="attach", device="cpu"),
            "render_baked": lambda: wd.render(baked, frames="24", size=SIZE, method="baked", device="cpu"),
            "draw": lambda: shared_renderer(SIZE).draw(points, triangles),
        }
        first = {}
        for name, fn in cases.items():
            # Warm-up, timed once for information: the first call also imports pyvista and creates
            # the shared Plotter and its OpenGL context (a one-off per process).
            first[name] = timed(fn, 1)["median"]
            results[name] = timed(fn, args.repeats)

        faces = np.hstack([np.full((len(triangles), 1), 3), triangles]).ravel()
        peer_mesh = pv.PolyData(points, faces)

        def pyvista_cold():
            plotter = pv.Plotter(off_screen=True, window_size=list(SIZE))
            plotter.add_mesh(peer_mesh, color="tan", smooth_shading=True)
            plotter.screenshot(return_img=True)
            plotter.close()

        warm_plotter = pv.Plotter(off_screen=True, window_size=list(SIZE))

        def pyvista_warm():
            warm_plotter.clear_actors()
            warm_plotter.add_mesh(peer_mesh, color="tan", smooth_shading=True, render=False)
            warm_plotter.render()
            warm_plotter.screenshot(return_img=True)

        for name, fn in (("pyvista_cold", pyvista_cold), ("pyvista_warm", pyvista_warm)):
            fn()
            results[name] = timed(fn, args.repeats)
        warm_plotter.close()

    print(f"first_call.render_lbs.seconds {first['render_lbs']:.3f} (pyvista import, Plotter and OpenGL context)")
    for name, stats in results.items():
        print(f"{name}.seconds {stats['median']:.3f} [{stats['min']:.3f}-{stats['max']:.3f}]")
    for ours in ("render_lbs", "render_attach_stored", "render_baked", "draw"):
        for peer in ("pyvista_cold", "pyvista_warm"):
            ratio = results[ours]["median"] / results[peer]["median"]
            print(f"ratio.{ours}/{peer} {ratio:.2f}")
    target = max(results[name]["median"] for name in ("render_lbs", "render_attach_stored", "render_baked"))
    print(f"target: slowest job {target:.3f} s {'<=' if target <= 1.0 else '>'} 1 s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
