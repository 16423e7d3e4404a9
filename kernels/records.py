"""The device data model: the records that binding, deformation and metrics kernels share.

One struct per thing on the device, each filled by one upload function at the NumPy <-> Warp boundary
(``warpdeform/device_model.py``: :func:`put_bones`, :func:`put_binding`, :func:`put_adjacency`,
:func:`put_surface`), in the manner of mujoco_warp's ``put_model``. A record carries every field any
consumer reads; a consumer that needs fewer leaves the others as empty (zero-length) arrays, as the
upload functions document.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

RADIUS_BINS = wp.constant(4)
"""Envelope radii per bone (``DeviceBones.bone_radius``): bins of t, see binding's envelope_radius."""


@wp.struct
class DeviceBones:
    """The bones (``warpdeform.types.Bones``) on the device, for binding and deformation.

    ``bone_head`` / ``bone_tail`` / ``bone_axis`` are the bones in the pose the consumer works in: the
    rest (bind-pose) ends for binding, the posed ends the deformer's bone kernel writes every frame.
    All per-bone arrays have bone_count rows; "binding" fields are empty for the deformer and
    "deformation" fields empty for binding.
    """

    bone_joint: wp.array[wp.int32]
    """Proximal joint p (drives the bone)."""
    bone_child: wp.array[wp.int32]
    """Distal joint c, -1 for a leaf extension."""
    bone_candidate: wp.array[wp.int32]
    """Non-zero where vertices may bind (binding)."""
    bone_rest_head: wp.array[wp.vec3]
    """Rest proximal end p, skeleton space."""
    bone_rest_tail: wp.array[wp.vec3]
    """Rest distal end c, skeleton space."""
    bone_rest_length: wp.array[float]
    """|c - p| at rest."""
    bone_rest_axis: wp.array[wp.vec3]
    """Unit rest axis (x for a zero-length bone)."""
    bone_head: wp.array[wp.vec3]
    """Current proximal end: the rest end (binding) or the posed p' (deformation, written per frame)."""
    bone_tail: wp.array[wp.vec3]
    """Current distal end: the rest end (binding) or the posed c' (deformation, written per frame)."""
    bone_axis: wp.array[wp.vec3]
    """Current unit axis: the rest axis (binding) or the posed one (deformation, written per frame)."""
    bone_rho_plus: wp.array[float]
    """Fraction of the bone the proximal joint's zone covers (deformation)."""
    bone_rho_minus: wp.array[float]
    """Fraction of the bone the distal joint's zone covers (deformation)."""
    bone_radius: wp.array2d[float]
    """Envelope: limb radius per bin of t, (bone_count, RADIUS_BINS) (binding; 0 = plain distance)."""
    bone_centre: wp.array2d[wp.vec3]
    """Envelope: the limb's cross-section centre per bin of t relative to the bone's axis, perpendicular
    to it, (bone_count, RADIUS_BINS) (binding; 0 = the axis itself, as for a bone on the limb's centre)."""
    bone_open_end: wp.array[wp.int32]
    """Bit 1: head is a root joint; bit 2: leaf extension (binding; envelopes extend past open ends only)."""
    bone_adjacent: wp.array2d[wp.int32]
    """(bone_count, bone_count): 1 where two bones share a joint, each bone adjacent to itself (binding)."""
    bone_hops: wp.array2d[wp.int32]
    """(bone_count, bone_count): fewest steps through shared joints, bone_count if unreachable (binding)."""
    bone_neighbour_start: wp.array[wp.int32]
    """CSR of the skeleton adjacency without the bone itself (binding), bone_count + 1 entries."""
    bone_neighbour: wp.array[wp.int32]
    """CSR column indices: ``bone_neighbour[bone_neighbour_start[b]:bone_neighbour_start[b + 1]]``."""


@wp.struct
class VertexBinding:
    """A binding per vertex: its bone, t and attachment point a = p + t (c - p) (binding kernels read
    and write these), its scale vector s and distal partner bone (the deformer reads these). Fields a
    consumer does not use are empty."""

    vertex_bone: wp.array[wp.int32]
    vertex_t: wp.array[float]
    vertex_attach: wp.array[wp.vec3]
    """Rest attachment point a, skeleton space (binding)."""
    vertex_offset: wp.array[wp.vec3]
    """Scale vector s = v - a (deformation)."""
    vertex_partner: wp.array[wp.int32]
    """Bone leaving the distal joint that the vertex blends with, -1 if none (deformation)."""


@wp.struct
class MeshAdjacency:
    """Each vertex's mesh neighbours as CSR: ``neighbour[neighbour_start[i]:neighbour_start[i + 1]]``."""

    neighbour_start: wp.array[wp.int32]
    neighbour: wp.array[wp.int32]


@wp.struct
class SurfaceQuery:
    """The bind mesh for visibility rays: one BVH per connected component (``component_mesh``; its faces
    are the global faces ``component_face_start[c]`` onwards, in order), each vertex's component and its
    incident faces as CSR."""

    component_mesh: wp.array[wp.uint64]
    component_face_start: wp.array[wp.int32]
    vertex_component: wp.array[wp.int32]
    vertex_face_start: wp.array[wp.int32]
    vertex_face: wp.array[wp.int32]
