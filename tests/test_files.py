"""Atomic outputs (warpdeform.files): the temporary beside the output, renamed only on success, removed
on failure, and a dead run's leftover recognised by the next writer of the same output — for pictures as
for layers."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from meshes import write_chain_stage
from usd_checks import folder_listing

from warpdeform.files import atomic_output, remove_stale_temporaries, stale_temporaries, temporary_path


def _dead_pid() -> int:
    """The pid of a process that has exited (and been reaped)."""
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def test_atomic_output_renames_on_success_and_removes_on_failure(tmp_path):
    """Verify the output appears only when the block completes, and a failure inside leaves neither the
    output nor the temporary (and keeps an existing output as it was)."""
    output = tmp_path / "sheet.png"
    with atomic_output(str(output)) as temporary:
        assert os.path.basename(temporary).startswith(".sheet.png.warpdeform-") and temporary.endswith(".tmp.png")
        with open(temporary, "wb") as stream:
            stream.write(b"first")
        assert not output.exists()
    assert output.read_bytes() == b"first"
    with pytest.raises(RuntimeError), atomic_output(str(output)) as temporary:
        with open(temporary, "wb") as stream:
            stream.write(b"second")
        raise RuntimeError("half-written")
    assert output.read_bytes() == b"first"
    assert folder_listing(str(tmp_path)) == ["sheet.png"]


@pytest.mark.parametrize("extension", [".png", ".gif", ".mp4", ".usdc", ".usda"])
def test_dead_runs_temporaries_are_stale_for_any_output_kind(tmp_path, extension):
    """Verify a temporary of a dead process is stale whatever the output's kind (pictures too, which the
    layer-only pattern missed), while this process's, a live process's and another output's are not."""
    output = str(tmp_path / f"out{extension}")
    dead = temporary_path(output, pid=_dead_pid())
    mine = temporary_path(output)
    other = temporary_path(str(tmp_path / f"other{extension}"), pid=_dead_pid())
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        live = temporary_path(output, pid=sleeper.pid)
        for path in (dead, mine, other, live):
            open(path, "wb").close()
        assert stale_temporaries(output) == [dead]
        assert remove_stale_temporaries(output) == [dead]
        assert not os.path.exists(dead) and all(os.path.exists(p) for p in (mine, other, live))
    finally:
        sleeper.kill()
        sleeper.wait()


def test_render_removes_a_killed_renders_leftover(tmp_path):
    """Verify `warpdeform render` (a picture writer) removes the temporary a killed render of the same
    output left, and writes its picture."""
    from warpdeform.cli import main

    source = write_chain_stage(tmp_path / "in.usda")
    output = tmp_path / "still.png"
    leftover = temporary_path(str(output), pid=_dead_pid())
    with open(leftover, "wb") as stream:
        stream.write(np.zeros(16, np.uint8).tobytes())
    assert main(["render", source, "-o", str(output), "--size", "64x48", "--quiet"]) == 0
    assert output.is_file() and not os.path.exists(leftover)
    assert folder_listing(str(tmp_path)) == ["in.usda", "still.png"]
