"""Regenerate the README's and docs/BINDING.md's pictures in ``docs/pictures/`` with the project's own commands.

Each picture is made by ``warpdeform.cli.main`` with exactly the argv that README.md (or docs/BINDING.md) writes under it
(run from the checkout's root, so the relative paths mean the same), plus ``--force`` so a rerun
replaces the committed picture. Images are PNG, about 1270 pixels wide; the script checks each stays
under ``MAX_BYTES`` so the repository stays small.

    WARPDEFORM_ASSETS=../shared/assets python bench/make_pictures.py [--only example_sheet,...]

CesiumMan comes from ``$WARPDEFORM_ASSETS`` (default ``../shared/assets``, as the README's test
command); its pictures are skipped, with a note, when the asset is missing. Offscreen rendering needs no
display (``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` is set unless already given).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PICTURES = "docs/pictures"
MAX_BYTES = 400_000
"""Largest committed picture (bytes)."""


def commands(assets: str) -> dict[str, list[str]]:
    """Picture name -> the argv README shows under it (relative to the checkout root)."""
    cesium = os.path.join(assets, "CesiumMan.usdz")
    return {
        "example_sheet": ["compare", "usd_examples/twisting_arm.usda", "--sheet", f"{PICTURES}/example_sheet.png"],
        "cesiumman_sheet": ["compare", cesium, "--sheet", f"{PICTURES}/cesiumman_sheet.png"],
        "viewer": ["view", cesium, "--strokes", f"{PICTURES}/viewer.strokes.json", "--screenshot",
                   f"{PICTURES}/viewer.png", "--color", "bone"],
        "cesiumman_binding": ["bind", cesium, "-o", "{tmp}/CesiumMan.binding.usda", "--report",
                              "--picture", f"{PICTURES}/cesiumman_binding.png"],
        # Frame 23: the animation's worst edge stretch without relaxation (bench/bench_seams.py).
        "cesiumman_strain": ["render", cesium, "-o", f"{PICTURES}/cesiumman_strain.png", "--frames", "23",
                             "--color", "metric:edge-strain", "--size", "960x720"],
        "cesiumman_strain_relaxed": ["render", cesium, "-o", f"{PICTURES}/cesiumman_strain_relaxed.png", "--frames",
                                     "23", "--color", "metric:edge-strain", "--size", "960x720", "--seam-relax"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", default=None, help="comma-separated picture names (default: all)")
    options = parser.parse_args(argv)
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    os.chdir(ROOT)
    os.makedirs(PICTURES, exist_ok=True)
    assets = os.environ.get("WARPDEFORM_ASSETS", "../shared/assets")
    from warpdeform.cli import main as cli_main

    chosen = commands(assets)
    if options.only:
        names = options.only.split(",")
        unknown = sorted(set(names) - set(chosen))
        if unknown:
            parser.error(f"unknown picture {unknown[0]!r} (choose from {', '.join(chosen)})")
        chosen = {name: chosen[name] for name in names}
    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        for name, readme_argv in chosen.items():
            if any("CesiumMan" in item for item in readme_argv) and not os.path.exists(os.path.join(assets, "CesiumMan.usdz")):
                print(f"{name}: skipped, {assets}/CesiumMan.usdz not found (set WARPDEFORM_ASSETS)")
                continue
            argv_run = [item.replace("{tmp}", tmp) for item in readme_argv] + ["--force"]
            print("warpdeform " + " ".join(readme_argv), flush=True)
            option = {"compare": "--sheet", "view": "--screenshot", "render": "-o"}.get(readme_argv[0], "--picture")
            status = cli_main(argv_run)
            path = readme_argv[readme_argv.index(option) + 1]
            if status != 0 or not os.path.exists(path):
                print(f"{name}: failed (exit {status})", file=sys.stderr)
                failed += 1
                continue
            size = os.path.getsize(path)
            print(f"{name}: {path} {size} bytes")
            if size > MAX_BYTES:
                print(f"{name}: {path} is over {MAX_BYTES} bytes", file=sys.stderr)
                failed += 1
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
