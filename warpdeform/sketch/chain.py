"""Chain selection from a baseline stroke (SKETCH.md 4.1): which joints a pose operation moves.

Three ways, tried in this order by :func:`select_chain`:

- **explicit** (mode C): joint paths given by the document (``options.chain``, or a locked
  ``resolved.chain``); they override everything else.
- **surface** (mode A, default): the stroke samples' surface hits (a
  :class:`~warpdeform.sketch.gbuffer.SurfacePoints` from the G-buffer lookup) -> for each hit the face
  vertex of largest barycentric weight -> the bone it is attached to -> a majority filter over 5 samples
  in stroke order -> the bones visited -> the tree path from the root-most of their proximal joints to the
  deepest of their distal joints (bones skipped where the stroke crossed another part are filled in by
  the path). A leaf's extension bone ends at the leaf joint itself. Falls back to the joints when fewer
  than 30 % of the samples hit, or the bones visited do not lie on one root-to-leaf path.
- **joints** (mode B): the projected joints; for the 3 joints nearest each stroke end (within
  ``max_px``), the tree path of every pair is scored by the mean distance of 64 baseline samples to
  the projected path polyline plus both end distances; the lowest wins.

A monotone chain (a joint and some of its descendants) is returned root side first; ``reversed`` says the
stroke runs from the chain's tip to its root (the caller reverses both strokes, so arc length grows along
the chain as SKETCH.md 4.2.2 assumes). A path through a lowest common ancestor that is neither end (hand
to hand across the chest, SKETCH.md 4.1 B.4) is returned in stroke order, first joint at the stroke's
start, with ``ancestor`` set: :attr:`ChainSelection.sub_chains` splits it there into two monotone chains,
each anchored at the ancestor, which :func:`~warpdeform.sketch.pose.solve_path_pose` solves with the
matching parts of the strokes. Surface selection (mode A) yields such a path when the bones under the
stroke lie on one tree path through their common ancestor; an explicit chain may name one too.

Host NumPy; the per-sample surface query itself is the G-buffer's Warp kernel.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from warpdeform.errors import InputError

__all__ = [
    "SELECT_MODES",
    "ChainSelection",
    "chain_from_names",
    "joint_depths",
    "select_chain",
    "select_chain_joints",
    "select_chain_surface",
    "split_path",
    "tree_path",
]

SELECT_MODES = ("surface", "joints")
"""``options.select`` values (an explicit chain overrides either)."""
MIN_HIT_FRACTION = 0.3
"""Below this fraction of baseline samples on the mesh, surface selection falls back to the joints."""
MAJORITY_WINDOW = 5
"""Samples in the majority filter over bone ids (removes flicker at bone boundaries)."""
END_CANDIDATES = 3
"""Joints tried at each stroke end in mode B."""
SCORE_SAMPLES = 64
"""Baseline samples scored against a candidate chain in mode B."""
END_RUN_COVERAGE = 0.2
"""An end run of the bone sequence is dropped when its samples cover less than this fraction of its bone
(range of the attachment parameter t of their vertices), with another run left: a stroke that starts
exactly on a joint grazes the neighbouring bone's last few vertices (SKETCH.md 4.1 A.4 keeps t at the
first and last samples for this)."""
DEFAULT_MAX_PX = 40.0
"""Mode B rejects end joints farther than this from the stroke's ends, pixels."""


@dataclass
class ChainSelection:
    """A selected chain.

    Attributes:
        joints: (K,) int64 joint indices: a monotone chain root side first, each the parent of the next;
            a split path (``ancestor`` >= 0) in stroke order, up to the ancestor and down again.
        names: their joint paths.
        mode: ``"explicit"``, ``"surface"`` or ``"joints"`` (what selected it).
        reversed: the baseline runs from the chain's tip to its root.
        hit_fraction: fraction of baseline samples that hit the mesh (NaN without a surface query).
        bones: bone ids visited in stroke order after the majority filter (surface mode), else empty.
        fallback: why surface selection fell back to the joints, or None.
        ancestor: for a path through a lowest common ancestor (``joints`` then runs in stroke order, not
            root first), that ancestor's joint index; -1 for a monotone chain.
    """

    joints: np.ndarray
    names: list[str]
    mode: str
    reversed: bool = False
    hit_fraction: float = float("nan")
    bones: list[int] = field(default_factory=list)
    fallback: str | None = None
    ancestor: int = -1

    @property
    def split(self) -> bool:
        """The path goes up to a common ancestor and down again (SKETCH.md 4.1 B.4): solved as two chains."""
        return self.ancestor >= 0

    @property
    def sub_chains(self) -> list[np.ndarray]:
        """The monotone chains to solve, each (K_i,) int64 root side first: ``[joints]`` for a monotone chain;
        for a split path, the part before the ancestor then the part after it, each starting at the ancestor
        (stroke-start side first)."""
        return [self.joints] if not self.split else split_path(self.joints, self.ancestor)


def split_path(path: np.ndarray, ancestor: int) -> list[np.ndarray]:
    """Split a tree path (P,) through ``ancestor`` into its two monotone halves, each (K_i,) int64 starting
    at the ancestor: ``path[:i + 1]`` reversed and ``path[i:]``, ``i`` the ancestor's position."""
    path = np.asarray(path, dtype=np.int64)
    i = int(np.flatnonzero(path == ancestor)[0])
    return [path[: i + 1][::-1].copy(), path[i:].copy()]


def joint_depths(parents: np.ndarray) -> np.ndarray:
    """(J,) tree depth of every joint (roots 0); parents must come before children."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for j, p in enumerate(parents):
        depth[j] = 0 if p < 0 else depth[p] + 1
    return depth


def _ancestors(parents: np.ndarray, joint: int) -> list[int]:
    """``joint`` and its ancestors, from the joint up to its root."""
    path = [int(joint)]
    while parents[path[-1]] >= 0:
        path.append(int(parents[path[-1]]))
    return path


def tree_path(parents: np.ndarray, a: int, b: int) -> tuple[list[int], int]:
    """The skeleton-tree path from joint ``a`` to joint ``b`` (both included) through their lowest common
    ancestor, and that ancestor (-1 when they are in different trees: then the path is empty)."""
    up_a, up_b = _ancestors(parents, a), _ancestors(parents, b)
    common = set(up_b)
    lca = next((j for j in up_a if j in common), -1)
    if lca < 0:
        return [], -1
    return up_a[: up_a.index(lca) + 1] + up_b[: up_b.index(lca)][::-1], lca


def _monotone(parents: np.ndarray, a: int, b: int) -> list[int] | None:
    """The ancestor-to-descendant path between ``a`` and ``b`` (root side first), or None when neither
    is an ancestor of the other."""
    path, lca = tree_path(parents, a, b)
    if lca == a:
        return path
    if lca == b:
        return path[::-1]
    return None


def chain_from_names(names: list[str], joint_names: list[str], parents: np.ndarray, *, field_name: str = "chain"
                     ) -> np.ndarray:
    """Joint indices (K,) of the joint paths ``names`` (a full path, or a last name that is unique), root
    side first (a tip-first list is reversed).

    Raises:
        InputError: an unknown or ambiguous joint, fewer than 2, or not a parent-to-child path; the
            message names ``field_name[i]``.
    """
    by_path = {name: i for i, name in enumerate(joint_names)}
    by_leaf: dict[str, list[int]] = {}
    for i, name in enumerate(joint_names):
        by_leaf.setdefault(name.rsplit("/", 1)[-1], []).append(i)
    chain = []
    for i, name in enumerate(names):
        if name in by_path:
            chain.append(by_path[name])
        elif len(by_leaf.get(name, [])) == 1:
            chain.append(by_leaf[name][0])
        elif name in by_leaf:
            raise InputError(f"{field_name}[{i}]: joint name {name!r} is ambiguous; give its full path")
        else:
            raise InputError(f"{field_name}[{i}]: no joint {name!r} in the skeleton")
    if len(chain) < 2:
        raise InputError(f"{field_name}: expected at least 2 joints (one bone), got {len(chain)}")
    if parents[chain[0]] == chain[1]:
        chain = chain[::-1]
    for i in range(1, len(chain)):
        if parents[chain[i]] != chain[i - 1]:
            raise InputError(f"{field_name}[{i}]: joint {joint_names[chain[i]]!r} is not a child of "
                             f"{joint_names[chain[i - 1]]!r}; give a parent-to-child path")
    return np.asarray(chain, dtype=np.int64)


def _majority(values: np.ndarray, window: int) -> np.ndarray:
    """Sliding-window majority (mode) of integer labels, window centred, clipped at the ends; ties keep
    the sample's own label."""
    half = window // 2
    out = values.copy()
    for i in range(len(values)):
        part = values[max(0, i - half) : i + half + 1]
        labels, counts = np.unique(part, return_counts=True)
        best = counts.max()
        out[i] = values[i] if counts[labels == values[i]][0] == best else labels[np.argmax(counts)]
    return out


def select_chain_surface(surface, bone_joint: np.ndarray, bone_child: np.ndarray, parents: np.ndarray,
                         *, vertex_t: np.ndarray | None = None, min_hit_fraction: float = MIN_HIT_FRACTION):
    """Mode A. The chain under the baseline's surface hits, or a reason why there is none.

    Args:
        surface: a :class:`~warpdeform.sketch.gbuffer.SurfacePoints` of the baseline samples in stroke
            order, looked up with the binding's ``vertex_bone``.
        bone_joint: (bone_count,) proximal joint of every bone (``Bones.bone_joint``).
        bone_child: (bone_count,) distal joint, -1 for a leaf's extension bone (``Bones.bone_child``).
        parents: (J,) parent joint indices.
        vertex_t: (n,) the binding's attachment parameter per vertex; with it, end runs covering less
            than :data:`END_RUN_COVERAGE` of their bone are dropped.

    Returns:
        ``(joints (K,), bones visited in stroke order, hit fraction, None)`` (joints root side first, or in
        stroke order for a path through a common ancestor that is neither end) or
        ``(None, bones, hit fraction, reason)``.
    """
    if surface.face_vertex_bone is None:
        raise InputError("surface selection needs the lookup's vertex_bone (the binding's bone per vertex)")
    count = len(surface.hit)
    hit_fraction = float(np.mean(surface.hit)) if count else 0.0
    if hit_fraction < min_hit_fraction:
        return None, [], hit_fraction, f"{hit_fraction:.0%} of the baseline samples hit the mesh"
    barycentric = surface.barycentric[surface.hit].astype(np.float64)
    weights = np.stack([barycentric[:, 0], barycentric[:, 1], 1.0 - barycentric[:, 0] - barycentric[:, 1]], axis=1)
    heaviest = np.argmax(weights, axis=1)
    rows = np.arange(len(heaviest))
    bone = surface.face_vertex_bone[surface.hit][rows, heaviest].astype(np.int64)
    bone = _majority(bone, MAJORITY_WINDOW)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(bone)) + 1])
    ends = np.concatenate([starts[1:], [len(bone)]])
    runs = [int(bone[a]) for a in starts]
    if vertex_t is not None and len(runs) > 1:
        t = np.asarray(vertex_t, dtype=np.float64)[surface.face_vertex[surface.hit][rows, heaviest]]
        keep = list(range(len(runs)))
        for end in (0, len(runs) - 1):
            part = t[starts[end] : ends[end]]
            if len(keep) > 1 and part.max() - part.min() < END_RUN_COVERAGE:
                keep.remove(end)
        runs = [runs[i] for i in keep]
    visited = list(dict.fromkeys(runs))
    depth = joint_depths(parents)
    proximal = [int(bone_joint[b]) for b in visited]
    distal = [int(bone_child[b]) if bone_child[b] >= 0 else int(bone_joint[b]) for b in visited]
    top = min(proximal, key=lambda j: depth[j])
    bottom = max(distal, key=lambda j: depth[j])
    path = _monotone(parents, top, bottom)
    if path is None or not set(proximal + distal) <= set(path):
        # Not one root-to-leaf path: maybe one tree path up to a common ancestor and down again (hand to hand
        # across the chest, SKETCH.md 4.1 B.4), from an end joint of the first bone to one of the last.
        crossing = _path_through_ancestor(parents, visited, proximal, distal)
        if crossing is None:
            return None, runs, hit_fraction, ("the bones under the stroke do not lie on one root-to-leaf path "
                                              "or one path through a common ancestor")
        return np.asarray(crossing, dtype=np.int64), runs, hit_fraction, None
    if len(path) < 2:
        # Only a leaf's extension bone was hit: pose the bone into the leaf joint instead.
        if parents[path[0]] < 0:
            return None, runs, hit_fraction, "the stroke covers a single joint with no bone"
        path = [int(parents[path[0]]), path[0]]
    return np.asarray(path, dtype=np.int64), runs, hit_fraction, None


def _path_through_ancestor(parents: np.ndarray, visited: list[int], proximal: list[int], distal: list[int]
                           ) -> list[int] | None:
    """The tree path, in stroke order, from an end joint of the first visited bone to an end joint of the
    last, through a lowest common ancestor that is neither end, containing every visited bone's joints
    (the longest such: the stroke's end bones are covered whole); None when there is none."""
    if len(visited) < 2:
        return None
    wanted = set(proximal + distal)
    best = None
    for a in dict.fromkeys((proximal[0], distal[0])):
        for b in dict.fromkeys((proximal[-1], distal[-1])):
            path, lca = tree_path(parents, a, b)
            if lca < 0 or lca in (a, b) or not wanted <= set(path):
                continue
            if best is None or len(path) > len(best):
                best = path
    return best


def _polyline_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """(n,) distance of each of ``points`` (n, 2) to a polyline (m, 2), m >= 2."""
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    t = np.clip(np.einsum("nij,ij->ni", points[:, None, :] - a[None], ab) / length2, 0.0, 1.0)
    closest = a[None] + t[:, :, None] * ab[None]
    return np.min(np.linalg.norm(points[:, None, :] - closest, axis=2), axis=1)


def select_chain_joints(joints_px: np.ndarray, parents: np.ndarray, baseline: np.ndarray, *,
                        max_px: float = DEFAULT_MAX_PX) -> np.ndarray:
    """Mode B: the tree path whose projection best follows the baseline: an ancestor-descendant chain, or a
    path through the two ends' lowest common ancestor (SKETCH.md 4.1 B.3-4).

    Args:
        joints_px: (J, 2) projected joints, pixels (behind-camera joints should be NaN: never chosen).
        parents: (J,) parent joint indices.
        baseline: (M, 2) baseline samples, pixels.
        max_px: end joints farther than this from the stroke's ends are rejected.

    Returns:
        (K,) joint indices: root side first for a monotone chain; in stroke order (first joint nearest the
        stroke's start) for a path through a common ancestor that is neither end.

    Raises:
        InputError: no pair of joints within ``max_px`` of the ends lies in one skeleton tree.
    """
    baseline = np.asarray(baseline, dtype=np.float64)
    distances = {end: np.linalg.norm(joints_px - baseline[index], axis=1) for end, index in (("start", 0), ("end", -1))}
    candidates = {}
    for end, distance in distances.items():
        distance = np.where(np.isfinite(distance), distance, np.inf)
        order = np.argsort(distance, kind="stable")[:END_CANDIDATES]
        candidates[end] = [int(j) for j in order if distance[j] <= max_px]
    picks = baseline[np.linspace(0, len(baseline) - 1, SCORE_SAMPLES).round().astype(int)]
    best, best_score = None, np.inf
    for a in candidates["start"]:
        for b in candidates["end"]:
            if a == b:
                continue
            path = _monotone(parents, a, b)
            if path is None:
                # Up to the lowest common ancestor and down again, kept in stroke order (a first).
                path, lca = tree_path(parents, a, b)
                if lca < 0:
                    continue
            score = float(np.mean(_polyline_distance(picks, joints_px[path])) + distances["start"][a] + distances["end"][b])
            if score < best_score:
                best, best_score = path, score
    if best is None:
        raise InputError(f"baseline: no joint chain has its ends within {max_px:g} px of the stroke's ends "
                         "(draw it along a limb, or give options.chain)")
    return np.asarray(best, dtype=np.int64)


def _stroke_reversed(joints_px: np.ndarray, chain: np.ndarray, baseline: np.ndarray) -> bool:
    """Whether the baseline runs from the chain's tip to its root (SKETCH.md 3.2.6's endpoint test)."""
    root, tip = joints_px[chain[0]], joints_px[chain[-1]]
    same = np.linalg.norm(root - baseline[0]) + np.linalg.norm(tip - baseline[-1])
    swapped = np.linalg.norm(root - baseline[-1]) + np.linalg.norm(tip - baseline[0])
    return bool(swapped < same)


def select_chain(
    joints_px: np.ndarray,
    parents: np.ndarray,
    joint_names: list[str],
    baseline: np.ndarray,
    *,
    select: str = "surface",
    chain: list[str] | None = None,
    surface=None,
    bone_joint: np.ndarray | None = None,
    bone_child: np.ndarray | None = None,
    vertex_t: np.ndarray | None = None,
    max_px: float = DEFAULT_MAX_PX,
    device=None,
) -> ChainSelection:
    """Select the chain a baseline stroke asks for (module docstring: explicit, surface, then joints).

    Args:
        joints_px: (J, 2) the current pose's projected joints, pixels.
        parents: (J,) parent joint indices.
        joint_names: (J,) joint paths.
        baseline: (M, 2) dense baseline samples, pixels, in drawing order.
        select: ``"surface"`` (default) or ``"joints"``.
        chain: explicit joint paths (mode C), overriding ``select``.
        surface: the baseline samples' :class:`~warpdeform.sketch.gbuffer.SurfacePoints` (with
            ``vertex_bone``); required for ``"surface"`` unless it is to fall back at once.
        bone_joint, bone_child: the binding's bones (``Bones.bone_joint``, ``Bones.bone_child``).
        vertex_t: the binding's ``vertex_t`` (end-run trimming, :func:`select_chain_surface`).
        max_px: mode B's end distance limit, pixels.
        device: accepted for API uniformity (the lookup that made ``surface`` ran on it).

    Raises:
        InputError: an unknown explicit joint, an unknown ``select``, or no chain near the stroke.
    """
    parents = np.asarray(parents)
    joints_px = np.asarray(joints_px, dtype=np.float64)
    baseline = np.asarray(baseline, dtype=np.float64)
    if chain is not None:
        crossing = _explicit_crossing(list(chain), joint_names, parents)
        if crossing is not None:
            # A recorded hand-to-hand path (record_chains writes it in stroke order): keep it as given.
            return ChainSelection(crossing[0], [joint_names[j] for j in crossing[0]], "explicit", False,
                                  ancestor=crossing[1])
        joints = chain_from_names(list(chain), joint_names, parents)
        return ChainSelection(joints, [joint_names[j] for j in joints], "explicit",
                              _stroke_reversed(joints_px, joints, baseline))
    if select not in SELECT_MODES:
        raise InputError(f"options.select: {select!r} is not one of {', '.join(SELECT_MODES)}")
    fallback, runs, hit_fraction = None, [], float("nan")
    if select == "surface":
        if surface is None or bone_joint is None or bone_child is None:
            fallback = "no surface query (mesh) available"
        else:
            joints, runs, hit_fraction, fallback = select_chain_surface(surface, bone_joint, bone_child, parents,
                                                                              vertex_t=vertex_t)
            if fallback is None:
                return _selection(joints, joint_names, parents, joints_px, baseline, "surface", hit_fraction, runs)
    joints = select_chain_joints(joints_px, parents, baseline, max_px=max_px)
    return _selection(joints, joint_names, parents, joints_px, baseline, "joints", hit_fraction, runs, fallback)


def _selection(joints: np.ndarray, joint_names: list[str], parents: np.ndarray, joints_px: np.ndarray,
               baseline: np.ndarray, mode: str, hit_fraction: float, runs: list[int], fallback: str | None = None
               ) -> ChainSelection:
    """A :class:`ChainSelection` of a selected tree path: monotone (root first, maybe reversed) or through
    an interior common ancestor (stroke order, never reversed)."""
    _, lca = tree_path(parents, int(joints[0]), int(joints[-1]))
    names = [joint_names[j] for j in joints]
    if lca not in (int(joints[0]), int(joints[-1])):
        return ChainSelection(joints, names, mode, False, hit_fraction, runs, fallback, ancestor=lca)
    return ChainSelection(joints, names, mode, _stroke_reversed(joints_px, joints, baseline), hit_fraction, runs,
                          fallback)


def _explicit_crossing(names: list[str], joint_names: list[str], parents: np.ndarray):
    """``(path (P,) int64, ancestor)`` when the explicit joint paths ``names`` are exactly the tree path
    between their ends through an interior common ancestor; None otherwise (then
    :func:`chain_from_names` validates them as a parent-to-child chain and reports what is wrong)."""
    by_path = {name: i for i, name in enumerate(joint_names)}
    by_leaf: dict[str, list[int]] = {}
    for i, name in enumerate(joint_names):
        by_leaf.setdefault(name.rsplit("/", 1)[-1], []).append(i)
    indices = []
    for name in names:
        if name in by_path:
            indices.append(by_path[name])
        elif len(by_leaf.get(name, [])) == 1:
            indices.append(by_leaf[name][0])
        else:
            return None
    if len(indices) < 3:
        return None
    path, lca = tree_path(parents, indices[0], indices[-1])
    if lca < 0 or lca in (indices[0], indices[-1]) or path != indices:
        return None
    return np.asarray(path, dtype=np.int64), lca
