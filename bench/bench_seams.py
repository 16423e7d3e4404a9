"""Seam relaxation's cost (``bake --seam-relax``, warpdeform.deform.SeamRelaxation) on issue 9's body.

Per grid spacing: the relaxation's set-up (seam lists, zone owners, one sparse LU) and its per-frame time
beside the attachment deformation's own and the standard peer's (``UsdSkel.SkinPointsLBS``, parallel,
with the body's one-joint-per-bone weights), all measured in this run on this machine, at the two-limb
test pose (hip 50, other arm 70 degrees: two zones solved) and with every joint turned 20 degrees about
a random axis (every zone solved, what an animation's frames cost). Prints ``name.metric value`` lines.

On the shared assets (``WARPDEFORM_ASSETS``; skipped when unset): over each mesh's whole animation, the
worst edge stretch (posed / rest edge length, the mesh frame's scale divided out) of the deformation
alone and relaxed, the largest relaxation move (of the rest bounding-box diagonal), the largest
frame-to-frame step of either (a relaxation that switched on or off between frames would jump), and the
per-frame times.

    python bench/bench_seams.py [--spacings 0.05,0.032,0.016] [--device cpu] [--repeats 5] [--calls 10]
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import time
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from binding_bodies import POSES
from common import fmt_ms, machine, measure, usdskel_lbs_peer

from warpdeform.binding import bind, mesh_edges
from warpdeform.deform import AttachmentDeformer, SeamRelaxation, make_deformer
from warpdeform.device import init_warp
from warpdeform.quality import limb_motion, limb_pose, worst_edge_stretch
from warpdeform.rigs import issue9_body
from warpdeform.usd import SkelStage


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spacings", default="0.05,0.032,0.016")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--calls", type=int, default=10)
    parser.add_argument("--orderings", action="store_true",
                        help="also time SuperLU orderings on each body's zone blocks (same run): the default "
                        "COLAMD against the symmetric mode SeamRelaxation uses")
    args = parser.parse_args(argv)
    init_warp()
    print(f"# bench_seams: {machine()}; device {args.device}")
    small = issue9_body(0.12)  # loads the kernels' modules, so that set-up times leave out compilation
    SeamRelaxation(AttachmentDeformer(small.skeleton(), bind(small.points, small.triangles, small.skeleton(),
                                                             device=args.device), device=args.device), small.triangles)
    for spacing in (float(s) for s in args.spacings.split(",") if s):
        measure_spacing(spacing, args)
    folder = os.environ.get("WARPDEFORM_ASSETS")
    if folder:
        for path in sorted(glob.glob(os.path.join(folder, "*.usd*"))):
            measure_asset(path, args)


def measure_asset(path: str, args) -> None:
    source = SkelStage(path)
    stage = source.stage
    frames = np.arange(stage.GetStartTimeCode(), stage.GetEndTimeCode() + 0.5, 1.0)
    name = os.path.splitext(os.path.basename(path))[0]
    for r, rig in enumerate(source.rigs):
        for m, mesh in enumerate(rig.meshes):
            deformer = make_deformer("attach", rig.skeleton, mesh, device=args.device)
            relax = SeamRelaxation(deformer, mesh.triangles())
            edges = mesh_edges(mesh.triangles())
            rest = mesh.points.astype(np.float64)
            worst = np.zeros(2)
            step = np.zeros(2)
            moved = 0.0
            seconds = np.zeros(2)
            previous = None
            for t in frames:
                pose, to_mesh = source.joint_transforms(r, t), source.skel_to_mesh(r, m, t)
                started = time.perf_counter()
                deformer.deform(pose, to_mesh)
                plain = deformer.download().astype(np.float64)
                middle = time.perf_counter()
                relax.apply(deformer.points, pose, to_mesh)
                relaxed = deformer.download().astype(np.float64)
                seconds += (middle - started, time.perf_counter() - middle)
                scale = float(np.cbrt(abs(np.linalg.det(to_mesh[:3, :3]))))
                for k, points in enumerate((plain, relaxed)):
                    worst[k] = max(worst[k], worst_edge_stretch(rest, points, edges, scale=scale, min_fraction=1e-9))
                    if previous is not None:
                        step[k] = max(step[k], float(np.linalg.norm(points - previous[k], axis=1).max()))
                moved = max(moved, float(np.abs(relaxed - plain).max()))
                previous = (plain, relaxed)
            diagonal = float(np.linalg.norm(rest.max(0) - rest.min(0)))
            label = f"seams.asset.{name}.{m}"
            print(f"# {name} {mesh.path}: {mesh.point_count} points, {len(frames)} frames, "
                  f"{len(relax.seam_edges)} seam edges, {len(relax.zone_vertices)} zone vertices")
            print(f"{label}.worst_stretch {worst[0]:.3f} {worst[1]:.3f}")
            print(f"{label}.max_move_of_diagonal {moved / diagonal:.4f}")
            print(f"{label}.max_frame_step_of_diagonal {step[0] / diagonal:.4f} {step[1] / diagonal:.4f}")
            print(f"{label}.deform_ms {seconds[0] * 1e3 / len(frames):.3f}")
            print(f"{label}.relax_ms {seconds[1] * 1e3 / len(frames):.3f}")
            sys.stdout.flush()


def measure_spacing(spacing: float, args) -> None:
    rig = issue9_body(spacing)
    skeleton = rig.skeleton()
    n = len(rig.points)
    binding = bind(rig.points, rig.triangles, skeleton, driving_joints=rig.driving_joints("bone"), device=args.device)
    deformer = AttachmentDeformer(skeleton, binding, device=args.device)
    started = time.perf_counter()
    relax = SeamRelaxation(deformer, rig.triangles)
    setup = time.perf_counter() - started
    if args.orderings:
        compare_orderings(f"seams.{n}", deformer, rig.triangles, args)
    two_limbs = limb_pose(skeleton, {rig.joint(leaf): turn for leaf, turn in POSES["hip 50, arm 70"].items()})
    rng = np.random.default_rng(0)
    every = limb_pose(skeleton, {j: (rng.normal(size=3), np.radians(20.0)) for j in range(skeleton.joint_count)
                                 if skeleton.joint_parent[j] >= 0})
    print(f"# {n} vertices (spacing {spacing}), {len(relax.zone_vertices)} in zones, {len(relax.seam_edges)} seam "
          f"edges, set-up {setup:.3f} s")
    print(f"seams.{n}.setup_s {setup:.3f}")
    for label, pose in (("two_limbs", two_limbs), ("every_joint", every)):
        measure_pose(f"seams.{n}.{label}", rig, binding, deformer, relax, pose, args)


def compare_orderings(name, deformer, triangles, args) -> None:
    """Factor and solve time (three right-hand sides, every zone block) per SuperLU ordering, on the
    blocks SeamRelaxation builds (captured while it factors them)."""
    import scipy.sparse.linalg as spla

    blocks = []
    factor = spla.splu

    def capture(matrix, **options):
        blocks.append(matrix.tocsc())
        return factor(matrix, **options)

    spla.splu = capture
    try:
        SeamRelaxation(deformer, triangles)
    finally:
        spla.splu = factor
    rng = np.random.default_rng(0)
    rhs = [rng.normal(size=(b.shape[0], 3)) for b in blocks]
    for label, options in (("colamd", {}), ("symmetric_mmd", dict(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                                                   options={"SymmetricMode": True}))):
        started = time.perf_counter()
        factors = [factor(b, **options) for b in blocks]
        factored = time.perf_counter() - started
        stats = measure(lambda factors=factors: [f.solve(x) for f, x in zip(factors, rhs, strict=True)],
                        repeats=args.repeats, calls=args.calls)
        fill = sum(f.L.nnz + f.U.nnz for f in factors)
        print(f"{name}.lu_{label}.factor_s {factored:.3f}")
        print(f"{name}.lu_{label}.solve_all_ms {stats['median'] * 1e3:.3f}")
        print(f"{name}.lu_{label}.fill {fill}")


def measure_pose(name, rig, binding, deformer, relax, pose, args) -> None:
    """The per-frame times at ``pose``: the deformation alone, with the relaxation, and the peer."""
    skeleton = rig.skeleton()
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
    print(f"# {name}: deform {fmt_ms(plain_stats)}; deform + relax {fmt_ms(relaxed_stats)}; UsdSkel LBS {fmt_ms(peer)}")
    print(f"{name}.deform_ms {plain_stats['median'] * 1e3:.3f}")
    print(f"{name}.deform_relax_ms {relaxed_stats['median'] * 1e3:.3f}")
    print(f"{name}.relax_ms {(relaxed_stats['median'] - plain_stats['median']) * 1e3:.3f}")
    print(f"{name}.usdskel_lbs_ms {peer['median'] * 1e3:.3f}")
    print(f"{name}.deform_relax_vs_usdskel_lbs {peer['median'] / relaxed_stats['median']:.3f}")
    print(f"{name}.worst_stretch {before.worst_stretch:.2f} {after.worst_stretch:.2f}")
    print(f"{name}.other_moved_left_behind {before.other_moved_count},{before.left_behind_count} "
          f"{after.other_moved_count},{after.left_behind_count}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
