"""Command line: ``warpdeform bake``, ``warpdeform bind``, ``warpdeform compare``, ``warpdeform render``,
``warpdeform pose``, ``warpdeform sculpt``, ``warpdeform batch``, ``warpdeform view``.

Exit status: 0 on success, 2 on bad input or options (one line on stderr naming the file, prim,
joint or option; nothing written), 128 + the signal's number when stopped by SIGINT (130), SIGHUP
(129) or SIGTERM (143) (one line; the temporary file removed, nothing written), 1 on an unexpected
internal error. README.md, "Exit status", lists every refusal.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from importlib import resources

from warpdeform.errors import InputError
from warpdeform.jobs.sheet import add_binding_picture_args, add_sheet_args
from warpdeform.jobs.signals import exit_status, terminate_as_interrupt
from warpdeform.jobs.times import DEFAULT_MAX_SAMPLES
from warpdeform.types import BIND_MODES, DEFAULT_BIND_MODE, AttachmentSettings

__all__ = ["EXAMPLE_NAME", "build_parser", "example_path", "main"]

EXAMPLE_NAME = "twisting_arm.usda"


def example_path() -> str:
    """Path of the packaged example character (installed with the package)."""
    return str(resources.files("warpdeform.usd_examples") / EXAMPLE_NAME)


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as a one-line InputError (exit 2) instead of exiting."""

    def error(self, message):
        raise InputError(f"{self.prog}: {message}")


def _nonempty(value: str) -> str:
    """argparse type of a string option: an empty value is refused, never taken for the default."""
    if not value.strip():
        raise argparse.ArgumentTypeError("empty value")
    return value


def _whole_number(value: str, minimum: int, hint: str = "") -> int:
    """argparse type helper: ``value`` as an int of at least ``minimum`` (``hint`` ends the message)."""
    try:
        number = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a whole number") from None
    if number < minimum:
        raise argparse.ArgumentTypeError(f"{value!r} must be at least {hint or minimum}")
    return number


def _positive_int(value: str) -> int:
    return _whole_number(value, 1)


def _clip_frames(value: str) -> int:
    return _whole_number(value, 0, "1 (or 0 for one layer)")


def _size(value: str) -> int:
    from warpdeform.jobs.times import parse_size

    try:
        return parse_size(value)
    except InputError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a size such as 4G, 512M or a number of bytes "
                                         "(at least 1)") from None


# Options whose value may start with "-" (a negative frame such as -5:-1), which argparse would take for
# an option unless written --frames=-5:-1; see _join_negative_values.
_NEGATIVE_VALUE_OPTIONS = ("--frames", "--time")
_NEGATIVE_VALUE = re.compile(r"^-[0-9.]")


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--frames -5:-1`` as ``--frames=-5:-1``, the spelling argparse reads (its own negative-number
    rule accepts only plain numbers such as ``-5``). Nothing after ``--`` is touched."""
    joined: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--":
            joined += argv[i:]
            break
        if arg in _NEGATIVE_VALUE_OPTIONS and i + 1 < len(argv) and _NEGATIVE_VALUE.match(argv[i + 1]):
            joined.append(f"{arg}={argv[i + 1]}")
            i += 2
            continue
        joined.append(arg)
        i += 1
    return joined


def add_device_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="cpu", type=_nonempty, help="Warp device: cpu or cuda:0")
    parser.add_argument("--verbose", action="store_true",
                        help="on a refusal, also print every diagnostic USD issued while reading the input, "
                             "one line each after warpdeform's own (the error line folds in the first)")


def add_limit_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--max-samples", type=_positive_int, default=DEFAULT_MAX_SAMPLES, metavar="N",
                        help="most time samples per mesh; a longer job is refused with its estimate "
                        "(samples x points, output size) unless N is raised")


def add_writer_args(parser: argparse.ArgumentParser, output: str, *, quiet: str, json: str) -> None:
    """--force, --quiet and --json of a command that writes ``output``."""
    parser.add_argument("--force", action="store_true", help=f"replace {output} if it exists")
    parser.add_argument("--quiet", action="store_true", help=quiet)
    parser.add_argument("--json", action="store_true", help=json)


def add_stroke_job_args(parser: argparse.ArgumentParser, suffix: str, *, time: str, mode: str, json: str) -> None:
    """INPUT, --strokes, -o, --time, --mode, the device options and the writer options of a command that
    evaluates a stroke document into ``INPUT_STEM.<suffix>.usda``."""
    parser.add_argument("input", metavar="INPUT", type=_nonempty, help="UsdSkel file (.usd, .usda, .usdc, .usdz)")
    parser.add_argument("--strokes", metavar="DOC.json", required=True, type=_nonempty, help="the stroke document")
    parser.add_argument("-o", "--output", metavar="OUTPUT", type=_nonempty,
                        help=f"layer to write (.usda, .usdc or .usd); default: INPUT_STEM.{suffix}.usda beside INPUT")
    parser.add_argument("--time", type=_finite_float, default=None, metavar="T", help=time)
    parser.add_argument("--mode", choices=["key", "additive"], default=None, help=mode)
    add_device_args(parser)
    add_writer_args(parser, "OUTPUT", quiet="no summary line", json=json)


def add_frames_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--frames",
        metavar="FRAMESPEC",
        type=_nonempty,
        help="time codes to sample, as usdrecord spells them (1:48, 1:48x2, 10, -5:-1); default: the stage's "
        "startTimeCode to endTimeCode (both exactly), one frame (timeCodesPerSecond / framesPerSecond time "
        "codes) apart as UsdSkel.BakeSkinning steps. Animation keys inside the range are added.",
    )


_ATTACH_ONLY = {
    "smoothing": "--smoothing",
    "profile": "--profile",
    "no_length_adjust": "--no-length-adjust",
    "crease_width": "--crease-width",
    "concave_clamp": "--concave-clamp",
}
"""Joint options that change only the attach deformer (compare's rigid reference and joint zones use the
others too)."""
_JOINT_OPTIONS = {**_ATTACH_ONLY, "no_twist_split": "--no-twist-split", "squash": "--squash", "influence": "--influence"}


def add_joint_args(parser: argparse.ArgumentParser) -> None:
    """Options of attachment deformation at joints (``--method attach``); defaults as AttachmentSettings.

    Their defaults are SUPPRESSed so that :func:`given_joint_options` can tell an option given from one
    left out (both would read the same otherwise), which is how an option that does nothing with the
    chosen method is refused."""
    defaults = AttachmentSettings()
    suppress = argparse.SUPPRESS
    group = parser.add_argument_group("joints (attach)")
    group.add_argument("--smoothing", choices=["s2", "s1", "none"], default=suppress,
                       help=f"joint blend: s2 symmetric half-angle, s1 one-sided, none rigid bones (default: {defaults.smoothing})")
    group.add_argument("--profile", choices=["linear", "smoothstep"], default=suppress,
                       help=f"blend profile across a zone (default: {defaults.profile})")
    group.add_argument("--no-twist-split", action="store_true", default=suppress,
                       help="do not distribute twist along the parent bone")
    group.add_argument("--no-length-adjust", action="store_true", default=suppress,
                       help="keep the tip on the convex side of bends")
    group.add_argument("--crease-width", type=float, default=suppress, metavar="W",
                       help="concave side: smooth band next to the joint as a fraction of its zone, 0 to 1 "
                       f"(0 = fully smooth; default: {defaults.crease_width:g})")
    group.add_argument("--concave-clamp", action="store_true", default=suppress,
                       help="shorten concave scale vectors at the bisector plane")
    group.add_argument("--squash", action="store_true", default=suppress, help="volume-preserving stretch (radius / sqrt(stretch))")
    group.add_argument("--influence", action="append", default=suppress, metavar="JOINT=LENGTH",
                       help="influence length of a joint's zone in scene units (repeatable; JOINT is a joint path or name)")


def given_joint_options(args) -> list[str]:
    """The joint options given on the command line, by their spelling (``--smoothing``)."""
    return [flag for dest, flag in _JOINT_OPTIONS.items() if hasattr(args, dest)]


def add_bind_mode_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bind", choices=list(BIND_MODES), default=None, metavar="MODE",
                        help="bind every mesh afresh with MODE (" + ", ".join(BIND_MODES) + "); default: a mesh's "
                        f"stored binding (warpdeform bind), else {DEFAULT_BIND_MODE}")


def joint_settings(args):
    """AttachmentSettings from the options of :func:`add_joint_args` (AttachmentSettings' defaults for
    those left out)."""
    defaults = AttachmentSettings()
    influence = {}
    for item in getattr(args, "influence", []):
        name, sep, value = item.partition("=")
        try:
            length = float(value)
        except ValueError:
            length = float("nan")
        if not sep or not name or not (length > 0.0) or not math.isfinite(length):
            raise InputError(f"--influence {item!r}: expected JOINT=LENGTH with a positive length")
        influence[name] = length
    return AttachmentSettings(
        smoothing=getattr(args, "smoothing", defaults.smoothing), profile=getattr(args, "profile", defaults.profile),
        split_twist=not getattr(args, "no_twist_split", False),
        length_adjust=not getattr(args, "no_length_adjust", False),
        crease_width=getattr(args, "crease_width", defaults.crease_width),
        concave_clamp=getattr(args, "concave_clamp", False), squash=getattr(args, "squash", False),
        influence=influence,
    )


def _refuse_unused_options(args) -> None:
    """Exit 2 on an option that would do nothing with the chosen method (it would be silently ignored)."""
    if args.command == "bake" and args.method != "attach":
        unused = (given_joint_options(args) + (["--bind"] if args.bind is not None else [])
                  + (["--seam-relax"] if args.seam_relax else []))
        if unused:
            raise InputError(f"{unused[0]} does nothing with --method {args.method} (joint options, --bind and "
                             "--seam-relax apply to --method attach)")
    if args.command == "compare":
        methods = _methods(args.methods)
        if "attach" not in methods:
            unused = [flag for flag in given_joint_options(args) if flag in _ATTACH_ONLY.values()]
            if unused:
                raise InputError(f"{unused[0]} does nothing with --methods {args.methods} (it changes only attach)")


def _methods(spec: str) -> tuple[str, ...]:
    """``--methods`` as a tuple; an empty item (``attach,,lbs``, ``,``) is refused."""
    items = tuple(item.strip() for item in spec.split(","))
    if not any(items):
        raise InputError(f"--methods {spec!r}: names no method (choose from attach, lbs, dqs)")
    if not all(items):
        raise InputError(f"--methods {spec!r}: an empty method name between commas")
    return items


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
        "input", nargs="?", metavar="INPUT", type=_nonempty,
        help="UsdSkel file (.usd, .usda, .usdc, .usdz); default: the packaged example " + EXAMPLE_NAME,
    )
    bake.add_argument(
        "-o", "--output", metavar="OUTPUT", type=_nonempty,
        help="layer to write (.usda, .usdc or .usd); default: INPUT_STEM.baked.usdc beside INPUT "
        "(in the current folder for the packaged example)",
    )
    add_frames_args(bake)
    bake.add_argument("--method", choices=["attach", "lbs", "dqs"], default="attach",
                      help="attach: attachment deformation; lbs/dqs: the asset's own weights")
    add_device_args(bake)
    add_limit_args(bake)
    add_writer_args(bake, "OUTPUT", quiet="no progress bar, no summary line",
                    json="print a JSON report on stdout instead of the summary")
    bake.add_argument("--clip-frames", type=_clip_frames, default=None, metavar="N",
                      help="write the samples as USD value clips of N time samples each, in the folder "
                      "OUTPUT.clips beside OUTPUT (0: always one layer); default: one layer while the estimated "
                      "output fits --max-memory, value clips above it")
    bake.add_argument("--max-memory", type=_size, default=None, metavar="SIZE",
                      help="memory budget (4G, 512M, bytes; powers of 1024) above which the output switches to "
                      "value clips (each saved in 64 MiB steps); default: a quarter of the physical memory")
    add_bind_mode_arg(bake)
    add_joint_args(bake)
    bake.add_argument("--seam-relax", action="store_true",
                      help="attach: after the deformation, spread the jump across bone seams (the thigh beside the "
                      "pelvis, the clavicle beside the chest) over the turning joints' zones; a sparse solve per "
                      "frame (docs/BINDING.md, 'Seam relaxation')")

    bind = sub.add_parser(
        "bind",
        help="bind every skinned mesh and store the binding in a new USD layer",
        description="Compute the attachment binding of every skinned mesh of INPUT and write it to BINDING, a "
        "new layer that sublayers INPUT and holds the binding as primvars on each mesh (names in README.md). "
        "bake and compare use a stored binding. INPUT is never modified.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    bind.add_argument("input", metavar="INPUT", type=_nonempty, help="UsdSkel file (.usd, .usda, .usdc, .usdz)")
    bind.add_argument("-o", "--output", metavar="BINDING", type=_nonempty,
                      help="layer to write (.usda, .usdc or .usd); default: INPUT_STEM.binding.usda beside INPUT")
    bind.add_argument("--mode", choices=list(BIND_MODES), default=DEFAULT_BIND_MODE,
                      help="closest: closest projection; visibility: + visibility rays; envelope: + limb radii; "
                      "repair: + adjacency repair; smooth: + attachment smoothing (B1); smooth-mesh: B2; "
                      "contract: mesh contraction")
    bind.add_argument("--report", action="store_true", help="print the binding-quality report per mesh")
    add_device_args(bind)
    add_writer_args(bind, "BINDING", quiet="no progress bar, no summary line", json="print a JSON report (quality included) on stdout")
    add_binding_picture_args(bind)

    compare = sub.add_parser(
        "compare",
        help="joint-quality metrics of attach, lbs and dqs side by side",
        description="Deform every skinned mesh of INPUT with each method over the frames and print a table of "
        "METHOD.md section 7 metrics per mesh (volume, bulge, candy wrapper, creases, self-intersections, "
        "rigidity outside joints). Nothing is written.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    compare.add_argument("input", metavar="INPUT", type=_nonempty, help="UsdSkel file")
    add_frames_args(compare)
    compare.add_argument("--methods", default="attach,lbs,dqs", type=_nonempty, help="comma-separated methods to compare")
    add_device_args(compare)
    add_limit_args(compare)
    compare.add_argument("--json", action="store_true", help="print the full report as JSON")
    add_bind_mode_arg(compare)
    add_joint_args(compare)
    add_sheet_args(compare)

    render = sub.add_parser(
        "render",
        help="render a still, an animation or a turntable of the deformed (or baked) meshes",
        description="Render every mesh of INPUT offscreen into a PNG (one frame), a GIF or an MP4 (a frame range, "
        "or a turntable of one frame): deformed live with --method attach/lbs/dqs, or the stage's own points with "
        "--method baked (any USD point cache). The camera is a USD Camera prim at each frame's time, or one "
        "framing of the whole range's bounds. Nothing is written on a refusal.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    render.add_argument(
        "input", nargs="?", metavar="INPUT", type=_nonempty,
        help="USD file; default: the packaged example " + EXAMPLE_NAME,
    )
    render.add_argument(
        "-o", "--output", metavar="OUTPUT", type=_nonempty,
        help="picture to write: .png (one frame), .gif or .mp4 (a range or a turntable); default: INPUT_STEM.png "
        "(.gif for a range or a turntable) beside INPUT (in the current folder for the packaged example)",
    )
    render.add_argument(
        "--frames", metavar="FRAMESPEC", type=_nonempty,
        help="time codes to render, as usdrecord spells them (24, 1:48, 1:48x2); default: the stage's start for "
        ".png, its whole range for .gif/.mp4 (no animation keys added between frames)",
    )
    render.add_argument("--camera", metavar="PRIM", type=_nonempty,
                        help="a UsdGeom.Camera prim path, evaluated at each frame; default: one automatic framing "
                        "of every frame's bounds")
    render.add_argument("--size", metavar="WxH", default="1280x720", type=_nonempty, help="image size in pixels")
    render.add_argument("--method", choices=["attach", "lbs", "dqs", "baked"], default="attach",
                        help="attach/lbs/dqs: deform live; baked: the stage's own points (no skinning)")
    render.add_argument("--color", metavar="MODE", default="none", type=_nonempty,
                        help="none (clay), bone (the binding's bone per vertex) or metric:NAME with NAME one of "
                        "edge-strain (%%), distance-to-lbs (scene units), bulge (%%), volume (%%); README.md defines them")
    render.add_argument("--skeleton", action="store_true", help="overlay bones and joints")
    render.add_argument("--seam-relax", action="store_true",
                        help="attach: relax the bone seams after the deformation, as bake --seam-relax does")
    render.add_argument("--turntable", metavar="N", type=int, default=0,
                        help="N views of one frame, turned about the up axis (.gif/.mp4)")
    render.add_argument("--device", default="cpu", type=_nonempty, help="Warp device: cpu or cuda:0")
    render.add_argument("--verbose", action="store_true",
                        help="on a refusal, also print every diagnostic USD issued while reading the input")
    render.add_argument("--force", action="store_true", help="replace OUTPUT if it exists")
    render.add_argument("--quiet", action="store_true", help="no summary line")

    pose = sub.add_parser(
        "pose",
        help="pose a skeleton from a stroke document into a new USD layer",
        description="Solve the pose operations of DOC.json (SKETCH.md 7.1: camera, baseline and offset strokes) "
        "on INPUT and write OUTPUT, a new layer that sublayers INPUT and holds the SkelAnimation's solved "
        "rotations (and translations where bones stretch). INPUT is never modified.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    add_stroke_job_args(pose, "posed", time="time code to solve and key at; default: the document's time",
                        mode="key: samples at the time; additive: the solved offset over every sample; default: "
                        "the operations' options.output (key)",
                        json="print a JSON report (residual per joint in pixels, iterations, times) instead of the summary")

    sculpt = sub.add_parser(
        "sculpt",
        help="over-sketch a mesh's silhouettes from a stroke document into surface edits in a new USD layer",
        description="Evaluate DOC.json's operations in order on INPUT (surface operations: a stroke over a "
        "silhouette moves it there, as-rigid-as-possible within a region of interest; pose operations as "
        "warpdeform pose solves them) and write OUTPUT, a new layer that sublayers INPUT and holds the mesh's "
        "edits (offsets in each vertex's deformation frame, so warpdeform bake carries them through every frame) "
        "and any pose. INPUT is never modified.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    add_stroke_job_args(sculpt, "sculpted", time="time code to sketch at; default: the document's time",
                        mode="how the document's pose operations are written (as warpdeform pose --mode)",
                        json="print a JSON report (stroke-to-silhouette distance in pixels, ROI size, iterations, "
                        "times per operation) instead of the summary")
    sculpt.add_argument("--method", choices=["attach", "lbs", "dqs"], default="attach",
                        help="the deformer the strokes are drawn over; its vertex frames store the edits (bake "
                        "with the same method)")

    view = sub.add_parser(
        "view",
        help="the interactive viewer: the character deformed live, playback, and sketching with the mouse",
        description="Open a window on INPUT: the character deformed live (attach, lbs or dqs) with a time slider "
        "and looping playback, skeleton overlay, bone and metric colouring, attach joint-control sliders, and the "
        "sketch interface (baseline, offset and surface strokes, knot handles, undo/redo; x saves the stroke "
        "document and its pose or sculpt layer, as warpdeform pose/sculpt write them). With --screenshot it "
        "plays --frames once, replays --strokes, writes the picture and exits (offscreen when there is no "
        "display). Keys: README.md, 'Interactive viewer'. INPUT is never modified.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    view.add_argument("input", metavar="INPUT", type=_nonempty, help="UsdSkel file (.usd, .usda, .usdc, .usdz)")
    add_frames_args(view)
    view.add_argument("--time", type=_finite_float, default=None, metavar="T",
                      help="first frame shown (default: the document's time, else the range's start)")
    view.add_argument("--method", choices=["attach", "lbs", "dqs"], default="attach", help="the deformer shown")
    view.add_argument("--camera", metavar="PRIM", type=_nonempty, default=None,
                      help="a Camera prim to look and sketch through (default: a framing of the character)")
    view.add_argument("--strokes", metavar="DOC.json", type=_nonempty, default=None,
                      help="a stroke document to load; its operations are replayed as strokes")
    view.add_argument("--screenshot", metavar="OUT.png", type=_nonempty, default=None,
                      help="scripted use: write the window's picture after the replay and exit")
    view.add_argument("--size", default="960x540", type=_nonempty, metavar="WxH",
                      help="window size in pixels (a document's image size wins)")
    view.add_argument("--color", default="none", type=_nonempty, metavar="MODE",
                      help="none, bone or metric:NAME (as render); the c key steps through them")
    view.add_argument("--save-strokes", metavar="DOC.json", type=_nonempty, default=None,
                      help="where saving writes the stroke document (default INPUT_STEM.strokes.json); "
                      "in scripted use, written after the replay when given")
    view.add_argument("--save-layer", metavar="LAYER", type=_nonempty, default=None,
                      help="where saving writes the layer (default INPUT_STEM.posed.usda, or .sculpted.usda "
                      "with surface strokes)")
    view.add_argument("--force", action="store_true", help="replace outputs that exist")
    view.add_argument("--quiet", action="store_true", help="no summary line")
    view.add_argument("--json", action="store_true", help="print a JSON report instead of the summary")
    add_device_args(view)

    batch = sub.add_parser(
        "batch",
        help="bake every shot of a manifest in frame chunks, on a Dask cluster or here; or emit a farm template",
        description="Bake the shots of MANIFEST (TOML: [[shots]] with input, output and the bake's options) in "
        "chunks of time samples, each chunk a value clip, then stitch each shot's clips under its output. Chunks "
        "whose clip already matches its inputs are reused, so an interrupted batch resumes. A bad shot fails "
        "alone. Without --scheduler or --local the chunks run in this process, one after another.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    batch.add_argument("manifest", metavar="MANIFEST", type=_nonempty, help="the batch manifest (.toml)")
    where = batch.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", type=_nonempty,
                       help="a running Dask scheduler (tcp://host:8786)")
    where.add_argument("--local", metavar="N", type=_positive_int, help="start a local cluster of N worker processes")
    batch.add_argument("--chunk-frames", metavar="N", type=_positive_int, default=None,
                       help="time samples per chunk; default: the manifest's chunk-frames, else 48")
    batch.add_argument("--gpus-per-worker", metavar="G", type=int, default=0,
                       help="with --local: GPUs per worker (worker i sees its own through CUDA_VISIBLE_DEVICES); "
                       "every chunk task asks for one GPU resource")
    batch.add_argument("--device", default=None, type=_nonempty,
                       help="Warp device of the tasks; default cuda:0 on a worker with a GPU, else cpu")
    batch.add_argument("--retries", metavar="N", type=int, default=2,
                       help="retries of a task that failed for a reason other than bad input")
    batch.add_argument("--emit-openjd", metavar="DIR", type=_nonempty,
                       help="write an Open Job Description template (and its params.json) into DIR instead of running")
    batch.add_argument("--openjd-python", metavar="PATH", type=_nonempty, default=None,
                       help="with --emit-openjd: the Python the farm's tasks run warpdeform with; default: this one")
    batch.add_argument("--shot", metavar="NAME", type=_nonempty, help="run this shot only (a farm task's entry point)")
    task = batch.add_mutually_exclusive_group()
    task.add_argument("--chunk", metavar="K", type=int, help="with --shot: bake chunk K only (0-based)")
    task.add_argument("--assemble", action="store_true", help="with --shot: stitch its chunks into its output only")
    task.add_argument("--bind-only", action="store_true",
                      help="with --shot: bind its meshes once for its chunks only (a farm's first task)")
    batch.add_argument("--force", action="store_true",
                       help="replace outputs that exist and no batch wrote (a batch's own are always replaced or reused)")
    batch.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    batch.add_argument("--json", action="store_true", help="print a JSON report (per shot and chunk) instead")
    return parser


def _finite_float(value: str) -> float:
    """argparse type of a time code: a finite number."""
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"{value!r} is not finite")
    return number


def _pose(args) -> int:
    from warpdeform.jobs.pose import pose_layer

    report = pose_layer(args.input, args.strokes, args.output, time=args.time, mode=args.mode, device=args.device,
                        force=args.force)
    if args.json:
        print(json.dumps(report.to_json_dict(), indent=2, default=float))
    elif not args.quiet:
        for warning in report.warnings:
            print(f"warning: {warning}", file=sys.stderr)
        print(report.summary())
    return 0


def _sculpt(args) -> int:
    from warpdeform.jobs.sculpt import sculpt

    report = sculpt(args.input, args.strokes, args.output, time=args.time, method=args.method, mode=args.mode,
                    device=args.device, force=args.force)
    if args.json:
        print(json.dumps(report.to_json_dict(), indent=2, default=float))
    elif not args.quiet:
        for warning in report.warnings:
            print(f"warning: {warning}", file=sys.stderr)
        print(report.summary())
    return 0


def _view(args) -> int:
    from warpdeform.viewer import view

    report = view(args.input, device=args.device, camera=args.camera, time=args.time, method=args.method,
                  frames=args.frames, strokes=args.strokes, screenshot=args.screenshot, size=args.size,
                  color=args.color, save_strokes=args.save_strokes, save_layer=args.save_layer, force=args.force)
    if args.json:
        print(json.dumps(report.to_json_dict(), indent=2, default=float))
    elif not args.quiet:
        print(report.summary())
    return 0


def _batch(args) -> int:
    from warpdeform.batch import load_manifest

    manifest = load_manifest(args.manifest)
    if (args.chunk is not None or args.assemble or args.bind_only) and args.shot is None:
        raise InputError("--chunk, --assemble and --bind-only need --shot NAME")
    if args.openjd_python is not None and args.emit_openjd is None:
        raise InputError("--openjd-python names the interpreter of an --emit-openjd template")
    if args.gpus_per_worker and args.local is None:
        raise InputError("--gpus-per-worker describes the workers --local starts; a --scheduler's workers declare their own")
    if args.emit_openjd is not None:
        from warpdeform.batch.openjd import write_openjd
        from warpdeform.batch.plan import DEFAULT_CHUNK_FRAMES, plan_shot

        chunk_frames = args.chunk_frames or manifest.chunk_frames or DEFAULT_CHUNK_FRAMES
        plans = [plan_shot(shot, chunk_frames) for shot in manifest.shots if args.shot in (None, shot.name)]
        written = write_openjd(manifest, plans, chunk_frames, args.emit_openjd, python=args.openjd_python)
        if args.json:
            print(json.dumps(written, indent=2))
        elif not args.quiet:
            print(f"OpenJD template of {len(plans)} shots ({written['steps']} steps) -> {written['template']}")
        return 0
    from warpdeform.batch.run import batch, run_farm_task

    if args.chunk is not None or args.assemble or args.bind_only:
        result = run_farm_task(manifest, args.shot, chunk=args.chunk, chunk_frames=args.chunk_frames,
                               device=args.device, force=args.force, bind_only=args.bind_only)
        if args.json:
            print(json.dumps(result, indent=2, default=float))
        elif not args.quiet:
            print(result["summary"])
        return 0 if result["status"] == "done" else 2
    show_progress = not (args.quiet or args.json) and sys.stderr.isatty()
    report = batch(manifest, scheduler=args.scheduler, local=args.local, chunk_frames=args.chunk_frames,
                   gpus_per_worker=args.gpus_per_worker, device=args.device, retries=args.retries,
                   progress=show_progress, only_shot=args.shot, force=args.force)
    if args.json:
        print(json.dumps(report.to_json_dict(), indent=2, default=float))
    else:
        # A failed shot is said even with --quiet (which silences progress and the summary only).
        for shot in report.failed:
            print(f"warpdeform: shot {shot['name']} failed: {shot['reason']}", file=sys.stderr)
        if not args.quiet:
            print(report.summary())
    return 2 if report.failed else 0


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
        max_samples=args.max_samples,
        clip_frames=args.clip_frames,
        max_memory=args.max_memory,
        seam_relax=args.seam_relax,
    )
    if args.json:
        print(json.dumps(report.to_json_dict(), indent=2))
    elif not args.quiet:
        for warning in report.warnings:
            print(f"warning: {warning}", file=sys.stderr)
        print(report.summary())
    return 0


def _compare(args) -> int:
    from warpdeform.jobs import compare
    from warpdeform.jobs.sheet import run_sheet, sheet_params
    from warpdeform.quality import format_table

    # The sheet's options are checked before any work, so a bad --sheet costs nothing.
    sheet = sheet_params(args)
    methods = sheet.methods if sheet is not None else _methods(args.methods)
    report = compare(args.input, frames=args.frames, methods=methods, device=args.device,
                     settings=joint_settings(args), bind_mode=args.bind, max_samples=args.max_samples)
    written = run_sheet(sheet, report=report) if sheet is not None else None
    if args.json:
        print(json.dumps({**report, "sheet": written} if written is not None else report, indent=2, default=float))
    else:
        print(format_table(report))
        if written is not None:
            print(f"sheet of {len(written['frames'])} frames -> {written['output']}")
    return 0


def _render(args) -> int:
    from warpdeform.jobs.render import default_render_path, render

    input_path = args.input
    output_path = args.output
    if input_path is None:
        input_path = example_path()
    if output_path is None:
        # A range (START:END) or a turntable is an animation; a single time code a still.
        animated = bool(args.turntable) or (args.frames is not None and ":" in args.frames)
        folder = os.getcwd() if args.input is None else None
        output_path = default_render_path(input_path, animated=animated, folder=folder)
    pictures = render(input_path, output_path, frames=args.frames, camera=args.camera, size=args.size,
                      method=args.method, color=args.color, skeleton=args.skeleton, turntable=args.turntable,
                      seam_relax=args.seam_relax,
                      device=args.device, force=args.force)
    if not args.quiet:
        count = 1 if pictures.ndim == 3 else len(pictures)
        height, width = pictures.shape[-3:-1]
        print(f"rendered {count} frame{'s' if count != 1 else ''} ({width}x{height}) with {args.method} "
              f"-> {os.path.abspath(output_path)}")
    return 0


def _bind(args) -> int:
    from dataclasses import asdict

    from warpdeform.jobs import bind_layer
    from warpdeform.jobs.sheet import binding_picture_path, run_binding_picture

    # The picture's path and size are checked before any work.
    picture = binding_picture_path(args)
    show_progress = not (args.quiet or args.json) and sys.stderr.isatty()
    report = bind_layer(args.input, args.output, mode=args.mode, device=args.device, force=args.force,
                        progress=show_progress)
    drawn = None
    if picture is not None:
        # From the layer bind just wrote, so the picture shows the stored binding.
        drawn = run_binding_picture(report.output, picture[0], device=args.device, size=picture[1], checked=True)
    if args.json:
        print(json.dumps({**asdict(report), "picture": drawn} if drawn is not None else asdict(report), indent=2,
                         default=float))
        return 0
    if args.report:
        print(report.table())
    if not args.quiet:
        for warning in report.warnings:
            print(f"warning: {warning}", file=sys.stderr)
        print(report.summary())
        if drawn is not None:
            print(f"binding picture -> {drawn.get('output', picture[0])}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status (module docstring). SIGTERM and SIGHUP stop it like SIGINT:
    the temporary file is removed, one line is printed and the status is 128 + the signal's number."""
    argv = _join_negative_values(list(sys.argv[1:] if argv is None else argv))
    try:
        with terminate_as_interrupt():
            args = build_parser().parse_args(argv)
            _refuse_unused_options(args)
            if args.command == "bake":
                return _bake(args)
            if args.command == "compare":
                return _compare(args)
            if args.command == "bind":
                return _bind(args)
            if args.command == "render":
                return _render(args)
            if args.command == "pose":
                return _pose(args)
            if args.command == "sculpt":
                return _sculpt(args)
            if args.command == "batch":
                return _batch(args)
            if args.command == "view":
                return _view(args)
            raise InputError(f"unknown command {args.command!r}")
    except InputError as error:
        print(f"warpdeform: error: {error}", file=sys.stderr)
        if "--verbose" in argv:  # also when the refusal came before the options parsed
            for detail in error.details:
                print(f"warpdeform: usd: {detail}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as interrupt:
        name = getattr(interrupt, "signum", None)
        print("warpdeform: interrupted" + (f" ({interrupt})" if name is not None else ""), file=sys.stderr)
        return exit_status(interrupt)
