"""``warpdeform batch`` (warpdeform.batch): shots baked in chunks, in this process, on a real Dask
scheduler with worker processes (127.0.0.1 only, bounded in time), and through ``openjd run`` of the
emitted template; every output composes to exactly the one-process bake."""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pxr import Usd

from warpdeform.batch import load_manifest
from warpdeform.batch.plan import plan_shot
from warpdeform.batch.run import batch
from warpdeform.batch.tasks import chunk_path
from warpdeform.cli import example_path, main
from warpdeform.jobs.bake import bake
from warpdeform.rigs import twisting_arm
from warpdeform.usd import author_skinned_stage

MANIFEST = """
chunk-frames = 10
[[shots]]
name = "a"
input = "arm.usda"
output = "out/a.baked.usdc"
frames = "1:48x0.5"
[[shots]]
name = "b"
input = "arm.usda"
output = "out/b.baked.usda"
method = "lbs"
[[shots]]
name = "bad"
input = "missing.usda"
output = "out/bad.usdc"
"""


def twist_stage(path, turns_degrees: float = 340.0, frames: int = 35) -> None:
    """The packaged arm with its wrist turning about the bone by ``turns_degrees`` (past 180 degrees: the
    twist's unwrapping carries from frame to frame)."""
    spec = twisting_arm()
    joint_count = len(spec["joint_names"])
    angle = np.radians(np.linspace(0.0, turns_degrees, frames))
    rotations = np.zeros((frames, joint_count, 4))
    rotations[..., 3] = 1.0
    rotations[:, 2, 0], rotations[:, 2, 3] = np.sin(angle / 2.0), np.cos(angle / 2.0)
    spec["animation"] = {"times": np.arange(1.0, frames + 1.0),
                         "translations": np.repeat(spec["joint_rest_local"][None, :, 3, :3], frames, 0),
                         "rotations": rotations, "scales": np.ones((frames, joint_count, 3))}
    spec["time_range"] = (1.0, float(frames))
    author_skinned_stage(str(path), **spec)


@pytest.fixture
def shots(tmp_path):
    shutil.copy(example_path(), tmp_path / "arm.usda")
    path = tmp_path / "batch.toml"
    path.write_text(MANIFEST)
    return tmp_path, path


def assert_same_samples(composed_path, single_path) -> int:
    """Every time-sampled attribute of the single bake has, on the composed output, the same time samples
    and the same value at each, halfway between and outside the range, and every other attribute the same
    value (the normals' indices among them); returns how many sampled attributes were compared."""
    composed, single = Usd.Stage.Open(str(composed_path)), Usd.Stage.Open(str(single_path))
    compared = 0
    for prim in single.Traverse():
        for attr in prim.GetAttributes():
            times = attr.GetTimeSamples()
            other = composed.GetPrimAtPath(prim.GetPath()).GetAttribute(attr.GetName())
            if not times:
                assert np.array_equal(np.array(other.Get()), np.array(attr.Get())), attr.GetPath()
                continue
            assert list(other.GetTimeSamples()) == list(times), attr.GetPath()
            probes = [*times, *[(a + b) / 2.0 for a, b in itertools.pairwise(times)], times[0] - 1.0, times[-1] + 1.0]
            for t in probes:
                assert np.array_equal(np.array(other.Get(t)), np.array(attr.Get(t))), (attr.GetPath(), t)
            compared += 1
    return compared


def single_bakes(folder):
    bake(str(folder / "arm.usda"), str(folder / "single_a.usdc"), frames="1:48x0.5", device="cpu")
    bake(str(folder / "arm.usda"), str(folder / "single_b.usdc"), method="lbs", device="cpu")


def test_batch_in_process_equals_the_single_bakes_and_a_bad_shot_fails_alone(shots, capsys):
    folder, manifest = shots
    status = main(["batch", str(manifest), "--json"])
    out, err = capsys.readouterr()
    assert status == 2  # a shot failed
    report = json.loads(out)
    by_name = {shot["name"]: shot for shot in report["shots"]}
    assert by_name["a"]["status"] == by_name["b"]["status"] == "done"
    assert by_name["bad"]["status"] == "failed" and "missing.usda: no such file" in by_name["bad"]["reason"]
    assert len(by_name["a"]["chunks"]) == 10 and len(by_name["b"]["chunks"]) == 5
    assert all(not c["skipped"] and c["attempts"] == 1 and c["retries"] == 0 for c in by_name["a"]["chunks"])
    assert report["point_samples"] == sum(s["samples"] * s["points"] for s in report["shots"] if s["status"] == "done")
    single_bakes(folder)
    assert assert_same_samples(folder / "out" / "a.baked.usdc", folder / "single_a.usdc") >= 6
    assert assert_same_samples(folder / "out" / "b.baked.usda", folder / "single_b.usdc") >= 6
    assert not (folder / "out" / "bad.usdc").exists()
    # The attach shot's meshes were bound once for all its chunks; the lbs shot needs no binding.
    assert len([n for n in os.listdir(folder / "out" / "a.baked.usdc.clips") if n.startswith("binding.")]) == 1
    assert not [n for n in os.listdir(folder / "out" / "b.baked.usda.clips") if n.startswith("binding.")]

    status = main(["batch", str(manifest)])
    out, err = capsys.readouterr()
    assert status == 2 and "15 chunks (15 reused)" in out
    assert err.strip() == "warpdeform: shot bad failed: shot bad: " + str(folder / "missing.usda") + ": no such file"


def test_a_chunk_replays_the_twist_from_the_shots_start(tmp_path):
    """A wrist turning past 180 degrees: a chunk baked without the frames before it unwraps the twist the
    other way (the arm is off by most of a unit); the batch's chunks replay them and equal the bake."""
    twist_stage(tmp_path / "twist.usda")
    (tmp_path / "batch.toml").write_text("[[shots]]\ninput = 'twist.usda'\noutput = 'twist.baked.usdc'\n")
    report = batch(tmp_path / "batch.toml", chunk_frames=8)
    assert not report.failed and len(report.shots[0]["chunks"]) == 5
    bake(str(tmp_path / "twist.usda"), str(tmp_path / "single.usdc"), device="cpu")
    assert_same_samples(tmp_path / "twist.baked.usdc", tmp_path / "single.usdc")
    # Without the replay the last chunk differs: the test rig really needs it.
    stage = Usd.Stage.Open(str(tmp_path / "single.usdc"))
    points = stage.GetPrimAtPath("/TwistingArm/Arm").GetAttribute("points")
    times = points.GetTimeSamples()
    bake(str(tmp_path / "twist.usda"), str(tmp_path / "fresh.usdc"), time_codes=times[24:], clip_data={"x": 1},
         device="cpu")
    fresh_stage = Usd.Stage.Open(str(tmp_path / "fresh.usdc"))
    fresh = fresh_stage.GetPrimAtPath("/TwistingArm/Arm").GetAttribute("points")
    assert max(np.abs(np.array(fresh.Get(t)) - np.array(points.Get(t))).max() for t in times[24:]) > 0.1


def test_an_interrupted_batch_recomputes_only_the_missing_chunks(shots):
    folder, manifest = shots
    first = batch(manifest, only_shot="a")
    assert not first.failed
    plan = plan_shot(load_manifest(manifest).shots[0], 10)
    os.remove(chunk_path(plan, 3))
    os.remove(chunk_path(plan, 7))
    os.remove(folder / "out" / "a.baked.usdc")  # as if stopped before the assemble
    again = batch(manifest, only_shot="a")
    chunks = again.shots[0]["chunks"]
    assert [c["chunk"] for c in chunks if not c["skipped"]] == [3, 7]
    assert again.point_samples == plan.point_count * (len(plan.chunks[3].times) + len(plan.chunks[7].times))
    bake(str(folder / "arm.usda"), str(folder / "single_a.usdc"), frames="1:48x0.5", device="cpu")
    assert_same_samples(folder / "out" / "a.baked.usdc", folder / "single_a.usdc")
    # An input that changed makes every chunk stale; the old clips go once the new output is in place.
    old = set(os.listdir(folder / "out" / "a.baked.usdc.clips"))
    stat = os.stat(folder / "arm.usda")
    os.utime(folder / "arm.usda", ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    third = batch(manifest, only_shot="a")
    assert all(not c["skipped"] for c in third.shots[0]["chunks"])
    assert not old & set(os.listdir(folder / "out" / "a.baked.usdc.clips"))


def _start(command, log):
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, cwd="/", start_new_session=True)


def _stop(process):
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=30)


@pytest.fixture
def dask_cluster(tmp_path):
    """A real ``dask scheduler`` and two ``dask worker`` processes (each in its own process group) on
    127.0.0.1; yields (address, [worker processes])."""
    pytest.importorskip("distributed")
    scheduler_file = tmp_path / "scheduler.json"
    log = open(tmp_path / "dask.log", "w")
    scheduler = _start([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                        "--no-dashboard", "--scheduler-file", str(scheduler_file)], log)
    workers = []
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert scheduler_file.exists(), "the scheduler did not start"
        address = json.loads(scheduler_file.read_text())["address"]
        for _ in range(2):
            workers.append(_start([sys.executable, "-m", "dask", "worker", address, "--nthreads", "1",
                                   "--host", "127.0.0.1", "--no-dashboard"], log))
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        yield address, workers
    finally:
        for process in [*workers, scheduler]:
            _stop(process)
        log.close()


def test_batch_on_a_real_scheduler_survives_a_dead_worker(shots, dask_cluster):
    folder, manifest = shots
    address, workers = dask_cluster
    clips = folder / "out" / "a.baked.usdc.clips"
    command = [sys.executable, "-m", "warpdeform", "batch", str(manifest), "--scheduler", address,
               "--chunk-frames", "2", "--json"]
    run = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd="/")
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and run.poll() is None:
            if clips.exists() and len([n for n in os.listdir(clips) if n.endswith(".usdc")]) >= 4:
                break
            time.sleep(0.02)
        _stop(workers[0])  # the machine goes away mid-batch: worker and nanny
        out, err = run.communicate(timeout=240)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 2, err  # the bad shot
    report = json.loads(out)
    done = [shot for shot in report["shots"] if shot["status"] == "done"]
    assert [s["name"] for s in done] == ["a", "b"]
    assert report["workers"] == 2 and report["scheduler"] == address
    # Shot a's chunk results were all held until its assemble, after the kill: the dead worker's were lost
    # with it and recomputed by the survivor, which found their clips written and reused them.
    survivors = {c["worker"] for c in done[0]["chunks"]}
    assert len(survivors) == 1, survivors
    single_bakes(folder)
    assert_same_samples(folder / "out" / "a.baked.usdc", folder / "single_a.usdc")
    assert_same_samples(folder / "out" / "b.baked.usda", folder / "single_b.usdc")


def test_openjd_run_of_the_template_gives_the_same_layers(shots, tmp_path):
    pytest.importorskip("openjd.model")
    folder, manifest = shots
    openjd = shutil.which("openjd", path=os.path.dirname(sys.executable)) or shutil.which("openjd")
    if openjd is None:
        pytest.skip("openjd-cli is not installed")
    assert main(["batch", str(manifest), "--emit-openjd", str(folder / "farm"), "--shot", "a", "--chunk-frames", "48",
                 "--quiet"]) == 0
    done = subprocess.run([openjd, "run", str(folder / "farm" / "template.json"), "--step", "Assemble a",
                           "--run-dependencies", "-p", f"file://{folder / 'farm' / 'params.json'}"],
                          capture_output=True, text=True, timeout=300, cwd="/")
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    bake(str(folder / "arm.usda"), str(folder / "single_a.usdc"), frames="1:48x0.5", device="cpu")
    assert_same_samples(folder / "out" / "a.baked.usdc", folder / "single_a.usdc")


@pytest.mark.parametrize("argv,expected", [
    (["--chunk", "1"], "--chunk, --assemble and --bind-only need --shot NAME"),
    (["--gpus-per-worker", "1"], "--gpus-per-worker describes the workers --local starts"),
    (["--shot", "nope"], "no shot named 'nope'"),
    (["--shot", "a", "--chunk", "99"], "--chunk 99: shot a has chunks 0-9"),
    (["--shot", "a", "--assemble"], "chunk 0's clip is missing or stale"),
    (["--shot", "bad", "--chunk", "0"], "shot bad: "),
    (["--local", "0"], "argument --local"),
    (["--scheduler", "tcp://127.0.0.1:1", "--shot", "a"], "--scheduler tcp://127.0.0.1:1: cannot connect"),
])
def test_bad_batch_options_exit_2_in_one_line(shots, capsys, argv, expected):
    folder, manifest = shots
    status = main(["batch", str(manifest), *argv])
    _, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert status == 2 and len(lines) == 1 and expected in lines[0], err
    assert not (folder / "out").exists() or not any((folder / "out").glob("*.usd*"))


def test_local_gpu_workers_declare_the_resource(shots):
    """``--local 2 --gpus-per-worker 1``: each worker process declares GPU=1 and sees its own device
    (CUDA_VISIBLE_DEVICES), every chunk asks for one; without CUDA here the tasks fall back to the CPU."""
    pytest.importorskip("distributed")
    folder, manifest = shots
    report = batch(manifest, local=2, gpus_per_worker=1, only_shot="b")
    assert not report.failed and report.workers == 2
    chunks = report.shots[0]["chunks"]
    import warp as wp

    expected = "cuda:0" if wp.get_cuda_device_count() else "cpu"
    assert {c["device"] for c in chunks} == {expected}
    single_bakes(folder)
    assert_same_samples(folder / "out" / "b.baked.usda", folder / "single_b.usdc")


def test_outputs_no_batch_wrote_are_kept_unless_forced(shots, capsys):
    """An existing layer at a shot's output that a batch did not write (a hand-made bake) fails that shot
    before any task runs and stays as it was; --force replaces it. A wrong extension fails the shot alone."""
    folder, manifest = shots
    (folder / "out").mkdir()
    bake(str(folder / "arm.usda"), str(folder / "out" / "a.baked.usdc"), frames="1:2", device="cpu")
    before = (folder / "out" / "a.baked.usdc").read_bytes()
    report = batch(manifest, only_shot="a")
    (shot,) = report.shots
    assert shot["status"] == "failed" and "exists and no batch wrote it (use --force" in shot["reason"]
    assert (folder / "out" / "a.baked.usdc").read_bytes() == before
    assert not (folder / "out" / "a.baked.usdc.clips").exists()
    assert main(["batch", str(manifest), "--shot", "a", "--force", "--quiet"]) == 0
    single_bakes(folder)
    assert_same_samples(folder / "out" / "a.baked.usdc", folder / "single_a.usdc")
    assert batch(manifest, only_shot="a").shots[0]["assemble"]["skipped"]  # its own output: reused

    text = manifest.read_text().replace("out/b.baked.usda", "out/b.baked.abc")
    manifest.write_text(text)
    (b,) = batch(manifest, only_shot="b").shots
    assert b["status"] == "failed" and "b.baked.abc: the output must end in .usda, .usdc, .usd" in b["reason"]
    capsys.readouterr()


def test_an_output_folder_that_cannot_be_made_fails_its_shot_alone(shots):
    """A shot whose output folder cannot be created (a file is in the way: root could write a read-only
    folder) fails with the reason; the other shots are baked."""
    folder, manifest = shots
    (folder / "blocker").write_text("not a folder")
    manifest.write_text(manifest.read_text().replace("out/a.baked.usdc", "blocker/deep/a.baked.usdc"))
    report = batch(manifest)
    by_name = {s["name"]: s for s in report.shots}
    assert by_name["a"]["status"] == "failed" and "cannot write" in by_name["a"]["reason"], by_name["a"]["reason"]
    assert by_name["b"]["status"] == "done" and (folder / "out" / "b.baked.usda").exists()
    assert (folder / "blocker").read_text() == "not a folder"


@pytest.mark.parametrize("asset,method", [("CesiumMan.usdz", "attach"), ("CesiumMan.usdz", "dqs"),
                                          ("RiggedFigure.usdz", "attach"), ("RiggedSimple.usdz", "lbs")])
def test_batch_of_the_shared_assets_equals_their_bakes(tmp_path, asset, method):
    """Third-party characters (glTF conversions: usdz packages, split seams, their own time ranges) batched
    in chunks of 7 samples compose to their one-process bakes exactly."""
    from shared_assets import asset_path

    path = os.path.abspath(asset_path(asset))  # the manifest's relative paths are relative to the manifest
    (tmp_path / "batch.toml").write_text(f"[[shots]]\ninput = '{path}'\noutput = 'out.usdc'\nmethod = '{method}'\n")
    report = batch(tmp_path / "batch.toml", chunk_frames=7)
    assert not report.failed, report.failed
    assert len(report.shots[0]["chunks"]) > 1
    bake(path, str(tmp_path / "single.usdc"), method=method, device="cpu")
    assert assert_same_samples(tmp_path / "out.usdc", tmp_path / "single.usdc") >= 3


def test_assemble_removes_the_temporaries_of_killed_chunk_tasks(shots):
    """A chunk task killed while writing leaves its temporary; the shot's assemble removes it once every
    clip is in place (a live writer's would stay)."""
    from warpdeform.files import temporary_path

    _, manifest = shots
    plan = plan_shot(load_manifest(manifest).shots[1], 10)
    clips = os.path.dirname(chunk_path(plan, 0))
    os.makedirs(clips)
    dead = temporary_path(chunk_path(plan, 2), pid=2**22 + 12345)  # no such process
    alive = temporary_path(chunk_path(plan, 3))  # this process: alive
    for path in (dead, alive):
        with open(path, "w") as stream:
            stream.write("partial")
    assert not batch(manifest, only_shot="b").failed
    assert not os.path.exists(dead) and os.path.exists(alive)
