"""Per-frame deform time against points, beside the device's own copy bandwidth, and a log-log plot.

For each size of the synthetic 50-joint rig (``common.synthetic_rig``: 68 % of its vertices in a joint
zone) and a device: one frame of the default attach model, of the rigid attach model and of our LBS
(median over ``--repeats`` of 4 poses), UsdSkel's parallel float LBS on the same points (CPU), and a
device-to-device copy of the frame's output array (``wp.copy`` of n vec3: 12 bytes read and 12
written per point) measured in the same run. Prints ``name.metric value`` lines: the times, the attach
frame's time in copies of its output (``attach_over_copy``), the effective bandwidth of that copy, and
the log-log slope of time against points above the launch floor (sizes >= 100 k; linear is 1). Writes
the plot of every series (``--plot``, PNG, drawn with Pillow).

The bake's pipeline per frame (``pipeline<n>.*``, sizes >= 100 k, ``--block`` frames a block): the packaged
arm's skeleton and animation around one dense tube of n points (bench_bake's ``dense_arm``), the default
attach model deformed a block of frames at a time (``deform_block``) with its vertex normals and extents
(``compute_block_normals``, ``block_extents``: the small extent parts are read back, the points and normals
are not), divided by the block's frames; and its effective bandwidth against the copy's (the deform kernel
reads 24 B of binding and writes 12 B per point; normals and extent traffic not counted).

    python bench/bench_scaling.py [--device cpu] [--sizes 10000,100000,1000000,4000000] [--plot bench/scaling_cpu.png]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import machine, measure, random_rigid_pose, synthetic_rig, usdskel_lbs_peer

import warpdeform as wd
from warpdeform.device import init_warp

SERIES = ("attach", "attach_rigid", "lbs", "usd_lbs_parallel", "copy")
COLOURS = {"attach": (200, 60, 40), "attach_rigid": (230, 150, 40), "lbs": (60, 120, 200),
           "usd_lbs_parallel": (40, 160, 90), "copy": (120, 120, 120)}


def run_size(n: int, device: str, repeats: int) -> dict[str, float]:
    skeleton, mesh = synthetic_rig(n)
    poses = [random_rigid_pose(skeleton, s) for s in range(4)]
    calls = max(3, min(200, 2_000_000 // n))
    times = {}
    rigid = wd.AttachmentSettings(smoothing="none", split_twist=False, length_adjust=False, crease_width=0.0)
    for name, method, settings in (("attach", "attach", None), ("attach_rigid", "attach", rigid), ("lbs", "lbs", None)):
        deformer = wd.make_deformer(method, skeleton, mesh, settings=settings, device=device)
        deformer.deform(poses[0])
        frame = iter(range(10**9))
        times[name] = measure(lambda d=deformer, f=frame: d.deform(poses[next(f) % 4]), repeats=repeats, calls=calls,
                              sync_device=device)["median"]
        if name == "attach":
            source = deformer.points
            target = wp.empty_like(source)
            times["copy"] = measure(lambda t=target, s=source: wp.copy(t, s), repeats=repeats, calls=calls,
                                    sync_device=device)["median"]
    if device == "cpu" or not device.startswith("cuda"):
        times["usd_lbs_parallel"] = usdskel_lbs_peer(skeleton, mesh, poses[1], repeats=repeats, calls=calls)["median"]
    return times


def run_pipeline(n: int, device: str, repeats: int, block: int, folder: str) -> dict[str, float]:
    """Per frame: a block of ``block`` frames of the default attach model with normals and extents."""
    from bench_bake import dense_arm

    from warpdeform.deform import MeshGeometry
    from warpdeform.usd import SkelStage

    source = SkelStage(dense_arm(folder, n, frames=4 * block, name=f"pipeline{n}"))
    rig = source.rigs[0]
    mesh = rig.meshes[0]
    joints = source.joint_transform_samples(0, [float(t) for t in range(1, 4 * block + 1)])
    deformer = wd.make_deformer("attach", rig.skeleton, mesh, device=device, frames=block)
    geometry = MeshGeometry(mesh, wp.get_device(device), with_normals=True, frames=block)
    blocks = iter(range(10**9))

    def one_block():
        first = (next(blocks) % 4) * block
        points = deformer.deform_block(joints[first:first + block])
        geometry.compute_block_normals(points, block)
        geometry.block_extents(points, block)

    one_block()
    calls = max(2, min(50, 4_000_000 // (n * block)))
    per_block = measure(one_block, repeats=repeats, calls=calls, sync_device=device)["median"]
    deform_only = measure(lambda: deformer.deform_block(joints[:block]), repeats=repeats, calls=calls,
                          sync_device=device)["median"]
    return {"frame": per_block / block, "deform_frame": deform_only / block}


def slope(sizes: list[int], values: list[float]) -> float:
    """Least-squares slope of log(time) against log(points)."""
    x, y = np.log(np.asarray(sizes, float)), np.log(np.asarray(values, float))
    return float(np.polyfit(x, y, 1)[0])


def plot(path: str, sizes: list[int], table: dict[str, list[float]], title: str) -> None:
    """A log-log plot of time per frame (ms) against points, one polyline per series."""
    from PIL import Image, ImageDraw

    width, height, margin = 900, 600, 80
    image = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(image)
    values = [v for series in table.values() for v in series if v > 0]
    x_low, x_high = math.floor(math.log10(min(sizes))), math.ceil(math.log10(max(sizes)))
    y_low, y_high = math.floor(math.log10(min(values) * 1e3)), math.ceil(math.log10(max(values) * 1e3))

    def at(points, ms):
        fx = (math.log10(points) - x_low) / max(x_high - x_low, 1)
        fy = (math.log10(ms) - y_low) / max(y_high - y_low, 1)
        return margin + fx * (width - 2 * margin), height - margin - fy * (height - 2 * margin)

    for decade in range(x_low, x_high + 1):
        x, _ = at(10**decade, 10**y_low)
        draw.line([(x, margin), (x, height - margin)], fill=(225, 225, 225))
        draw.text((x - 12, height - margin + 8), f"1e{decade}", fill="black")
    for decade in range(y_low, y_high + 1):
        _, y = at(10**x_low, 10**decade)
        draw.line([(margin, y), (width - margin, y)], fill=(225, 225, 225))
        draw.text((12, y - 6), f"{10.0**decade:g} ms", fill="black")
    draw.rectangle([margin, margin, width - margin, height - margin], outline="black")
    for row, (name, series) in enumerate(table.items()):
        pts = [at(n, v * 1e3) for n, v in zip(sizes, series, strict=True) if v > 0]
        draw.line(pts, fill=COLOURS[name], width=3)
        for px, py in pts:
            draw.ellipse([px - 4, py - 4, px + 4, py + 4], fill=COLOURS[name])
        draw.text((margin + 12, margin + 10 + 16 * row), name, fill=COLOURS[name])
    draw.text((margin, 20), title, fill="black")
    draw.text((width // 2 - 40, height - 35), "points per frame", fill="black")
    image.save(path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sizes", default="10000,100000,1000000,4000000")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--plot", default=None, help="PNG to write (default: none)")
    parser.add_argument("--block", type=int, default=8, help="frames per block of the pipeline figures")
    args = parser.parse_args()
    init_warp()
    sizes = [int(s) for s in args.sizes.split(",")]
    print(f"# machine: {machine()}; device: {args.device}")
    table: dict[str, list[float]] = {name: [] for name in SERIES}
    for n in sizes:
        times = run_size(n, args.device, args.repeats)
        for name in SERIES:
            table[name].append(times.get(name, 0.0))
        for name, value in times.items():
            print(f"points{n}.{name}.ms {value * 1e3:.4f}")
        print(f"points{n}.attach_over_copy {times['attach'] / times['copy']:.1f}")
        print(f"points{n}.copy_gb_per_s {24 * n / times['copy'] / 1e9:.2f}    # 12 B read + 12 B written per point")
        if n >= 100_000:
            with tempfile.TemporaryDirectory() as folder:
                pipeline = run_pipeline(n, args.device, args.repeats, args.block, folder)
            print(f"pipeline{n}.attach_block_frame.ms {pipeline['frame'] * 1e3:.4f}    # deform + normals + extent, "
                  f"blocks of {args.block}")
            print(f"pipeline{n}.attach_block_deform_frame.ms {pipeline['deform_frame'] * 1e3:.4f}")
            bandwidth = 36 * n / pipeline["deform_frame"]
            print(f"pipeline{n}.deform_gb_per_s {bandwidth / 1e9:.2f}    # 24 B read + 12 B written per point")
            print(f"pipeline{n}.deform_fraction_of_copy_bandwidth {bandwidth / (24 * n / times['copy']):.2f}")
        sys.stdout.flush()
    above = [i for i, n in enumerate(sizes) if n >= 100_000]
    if len(above) >= 2:
        for name in SERIES:
            if all(table[name][i] > 0 for i in above):
                print(f"slope.{name} {slope([sizes[i] for i in above], [table[name][i] for i in above]):.3f}")
    if args.plot:
        table = {name: series for name, series in table.items() if any(series)}
        plot(args.plot, sizes, table, f"time per frame, {args.device} ({machine()})")
        print(f"# plot -> {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
