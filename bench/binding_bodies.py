"""Binding robustness on issue 9's capsule bodies: for every bind mode, what a 60-degree hip flexion, a
60-degree arm raise and both limbs of opposite sides at once (hip 50, the other arm 70 degrees) do to the
limbs (warpdeform.quality.limb_motion).

Columns, as in the issue: vertices of other limbs that move (outside the moved joints' blend margins:
max displacement, count above 1e-3 of the height), the moved limb's vertices left behind (outside the
margins: max distance from the rigid motion of the limb's root joint, count), worst edge stretch (posed /
rest length) beside its floor (the least worst stretch that any deformation meeting both motion
tolerances can have, ``LimbMotion.stretch_floor``: above 3x the issue's three criteria contradict each
other at that pose), misbound (labelled vertices outside every limb root's margin bound to another limb's
bones). The issue's body (``issue9_body``, 3.9 tall) is bound with its two skin-weight paintings' driving
joints (one joint per bone, one joint per limb); the randomised family (``random_body``) with one joint
per bone, aggregated over seeds as worst / median, lengths relative to each body's height.

    python bench/binding_bodies.py [--spacing 0.032] [--seeds 50] [--first-seed 0] [--family-spacing 0.05]
                                   [--device cpu] [--modes closest,repair] [--skip-body]

``--first-seed 80 --seeds 10`` measures bodies the tests do not pin (seeds 80-89), to check a change on
bodies it was not tuned on.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import machine

from warpdeform.binding import bind
from warpdeform.deform import AttachmentDeformer, SeamRelaxation
from warpdeform.device import init_warp
from warpdeform.quality import limb_motion, limb_pose
from warpdeform.rigs import issue9_body, random_body
from warpdeform.types import BIND_MODES, DEFAULT_BIND_MODE

POSES = {"hip flexed 60": {"hipL": ((1, 0, 0), np.radians(-60))},
         "arm raised 60": {"shoulderL": ((0, 0, 1), np.radians(60))},
         "hip 50, arm 70": {"hipL": ((1, 0, 0), np.radians(-50)), "shoulderR": ((0, 0, 1), np.radians(-70))}}
"""Test poses {name: {joint leaf: (axis, radians)}}: one limb, then two limbs of opposite sides at once
(the issue's "one or several limbs by 50-70 degrees")."""


def measure(rig, mode, painting, device, relax=False):
    """Per pose, limb_motion of ``mode``'s binding; with ``relax``, also of the seam-relaxed deformation
    (key ``(pose, "relax")``)."""
    skeleton = rig.skeleton()
    started = time.perf_counter()
    binding = bind(rig.points, rig.triangles, skeleton, mode=mode, driving_joints=rig.driving_joints(painting), device=device)
    seconds = time.perf_counter() - started
    out = {}
    deformer = AttachmentDeformer(skeleton, binding, device=device) if relax else None
    relaxation = SeamRelaxation(deformer, rig.triangles) if relax else None
    for name, rotations in POSES.items():
        pose = limb_pose(skeleton, {rig.joint(leaf): turn for leaf, turn in rotations.items()})
        out[name] = limb_motion(rig, binding, pose, device=device)
        if relax:
            deformer.deform(pose)
            relaxation.apply(deformer.points, pose)
            out[name, "relax"] = limb_motion(rig, binding, pose, device=device, posed=deformer.download())
    return out, seconds


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spacing", type=float, default=0.032, help="the issue body's grid spacing (0.032: ~26 k vertices)")
    parser.add_argument("--seeds", type=int, default=50, help="how many bodies of the randomised family")
    parser.add_argument("--first-seed", type=int, default=0, help="the family's first seed")
    parser.add_argument("--skip-body", action="store_true", help="measure only the randomised family")
    parser.add_argument("--family-spacing", type=float, default=0.05)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seam-relax", action="store_true",
                        help="also measure each mode's deformation after seam relaxation (rows MODE+relax)")
    parser.add_argument("--modes", default=",".join(BIND_MODES),
                        help="comma-separated bind modes to measure (default: every mode)")
    args = parser.parse_args(argv)
    modes = [mode.strip() for mode in args.modes.split(",") if mode.strip()]
    unknown = sorted(set(modes) - set(BIND_MODES))
    if not modes or unknown:
        parser.error(f"--modes: unknown or empty {unknown or args.modes!r}; choose from {', '.join(BIND_MODES)}")
    init_warp()
    print(f"# binding_bodies: {machine()}; default mode {DEFAULT_BIND_MODE}\n")

    if not args.skip_body:
        measure_body(args, modes)
    if args.seeds > 0:
        measure_family(args, modes)


def measure_body(args, modes) -> None:
    rig = issue9_body(args.spacing)
    print(f"## Issue 9's body: {len(rig.points)} vertices, height {rig.height:.2f}, spacing {args.spacing}\n")
    print("| painting | mode | pose | other limbs' vertices that move (units, count) | moved limb's vertices left behind "
          "(units, count) | worst edge stretch | stretch floor | misbound | bind s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for painting, label in (("bone", "one joint per bone"), ("limb", "one joint per limb")):
        for mode in modes:
            results, seconds = measure(rig, mode, painting, args.device, relax=args.seam_relax)
            for key, m in results.items():
                pose, row_mode = (key, mode) if isinstance(key, str) else (key[0], mode + "+relax")
                print(f"| {label} | {row_mode} | {pose} | {m.other_moved_max * m.height:.3f} ({m.other_moved_count}) | "
                      f"{m.left_behind_max * m.height:.3f} ({m.left_behind_count}) | {m.worst_stretch:.1f}x | {m.stretch_floor:.2f}x | "
                      f"{100 * m.misbound:.2f} % | {seconds:.2f} |")
    sys.stdout.flush()


def measure_family(args, modes) -> None:
    started = time.perf_counter()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    bodies = [random_body(seed, args.family_spacing) for seed in seeds]
    sizes = [len(b.points) for b in bodies]
    print(f"\n## Randomised family: {args.seeds} bodies (seeds {seeds[0]}-{seeds[-1]}), spacing {args.family_spacing}, "
          f"{min(sizes)}-{max(sizes)} vertices, one joint per bone; worst / median over seeds; lengths / height; "
          f"counts: worst / median (total); failing = bodies with any count > 0 or stretch > 3x (in brackets: "
          f"with a count > 0)\n")
    print("| mode | pose | other limbs move (max / height) | count | left behind (max / height) | count | "
          "worst edge stretch | stretch floor (bodies > 3x) | misbound | failing bodies |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for mode in modes:
        rows = {}
        for b in bodies:
            results, _ = measure(b, mode, "bone", args.device, relax=args.seam_relax)
            for key, m in results.items():
                rows.setdefault(key, []).append((m.other_moved_max, m.other_moved_count, m.left_behind_max, m.left_behind_count,
                                   m.worst_stretch, m.misbound, m.stretch_floor))
        for key, values in rows.items():
            pose, row_mode = (key, mode) if isinstance(key, str) else (key[0], mode + "+relax")
            v = np.array(values)
            counted = (v[:, 1] > 0) | (v[:, 3] > 0)
            failing = int((counted | (v[:, 4] > 3.0)).sum())
            cells = [f"{v[:, k].max():.3g} / {np.median(v[:, k]):.3g}" for k in range(4)]
            for k in (1, 3):
                cells[k] += f" ({int(v[:, k].sum())})"
            print(f"| {row_mode} | {pose} | {cells[0]} | {cells[1]} | {cells[2]} | {cells[3]} | "
                  f"{v[:, 4].max():.1f}x / {np.median(v[:, 4]):.1f}x | "
                  f"{v[:, 6].max():.2f}x / {np.median(v[:, 6]):.2f}x ({int((v[:, 6] > 3.0).sum())}) | "
                  f"{100 * v[:, 5].max():.2f} % / {100 * np.median(v[:, 5]):.2f} % | "
                  f"{failing} / {len(bodies)} ({int(counted.sum())}) |")
        sys.stdout.flush()
    print(f"\nfamily: {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
