"""Fixtures: Warp devices, shared assets, small rigs."""

from __future__ import annotations

import pytest
import warp as wp
from shared_assets import ASSET_NAMES, asset_path

from warpdeform.device import init_warp

init_warp()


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


@pytest.fixture(params=ASSET_NAMES)
def shared_asset(request) -> str:
    """Path of each shared asset (shared_assets.asset_path: skip if WARPDEFORM_ASSETS is unset, fail if
    it is set and the asset is missing)."""
    return asset_path(request.param)


@pytest.fixture
def example_usda() -> str:
    from warpdeform.cli import example_path

    return example_path()
