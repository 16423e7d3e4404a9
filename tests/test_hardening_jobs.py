"""Hardening of the jobs (issue 10): signals leave nothing behind, stale temporaries are removed, inputs that
are no regular file are refused without hanging, empty or pointless options are refused, progress shows
during set-up, and a crate output saved in steps reads back as one saved at once.

Refusals: exit status 2, exactly one stderr line naming the file or option, nothing written."""

import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from meshes import write_chain_stage
from pxr import Sdf, Usd, UsdGeom
from usd_checks import file_hash, folder_listing

from warpdeform.cli import example_path, main
from warpdeform.jobs import bake
from warpdeform.usd import SkelStage
from warpdeform.usd.layers import BakeLayerWriter, stale_temporaries, temporary_path

# How long a stopped job may take to exit after the signal. Measured on a 2-core VM: the one-line message
# within 15 ms of the signal, the process gone within 0.2-0.7 s (mostly freeing the layer at exit).
SIGNAL_EXIT_SECONDS = 10.0
# Start-up (Python, Warp, USD) plus set-up before the temporary appears, on a loaded machine.
START_SECONDS = 60.0
# A bake long enough to be stopped in its frame loop: the packaged example (2024 points with normals) at
# 9401 time codes, about 0.45 GB of samples, saved into the temporary in 64 MiB steps.
LONG_FRAMES = ["--frames", "1:48x0.005", "--method", "lbs", "--max-samples", "20000"]


def _refused(tmp_path, argv, capfd, *needles, inputs=()):
    """Run ``main(argv)``; assert exit 2, one stderr line holding every needle, nothing written, inputs kept."""
    before = folder_listing(str(tmp_path))
    hashes = {path: file_hash(path) for path in inputs}
    status = main(argv)
    captured = capfd.readouterr()
    lines = captured.err.strip().splitlines()
    assert status == 2 and captured.out == "", (status, captured)
    assert len(lines) == 1 and lines[0].startswith("warpdeform: error: "), captured.err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert folder_listing(str(tmp_path)) == before
    assert {path: file_hash(path) for path in inputs} == hashes
    return lines[0]


def _baked_times(path) -> list[float]:
    stage = Usd.Stage.Open(str(path))  # held: a prim does not keep its stage alive
    return list(UsdGeom.Mesh(stage.GetPrimAtPath("/Rig/Tube")).GetPointsAttr().GetTimeSamples())


# -- signals and temporaries ---------------------------------------------------------------------------


def _hidden(folder) -> list[str]:
    return sorted(name for name in os.listdir(folder) if name.startswith("."))


def _start_long_bake(folder):
    """A subprocess bake of LONG_FRAMES into ``folder``/out.usdc, returned once its temporary exists."""
    output = folder / "out.usdc"
    process = subprocess.Popen(
        [sys.executable, "-m", "warpdeform", "bake", example_path(), "-o", str(output), *LONG_FRAMES, "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=folder,
    )
    deadline = time.monotonic() + START_SECONDS
    while not _hidden(folder):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "the bake never created its temporary"
        time.sleep(0.005)
    return process, output


def _stop(process, signum) -> tuple[float, str]:
    """Send ``signum``; returns the seconds until the process exited and its stderr."""
    sent = time.monotonic()
    process.send_signal(signum)
    _, err = process.communicate(timeout=SIGNAL_EXIT_SECONDS + START_SECONDS)
    return time.monotonic() - sent, err


@pytest.mark.parametrize(("signum", "status"), [(signal.SIGTERM, 143), (signal.SIGHUP, 129), (signal.SIGINT, 130)])
def test_signal_in_the_frame_loop_leaves_nothing(tmp_path, signum, status):
    """Verify SIGTERM and SIGHUP stop a bake in its frame loop like SIGINT: one line, exit 128 + signal,
    promptly, the temporary removed and no output."""
    process, output = _start_long_bake(tmp_path)
    time.sleep(0.2)
    seconds, err = _stop(process, signum)
    assert process.returncode == status, err
    assert err.strip() == f"warpdeform: interrupted ({signal.Signals(signum).name})"
    assert seconds < SIGNAL_EXIT_SECONDS
    assert folder_listing(str(tmp_path)) == [] and not output.exists()


def test_sigterm_during_a_save_into_the_temporary_exits_promptly(tmp_path):
    """Verify SIGTERM sent while USD saves samples into the temporary (its size growing past the empty
    layer) is honoured once that save returns: one line, exit 143, nothing left, never an output before
    the end."""
    process, output = _start_long_bake(tmp_path)
    deadline = time.monotonic() + START_SECONDS
    while True:
        names = _hidden(tmp_path)
        assert not output.exists() and process.poll() is None
        assert time.monotonic() < deadline, "no save into the temporary was seen"
        try:
            if names and os.path.getsize(tmp_path / names[0]) > 1_000_000:
                break
        except FileNotFoundError:
            pass
        time.sleep(0.001)
    seconds, err = _stop(process, signal.SIGTERM)
    assert process.returncode == 143 and err.strip() == "warpdeform: interrupted (SIGTERM)", err
    assert seconds < SIGNAL_EXIT_SECONDS
    assert folder_listing(str(tmp_path)) == []


def test_sigterm_while_a_text_output_is_written_exits_promptly(tmp_path):
    """Verify SIGTERM while a large .usda output's text is written (in a child interpreter, the one save
    that cannot be split) stops at once: exit 143, one line, nothing left (USD's own file included)."""
    output = tmp_path / "out.usda"
    process = subprocess.Popen(
        [sys.executable, "-m", "warpdeform", "bake", example_path(), "-o", str(output), "--frames", "1:48x0.05",
         "--method", "lbs", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    deadline = time.monotonic() + START_SECONDS
    # The text phase: a second temporary (ours, .tmp.usda, or USD's own beside it) next to the crate one.
    while len(_hidden(tmp_path)) < 2:
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "the text was never written"
        time.sleep(0.002)
    seconds, err = _stop(process, signal.SIGTERM)
    assert process.returncode == 143 and err.strip() == "warpdeform: interrupted (SIGTERM)", err
    assert seconds < SIGNAL_EXIT_SECONDS
    assert folder_listing(str(tmp_path)) == []


def test_text_output_written_in_a_child_equals_one_written_in_process(tmp_path, monkeypatch):
    """Verify a .usda output written as text by the child interpreter is byte for byte the one written
    in this process, and no temporary stays."""
    import warpdeform.usd.layers as layers

    source = write_chain_stage(tmp_path / "in.usda")
    monkeypatch.setattr(layers, "TEXT_IN_PROCESS_BYTES", 0)
    bake(source, str(tmp_path / "child.usda"), frames="1:3x0.25")
    monkeypatch.setattr(layers, "TEXT_IN_PROCESS_BYTES", 1 << 40)
    bake(source, str(tmp_path / "here.usda"), frames="1:3x0.25")
    assert (tmp_path / "child.usda").read_bytes() == (tmp_path / "here.usda").read_bytes()
    assert folder_listing(str(tmp_path)) == ["child.usda", "here.usda", "in.usda"]


def test_a_killed_run_leaves_a_temporary_the_next_run_removes(tmp_path, capfd):
    """Verify SIGKILL (which nothing can catch) leaves one temporary named with the dead pid, and the next
    bake of the same output removes it, with a warning, while a live process's temporary, another
    host's and another output's stay."""
    process, output = _start_long_bake(tmp_path)
    process.kill()
    process.communicate(timeout=START_SECONDS)
    left = _hidden(tmp_path)
    # The temporary itself, or (killed inside a save) the side file USD saves it through, .tmp.XXXXXX.
    assert len(left) == 1 and left[0].startswith(f".out.usdc.warpdeform-{process.pid}@"), left
    assert re.search(r"\.tmp(\.usdc|\.[A-Za-z0-9_]{6})$", left[0]), left
    assert stale_temporaries(str(output)) == [str(tmp_path / left[0])]

    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        live = temporary_path(str(output), pid=sleeper.pid)
        other_output = temporary_path(str(tmp_path / "other.usdc"), pid=process.pid)
        other_host = str(tmp_path / f".out.usdc.warpdeform-{process.pid}@another-host.0123abcd.tmp.usdc")
        for path in (live, other_output, other_host):
            Sdf.Layer.CreateNew(path)
        kept = sorted(os.path.basename(p) for p in (live, other_output, other_host))
        assert main(["bake", example_path(), "-o", str(output), "--frames", "1:3", "--method", "lbs"]) == 0
        err = capfd.readouterr().err
        assert f"warning: removed {tmp_path / left[0]}, a temporary left by a run that was killed" in err
        assert _hidden(tmp_path) == kept
        assert output.is_file()
    finally:
        sleeper.kill()
        sleeper.wait()


def test_crate_output_saved_in_steps_reads_back_as_saved_at_once(tmp_path):
    """Verify a crate layer saved into its temporary after every sample (the step that bounds each save
    and memory) holds exactly the samples of one saved once."""
    source = SkelStage(write_chain_stage(tmp_path / "in.usda"))
    mesh = source.rigs[0].meshes[0]
    rng = np.random.default_rng(7)
    samples = [(float(t), rng.random((mesh.point_count, 3), dtype=np.float32)) for t in range(1, 21)]
    layers = {}
    for name, flush_bytes in (("steps.usdc", 1), ("once.usdc", 1 << 40)):
        writer = BakeLayerWriter(str(tmp_path / name), source.path, source.info, (1.0, 20.0), flush_bytes=flush_bytes)
        slot = writer.add_mesh(mesh)
        for t, points in samples:
            writer.write_mesh(slot, t, points, np.stack([points.min(0), points.max(0)]))
        writer.commit()
        layers[name] = Sdf.Layer.OpenAsAnonymous(str(tmp_path / name))
    path = Sdf.Path(mesh.path).AppendProperty("points")
    for t, points in samples:
        for layer in layers.values():
            np.testing.assert_array_equal(np.array(layer.QueryTimeSample(path, t)), points)
    assert folder_listing(str(tmp_path)) == ["in.usda", "once.usdc", "steps.usdc"]


# -- inputs that are no regular file -------------------------------------------------------------------


def test_fifo_input_is_refused_without_hanging(tmp_path):
    """Verify a FIFO as INPUT is refused by bake, bind and compare at once (opening it would block until
    a writer appears), one line naming it, exit 2; each run under a timeout."""
    fifo = tmp_path / "pipe.usda"
    os.mkfifo(fifo)
    runs = [subprocess.Popen([sys.executable, "-m", "warpdeform", command, str(fifo), *extra], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, cwd=tmp_path)
            for command, extra in (("bake", ["-o", str(tmp_path / "out.usdc")]), ("bind", []), ("compare", []))]
    for process in runs:
        try:
            out, err = process.communicate(timeout=START_SECONDS)
        except subprocess.TimeoutExpired:
            process.kill()
            pytest.fail(f"{process.args}: hung on a FIFO")
        assert process.returncode == 2 and out == ""
        assert err.strip() == f"warpdeform: error: {fifo}: is a FIFO (named pipe), not a regular file; give a USD file"
    assert folder_listing(str(tmp_path)) == ["pipe.usda"]


@pytest.mark.parametrize("kind", ["sublayer", "reference"])
def test_fifo_inside_the_stage_is_refused_without_hanging(tmp_path, kind):
    """Verify a FIFO that the stage composes (a sublayer beside a real one, or a reference two layers
    down) is refused before USD opens it (which would block), naming the pipe and the layer asking for
    it; under a timeout, nothing written, the inputs unchanged."""
    write_chain_stage(tmp_path / "chain.usda")
    os.mkfifo(tmp_path / "fx.usda")
    if kind == "sublayer":
        (tmp_path / "shot.usda").write_text("#usda 1.0\n(\n    subLayers = [@./fx.usda@, @./chain.usda@]\n)\n")
        asker = tmp_path / "shot.usda"
    else:
        (tmp_path / "set.usda").write_text('#usda 1.0\nover "Rig" (references = @./fx.usda@</Rig>) {}\n')
        (tmp_path / "shot.usda").write_text("#usda 1.0\n(\n    subLayers = [@./set.usda@, @./chain.usda@]\n)\n")
        asker = tmp_path / "set.usda"
    before = folder_listing(str(tmp_path))
    digests = {name: file_hash(str(tmp_path / name)) for name in ("shot.usda", "chain.usda")}
    process = subprocess.Popen([sys.executable, "-m", "warpdeform", "bake", str(tmp_path / "shot.usda"), "-o",
                                str(tmp_path / "out.usdc")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               cwd=tmp_path)
    try:
        out, err = process.communicate(timeout=START_SECONDS)
    except subprocess.TimeoutExpired:
        process.kill()
        pytest.fail("hung on a FIFO inside the stage")
    assert process.returncode == 2 and out == ""
    lines = err.splitlines()
    assert len(lines) == 1 and "layer @./fx.usda@" in lines[0] and f"of {asker}" in lines[0] and "is a FIFO" in lines[0], err
    assert folder_listing(str(tmp_path)) == before
    assert {name: file_hash(str(tmp_path / name)) for name in digests} == digests


def test_api_refuses_a_fifo_stage_without_hanging(tmp_path):
    """Verify SkelStage (the Python API, which has no CLI preamble) refuses a FIFO path instead of
    blocking in USD's open."""
    fifo = tmp_path / "pipe.usda"
    os.mkfifo(fifo)
    code = f"from warpdeform import SkelStage\ntry:\n    SkelStage({str(fifo)!r})\nexcept Exception as e:\n    print(type(e).__name__, e)\n"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=START_SECONDS, cwd=tmp_path, check=False)
    assert result.stdout.startswith("InputError") and "is a FIFO" in result.stdout, result.stdout + result.stderr


@pytest.mark.parametrize("command", ["bake", "bind", "compare"])
def test_device_and_folder_inputs_are_refused(tmp_path, capfd, command):
    """Verify a character device and a folder as INPUT are refused, naming them."""
    _refused(tmp_path, [command, os.devnull], capfd, os.devnull, "is a character device, not a regular file")
    folder = tmp_path / "folder.usda"
    folder.mkdir()
    _refused(tmp_path, [command, str(folder)], capfd, str(folder), "is a folder")


# -- options -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("argv", "times"), [
    (["--frames", "-5:-1"], [-5.0, -4.0, -3.0, -2.0, -1.0]),
    (["--frames=-5:-1"], [-5.0, -4.0, -3.0, -2.0, -1.0]),
    (["--frames", "-3"], [-3.0]),
    (["--frames", "-1:1x0.5"], [-1.0, -0.5, 0.0, 0.5, 1.0]),
])
def test_negative_frame_specs(tmp_path, argv, times):
    """Verify negative FRAMESPECs need no ``=``: ``--frames -5:-1`` bakes -5 to -1."""
    source = write_chain_stage(tmp_path / "in.usda")
    output = tmp_path / "out.usdc"
    assert main(["bake", source, "-o", str(output), "--quiet", *argv]) == 0
    assert _baked_times(output) == times


@pytest.mark.parametrize(("argv", "needles"), [
    (["bake", "{src}", "--frames", ""], ["--frames", "empty value"]),
    (["bake", "{src}", "--frames", "  "], ["--frames", "empty value"]),
    (["bake", "{src}", "-o", ""], ["-o/--output", "empty value"]),
    (["bake", "", "-o", "{tmp}/out.usdc"], ["INPUT", "empty value"]),
    (["bake", "{src}", "--device", ""], ["--device", "empty value"]),
    (["bake", "{src}", "--influence", ""], ["--influence ''"]),
    (["bake", "{src}", "--max-samples", "0"], ["--max-samples", "must be at least 1"]),
    (["bake", "{src}", "--crease-width", "nan"], ["crease width nan", "must lie in [0, 1]"]),
    (["bind", "{src}", "-o", ""], ["-o/--output", "empty value"]),
    (["compare", "{src}", "--methods", ","], ["--methods ','", "names no method"]),
    (["compare", "{src}", "--methods", ""], ["--methods", "empty value"]),
    (["compare", "{src}", "--methods", "attach,,lbs"], ["--methods 'attach,,lbs'", "empty method name"]),
    (["compare", "{src}", "--methods", "lbs,lbs"], ["--methods", "lbs more than once"]),
    (["compare", "{src}", "--frames", ""], ["--frames", "empty value"]),
])
def test_empty_and_bad_values_are_refused(tmp_path, capfd, argv, needles):
    """Verify an empty value is refused naming its option, never silently taken for the default."""
    source = write_chain_stage(tmp_path / "in.usda")
    argv = [a.format(src=source, tmp=tmp_path) for a in argv]
    _refused(tmp_path, argv, capfd, *needles, inputs=[source])


@pytest.mark.parametrize(("argv", "flag"), [
    (["bake", "--method", "lbs", "--bind", "closest"], "--bind does nothing with --method lbs"),
    (["bake", "--method", "dqs", "--smoothing", "s1"], "--smoothing does nothing with --method dqs"),
    (["bake", "--method", "lbs", "--squash"], "--squash does nothing with --method lbs"),
    (["bake", "--method", "lbs", "--influence", "j0=1"], "--influence does nothing with --method lbs"),
    (["bake", "--method", "dqs", "--smoothing", "s2"], "--smoothing does nothing"),  # the default, given
    (["compare", "--methods", "lbs,dqs", "--crease-width", "0.1"], "--crease-width does nothing with --methods lbs,dqs"),
])
def test_options_that_do_nothing_with_the_method_are_refused(tmp_path, capfd, argv, flag):
    """Verify joint options and --bind are refused where the chosen method ignores them."""
    source = write_chain_stage(tmp_path / "in.usda")
    command, rest = argv[0], argv[1:]
    extra = ["-o", str(tmp_path / "out.usdc")] if command == "bake" else []
    _refused(tmp_path, [command, source, *extra, *rest], capfd, flag, inputs=[source])


def test_options_that_apply_are_accepted(tmp_path, capfd):
    """Verify the same options pass where they apply: --bind and joint options with attach, and compare's
    --squash without attach (its rigid reference uses it)."""
    source = write_chain_stage(tmp_path / "in.usda")
    assert main(["bake", source, "-o", str(tmp_path / "a.usdc"), "--bind", "closest", "--smoothing", "s1", "--quiet"]) == 0
    assert main(["compare", source, "--methods", "lbs", "--squash", "--bind", "closest", "--frames", "1:2"]) == 0
    capfd.readouterr()


# -- progress and estimates ----------------------------------------------------------------------------


def test_progress_covers_set_up_and_frames(tmp_path, capsys):
    """Verify progress=True shows the set-up (animation, binding) before the frames, and the report
    carries the output-size estimate."""
    source = write_chain_stage(tmp_path / "in.usda")
    report = bake(source, str(tmp_path / "out.usdc"), progress=True)
    err = capsys.readouterr().err
    assert err.index("bake set-up: animation") < err.index("bake set-up: binding") < err.index("bake:")
    # 3 samples x (544 points + 2 extent corners) x 12 bytes (the chain authors no normals).
    assert report.output_bytes_estimate == 3 * (544 + 2) * 12


def test_bind_progress_counts_meshes(tmp_path, capsys):
    """Verify bind_layer(progress=True) shows a bar over the meshes it binds."""
    from warpdeform.jobs import bind_layer

    source = write_chain_stage(tmp_path / "in.usda")
    bind_layer(source, str(tmp_path / "in.binding.usda"), progress=True)
    assert "bind:" in capsys.readouterr().err
