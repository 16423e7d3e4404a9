"""Outputs written the safe way: into a hidden temporary beside the output, renamed onto it once
complete, removed on any failure or signal, and named so that a later run for the same output can tell a
dead run's leftover (SIGKILL cannot be caught) from a live run's file.

Owns :func:`temporary_path`, :func:`stale_temporaries`, :func:`remove_stale_temporaries` and
:func:`atomic_output`, used by the USD layer writers (:mod:`warpdeform.usd.layers`) and the picture
writers (:mod:`warpdeform.pictures`). Standard library only.
"""

from __future__ import annotations

import os
import re
import socket
import uuid
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["atomic_output", "remove_stale_temporaries", "stale_temporaries", "temporary_path"]

_TEMP_MARK = ".warpdeform-"


def _host_tag() -> str:
    """This host's name as it appears in temporary names (letters, digits, ``_`` and ``-`` only)."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname()) or "host"


def temporary_path(output_path: str, pid: int | None = None, extension: str | None = None) -> str:
    """A fresh temporary name beside ``output_path``:
    ``.<output name>.warpdeform-<pid>@<host>.<8 hex>.tmp<extension>`` (``extension``: the output's unless
    given). Hidden, so it is never taken for the output; the pid and host let a later run for the same
    output tell a dead run's file (see :func:`stale_temporaries`) from a live one's; the random part keeps
    two writers of one process apart."""
    folder, name = os.path.split(os.path.abspath(output_path))
    extension = os.path.splitext(name)[1] if extension is None else extension
    pid = os.getpid() if pid is None else pid
    return os.path.join(folder, f".{name}{_TEMP_MARK}{pid}@{_host_tag()}.{uuid.uuid4().hex[:8]}.tmp{extension}")


def _process_alive(pid: int) -> bool:
    if os.name == "nt":  # os.kill would terminate the process there, not probe it: keep its file
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    except OSError:  # pid out of range and the like: no such process
        return False
    return True


def stale_temporaries(output_path: str) -> list[str]:
    """Temporaries of ``output_path`` left by runs on this host whose process is gone (killed, e.g. by
    SIGKILL, before they could remove it). A temporary of a live process, of another host (a shared
    folder) or of another output is never listed. A pid reused by an unrelated live process keeps its
    temporary until that process ends."""
    folder, name = os.path.split(os.path.abspath(output_path))
    # Any extension after ".tmp" (the output's own, another the writer chose, or the 6-character suffix
    # of the file USD writes a text layer through), at most two of them.
    pattern = re.compile(re.escape(f".{name}{_TEMP_MARK}") + r"(\d+)@" + re.escape(_host_tag())
                         + r"\.[0-9a-f]{8}\.tmp(\.[A-Za-z0-9_]+){0,2}$")
    try:
        entries = os.listdir(folder)
    except OSError:
        return []
    stale = []
    for entry in sorted(entries):
        match = pattern.match(entry)
        if match and int(match.group(1)) != os.getpid() and not _process_alive(int(match.group(1))):
            stale.append(os.path.join(folder, entry))
    return stale


def remove_stale_temporaries(output_path: str) -> list[str]:
    """Remove :func:`stale_temporaries` of ``output_path``; returns the paths removed (one that cannot
    be removed is left and not listed)."""
    removed = []
    for stale in stale_temporaries(output_path):
        try:
            os.remove(stale)
        except OSError:
            continue
        removed.append(stale)
    return removed


@contextmanager
def atomic_output(output_path: str, extension: str | None = None) -> Iterator[str]:
    """Yield a fresh :func:`temporary_path` for ``output_path`` (stale ones of dead runs removed first);
    when the block completes the temporary is renamed onto the output, on any exception or signal it is
    removed and the output is left as it was."""
    remove_stale_temporaries(output_path)
    temporary = temporary_path(output_path, extension=extension)
    try:
        yield temporary
        os.replace(temporary, output_path)
    except BaseException:
        try:
            os.remove(temporary)
        except FileNotFoundError:
            pass
        raise
