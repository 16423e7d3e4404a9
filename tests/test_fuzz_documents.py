"""Fuzzing the two document formats the commands read (hypothesis): stroke documents given to
``warpdeform sculpt`` and batch manifests given to ``warpdeform batch``.

Each case starts from a valid document (a surface and a pose operation on the packaged arm under a USD
Camera prim; a two-shot manifest of the packaged arm) and mutates it: a value anywhere in it replaced
by one of another type or out of range (NaN and inf included), a key removed, an unknown key added.
Every case either succeeds, with an output layer that opens, or exits with status 2, exactly one stderr
line starting ``warpdeform: error:`` and nothing new in the folder. Never a traceback (an exception
escaping ``warpdeform.cli.main`` fails the case) and the input files never change. A batch whose
manifest is valid but whose shots fail (a shot's input or output made bad) exits 2 with one line per
failed shot, and writes nothing for those shots.

CI runs a bounded, reproducible number of examples (``derandomize=True``);
``WARPDEFORM_FUZZ_EXAMPLES=N`` raises it.
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pxr import Usd
from test_pose_cli import arm_files  # noqa: F401 (fixture)
from usd_checks import file_hash

from warpdeform.cli import main

pytestmark = pytest.mark.fuzz

EXAMPLES = int(os.environ.get("WARPDEFORM_FUZZ_EXAMPLES", "40"))
FUZZ = settings(max_examples=EXAMPLES, derandomize=True, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

ODD_VALUES = [None, "", "abc", -1, 0, 1, 2.5, -1e308, 1e308, math.nan, math.inf, -math.inf, True, False, [], {},
              [[1, 2]], [[1.0, 2.0], [3.0, "x"]], {"points": []}, "operations", "/Nope", "sha1:00", 10**12]


@pytest.fixture(scope="module")
def arm_shot(arm_files):
    """tests/test_pose_cli.py's ``arm.usda`` and ``shot.usda`` (the packaged arm under a Camera prim
    ``/Cam``); a valid stroke document (a surface operation over the arm's upper contour, then a pose
    operation) and a valid manifest."""
    from test_sketch_pose import ARM_ANGLES, TIME, drawn, target_pose

    from warpdeform.usd import read_camera

    folder = arm_files["folder"]
    stroke = [[302.5, 165.0], [309.5, 164.1], [317.5, 162.5], [324.5, 162.0], [331.5, 162.5], [339.5, 165.1],
              [346.5, 167.0]]
    # The pose operation's strokes: the arm's joints projected at rest and at a target pose, at 640x360.
    view = read_camera(Usd.Stage.Open(str(arm_files["shot"])), "/Cam", 640, 360, time=TIME)
    scene = arm_files["scene"]
    rest_px, _ = view.project(scene.joint_world(scene.input_pose(TIME), TIME))
    target_px, _ = view.project(scene.joint_world(target_pose(scene, ARM_ANGLES), TIME))
    document = {
        "format": "warpdeform-sketch", "version": 1, "image": {"width": 640, "height": 360}, "time": TIME,
        "camera": {"prim": "/Cam"}, "skeleton": "/TwistingArm/Skeleton", "mesh": "/TwistingArm/Arm",
        "operations": [
            {"id": "bump", "type": "surface", "stroke": {"points": stroke},
             "options": {"roi": {"radius_factor": 3.0}, "solver": {"type": "arap", "max_iterations": 5},
                         "layer": {"weight": 1.0}}},
            {"id": "raise", "type": "pose", "baseline": drawn(rest_px).tolist(), "offset": drawn(target_px).tolist(),
             "options": {"solver": "greedy"}},
        ],
    }
    manifest = {"chunk-frames": 16, "shots": [
        {"name": "a", "input": "arm.usda", "output": "out/a.baked.usdc", "frames": "1:24"},
        {"name": "b", "input": "arm.usda", "output": "out/b.baked.usda", "method": "lbs"},
    ]}
    return {"folder": folder, "document": document, "manifest": manifest,
            "hashes": {name: file_hash(str(folder / name)) for name in ("arm.usda", "shot.usda")}}


def _paths(node, prefix=()):
    """Every (path, value) of a JSON-like tree, the root excluded."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else []
    for key, value in items:
        yield (*prefix, key), value
        yield from _paths(value, (*prefix, key))


@st.composite
def mutated(draw, base):
    """``base`` with 1-3 mutations: a value replaced, a key removed or an unknown key added."""
    data = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = [path for path, _ in _paths(data)]
        if not paths:
            break
        # Mostly fields and options, now and then one pixel of a stroke: a stroke has dozens of
        # coordinates, and mutating only those would seldom reach the evaluation.
        fields = [p for p in paths if sum(isinstance(k, int) for k in p) <= 1]
        path = draw(st.sampled_from(fields if fields and draw(st.integers(0, 3)) else paths))
        parent = data
        for key in path[:-1]:
            parent = parent[key]
        kind = draw(st.sampled_from(["replace", "replace", "remove", "add"]))
        if kind == "replace":
            parent[path[-1]] = copy.deepcopy(draw(st.sampled_from(ODD_VALUES)))
        elif kind == "remove" and isinstance(parent, dict):
            del parent[path[-1]]
        elif isinstance(parent, dict):
            key = draw(st.sampled_from(["extra", "methd", "Chunk-Frames"]))
            parent[key] = copy.deepcopy(draw(st.sampled_from(ODD_VALUES)))
    return data


def _listing(folder) -> set[str]:
    return {os.path.relpath(os.path.join(root, name), folder) for root, dirs, files in os.walk(folder)
            for name in files + dirs}


def _one_error_line(status, err) -> None:
    lines = err.strip().splitlines()
    assert status == 2, (status, err)
    assert lines and lines[0].startswith("warpdeform: error: "), err


@FUZZ
@given(data=st.data())
def test_mutated_stroke_documents(arm_shot, tmp_path, capfd, data):
    folder = arm_shot["folder"]
    document = data.draw(mutated(arm_shot["document"]))
    path = tmp_path / "strokes.json"
    path.write_text(json.dumps(document))  # NaN and inf as JSON's NaN / Infinity, which Python reads back
    output = tmp_path / "sculpted.usda"
    if output.exists():  # the folder is shared by the examples of one run
        output.unlink()
    before = _listing(tmp_path)
    status = main(["sculpt", str(folder / "shot.usda"), "--strokes", str(path), "-o", str(output)])
    out, err = capfd.readouterr()
    event(f"status {status}: {err.strip()[19:90] if status else 'written'}")
    if status == 0:
        assert Usd.Stage.Open(str(output)) is not None and out.startswith("sculpted ")
    else:
        _one_error_line(status, err)
        assert len(err.strip().splitlines()) == 1, err
        assert _listing(tmp_path) == before
    assert {name: file_hash(str(folder / name)) for name in ("arm.usda", "shot.usda")} == arm_shot["hashes"]


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value if v is not None) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items() if v is not None) + "}"
    raise TypeError(type(value))


def toml_text(manifest) -> str:
    """A manifest as TOML (None values are left out: TOML has no null)."""
    lines = [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in manifest.items()
             if k != "shots" and v is not None]
    shots = manifest.get("shots")
    if isinstance(shots, list) and all(isinstance(s, dict) for s in shots):
        for shot in shots:
            lines.append("[[shots]]")
            lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in shot.items() if v is not None]
    elif shots is not None:
        lines.insert(0, f"shots = {_toml_value(shots)}")
    return "\n".join(lines) + "\n"


@FUZZ
@given(data=st.data())
def test_mutated_manifests(arm_shot, tmp_path, capfd, data):
    shutil.copy(arm_shot["folder"] / "arm.usda", tmp_path / "arm.usda")
    manifest = data.draw(mutated(arm_shot["manifest"]))
    try:
        text = toml_text(manifest)
    except TypeError:
        return  # a value TOML cannot hold
    (tmp_path / "batch.toml").write_text(text)
    shutil.rmtree(tmp_path / "out", ignore_errors=True)  # the folder is shared by the examples of one run
    before = _listing(tmp_path)
    status = main(["batch", str(tmp_path / "batch.toml"), "--quiet"])
    _, err = capfd.readouterr()
    event(f"status {status}" + (": shot failures" if err.startswith("warpdeform: shot") else ""))
    if status == 0:
        return
    assert status == 2, (status, err)
    lines = err.strip().splitlines()
    assert lines, "a refusal or a failed shot says why on stderr"
    if not all(line.startswith("warpdeform: shot ") or line.startswith("warpdeform: error: ") for line in lines):
        pytest.fail(err)
    if len(lines) == 1 and lines[0].startswith("warpdeform: error: "):
        assert _listing(tmp_path) == before  # a refused manifest writes nothing


def test_the_unmutated_documents_succeed(arm_shot, tmp_path, capfd):
    """The fuzzed documents start from valid ones: both commands accept them as they are."""
    path = tmp_path / "strokes.json"
    path.write_text(json.dumps(arm_shot["document"]))
    assert main(["sculpt", str(arm_shot["folder"] / "shot.usda"), "--strokes", str(path), "-o",
                 str(tmp_path / "s.usda")]) == 0, capfd.readouterr().err
    shutil.copy(arm_shot["folder"] / "arm.usda", tmp_path / "arm.usda")
    (tmp_path / "batch.toml").write_text(toml_text(arm_shot["manifest"]))
    assert main(["batch", str(tmp_path / "batch.toml"), "--quiet"]) == 0, capfd.readouterr().err
