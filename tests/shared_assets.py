"""The third-party UsdSkel characters beside the project (../shared/assets), found through
WARPDEFORM_ASSETS: skipped, saying why, when the variable is unset; a failure when it is set and an
expected asset is missing or renamed (a run that was asked to use the assets must not quietly skip them)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ASSET_VARIABLE = "WARPDEFORM_ASSETS"
ASSET_NAMES = ("CesiumMan.usdz", "RiggedFigure.usdz", "RiggedSimple.usdz")


def asset_folder() -> Path:
    """The folder WARPDEFORM_ASSETS names: skip when it is unset, fail when it is not a folder."""
    folder = os.environ.get(ASSET_VARIABLE)
    if not folder:
        pytest.skip(f"{ASSET_VARIABLE} is not set (CI sets it to ../shared/assets)")
    path = Path(folder)
    if not path.is_dir():
        pytest.fail(f"{ASSET_VARIABLE}={folder} is not a folder", pytrace=False)
    return path


def asset_path(name: str) -> str:
    """Path of the shared asset ``name``: skip when WARPDEFORM_ASSETS is unset, fail when it is set and
    the file is missing (listing what the folder holds, so a renamed asset is plain to see)."""
    if name not in ASSET_NAMES:
        raise ValueError(f"{name!r} is not one of the shared assets {ASSET_NAMES}")
    folder = asset_folder()
    path = folder / name
    if not path.is_file():
        present = sorted(p.name for p in folder.iterdir())
        pytest.fail(f"{path} is missing ({ASSET_VARIABLE} is set; the folder holds {present})", pytrace=False)
    return str(path)
