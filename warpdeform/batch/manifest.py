"""The batch manifest: a TOML file listing shots to bake, validated on load with one-line errors.

Format (every key but ``input`` and ``output`` optional; paths relative to the manifest's folder)::

    chunk-frames = 48                 # time samples per chunk (the CLI's --chunk-frames wins)

    [defaults]                        # applied to every shot that does not set the key itself (joint
                                      # options and bind only to attach shots)
    method = "attach"
    smoothing = "s2"

    [[shots]]
    name = "sh010_hero"               # default: the output's file name without its extension
    input = "sh010/hero.usda"
    output = "out/sh010_hero.baked.usdc"
    frames = "1001:1100"              # the bake's FRAMESPEC; default the stage's range
    method = "attach"                 # attach | lbs | dqs
    bind = "repair"                   # a bind mode; default the stored binding, else repair
    influence = {elbow = 0.3}         # joint options under their CLI names (also "elbow=0.3" strings)
    crease-width = 0.35
    no-twist-split = true
    seam-relax = true                 # the bake's --seam-relax (attach only)

The joint options are the ``bake`` command's, spelled without the ``--``: ``smoothing``, ``profile``,
``no-twist-split``, ``no-length-adjust``, ``crease-width``, ``concave-clamp``, ``squash``, ``influence``;
and ``max-samples`` and ``seam-relax``. Each shot is checked by the ``bake`` command's own parser (the same choices and
ranges), so a shot means exactly what ``warpdeform bake`` would do with those options. Unknown keys
are refused (a misspelt option must not be silently ignored); so are two shots with one output or one
name. Whether a shot's input exists and reads is left to the run: a bad shot fails alone there.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field

from warpdeform.errors import InputError
from warpdeform.types import AttachmentSettings

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["JOINT_KEYS", "SHOT_KEYS", "Manifest", "Shot", "load_manifest", "manifest_from_dict"]

JOINT_KEYS = {
    "smoothing": str,
    "profile": str,
    "no-twist-split": bool,
    "no-length-adjust": bool,
    "crease-width": float,
    "concave-clamp": bool,
    "squash": bool,
    "influence": dict,
}
"""Joint options a shot may set, by their CLI names, with the TOML type each takes."""

ATTACH_KEYS = ("bind", "seam-relax")
"""Shot keys besides the joint options that only ``attach`` shots take (not inherited by lbs/dqs shots)."""

SHOT_KEYS = {"name": str, "input": str, "output": str, "frames": str, "method": str, "bind": str,
             "max-samples": int, "seam-relax": bool, **JOINT_KEYS}
"""Every key of a ``[[shots]]`` table (``[defaults]`` takes the same but ``name``, ``input``, ``output``)."""

_TOP_KEYS = ("shots", "defaults", "chunk-frames")


@dataclass(frozen=True)
class Shot:
    """One shot of a manifest, resolved.

    Attributes:
        name: unique within the manifest.
        input, output: absolute paths.
        frames: the FRAMESPEC, or None for the stage's range.
        method: ``attach``, ``lbs`` or ``dqs``.
        bind: a bind mode, or None (stored binding, else the default mode).
        settings: the joint options as :class:`~warpdeform.types.AttachmentSettings`.
        max_samples: the most time samples per mesh (the bake's limit).
        seam_relax: the bake's ``--seam-relax``.
        bake_argv: the equivalent ``warpdeform bake`` arguments (after ``bake``), for farm templates.
        index: the shot's position in the manifest.
    """

    name: str
    input: str
    output: str
    frames: str | None
    method: str
    bind: str | None
    settings: AttachmentSettings
    max_samples: int
    bake_argv: tuple[str, ...]
    index: int = 0
    seam_relax: bool = False


@dataclass(frozen=True)
class Manifest:
    """A loaded manifest: its path, shots in order and the chunk size it asks for (None: the default)."""

    path: str
    shots: tuple[Shot, ...]
    chunk_frames: int | None = None
    folder: str = field(default="")


def load_manifest(path: str | os.PathLike) -> Manifest:
    """Read and validate a manifest file (module docstring).

    Raises:
        InputError: one line naming the file and the key (``batch.toml: shots[2].method: 'blend' is not
            one of attach, lbs, dqs``): unreadable, not TOML, a key missing, unknown or of the wrong type, a
            value the bake would refuse, two shots sharing an output or a name.
    """
    label = os.fspath(path)
    try:
        with open(label, "rb") as stream:
            data = tomllib.load(stream)
    except FileNotFoundError:
        raise InputError(f"{label}: no such manifest") from None
    except IsADirectoryError:
        raise InputError(f"{label}: is a folder, not a manifest") from None
    except OSError as error:
        raise InputError(f"{label}: cannot be read ({error.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise InputError(f"{label}: not TOML ({error})") from None
    return manifest_from_dict(data, label=label)


def manifest_from_dict(data: dict, *, label: str = "manifest.toml") -> Manifest:
    """Validate a manifest already parsed from TOML; paths are relative to ``label``'s folder."""
    name = os.path.basename(label)
    folder = os.path.dirname(os.path.abspath(label))
    for key in data:
        if key not in _TOP_KEYS:
            raise InputError(f"{name}: unknown key {key!r} (known: {', '.join(_TOP_KEYS)})")
    chunk_frames = None
    if "chunk-frames" in data:
        chunk_frames = data["chunk-frames"]
        if isinstance(chunk_frames, bool) or not isinstance(chunk_frames, int) or chunk_frames < 1:
            raise InputError(f"{name}: chunk-frames: expected a whole number >= 1, got {chunk_frames!r}")
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        raise InputError(f"{name}: defaults: expected a table")
    for key in ("name", "input", "output"):
        if key in defaults:
            raise InputError(f"{name}: defaults.{key}: set per shot, not as a default")
    _check_keys(name, "defaults", defaults)
    shots_data = data.get("shots")
    if not isinstance(shots_data, list) or not shots_data or not all(isinstance(s, dict) for s in shots_data):
        raise InputError(f"{name}: shots: expected one or more [[shots]] tables")
    shots = []
    for index, shot in enumerate(shots_data):
        where = f"shots[{index}]"
        _check_keys(name, where, shot)
        for key in ("input", "output"):
            if key not in shot:
                raise InputError(f"{name}: {where}.{key}: missing (required)")
        merged = {**defaults, **shot}
        if merged.get("method", "attach") != "attach":
            # Joint options and bind modes of the defaults are attach's: an lbs/dqs shot takes none of them
            # (set on the shot itself, they are refused as the bake refuses them).
            merged = {k: v for k, v in merged.items() if k in shot or (k not in JOINT_KEYS and k not in ATTACH_KEYS)}
        shots.append(_resolve_shot(name, where, folder, index, merged))
    for kind in ("output", "name"):
        seen: dict[str, int] = {}
        for shot in shots:
            value = getattr(shot, kind)
            if value in seen:
                raise InputError(f"{name}: shots[{shot.index}].{kind}: {value!r} is also shots[{seen[value]}]'s")
            seen[value] = shot.index
    return Manifest(path=os.path.abspath(label), shots=tuple(shots), chunk_frames=chunk_frames, folder=folder)


def _check_keys(name: str, where: str, table: dict) -> None:
    for key, value in table.items():
        if key not in SHOT_KEYS:
            raise InputError(f"{name}: {where}.{key}: unknown key (known: {', '.join(SHOT_KEYS)})")
        expected = SHOT_KEYS[key]
        if key == "influence":
            if not isinstance(value, (dict, list)):
                raise InputError(f"{name}: {where}.influence: expected a table {{joint = length}} or a list of "
                                 "\"JOINT=LENGTH\" strings")
            continue
        if expected is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        elif expected is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        else:
            ok = isinstance(value, expected)
        if not ok or (expected is str and not value.strip()):
            kind = {str: "a non-empty string", bool: "true or false", float: "a number", int: "a whole number"}[expected]
            raise InputError(f"{name}: {where}.{key}: expected {kind}, got {value!r}")


def _influence_items(name: str, where: str, value) -> list[str]:
    if isinstance(value, dict):
        items = []
        for joint, length in value.items():
            if isinstance(length, bool) or not isinstance(length, (int, float)):
                raise InputError(f"{name}: {where}.influence.{joint}: expected a length, got {length!r}")
            items.append(f"{joint}={float(length)!r}")
        return items
    if not all(isinstance(item, str) for item in value):
        raise InputError(f"{name}: {where}.influence: expected \"JOINT=LENGTH\" strings")
    return list(value)


def _resolve_shot(name: str, where: str, folder: str, index: int, shot: dict) -> Shot:
    from warpdeform.cli import build_parser, joint_settings

    def path(key):
        return os.path.normpath(os.path.join(folder, os.path.expanduser(shot[key])))

    input_path, output_path = path("input"), path("output")
    argv = [input_path, "-o", output_path]
    if "frames" in shot:
        argv += ["--frames", shot["frames"]]
    for key in ("method", "bind", "max-samples", "smoothing", "profile", "crease-width"):
        if key in shot:
            value = shot[key]
            if key == "crease-width" and not math.isfinite(float(value)):
                raise InputError(f"{name}: {where}.crease-width: expected a finite number, got {value!r}")
            argv += [f"--{key}", str(value)]
    for key in ("no-twist-split", "no-length-adjust", "concave-clamp", "squash", "seam-relax"):
        if shot.get(key):
            argv.append(f"--{key}")
    for item in _influence_items(name, where, shot.get("influence", [])):
        argv += ["--influence", item]
    # The bake command's own parser and checks: a shot means what `warpdeform bake` does with it.
    try:
        args = build_parser().parse_args(["bake", *argv])
        settings = joint_settings(args)
        from warpdeform.cli import _refuse_unused_options

        _refuse_unused_options(args)
        if not 0.0 <= settings.crease_width <= 1.0:
            raise InputError(f"--crease-width {settings.crease_width}: must lie in [0, 1]")
    except InputError as error:
        raise InputError(f"{name}: {where}: {_without_prog(str(error))}") from None
    stem = os.path.basename(output_path)
    default_name = stem[: stem.index(".")] if "." in stem else stem
    return Shot(name=shot.get("name", default_name), input=input_path, output=output_path,
                frames=shot.get("frames"), method=args.method, bind=args.bind, settings=settings,
                max_samples=args.max_samples, bake_argv=tuple(argv), index=index, seam_relax=args.seam_relax)


def _without_prog(message: str) -> str:
    """An argparse message without the ``warpdeform bake:`` program prefix (the shot names it instead)."""
    prefix = "warpdeform bake: "
    return message[len(prefix):] if message.startswith(prefix) else message
