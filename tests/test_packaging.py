"""Packaging: kernels install as warpdeform.kernels only, the package list is complete, the example ships."""

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

import warpdeform

ROOT = Path(__file__).resolve().parent.parent


def test_kernels_import_under_the_package_name_only(tmp_path):
    """Verify warpdeform.kernels imports and a bare `kernels` does not (run away from the checkout root)."""
    code = (
        "import importlib, warpdeform.kernels.deform.attach\n"
        "try:\n    importlib.import_module('kernels')\nexcept ModuleNotFoundError:\n    print('bare-kernels-absent')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, check=False,
                            env=dict(os.environ, PYTHONSAFEPATH="1"))
    assert result.returncode == 0, result.stderr
    assert "bare-kernels-absent" in result.stdout


def test_package_list_is_complete():
    """Verify every package folder under warpdeform/, kernels/ and usd_examples/ is listed in pyproject.toml."""
    tomllib = pytest.importorskip("tomllib")
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(config["tool"]["setuptools"]["packages"])
    mapping = {"warpdeform": "warpdeform", **config["tool"]["setuptools"]["package-dir"]}
    found = set()
    for package, folder in mapping.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            relative = init.parent.relative_to(ROOT / folder).parts
            found.add(".".join((package, *relative)))
    assert found == listed


def test_installed_package_ships_kernels_and_example():
    """Verify the installed package holds its kernels and the example asset."""
    installed = Path(warpdeform.__file__).parent
    for module in ("binding.projection", "deform.geometry", "math", "deform.attach"):
        assert importlib.import_module(f"warpdeform.kernels.{module}")
    from warpdeform.cli import example_path

    assert Path(example_path()).is_file()
    assert installed.exists()


def test_kernels_folder_holds_only_warp_code():
    """Verify kernels/ imports only warp, numpy, functools (kernel factories) and its own modules, and opens no files."""
    import ast

    for path in (ROOT / "kernels").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                assert node.level == 0, f"{path.name}: relative import"
                names = [node.module]
            else:
                if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                    assert node.func.id != "open", f"{path.name}: file I/O"
                continue
            for name in names:
                assert name in ("warp", "numpy", "functools") or name.startswith("warpdeform.kernels."), (path.name, name)


def test_ci_runs_the_readme_test_command():
    """Verify .ci/run runs exactly the README's test command."""
    readme = (ROOT / "README.md").read_text()
    section = readme.split("Run the tests", 1)[1]
    command = section.split("```", 2)[1].strip()
    assert "pytest" in command
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert command in ci
