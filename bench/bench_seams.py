"""Seam relaxation's cost (``bake --seam-relax``, warpdeform.deform.SeamRelaxation) on issue 9's body.

Per grid spacing: the relaxation's set-up (seam lists, zone owners, one sparse LU) and its per-frame time
beside the attachment deformation's own and the standard peer's (``UsdSkel.SkinPointsLBS``, parallel,
with the body's one-joint-per-bone weights), all measured in this run on this machine, at the two-limb
test pose (hip 50, other arm 70 degrees). Prints ``name.metric value`` lines.

    python bench/bench_seams.py [--spacings 0.05,0.032,0.016] [--device cpu] [--repeats 5] [--calls 10]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from binding_bodies import POSES
from common import fmt_ms, machine, measure, usdskel_lbs_peer

from warpdeform.binding import bind
from warpdeform.deform import AttachmentDeformer, SeamRelaxation
from warpdeform.device import init_warp
from warpdeform.quality import limb_motion, limb_pose
from warpdeform.rigs import issue9_body


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spacings", default="0.05,0.032,0.016")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--calls", type=int, default=10)
    args = parser.parse_args(argv)
    init_warp()
    print(f"# bench_seams: {machine()}; device {args.device}")
    small = issue9_body(0.12)  # loads the kernels' modules, so that set-up times leave out compilation
    SeamRelaxation(AttachmentDeformer(small.skeleton(), bind(small.points, small.triangles, small.skeleton(),
                                                             device=args.device), device=args.device), small.triangles)
    for spacing in (float(s) for s in args.spacings.split(",")):
        measure_spacing(spacing, args)


def measure_spacing(spacing: float, args) -> None:
    rig = issue9_body(spacing)
    skeleton = rig.skeleton()
    n = len(rig.points)
    binding = bind(rig.points, rig.triangles, skeleton, driving_joints=rig.driving_joints("bone"), device=args.device)
    deformer = AttachmentDeformer(skeleton, binding, device=args.device)
    started = time.perf_counter()
    relax = SeamRelaxation(deformer, rig.triangles)
    setup = time.perf_counter() - started
    pose = limb_pose(skeleton, {rig.joint(leaf): turn for leaf, turn in POSES["hip 50, arm 70"].items()})
    deformer.deform(pose)
    relax.apply(deformer.points, pose)  # compile and warm up

    def plain():
        deformer.deform(pose)
        deformer.download()

    def relaxed():
        deformer.deform(pose)
        relax.apply(deformer.points, pose)
        deformer.download()

    plain_stats = measure(plain, repeats=args.repeats, calls=args.calls)
    relaxed_stats = measure(relaxed, repeats=args.repeats, calls=args.calls)
    indices, weights = rig.skin_weights("bone")
    mesh = SimpleNamespace(points=np.asarray(rig.points, np.float32), joint_indices=indices, joint_weights=weights,
                           geom_bind=np.eye(4))
    peer = usdskel_lbs_peer(skeleton, mesh, pose, repeats=args.repeats, calls=args.calls)
    deformer.deform(pose)
    relax.apply(deformer.points, pose)
    before = limb_motion(rig, binding, pose)
    after = limb_motion(rig, binding, pose, posed=deformer.download())
    name = f"seams.{n}"
    print(f"# {n} vertices (spacing {spacing}), {len(relax.zone_vertices)} in zones, {len(relax.seam_edges)} seam edges")
    print(f"# deform {fmt_ms(plain_stats)}; deform + relax {fmt_ms(relaxed_stats)}; UsdSkel LBS {fmt_ms(peer)}")
    print(f"{name}.setup_s {setup:.3f}")
    print(f"{name}.deform_ms {plain_stats['median'] * 1e3:.3f}")
    print(f"{name}.deform_relax_ms {relaxed_stats['median'] * 1e3:.3f}")
    print(f"{name}.relax_ms {(relaxed_stats['median'] - plain_stats['median']) * 1e3:.3f}")
    print(f"{name}.usdskel_lbs_ms {peer['median'] * 1e3:.3f}")
    print(f"{name}.deform_relax_vs_usdskel_lbs {peer['median'] / relaxed_stats['median']:.3f}")
    print(f"{name}.worst_stretch {before.worst_stretch:.2f} {after.worst_stretch:.2f}")
    print(f"{name}.other_left_behind {before.other_moved_count},{before.left_behind_count} "
          f"{after.other_moved_count},{after.left_behind_count}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
