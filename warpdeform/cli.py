"""Command line: ``warpdeform bake``.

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


def add_frames_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--frames",
        metavar="FRAMESPEC",
        help="frames to bake, as usdrecord spells them (1:48, 1:48x2, 10); "
        "default: the stage's start to end time code, step 1. Animation keys inside the range are added.",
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
    bake.add_argument("--force", action="store_true", help="replace OUTPUT if it exists")
    bake.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    bake.add_argument("--json", action="store_true", help="print a JSON report on stdout instead of the summary")
    return parser


def _bake(args) -> int:
    from .bake import bake, default_output_path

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
    )
    if args.json:
        print(json.dumps(report.to_json_dict(), indent=2))
    elif not args.quiet:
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
        raise InputError(f"unknown command {args.command!r}")
    except InputError as error:
        print(f"warpdeform: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("warpdeform: interrupted", file=sys.stderr)
        return 130
