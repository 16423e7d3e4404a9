"""Shared benchmark helpers: timing, a synthetic 50-joint rig, machine description."""

from __future__ import annotations

import os
import platform
import statistics
import time

import numpy as np
import warp as wp

from warpdeform.rigs import rotation_matrix, translation_matrix
from warpdeform.types import Skeleton, SkinnedMesh


def measure(fn, *, repeats: int, calls: int, setup=None, sync_device=None) -> dict:
    """Median/min/max over ``repeats`` of the mean time of ``calls`` calls of ``fn`` (seconds per call).

    ``setup`` runs before every call outside the timed region (e.g. a fresh copy of points that the
    peer modifies in place); ``sync_device`` is synchronised inside the timed region.
    """
    samples = []
    for _ in range(repeats):
        total = 0.0
        for _ in range(calls):
            arg = setup() if setup else None
            started = time.perf_counter()
            fn(arg) if setup else fn()
            if sync_device is not None:
                wp.synchronize_device(sync_device)
            total += time.perf_counter() - started
        samples.append(total / calls)
    return {"median": statistics.median(samples), "min": min(samples), "max": max(samples)}


def fmt_ms(stats: dict) -> str:
    return f"{stats['median'] * 1e3:.3f} ms [{stats['min'] * 1e3:.3f}-{stats['max'] * 1e3:.3f}]"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{cpu}, {cores} cores usable, Python {platform.python_version()}, warp {wp.config.version}"


def synthetic_rig(vertex_count: int, joint_count: int = 50, *, seed: int = 0) -> tuple[Skeleton, SkinnedMesh]:
    """A 50-joint tree (5 chains of ~10 from a root) with points around its bones and 4 influences each.

    Influences: the joint driving the nearest bone (weight ~0.6), its parent and child, and one random
    joint, normalised; the same data feeds our kernels and UsdSkel's.
    """
    rng = np.random.default_rng(seed)
    parents = [-1]
    positions = [np.zeros(3)]
    chains = 5
    per_chain = (joint_count - 1) // chains
    for c in range(chains):
        direction = rotation_matrix([0, 0, 1], 2 * np.pi * c / chains)[:3, :3].T @ np.array([1.0, 0.0, 0.0])
        previous = 0
        for _ in range(per_chain):
            parents.append(previous)
            wobble = rng.normal(scale=0.2, size=3)
            positions.append(positions[previous] + direction + wobble)
            previous = len(positions) - 1
    while len(parents) < joint_count:
        parents.append(len(parents) - 1)
        positions.append(positions[-1] + rng.normal(size=3))
    positions = np.array(positions)
    names, paths = [], {}
    for j, p in enumerate(parents):
        paths[j] = f"j{j}" if p < 0 else f"{paths[p]}/j{j}"
        names.append(paths[j])
    bind = np.stack([translation_matrix(x) for x in positions])
    skeleton = Skeleton("/Bench/Skeleton", names, np.array(parents, np.int32), bind)

    bone_child = np.arange(1, joint_count)
    bone_parent = np.array(parents)[1:]
    pick = rng.integers(0, len(bone_child), vertex_count)
    t = rng.uniform(0, 1, vertex_count)
    base = positions[bone_parent[pick]] + t[:, None] * (positions[bone_child[pick]] - positions[bone_parent[pick]])
    offset = rng.normal(size=(vertex_count, 3))
    offset *= (0.3 / np.linalg.norm(offset, axis=1))[:, None]
    points = (base + offset).astype(np.float32)

    driver = bone_parent[pick]
    children = [[] for _ in range(joint_count)]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    parent_of = np.array([max(p, 0) for p in parents])
    child_of = np.array([c[0] if c else j for j, c in enumerate(children)])
    indices = np.stack([driver, parent_of[driver], child_of[driver], rng.integers(0, joint_count, vertex_count)], axis=1)
    weights = np.stack([np.full(vertex_count, 0.6), rng.uniform(0, 0.3, vertex_count), rng.uniform(0, 0.3, vertex_count),
                        rng.uniform(0, 0.1, vertex_count)], axis=1)
    weights /= weights.sum(1, keepdims=True)
    mesh = SkinnedMesh(
        path="/Bench/Points", points=points, face_vertex_counts=np.zeros(0, np.int32),
        face_vertex_indices=np.zeros(0, np.int32), left_handed=False, geom_bind=np.eye(4),
        joint_indices=indices.astype(np.int32), joint_weights=weights.astype(np.float32),
    )
    return skeleton, mesh


def random_rigid_pose(skeleton: Skeleton, seed: int) -> np.ndarray:
    """Joint-to-skeleton transforms with a random rigid motion per joint (as the peer figures used)."""
    rng = np.random.default_rng(seed)
    pose = np.empty_like(skeleton.joint_bind)
    for j in range(skeleton.joint_count):
        motion = rotation_matrix(rng.normal(size=3), rng.uniform(-1.0, 1.0)) @ translation_matrix(rng.normal(scale=0.1, size=3))
        pose[j] = skeleton.joint_bind[j] @ motion
    return pose


def usdskel_lbs_peer(skeleton, mesh, pose, *, repeats: int, calls: int, serial: bool = False) -> dict:
    """The standard peer, ``UsdSkel.SkinPointsLBS`` with Matrix4f transforms (``inSerial`` = ``serial``),
    on the mesh's rest points and influences at ``pose`` ((joint_count, 4, 4) joint-to-skeleton); each
    call skins a fresh copy made outside the timed region (it skins in place). :func:`measure`'s dict."""
    from pxr import Gf, UsdSkel, Vt

    from warpdeform.rig import skinning_transforms

    skinning = skinning_transforms(skeleton.joint_bind, pose)
    xforms = Vt.Matrix4fArray([Gf.Matrix4f(m.tolist()) for m in skinning])
    indices = Vt.IntArray.FromNumpy(mesh.joint_indices.ravel().astype(np.int32))
    weights = Vt.FloatArray.FromNumpy(mesh.joint_weights.ravel().astype(np.float32))
    rest = Vt.Vec3fArray.FromNumpy(mesh.points)
    bind = Gf.Matrix4f(mesh.geom_bind.tolist())
    influences = mesh.joint_indices.shape[1]
    return measure(lambda p: UsdSkel.SkinPointsLBS(bind, xforms, indices, weights, influences, p, serial),
                   repeats=repeats, calls=calls, setup=lambda: Vt.Vec3fArray(rest))
