"""Parametric capsule-union bodies for binding robustness (issue 9): a torso, two legs, two arms and
optional fingers, with every vertex's limb known by construction and the skeleton placed the way riggers
place it (bones off-centre inside their limb, hip joints level with the bottom of the torso capsule, whose
lower cap reaches between the legs).

The surface is the smooth union (polynomial smooth min, width ``blend``) of one capsule per bone, meshed
by Warp's marching cubes (:func:`warpdeform.rigs.sdf.polygonise`). A vertex's limb is the limb of its
nearest capsule, or -1 where another limb's capsules are within ``blend`` plus half a grid cell (the
fillet, where the union is not the plain minimum and there is no single right answer).

Limbs: 0 torso, 1 left leg, 2 right leg, 3 left arm, 4 right arm (fingers belong to their arm). Left is +x,
y is up, the front is +z.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from warpdeform.arrays import unique_sorted
from warpdeform.rigs.sdf import (
    LabelledRig,
    capsule_distance,
    capsule_union_field,
    joint_paths,
    limb_labels,
    polygonise,
)

__all__ = ["BODY_LIMBS", "ISSUE9", "PAINTINGS", "Body", "BodyParameters", "body", "issue9_body", "random_body", "random_parameters"]

BODY_LIMBS = ["torso", "left leg", "right leg", "left arm", "right arm"]
PAINTINGS = ("bone", "limb")
"""Skin-weight paintings of :meth:`Body.skin_weights`: one joint per bone, one joint per limb."""


@dataclass
class BodyParameters:
    """Proportions and bone placement of a capsule body (lengths in scene units, y up, ground at y = 0).

    Bone offsets are fractions of the limb's radius, ``(outward, forward)``: outward is away from the body
    in the limb's plane (+-x for legs, up-and-out for arms), forward is +z. They move a limb's joints, not
    its flesh.
    """

    torso_radius: float = 0.45
    torso_length: float = 1.5
    """Length of the torso capsule's axis; its bottom end is level with the hip joints."""
    spine_offset: float = -0.3
    """z of the spine's joints as a fraction of the torso radius (negative: towards the back)."""
    leg_radius: float = 0.2
    leg_length: float = 1.75
    """Length of each leg capsule's axis, from the torso's bottom end down."""
    leg_gap: float = 0.1
    """Surface gap between the two legs."""
    leg_offset: tuple = ((0.5, 0.0), (0.5, 0.0))
    """(outward, forward) bone offset of the left and right leg."""
    hip_drop: float = 0.0
    """How far below the torso capsule's bottom end the hip joints sit (0: level with it)."""
    arm_radius: float = 0.14
    arm_length: float = 1.5
    arm_angle: float = 45.0
    """Degrees from hanging straight down: 90 is a T-pose."""
    shoulder_drop: float = 0.1
    """How far below the torso capsule's top end the arms start."""
    shoulder_inset: float = 0.6
    """How far inside the torso's surface the arm capsules start, as a fraction of the arm radius."""
    arm_offset: tuple = ((0.4, 0.0), (0.4, 0.0))
    """(outward, forward) bone offset of the left and right arm."""
    fingers: int = 0
    finger_radius: float = 0.05
    finger_length: float = 0.35
    finger_gap: float = 0.06
    """Surface gap between neighbouring fingers."""
    blend: float = 0.05

    @property
    def height(self) -> float:
        """The body's height (ground to the top of the torso's cap)."""
        return self.leg_length + self.leg_radius + self.torso_length + self.torso_radius


@dataclass
class Body(LabelledRig):
    """A :class:`~warpdeform.rigs.LabelledRig` with its construction: the capsule of each bone, the limb
    each joint roots, and the skin-weight paintings of the issue."""

    parameters: BodyParameters = field(default_factory=BodyParameters)
    spacing: float = 0.05
    height: float = 0.0
    capsules: list = field(default_factory=list)
    """(head, tail, radius) of each capsule, in the order of the smooth union."""
    capsule_limb: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    segment_joint: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    """The joint driving each bone segment (the bones vertices are painted to), (segments,)."""
    segment_head: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    segment_tail: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    limb_root: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    """The joint each limb hangs from (its rotation moves the whole limb), (limbs,); -1 for the torso."""
    limb_joint: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    """The one joint of each limb for the one-joint-per-limb painting (the knee, the elbow, the spine)."""

    def joint(self, leaf: str) -> int:
        """Index of the joint whose path ends in ``leaf`` ("hipL")."""
        return next(j for j, name in enumerate(self.joint_names) if name.split("/")[-1] == leaf)

    def vertex_segment(self) -> np.ndarray:
        """The nearest bone segment of each vertex's own limb (nearest limb in the fillets), (n,)."""
        seg_limb = self.joint_limb[self.segment_joint]
        distance = np.stack([capsule_distance(self.points, h, t, 0.0)
                             for h, t in zip(self.segment_head, self.segment_tail, strict=True)], axis=1)
        limb = self.vertex_limb.copy()
        if (limb < 0).any():
            per_limb = np.stack([np.min([capsule_distance(self.points[limb < 0], *c)
                                         for c, owner in zip(self.capsules, self.capsule_limb, strict=True) if owner == k], axis=0)
                                 for k in range(len(self.limb_names))], axis=1)
            limb[limb < 0] = np.argmin(per_limb, axis=1)
        distance[seg_limb[None, :] != limb[:, None]] = np.inf
        return np.argmin(distance, axis=1)

    def skin_weights(self, painting: str = "bone") -> tuple[np.ndarray, np.ndarray]:
        """Rigid skin weights, one influence per vertex.

        Args:
            painting: ``"bone"``: each vertex weighted to the joint driving the nearest bone of its limb
                (the thigh to the hip, the shin to the knee); ``"limb"``: each limb weighted to one joint
                (the whole leg to the knee, the whole arm to the elbow, the torso to the spine).

        Returns:
            ``(joint_indices (n, 1) int32, joint_weights (n, 1) float32)`` as :class:`warpdeform.types.SkinnedMesh` holds them.
        """
        if painting == "bone":
            joints = self.segment_joint[self.vertex_segment()]
        elif painting == "limb":
            joints = self.limb_joint[self.joint_limb[self.segment_joint[self.vertex_segment()]]]
        else:
            raise ValueError(f"painting must be one of {PAINTINGS}, got {painting!r}")
        return joints.astype(np.int32)[:, None], np.ones((len(joints), 1), np.float32)

    def driving_joints(self, painting: str = "bone") -> np.ndarray:
        """The joints with a non-zero weight in ``painting``, as :func:`warpdeform.binding.driving_joints` finds them."""
        indices, weights = self.skin_weights(painting)
        return unique_sorted(indices[weights != 0.0])


def body(parameters: BodyParameters | None = None, spacing: float = 0.05, name: str = "body") -> Body:
    """Mesh and rig the capsule body of ``parameters`` at marching-cubes ``spacing``.

    Joints: pelvis (root, at the torso capsule's bottom end), spine, chest (at shoulder height), neck
    (leaf); per leg hip, knee, ankle (leaf); per arm shoulder, elbow, wrist (leaf without fingers) and per
    finger a knuckle and a tip (leaf). The joints carry no rotation.
    """
    q = parameters or BodyParameters()
    R = q.torso_radius
    bottom = q.leg_length + q.leg_radius
    top = bottom + q.torso_length
    spine_z = q.spine_offset * R
    joints: list[tuple[str, int, np.ndarray, int]] = []

    def add(leaf, parent, position, limb):
        joints.append((leaf, parent, np.asarray(position, float), limb))
        return len(joints) - 1

    capsules: list[tuple[np.ndarray, np.ndarray, float]] = []
    capsule_limb: list[int] = []
    segments: list[tuple[np.ndarray, np.ndarray, int]] = []

    def capsule(head, tail, radius, limb):
        capsules.append((np.asarray(head, float), np.asarray(tail, float), float(radius)))
        capsule_limb.append(limb)

    def bone(parent, child):
        segments.append((joints[parent][2], joints[child][2], parent))

    shoulder_y = top - q.shoulder_drop
    pelvis = add("pelvis", -1, (0, bottom, spine_z), 0)
    spine = add("spine", pelvis, (0, 0.5 * (bottom + shoulder_y), spine_z), 0)
    chest = add("chest", spine, (0, shoulder_y, spine_z), 0)
    neck = add("neck", chest, (0, top + 0.7 * R, spine_z), 0)
    capsule((0, bottom, 0), (0, top, 0), R, 0)
    for a, b in ((pelvis, spine), (spine, chest), (chest, neck)):
        bone(a, b)
    limb_root, limb_joint = [-1], [spine]
    leg_x = q.leg_radius + 0.5 * q.leg_gap
    for k, (side, sign) in enumerate((("L", 1.0), ("R", -1.0))):
        limb = 1 + k
        outward, forward = q.leg_offset[k]
        offset = q.leg_radius * np.array([sign * outward, 0.0, forward])
        head, down = np.array([sign * leg_x, bottom, 0.0]), np.array([0.0, -1.0, 0.0])
        tail = head + q.leg_length * down
        capsule(head, 0.5 * (head + tail), q.leg_radius, limb)
        capsule(0.5 * (head + tail), tail, q.leg_radius, limb)
        hip = add(f"hip{side}", pelvis, head + offset - (0, q.hip_drop, 0), limb)
        knee = add(f"knee{side}", hip, 0.5 * (head + tail) + offset, limb)
        ankle = add(f"ankle{side}", knee, head + 0.9 * q.leg_length * down + offset, limb)
        bone(pelvis, hip)
        bone(hip, knee)
        bone(knee, ankle)
        segments.append((joints[ankle][2], tail + offset, ankle))
        limb_root.append(hip)
        limb_joint.append(knee)
    theta = np.radians(q.arm_angle)
    for k, (side, sign) in enumerate((("L", 1.0), ("R", -1.0))):
        limb = 3 + k
        along = np.array([sign * np.sin(theta), -np.cos(theta), 0.0])
        out = np.array([sign * np.cos(theta), np.sin(theta), 0.0])
        outward, forward = q.arm_offset[k]
        offset = q.arm_radius * (outward * out + forward * np.array([0.0, 0.0, 1.0]))
        head = np.array([sign * (R - q.shoulder_inset * q.arm_radius), shoulder_y, 0.0])
        elbow_at, tail = head + 0.5 * q.arm_length * along, head + q.arm_length * along
        capsule(head, elbow_at, q.arm_radius, limb)
        capsule(elbow_at, tail, q.arm_radius, limb)
        shoulder = add(f"shoulder{side}", chest, head + offset, limb)
        elbow = add(f"elbow{side}", shoulder, elbow_at + offset, limb)
        wrist = add(f"wrist{side}", elbow, head + 0.9 * q.arm_length * along + offset, limb)
        bone(chest, shoulder)
        bone(shoulder, elbow)
        bone(elbow, wrist)
        if q.fingers:
            pitch = 2 * q.finger_radius + q.finger_gap
            half = 0.5 * (q.fingers - 1) * pitch
            # A palm across the fingers' bases, so that fingers wider than the forearm stay attached.
            across = np.array([0.0, 0.0, half])
            capsule(tail - across, tail + across, max(0.7 * q.arm_radius, 1.2 * q.finger_radius), limb)
            for f in range(q.fingers):
                z = (f - 0.5 * (q.fingers - 1)) * pitch
                base = tail + np.array([0.0, 0.0, z])
                end = base + q.finger_length * along
                capsule(base, end, q.finger_radius, limb)
                knuckle = add(f"finger{side}{f}a", wrist, base, limb)
                tip = add(f"finger{side}{f}b", knuckle, base + 0.5 * q.finger_length * along, limb)
                bone(wrist, knuckle)
                bone(knuckle, tip)
                segments.append((joints[tip][2], end, tip))
        else:
            segments.append((joints[wrist][2], tail + offset, wrist))
        limb_root.append(shoulder)
        limb_joint.append(elbow)

    heads = np.array([c[0] for c in capsules])
    tails = np.array([c[1] for c in capsules])
    radii = np.array([c[2] for c in capsules])
    margin = radii[:, None] + 3 * spacing
    lower = np.minimum(heads - margin, tails - margin).min(axis=0)
    upper = np.maximum(heads + margin, tails + margin).max(axis=0)
    points, triangles = polygonise(None, lower, upper, spacing, grid_field=capsule_union_field(capsules, q.blend))
    capsule_limb_array = np.array(capsule_limb)
    per_limb = [np.min([capsule_distance(points, *c) for c, owner in zip(capsules, capsule_limb, strict=True) if owner == limb], axis=0)
                for limb in range(len(BODY_LIMBS))]
    # Every capsule is smooth-unioned with every other: any two limbs may meet in a fillet.
    band = np.full((len(BODY_LIMBS), len(BODY_LIMBS)), q.blend + 0.5 * spacing)
    labels = limb_labels(per_limb, band)
    parents = np.array([j[1] for j in joints], np.int32)
    joint_limb = np.array([j[3] for j in joints])
    return Body(
        name, points, triangles, joint_paths(parents, [j[0] for j in joints]), parents,
        np.array([j[2] for j in joints]), joint_limb, labels, list(BODY_LIMBS), float(min(q.arm_radius, q.leg_radius)),
        parameters=q, spacing=spacing, height=q.height, capsules=capsules, capsule_limb=capsule_limb_array,
        segment_joint=np.array([s[2] for s in segments]), segment_head=np.array([s[0] for s in segments]),
        segment_tail=np.array([s[1] for s in segments]), limb_root=np.array(limb_root), limb_joint=np.array(limb_joint),
    )


ISSUE9 = BodyParameters(torso_radius=0.5, torso_length=1.3, spine_offset=-0.3, leg_radius=0.375, leg_length=1.725,
                        leg_gap=0.1, leg_offset=((0.6, 0.0), (0.6, 0.0)), arm_radius=0.175, arm_length=1.5,
                        arm_angle=45.0, arm_offset=((0.4, 0.0), (0.4, 0.0)))
"""Issue 9's body: torso r 0.5 (axis 1.3), legs r 0.375 (0.75x, axis 1.725, gap 0.1), arms r 0.175 (0.35x) at
45 degrees, femurs 0.6 and humeri 0.4 of their radius towards the outside of their limb, spine joints 0.3
torso radii towards the back, hip joints level with the bottom of the torso capsule; 3.9 tall."""


def issue9_body(spacing: float = 0.05, *, pose: str = "A", legs_touching: bool = False, fingers: int = 0) -> Body:
    """Issue 9's body (:data:`ISSUE9`) at marching-cubes ``spacing``: 0.032 gives about the issue's 26 k
    vertices, the default 0.05 about 10 k (fast tests).

    ``pose="T"`` puts the arms horizontal, ``legs_touching`` narrows the legs' gap to 0.06 (at least 1.2
    cells), ``fingers`` adds that many fingers r 0.05 to each hand.
    """
    if pose not in ("A", "T"):
        raise ValueError(f"pose must be 'A' or 'T', got {pose!r}")
    q = replace(ISSUE9, arm_angle=45.0 if pose == "A" else 90.0, fingers=fingers,
                leg_gap=max(0.06, 1.2 * spacing) if legs_touching else ISSUE9.leg_gap)
    return body(q, spacing, name="issue9")


def random_parameters(seed: int) -> BodyParameters:
    """A random body of the family: torso r 0.35-0.55, limb radii 0.3-1x (legs) and 0.3-0.65x (arms) the
    torso's, random lengths, leg gaps 0.08-0.4, A-pose (30-60 degrees) or T-pose arms, two to four fingers
    on half of them, bone offsets up to 0.6 of the limb radius outward and +-0.3 forward, hips within
    0.1 torso radii of level."""
    rng = np.random.default_rng(seed)
    R = rng.uniform(0.35, 0.55)
    q = BodyParameters(
        torso_radius=R, torso_length=rng.uniform(1.0, 1.8), spine_offset=rng.uniform(-0.5, 0.0),
        leg_radius=R * rng.uniform(0.3, 1.0), leg_length=rng.uniform(1.4, 2.2), leg_gap=rng.uniform(0.08, 0.4),
        leg_offset=tuple((rng.uniform(0.0, 0.6), rng.uniform(-0.3, 0.3)) for _ in range(2)),
        hip_drop=R * rng.uniform(-0.1, 0.1),
        arm_radius=R * rng.uniform(0.3, 0.65), arm_length=rng.uniform(1.1, 1.9),
        arm_angle=90.0 if rng.uniform() < 0.3 else rng.uniform(30.0, 60.0),
        shoulder_drop=R * rng.uniform(0.0, 0.4), shoulder_inset=rng.uniform(0.3, 1.0),
        arm_offset=tuple((rng.uniform(0.0, 0.6), rng.uniform(-0.3, 0.3)) for _ in range(2)),
        fingers=int(rng.integers(2, 5)) if rng.uniform() < 0.5 else 0, finger_gap=rng.uniform(0.06, 0.12),
    )
    q.finger_radius = max(0.05, 0.3 * q.arm_radius)
    q.finger_length = 2.5 * q.arm_radius + 0.1
    # Keep the hands off the legs: open the arms until the arm capsules clear the leg capsules by 0.1.
    while q.arm_angle < 90.0 and _arm_leg_clearance(q) < 0.1:
        q.arm_angle = min(90.0, q.arm_angle + 5.0)
    return q


def _arm_leg_clearance(q: BodyParameters) -> float:
    theta = np.radians(q.arm_angle)
    bottom = q.leg_length + q.leg_radius
    head = np.array([q.torso_radius - q.shoulder_inset * q.arm_radius, bottom + q.torso_length - q.shoulder_drop, 0.0])
    reach = q.arm_length + (q.finger_length if q.fingers else 0.0)
    samples = head + np.linspace(0, reach, 50)[:, None] * np.array([np.sin(theta), -np.cos(theta), 0.0])
    leg_x = q.leg_radius + 0.5 * q.leg_gap
    return float(capsule_distance(samples, (leg_x, bottom, 0), (leg_x, q.leg_radius, 0), q.leg_radius).min() - q.arm_radius)


def random_body(seed: int, spacing: float = 0.05) -> Body:
    """Body ``seed`` of the randomised family (:func:`random_parameters`), meshed at ``spacing``."""
    return body(random_parameters(seed), spacing, name=f"body{seed}")
