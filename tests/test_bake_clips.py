"""Value-clip output of bakes (issue 14, item 2): the composed stage equals the single-layer bake at every
time, the layout and its atomic commit, the automatic switch above the memory budget, and refusals."""

import glob
import itertools
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from meshes import write_chain_stage, write_two_rig_stage
from pxr import Sdf, Usd, UsdGeom
from usd_checks import file_hash, folder_listing, validation_issues

from warpdeform import bake
from warpdeform.cli import example_path, main
from warpdeform.errors import InputError
from warpdeform.jobs.times import WorkEstimate, parse_size, plan_output
from warpdeform.usd.clips import CLIP_FOLDER_SUFFIX, ClipBakeWriter, clip_folder, clip_name
from warpdeform.usd.layers import temporary_path

EXAMPLES = sorted(glob.glob(os.path.join(os.path.dirname(example_path()), "*.usda")))


def _attributes(stage):
    return [attribute for prim in stage.Traverse() for attribute in prim.GetAttributes()]


def assert_same_composed_values(single_path, clips_path):
    """Every attribute of every prim: the same time samples, and values equal bit for bit at each sample,
    halfway between samples (interpolation across clip boundaries), before the first and after the last."""
    single, clipped = Usd.Stage.Open(single_path), Usd.Stage.Open(clips_path)
    compared = 0
    for attribute in _attributes(single):
        other = clipped.GetAttributeAtPath(attribute.GetPath())
        assert other, attribute.GetPath()
        times = attribute.GetTimeSamples()
        assert other.GetTimeSamples() == times, attribute.GetPath()
        probes = list(times) + [(a + b) / 2 for a, b in itertools.pairwise(times)]
        probes += [times[0] - 1.0, times[-1] + 1.0] if times else []
        for probe in probes:
            a, b = attribute.Get(probe), other.Get(probe)
            if a is None:
                assert b is None, (attribute.GetPath(), probe)
                continue
            assert np.array_equal(np.asarray(a), np.asarray(b)), (attribute.GetPath(), probe)
            compared += 1
        assert attribute.GetMetadata("interpolation") == other.GetMetadata("interpolation")
    for relationship in (r for prim in single.Traverse() for r in prim.GetRelationships()):
        assert clipped.GetRelationshipAtPath(relationship.GetPath()).GetTargets() == relationship.GetTargets()
    return compared


def _clip_sample_counts(folder):
    counts = []
    for path in sorted(glob.glob(os.path.join(folder, "clip.*.usdc"))):
        layer = Sdf.Layer.FindOrOpen(path)
        counts.append(len(layer.ListAllTimeSamples()))
    return counts


@pytest.mark.parametrize("clip_frames", [1, 7, 49, 100])
def test_clips_of_the_packaged_example_equal_the_single_layer(tmp_path, clip_frames):
    """Verify clips of 1, 7 (49 samples: does not divide), 49 and 100 samples compose to the single-layer
    bake's exact values (points, extents, normals), each clip holding its own samples plus the next one's first."""
    single = bake(example_path(), str(tmp_path / "single.usdc"), method="lbs")
    report = bake(example_path(), str(tmp_path / "clips.usdc"), method="lbs", clip_frames=clip_frames)
    expected_clips = -(-49 // clip_frames)
    assert (report.clip_frames, report.clip_count) == (clip_frames, expected_clips)
    assert report.clip_folder == str(tmp_path / "clips.usdc.clips")
    assert report.sample_count == single.sample_count == 49
    assert assert_same_composed_values(str(tmp_path / "single.usdc"), str(tmp_path / "clips.usdc")) > 49 * 4
    counts = _clip_sample_counts(report.clip_folder)
    assert len(counts) == expected_clips
    assert sum(counts) == 49 + expected_clips - 1  # one shared sample per boundary
    assert max(counts) == min(clip_frames + 1, 49)
    assert folder_listing(str(tmp_path)) == ["clips.usdc", "clips.usdc.clips", "single.usdc"]


@pytest.mark.parametrize("example", EXAMPLES, ids=os.path.basename)
def test_clips_of_every_example_equal_the_single_layer_with_attach(tmp_path, example):
    """Verify every packaged example baked with attach into clips of 5 composes to the single-layer bake."""
    bake(example, str(tmp_path / "single.usdc"))
    bake(example, str(tmp_path / "clips.usda"), clip_frames=5)
    assert assert_same_composed_values(str(tmp_path / "single.usdc"), str(tmp_path / "clips.usda")) > 0


def test_one_frame_bake_in_clips(tmp_path):
    """Verify a one-sample bake writes one clip of one sample that composes to the single-layer value."""
    bake(example_path(), str(tmp_path / "single.usdc"), frames="10", method="dqs")
    report = bake(example_path(), str(tmp_path / "clips.usdc"), frames="10", method="dqs", clip_frames=4)
    assert report.clip_count == 1 and _clip_sample_counts(report.clip_folder) == [1]
    assert assert_same_composed_values(str(tmp_path / "single.usdc"), str(tmp_path / "clips.usdc")) > 0


def test_skel_root_extent_and_two_rigs_in_clips(tmp_path):
    """Verify an authored SkelRoot extent and two top-level rigs (one stitched layer each) compose to the
    single-layer bake."""
    source = write_two_rig_stage(tmp_path)
    stage = Usd.Stage.Open(source)
    UsdGeom.Boundable(stage.GetPrimAtPath("/A")).CreateExtentAttr([(-1, -1, -1), (1, 1, 1)])
    stage.GetRootLayer().Save()
    bake(source, str(tmp_path / "single.usdc"), frames="1:3x0.25")
    report = bake(source, str(tmp_path / "clips.usdc"), frames="1:3x0.25", clip_frames=3)
    assert sorted(n for n in os.listdir(report.clip_folder) if n.startswith("value_clips.") and n.count(".") == 2) == [
        "value_clips.A.usdc", "value_clips.B.usdc"]
    out = Usd.Stage.Open(str(tmp_path / "clips.usdc"))
    assert len(UsdGeom.Boundable(out.GetPrimAtPath("/A")).GetExtentAttr().GetTimeSamples()) == 9
    assert assert_same_composed_values(str(tmp_path / "single.usdc"), str(tmp_path / "clips.usdc")) > 0


def test_stored_surface_edits_in_clips(tmp_path):
    """Verify a mesh with a stored surface edit (animated weight) bakes into clips equal to the single layer."""
    from warpdeform.sketch.edits import SurfaceEditLayer
    from warpdeform.usd import write_surface_edits

    source = write_chain_stage(tmp_path / "chain.usda", times=(1.0, 2.0, 3.0, 4.0, 5.0), bend=1.2)
    rng = np.random.default_rng(0)
    edit = SurfaceEditLayer("bump", np.arange(0, 60, 3), rng.normal(scale=0.05, size=(20, 3)),
                            weight_samples=((1.0, 0.0), (5.0, 1.0)))
    layer = Sdf.Layer.CreateNew(str(tmp_path / "edited.usda"))
    layer.subLayerPaths.append("chain.usda")
    layer.startTimeCode, layer.endTimeCode = 1.0, 5.0
    write_surface_edits(layer, "/Rig/Tube", [edit])
    layer.Save()
    plain = bake(source, str(tmp_path / "plain.usdc"))
    edited = bake(str(tmp_path / "edited.usda"), str(tmp_path / "single.usdc"))
    assert edited.meshes[0]["edits"] == ["bump"] and "edits" not in plain.meshes[0]
    bake(str(tmp_path / "edited.usda"), str(tmp_path / "clips.usdc"), clip_frames=2)
    assert assert_same_composed_values(str(tmp_path / "single.usdc"), str(tmp_path / "clips.usdc")) > 0
    clipped, unedited = Usd.Stage.Open(str(tmp_path / "clips.usdc")), Usd.Stage.Open(str(tmp_path / "plain.usdc"))
    moved = np.asarray(clipped.GetAttributeAtPath("/Rig/Tube.points").Get(5.0))
    base = np.asarray(unedited.GetAttributeAtPath("/Rig/Tube.points").Get(5.0))
    assert not np.array_equal(moved, base)  # the edit is in the clips


def test_shared_asset_in_clips(tmp_path, shared_asset):
    """Verify each shared asset (lbs) baked into clips of 10 composes to its single-layer bake."""
    bake(shared_asset, str(tmp_path / "single.usdc"), method="lbs")
    bake(shared_asset, str(tmp_path / "clips.usdc"), method="lbs", clip_frames=10)
    assert assert_same_composed_values(str(tmp_path / "single.usdc"), str(tmp_path / "clips.usdc")) > 0


def test_clip_output_adds_no_validation_issue_and_repeats_bit_identically(tmp_path):
    """Verify the clip output passes every UsdValidation validator with no issue the single layer lacks, and
    two runs write byte-identical clips."""
    bake(example_path(), str(tmp_path / "single.usdc"), method="lbs")
    first = bake(example_path(), str(tmp_path / "a.usdc"), method="lbs", clip_frames=10)
    second = bake(example_path(), str(tmp_path / "b.usdc"), method="lbs", clip_frames=10)
    single_issues = {identifier for identifier, _ in validation_issues(str(tmp_path / "single.usdc"))}
    clip_issues = {identifier for identifier, _ in validation_issues(str(tmp_path / "a.usdc"))}
    assert clip_issues <= single_issues, clip_issues - single_issues
    for k in range(first.clip_count):
        assert file_hash(os.path.join(first.clip_folder, clip_name(k))) == file_hash(
            os.path.join(second.clip_folder, clip_name(k)))


def test_default_switches_to_clips_above_the_memory_budget(tmp_path):
    """Verify the default layout is one layer within --max-memory and clips above it, sized to a quarter of
    the budget, and that --clip-frames 0 keeps one layer whatever the budget."""
    small = bake(example_path(), str(tmp_path / "one.usdc"), method="lbs")
    assert small.clip_frames is None and small.max_memory > 0 and small.clip_folder is None
    frame_bytes = small.output_bytes_estimate / small.sample_count
    budget = int(frame_bytes * 20)
    clipped = bake(example_path(), str(tmp_path / "auto.usdc"), method="lbs", max_memory=budget)
    assert clipped.clip_frames == 5 and clipped.clip_count == 10
    assert os.path.isdir(tmp_path / "auto.usdc.clips")
    forced = bake(example_path(), str(tmp_path / "forced.usdc"), method="lbs", max_memory=budget, clip_frames=0)
    assert forced.clip_frames is None and not os.path.exists(tmp_path / "forced.usdc.clips")
    assert_same_composed_values(str(tmp_path / "one.usdc"), str(tmp_path / "auto.usdc"))


def test_plan_and_sizes():
    """Verify SIZE parsing (powers of 1024) and the layout plan's choices and refusals."""
    assert parse_size("4G") == 4 << 30 and parse_size("512M") == 512 << 20 and parse_size("1.5GiB") == 3 << 29
    assert parse_size("100000") == 100_000 and parse_size("64kB") == 64 << 10 and parse_size(7) == 7
    for bad in ("0", "-1G", "4X", "", "G", True, 1.5, "nan"):
        with pytest.raises(InputError, match="--max-memory"):
            parse_size(bad)
    estimate = WorkEstimate(samples=100, points=1000, output_bytes=100 * 12_024)
    assert plan_output(estimate, clip_frames=None, max_memory=2_000_000).clip_frames is None
    plan = plan_output(estimate, clip_frames=None, max_memory=1_000_000)
    assert plan.clip_frames == 1_000_000 // 4 // 12_024 and plan.clip_count == -(-100 // plan.clip_frames)
    assert plan_output(estimate, clip_frames=30, max_memory="1G").clip_count == 4
    # A clip larger than the budget is fine (clips are saved in steps); one sample larger is not.
    assert plan_output(estimate, clip_frames=90, max_memory=1_000_000).clip_count == 2
    for clip_frames in (None, 5):
        with pytest.raises(InputError, match=r"--max-memory .* one time sample"):
            plan_output(estimate, clip_frames=clip_frames, max_memory=10_000)
    assert plan_output(estimate, clip_frames=0, max_memory=10_000).clip_frames is None
    for bad in (-1, 2.5, "3", True):
        with pytest.raises(InputError, match="--clip-frames"):
            plan_output(estimate, clip_frames=bad, max_memory=None)


@pytest.mark.parametrize(("argv", "needle"), [
    (["--clip-frames", "-1"], "--clip-frames"),
    (["--clip-frames", "two"], "--clip-frames"),
    (["--max-memory", "0"], "--max-memory"),
    (["--max-memory", "4X"], "--max-memory"),
    (["--max-memory", "100", "--clip-frames", "5"], "one time sample of output"),
    (["--max-memory", "1k"], "--max-memory"),
])
def test_bad_clip_options_exit_2_writing_nothing(tmp_path, capfd, argv, needle):
    """Verify bad --clip-frames / --max-memory values exit 2 with one line naming the option, nothing written."""
    status = main(["bake", example_path(), "-o", str(tmp_path / "out.usdc"), "--method", "lbs", *argv])
    captured = capfd.readouterr()
    lines = captured.err.strip().splitlines()
    assert status == 2 and len(lines) == 1 and needle in lines[0], captured.err
    assert folder_listing(str(tmp_path)) == []


def test_bad_clip_options_through_the_api_write_nothing(tmp_path):
    """Verify the API refuses bad values before reading the stage, and an existing clip folder without force."""
    for kwargs in ({"clip_frames": -2}, {"clip_frames": "4"}, {"max_memory": "lots"}, {"max_memory": 0}):
        with pytest.raises(InputError):
            bake(example_path(), str(tmp_path / "out.usdc"), **kwargs)
    assert folder_listing(str(tmp_path)) == []
    os.mkdir(tmp_path / "out.usdc.clips")
    with pytest.raises(InputError, match=r"out\.usdc\.clips: the clip folder already exists"):
        bake(example_path(), str(tmp_path / "out.usdc"), clip_frames=5)
    assert folder_listing(str(tmp_path)) == ["out.usdc.clips"] and os.listdir(tmp_path / "out.usdc.clips") == []


def test_cli_bake_in_clips(tmp_path, capfd):
    """Verify `bake --clip-frames 12` writes the clips and names them in its summary and --json report."""
    output = str(tmp_path / "out.usda")
    assert main(["bake", example_path(), "-o", output, "--method", "lbs", "--clip-frames", "12", "--json"]) == 0
    import json

    report = json.loads(capfd.readouterr().out)
    assert report["clip_frames"] == 12 and report["clip_count"] == 5 and report["clip_folder"] == output + ".clips"
    assert main(["bake", example_path(), "-o", output, "--method", "lbs", "--clip-frames", "12", "--force"]) == 0
    assert "5 value clips of 12 samples" in capfd.readouterr().out


def test_force_replaces_clips_and_a_single_layer_bake_removes_them(tmp_path):
    """Verify --force replaces an existing clip output (no old clip left), and a one-layer bake over a clip
    output removes its clip folder."""
    output = str(tmp_path / "out.usdc")
    bake(example_path(), output, method="lbs", clip_frames=5)
    report = bake(example_path(), output, method="lbs", clip_frames=20, force=True)
    assert _clip_sample_counts(report.clip_folder) == [21, 21, 9]
    assert folder_listing(str(tmp_path)) == ["out.usdc", "out.usdc.clips"]
    report = bake(example_path(), output, method="lbs", force=True)
    assert report.clip_folder is None and any("value clips of the output it replaced" in w for w in report.warnings)
    assert folder_listing(str(tmp_path)) == ["out.usdc"]


def test_failure_mid_bake_leaves_the_existing_output_intact(tmp_path, monkeypatch):
    """Verify an interruption after some clips were saved removes every clip and temporary, and an existing
    clip output (its layer and clips) is left byte for byte as it was."""
    output = str(tmp_path / "out.usdc")
    old = bake(example_path(), output, method="lbs", clip_frames=10)
    before = {name: file_hash(os.path.join(old.clip_folder, name)) for name in os.listdir(old.clip_folder)}
    before_output = file_hash(output)
    calls = []
    original = ClipBakeWriter.frame_done

    def interrupted(self):
        original(self)
        calls.append(1)
        if len(calls) == 30:
            assert len(self.clip_paths) >= 2  # clips were saved before the stop
            raise KeyboardInterrupt

    monkeypatch.setattr(ClipBakeWriter, "frame_done", interrupted)
    with pytest.raises(KeyboardInterrupt):
        bake(example_path(), output, method="lbs", clip_frames=7, force=True)
    assert folder_listing(str(tmp_path)) == ["out.usdc", "out.usdc.clips"]
    assert file_hash(output) == before_output
    assert {name: file_hash(os.path.join(old.clip_folder, name)) for name in os.listdir(old.clip_folder)} == before


def test_stale_clip_folder_of_a_dead_run_is_removed(tmp_path):
    """Verify a temporary clip folder left by a killed run (dead pid) is removed by the next bake of that output."""
    output = str(tmp_path / "out.usdc")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = temporary_path(output, pid=dead.pid, extension=CLIP_FOLDER_SUFFIX)
    os.mkdir(stale)
    open(os.path.join(stale, clip_name(0)), "w").close()
    report = bake(example_path(), output, method="lbs", clip_frames=25)
    assert not os.path.exists(stale) and any(stale in w for w in report.warnings)
    assert folder_listing(str(tmp_path)) == ["out.usdc", "out.usdc.clips"]


def test_sigint_during_a_clip_bake_leaves_nothing(tmp_path):
    """Verify SIGINT once clips have been saved stops the bake: exit 130, one line, no output, no clip."""
    output = tmp_path / "out.usdc"
    process = subprocess.Popen(
        [sys.executable, "-m", "warpdeform", "bake", example_path(), "-o", str(output), "--frames", "1:48x0.01",
         "--method", "lbs", "--clip-frames", "50", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    deadline = time.monotonic() + 60
    while not glob.glob(str(tmp_path / ".*" / clip_name(1))):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "no clip was saved"
        time.sleep(0.005)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=30)
    assert process.returncode == 130 and err.strip() == "warpdeform: interrupted (SIGINT)", err
    assert folder_listing(str(tmp_path)) == [] and not os.path.exists(clip_folder(str(output)))


@pytest.mark.parametrize("clip_frames", [0, 6])
def test_writer_thread_bakes_the_same_bits(tmp_path, monkeypatch, clip_frames):
    """Verify authoring on the writer thread writes the same values as authoring inline (one layer and clips),
    and an interruption of the frame loop with the thread running leaves nothing."""
    bake_module = sys.modules["warpdeform.jobs.bake"]
    inline = bake(example_path(), str(tmp_path / "inline.usdc"), method="lbs", clip_frames=clip_frames)
    monkeypatch.setattr(bake_module, "AUTHOR_IN_THREAD", True)
    threaded = bake(example_path(), str(tmp_path / "thread.usdc"), method="lbs", clip_frames=clip_frames)
    assert threaded.sample_count == inline.sample_count == 49
    assert assert_same_composed_values(str(tmp_path / "inline.usdc"), str(tmp_path / "thread.usdc")) > 0
    calls = []
    original = bake_module.MeshGeometry.block_mesh_extents

    def stopped(self, points, frames):
        calls.append(1)
        if len(calls) == 10:  # the 37th to 40th frames, with 36 authored or queued
            raise KeyboardInterrupt
        return original(self, points, frames)

    monkeypatch.setattr(bake_module, "MAX_BLOCK_FRAMES", 4)
    monkeypatch.setattr(bake_module.MeshGeometry, "block_mesh_extents", stopped)
    listing = folder_listing(str(tmp_path))
    with pytest.raises(KeyboardInterrupt):
        bake(example_path(), str(tmp_path / "stopped.usdc"), method="lbs", clip_frames=clip_frames)
    assert folder_listing(str(tmp_path)) == listing


def test_a_signal_between_the_final_renames_waits_for_both():
    """Verify SIGINT inside signals_deferred (the clip folder's and the output's renames) is delivered only
    once the block is done, and the handlers in place before come back."""
    from warpdeform.usd.layers import signals_deferred

    steps = []
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        with signals_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
            steps.append("first rename")
            steps.append("second rename")
    assert steps == ["first rename", "second rename"]
    assert signal.getsignal(signal.SIGINT) is before


def test_clips_saved_in_steps_compose_the_same(tmp_path, monkeypatch):
    """Verify clips saved into their temporaries at every sample (a 1-byte step) compose to the same values."""
    import functools

    bake_module = sys.modules["warpdeform.jobs.bake"]
    bake(example_path(), str(tmp_path / "once.usdc"), method="lbs", clip_frames=16)
    guarded = []
    original = ClipBakeWriter._writing

    def counted(self):
        guarded.append(1)
        return original(self)

    monkeypatch.setattr(ClipBakeWriter, "_writing", counted)
    monkeypatch.setattr(bake_module, "ClipBakeWriter", functools.partial(ClipBakeWriter, flush_bytes=1))
    report = bake(example_path(), str(tmp_path / "steps.usdc"), method="lbs", clip_frames=16)
    assert report.clip_count == 4 and len(guarded) > 49 * 4  # a save per sample and attribute
    assert assert_same_composed_values(str(tmp_path / "once.usdc"), str(tmp_path / "steps.usdc")) > 0
    assert _clip_sample_counts(report.clip_folder) == [17, 17, 17, 1]


def test_signal_during_the_final_renames_leaves_the_new_output_whole(tmp_path, monkeypatch):
    """Verify SIGINT sent while the clip folder is moved into place is delivered after the output's rename:
    the bake raises KeyboardInterrupt, the new output and its clips are whole (the replaced ones gone), and
    no temporary is left."""
    output = str(tmp_path / "out.usdc")
    bake(example_path(), output, method="lbs", clip_frames=5)
    bake(example_path(), str(tmp_path / "single.usdc"), method="dqs")
    original = ClipBakeWriter._move_into_place

    def signalled(self):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)
        original(self)

    monkeypatch.setattr(ClipBakeWriter, "_move_into_place", signalled)
    with pytest.raises(KeyboardInterrupt):
        bake(example_path(), output, method="dqs", clip_frames=20, force=True)
    assert folder_listing(str(tmp_path)) == ["out.usdc", "out.usdc.clips", "single.usdc"]
    assert _clip_sample_counts(clip_folder(output)) == [21, 21, 9]
    assert assert_same_composed_values(str(tmp_path / "single.usdc"), output) > 0
