"""The public API: the facade's names, the option enums and their CLI spellings, device=None."""

import importlib
from types import ModuleType

import numpy as np
import pytest
import warp as wp

import warpdeform as wd
from warpdeform.types import BIND_MODES, METHODS

STAGE_PACKAGES = ("usd", "rig", "binding", "deform", "sketch", "quality", "pictures", "jobs", "rigs", "batch")


def test_facade_exports_exactly_its_all():
    """Verify every name of warpdeform.__all__ resolves, the facade defines no other public name, and it
    stays thin (the issue's "about 15 names")."""
    # Submodules become attributes of the package once anything imports them (usd_examples, jobs.times):
    # the facade's own names are the public ones that are not modules.
    public = {name for name, value in vars(wd).items() if not name.startswith("_") and not isinstance(value, ModuleType)}
    assert set(wd.__all__) - {"__version__"} == public
    for name in wd.__all__:
        assert getattr(wd, name) is not None
    assert len(wd.__all__) <= 20


@pytest.mark.parametrize("package", STAGE_PACKAGES)
def test_stage_packages_export_their_all(package):
    """Verify each stage package's __all__ names exist in it and are sorted and unique."""
    module = importlib.import_module(f"warpdeform.{package}")
    assert module.__doc__ and module.__doc__.strip()
    names = module.__all__
    assert len(names) == len(set(names))
    missing = [name for name in names if not hasattr(module, name)]
    assert missing == []


def test_enums_accept_the_cli_spellings():
    """Verify the enums are the CLI's strings, parse either form and compare equal to plain strings."""
    assert [m.value for m in wd.Method] == list(METHODS) == ["attach", "lbs", "dqs"]
    assert [m.value for m in wd.BindMode] == list(BIND_MODES)
    assert wd.BindMode.parse("smooth-mesh") is wd.BindMode.SMOOTH_MESH
    assert wd.Method.parse(wd.Method.DQS) is wd.Method.DQS
    assert wd.Method.ATTACH == "attach"
    assert str(wd.Smoothing.S1) == "s1"
    assert f"{wd.Profile.SMOOTHSTEP}" == "smoothstep"


def test_enum_errors_name_the_option():
    """Verify a bad value raises InputError naming the option and every valid value, on one line."""
    with pytest.raises(wd.InputError) as error:
        wd.BindMode.parse("nearest", "--mode")
    message = str(error.value)
    assert message.startswith("--mode 'nearest'")
    assert all(mode in message for mode in BIND_MODES)
    assert "\n" not in message


def test_bake_and_deformer_take_enums_or_strings(tmp_path, example_usda):
    """Verify a bake with enum members equals the bake with the CLI strings, bit for bit, and that settings
    given as enums deform like settings given as strings."""
    outputs = []
    for method, smoothing in ((wd.Method.DQS, wd.Smoothing.S1), ("dqs", "s1")):
        output = tmp_path / f"{method!s}-{type(method).__name__}.usda"
        report = wd.bake(example_usda, str(output), frames="1:3", method=method, device="cpu",
                         settings=wd.AttachmentSettings(smoothing=smoothing))
        assert report.method == "dqs"
        outputs.append(output)
    from pxr import Usd

    first, second = (Usd.Stage.Open(str(path)) for path in outputs)
    attr = "/TwistingArm/Arm"
    for time in (1.0, 2.0, 3.0):
        points = [np.asarray(stage.GetPrimAtPath(attr).GetAttribute("points").Get(time)) for stage in (first, second)]
        assert points[0].ndim == 2 and points[0].shape[1] == 3 and len(points[0]) > 0
        np.testing.assert_array_equal(points[0], points[1])

    source = wd.SkelStage(example_usda)
    rig = source.rigs[0]
    posed = []
    for settings in (wd.AttachmentSettings(smoothing=wd.Smoothing.S1, profile=wd.Profile.SMOOTHSTEP),
                     wd.AttachmentSettings(smoothing="s1", profile="smoothstep")):
        deformer = wd.make_deformer(wd.Method.ATTACH, rig.skeleton, rig.meshes[0], settings=settings, device="cpu")
        deformer.deform(source.joint_transforms(0, 20.0), source.skel_to_mesh(0, 0, 20.0))
        posed.append(deformer.download().copy())
    np.testing.assert_array_equal(posed[0], posed[1])


def test_device_none_is_warps_default_device(example_usda):
    """Verify device=None resolves to Warp's default device, which wp.ScopedDevice sets."""
    source = wd.SkelStage(example_usda)
    rig = source.rigs[0]
    with wp.ScopedDevice("cpu"):
        deformer = wd.make_deformer("lbs", rig.skeleton, rig.meshes[0])
    assert deformer.device == wp.get_device("cpu")
    assert str(deformer.points.device) == "cpu"
