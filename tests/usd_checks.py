"""USD-side checks shared by the bake tests: validation issues, skinning targets, world points, hashes."""

from __future__ import annotations

import hashlib
import os

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel, UsdValidation


def validation_issues(path: str) -> set[tuple[str, str]]:
    """(validator error identifier, site) of every issue every registered validator reports."""
    stage = Usd.Stage.Open(path)
    context = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    issues = set()
    for error in context.Validate(stage):
        sites = []
        for site in error.GetSites():
            if site.IsPrim():
                sites.append(str(site.GetPrim().GetPath()))
            elif site.IsProperty():
                sites.append(str(site.GetProperty().GetPath()))
            else:
                sites.append("layer")
        issues.add((error.GetIdentifier(), ",".join(sites)))
    return issues


def skinning_targets(path: str) -> list[str]:
    """Mesh paths that UsdSkel would skin when the stage is opened."""
    stage = Usd.Stage.Open(path)
    cache = UsdSkel.Cache()
    found = []
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.Root):
            root = UsdSkel.Root(prim)
            cache.Populate(root, Usd.PrimDefaultPredicate)
            for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
                found += [str(t.GetPrim().GetPath()) for t in binding.GetSkinningTargets()]
    return found


def world_points(stage: Usd.Stage, mesh_path: str, time: float) -> np.ndarray:
    """A mesh's points at ``time`` in world space, float64."""
    prim = stage.GetPrimAtPath(mesh_path)
    points = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(time), dtype=np.float64)
    matrix = np.array(UsdGeom.XformCache(time).GetLocalToWorldTransform(prim))
    return points @ matrix[:3, :3] + matrix[3, :3]


def file_hash(path: str) -> str:
    with open(path, "rb") as handle:
        return hashlib.sha256(handle.read()).hexdigest()


def folder_listing(folder: str) -> list[str]:
    return sorted(os.listdir(folder))
