"""Time ranges exact: the stage's ends and every key baked as authored, frames stepped as UsdSkel.BakeSkinning
steps them (timeCodesPerSecond / framesPerSecond), runaway ranges refused before any work."""

import numpy as np
import pytest
from meshes import write_chain_stage
from pxr import Sdf, Usd, UsdGeom, UsdSkel
from tolerances import EXACT, USDSKEL_PARITY_RELATIVE
from usd_checks import folder_listing, world_points

from warpdeform.cli import main
from warpdeform.errors import InputError
from warpdeform.jobs import bake
from warpdeform.jobs.times import END_TOLERANCE

TUBE = "/Rig/Tube"


def _chain(path, keys, *, start=None, end=None, tcps=None, fps=None) -> str:
    """The chain stage with animation keys at ``keys`` and the given time metadata."""
    write_chain_stage(path, times=keys)
    stage = Usd.Stage.Open(str(path))
    if start is not None:
        stage.SetStartTimeCode(start)
    if end is not None:
        stage.SetEndTimeCode(end)
    if tcps is not None:
        stage.SetTimeCodesPerSecond(tcps)
    if fps is not None:
        stage.SetFramesPerSecond(fps)
    stage.GetRootLayer().Save()
    return str(path)


def _baked_times(path) -> list[float]:
    stage = Usd.Stage.Open(str(path))  # held: a prim does not keep its stage alive
    return list(UsdGeom.Mesh(stage.GetPrimAtPath(TUBE)).GetPointsAttr().GetTimeSamples())


def _bake_skinning_stage(source: str, folder) -> Usd.Stage:
    """UsdSkel.BakeSkinning of ``source`` into a layer over it (the reference stepping), in memory."""
    layer = Sdf.Layer.CreateNew(str(folder / "theirs.usda"))
    layer.subLayerPaths.append(source)
    # The same time metadata as the source: a sublayer of other timeCodesPerSecond would be rescaled, and
    # BakeSkinning reads the range and rates from the root layer.
    source_layer = Sdf.Layer.FindOrOpen(source)
    layer.timeCodesPerSecond, layer.framesPerSecond = source_layer.timeCodesPerSecond, source_layer.framesPerSecond
    layer.startTimeCode, layer.endTimeCode = source_layer.startTimeCode, source_layer.endTimeCode
    stage = Usd.Stage.Open(layer)
    assert UsdSkel.BakeSkinning(stage.Traverse())
    return stage


def test_end_time_code_between_frames_is_baked_exactly(tmp_path):
    """Verify an endTimeCode between frames (12.56, the last key) is baked at exactly 12.56, with the
    held value UsdSkel gives there (the 1290.56 asset of issue 10, shortened)."""
    source = _chain(tmp_path / "in.usda", (1.0, 2.0, 3.0, 12.56), end=12.56)
    output = tmp_path / "out.usdc"
    report = bake(source, str(output), method="lbs")
    times = _baked_times(output)
    assert times[-1] == 12.56 and report.frame_range == (1.0, 12.56)
    assert times == [float(t) for t in range(1, 13)] + [12.56]
    theirs = _bake_skinning_stage(source, tmp_path)
    rest = world_points(Usd.Stage.Open(source), TUBE, 1.0)
    diagonal = np.linalg.norm(rest.max(0) - rest.min(0))
    mine = Usd.Stage.Open(str(output))
    np.testing.assert_allclose(world_points(mine, TUBE, 12.56), world_points(theirs, TUBE, 12.56),
                               rtol=EXACT, atol=USDSKEL_PARITY_RELATIVE * diagonal)


def test_end_within_tolerance_of_a_frame_does_not_run_past_it(tmp_path):
    """Verify an endTimeCode of 23.99999999994 (the 3023.99999999994 asset, shortened) ends the bake
    there: no sample at 24, none past the end, and no near-duplicate pair."""
    end = 23.99999999994
    source = _chain(tmp_path / "in.usda", (1.0, 2.0, 24.0), end=end)
    times = _baked_times(bake(source, str(tmp_path / "out.usdc")).output)
    assert times[-1] == end and max(times) <= end
    assert len(times) == 24 and np.min(np.diff(times)) > END_TOLERANCE


def test_frames_spec_end_within_tolerance_is_the_end(tmp_path):
    """Verify --frames 1:2.9999999999 ends at 2.9999999999 (its last frame, within 1e-6 of it), not at 3
    and not at 2."""
    source = _chain(tmp_path / "in.usda", (1.0, 2.0, 3.0))
    times = _baked_times(bake(source, str(tmp_path / "out.usdc"), frames="1:2.9999999999").output)
    assert times == [1.0, 2.0, 2.9999999999]


@pytest.mark.parametrize(("tcps", "fps"), [(37.0, 24.0), (24.0, 37.0), (48.0, 24.0)])
def test_frames_step_as_bake_skinning_when_time_codes_per_second_differ(tmp_path, tcps, fps):
    """Verify that with timeCodesPerSecond != framesPerSecond the default range is stepped one frame
    (tcps / fps time codes) apart, the very time codes UsdSkel.BakeSkinning bakes, with matching points."""
    source = _chain(tmp_path / "in.usda", (1.0, 10.0), tcps=tcps, fps=fps)
    output = tmp_path / "out.usdc"
    bake(source, str(output), method="lbs")
    ours = _baked_times(output)
    theirs_stage = _bake_skinning_stage(source, tmp_path)
    theirs = list(UsdGeom.Mesh(theirs_stage.GetPrimAtPath(TUBE)).GetPointsAttr().GetTimeSamples())
    assert ours == theirs  # bit for bit: start + step * i, as bakeSkinning.cpp forms them
    step = tcps / fps
    assert ours[:2] == [1.0, 1.0 + step]
    rest = world_points(Usd.Stage.Open(source), TUBE, 1.0)
    diagonal = np.linalg.norm(rest.max(0) - rest.min(0))
    mine = Usd.Stage.Open(str(output))
    for time in ours:
        np.testing.assert_allclose(world_points(mine, TUBE, time), world_points(theirs_stage, TUBE, time),
                                   rtol=EXACT, atol=USDSKEL_PARITY_RELATIVE * diagonal)


def test_every_key_inside_the_range_is_baked_exactly(tmp_path):
    """Verify keys between frames (1.25, 2.6) and one within the tolerance of a frame (3.0000001) are
    each baked at their own time, the frame next to the near key giving way to it; keys outside --frames
    are not baked."""
    source = _chain(tmp_path / "in.usda", (1.0, 1.25, 2.6, 3.0000001, 4.0, 9.0), end=9.0)
    times = _baked_times(bake(source, str(tmp_path / "out.usdc"), frames="1:5").output)
    assert times == [1.0, 1.25, 2.0, 2.6, 3.0000001, 4.0, 5.0]


def test_reversed_frames_bake_the_same_time_codes(tmp_path):
    """Verify --frames 5:1 (usdrecord's reversed range) bakes the time codes of 1:5; a reversed stage
    range is refused, naming the file and both ends."""
    source = _chain(tmp_path / "in.usda", (1.0, 2.0, 3.0))
    forward = _baked_times(bake(source, str(tmp_path / "forward.usdc"), frames="1:5").output)
    backward = _baked_times(bake(source, str(tmp_path / "backward.usdc"), frames="5:1").output)
    assert forward == backward == [1.0, 2.0, 3.0, 4.0, 5.0]
    reversed_stage = _chain(tmp_path / "reversed.usda", (1.0, 2.0, 3.0), start=10.0, end=2.0)
    # (The stage reader may refuse it first, in its own words; either way one InputError naming both.)
    with pytest.raises(InputError, match=r"reversed\.usda: .*(startTimeCode 10.*endTimeCode 2|endTimeCode 2.*startTimeCode 10)"):
        bake(reversed_stage, str(tmp_path / "never.usdc"))


def test_stage_end_of_1e7_is_refused_by_the_sample_limit(tmp_path, capfd):
    """Verify an endTimeCode of 1e7 with the default range is refused at once by --max-samples' default,
    the estimate in the one line, nothing written; raising the limit is what lets a long bake through."""
    source = _chain(tmp_path / "in.usda", (1.0, 2.0, 3.0), end=1e7)
    before = folder_listing(str(tmp_path))
    assert main(["bake", source, "-o", str(tmp_path / "out.usdc")]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "in.usda: the stage's range" in err[0], err
    assert "10000000 time samples x 544 points" in err[0] and "GB of output" in err[0]
    assert "--max-samples 100000" in err[0]
    assert folder_listing(str(tmp_path)) == before
    short = _chain(tmp_path / "short.usda", (1.0, 2.0, 3.0), end=30.0)
    assert main(["bake", short, "-o", str(tmp_path / "a.usdc"), "--max-samples", "10", "--quiet"]) == 2
    assert "--max-samples 10;" in capfd.readouterr().err
    assert main(["bake", short, "-o", str(tmp_path / "a.usdc"), "--max-samples", "40", "--quiet"]) == 0


@pytest.mark.parametrize(("spec", "needle"), [
    ("1:1000000", "1000000 time samples"),
    ("1:10x0.000001", "step 1e-06 is below the 0.001 time-code minimum"),
    ("1:10x0.0009", "step 0.0009 is below"),
])
def test_runaway_frame_specs_are_refused(tmp_path, capfd, spec, needle):
    """Verify a million frames or a sub-1e-3 step is refused at once with one line naming --frames."""
    source = _chain(tmp_path / "in.usda", (1.0, 2.0, 3.0))
    before = folder_listing(str(tmp_path))
    assert main(["bake", source, "-o", str(tmp_path / "out.usdc"), "--frames", spec]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--frames '{spec}'" in err[0] and needle in err[0], err
    assert folder_listing(str(tmp_path)) == before


def test_frame_step_of_a_stage_below_the_minimum_is_refused(tmp_path):
    """Verify a stage whose frame is under 1e-3 time codes (framesPerSecond 1e6, timeCodesPerSecond 1)
    is refused, naming the file and both rates."""
    source = _chain(tmp_path / "in.usda", (1.0, 2.0), tcps=1.0, fps=1e6)
    with pytest.raises(InputError, match=r"in\.usda: one frame is 1e-06 time codes \(timeCodesPerSecond 1 / "
                                         r"framesPerSecond 1e\+06\)"):
        bake(source, str(tmp_path / "out.usdc"))
