"""Per-frame attachment deformation kernel (METHOD.md sections 3-4) and its joint and option records.

The bones and the binding it reads are the shared records of ``kernels/records.py`` (``DeviceBones``,
``VertexBinding``). It reads rest data in skeleton space and writes points in the mesh's own space through
the frame's ``frame_output_transform`` (skeleton space -> mesh space, column-vector mat44). For a block of
frames it is a 2-D launch over (frames, vertices) (one frame: a 1-D launch, see the factory's ``block``):
the posed joint arrays of ``AttachmentJoints`` and the posed bone ends of ``DeviceBones`` hold frame f's
joints (bones) from entry f * joint_count (f * bone_count), ``vertex_out`` its points from
f * vertex_count. The vertices, joints and bones may be several meshes' one after another (a bake's group
of meshes, ``warpdeform.deform``; the indices between them already offset; the factory's ``grouped``
form): vertex i then moves by its mesh's transform, ``frame_output_transform[f * mesh_count +
vertex_mesh[i]]``. ``first_vertex`` offsets the vertex index so that a CPU launch can be split over several
threads on disjoint vertex ranges. The rotation kernel (surface edits' frames) reads frame 0, the frame of
a one-frame ``deform``.

Attachment deformation of a vertex on bone b = (p -> c) with parameter t and scale vector s:

- a' = p' + t (c' - p'): the attachment slides with a stretched bone;
- s is scaled by the bone's thickness/bulge/squash factor, blended geometrically across joints;
- S2 (default): s'' = Sw_c^(th-/2) Tw_c^t Sw_p^(-th+/2) Q_b s, with th+ = 1 - S(t / rho+) near p and
  th- = 1 - S((1 - t) / rho-) near c, Sw/Tw the swing and twist of the joints' relative rotations
  (without the twist split, Sw = D and Tw = I); S1: s'' = D_p^(-th) Q_b s; none: s'' = Q_b s;
- length adjustment (LA-out) on the convex side of a bent joint restores the rest distance to the
  vertex's own bone (cylinder) or to the joint (sphere), removing the tip;
- crease rigidity on the concave side keeps the flesh in contact instead of tilting it away: the
  vertex is pulled towards its unsmoothed position a' + Tw_c^t Q_b s except in a band next to the
  joint (``crease_width`` of the zone) where it stays smooth, so both sides still meet at the joint;
- the optional concave clamp (LA-in) shortens scale vectors that cross the bisector plane.
"""

import functools

import warp as wp

from warpdeform.kernels.math import quat_from_axis_angle_fast, quat_from_axis_half, smoothstep01, zone_profile
from warpdeform.kernels.records import DeviceBones, VertexBinding

wp.set_module_options({"enable_backward": False})

# CPU builds contract a * b + c into one FMA. Warp's code generator gives every operation its own C++
# statement, so Clang's default contraction (within one expression) never fires; the inline sine and
# cosine of ``sin_cos`` (Cody-Waite reduction and polynomials) are FMA chains; without contraction they
# were slower than the C library's calls. With both, one thread deforms 1 M points with the twist split
# 30 % faster and with the default model 11-16 % (bench/attach_stages.py, bench/RESULTS.md 2026-12-24).
# Results move by rounding only. The global flags are read once, at import.
_CPU_BASE_FLAGS = wp.config.cpu_compiler_flags
CPU_FLAGS = {"cpu_compiler_flags": ("-march=native" if _CPU_BASE_FLAGS is None else _CPU_BASE_FLAGS) + " -ffp-contract=fast"}


@wp.struct
class AttachmentJoints:
    joint_parent_bone: wp.array[wp.int32]
    joint_rotation: wp.array[wp.quat]
    joint_relative_power: wp.array[wp.vec4]
    joint_swing_power: wp.array[wp.vec4]
    joint_twist_angle: wp.array[float]
    joint_thickness: wp.array[float]
    joint_bulge: wp.array[float]
    joint_bulge_center: wp.array[float]
    joint_bulge_width: wp.array[float]


@wp.struct
class AttachmentOptions:
    smoothing: int  # 0 none (rigid bones), 1 S1 (one-sided), 2 S2 (symmetric half-angle)
    smooth_profile: int  # 0 linear, 1 smoothstep
    split_twist: int
    length_adjust: int
    concave_clamp: int
    crease_width: float  # 0 turns crease rigidity off
    squash: int
    scaled: int  # some thickness differs from 1, or squash is on (set per frame)
    bulged: int  # some bulge is non-zero (set per frame)


@wp.func
def bone_scale(
    bones: DeviceBones, joints: AttachmentJoints, options: AttachmentOptions, joint_row: int, bone_row: int, b: int
) -> float:
    """Radial factor of bone b: its driving joint's thickness, times k^-1/2 under squash (k = stretch), in
    the frame whose joints and bones start at entries ``joint_row`` and ``bone_row``."""
    scale = wp.max(joints.joint_thickness[joint_row + bones.bone_joint[b]], 1.0e-3)
    rest_length = bones.bone_rest_length[b]
    if options.squash != 0 and rest_length > 0.0:
        stretch = wp.length(bones.bone_tail[bone_row + b] - bones.bone_head[bone_row + b]) / rest_length
        scale = scale / wp.sqrt(wp.max(stretch, 1.0e-3))
    return scale


@functools.cache
def make_deform_attachment_kernel(
    smoothing: int, smooth_profile: int, split_twist: bool, length_adjust: bool, crease: bool,
    concave_clamp: bool, scaled: bool, bulged: bool, block: bool = True, grouped: bool = False,
):
    """The attachment kernel specialised at code-generation time for a set of options, for a block of
    frames (``block``: a 2-D launch over (frames, vertices)) or one frame (frame 0, a 1-D launch);
    ``grouped`` (block form only): the vertices of a group of meshes, each moved by its own mesh's
    transform (one mesh's kernel ignores ``vertex_mesh`` and ``mesh_count``).

    Branches for options that are off compile away; the runtime ``options`` struct still carries the
    crease width and squash. Cached, so each combination is built (and compiled) once.
    """

    @wp.func
    def deform_vertex(
        f: int, i: int, binding: VertexBinding, bones: DeviceBones, joints: AttachmentJoints,
        options: AttachmentOptions, to_mesh: wp.mat44,
    ) -> wp.vec3:
        """Vertex i's point in frame f, in mesh space (``to_mesh``: skeleton -> mesh)."""
        jr = f * joints.joint_parent_bone.shape[0]  # this frame's first joint and bone entries
        br = f * bones.bone_rest_length.shape[0]
        b = binding.vertex_bone[i]
        t = binding.vertex_t[i]
        p = bones.bone_joint[b]
        c = bones.bone_child[b]
        head = bones.bone_head[br + b]
        tail = bones.bone_tail[br + b]
        attach = head + t * (tail - head)
        offset = binding.vertex_offset[i]
        base = joints.joint_rotation[jr + p]
        if wp.static(smoothing == 0 and not split_twist and not scaled and not bulged):
            # Rigid bones (Toothman & Neff without smoothing): v' = a' + Q_b s.
            return wp.transform_point(to_mesh, attach + wp.quat_rotate(base, offset))
        parent_bone = joints.joint_parent_bone[p]
        partner = binding.vertex_partner[i]

        # Zone weights: 1 at the joint, 0 at the zone's end (a fraction rho of the bone from the joint).
        near_p = float(0.0)
        near_c = float(0.0)
        if wp.static(smoothing != 0):
            if parent_bone >= 0:
                near_p = 1.0 - zone_profile(t / bones.bone_rho_plus[b], wp.static(smooth_profile))
            if c >= 0:
                near_c = 1.0 - zone_profile((1.0 - t) / bones.bone_rho_minus[b], wp.static(smooth_profile))

        # Radial scale: thickness / squash blended geometrically towards the neighbour bone across joints.
        if wp.static(scaled):
            own_scale = bone_scale(bones, joints, options, jr, br, b)
            scale = own_scale
            if near_p > 0.0:
                scale = scale * wp.pow(bone_scale(bones, joints, options, jr, br, parent_bone) / own_scale, 0.5 * near_p)
            if near_c > 0.0 and partner >= 0:
                scale = scale * wp.pow(bone_scale(bones, joints, options, jr, br, partner) / own_scale, 0.5 * near_c)
            offset = offset * scale
        if wp.static(bulged):
            center = joints.joint_bulge_center[jr + p]
            width = wp.min(joints.joint_bulge_width[jr + p], wp.min(center, 1.0 - center))
            if width > 0.0:
                offset = offset * (1.0 + joints.joint_bulge[jr + p] * smoothstep01(1.0 - wp.abs(t - center) / width))

        # Rotation: the bone's own (twist distributed along it when split), then the joint smoothing factors.
        if wp.static(split_twist):
            if c >= 0:
                twist = t * joints.joint_twist_angle[jr + c]
                if twist != 0.0:
                    base = quat_from_axis_angle_fast(bones.bone_axis[br + b], twist) * base
        rotation = base
        if wp.static(smoothing == 2):
            if near_p > 0.0:
                if wp.static(split_twist):
                    rotation = quat_from_axis_half(joints.joint_swing_power[jr + p], -0.5 * near_p) * rotation
                else:
                    rotation = quat_from_axis_half(joints.joint_relative_power[jr + p], -0.5 * near_p) * rotation
            if near_c > 0.0:
                if wp.static(split_twist):
                    rotation = quat_from_axis_half(joints.joint_swing_power[jr + c], 0.5 * near_c) * rotation
                else:
                    rotation = quat_from_axis_half(joints.joint_relative_power[jr + c], 0.5 * near_c) * rotation
        if wp.static(smoothing == 1):
            if near_p > 0.0:
                rotation = quat_from_axis_half(joints.joint_relative_power[jr + p], -near_p) * rotation
        turned = wp.quat_rotate(rotation, offset)
        posed = attach + turned

        # Length adjustment and crease rigidity, against the joint of the zone the vertex is nearest to.
        if wp.static(smoothing != 0 and (length_adjust or crease or concave_clamp)):
            weight = wp.max(near_p, near_c)
            if weight > 0.0:
                child_side = near_p >= near_c
                joint_position = tail
                other = partner
                if child_side:
                    joint_position = head
                    other = parent_bone
                if other >= 0:
                    own_axis = bones.bone_axis[br + b]
                    other_axis = bones.bone_axis[br + other]
                    parent_axis = own_axis
                    child_axis = other_axis
                    if child_side:
                        parent_axis = other_axis
                        child_axis = own_axis
                    difference = parent_axis - child_axis
                    reach_now = wp.length(turned)
                    if wp.length(difference) > 1.0e-6 and reach_now > 0.0:
                        outward = wp.normalize(difference)
                        direction = turned / reach_now
                        side = wp.dot(direction, outward)
                        if wp.static(length_adjust):
                            if side > 0.0:
                                # Convex side: back to the rest distance from the own bone, or from the joint
                                # past its end. Both are rest distances of the vertex itself, so a scale
                                # vector with an axial part (a smoothed binding) is left as it is at rest.
                                rest_axis = bones.bone_rest_axis[b]
                                axial = wp.dot(offset, rest_axis)
                                rest_across = wp.length(offset - axial * rest_axis)
                                across = direction - wp.dot(direction, own_axis) * own_axis
                                reach = reach_now
                                if wp.length(across) > 1.0e-3:  # else it points along the bone: nothing to restore
                                    reach = rest_across / wp.length(across)
                                probe = attach + reach * direction
                                along = wp.dot(probe - head, tail - head)
                                length_sq = wp.dot(tail - head, tail - head)
                                past = False
                                if child_side:
                                    past = along < 0.0
                                elif length_sq > 0.0:
                                    past = along > length_sq
                                if past:
                                    # Round the joint: a sphere about it of the vertex's rest distance from the
                                    # bone, or, for a vertex already past the end at rest, from the joint.
                                    rest_length = rest_across
                                    to_joint = t * bones.bone_rest_length[b]
                                    if not child_side:
                                        to_joint = to_joint - bones.bone_rest_length[b]
                                    if (child_side and to_joint + axial < 0.0) or (not child_side and to_joint + axial > 0.0):
                                        rest_length = wp.length(offset + to_joint * rest_axis)
                                    w = attach - joint_position
                                    sw = wp.dot(direction, w)
                                    reach = -sw + wp.sqrt(wp.max(sw * sw - wp.dot(w, w) + rest_length * rest_length, 0.0))
                                posed = attach + reach * direction
                        if wp.static(crease):
                            if side < 0.0:
                                # Concave side: towards the unsmoothed position, except in the band next to
                                # the joint.
                                band = options.crease_width
                                rigid = (1.0 - smoothstep01((weight - (1.0 - band)) / band)) * smoothstep01(-2.0 * side)
                                if rigid > 0.0:
                                    posed = posed + rigid * (wp.quat_rotate(base, offset) - turned)
                        if wp.static(concave_clamp):
                            normal = wp.normalize(parent_axis + child_axis)
                            reach_out = posed - attach
                            crossing = wp.dot(normal, posed - joint_position)
                            crosses = crossing < 0.0
                            if not child_side:
                                crosses = crossing > 0.0
                            denominator = wp.dot(normal, reach_out)
                            if crosses and wp.abs(denominator) > 1.0e-9:
                                keep = wp.clamp(-wp.dot(normal, attach - joint_position) / denominator, 0.0, 1.0)
                                posed = attach + keep * reach_out
        return wp.transform_point(to_mesh, posed)


    # Two kernels rather than one with a static branch on wp.tid(): Warp sizes the launch bounds from
    # every wp.tid() in the source, and only a kernel whose sole wp.tid() is 1-D gets the CPU entry
    # that takes the task index as the vertex (no 64-bit division per vertex).
    if block:

        @wp.kernel(module="unique", enable_backward=False, module_options=CPU_FLAGS)
        def deform_attachment_kernel(
            first_vertex: int,
            binding: VertexBinding,
            bones: DeviceBones,
            joints: AttachmentJoints,
            options: AttachmentOptions,
            vertex_mesh: wp.array[wp.int32],
            mesh_count: int,
            frame_output_transform: wp.array[wp.mat44],
            output_transform: wp.mat44,
            # outputs
            vertex_out: wp.array[wp.vec3],
        ):
            # A group: the transform of frame f of the vertex's mesh (see the module's docstring); one
            # mesh reads no per-vertex mesh.
            f, vertex = wp.tid()
            i = first_vertex + vertex
            if wp.static(grouped):
                to_mesh = frame_output_transform[f * mesh_count + vertex_mesh[i]]
            else:
                to_mesh = frame_output_transform[f]
            vertex_out[f * binding.vertex_bone.shape[0] + i] = deform_vertex(f, i, binding, bones, joints, options, to_mesh)

    else:

        @wp.kernel(module="unique", enable_backward=False, module_options=CPU_FLAGS)
        def deform_attachment_kernel(
            first_vertex: int,
            binding: VertexBinding,
            bones: DeviceBones,
            joints: AttachmentJoints,
            options: AttachmentOptions,
            vertex_mesh: wp.array[wp.int32],
            mesh_count: int,
            frame_output_transform: wp.array[wp.mat44],
            output_transform: wp.mat44,
            # outputs
            vertex_out: wp.array[wp.vec3],
        ):
            # One frame: the output transform is a launch parameter (a per-vertex read of an array that
            # the output might alias cost the rigid kernel 10-15 % on the CPU).
            i = first_vertex + wp.tid()
            vertex_out[i] = deform_vertex(0, i, binding, bones, joints, options, output_transform)

    return deform_attachment_kernel


@functools.cache
def make_attachment_rotation_kernel(smoothing: int, smooth_profile: int, split_twist: bool):
    """A companion of :func:`make_deform_attachment_kernel` that writes, for listed vertices, the rotation
    the deform kernel applies to the scale vector s (skeleton space): Q_b with the twist distributed along
    the bone and the joint smoothing factors, exactly as the deform kernel's rotation part computes it.

    Surface edits (SKETCH.md 6.6) are stored in this frame. Length adjustment, crease rigidity and the
    concave clamp move the point after the rotation and do not change the frame; thickness, bulge and
    squash scale s and do not either. Kept as a separate kernel with the same lines and build flags as
    the deform kernel's rotation part, so that the two round alike; ``tests/test_edits.py`` checks that
    they agree.
    """

    @wp.kernel(module="unique", enable_backward=False, module_options=CPU_FLAGS)
    def attachment_rotation_kernel(
        first: int,
        vertex_ids: wp.array[wp.int32],
        binding: VertexBinding,
        bones: DeviceBones,
        joints: AttachmentJoints,
        # outputs
        vertex_rotation: wp.array[wp.quat],
    ):
        i = vertex_ids[first + wp.tid()]
        b = binding.vertex_bone[i]
        t = binding.vertex_t[i]
        p = bones.bone_joint[b]
        c = bones.bone_child[b]
        base = joints.joint_rotation[p]
        parent_bone = joints.joint_parent_bone[p]
        near_p = float(0.0)
        near_c = float(0.0)
        if wp.static(smoothing != 0):
            if parent_bone >= 0:
                near_p = 1.0 - zone_profile(t / bones.bone_rho_plus[b], wp.static(smooth_profile))
            if c >= 0:
                near_c = 1.0 - zone_profile((1.0 - t) / bones.bone_rho_minus[b], wp.static(smooth_profile))
        if wp.static(split_twist):
            if c >= 0:
                twist = t * joints.joint_twist_angle[c]
                if twist != 0.0:
                    base = quat_from_axis_angle_fast(bones.bone_axis[b], twist) * base
        rotation = base
        if wp.static(smoothing == 2):
            if near_p > 0.0:
                if wp.static(split_twist):
                    rotation = quat_from_axis_half(joints.joint_swing_power[p], -0.5 * near_p) * rotation
                else:
                    rotation = quat_from_axis_half(joints.joint_relative_power[p], -0.5 * near_p) * rotation
            if near_c > 0.0:
                if wp.static(split_twist):
                    rotation = quat_from_axis_half(joints.joint_swing_power[c], 0.5 * near_c) * rotation
                else:
                    rotation = quat_from_axis_half(joints.joint_relative_power[c], 0.5 * near_c) * rotation
        if wp.static(smoothing == 1):
            if near_p > 0.0:
                rotation = quat_from_axis_half(joints.joint_relative_power[p], -near_p) * rotation
        vertex_rotation[i] = rotation

    return attachment_rotation_kernel
