"""Fixtures: Warp devices, shared assets, small rigs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import warp as wp

from warpdeform.device import init_warp

init_warp()

ASSET_NAMES = ("CesiumMan.usdz", "RiggedFigure.usdz", "RiggedSimple.usdz")


def pytest_addoption(parser):
    parser.addoption("--device", action="append", default=None, help="Warp device(s) to test (default: cpu, plus cuda:0 if present)")


def _devices(config) -> list[str]:
    chosen = config.getoption("--device")
    if chosen:
        return chosen
    devices = ["cpu"]
    if wp.is_cuda_available():
        devices.append("cuda:0")
    return devices


def pytest_generate_tests(metafunc):
    if "device" in metafunc.fixturenames:
        metafunc.parametrize("device", _devices(metafunc.config))


def pytest_collection_modifyitems(config, items):
    skip_cuda = pytest.mark.skip(reason="needs a CUDA device")
    for item in items:
        if "cuda" in item.keywords and not wp.is_cuda_available():
            item.add_marker(skip_cuda)


def asset_path(name: str) -> str:
    """Path of a shared third-party asset, or skip the test saying why."""
    folder = os.environ.get("WARPDEFORM_ASSETS")
    if not folder:
        pytest.skip("WARPDEFORM_ASSETS is not set (CI sets it to ../shared/assets)")
    path = Path(folder) / name
    if not path.is_file():
        pytest.skip(f"{path} is missing")
    return str(path)


@pytest.fixture(params=ASSET_NAMES)
def shared_asset(request) -> str:
    return asset_path(request.param)


@pytest.fixture
def example_usda() -> str:
    from warpdeform.cli import example_path

    return example_path()
