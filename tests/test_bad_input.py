"""Bad input: exit status 2, one line naming the file/prim/joint, nothing written, input untouched."""

import os

import numpy as np
import pytest
from meshes import write_chain_stage
from pxr import Usd, UsdGeom, UsdSkel, Vt
from usd_checks import file_hash, folder_listing

from warpdeform.cli import main


def _run(argv, capfd):
    status = main(argv)
    captured = capfd.readouterr()
    return status, captured.out, captured.err


def _assert_refused(tmp_path, argv, capfd, *needles, inputs=()):
    before = folder_listing(str(tmp_path))
    hashes = {p: file_hash(p) for p in inputs if os.path.isfile(p)}
    status, out, err = _run(argv, capfd)
    assert status == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("warpdeform: error: ")
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert folder_listing(str(tmp_path)) == before  # nothing written, no temporary file left
    for path, digest in hashes.items():
        assert file_hash(path) == digest
    return lines[0]


def test_missing_file(tmp_path, capfd):
    """Verify a missing INPUT is named."""
    path = str(tmp_path / "nope.usda")
    _assert_refused(tmp_path, ["bake", path], capfd, path, "no such file")


@pytest.mark.parametrize(("name", "content"), [("notes.txt", "hello"), ("broken.usda", "#usda 1.0\nthis is {{ not usd")])
def test_not_a_usd_file(tmp_path, capfd, name, content):
    """Verify a file USD cannot read is named."""
    path = tmp_path / name
    path.write_text(content)
    _assert_refused(tmp_path, ["bake", str(path)], capfd, str(path), "not a USD file", inputs=[str(path)])


def test_no_skel_root(tmp_path, capfd):
    """Verify a stage without a SkelRoot is refused, naming the file."""
    path = str(tmp_path / "plain.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.Mesh.Define(stage, "/World/Mesh").CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    stage.GetRootLayer().Save()
    _assert_refused(tmp_path, ["bake", path], capfd, path, "no SkelRoot", inputs=[path])


def test_no_skinned_mesh(tmp_path, capfd):
    """Verify a SkelRoot whose mesh has no skeleton binding is refused, naming the SkelRoot."""
    path = write_chain_stage(tmp_path / "unbound.usda")
    stage = Usd.Stage.Open(path)
    UsdSkel.BindingAPI(stage.GetPrimAtPath("/Rig/Tube")).GetSkeletonRel().ClearTargets(True)
    stage.GetPrimAtPath("/Rig/Tube").RemoveAPI(UsdSkel.BindingAPI)
    stage.GetRootLayer().Save()
    _assert_refused(tmp_path, ["bake", path], capfd, path, "no skinned mesh", "/Rig", inputs=[path])


def test_joint_index_exceeds_skeleton(tmp_path, capfd):
    """Verify a joint index past the skeleton's joints names the mesh, the index and the skeleton."""
    path = write_chain_stage(tmp_path / "badindex.usda")
    stage = Usd.Stage.Open(path)
    primvar = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Rig/Tube")).GetJointIndicesPrimvar()
    indices = np.array(primvar.Get())
    indices[41] = 7
    primvar.Set(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
    stage.GetRootLayer().Save()
    line = _assert_refused(tmp_path, ["bake", path], capfd, "mesh /Rig/Tube", "joint index 7", "point 20",
                           "/Rig/Skeleton has 3 joints", inputs=[path])
    assert path in line


@pytest.mark.parametrize(("value", "attribute"), [(np.nan, "rotations"), (np.inf, "translations")])
def test_non_finite_animation(tmp_path, capfd, value, attribute):
    """Verify NaN or inf in the animation names the animation, the joint and the time."""
    times = (1.0, 2.0, 3.0)
    rotations = np.zeros((3, 3, 4))
    rotations[..., 3] = 1.0
    translations = np.tile(np.array([[0.0, 0, 0], [2, 0, 0], [2, 0, 0]]), (3, 1, 1))
    if attribute == "rotations":
        rotations[1, 1] = value
    else:
        translations[1, 1, 0] = value
    path = write_chain_stage(tmp_path / "nan.usda", times=times, rotations=rotations, translations=translations)
    _assert_refused(tmp_path, ["bake", path], capfd, "animation /Rig/Skeleton/Animation", "joint 'j0/j1'",
                    "at time 2", "non-finite", inputs=[path])


def test_zero_length_bones(tmp_path, capfd):
    """Verify a bind pose whose bones all have zero length is refused for attach, naming a joint."""
    path = write_chain_stage(tmp_path / "zero.usda", joint_x=(1.0, 1.0, 1.0))
    _assert_refused(tmp_path, ["bake", path], capfd, "skeleton /Rig/Skeleton", "every bone has zero length",
                    "'j0/j1'", inputs=[path])


def test_output_equal_to_input(tmp_path, capfd):
    """Verify -o INPUT is refused before anything is read or written."""
    path = write_chain_stage(tmp_path / "same.usda")
    _assert_refused(tmp_path, ["bake", path, "-o", path, "--force"], capfd, path, "is the input file", inputs=[path])


def test_output_exists_without_force(tmp_path, capfd):
    """Verify an existing OUTPUT is kept and named."""
    path = write_chain_stage(tmp_path / "in.usda")
    output = tmp_path / "out.usdc"
    output.write_bytes(b"keep me")
    _assert_refused(tmp_path, ["bake", path, "-o", str(output)], capfd, str(output), "already exists", "--force",
                    inputs=[path, str(output)])
    assert output.read_bytes() == b"keep me"


def test_unwritable_output_folder(tmp_path, capfd):
    """Verify a folder the output cannot be written to is named and nothing is left behind."""
    path = write_chain_stage(tmp_path / "in.usda")
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o555)
        try:
            _assert_refused(tmp_path, ["bake", path, "-o", str(locked / "out.usdc")], capfd, str(locked), "not writable",
                            inputs=[path])
            assert os.listdir(locked) == []
        finally:
            locked.chmod(0o755)
    else:  # root ignores permission bits; /proc refuses new files even to root
        if not os.path.isdir("/proc/self"):
            pytest.skip("running as root without /proc: no unwritable folder to test with")
        _assert_refused(tmp_path, ["bake", path, "-o", "/proc/warpdeform-out.usdc"], capfd, "/proc", "cannot write",
                        inputs=[path])


def test_missing_output_folder(tmp_path, capfd):
    """Verify an output folder that does not exist is named."""
    path = write_chain_stage(tmp_path / "in.usda")
    folder = tmp_path / "no" / "such"
    _assert_refused(tmp_path, ["bake", path, "-o", str(folder / "out.usdc")], capfd, str(folder), "does not exist",
                    inputs=[path])


@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        (["-o", "OUT.usdz"], ["OUT.usdz", "must end in"]),
        (["--frames", "a:b"], ["--frames 'a:b'"]),
        (["--device", "cuda:7"], ["device 'cuda:7' is not available"]),
        (["--method", "blend"], ["--method", "invalid choice: 'blend'"]),
    ],
)
def test_bad_options(tmp_path, capfd, extra, needles):
    """Verify bad options are one-line errors with status 2."""
    path = write_chain_stage(tmp_path / "in.usda")
    argv = ["bake", path, *extra]
    if extra[0] == "-o":
        argv[-1] = str(tmp_path / extra[1])
    _assert_refused(tmp_path, argv, capfd, *needles, inputs=[path])
