"""Peak memory of long bakes: one layer against value clips (issue 14, item 2), and UsdSkel.BakeSkinning.

A dense version of the packaged arm (``--points``, default 100 k, no authored normals) is baked over
``--frames`` sample counts (default 50, 200, 500: the arm's range 1-48 at a finer step) in a fresh
interpreter per bake, which reports its peak resident set (``VmHWM`` of ``/proc/self/status``) and the
bake's seconds. Layouts: ``single`` (one layer, saved in 64 MiB steps), ``clips`` (``clip_frames``
``--clip-frames``, default 25) and the peer (``UsdSkel.BakeSkinning`` + Save of a new layer over the
stage at the same time codes). ``--extension usda`` writes our outputs as text: a one-layer text output
is exported by a child interpreter at the end, whose peak (``RUSAGE_CHILDREN``) counts as the bake's. ``floor`` is the same process baking one frame (interpreter, Warp, USD,
the stage and the deformer). Prints ``name.metric value`` lines.

    python bench/bench_bake_memory.py [--points 100000] [--frames 50,200,500] [--clip-frames 25] [--method lbs]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_bake import dense_arm
from common import machine

_CHILD = r"""
import json, sys, time
if sys.path and sys.path[0] in ("", "."):
    del sys.path[0]
args = json.loads(sys.argv[1])
started = time.perf_counter()
if args["layout"] == "peer":
    from pxr import Gf, Sdf, Usd, UsdSkel
    layer = Sdf.Layer.CreateNew(args["output"])
    layer.subLayerPaths.append(args["input"])
    # One frame = step time codes, so BakeSkinning samples the same time codes as --frames 1:48xstep.
    layer.startTimeCode, layer.endTimeCode = 1.0, 48.0
    layer.timeCodesPerSecond, layer.framesPerSecond = 24.0, 24.0 / args["step"]
    stage = Usd.Stage.Open(layer)
    assert UsdSkel.BakeSkinning(stage.Traverse(), Gf.Interval(1.0, 48.0))
    layer.Save()
    points = stage.GetAttributeAtPath("/TwistingArm/Arm.points")
    report = {"sample_count": points.GetNumTimeSamples()}
else:
    import warpdeform as wd
    r = wd.bake(args["input"], args["output"], frames=args["frames"], method=args["method"], device="cpu",
                clip_frames=args["clip_frames"], force=True)
    report = {"sample_count": r.sample_count, "clip_count": r.clip_count, "seconds_frames": r.seconds_frames}
seconds = time.perf_counter() - started
import resource
with open("/proc/self/status") as status:
    peak = next(int(line.split()[1]) for line in status if line.startswith("VmHWM")) * 1024
# A .usda output's text is written by a child interpreter (warpdeform.usd.layers): its peak counts too.
children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
print(json.dumps({**report, "seconds": seconds, "peak_bytes": max(peak, children), "child_peak_bytes": children}))
"""


def run_child(args: dict) -> dict:
    with tempfile.TemporaryDirectory() as cwd:
        result = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(args)], capture_output=True, text=True,
                                cwd=cwd, env={**os.environ, "PYTHONSAFEPATH": "1"})
    if result.returncode:
        raise RuntimeError(result.stderr.strip().splitlines()[-1])
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--frames", default="50,200,500", help="comma-separated sample counts")
    parser.add_argument("--clip-frames", type=int, default=25)
    parser.add_argument("--method", default="lbs")
    parser.add_argument("--no-peer", action="store_true")
    parser.add_argument("--extension", default="usdc", choices=["usdc", "usda"],
                        help="output format of our bakes (usda: the text is written by a child, counted too)")
    args = parser.parse_args()
    print(f"# machine: {machine()}; device: cpu; method {args.method}; {args.points} points requested")
    with tempfile.TemporaryDirectory() as scratch:
        asset = dense_arm(scratch, args.points)
        common = {"input": asset, "method": args.method}
        floor = run_child({**common, "layout": "single", "output": os.path.join(scratch, "floor.usdc"),
                           "frames": "1", "clip_frames": 0})
        print(f"memory.floor.peak_mb {floor['peak_bytes'] / 1e6:.0f}")
        for count in (int(c) for c in args.frames.split(",")):
            step = 47.0 / (count - 1)
            frames = f"1:48x{step!r}"
            peaks = {}
            for layout, clip_frames in (("single", 0), ("clips", args.clip_frames)):
                output = os.path.join(scratch, f"{layout}{count}.{args.extension}")
                result = run_child({**common, "layout": layout, "output": output,
                                    "frames": frames, "clip_frames": clip_frames})
                peaks[layout] = result["peak_bytes"]
                print(f"memory.{layout}.{args.extension}.{count}.peak_mb {result['peak_bytes'] / 1e6:.0f}    # "
                      f"{result['sample_count']} samples, {result.get('clip_count', 0)} clips, {result['seconds']:.2f} s, "
                      f"largest child process {result['child_peak_bytes'] / 1e6:.0f} MB")
            if not args.no_peer:
                result = run_child({**common, "layout": "peer", "output": os.path.join(scratch, f"peer{count}.usdc"),
                                    "step": step, "samples": count})
                peaks["peer"] = result["peak_bytes"]
                print(f"memory.usdskel_bake.{count}.peak_mb {result['peak_bytes'] / 1e6:.0f}    # {result['sample_count']} "
                      f"samples, {result['seconds']:.2f} s")
            print(f"memory.ratio.single_over_clips.{count} {peaks['single'] / peaks['clips']:.2f}")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
