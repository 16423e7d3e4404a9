"""warpdeform: attachment-based character deformation (Toothman & Neff, SCA 2017) on NVIDIA Warp.

Typical use::

    import warpdeform as wd

    wd.bind_layer("hero.usd", "hero.binding.usda")       # optional: store the binding for TDs to inspect
    report = wd.bake("hero.binding.usda", "hero.baked.usdc", frames="1:48", method=wd.Method.ATTACH)

    source = wd.SkelStage("hero.usd")                  # rigs, read through UsdSkel
    rig = source.rigs[0]
    mesh = rig.meshes[0]
    deformer = wd.make_deformer("attach", rig.skeleton, mesh, device="cuda:0")
    points = deformer.deform(source.joint_transforms(0, 12.0), source.skel_to_mesh(0, 0, 12.0))
    host_points = deformer.download()                  # (point_count, 3) float32, mesh space

    image = wd.render("hero.usd", "hero.png", frames="12", color="metric:edge-strain")  # (H, W, 3) uint8

This module is the public surface; each stage's package (``warpdeform.usd``, ``rig``, ``binding``,
``deform``, ``quality``, ``jobs``, ``rigs``, ``pictures``) exports the rest of its API; ``render`` loads
pyvista on its first picture, not on ``import warpdeform``. Every ``device`` argument
takes a Warp device name, and None means Warp's default device (``wp.get_device()``, which
``wp.set_device`` and ``wp.ScopedDevice`` set).
"""

__version__ = "0.1.0"

from .binding import bind_mesh, binding_report
from .deform import make_deformer
from .errors import InputError, WarpdeformError
from .jobs import bake, bind_layer, compare
from .jobs.render import render
from .types import (
    AttachmentBinding,
    AttachmentSettings,
    BindMode,
    Method,
    Profile,
    Rig,
    Skeleton,
    SkinnedMesh,
    Smoothing,
)
from .usd import SkelStage

__all__ = [
    "AttachmentBinding",
    "AttachmentSettings",
    "BindMode",
    "InputError",
    "Method",
    "Profile",
    "Rig",
    "SkelStage",
    "Skeleton",
    "SkinnedMesh",
    "Smoothing",
    "WarpdeformError",
    "__version__",
    "bake",
    "bind_layer",
    "bind_mesh",
    "binding_report",
    "compare",
    "make_deformer",
    "render",
]
