"""Fuzzing the commands (issue 10, item 6) with hypothesis: mutated stages and random command lines.

Every case either succeeds with output that passes validation (the written layer opens, every baked
point is finite, point counts match the input, nothing but the output in the output folder) or exits
with status 2, exactly one stderr line starting ``warpdeform: error:`` and nothing written. Never a
traceback (any exception escaping ``warpdeform.cli.main`` fails the case), never another exit status,
never a hang (each case under a SIGALRM timeout), and the input files' hashes never change.

The stages are the small chain rig of tests/meshes.py (544 points, 3 joints, 3 animation samples) and
the same rig with a stored binding layer over it (``warpdeform bind``'s output), copied per case and
mutated: arrays shortened, lengthened, emptied, blocked, removed, re-typed, given NaN or inf,
duplicate or unknown joint names, indices out of range; primvar elementSize and interpolation;
``skel:skeleton`` and ``skel:animationSource`` retargeted to missing or wrong prims; stage metadata
(timeCodesPerSecond and framesPerSecond 0, negative, tiny, huge, inf, NaN; startTimeCode after
endTimeCode); NaN, inf and singular transforms. Command lines are random subsets of bake's, bind's
and compare's options with valid and invalid values, under valid and invalid WARPDEFORM_CPU_THREADS.

Cases run in-process through ``warpdeform.cli.main`` (about 10-70 ms each); a few run in a real
process, where a traceback or a library's own stderr output would show.

CI runs a bounded, reproducible number of examples (``derandomize=True``; the whole file in well
under two minutes on two cores). A larger run::

    WARPDEFORM_FUZZ_EXAMPLES=2000 python -m pytest -q -p no:cacheprovider tests/test_fuzz.py

sets the example count of each property (default 300 for stage mutations, 200 for command lines);
``WARPDEFORM_FUZZ_SEED=N`` additionally switches off derandomisation and uses seed N, to explore
beyond the CI examples; ``WARPDEFORM_FUZZ_LOG=FILE`` appends every case's status, command line and
stderr to FILE, to read what the refusals say.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, seed, settings
from hypothesis import strategies as st
from meshes import write_chain_stage
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
from usd_checks import file_hash

from warpdeform.cli import main

pytestmark = pytest.mark.fuzz

MESH = "/Rig/Tube"
SKELETON = "/Rig/Skeleton"
ANIMATION = "/Rig/Skeleton/Animation"
CASE_TIMEOUT_S = 60
"""A case running longer than this is a hang (the slowest valid case takes well under a second)."""


def _examples(default: int) -> int:
    value = os.environ.get("WARPDEFORM_FUZZ_EXAMPLES", "").strip()
    return int(value) if value else default


_SEED = os.environ.get("WARPDEFORM_FUZZ_SEED", "").strip()
_LOG = os.environ.get("WARPDEFORM_FUZZ_LOG", "").strip()


def _settings(default_examples: int):
    return settings(
        max_examples=_examples(default_examples),
        deadline=None,
        derandomize=not _SEED,
        database=None,  # reproducible from the code alone; nothing written into the repository
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large],
        print_blob=False,
    )


def _seeded(test):
    return seed(int(_SEED))(test) if _SEED else test


# -- base stages -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    """``{"plain": [rig.usda], "bound": [rig.binding.usda, rig.usda]}`` (the file given to the command
    first), written once per module."""
    folder = tmp_path_factory.mktemp("fuzz-bases")
    rig = write_chain_stage(folder / "rig.usda")
    binding = str(folder / "rig.binding.usda")
    assert main(["bind", rig, "-o", binding, "--quiet"]) == 0
    return {"plain": [rig], "bound": [binding, rig]}


def _copy_case(files: list[str], folder: str) -> list[str]:
    copies = []
    for path in files:
        copies.append(os.path.join(folder, os.path.basename(path)))
        shutil.copyfile(path, copies[-1])
    return copies


# -- mutations ---------------------------------------------------------------------------------------

# (prim, attribute, element width, what its entries are)
ARRAYS = [
    (MESH, "points", 3, "float"),
    (MESH, "faceVertexCounts", 1, "int"),
    (MESH, "faceVertexIndices", 1, "int"),
    (MESH, "primvars:skel:jointIndices", 1, "int"),
    (MESH, "primvars:skel:jointWeights", 1, "float"),
    (SKELETON, "joints", 1, "token"),
    (SKELETON, "bindTransforms", 16, "matrix"),
    (SKELETON, "restTransforms", 16, "matrix"),
    (ANIMATION, "joints", 1, "token"),
    (ANIMATION, "translations", 3, "float"),
    (ANIMATION, "rotations", 4, "quat"),
    (ANIMATION, "scales", 3, "half"),
]
BINDING_ARRAYS = [
    (MESH, "primvars:warpdeform:bone", 1, "int"),
    (MESH, "primvars:warpdeform:t", 1, "float"),
    (MESH, "primvars:warpdeform:scale", 3, "float"),
    (MESH, "warpdeform:boneJoints", 1, "token"),
    (MESH, "warpdeform:boneHeads", 3, "float"),
    (MESH, "warpdeform:jointInfluence", 1, "float"),
]
RETYPES = {
    "double[]": (Sdf.ValueTypeNames.DoubleArray, lambda n: Vt.DoubleArray([0.5] * n)),
    "int[]": (Sdf.ValueTypeNames.IntArray, lambda n: Vt.IntArray([1] * n)),
    "float[]": (Sdf.ValueTypeNames.FloatArray, lambda n: Vt.FloatArray([0.5] * n)),
    "string[]": (Sdf.ValueTypeNames.StringArray, lambda n: Vt.StringArray(["x"] * n)),
    "token[]": (Sdf.ValueTypeNames.TokenArray, lambda n: Vt.TokenArray(["j0"] * n)),
    "float3[]": (Sdf.ValueTypeNames.Float3Array, lambda n: Vt.Vec3fArray(n)),
    "double3[]": (Sdf.ValueTypeNames.Double3Array, lambda n: Vt.Vec3dArray(n)),
    "int": (Sdf.ValueTypeNames.Int, lambda n: 3),
    "string": (Sdf.ValueTypeNames.String, lambda n: "hello"),
}
SPECIALS = [math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0]
BAD_INDICES = [-1, -(2**31), 2**31 - 1, 3, 4, 100, 543, 544, 545]
ARRAY_OPS = ["shorten", "lengthen", "empty", "special", "index", "retype", "block", "remove", "duplicate", "rename"]
TIME_CHOICES = [None, 1.0, 2.0, 3.0, "all"]


def _times(attr: Usd.Attribute, when) -> list:
    samples = list(attr.GetTimeSamples())
    if when == "all":
        return samples or [Usd.TimeCode.Default()]
    if when is None or not samples:
        return [Usd.TimeCode.Default()]
    return [when] if when in samples else [samples[0]]


def _as_list(value) -> list:
    return list(value) if value is not None else []


def _rebuilt(value, items: list):
    """A Vt array of ``value``'s type holding ``items``."""
    return type(value)(items)


def _special(kind: str, value, index: int, number: float):
    items = _as_list(value)
    if not items:
        return None
    i = index % len(items)
    if kind == "float":
        entry = items[i]
        if hasattr(entry, "__len__"):
            entry = type(entry)(number, *list(entry)[1:])
        else:
            entry = number
        items[i] = entry
    elif kind == "quat":
        items[i] = Gf.Quatf(number, 0, 0, 0)
    elif kind == "half":
        items[i] = Gf.Vec3h(number, 1, 1)
    elif kind == "matrix":
        items[i] = Gf.Matrix4d(*([number] * 16))
    else:
        return None
    return _rebuilt(value, items)


def _retype(stage: Usd.Stage, prim_path: str, name: str, type_key: str, count: int) -> None:
    """Re-author ``prim_path.name`` in the root layer with another type (through Sdf: the Usd API
    authors a schema attribute with the schema's type), keeping interpolation and elementSize."""
    layer = stage.GetRootLayer()
    prim_spec = layer.GetPrimAtPath(prim_path) or Sdf.CreatePrimInLayer(layer, prim_path)
    info = {}
    old = prim_spec.attributes[name] if name in prim_spec.attributes else None
    if old is not None:
        info = {key: old.GetInfo(key) for key in ("interpolation", "elementSize") if old.HasInfo(key)}
        prim_spec.RemoveProperty(old)
    type_name, make = RETYPES[type_key]
    spec = Sdf.AttributeSpec(prim_spec, name, type_name)
    for key, item in info.items():
        spec.SetInfo(key, item)
    spec.default = make(count)


def _apply_array_op(stage, target, op: str, when, amount: int, number: float, type_key: str) -> None:
    prim_path, name, _width, kind = target
    prim = stage.GetPrimAtPath(prim_path)
    attr = prim.GetAttribute(name) if prim else None
    if not attr:
        return
    if op == "remove":
        for layer_prim in [stage.GetRootLayer().GetPrimAtPath(prim_path)]:
            if layer_prim and name in layer_prim.attributes:
                layer_prim.RemoveProperty(layer_prim.attributes[name])
        if attr.HasAuthoredValue():  # authored in a sublayer: block it from the root layer instead
            attr.Block()
        return
    if op == "block":
        attr.Block()
        return
    if op == "retype":
        value = attr.Get() if attr.Get() is not None else attr.Get(_times(attr, when)[0])
        _retype(stage, prim_path, name, type_key, max(0, len(_as_list(value)) - amount % 2))
        return
    for time in _times(attr, when):
        value = attr.Get(time)
        if value is None or not hasattr(value, "__len__"):
            continue
        items = _as_list(value)
        new = None
        if op == "shorten":
            new = _rebuilt(value, items[: max(0, len(items) - amount)])
        elif op == "lengthen":
            new = _rebuilt(value, items + items[-1:] * amount if items else items)
        elif op == "empty":
            new = _rebuilt(value, [])
        elif op == "special":
            new = _special(kind, value, amount, number)
        elif op == "index" and kind == "int" and items:
            items[amount % len(items)] = BAD_INDICES[amount % len(BAD_INDICES)]
            new = _rebuilt(value, items)
        elif op == "duplicate" and kind == "token" and len(items) > 1:
            items[amount % len(items)] = items[(amount + 1) % len(items)]
            new = _rebuilt(value, items)
        elif op == "rename" and kind == "token" and items:
            items[amount % len(items)] = ["", "x", "j0/nope", "j0/j1/j2/j3", "/abs"][amount % 5]
            new = _rebuilt(value, items)
        if new is not None:
            attr.Set(new, time)


def _apply_primvar_op(stage, name: str, op: str, value) -> None:
    primvar = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(MESH)).GetPrimvar(name)
    if not primvar:
        return
    if op == "elementSize":
        primvar.GetAttr().SetMetadata("elementSize", value)
    else:
        primvar.GetAttr().SetMetadata("interpolation", value)


def _apply_relationship_op(stage, which: str, target: str | None) -> None:
    if which == "skeleton":
        rel = UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH)).GetSkeletonRel()
    else:
        rel = UsdSkel.BindingAPI(stage.GetPrimAtPath(SKELETON)).GetAnimationSourceRel()
    if target is None:
        rel.SetTargets([])
    else:
        rel.SetTargets([Sdf.Path(target)])


def _apply_metadata_op(stage, key: str, value: float) -> None:
    layer = stage.GetRootLayer()
    if key == "timeCodesPerSecond":
        layer.timeCodesPerSecond = value
    elif key == "framesPerSecond":
        layer.framesPerSecond = value
    elif key == "startTimeCode":
        layer.startTimeCode = value
    else:
        layer.endTimeCode = value


def _apply_xform_op(stage, prim_path: str, number: float) -> None:
    xformable = UsdGeom.Xformable(stage.GetPrimAtPath(prim_path))
    # A scale of 0 is a singular transform; NaN and inf are non-finite ones.
    xformable.AddScaleOp(opSuffix="fuzz").Set(Gf.Vec3f(number, 1.0, 1.0))


def _mutation(arrays):
    array_op = st.tuples(
        st.just("array"), st.sampled_from(arrays), st.sampled_from(ARRAY_OPS), st.sampled_from(TIME_CHOICES),
        st.integers(0, 6), st.sampled_from(SPECIALS), st.sampled_from(sorted(RETYPES)),
    )
    primvar_op = st.one_of(
        st.tuples(st.just("primvar"), st.sampled_from(["skel:jointIndices", "skel:jointWeights"]),
                  st.just("elementSize"), st.sampled_from([-1, 0, 1, 3, 5, 1000])),
        st.tuples(st.just("primvar"), st.sampled_from(["skel:jointIndices", "skel:jointWeights"]),
                  st.just("interpolation"), st.sampled_from(["constant", "uniform", "faceVarying", "varying", "bogus"])),
    )
    relationship_op = st.tuples(
        st.just("relationship"), st.sampled_from(["skeleton", "animation"]),
        st.sampled_from([None, "/Rig/Nope", MESH, SKELETON, ANIMATION, "/Rig"]),
    )
    metadata_op = st.one_of(
        st.tuples(st.just("metadata"), st.sampled_from(["timeCodesPerSecond", "framesPerSecond"]),
                  st.sampled_from([0.0, -24.0, 1e-9, 1e9, 1e300, math.inf, math.nan, 37.0])),
        st.tuples(st.just("metadata"), st.sampled_from(["startTimeCode", "endTimeCode"]),
                  st.sampled_from([-10.0, -1.0, 0.0, 1.5, 2.0, 3.0, 5.0, 50.0, math.nan, math.inf])),
    )
    xform_op = st.tuples(st.just("xform"), st.sampled_from([MESH, SKELETON, "/Rig"]),
                         st.sampled_from([0.0, math.nan, math.inf, 1e-30, 2.0]))
    return st.one_of(array_op, array_op, array_op, primvar_op, relationship_op, metadata_op, xform_op)


def _apply(stage, mutation) -> None:
    kind = mutation[0]
    if kind == "array":
        _apply_array_op(stage, *mutation[1:])
    elif kind == "primvar":
        _apply_primvar_op(stage, mutation[1], mutation[2], mutation[3])
    elif kind == "relationship":
        _apply_relationship_op(stage, mutation[1], mutation[2])
    elif kind == "metadata":
        _apply_metadata_op(stage, mutation[1], mutation[2])
    else:
        _apply_xform_op(stage, mutation[1], mutation[2])


def _mutated_case(files: list[str], folder: str, mutations) -> list[str]:
    """Copies of ``files`` in ``folder`` with ``mutations`` authored into the first (the root layer).
    Saved as it was (text): a mutation USD cannot write or read back is itself a case."""
    copies = _copy_case(files, folder)
    layer = Sdf.Layer.FindOrOpen(copies[0])
    stage = Usd.Stage.Open(layer)
    for mutation in mutations:
        # A mutation USD itself refuses to author (Tf.ErrorException, e.g. elementSize 0 through the
        # schema API) is skipped: the rest of the case still runs.
        with contextlib.suppress(Exception):
            _apply(stage, mutation)
    try:
        layer.Save()
    finally:
        del stage
    return copies


# -- command lines -----------------------------------------------------------------------------------

# usd-core 26.11 segfaults on a spec ending in ":" after a number ("1:", found here); warpdeform refuses
# those before USD parses them (warpdeform.usd.frames.frame_range), so they are fuzzed in-process too;
# tests/test_bad_input_usd.py::test_frames_ending_in_colon_in_a_process checks it in a real process.
FRAME_SPECS = ["1:3", "2", "1:3x0.5", "1:2x0.25", "0.5:2.5", "3:1", "-1:1", "a:b", "", "1:3x0", "1:3x-1", "1:3:",
               "1e400", "1:3x0.5x2", " 1:3", "1:", "-1:", " 2:"]
BIND_MODES = ["closest", "visibility", "envelope", "repair", "smooth", "smooth-mesh", "contract", "nope"]


def _option(name: str, values) -> st.SearchStrategy:
    return st.sampled_from(values).map(lambda v, name=name: [f"{name}={v}"])


def _flag(name: str) -> st.SearchStrategy:
    return st.just([name])


JOINT_OPTIONS = [
    _option("--smoothing", ["s2", "s1", "none", "s3"]),
    _option("--profile", ["linear", "smoothstep", "cubic"]),
    _flag("--no-twist-split"),
    _flag("--no-length-adjust"),
    _option("--crease-width", ["0", "0.25", "1", "-1", "nan", "inf", "1e9", "x"]),
    _flag("--concave-clamp"),
    _flag("--squash"),
    _option("--influence", ["j0/j1=0.5", "j1=2", "j0/j1=-1", "nope=1", "j1=abc", "=1", "j1"]),
]
COMMAND_OPTIONS = {
    "bake": [
        _option("--method", ["attach", "lbs", "dqs", "blend"]),
        _option("--frames", FRAME_SPECS),
        _option("--bind", BIND_MODES),
        _option("--device", ["cpu", "cuda:9"]),
        _flag("--json"),
        _flag("--quiet"),
        _flag("--force"),
        *JOINT_OPTIONS,
    ],
    "bind": [
        _option("--mode", BIND_MODES),
        _flag("--report"),
        _flag("--json"),
        _flag("--quiet"),
        _flag("--force"),
        _option("--device", ["cpu", "cuda:9"]),
    ],
    "compare": [
        _option("--methods", ["attach,lbs,dqs", "lbs", "attach,attach", ",", "", "lbs,blend", "dqs, lbs"]),
        _option("--frames", FRAME_SPECS),
        _option("--bind", BIND_MODES),
        _flag("--json"),
        *JOINT_OPTIONS,
    ],
}


@st.composite
def command_lines(draw, commands=("bake", "bind", "compare"), max_options=4):
    """``(command, [options...], output name or None)``; options from the command's own set."""
    command = draw(st.sampled_from(commands))
    chosen = draw(st.lists(st.sampled_from(range(len(COMMAND_OPTIONS[command]))), max_size=max_options, unique=True))
    options = []
    for index in chosen:
        options += draw(COMMAND_OPTIONS[command][index])
    output = None
    if command != "compare":
        output = draw(st.sampled_from(["out.usdc", "out.usda", "out.usd"] if command == "bake" else ["out.usda", "out.usdc"]))
    return command, options, output


# -- running and judging a case -------------------------------------------------------------------------


class CaseTimeout(Exception):
    pass


@contextlib.contextmanager
def _time_limit(seconds: int):
    def expire(signum, frame):
        raise CaseTimeout(f"case ran past {seconds} s: a hang")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _point_count(files: list[str]) -> int:
    stage = Usd.Stage.Open(files[-1])
    return len(UsdGeom.Mesh(stage.GetPrimAtPath(MESH)).GetPointsAttr().Get())


def _check_output(command: str, output: str, point_count: int, stdout: str) -> None:
    """A written layer opens, its points are finite with the input's count at every sample."""
    layer = Sdf.Layer.FindOrOpen(output)
    assert layer is not None, f"{output} does not open"
    stage = Usd.Stage.Open(layer)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(MESH))
    if command == "bake":
        attr = mesh.GetPointsAttr()
        times = attr.GetTimeSamples()
        assert times, "the bake wrote no points"
        for time in times:
            points = np.asarray(attr.Get(time))
            assert points.shape == (point_count, 3), (time, points.shape)
            assert np.isfinite(points).all(), f"non-finite baked points at time {time}"
        for time in UsdGeom.Mesh(mesh.GetPrim()).GetNormalsAttr().GetTimeSamples():
            assert np.isfinite(np.asarray(mesh.GetNormalsAttr().Get(time))).all(), f"non-finite normals at {time}"
    else:
        bone = mesh.GetPrim().GetAttribute("primvars:warpdeform:bone").Get()
        assert bone is not None and len(bone) == point_count
        offsets = np.asarray(mesh.GetPrim().GetAttribute("primvars:warpdeform:scale").Get())
        assert np.isfinite(offsets).all()
    del stage


def _run_case(capfd, files: list[str], command: str, options: list[str], output_name: str | None) -> int:
    """Run one case in-process in a fresh output folder and judge it; returns the exit status."""
    hashes = {path: file_hash(path) for path in files}
    point_count = None
    with contextlib.suppress(Exception):  # the mutated input may not even open: then it must be refused
        point_count = _point_count(files)
    with tempfile.TemporaryDirectory(prefix="fuzz-out-") as out_folder:
        argv = [command, files[0], *options]
        output = None
        if output_name is not None:
            output = os.path.join(out_folder, output_name)
            argv += ["-o", output]
        capfd.readouterr()
        with _time_limit(CASE_TIMEOUT_S):
            status = main(argv)
        captured = capfd.readouterr()
        listing = sorted(os.listdir(out_folder))
        context = f"argv={argv}\nstatus={status}\nstderr={captured.err!r}\nstdout={captured.out[-500:]!r}"
        assert status in (0, 2), context
        # Shown by --hypothesis-show-statistics: how the cases split between refusals and successes.
        event(f"{command}: exit {status}")
        if _LOG:
            with open(_LOG, "a", encoding="utf-8") as log:
                log.write(f"{status} {' '.join(argv[:1] + argv[2:])} :: {captured.err.strip()[:400]!r}\n")
        if status == 2:
            lines = captured.err.splitlines()
            assert len(lines) == 1, context
            assert lines[0].startswith("warpdeform: error: "), context
            assert captured.out == "", context
            assert listing == [], f"{context}\nleft: {listing}"
        else:
            assert "Traceback" not in captured.err, context
            if output is not None:
                assert listing == [output_name], f"{context}\nleft: {listing}"
                assert point_count is not None, context
                _check_output(command, output, point_count, captured.out)
            else:
                assert listing == [] and captured.out.strip(), context
    assert {path: file_hash(path) for path in files} == hashes, "an input file changed"
    return status


# -- the properties ----------------------------------------------------------------------------------


@_seeded
@_settings(300)
@given(
    base=st.sampled_from(["plain", "plain", "bound"]),
    mutations=st.data(),
    line=command_lines(max_options=2),
)
def test_mutated_stages(bases, capfd, base, mutations, line):
    """Verify 1-3 random mutations of a valid stage, run through a random command, either succeed with
    valid output or are refused with one line and nothing written."""
    arrays = ARRAYS + (BINDING_ARRAYS if base == "bound" else [])
    chosen = mutations.draw(st.lists(_mutation(arrays), min_size=1, max_size=3), label="mutations")
    if _LOG:
        with open(_LOG, "a", encoding="utf-8") as log:
            log.write(f"# {base}: {chosen}\n")
    with tempfile.TemporaryDirectory(prefix="fuzz-in-") as in_folder:
        files = _mutated_case(bases[base], in_folder, chosen)
        _run_case(capfd, files, *line)


CPU_THREADS = [None, None, "1", "2", " 3 ", "", "abc", "0", "-1", "1.5", "4097", "99999999999999999999"]


@contextlib.contextmanager
def _environment(name: str, value: str | None):
    saved = os.environ.get(name)
    if value is None:
        os.environ.pop(name, None)
    else:
        os.environ[name] = value
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = saved


@_seeded
@_settings(200)
@given(base=st.sampled_from(["plain", "bound"]), line=command_lines(max_options=5), threads=st.sampled_from(CPU_THREADS))
def test_command_lines(bases, capfd, base, line, threads):
    """Verify random option subsets and values (and WARPDEFORM_CPU_THREADS values) on a valid stage
    either succeed with valid output or are refused with one line and nothing written."""
    with tempfile.TemporaryDirectory(prefix="fuzz-in-") as in_folder, _environment("WARPDEFORM_CPU_THREADS", threads):
        files = _copy_case(bases[base], in_folder)
        _run_case(capfd, files, *line)


SUBPROCESS_CASES = {
    "jointIndices shortened": [("array", ARRAYS[3], "shorten", None, 3, 0.0, "int[]")],
    "rotations NaN at time 2": [("array", ARRAYS[10], "special", 2.0, 1, math.nan, "int[]")],
    "animation source missing": [("relationship", "animation", "/Rig/Nope")],
    "timeCodesPerSecond 0": [("metadata", "timeCodesPerSecond", 0.0)],
}


@pytest.mark.parametrize("case", list(SUBPROCESS_CASES))
def test_mutations_in_a_process(bases, tmp_path, case):
    """Verify a few mutations through a real process under a timeout: exit 2, one stderr line (nothing
    from the C++ library, no traceback), nothing written, input unchanged."""
    files = _mutated_case(bases["plain"], str(tmp_path), SUBPROCESS_CASES[case])
    hashes = {path: file_hash(path) for path in files}
    out = tmp_path / "out"
    out.mkdir()
    # cwd: not the checkout, whose warpdeform/ (without kernels/) would shadow the installed package.
    result = subprocess.run([sys.executable, "-m", "warpdeform", "bake", files[0], "-o", str(out / "x.usdc")],
                            capture_output=True, text=True, timeout=120, check=False, cwd=out)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("warpdeform: error: "), result.stderr
    assert result.stdout == "" and os.listdir(out) == []
    assert {path: file_hash(path) for path in files} == hashes
