"""Packaging: kernels install as warpdeform.kernels only, the package list is complete, the example ships."""

import ast
import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest
import warp as wp
from pxr import Usd, UsdGeom, UsdSkel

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


KERNELS = {
    # Kernels of every stage, by name: the installed package must define each in one of its modules,
    # whichever file of its stage holds it (a source file that lost one fails too).
    "binding": {"project_closest_bone_kernel", "smooth_attachments_kernel"},
    "deform": {"compute_extent_part_kernel", "compute_face_normal_kernel", "gather_normal_kernel",
               "expand_normal_kernel", "skin_dqs_kernel", "skin_lbs_kernel"},
    "rig": {"pose_bone_ends_kernel", "pose_dual_quaternion_kernel", "pose_joint_rotations_kernel"},
    "rigs": {"evaluate_capsule_union_kernel"},
    "sketch": {"render_gbuffer_kernel", "query_surface_kernel", "sample_gbuffer_kernel", "find_silhouette_kernel"},
    "pictures": {"measure_edge_strain_kernel", "measure_fan_volume_change_kernel", "measure_point_distance_kernel",
                 "measure_skeleton_bulge_kernel"},
}


def _module_kernels(path: Path) -> set[str]:
    """Names of the module-scope functions a kernels/ source file decorates with @wp.kernel."""
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.FunctionDef):
            for decorator in node.decorator_list:
                target = decorator.func if isinstance(decorator, ast.Call) else decorator
                if ast.unparse(target) == "wp.kernel":
                    names.add(node.name)
    return names


def test_installed_package_ships_kernels_and_example():
    """Verify the installed warpdeform.kernels holds every kernels/ source file, byte for byte, each
    defining its Warp kernels, and the installed example opens as a USD stage with a skinned SkelRoot."""
    sources = sorted(p for p in (ROOT / "kernels").rglob("*.py") if p.name != "__init__.py")
    found = {stage: set() for stage in KERNELS}
    for path in sources:
        name = ".".join(path.relative_to(ROOT / "kernels").with_suffix("").parts)
        module = importlib.import_module(f"warpdeform.kernels.{name}")
        assert Path(module.__file__).read_bytes() == path.read_bytes(), f"installed {module.__file__} differs from {path}"
        for kernel in _module_kernels(path):
            assert isinstance(getattr(module, kernel, None), wp.Kernel), f"warpdeform.kernels.{name}.{kernel}"
        stage = name.split(".")[0]
        found.setdefault(stage, set()).update(k for k, v in vars(module).items() if isinstance(v, wp.Kernel))
    for stage, kernels in KERNELS.items():
        assert kernels <= found[stage], (stage, kernels - found[stage])

    from warpdeform.cli import example_path
    from warpdeform.rigs import EXAMPLES

    installed = Path(example_path())
    assert installed.parent == Path(importlib.import_module("warpdeform.usd_examples").__file__).parent
    assert sorted(p.name for p in installed.parent.glob("*.usda")) == sorted(EXAMPLES)
    stage = Usd.Stage.Open(str(installed))
    roots = [prim for prim in stage.Traverse() if prim.IsA(UsdSkel.Root)]
    assert [str(prim.GetPath()) for prim in roots] == ["/TwistingArm"]
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(roots[0]), Usd.PrimDefaultPredicate)
    bindings = cache.ComputeSkelBindings(UsdSkel.Root(roots[0]), Usd.PrimDefaultPredicate)
    targets = [query.GetPrim() for binding in bindings for query in binding.GetSkinningTargets()]
    assert targets and all(prim.IsA(UsdGeom.Mesh) for prim in targets)


def test_kernels_folder_holds_only_warp_code():
    """Verify kernels/ imports only warp, numpy, functools (kernel factories) and its own modules, and opens no files."""
    paths = sorted((ROOT / "kernels").rglob("*.py"))
    assert paths
    for path in paths:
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


def test_import_does_not_load_scipy(tmp_path):
    """Verify `import warpdeform` (and the CLI's modules) leave SciPy unloaded: it costs ~0.2 s of every
    command's start, so modules import it inside the functions that need it."""
    code = "import sys, warpdeform, warpdeform.cli, warpdeform.jobs\nprint('scipy' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, check=False,
                            env=dict(os.environ, PYTHONSAFEPATH="1"))
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def test_import_does_not_load_pyvista(tmp_path):
    """Verify `import warpdeform` (the facade's `render` included) and the CLI's modules leave pyvista and
    VTK unloaded: they cost ~0.3 s and an OpenGL probe, so warpdeform.pictures imports them on the first
    picture."""
    code = ("import sys, warpdeform, warpdeform.cli, warpdeform.jobs, warpdeform.jobs.render\n"
            "print(sorted(m for m in ('pyvista', 'vtk', 'vtkmodules', 'imageio') if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, check=False,
                            env=dict(os.environ, PYTHONSAFEPATH="1"))
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"
