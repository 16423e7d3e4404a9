"""Batch planning (warpdeform.batch.plan): a shot's time codes are its bake's, chunked without gaps or
overlaps; fingerprints change with what a chunk depends on and with nothing else; the OpenJD template
validates with openjd-model."""

from __future__ import annotations

import json
import os
import shutil

import pytest
from pxr import Usd

from warpdeform.batch import load_manifest
from warpdeform.batch.plan import chunk_bounds, plan_shot
from warpdeform.cli import example_path
from warpdeform.errors import InputError
from warpdeform.jobs.bake import bake


def manifest_file(folder, shots: str, name="batch.toml"):
    path = folder / name
    path.write_text(shots)
    return path


@pytest.fixture
def arm_folder(tmp_path):
    shutil.copy(example_path(), tmp_path / "arm.usda")
    return tmp_path


def test_chunk_bounds_cover_every_sample_once():
    for count in (1, 5, 48, 49, 100):
        for size in (1, 7, 48, 200):
            bounds = chunk_bounds(count, size)
            covered = [i for lo, hi in bounds for i in range(lo, hi)]
            assert covered == list(range(count))
            assert all(hi - lo <= size for lo, hi in bounds)
    with pytest.raises(InputError):
        chunk_bounds(10, 0)


def test_plan_times_are_the_bakes_samples(arm_folder):
    manifest = load_manifest(manifest_file(arm_folder, "[[shots]]\ninput = 'arm.usda'\noutput = 'arm.baked.usdc'\n"
                                           "frames = '1:24x0.5'\n"))
    plan = plan_shot(manifest.shots[0], 10)
    output = arm_folder / "single.usdc"
    bake(str(arm_folder / "arm.usda"), str(output), frames="1:24x0.5", device="cpu")
    stage = Usd.Stage.Open(str(output))
    baked_times = stage.GetPrimAtPath("/TwistingArm/Arm").GetAttribute("points").GetTimeSamples()
    assert list(plan.times) == list(baked_times)
    assert [t for chunk in plan.chunks for t in chunk.times] == list(plan.times)
    assert [len(c.times) for c in plan.chunks] == [10] * (len(plan.times) // 10) + (
        [len(plan.times) % 10] if len(plan.times) % 10 else [])
    assert plan.point_count > 0 and os.path.join(str(arm_folder), "arm.usda") in plan.layers


def test_fingerprints_follow_inputs_options_and_chunking(arm_folder):
    text = "[[shots]]\ninput = 'arm.usda'\noutput = 'arm.baked.usdc'\n"
    shot = load_manifest(manifest_file(arm_folder, text)).shots[0]
    first = [c.fingerprint for c in plan_shot(shot, 8).chunks]
    assert len(set(first)) == len(first)  # every chunk its own
    assert [c.fingerprint for c in plan_shot(shot, 8).chunks] == first  # stable
    moved_output = load_manifest(manifest_file(arm_folder, text.replace("arm.baked.usdc", "other.usdc"))).shots[0]
    assert [c.fingerprint for c in plan_shot(moved_output, 8).chunks] == first  # the output is not an input
    lbs = load_manifest(manifest_file(arm_folder, text + "method = 'lbs'\n")).shots[0]
    assert not set(c.fingerprint for c in plan_shot(lbs, 8).chunks) & set(first)
    assert plan_shot(shot, 9).chunks[0].fingerprint != first[0]  # other times in the chunk
    stat = os.stat(arm_folder / "arm.usda")
    os.utime(arm_folder / "arm.usda", ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    assert not set(c.fingerprint for c in plan_shot(shot, 8).chunks) & set(first)  # the input changed


def test_plan_of_a_bad_shot_names_it(arm_folder):
    manifest = load_manifest(manifest_file(arm_folder, "[[shots]]\nname = 'sh9'\ninput = 'missing.usda'\n"
                                           "output = 'o.usdc'\n"))
    with pytest.raises(InputError, match=r"^shot sh9: "):
        plan_shot(manifest.shots[0], 8)


def test_openjd_template_validates_and_is_written_atomically(arm_folder):
    pytest.importorskip("openjd.model")
    from warpdeform.batch.openjd import openjd_template, validate_template, write_openjd

    text = ("[[shots]]\nname = 'a'\ninput = 'arm.usda'\noutput = 'a.baked.usdc'\n"
            "[[shots]]\nname = 'b'\ninput = 'arm.usda'\noutput = 'b.baked.usdc'\nframes = '1:5'\n")
    manifest = load_manifest(manifest_file(arm_folder, text))
    plans = [plan_shot(shot, 4) for shot in manifest.shots]
    template = openjd_template(manifest, plans, 4)
    validate_template(template)
    names = [step["name"] for step in template["steps"]]
    assert names == ["Bind a", "Bake a", "Assemble a", "Bind b", "Bake b", "Assemble b"]  # attach shots bind
    assert template["steps"][1]["dependencies"] == [{"dependsOn": "Bind a"}]
    assert template["steps"][2]["dependencies"] == [{"dependsOn": "Bake a"}]
    chunk_range = template["steps"][1]["parameterSpace"]["taskParameterDefinitions"][0]["range"]
    assert chunk_range == f"0-{len(plans[0].chunks) - 1}"
    written = write_openjd(manifest, plans, 4, str(arm_folder / "farm"))
    assert sorted(os.listdir(arm_folder / "farm")) == ["params.json", "template.json"]
    assert json.loads((arm_folder / "farm" / "params.json").read_text()) == {"Manifest": manifest.path}
    assert json.loads((arm_folder / "farm" / "template.json").read_text()) == template
    assert written["steps"] == 6
    broken = dict(template, steps=[dict(template["steps"][1], name="")])
    with pytest.raises(InputError, match="does not validate"):
        validate_template(broken)


def test_openjd_python_option(arm_folder, capsys):
    from warpdeform.cli import main

    path = manifest_file(arm_folder, "[[shots]]\nname = 'a'\ninput = 'arm.usda'\noutput = 'a.usdc'\nmethod = 'lbs'\n")
    assert main(["batch", str(path), "--emit-openjd", str(arm_folder / "farm"), "--openjd-python", "/opt/py/bin/python3",
                 "--quiet"]) == 0
    template = json.loads((arm_folder / "farm" / "template.json").read_text())
    assert {step["script"]["actions"]["onRun"]["command"] for step in template["steps"]} == {"/opt/py/bin/python3"}
    assert [step["name"] for step in template["steps"]] == ["Bake a", "Assemble a"]  # lbs: no bind step
    assert main(["batch", str(path), "--openjd-python", "/opt/py/bin/python3"]) == 2
    assert "--openjd-python names the interpreter of an --emit-openjd template" in capsys.readouterr().err
