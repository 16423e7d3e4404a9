"""Command line: ``warpdeform bake``, ``warpdeform bind``, ``warpdeform compare``.

Exit status: 0 on success, 2 on bad input or options (one line on stderr naming the file, prim or
joint; nothing written), 1 on an unexpected internal error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from importlib import resources

from .errors import InputError
from .types import BIND_MODES, DEFAULT_BIND_MODE

__all__ = ["EXAMPLE_NAME", "build_parser", "example_path", "main"]

EXAMPLE_NAME = "twisting_arm.usda"


def example_path() -> str:
    """Path of the packaged example character (installed with the package)."""
    return str(resources.files("warpdeform.usd_examples") / EXAMPLE_NAME)


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as a one-line InputError (exit 2) instead of exiting."""

    def error(self, message):
        raise InputError(f"{self.prog}: {message}")


def add_device_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="cpu", help="Warp device: cpu or cuda:0")


def add_writer_args(parser: argparse.ArgumentParser, output: str, *, quiet: str, json: str) -> None:
    """--force, --quiet and --json of a command that writes ``output``."""
    parser.add_argument("--force", action="store_true", help=f"replace {output} if it exists")
    parser.add_argument("--quiet", action="store_true", help=quiet)
    parser.add_argument("--json", action="store_true", help=json)


def add_frames_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--frames",
        metavar="FRAMESPEC",
        help="frames to bake, as usdrecord spells them (1:48, 1:48x2, 10); "
        "default: the stage's start to end time code, step 1. Animation keys inside the range are added.",
    )


def add_joint_args(parser: argparse.ArgumentParser) -> None:
    """Options of attachment deformation at joints (``--method attach``); defaults as AttachmentSettings."""
    group = parser.add_argument_group("joints (attach)")
    group.add_argument("--smoothing", choices=["s2", "s1", "none"], default="s2",
                       help="joint blend: s2 symmetric half-angle, s1 one-sided, none rigid bones")
    group.add_argument("--profile", choices=["linear", "smoothstep"], default="linear", help="blend profile across a zone")
    group.add_argument("--no-twist-split", action="store_true", help="do not distribute twist along the parent bone")
    group.add_argument("--no-length-adjust", action="store_true", help="keep the tip on the convex side of bends")
    group.add_argument("--crease-width", type=float, default=0.25, metavar="W",
                       help="concave side: smooth band next to the joint as a fraction of its zone (0 = fully smooth)")
    group.add_argument("--concave-clamp", action="store_true", help="shorten concave scale vectors at the bisector plane")
    group.add_argument("--squash", action="store_true", help="volume-preserving stretch (radius / sqrt(stretch))")
    group.add_argument("--influence", action="append", default=[], metavar="JOINT=LENGTH",
                       help="influence length of a joint's zone in scene units (repeatable; JOINT is a joint path or name)")


def add_bind_mode_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bind", choices=list(BIND_MODES), default=None, metavar="MODE",
                        help="bind every mesh afresh with MODE (" + ", ".join(BIND_MODES) + "); default: a mesh's "
                        f"stored binding (warpdeform bind), else {DEFAULT_BIND_MODE}")


def joint_settings(args):
    """AttachmentSettings from the options of :func:`add_joint_args`."""
    from .types import AttachmentSettings

    influence = {}
    for item in args.influence:
        name, sep, value = item.partition("=")
        try:
            length = float(value)
        except ValueError:
            length = float("nan")
        if not sep or not name or not (length > 0.0):
            raise InputError(f"--influence {item!r}: expected JOINT=LENGTH with a positive length")
        influence[name] = length
    return AttachmentSettings(
        smoothing=args.smoothing, profile=args.profile, split_twist=not args.no_twist_split,
        length_adjust=not args.no_length_adjust, crease_width=args.crease_width, concave_clamp=args.concave_clamp,
        squash=args.squash, influence=influence,
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="warpdeform", description="Attachment-based character deformation on NVIDIA Warp.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    bake = sub.add_parser(
        "bake",
        help="bake the deformation of every skinned mesh into a new USD layer",
        description="Bake every skinned mesh of INPUT into OUTPUT, a new layer that sublayers INPUT and "
        "holds only overs (points, extent, normals; skinning switched off). INPUT is never modified.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    bake.add_argument(
        "input", nargs="?", metavar="INPUT",
        help="UsdSkel file (.usd, .usda, .usdc, .usdz); default: the packaged example " + EXAMPLE_NAME,
    )
    bake.add_argument(
        "-o", "--output", metavar="OUTPUT",
        help="layer to write (.usda, .usdc or .usd); default: INPUT_STEM.baked.usdc beside INPUT "
        "(in the current folder for the packaged example)",
    )
    add_frames_args(bake)
    bake.add_argument("--method", choices=["attach", "lbs", "dqs"], default="attach",
                      help="attach: attachment deformation; lbs/dqs: the asset's own weights")
    add_device_args(bake)
    add_writer_args(bake, "OUTPUT", quiet="no progress bar, no summary line",
                    json="print a JSON report on stdout instead of the summary")
    add_bind_mode_arg(bake)
    add_joint_args(bake)

    bind = sub.add_parser(
        "bind",
        help="bind every skinned mesh and store the binding in a new USD layer",
        description="Compute the attachment binding of every skinned mesh of INPUT and write it to BINDING, a "
        "new layer that sublayers INPUT and holds the binding as primvars on each mesh (names in README.md). "
        "bake and compare use a stored binding. INPUT is never modified.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    bind.add_argument("input", metavar="INPUT", help="UsdSkel file (.usd, .usda, .usdc, .usdz)")
    bind.add_argument("-o", "--output", metavar="BINDING",
                      help="layer to write (.usda, .usdc or .usd); default: INPUT_STEM.binding.usda beside INPUT")
    bind.add_argument("--mode", choices=list(BIND_MODES), default=DEFAULT_BIND_MODE,
                      help="closest: closest projection; visibility: + visibility rays; envelope: + limb radii; "
                      "repair: + adjacency repair; smooth: + attachment smoothing (B1); smooth-mesh: B2; "
                      "contract: mesh contraction")
    bind.add_argument("--report", action="store_true", help="print the binding-quality report per mesh")
    add_device_args(bind)
    add_writer_args(bind, "BINDING", quiet="no summary line", json="print a JSON report (quality included) on stdout")

    compare = sub.add_parser(
        "compare",
        help="joint-quality metrics of attach, lbs and dqs side by side",
        description="Deform every skinned mesh of INPUT with each method over the frames and print a table of "
        "METHOD.md section 7 metrics per mesh (volume, bulge, candy wrapper, creases, self-intersections, "
        "rigidity outside joints). Nothing is written.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    compare.add_argument("input", metavar="INPUT", help="UsdSkel file")
    add_frames_args(compare)
    compare.add_argument("--methods", default="attach,lbs,dqs", help="comma-separated methods to compare")
    add_device_args(compare)
    compare.add_argument("--json", action="store_true", help="print the full report as JSON")
    add_bind_mode_arg(compare)
    add_joint_args(compare)
    return parser


def _bake(args) -> int:
    from .jobs import bake, default_output_path

    input_path = args.input
    output_path = args.output
    if input_path is None:
        input_path = example_path()
        if output_path is None:
            output_path = default_output_path(input_path, folder=os.getcwd())
    show_progress = not (args.quiet or args.json) and sys.stderr.isatty()
    report = bake(
        input_path,
        output_path,
        frames=args.frames,
        method=args.method,
        device=args.device,
        force=args.force,
        progress=show_progress,
        settings=joint_settings(args),
        bind_mode=args.bind,
    )
    if args.json:
        print(json.dumps(report.to_json_dict(), indent=2))
    elif not args.quiet:
        for warning in report.warnings:
            print(f"warning: {warning}", file=sys.stderr)
        print(report.summary())
    return 0


def _compare(args) -> int:
    from .jobs import compare
    from .quality import format_table

    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    report = compare(args.input, frames=args.frames, methods=methods, device=args.device, settings=joint_settings(args),
                     bind_mode=args.bind)
    print(json.dumps(report, indent=2, default=float) if args.json else format_table(report))
    return 0


def _bind(args) -> int:
    from dataclasses import asdict

    from .jobs import bind_layer

    report = bind_layer(args.input, args.output, mode=args.mode, device=args.device, force=args.force)
    if args.json:
        print(json.dumps(asdict(report), indent=2))
        return 0
    if args.report:
        print(report.table())
    if not args.quiet:
        for warning in report.warnings:
            print(f"warning: {warning}", file=sys.stderr)
        print(report.summary())
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    try:
        args = build_parser().parse_args(argv)
        if args.command == "bake":
            return _bake(args)
        if args.command == "compare":
            return _compare(args)
        if args.command == "bind":
            return _bind(args)
        raise InputError(f"unknown command {args.command!r}")
    except InputError as error:
        print(f"warpdeform: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("warpdeform: interrupted", file=sys.stderr)
        return 130
