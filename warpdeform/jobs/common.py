"""The preamble every job shares: where it may write, Warp's start, the device and the stage read.

Everything here runs before any output exists, so bad input or options fail with one
:class:`~warpdeform.errors.InputError` line and nothing written.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass

from warpdeform.device import init_warp, resolve_device
from warpdeform.errors import InputError
from warpdeform.usd import OUTPUT_EXTENSIONS, SkelStage

__all__ = [
    "JobStart",
    "check_input_file",
    "check_output_path",
    "default_binding_path",
    "default_output_path",
    "output_beside",
    "progress_bar",
    "start_job",
]

_FILE_KINDS = (
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def output_beside(input_path: str, suffix: str, folder: str | None = None) -> str:
    """``<stem><suffix>`` beside the input (or in ``folder``)."""
    stem = os.path.splitext(os.path.basename(input_path))[0]
    return os.path.join(folder if folder is not None else os.path.dirname(os.path.abspath(input_path)), stem + suffix)


def default_output_path(input_path: str, folder: str | None = None) -> str:
    """Where ``bake`` writes by default: ``<stem>.baked.usdc`` beside the input (or in ``folder``)."""
    return output_beside(input_path, ".baked.usdc", folder)


def default_binding_path(input_path: str, folder: str | None = None) -> str:
    """Where ``bind`` writes by default: ``<stem>.binding.usda`` beside the input (or in ``folder``); text,
    so a TD can read it."""
    return output_beside(input_path, ".binding.usda", folder)


def check_input_file(input_path: str) -> None:
    """Refuse an INPUT that is not a regular file, from its ``stat`` alone: opening a FIFO would block
    until a writer appears (a hang), and a device or socket is no USD file. A missing file is left to
    the stage reader's own message.

    Raises:
        InputError: INPUT is empty, a folder, a FIFO, a device or a socket.
    """
    if not os.fspath(input_path):
        raise InputError("INPUT: empty file name")
    try:
        mode = os.stat(input_path).st_mode
    except FileNotFoundError:
        return
    except OSError as error:
        raise InputError(f"{input_path}: cannot be read ({error.strerror})") from None
    if stat.S_ISDIR(mode):
        raise InputError(f"{input_path}: is a folder, not a USD file")
    for test, kind in _FILE_KINDS:
        if test(mode):
            raise InputError(f"{input_path}: is {kind}, not a regular file; give a USD file")
    if not stat.S_ISREG(mode):
        raise InputError(f"{input_path}: is not a regular file; give a USD file")


class _NoBar:
    """Stands in for a progress bar when none is shown."""

    def update(self, _count=1) -> None:
        pass

    def set_description(self, _text) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *_exc) -> None:
        pass


def progress_bar(enabled: bool, total: int, description: str, unit: str):
    """A tqdm bar on stderr (cleared when closed) when ``enabled``, else one that shows nothing; both
    are context managers that close the bar on the way out, an error's included, so an error line
    never shares its line with a bar."""
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, desc=description, leave=False, dynamic_ncols=True)


def check_output_path(input_path: str | None, output_path: str, *, force: bool,
                      extensions: tuple[str, ...] = OUTPUT_EXTENSIONS, option: str | None = None,
                      folder_may_be_missing: bool = False) -> str:
    """Validate where a job may write (a layer, or with ``extensions`` a picture), before any work.
    Returns the absolute output path.

    Args:
        input_path: the job's INPUT (the output may not be it), or None.
        output_path: where to write.
        force: an existing output may be replaced.
        extensions: the extensions the output may end in (lower case).
        option: the option that named the output (``--sheet``), to prefix the messages with.
        folder_may_be_missing: a missing output folder is not refused (a job that creates it: a batch's
            tasks); an existing one must still be writable.

    Raises:
        InputError: empty, wrong extension, output equals input, exists without ``force``, a folder, or
            its folder is missing or not writable.
    """
    named = f"{option} {output_path}" if option else f"{output_path}"
    if not output_path:
        raise InputError(f"{option or 'OUTPUT'}: empty file name")
    output = os.path.abspath(output_path)
    extension = os.path.splitext(output)[1].lower()
    if extension not in extensions:
        raise InputError(f"{named}: the output must end in {', '.join(extensions)}")
    if input_path:
        source = os.path.abspath(input_path)
        if output == source or (os.path.exists(output) and os.path.exists(source) and os.path.samefile(output, source)):
            raise InputError(f"{named}: the output is the input file; choose another output")
    if os.path.isdir(output):
        raise InputError(f"{named}: is a folder")
    if os.path.exists(output) and not force:
        raise InputError(f"{named}: already exists (use --force to replace it)")
    folder = os.path.dirname(output)
    if not os.path.isdir(folder):
        if folder_may_be_missing and not os.path.exists(folder):
            return output
        raise InputError(f"{named}: the output folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{named}: the output folder {folder} is not writable")
    return output


@dataclass
class JobStart:
    """What a job has once its preamble passed."""

    source: SkelStage
    """The input stage's rigs, read through UsdSkel."""
    device: object
    """The resolved Warp device."""
    output: str | None
    """Absolute path of the layer to write, or None for a job that writes nothing."""


def start_job(input_path: str, *, device=None, output_path: str | None = None, force: bool = False) -> JobStart:
    """Check the output (when the job writes one), start Warp, resolve ``device`` and read the stage.

    Raises:
        InputError: bad output path, INPUT not a regular file, unknown device or unreadable stage;
            nothing is written.
    """
    if isinstance(input_path, (str, os.PathLike)):
        check_input_file(input_path)
    output = check_output_path(input_path, output_path, force=force) if output_path is not None else None
    init_warp()
    warp_device = resolve_device(device)
    return JobStart(source=SkelStage(input_path), device=warp_device, output=output)
