"""Blender (bpy 5) as a real client: a baked layer plays its motion exactly once (no double skinning).

Needs a Python with bpy (PEERS.md, Blender section: bpy 5.0.1 wants CPython 3.11 and numpy < 2, so it
lives in its own virtual environment). Point WARPDEFORM_BLENDER_PYTHON at that interpreter; the test
skips, saying so, when it is unset.
"""

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdGeom
from tolerances import BLENDER_NORMAL_ATOL, EXACT
from usd_checks import world_points

from warpdeform import bake
from warpdeform.cli import example_path

FRAMES = (1, 13, 25, 37)


def _similarity_rms(source: np.ndarray, target: np.ndarray) -> float:
    """RMS distance after the best similarity transform source -> target (Umeyama)."""
    mu_s, mu_t = source.mean(0), target.mean(0)
    s, t = source - mu_s, target - mu_t
    u, d, vt = np.linalg.svd(t.T @ s / len(s))
    sign = np.eye(3)
    sign[2, 2] = np.sign(np.linalg.det(u @ vt))
    rotation = u @ sign @ vt
    scale = np.trace(np.diag(d) @ sign) / (s**2).sum(1).mean()
    fitted = scale * s @ rotation.T + mu_t
    return float(np.sqrt(((fitted - target) ** 2).sum(1).mean()))


@pytest.mark.slow
@pytest.mark.parametrize(("method", "clip_frames"), [("attach", None), ("lbs", None), ("attach", 12)])
def test_blender_plays_the_bake_once(tmp_path, method, clip_frames):
    """Verify Blender builds only a mesh cache (no armature modifier) and plays usd-core's points and
    normals (the arm's faceVarying normals written indexed, the bracelet's per vertex), from one layer
    and from value clips of 12 samples (frames 1, 13, 25 and 37 each in another clip)."""
    blender_python = os.environ.get("WARPDEFORM_BLENDER_PYTHON")
    if not blender_python:
        pytest.skip("WARPDEFORM_BLENDER_PYTHON is not set (a Python with bpy 5 installed)")
    output = str(tmp_path / "arm.baked.usdc")
    report = bake(example_path(), output, method=method, clip_frames=clip_frames)
    assert report.clip_count == (0 if clip_frames is None else 5)
    dump = tmp_path / "blender.npz"
    script = Path(__file__).with_name("blender_import.py")
    subprocess.run([blender_python, str(script), output, str(dump), *map(str, FRAMES)], check=True,
                   capture_output=True, timeout=300)
    data = np.load(dump)
    stage = Usd.Stage.Open(output)
    for name, mesh_path in (("Arm", "/TwistingArm/Arm"), ("Bracelet", "/TwistingArm/Bracelet")):
        modifiers = list(data[f"{name}:modifiers"])
        assert "ARMATURE" not in modifiers and "MESH_SEQUENCE_CACHE" in modifiers, modifiers
        size = None
        for frame in FRAMES:
            expected = world_points(stage, mesh_path, float(frame))
            size = size or np.linalg.norm(expected.max(0) - expected.min(0))
            assert _similarity_rms(data[f"{name}:{frame}"], expected) <= 1e-4 * size, (name, frame)
            mesh = UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path))
            primvar = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar("normals")
            if primvar.HasAuthoredValue():
                assert primvar.GetInterpolation() == "faceVarying" and primvar.IsIndexed()
                corner = np.array(primvar.ComputeFlattened(float(frame)))
            else:
                assert mesh.GetNormalsInterpolation() == "vertex"
                corner = np.array(mesh.GetNormalsAttr().Get(float(frame)))[np.array(mesh.GetFaceVertexIndicesAttr().Get())]
            np.testing.assert_allclose(data[f"{name}:{frame}:normals"], corner, rtol=EXACT, atol=BLENDER_NORMAL_ATOL,
                                       err_msg=f"{name} {frame}")
