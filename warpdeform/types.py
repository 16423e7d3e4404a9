"""Plain data records passed between USD I/O, binding and deformation.

Units and conventions (all modules):
- lengths are in the stage's scene units; angles in radians (USD rotate ops use degrees, converted in warpdeform.usd);
- host transforms are float64 USD matrices in *row-vector* form: ``p' = p @ M[:3, :3] + M[3, :3]``;
  device code uses column vectors, converted in ``warpdeform.device``;
- "skeleton space" is the space of the Skeleton prim (UsdSkel skinning happens there); "mesh space" is
  the mesh prim's own local space, the space its ``points`` are authored in;
- quaternions on the host are (x, y, z, w) arrays, as Warp stores them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from functools import cached_property

import numpy as np

from warpdeform.errors import InputError

__all__ = [
    "BIND_MODES",
    "DEFAULT_BIND_MODE",
    "METHODS",
    "AttachmentBinding",
    "AttachmentSettings",
    "BindMode",
    "BonePose",
    "Bones",
    "Choice",
    "JointControls",
    "Method",
    "NormalsSpec",
    "Profile",
    "Rig",
    "Skeleton",
    "SkinnedMesh",
    "Smoothing",
]


class Choice(str, Enum):
    """A closed set of option values. Members are ``str``s, so ``Method.ATTACH == "attach"`` and every
    function that takes one also takes the CLI's spelling."""

    def __str__(self) -> str:
        return self.value

    @classmethod
    def parse(cls, value: str | Choice, option: str | None = None) -> Choice:
        """The member spelled ``value``.

        Raises:
            InputError: ``value`` is not one of the set, naming ``option`` (default: the set's name).
        """
        try:
            return cls(value)
        except ValueError:
            name = option or cls.__name__
            raise InputError(f"{name} {value!r}: choose one of {', '.join(m.value for m in cls)}") from None


class Method(Choice):
    """How a mesh is deformed."""

    ATTACH = "attach"
    """Attachment deformation (Toothman & Neff), the default."""
    LBS = "lbs"
    """Linear blend skinning from the asset's weights (``UsdSkel`` classicLinear)."""
    DQS = "dqs"
    """Dual quaternion skinning from the asset's weights (``UsdSkel`` dualQuaternion)."""


class BindMode(Choice):
    """How a mesh is bound (:func:`warpdeform.binding.bind`); docs/BINDING.md measures each."""

    CLOSEST = "closest"
    VISIBILITY = "visibility"
    ENVELOPE = "envelope"
    REPAIR = "repair"
    SMOOTH = "smooth"
    SMOOTH_MESH = "smooth-mesh"
    CONTRACT = "contract"


class Smoothing(Choice):
    """How attachment deformation blends rotations across a joint."""

    S2 = "s2"
    """Symmetric half-angle blend (default)."""
    S1 = "s1"
    """One-sided blend."""
    NONE = "none"
    """Rigid bones."""


class Profile(Choice):
    """The blend profile S across a joint's zone."""

    LINEAR = "linear"
    SMOOTHSTEP = "smoothstep"


METHODS = tuple(m.value for m in Method)
"""The values of :class:`Method`, in order."""


@dataclass
class Skeleton:
    """A UsdSkel skeleton: joint topology and bind pose."""

    path: str
    """Prim path of the Skeleton."""
    joint_names: list[str]
    """Joint paths as authored in ``skel:joints`` (``"hip/knee"``), length joint_count."""
    joint_parent: np.ndarray
    """Parent joint index per joint, shape (joint_count,), int32; -1 for a root."""
    joint_bind: np.ndarray
    """Joint-to-skeleton-space bind transforms, shape (joint_count, 4, 4), float64, row-vector."""
    joint_rest: np.ndarray | None = None
    """Joint-to-parent rest transforms (``restTransforms``), (joint_count, 4, 4) float64, or None if unauthored.
    The pose used when no animation is bound."""
    joint_influence: np.ndarray | None = None
    """Authored influence lengths (``warpdeform:influence``), (joint_count,) float64; <= 0 means automatic.
    None when the skeleton authors none."""

    @property
    def joint_count(self) -> int:
        return len(self.joint_names)

    @cached_property
    def joint_bind_inverse(self) -> np.ndarray:
        """Inverse bind transforms (skeleton space -> joint space), (joint_count, 4, 4) float64."""
        return np.linalg.inv(self.joint_bind)

    @property
    def joint_position(self) -> np.ndarray:
        """Bind-pose joint positions in skeleton space, shape (joint_count, 3), float64."""
        return self.joint_bind[:, 3, :3]

    def joint_children(self) -> list[list[int]]:
        children: list[list[int]] = [[] for _ in range(self.joint_count)]
        for j, p in enumerate(self.joint_parent):
            if p >= 0:
                children[p].append(j)
        return children


@dataclass
class NormalsSpec:
    """Where and how a mesh authors normals, so a bake can replace them instead of leaving them stale."""

    attribute: str
    """``"normals"`` or ``"primvars:normals"``."""
    interpolation: str
    """``vertex``, ``varying``, ``faceVarying`` or ``uniform``."""
    indexed: bool
    """True when the primvar has ``:indices``; the bake then writes flat values and blocks the indices."""
    rest_normals: np.ndarray
    """Authored rest normals expanded to one per element (point, face corner or face), float32 (m, 3)."""


@dataclass
class SkinnedMesh:
    """A mesh skinned by a skeleton, in its own topology (polygons are kept; see ``triangles``)."""

    path: str
    """Prim path of the Mesh."""
    points: np.ndarray
    """Rest points in mesh space, shape (point_count, 3), float32."""
    face_vertex_counts: np.ndarray
    """Vertices per face, shape (face_count,), int32."""
    face_vertex_indices: np.ndarray
    """Point index per face corner, shape (corner_count,), int32."""
    left_handed: bool
    """True when ``orientation`` is ``leftHanded`` (face normals flip)."""
    geom_bind: np.ndarray
    """``primvars:skel:geomBindTransform``: mesh space -> skeleton space at bind time, (4, 4) float64."""
    joint_indices: np.ndarray
    """Influencing joint per point and slot in *skeleton* joint order, shape (point_count, influence_count),
    int32. Joints of the mesh's own ``skel:joints`` order that the skeleton lacks map to joint_count, an
    identity slot (UsdSkel's mapper does the same)."""
    joint_weights: np.ndarray
    """Weight per point and slot, shape (point_count, influence_count), float32 (as authored)."""
    skinning_method: str = "classicLinear"
    """The asset's own ``primvars:skel:skinningMethod``."""
    normals: NormalsSpec | None = None
    """Authored normals, or None."""
    binding: AttachmentBinding | None = None
    """The attachment binding stored on the prim (``primvars:warpdeform:*``, written by ``warpdeform
    bind``), checked against this mesh's topology and skeleton; None when the prim holds none or it no
    longer fits (then ``binding_problem`` says why)."""
    binding_problem: str | None = None
    """Why a stored binding cannot be used (topology or skeleton changed): the error raised when
    something asks to deform with it, so binding afresh still works."""

    @property
    def point_count(self) -> int:
        return int(self.points.shape[0])

    @property
    def points_skel(self) -> np.ndarray:
        """Bind-pose points in skeleton space (geomBindTransform applied), (point_count, 3), float64."""
        p = self.points.astype(np.float64)
        return p @ self.geom_bind[:3, :3] + self.geom_bind[3, :3]

    def joint_weight_matrix(self, joint_count: int) -> np.ndarray:
        """The skin weights as a dense (point_count, joint_count) float64 matrix (repeated joints summed)."""
        weight = np.zeros((self.point_count, joint_count + 1))
        rows = np.repeat(np.arange(self.point_count), self.joint_indices.shape[1]) if self.joint_indices.size else []
        np.add.at(weight, (rows, self.joint_indices.ravel()), self.joint_weights.ravel())
        return weight[:, :joint_count]

    def triangles(self) -> np.ndarray:
        """Fan triangulation for internal queries only, shape (triangle_count, 3), int32."""
        counts = self.face_vertex_counts.astype(np.int64)
        starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
        tri_per_face = np.maximum(counts - 2, 0)
        face_of_tri = np.repeat(np.arange(len(counts)), tri_per_face)
        k = np.arange(tri_per_face.sum()) - np.repeat(np.cumsum(tri_per_face) - tri_per_face, tri_per_face)
        base = starts[face_of_tri]
        fvi = self.face_vertex_indices
        return np.stack([fvi[base], fvi[base + k + 1], fvi[base + k + 2]], axis=1).astype(np.int32)


@dataclass
class Rig:
    """One skeleton binding of a stage: a SkelRoot's skeleton and the meshes it skins."""

    skel_root_path: str
    skeleton: Skeleton
    meshes: list[SkinnedMesh]
    animation_path: str | None
    """Prim path of the bound SkelAnimation, or None when the skeleton only has its rest pose."""
    key_times: list[float] = field(default_factory=list)
    """Time codes at which the animation (or a transform above skeleton or meshes) has samples."""


@dataclass
class Bones:
    """Bones derived from joints, in skeleton space at bind time (see ``warpdeform.rig`` for the rules)."""

    bone_joint: np.ndarray
    """Joint whose frame drives the bone (its proximal joint p), shape (bone_count,), int32."""
    bone_child: np.ndarray
    """Distal joint c, or -1 for the extension bone of a leaf joint, shape (bone_count,), int32."""
    bone_head: np.ndarray
    """Proximal end (joint p), shape (bone_count, 3), float64."""
    bone_tail: np.ndarray
    """Distal end (joint c, or the end of a leaf extension), shape (bone_count, 3), float64."""
    bone_candidate: np.ndarray
    """1 where vertices may bind to the bone, shape (bone_count,), int32. Zero-length bones are 0."""
    bone_name: list[str]

    @property
    def bone_count(self) -> int:
        return int(self.bone_joint.shape[0])

    @property
    def bone_length(self) -> np.ndarray:
        return np.linalg.norm(self.bone_tail - self.bone_head, axis=1)

    def attachment_points(self, vertex_bone: np.ndarray, vertex_t: np.ndarray) -> np.ndarray:
        """Attachment points a = p + t (c - p) on the bind-pose bones: the one host implementation.

        Args:
            vertex_bone: bone per vertex, (vertex_count,) int.
            vertex_t: t per vertex, (vertex_count,), any float type (computed in float64).

        Returns:
            (vertex_count, 3) float64, skeleton space.
        """
        vertex_bone = np.asarray(vertex_bone)
        head = self.bone_head[vertex_bone]
        return head + np.asarray(vertex_t, np.float64)[:, None] * (self.bone_tail[vertex_bone] - head)


@dataclass
class BonePose:
    """Bones at one pose, in skeleton space."""

    bone_head: np.ndarray
    """Posed proximal ends p', (bone_count, 3), float64."""
    bone_tail: np.ndarray
    """Posed distal ends c', (bone_count, 3), float64 (a stretched bone has |c' - p'| != |c - p|)."""
    bone_rotation: np.ndarray
    """Rest-to-posed rotation Q_b of each bone, twist included, (bone_count, 4) float64 quaternions (x, y, z, w)."""


BIND_MODES = tuple(m.value for m in BindMode)
"""The values of :class:`BindMode`, in order."""
DEFAULT_BIND_MODE = BindMode.REPAIR.value
"""The mode ``bake`` and ``bind`` use unless told otherwise: of the modes that bind no vertex of the
failure rigs to the wrong limb and leave no adjacency violation, the one with the fewest gaps and
flips (docs/BINDING.md)."""


@dataclass
class AttachmentBinding:
    """Per-vertex attachment a = p + t (c - p) and scale vector s = v - a (Toothman & Neff), skeleton space."""

    bones: Bones
    vertex_bone: np.ndarray
    """Bone index per vertex, shape (vertex_count,), int32."""
    vertex_t: np.ndarray
    """Attachment parameter t in [0, 1] per vertex, shape (vertex_count,), float32."""
    vertex_offset: np.ndarray
    """Scale vector s = v - a per vertex, shape (vertex_count, 3), float32."""
    joint_influence: np.ndarray | None = None
    """Influence length L_j per joint (scene units): how far along each adjacent bone joint j's
    smoothing reaches (the poster's p_i as a length; rho = L / bone length). None = computed by
    :func:`warpdeform.binding.default_influence` when a deformer needs it."""

    @property
    def vertex_count(self) -> int:
        return int(self.vertex_bone.shape[0])

    def attachment_points(self) -> np.ndarray:
        """Rest attachment points a = p + t (c - p), (vertex_count, 3) float64, skeleton space."""
        return self.bones.attachment_points(self.vertex_bone, self.vertex_t)

    def rest_points(self) -> np.ndarray:
        """The binding's own rest shape a + s, (vertex_count, 3) float64, skeleton space."""
        return self.attachment_points() + self.vertex_offset


@dataclass
class AttachmentSettings:
    """How attachment deformation treats joints. The defaults are the measured best (docs/JOINTS.md)."""

    smoothing: Smoothing | str = "s2"
    """A :class:`Smoothing`: ``s2`` (symmetric half-angle blend), ``s1`` (one-sided) or ``none`` (rigid bones)."""
    profile: Profile | str = "linear"
    """A :class:`Profile` of the blend across a zone: ``linear`` or ``smoothstep``."""
    split_twist: bool = True
    """Distribute each joint's twist along its parent bone (swing/twist decomposition)."""
    length_adjust: bool = True
    """LA-out: restore the rest distance on the convex side of bent joints (removes the tip)."""
    crease_width: float = 0.25
    """Concave side of a bent joint: keep the flesh unsmoothed (in contact) except in this fraction of
    the zone next to the joint, where it blends into the smooth half rotation. 0 turns it off."""
    concave_clamp: bool = False
    """LA-in: shorten concave-side scale vectors that cross the joint's bisector plane."""
    squash: bool = False
    """Volume-preserving stretch: scale vectors shrink by k^-1/2 when a bone stretches by k."""
    influence: dict[str, float] = field(default_factory=dict)
    """Per-joint influence length overrides (scene units), by joint path or by its last name."""


@dataclass
class JointControls:
    """Animatable per-joint shape controls, applied to the bones each joint drives (all (joint_count,))."""

    thickness: np.ndarray
    """Scale of the scale vectors (1 = as modelled), blended across joints."""
    bulge: np.ndarray
    """Extra relative thickness at the bulge centre (0 = none; 0.2 = 20 % thicker there)."""
    bulge_center: np.ndarray
    """Where along the bone the bulge peaks, t in (0, 1)."""
    bulge_width: np.ndarray
    """Half-width of the bulge in t; kept inside the bone so the ends are untouched."""

    @classmethod
    def neutral(cls, joint_count: int) -> JointControls:
        return cls(
            thickness=np.ones(joint_count, np.float32),
            bulge=np.zeros(joint_count, np.float32),
            bulge_center=np.full(joint_count, 0.5, np.float32),
            bulge_width=np.zeros(joint_count, np.float32),
        )
