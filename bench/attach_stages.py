"""Where the attach model's per-frame time goes: the model built up one stage at a time, beside UsdSkel's
parallel LBS on the same points in the same run (issue 14 item 4).

Stages, each the one before plus one option of :class:`warpdeform.AttachmentSettings`: ``rigid`` (no
smoothing, no twist split), ``twist`` (the twist spread along each bone), ``s2`` (the symmetric
half-angle blend across joints), ``length_adjust`` (LA-out on the convex side) and ``default`` (plus
crease rigidity: the settings a bake uses). Each figure is one ``Deformer.deform()`` call on the
synthetic rig of ``bench_deform.py`` (50 joints, points around random bones), with one CPU thread and
with all usable ones, so that a stage's cost per vertex reads off the one-thread column. The peer's
figure is ``UsdSkel.SkinPointsLBS`` (Matrix4f, ``inSerial=False``) on the same rest points, 4
influences. Prints ``name.metric value`` lines, then each stage's ratio peer / ours (> 1: we are
faster; item 4's target is 1.5 for ``default``).

    python bench/attach_stages.py [--size 1000000] [--repeats 5] [--threads 1,0]   (0: all usable)
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import fmt_ms, machine, measure, random_rigid_pose, synthetic_rig, usdskel_lbs_peer

import warpdeform as wd
from warpdeform.device import cpu_thread_count, init_warp

STAGES = {
    "rigid": dict(smoothing="none", split_twist=False, length_adjust=False, crease_width=0.0),
    "twist": dict(smoothing="none", split_twist=True, length_adjust=False, crease_width=0.0),
    "s2": dict(smoothing="s2", split_twist=True, length_adjust=False, crease_width=0.0),
    "length_adjust": dict(smoothing="s2", split_twist=True, length_adjust=True, crease_width=0.0),
    "default": {},
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", default="1,0", help="comma-separated CPU thread counts (0: all usable)")
    args = parser.parse_args()
    init_warp()
    print(f"# machine: {machine()}; device: cpu")
    skeleton, mesh = synthetic_rig(args.size)
    poses = [random_rigid_pose(skeleton, s) for s in range(4)]
    calls = max(3, min(200, 2_000_000 // args.size))
    name = f"synthetic{args.size // 1000}k"

    # The peer first and last, so that drift of the machine over the run shows in its two figures.
    def peer():
        return usdskel_lbs_peer(skeleton, mesh, poses[1], repeats=args.repeats, calls=calls)

    before = peer()
    results = {}
    for threads in [int(t) for t in args.threads.split(",") if t]:
        label = f"threads{threads or cpu_thread_count()}"
        for stage, options in STAGES.items():
            deformer = wd.make_deformer("attach", skeleton, mesh, settings=wd.AttachmentSettings(**options),
                                        device="cpu", threads=threads or None)
            deformer.deform(poses[0])  # warm-up: module load, first launch
            frame = iter(range(10**9))
            results[f"{stage}.{label}"] = measure(lambda d=deformer, f=frame: d.deform(poses[next(f) % len(poses)]),
                                                  repeats=args.repeats, calls=calls, sync_device="cpu")
            del deformer
    after = peer()
    for key, stats in results.items():
        print(f"{name}.attach_{key}.ms {stats['median'] * 1e3:.4f}    # {fmt_ms(stats)}")
    print(f"{name}.usd_lbs_parallel_before.ms {before['median'] * 1e3:.4f}    # {fmt_ms(before)}")
    print(f"{name}.usd_lbs_parallel_after.ms {after['median'] * 1e3:.4f}    # {fmt_ms(after)}")
    peer_time = min(before["median"], after["median"])
    for key, stats in results.items():
        print(f"{name}.ratio.usd_lbs_parallel_over_{key} {peer_time / stats['median']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
