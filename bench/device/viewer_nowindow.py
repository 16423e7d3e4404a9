# The viewer's per-frame deform + query (ViewerWindow._show_frame's timed parts, without VTK), on cuda:0.
import statistics
import sys
import tempfile
import time

sys.path.insert(0, "/tmp/b")
import warp as wp
from bench_bake import dense_arm

from warpdeform.device import init_warp
from warpdeform.viewer import ViewerSession

init_warp()
for n in (100_000, 1_000_000):
    d = tempfile.mkdtemp()
    path = dense_arm(d, n, frames=48, name=f"v{n}")
    started = time.perf_counter()
    session = ViewerSession(path, device="cuda:0")
    session.play_range(None)
    scene = session.display_scene()
    print(f"viewer_nowindow.{n}.open_s {time.perf_counter() - started:.2f}")
    times = session.times
    dq, dd = [], []
    for k in range(60):
        t = times[k % len(times)]
        s = time.perf_counter()
        pose = session.display_pose(t)
        points = scene.deform_mesh(pose, t)
        wp.synchronize_device("cuda:0")
        m = time.perf_counter()
        scene.refit_query(points)
        host = scene.deformer().download()
        scene.joint_world(pose, t)
        wp.synchronize_device("cuda:0")
        e = time.perf_counter()
        if k >= 10:
            dd.append((m - s) * 1e3)
            dq.append((e - m) * 1e3)
    deform, query = statistics.median(dd), statistics.median(dq)
    print(f"viewer_nowindow.{n}.deform_ms {deform:.3f}\nviewer_nowindow.{n}.query_ms {query:.3f}\nviewer_nowindow.{n}.fps_deform_query {1000 / (deform + query):.1f}")
