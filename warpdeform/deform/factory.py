"""Which deformer a mesh gets and which binding attachment deformation uses (the one policy for bake,
compare and the Python API)."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np

from warpdeform.binding import bind_mesh, driving_joints
from warpdeform.deform.attach import AttachmentDeformer
from warpdeform.deform.base import Deformer, as_members
from warpdeform.deform.geometry import geometry_key
from warpdeform.deform.skinning import DualQuaternionDeformer, LinearBlendDeformer
from warpdeform.errors import InputError
from warpdeform.types import (
    DEFAULT_BIND_MODE,
    AttachmentBinding,
    AttachmentSettings,
    Method,
    Skeleton,
    SkinnedMesh,
)

__all__ = ["binding_input_key", "group_key", "make_deformer", "mesh_binding"]


def mesh_binding(mesh: SkinnedMesh, skeleton: Skeleton, bind_mode: str | None = None, *,
                 device=None, shared: dict | None = None) -> tuple[AttachmentBinding, str]:
    """The binding attachment deformation uses for ``mesh``, and where it came from.

    With ``bind_mode`` None: the binding stored on the mesh (``"stored"``), else a fresh bind with
    :data:`~warpdeform.types.DEFAULT_BIND_MODE`; a stored binding that no longer fits the mesh is refused.
    With a mode: a fresh bind with that mode, whatever is stored.

    ``shared``: a dict a caller keeps across meshes (one bake's). A fresh bind is looked up in it by
    everything the bind reads (:func:`binding_input_key`) and stored there, so the characters of a crowd
    that reference one asset bind once: the binding is deterministic, so the result is the one each would
    get alone. The dict holds the bindings; callers must not modify a returned binding.

    Raises:
        InputError: the stored binding does not fit (``mesh.binding_problem``) and no mode was given.
    """
    if bind_mode is None and mesh.binding_problem is not None:
        raise InputError(mesh.binding_problem)
    if bind_mode is None and mesh.binding is not None:
        return mesh.binding, "stored"
    mode = bind_mode or DEFAULT_BIND_MODE
    if shared is None:
        return bind_mesh(mesh, skeleton, mode=mode, device=device), mode
    key = binding_input_key(mesh, skeleton, mode)
    binding = shared.get(key)
    if binding is None:
        binding = shared[key] = bind_mesh(mesh, skeleton, mode=mode, device=device)
    return binding, mode


def binding_input_key(mesh: SkinnedMesh, skeleton: Skeleton, mode: str) -> bytes:
    """A digest of everything :func:`~warpdeform.binding.bind_mesh` reads: the mode, the mesh's bind-pose
    points in skeleton space, its faces, which joints carry weight on it, and the skeleton's joints (names,
    parents, bind and rest transforms, authored influence lengths). Meshes with equal keys bind alike."""
    # SHA-256: hardware-accelerated on current x86 and Arm cores (1.3 GB/s here against blake2b's 0.4).
    digest = hashlib.sha256()
    digest.update(mode.encode())
    used = driving_joints(mesh, skeleton.joint_count)
    arrays = [mesh.points_skel, mesh.face_vertex_counts, mesh.face_vertex_indices,
              np.zeros(0) if used is None else used, skeleton.joint_parent, skeleton.joint_bind,
              np.zeros(0) if skeleton.joint_rest is None else skeleton.joint_rest,
              np.zeros(0) if skeleton.joint_influence is None else skeleton.joint_influence]
    for array in arrays:
        array = np.ascontiguousarray(array)
        digest.update(f"{array.dtype.str}{array.shape}".encode())
        digest.update(array.reshape(-1).view(np.uint8))  # the contiguous array's own bytes, no copy
    digest.update("\0".join(skeleton.joint_names).encode())
    return digest.digest()


def make_deformer(
    method: Method | str,
    skeleton: Skeleton | Sequence[Skeleton],
    mesh: SkinnedMesh | Sequence[SkinnedMesh],
    *,
    binding: AttachmentBinding | Sequence[AttachmentBinding] | None = None,
    settings: AttachmentSettings | None = None,
    device=None,
    threads: int | None = None,
    frames: int = 1,
) -> Deformer:
    """Build the deformer of ``method`` (a :class:`~warpdeform.types.Method`: ``attach``, ``lbs`` or ``dqs``)
    for one mesh, or for a group of meshes deformed together (``skeleton``, ``mesh`` and, for ``attach``,
    ``binding`` sequences, one entry per mesh; their :func:`group_key` equal).

    For ``attach`` without a ``binding``, :func:`mesh_binding` chooses it (the stored one, else a default bind).
    ``frames``: the most frames one ``deform_block`` call deforms (see :class:`~warpdeform.deform.Deformer`).

    Raises:
        InputError: unknown method, or the mesh cannot be deformed with it.
    """
    method = Method.parse(method, "method")
    if method is Method.ATTACH:
        if binding is None:
            skeletons, meshes = as_members(skeleton, mesh)
            bindings = [mesh_binding(m, s, device=device)[0] for s, m in zip(skeletons, meshes, strict=True)]
            binding = bindings[0] if isinstance(skeleton, Skeleton) else bindings
        return AttachmentDeformer(skeleton, binding, settings=settings, device=device, threads=threads, frames=frames)
    if method is Method.LBS:
        return LinearBlendDeformer(skeleton, mesh, device=device, threads=threads, frames=frames)
    return DualQuaternionDeformer(skeleton, mesh, device=device, threads=threads, frames=frames)


def group_key(method: Method | str, mesh: SkinnedMesh) -> tuple:
    """Meshes of one bake with equal keys can share one deformer (:func:`make_deformer` of a group) and one
    :class:`~warpdeform.deform.MeshGeometry`: the same normals and orientation (the geometry's kernels
    take one sign and one way of gathering normals) and, for ``lbs``/``dqs``, the same influences per
    point (the skinning kernels loop over one count; zero-weight padding would move DQS's pivot where
    every weight of a point is negative). The method's settings are the bake's, so every mesh's."""
    method = Method.parse(method, "method")
    influences = None if method is Method.ATTACH else int(mesh.joint_indices.shape[1])
    return (influences, *geometry_key(mesh))
