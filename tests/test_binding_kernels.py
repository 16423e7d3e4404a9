"""Binding-refinement kernels (kernels/binding/) against the slow NumPy references in reference_binding.py.

Rays that graze a triangle edge or end right at the cut-off can go either way in float32; the
references flag those queries as ambiguous and the comparisons skip them (at most AMBIGUOUS_FRACTION).
"""

from __future__ import annotations

import numpy as np
import pytest
import reference_binding as ref
import warp as wp
from meshes import chain_skeleton, sphere_mesh
from tolerances import (
    DOUBTFUL_CUT_VERTICES,
    EXACT,
    GAP_CUT_EDGES,
    GAP_RATIO_RTOL,
    KERNEL_ATOL,
    KERNEL_CHAIN_ATOL,
    KERNEL_RTOL,
    MARGIN_ATOL,
    MARGIN_RTOL,
)

from warpdeform.binding import (
    RADIUS_QUANTILE,
    VISIBILITY_EPSILON,
    BindingState,
    MeshTopology,
    Visibility,
    bind,
    binding_report,
    bone_adjacency,
    bone_centre_profile,
    bone_hops,
    bone_open_ends,
    bone_radius_profile,
    build_bones,
    cap_side_branches,
    side_branch_children,
)
from warpdeform.binding.envelope import (
    CENTRE_CONSISTENCY,
    CENTRE_CONSISTENT_BINS,
    CENTRE_CONSISTENT_OFFSET,
    CENTRE_EXTEND_SIBLING_ANGLE,
    CENTRE_MIN_OCTANTS,
    CENTRE_MIN_OFFSET,
    CENTRE_MIN_SAMPLES,
    CENTRE_ROUNDNESS,
    CENTRE_SIBLING_ANGLE,
    OPEN_HEAD_BACKWARD_ANGLE,
    SIDE_BRANCH_BINS,
)
from warpdeform.binding.state import FAR_VISIBLE_RATIO
from warpdeform.device import launch_range, resolve_device, to_device
from warpdeform.kernels.binding.envelope import circle_octant
from warpdeform.kernels.binding.projection import RANKED_BONES
from warpdeform.kernels.binding.refine import smooth_attachments_kernel
from warpdeform.kernels.records import RADIUS_BINS
from warpdeform.rigs import armpit, creature, issue9_body, multi_component
from warpdeform.types import Bones

AMBIGUOUS_FRACTION = 0.05
"""Queries allowed to be skipped as ambiguous (grazing rays, float32 near-ties)."""



def _coarse_armpit():
    """R4 at a coarse grid, its vertices jittered by 1 % of a cell: marching-cubes edges lie in grid
    planes, and rays perpendicular to the axis-aligned torso bone would run inside them, along mesh
    edges, where any two ray casters may disagree."""
    rig = armpit(spacing=0.19)
    rig.points = rig.points + np.random.default_rng(0).uniform(-0.0019, 0.0019, rig.points.shape)
    return rig


@pytest.fixture(scope="module", params=["armpit", "multi-component"])
def scene(request):
    rig = _coarse_armpit() if request.param == "armpit" else multi_component()
    skeleton = rig.skeleton()
    topology = MeshTopology.build(len(rig.points), rig.triangles)
    face_component, vertex_component = ref.components(len(rig.points), rig.triangles)
    return rig, skeleton, topology, face_component, vertex_component


def _state(rig, skeleton, topology, device):
    device = resolve_device(device)
    visibility = Visibility(rig.points, topology, device)
    bones, tolerance = build_bones(rig.points, skeleton, sees=visibility.sees, device=device)
    return BindingState(rig.points, skeleton, bones, tolerance, topology, visibility), bones, tolerance


def _queries(rig, count, seed):
    return np.random.default_rng(seed).choice(len(rig.points), size=min(count, len(rig.points)), replace=False)


def test_visibility_matches_reference(device, scene):
    """Verify sees_vertex (through check_visibility_kernel) equals brute-force ray casting against the
    vertex's own component, from attachments on every bone, with both outcomes present."""
    rig, skeleton, topology, face_component, vertex_component = scene
    state, bones, _ = _state(rig, skeleton, topology, device)
    vertices = _queries(rig, 300, 1)
    origins, targets = [], []
    for b in np.nonzero(bones.bone_candidate)[0]:
        for i in vertices:
            a, _ = ref.closest_point_on_segment(rig.points[i], bones.bone_head[b], bones.bone_tail[b])
            origins.append(a)
            targets.append(i)
    origins, targets = np.array(origins), np.array(targets)
    got = state.visibility.sees(origins, targets)
    expected = [ref.sees_vertex(rig.points, rig.triangles, face_component, vertex_component, o, i, VISIBILITY_EPSILON)
                for o, i in zip(origins, targets, strict=True)]
    visible = np.array([e[0] for e in expected], bool)
    clear = ~np.array([e[1] for e in expected], bool)
    assert clear.mean() >= 1 - AMBIGUOUS_FRACTION
    assert visible[clear].any()
    if rig.name == "armpit":
        assert (~visible[clear]).sum() > 50  # the arm hides the torso side: the check can fail both ways
    np.testing.assert_array_equal(got[clear], visible[clear])


def test_other_components_do_not_hide():
    """Verify a separate shell between a bone and a vertex does not hide the vertex (the sphere inside the
    upper arm of R6), while testing against every face would."""
    rig = multi_component()
    topology = MeshTopology.build(len(rig.points), rig.triangles)
    visibility = Visibility(rig.points, topology, resolve_device("cpu"))
    _, vertex_component = ref.components(len(rig.points), rig.triangles)
    body = np.nonzero((vertex_component == vertex_component[0]) & (np.abs(rig.points[:, 0] + 2.0) < 0.05))[0]
    origins = np.column_stack([rig.points[body, 0], np.zeros(len(body)), np.zeros(len(body))])  # on the bone axis
    assert visibility.sees(origins, body).all()
    every_face = np.zeros(len(rig.triangles), np.int64)
    hidden = [not ref.sees_vertex(rig.points, rig.triangles, every_face, np.zeros(len(rig.points), np.int64), o, i,
                                  VISIBILITY_EPSILON)[0] for o, i in zip(origins, body, strict=True)]
    assert all(hidden)


@pytest.mark.parametrize("keep_across_joint", [False, True])
@pytest.mark.parametrize("envelopes", [False, True])
@pytest.mark.parametrize("candidates", [2, "all"])
def test_visible_projection_matches_reference(device, scene, envelopes, candidates, keep_across_joint):
    """Verify project_visible_bone_kernel equals the reference: the best-scoring visible bone among the
    best ``candidates``, plain distance or envelope distance, and its margin. (With fewer candidates than
    bones, bones tied at a shared joint can fall either side of the cut in float32; the references
    flag those.)"""
    rig, skeleton, topology, face_component, vertex_component = scene
    state, bones, tolerance = _state(rig, skeleton, topology, device)
    count = bones.bone_count if candidates == "all" else candidates
    state.candidate_bones = count
    radius = np.zeros((bones.bone_count, int(RADIUS_BINS)))
    centre = np.zeros((bones.bone_count, int(RADIUS_BINS), 3))
    if envelopes:
        radius = np.random.default_rng(3).uniform(0.2, 1.2, radius.shape)
        state.set_radius(radius)
        centre = np.random.default_rng(13).uniform(-0.3, 0.3, centre.shape)
        state.set_centre(centre)
    state.project(keep_across_joint=keep_across_joint)
    open_end = state.open_end_host
    if not envelopes:
        open_end = np.zeros_like(open_end)
    vertices = _queries(rig, 250, 2)
    expected = ref.project_visible(rig.points[vertices], bones.bone_head, bones.bone_tail, radius, open_end,
                                   bones.bone_candidate, count, tolerance,
                                   lambda a, k: ref.sees_vertex(rig.points, rig.triangles, face_component,
                                                                vertex_component, a, vertices[k], VISIBILITY_EPSILON),
                                   ref.bone_adjacency(bones.bone_joint, bones.bone_child) if keep_across_joint else None,
                                   centre, bones.bone_joint, bones.bone_child, FAR_VISIBLE_RATIO)
    bone, t, attach, visible, margin, ambiguous = expected
    clear = ~ambiguous
    assert clear.mean() >= 1 - AMBIGUOUS_FRACTION
    _assert_projection(state, vertices, clear, bone, t, attach, visible, margin)


def _assert_projection(state, vertices, clear, bone, t, attach, visible, margin) -> None:
    """The state's projection of ``vertices`` equals the reference's where the reference is ``clear``."""
    np.testing.assert_array_equal(state.vertex_bone.numpy()[vertices][clear], bone[clear])
    np.testing.assert_array_equal(state.vertex_visible.numpy()[vertices][clear], visible[clear])
    np.testing.assert_allclose(state.vertex_t.numpy()[vertices][clear], t[clear], rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    np.testing.assert_allclose(state.attach.numpy()[vertices][clear], attach[clear], rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    finite = clear & (margin < 1e30)
    np.testing.assert_allclose(state.vertex_margin.numpy()[vertices][finite], margin[finite], rtol=MARGIN_RTOL,
                               atol=MARGIN_ATOL)


def test_visible_projection_ranks_past_its_first_pass(device):
    """Verify project_visible_bone_kernel equals the reference where the chosen bone lies past the bones its
    first pass ranks (RANKED_BONES): a sphere whose vertices on +x face ten leaf bones behind it (x = -3,
    radii that rank them first, all hidden by the sphere) before the visible bones inside it."""
    points, triangles = sphere_mesh(rings=12, segments=16)
    points = points + np.random.default_rng(2).uniform(-0.003, 0.003, points.shape)  # off the grazing planes
    angle = np.linspace(0.0, 2 * np.pi, 10, endpoint=False)
    tips = np.column_stack([np.full(10, -3.0), 0.6 * np.cos(angle), 0.6 * np.sin(angle)])
    skeleton = chain_skeleton(np.concatenate([[[-10.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.5, 0.0, 0.0]], tips]),
                              parents=[-1, 0, 1] + [0] * 10)
    topology = MeshTopology.build(len(points), triangles)
    face_component, vertex_component = ref.components(len(points), triangles)
    rig = type("Scene", (), {"points": points, "triangles": triangles})
    state, bones, tolerance = _state(rig, skeleton, topology, device)
    behind = np.isin(bones.bone_child, np.arange(3, 13))
    assert behind.sum() == 10 and bones.bone_count - 10 >= 2 and RANKED_BONES < 10
    radius = np.where(behind[:, None], 8.0 + 0.1 * np.arange(bones.bone_count)[:, None], 0.0) * np.ones(int(RADIUS_BINS))
    centre = np.zeros((bones.bone_count, int(RADIUS_BINS), 3))
    state.candidate_bones = bones.bone_count
    state.set_radius(radius)
    state.project(keep_across_joint=False)
    vertices = np.flatnonzero(points[:, 0] > 0.4)
    expected = ref.project_visible(points[vertices], bones.bone_head, bones.bone_tail, radius, state.open_end_host,
                                   bones.bone_candidate, bones.bone_count, tolerance,
                                   lambda a, k: ref.sees_vertex(points, triangles, face_component, vertex_component, a,
                                                                vertices[k], VISIBILITY_EPSILON),
                                   None, centre)
    bone, t, attach, visible, margin, ambiguous = expected
    clear = ~ambiguous
    assert clear.mean() >= 1 - AMBIGUOUS_FRACTION
    assert (visible[clear] == 1).all() and not behind[bone[clear]].any()
    ranks = [_rank(points[i], bones, radius, centre, state.open_end_host, b) for i, b in zip(vertices, bone, strict=True)]
    assert min(ranks) >= 10  # every choice lies past the first pass's ranking
    _assert_projection(state, vertices, clear, bone, t, attach, visible, margin)


def test_visible_projection_on_many_bones_matches_reference(device):
    """Verify project_visible_bone_kernel equals the reference with envelopes on a 51-joint creature, where
    its first pass ranks eight bones and leaves the others unscored when they cannot beat the eighth."""
    rig = creature(0.14)
    rig.points = rig.points + np.random.default_rng(1).uniform(-0.0014, 0.0014, rig.points.shape)  # see _coarse_armpit
    skeleton = rig.skeleton()
    topology = MeshTopology.build(len(rig.points), rig.triangles)
    face_component, vertex_component = ref.components(len(rig.points), rig.triangles)
    state, bones, tolerance = _state(rig, skeleton, topology, device)
    assert bones.bone_count > 2 * RANKED_BONES
    rng = np.random.default_rng(31)
    # Radii up to 3 units (the creature is 7 across) reorder the bones far from their distances, so the
    # eighth ranked and the bones left unscored are decided by the envelopes, not by plain distance.
    radius = rng.uniform(0.0, 3.0, (bones.bone_count, int(RADIUS_BINS)))
    centre = rng.uniform(-0.3, 0.3, (bones.bone_count, int(RADIUS_BINS), 3))
    state.set_radius(radius)
    state.set_centre(centre)
    state.project(keep_across_joint=True)
    vertices = _queries(rig, 150, 8)
    bone, t, attach, visible, margin, ambiguous = ref.project_visible(
        rig.points[vertices], bones.bone_head, bones.bone_tail, radius, state.open_end_host, bones.bone_candidate,
        state.candidate_bones, tolerance,
        lambda a, k: ref.sees_vertex(rig.points, rig.triangles, face_component, vertex_component, a, vertices[k],
                                     VISIBILITY_EPSILON),
        ref.bone_adjacency(bones.bone_joint, bones.bone_child), centre, bones.bone_joint, bones.bone_child,
        FAR_VISIBLE_RATIO)
    clear = ~ambiguous
    # Joints shared by three to five bones tie attachments clamped there (equal plain distances), which the
    # reference flags at the candidate cut: more queries are skipped than on the scenes.
    assert clear.sum() >= 100
    _assert_projection(state, vertices, clear, bone, t, attach, visible, margin)


def _rank(v, bones, radius, centre, open_end, chosen) -> int:
    """The place of bone ``chosen`` in vertex ``v``'s ranking of the candidate bones by (envelope score, index)."""
    order = sorted((ref.envelope_score(radius, centre, open_end, b, v,
                                       *ref.closest_point_on_segment(v, bones.bone_head[b], bones.bone_tail[b])), b)
                   for b in np.flatnonzero(bones.bone_candidate))
    return [b for _, b in order].index(chosen)


def test_projection_without_runner_up_binds_the_same(device, scene):
    """Verify a projection that does not look for the runner-up bone (the modes that read no margin) binds
    every vertex as one that does, with envelopes, casting fewer rays."""
    rig, skeleton, topology, _, _ = scene
    rng = np.random.default_rng(41)
    states = [_state(rig, skeleton, topology, device)[0] for _ in range(2)]
    shape = (states[0].bones.bone_count, int(RADIUS_BINS))
    radius, centre = rng.uniform(0.2, 1.2, shape), rng.uniform(-0.3, 0.3, (*shape, 3))
    for state, runner_up in zip(states, (True, False), strict=True):
        state.set_radius(radius)
        state.set_centre(centre)
        state.project(keep_across_joint=True, runner_up=runner_up)
    for name in ("vertex_bone", "vertex_t", "attach", "vertex_visible"):
        np.testing.assert_array_equal(getattr(states[0], name).numpy(), getattr(states[1], name).numpy(), err_msg=name)
    rays = [(state._seen_cache.numpy() >= 0).sum() for state in states]
    assert rays[1] < rays[0]


def test_remembered_rays_leave_projections_exact(device, scene):
    """Verify a projection after earlier ones (whose rays the state remembers per vertex and bone) gives
    the bits a fresh state's projection gives, and that every remembered ray's outcome is the
    brute-force ray cast's from that bone's attachment."""
    rig, skeleton, topology, face_component, vertex_component = scene
    rng = np.random.default_rng(23)
    warm, bones, _ = _state(rig, skeleton, topology, device)
    fresh, _, _ = _state(rig, skeleton, topology, device)
    shape = (bones.bone_count, int(RADIUS_BINS))
    warm.project(keep_across_joint=False)
    warm.set_radius(rng.uniform(0.2, 1.2, shape))
    warm.project(keep_across_joint=True)
    radius, centre = rng.uniform(0.2, 1.2, shape), rng.uniform(-0.3, 0.3, (*shape, 3))
    for state in (warm, fresh):
        state.set_radius(radius)
        state.set_centre(centre)
        state.project(keep_across_joint=True)
    for name in ("vertex_bone", "vertex_t", "attach", "vertex_visible", "vertex_margin"):
        np.testing.assert_array_equal(getattr(warm, name).numpy(), getattr(fresh, name).numpy(), err_msg=name)
    cache = warm._seen_cache.numpy()
    assert (cache[:, 1] >= 0).mean() > 0.5  # most vertices cast two rays or more
    vertices = _queries(rig, 150, 5)
    checked = hidden = 0
    for i in vertices:
        for entry in cache[i][cache[i] >= 0]:
            b, seen = divmod(int(entry), 2)
            a, _ = ref.closest_point_on_segment(rig.points[i], bones.bone_head[b], bones.bone_tail[b])
            visible, ambiguous = ref.sees_vertex(rig.points, rig.triangles, face_component, vertex_component, a, i,
                                                 VISIBILITY_EPSILON)
            if not ambiguous:
                assert seen == visible, (i, b)
                checked += 1
                hidden += seen == 0
    assert checked > 200
    if rig.name == "armpit":
        assert hidden > 10  # remembered outcomes of both kinds


def test_smoothing_kernel_matches_reference(device):
    """Verify one smooth_attachments_kernel step equals the uniform-Laplacian reference, pinned kept."""
    rig = _coarse_armpit()
    topology = MeshTopology.build(len(rig.points), rig.triangles)
    rng = np.random.default_rng(4)
    attach = rng.normal(size=(len(rig.points), 3))
    pinned = rng.uniform(size=len(rig.points)) < 0.3
    device = resolve_device(device)
    out = wp.empty(len(rig.points), dtype=wp.vec3, device=device)
    launch_range(smooth_attachments_kernel, len(rig.points),
                 inputs=[to_device(attach, wp.vec3, device), to_device(pinned.astype(np.int32), wp.int32, device),
                         topology.adjacency(device), 0.5],
                 outputs=[out], device=device)
    rings = [topology.neighbour[topology.neighbour_start[i]:topology.neighbour_start[i + 1]].tolist() for i in range(len(rig.points))]
    np.testing.assert_allclose(out.numpy(), ref.smooth_attachments(attach, pinned, rings, 0.5), rtol=KERNEL_RTOL, atol=KERNEL_ATOL)


def _scrambled(state, bones, rig, seed):
    """A plausible but imperfect binding: visible projection, then a tenth of the vertices moved to a
    random bone (creating adjacency violations for the repair and reprojection to act on)."""
    state.project()
    rng = np.random.default_rng(seed)
    vertex_bone = state.vertex_bone.numpy().copy()
    moved = rng.uniform(size=len(vertex_bone)) < 0.1
    candidates = np.nonzero(bones.bone_candidate)[0]
    vertex_bone[moved] = rng.choice(candidates, size=moved.sum())
    head, tail = bones.bone_head[vertex_bone], bones.bone_tail[vertex_bone]
    axis = tail - head
    t = np.clip(np.einsum("ij,ij->i", rig.points - head, axis) / np.maximum(np.einsum("ij,ij->i", axis, axis), 1e-30), 0, 1)
    state.set_binding(vertex_bone, t)
    return vertex_bone, t


def _rings(topology, n):
    return [topology.neighbour[topology.neighbour_start[i]:topology.neighbour_start[i + 1]].tolist() for i in range(n)]


@pytest.mark.parametrize("switch_bones", [False, True])
def test_reprojection_matches_reference(device, switch_bones):
    """Verify reproject_attachments_kernel equals the reference B1 reprojection (candidate set C, no new
    adjacency violations, visibility from the vertex)."""
    rig = _coarse_armpit()
    skeleton = rig.skeleton()
    topology = MeshTopology.build(len(rig.points), rig.triangles)
    state, bones, _ = _state(rig, skeleton, topology, device)
    vertex_bone, t = _scrambled(state, bones, rig, 5)
    attach = state.attach.numpy().astype(np.float64).copy()
    rng = np.random.default_rng(6)
    smoothed = attach + rng.normal(scale=0.2, size=attach.shape)
    pinned = rng.uniform(size=len(attach)) < 0.3
    state.reproject(to_device(smoothed, wp.vec3, state.device), to_device(pinned.astype(np.int32), wp.int32, state.device),
                    switch_bones)
    face_component, vertex_component = ref.components(len(rig.points), rig.triangles)
    adjacent = ref.bone_adjacency(bones.bone_joint, bones.bone_child)
    bone, t_ref, attach_ref = ref.reproject_attachments(
        rig.points, rig.triangles, face_component, vertex_component, smoothed.astype(np.float32).astype(float), pinned,
        _rings(topology, len(rig.points)), adjacent, bones.bone_head, bones.bone_tail, bones.bone_candidate, switch_bones,
        VISIBILITY_EPSILON, vertex_bone, t, attach)
    changed = (bone != vertex_bone) | (np.abs(t_ref - t) > 1e-6)
    assert changed.any()
    np.testing.assert_array_equal(state.vertex_bone.numpy(), bone)
    np.testing.assert_allclose(state.attach.numpy(), attach_ref, rtol=KERNEL_RTOL, atol=KERNEL_CHAIN_ATOL)


def test_adjacency_repair_matches_reference(device):
    """Verify one repair_adjacency_kernel round equals the reference and leaves fewer violations."""
    rig = _coarse_armpit()
    skeleton = rig.skeleton()
    topology = MeshTopology.build(len(rig.points), rig.triangles)
    state, bones, _ = _state(rig, skeleton, topology, device)
    radius = np.random.default_rng(7).uniform(0.2, 1.0, (bones.bone_count, int(RADIUS_BINS)))
    state.set_radius(radius)
    centre = np.random.default_rng(17).uniform(-0.2, 0.2, (bones.bone_count, int(RADIUS_BINS), 3))
    state.set_centre(centre)
    vertex_bone, t = _scrambled(state, bones, rig, 8)
    attach = state.attach.numpy().astype(np.float64).copy()
    state.repair_adjacency(max_rounds=1)
    face_component, vertex_component = ref.components(len(rig.points), rig.triangles)
    adjacent = ref.bone_adjacency(bones.bone_joint, bones.bone_child)
    bone, _, attach_ref, changed = ref.repair_adjacency(
        rig.points, rig.triangles, face_component, vertex_component, _rings(topology, len(rig.points)), adjacent,
        bones.bone_head, bones.bone_tail, radius, bone_open_ends(bones, skeleton), bones.bone_candidate, VISIBILITY_EPSILON,
        vertex_bone, t, attach, centre, bones.bone_joint)
    assert changed.sum() > 10
    np.testing.assert_array_equal(state.vertex_bone.numpy(), bone)
    np.testing.assert_allclose(state.attach.numpy(), attach_ref, rtol=KERNEL_RTOL, atol=KERNEL_CHAIN_ATOL)
    edges = topology.edges
    before = (~adjacent[vertex_bone[edges[:, 0]], vertex_bone[edges[:, 1]]]).sum()
    after_bone = state.vertex_bone.numpy()
    assert (~adjacent[after_bone[edges[:, 0]], after_bone[edges[:, 1]]]).sum() < before


def test_binding_report_matches_reference(device):
    """Verify measure_binding_edges_kernel (gap ratio, violations, flips) and the invisible count of
    binding_report equal the references on a scrambled binding."""
    rig = _coarse_armpit()
    skeleton = rig.skeleton()
    binding = bind(rig.points, rig.triangles, skeleton, mode="closest", device=device)
    rng = np.random.default_rng(9)
    moved = rng.uniform(size=binding.vertex_count) < 0.05
    binding.vertex_bone[moved] = rng.integers(0, binding.bones.bone_count, moved.sum())
    binding.vertex_t[moved] = rng.uniform(size=moved.sum())
    report = binding_report(binding, rig.points, rig.triangles, device=device)
    bones = binding.bones
    attach = binding.attachment_points()
    edges = MeshTopology.build(len(rig.points), rig.triangles).edges
    gap, violation, flip = ref.binding_edges(edges, rig.points, attach, binding.vertex_bone, binding.vertex_t,
                                             ref.bone_adjacency(bones.bone_joint, bones.bone_child), bones.bone_head, bones.bone_tail)
    assert report.edge_count == len(edges)
    assert report.adjacency_violations == violation.sum() > 0
    assert abs(report.t_flips - flip.sum()) <= max(1, 0.01 * flip.sum()) and flip.sum() > 0  # float32 t
    assert report.gap_fraction == pytest.approx(np.mean(gap > 3.0), abs=GAP_CUT_EDGES / len(edges))
    assert report.gap_max == pytest.approx(gap.max(), rel=GAP_RATIO_RTOL)
    assert report.vertices_per_bone[bones.bone_name[0]] == (binding.vertex_bone == 0).sum()
    face_component, vertex_component = ref.components(len(rig.points), rig.triangles)
    expected = [ref.sees_vertex(rig.points, rig.triangles, face_component, vertex_component, attach[i], i, VISIBILITY_EPSILON)
                for i in range(len(rig.points))]
    hidden = sum(1 for seen, unsure in expected if not seen and not unsure)
    unsure = sum(1 for _, u in expected if u)
    assert hidden > 0 and hidden <= report.invisible <= hidden + unsure


def test_bone_adjacency_matches_reference():
    """Verify bone_adjacency marks exactly the bones that share a joint."""
    rig = _coarse_armpit()
    bones, _ = build_bones(rig.points, rig.skeleton(), device="cpu")
    np.testing.assert_array_equal(bone_adjacency(bones), ref.bone_adjacency(bones.bone_joint, bones.bone_child))


def test_bone_hops_match_reference():
    """Verify bone_hops equals Floyd-Warshall over the bone adjacency on the 50-bone figure, and marks
    bones of two separate skeletons as unreachable (bone_count)."""
    rig = creature(0.08)
    bones, _ = build_bones(rig.points, rig.skeleton(), device="cpu")
    hops = bone_hops(bones)
    np.testing.assert_array_equal(hops, ref.bone_hops(ref.bone_adjacency(bones.bone_joint, bones.bone_child)))
    assert hops.max() > 4
    twin = Bones(bone_joint=np.array([0, 1, 3, 4], np.int32), bone_child=np.array([1, 2, 4, -1], np.int32),
                 bone_head=np.zeros((4, 3)), bone_tail=np.ones((4, 3)), bone_candidate=np.ones(4, np.int32),
                 bone_name=list("abcd"))
    np.testing.assert_array_equal(bone_hops(twin), [[0, 1, 4, 4], [1, 0, 4, 4], [4, 4, 0, 1], [4, 4, 1, 0]])


@pytest.mark.parametrize("name", ["armpit", "multi-component", "degenerate"])
def test_mesh_topology_matches_reference(device, name):
    """Verify the device-built CSR connectivity (kernels/topology.py) equals the obvious Python one, on a
    closed mesh, a multi-component one with a seam, and one with a degenerate triangle and an unused
    vertex."""
    if name == "degenerate":
        points = np.zeros((6, 3))
        triangles = np.array([[0, 1, 2], [2, 1, 3], [3, 3, 1], [0, 2, 4]], np.int32)  # vertex 5 on no face
    else:
        rig = _coarse_armpit() if name == "armpit" else multi_component()
        points, triangles = rig.points, rig.triangles
    topology = MeshTopology.build(len(points), triangles, device)
    face_start, face, neighbour_start, neighbour, edges = ref.mesh_topology(len(points), triangles)
    np.testing.assert_array_equal(topology.face_start, face_start)
    np.testing.assert_array_equal(topology.face, face)
    np.testing.assert_array_equal(topology.neighbour_start, neighbour_start)
    np.testing.assert_array_equal(topology.neighbour, neighbour)
    np.testing.assert_array_equal(topology.edges, edges)


def test_bone_radius_profile_matches_numpy_quantiles(device):
    """Verify the envelope fit (sort kernels and pick_group_quantile_kernel) equals per-bin np.quantile
    over the sampled vertices (bone -1: left out), with the fallbacks (few vertices: the bone's own
    quantile; none: the neighbours' mean)."""
    rig = _coarse_armpit()
    bones, _ = build_bones(rig.points, rig.skeleton(), device="cpu")
    rng = np.random.default_rng(11)
    n = 3000
    vertex_bone = rng.choice([0, 1, 2], size=n, p=[0.6, 0.395, 0.005])  # bone 2: too few per bin; 3, 4: none
    vertex_t = rng.uniform(size=n).astype(np.float32)
    vertex_t[:40] = [0.0, 0.25, 0.5, 0.75, 1.0] * 8  # bin edges
    distance = rng.uniform(0.1, 1.0, size=n).astype(np.float32)
    sampled = vertex_bone.copy()
    sampled[rng.uniform(size=n) < 0.2] = -1  # not sampled: must not count anywhere
    profile = bone_radius_profile(bones, sampled, vertex_t, distance, device=device)
    bins = profile.shape[1]
    for b in range(3):
        mine = sampled == b
        for k in range(bins):
            here = mine & (np.minimum((vertex_t.astype(np.float64) * bins).astype(int), bins - 1) == k)
            expected = np.quantile(distance[here if here.sum() >= 8 else mine].astype(np.float64), RADIUS_QUANTILE)
            assert profile[b, k] == pytest.approx(expected, rel=KERNEL_RTOL)
    adjacent = ref.bone_adjacency(bones.bone_joint, bones.bone_child)
    np.testing.assert_allclose(profile[3], profile[adjacent[3] & (np.arange(bones.bone_count) < 3)].mean(axis=0),
                               rtol=KERNEL_RTOL, atol=EXACT)


def _offset_limb(offset, radius=0.3, length=2.0, count=4000, seed=5):
    """A two-bone chain along x inside a limb (a cylinder of ``radius``) whose axis is ``offset`` (y, z)
    off the bones, with jittered samples on its surface bound to the bone they lie along."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.02, length - 0.02, count)
    angle = rng.uniform(0, 2 * np.pi, count)
    points = np.c_[x, offset[0] + radius * np.cos(angle), offset[1] + radius * np.sin(angle)]
    bones = Bones(bone_joint=np.array([0, 1], np.int32), bone_child=np.array([1, 2], np.int32),
                  bone_head=np.array([[0.0, 0, 0], [1.0, 0, 0]]), bone_tail=np.array([[1.0, 0, 0], [2.0, 0, 0]]),
                  bone_candidate=np.array([1, 1], np.int32), bone_name=["a", "b"])
    vertex_bone = (x >= 1.0).astype(np.int32)
    vertex_t = x - vertex_bone
    attach = np.c_[x, np.zeros(count), np.zeros(count)]
    return points, bones, vertex_bone, vertex_t, attach


@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.03, 0.0), (0.05, 0.0), (0.15, -0.1), (0.0, 0.2)])
def test_bone_centre_profile_finds_the_limb_axis(offset):
    """Verify the cross-section fit finds a limb's axis offset from its bones (the bones sit towards one
    side of the limb, as riggers place femurs), and leaves centres below CENTRE_CONSISTENT_OFFSET radii at
    0 (the limb is straight: its bins agree, so CENTRE_CONSISTENT_OFFSET, not CENTRE_MIN_OFFSET, is the
    floor)."""
    points, bones, vertex_bone, vertex_t, attach = _offset_limb(offset)
    centre = bone_centre_profile(bones, points, vertex_bone, vertex_t, attach)
    expected = np.array([0.0, *offset]) if np.hypot(*offset) >= CENTRE_CONSISTENT_OFFSET * 0.3 else np.zeros(3)
    np.testing.assert_allclose(centre, np.broadcast_to(expected, centre.shape), atol=KERNEL_ATOL)


def test_bone_centre_profile_needs_agreeing_bins_below_the_offset_floor():
    """Verify a centre between CENTRE_CONSISTENT_OFFSET and CENTRE_MIN_OFFSET radii off the bone is used
    only where the bone's bins agree on it: a limb whose axis swings from one side of the bone to the other
    between bins (0.06 either way, radius 0.3: 0.2 r) keeps the axis, as the same limb with the axis 0.06
    to one side everywhere does not."""
    points, bones, vertex_bone, vertex_t, attach = _offset_limb((0.06, 0.0))
    np.testing.assert_allclose(bone_centre_profile(bones, points, vertex_bone, vertex_t, attach)[:, :, 1], 0.06,
                               atol=KERNEL_ATOL)
    swinging = points.copy()
    odd = (np.minimum((vertex_t * int(RADIUS_BINS)).astype(int), int(RADIUS_BINS) - 1) % 2) == 1
    swinging[odd, 1] -= 0.12
    assert not bone_centre_profile(bones, swinging, vertex_bone, vertex_t, attach).any()


def test_bone_centre_profile_refuses_partial_and_unround_sections():
    """Verify the gates: half a cross-section (an arc: too few sectors), a square section (not round),
    too few samples and bones leaving one joint side by side keep the axis (centre 0)."""
    points, bones, vertex_bone, vertex_t, attach = _offset_limb((0.15, 0.0))
    angle = np.arctan2(points[:, 2], points[:, 1] - 0.15)
    half = vertex_bone.copy()
    half[angle > 0] = -1  # only one side of the limb sampled
    assert not bone_centre_profile(bones, points, half, vertex_t, attach).any()
    square = points.copy()
    side = np.random.default_rng(2).integers(0, 4, len(points))
    u = np.random.default_rng(3).uniform(-0.3, 0.3, len(points))
    square[:, 1] = 0.15 + np.choose(side, [u, u, np.full_like(u, 0.3), np.full_like(u, -0.3)])
    square[:, 2] = np.choose(side, [np.full_like(u, 0.3), np.full_like(u, -0.3), u, u])
    assert not bone_centre_profile(bones, square, vertex_bone, vertex_t, attach).any()
    few = np.full_like(vertex_bone, -1)
    few[:CENTRE_MIN_SAMPLES - 1] = 0
    assert not bone_centre_profile(bones, points, few, vertex_t, attach).any()
    # Two bones leaving one joint side by side (fingers from a palm) share one cross-section.
    branching = Bones(bone_joint=np.array([0, 0], np.int32), bone_child=np.array([1, 2], np.int32),
                      bone_head=np.array([[0.0, 0, 0], [0.0, 0, 0]]), bone_tail=np.array([[1.0, 0, 0], [2.0, 0.1, 0]]),
                      bone_candidate=bones.bone_candidate, bone_name=bones.bone_name)
    assert not bone_centre_profile(branching, points, vertex_bone, vertex_t, attach).any()


def test_bone_centre_profile_matches_reference(device):
    """Verify the vectorised fit equals a per-bin least-squares circle reference on a real binding: the
    plain visible projection of issue 9's body, whose femurs and humeri sit off-centre."""
    rig = issue9_body(0.12)
    skeleton = rig.skeleton()
    state, bones, _ = _state(rig, skeleton, MeshTopology.build(len(rig.points), rig.triangles, device), device)
    state.project()
    vertex_bone, vertex_t, offset = state.host()
    attach = rig.points - offset
    centre = bone_centre_profile(bones, rig.points, vertex_bone, vertex_t, attach)
    side = ref.side_branches(bones.bone_head, bones.bone_tail, bones.bone_candidate, bones.bone_joint,
                             bones.bone_child, CENTRE_SIBLING_ANGLE)
    assert len(side) == 2  # the clavicles: no centre
    expected = ref.circle_centres(rig.points, bones.bone_head, bones.bone_tail, bones.bone_candidate, bones.bone_joint,
                                  vertex_bone, vertex_t, attach, int(RADIUS_BINS), CENTRE_MIN_SAMPLES,
                                  CENTRE_MIN_OCTANTS, CENTRE_ROUNDNESS, CENTRE_MIN_OFFSET, CENTRE_SIBLING_ANGLE,
                                  bones.bone_child, CENTRE_EXTEND_SIBLING_ANGLE,
                                  (CENTRE_CONSISTENT_OFFSET, CENTRE_CONSISTENT_BINS, CENTRE_CONSISTENCY), side)
    assert not centre[sorted(side)].any()
    assert np.abs(expected).max() > 0.05  # some bone is off-centre
    np.testing.assert_allclose(centre, expected, atol=KERNEL_ATOL)
    # The extension gave some bins a centre their own samples do not fix.
    fit_only = ref.circle_centres(rig.points, bones.bone_head, bones.bone_tail, bones.bone_candidate, bones.bone_joint,
                                  vertex_bone, vertex_t, attach, int(RADIUS_BINS), CENTRE_MIN_SAMPLES,
                                  CENTRE_MIN_OCTANTS, CENTRE_ROUNDNESS, CENTRE_MIN_OFFSET, CENTRE_SIBLING_ANGLE,
                                  consistent=(CENTRE_CONSISTENT_OFFSET, CENTRE_CONSISTENT_BINS, CENTRE_CONSISTENCY),
                                  no_centre=side)
    extended = np.any(expected != 0, axis=2) & ~np.any(fit_only != 0, axis=2)
    assert extended.any()


def test_bone_centre_profile_extends_a_centre_over_partial_and_empty_bins():
    """Verify a bin that sees only an arc of its limb (one side sampled: too few sectors for a fit of its
    own) and a bin without samples take the centre of the fitted bin beside them, and the child bone
    continuing the chain takes it across the joint, while an arc of another circle (the samples' distances
    from the neighbour's centre spread by more than CENTRE_ROUNDNESS) keeps the axis."""
    points, bones, vertex_bone, vertex_t, attach = _offset_limb((0.15, 0.0))
    angle = np.arctan2(points[:, 2], points[:, 1] - 0.15)
    bins = int(RADIUS_BINS)
    sampled = vertex_bone.copy()
    first = (vertex_bone == 0) & (vertex_t < 1.0 / bins)
    sampled[first & (angle > 0)] = -1  # bone 0's first bin: only an arc
    sampled[vertex_bone == 1] = -1  # bone 1 (continuing bone 0): no samples at all
    centre = bone_centre_profile(bones, points, sampled, vertex_t, attach)
    np.testing.assert_allclose(centre, np.broadcast_to([0.0, 0.15, 0.0], centre.shape), atol=KERNEL_ATOL)
    # Bone 0's first bin on a different, concentric-with-the-bone circle: not the limb's, no centre.
    moved = points.copy()
    arc = first & (angle <= 0)
    moved[arc, 1:] = 0.3 * (points[arc, 1:] - [0.15, 0.0]) / np.linalg.norm(points[arc, 1:] - [0.15, 0.0], axis=1)[:, None]
    moved[arc, 1] -= 0.2
    centre = bone_centre_profile(bones, moved, sampled, vertex_t, attach)
    assert not centre[0, 0].any()
    np.testing.assert_allclose(centre[0, 1:], np.broadcast_to([0.0, 0.15, 0.0], (bins - 1, 3)), atol=KERNEL_ATOL)


@wp.kernel(module="unique", enable_backward=False)
def _octant_kernel(dx: wp.array[wp.float64], dy: wp.array[wp.float64], octant: wp.array[wp.int32]):
    """A test harness for the centre fit's sector function (not product code)."""
    i = wp.tid()
    octant[i] = circle_octant(dx[i], dy[i])


def test_circle_octant_matches_the_arctangent(device):
    """Verify the centre fit's sector test (kernels.binding.envelope.circle_octant, comparisons instead of
    an arctangent) against floor((atan2(dy, dx) + pi) / (pi / 4)) clipped to 7: exactly on 200 000 random
    offsets and on the eight boundary rays and the centre with positive zeros (signed zeros read as +0;
    atan2 sends (-1, -0) to sector 0). Offsets one component of which is below 1e-16 of the other are
    where the two can differ (the arctangent rounds them onto the axis); the fit's samples never sit that
    close to an axis through a fitted centre."""

    def reference(dx, dy):
        return np.minimum(((np.arctan2(dy, dx) + np.pi) / (0.25 * np.pi)).astype(np.int64), 7)

    def octant(dx, dy):
        out = wp.empty(len(dx), dtype=wp.int32, device=device)
        wp.launch(_octant_kernel, dim=len(dx), inputs=[wp.array(dx, dtype=wp.float64, device=device),
                                                       wp.array(dy, dtype=wp.float64, device=device)],
                  outputs=[out], device=device)
        return out.numpy()

    rng = np.random.default_rng(4)
    dx, dy = rng.normal(size=200_000), rng.normal(size=200_000)
    np.testing.assert_array_equal(octant(dx, dy), reference(dx, dy))
    values = np.array([0.0, 1.0, -1.0, 2.5, -2.5])
    bx, by = (grid.ravel() for grid in np.meshgrid(values, values))
    np.testing.assert_array_equal(octant(bx, by), reference(bx, by))


def test_centre_sample_kernels_match_numpy_per_group(device):
    """Verify the centre fit's device steps (``_CentreSamples``: sampling, the stable sort by group, the
    per-group Kasa fit with its RMS and sector count, and the spreads about proposed centres) against a
    per-group NumPy least-squares circle (``np.linalg.lstsq``) and distances, on noisy circles of random
    centre, radius and arc per bin, with unsampled vertices, vertices off their plain bone and t at the
    bone's ends mixed in. Tolerance KERNEL_ATOL on positions, RMS and means (float64 sums)."""
    from warpdeform.binding.envelope import _CentreSamples

    rng = np.random.default_rng(11)
    # Two bones along +x, (0, 0, 0) -> (1, 0, 0) -> (2, 0, 0): a vertex's attachment is (bone + t, 0, 0).
    bins = int(RADIUS_BINS)
    groups = 2 * bins
    count = 4000
    vertex_bone = rng.integers(-1, 2, count).astype(np.int32)
    plain = np.where(rng.random(count) < 0.9, vertex_bone, 1 - np.maximum(vertex_bone, 0)).astype(np.int32)
    vertex_t = rng.random(count).astype(np.float32)
    vertex_t[:40] = 0.0
    vertex_t[40:80] = 1.0
    group = np.maximum(vertex_bone, 0) * bins + np.minimum((vertex_t * bins).astype(int), bins - 1)
    centre = rng.uniform(-0.2, 0.2, (groups, 2))
    radius = rng.uniform(0.1, 0.5, groups)
    arc = rng.uniform(0.5, 2.0, groups) * np.pi  # some bins see only an arc
    angle = rng.random(count) * arc[group]
    r = radius[group] * (1.0 + rng.normal(0.0, 0.02, count))
    x_axis = np.maximum(vertex_bone, 0) + vertex_t
    attach = np.c_[x_axis, np.zeros(count), np.zeros(count)].astype(np.float32)
    # The frame across +x: e1 = x x (world axis least aligned = y) = z, e2 = x x z = -y.
    e1 = np.array([[0.0, 0, 1], [0.0, 0, 1]])
    e2 = np.array([[0.0, -1, 0], [0.0, -1, 0]])
    px, py = centre[group, 0] + r * np.cos(angle), centre[group, 1] + r * np.sin(angle)
    points = attach.astype(np.float64) + px[:, None] * e1[0] + py[:, None] * e2[0]
    sampled = _CentreSamples(wp.array(points, dtype=wp.vec3d, device=device),
                             wp.array(vertex_bone, dtype=wp.int32, device=device),
                             wp.array(plain, dtype=wp.int32, device=device),
                             wp.array(vertex_t, dtype=float, device=device), wp.array(attach, dtype=wp.vec3, device=device),
                             np.array([True, True]), e1, e2, device)
    keep = (vertex_bone >= 0) & (vertex_bone == plain) & (vertex_t > 0) & (vertex_t < 1)
    np.testing.assert_array_equal(sampled.samples, np.bincount(group[keep], minlength=groups))
    circle, rms, octants = sampled.fit_circles()
    for g in range(groups):
        mine = keep & (group == g)
        x, y = px[mine], py[mine]
        (d, e, f), *_ = np.linalg.lstsq(np.c_[x, y, np.ones_like(x)], -(x * x + y * y), rcond=None)
        cx, cy = -d / 2, -e / 2
        rad = np.sqrt(cx * cx + cy * cy - f)
        np.testing.assert_allclose(circle[g], [cx, cy, rad], atol=KERNEL_ATOL)
        residual = np.hypot(x - cx, y - cy) - rad
        assert rms[g] == pytest.approx(np.sqrt(np.mean(residual ** 2)), abs=KERNEL_ATOL)
        sectors = np.minimum(((np.arctan2(y - cy, x - cx) + np.pi) / (0.25 * np.pi)).astype(int), 7)
        assert octants[g] == len(np.unique(sectors))
    assert octants.min() < 8 and octants.max() == 8  # arcs and whole circles both present
    # Spreads about two sets of proposals, half the groups active.
    proposal = rng.uniform(-0.3, 0.3, (2, groups, 3))
    active = rng.random((2, groups)) < 0.5
    mean, deviation = sampled.spread(proposal, active)
    offset = points - attach
    for k in range(2):
        for g in range(groups):
            if not active[k, g]:
                assert mean[k, g] == 0.0 and deviation[k, g] == 0.0
                continue
            distance = np.linalg.norm(offset[keep & (group == g)] - proposal[k, g], axis=1)
            assert mean[k, g] == pytest.approx(distance.mean(), abs=KERNEL_ATOL)
            assert deviation[k, g] == pytest.approx(distance.std(), abs=KERNEL_ATOL)


def test_bone_centre_profile_keeps_a_previous_centre_its_samples_still_lie_on():
    """Verify a bin whose samples no longer fix a centre (only an arc of the limb left, as after a
    projection round took the rest to other bones) keeps the previous round's centre when its samples lie
    on that circle, a wrong previous centre is not kept, and a bin that fits its own centre ignores the
    previous one. Without ``previous`` the arcs give no centre at all (no bin fits, so nothing extends)."""
    points, bones, vertex_bone, vertex_t, attach = _offset_limb((0.15, 0.0))
    angle = np.arctan2(points[:, 2], points[:, 1] - 0.15)
    arc = vertex_bone.copy()
    arc[angle > 0] = -1  # every bin of both bones: one side only
    assert not bone_centre_profile(bones, points, arc, vertex_t, attach).any()
    truth = np.broadcast_to([0.0, 0.15, 0.0], (bones.bone_count, int(RADIUS_BINS), 3))
    kept = bone_centre_profile(bones, points, arc, vertex_t, attach, previous=truth)
    np.testing.assert_allclose(kept, truth, atol=KERNEL_ATOL)
    wrong = np.broadcast_to([0.0, -0.2, 0.0], truth.shape)
    assert not bone_centre_profile(bones, points, arc, vertex_t, attach, previous=wrong).any()
    # Full sections fit their own centre whatever the previous round had.
    own = bone_centre_profile(bones, points, vertex_bone, vertex_t, attach, previous=wrong)
    np.testing.assert_allclose(own, truth, atol=KERNEL_ATOL)


def test_bone_open_ends_closes_a_head_with_a_backward_sibling():
    """Verify bone_open_ends against a per-bone loop on issue 9's body and R4: a head is open when no
    candidate bone ends at its joint and no sibling leaves that joint within OPEN_HEAD_BACKWARD_ANGLE of
    the reversed axis; a tail when no candidate bone leaves its joint. Issue 9's two hip connectors leave
    the root pelvis in opposite directions, so their heads are closed, while the spine's (the torso's
    lower cap lies past it) stays open."""
    for rig in (issue9_body(0.12), _coarse_armpit()):
        skeleton = rig.skeleton()
        bones, _ = build_bones(rig.points, skeleton)
        got = bone_open_ends(bones, skeleton)
        for b in range(bones.bone_count):
            u = bones.bone_tail[b] - bones.bone_head[b]
            u = u / np.linalg.norm(u)
            head_open = True
            tail_open = True
            for c in range(bones.bone_count):
                if not bones.bone_candidate[c]:
                    continue
                if bones.bone_child[c] == bones.bone_joint[b]:
                    head_open = False
                if c != b and bones.bone_joint[c] == bones.bone_joint[b]:
                    w = bones.bone_tail[c] - bones.bone_head[c]
                    if np.dot(u, w / np.linalg.norm(w)) <= -np.cos(np.radians(OPEN_HEAD_BACKWARD_ANGLE)):
                        head_open = False
                if bones.bone_child[b] >= 0 and bones.bone_joint[c] == bones.bone_child[b]:
                    tail_open = False
                if bones.bone_child[b] < 0:
                    tail_open = True
            assert got[b] == int(head_open) | (int(tail_open) << 1), bones.bone_name[b]
    rig = issue9_body(0.12)
    bones, _ = build_bones(rig.points, rig.skeleton())
    got = bone_open_ends(bones, rig.skeleton())
    named = dict(zip(bones.bone_name, got, strict=True))
    assert named["pelvis -> pelvis/hipL"] & 1 == 0 and named["pelvis -> pelvis/hipR"] & 1 == 0
    assert named["pelvis -> pelvis/spine"] & 1 == 1


def test_cap_side_branches_matches_reference():
    """Verify cap_side_branches against the reference on issue 9's body (the clavicles leave the chest
    beside the neck bone, which continues the spine): every bin of the clavicles (SIDE_BRANCH_BINS, all
    since issue 9's fourth session) is capped at the upper arm's first-bin radius, every other envelope
    is unchanged, and R4's chest (no bone continues the spine there) caps nothing."""
    rig = issue9_body(0.12)
    bones, _ = build_bones(rig.points, rig.skeleton())
    radius = np.random.default_rng(3).uniform(0.1, 0.6, (bones.bone_count, int(RADIUS_BINS)))
    capped = cap_side_branches(bones, radius)
    expected = ref.cap_side_branches(bones.bone_head, bones.bone_tail, bones.bone_candidate, bones.bone_joint,
                                     bones.bone_child, radius, CENTRE_SIBLING_ANGLE, SIDE_BRANCH_BINS)
    np.testing.assert_allclose(capped, expected, rtol=0, atol=EXACT)
    clavicles = [b for b, name in enumerate(bones.bone_name) if name.endswith(("chest/shoulderL", "chest/shoulderR"))]
    assert len(clavicles) == 2
    changed = np.flatnonzero((capped != radius).any(axis=1))
    assert set(changed) <= set(clavicles) and len(changed) > 0
    assert SIDE_BRANCH_BINS == int(RADIUS_BINS)
    arms = [b for b, name in enumerate(bones.bone_name) if name.endswith(("shoulderL/elbowL", "shoulderR/elbowR"))]
    for clavicle, arm in zip(clavicles, arms, strict=True):
        np.testing.assert_array_equal(capped[clavicle], np.minimum(radius[clavicle], radius[arm, 0]))
    assert sorted(side_branch_children(bones)) == sorted(clavicles)
    r4 = armpit(spacing=0.12)
    r4_bones, _ = build_bones(r4.points, r4.skeleton())
    r4_radius = np.random.default_rng(4).uniform(0.1, 0.6, (r4_bones.bone_count, int(RADIUS_BINS)))
    np.testing.assert_array_equal(cap_side_branches(r4_bones, r4_radius), r4_radius)


def _centred_distance(centre, vertex_bone, vertex_t, offset):
    """|v - a - c_b(t)| per vertex from the reference interpolation of the fitted centres."""
    return np.array([np.linalg.norm(offset[i] - ref.envelope_centre(centre, vertex_bone[i], vertex_t[i]))
                     for i in range(len(offset))])


def test_fit_envelopes_samples_vertices_on_their_plain_bone(device):
    """Verify the envelope fit of a binding state (centres, measure_envelope_samples_kernel, then the
    profile) equals the centres and the profile of the NumPy distances |v - a - c(t)| of the vertices
    whose bone is still the one of the first (plain) fit, less those clamped past an open end (the caps
    beyond the leaves), and that a vertex moved to another bone is left out of both bones, the side
    branches' envelopes capped (cap_side_branches). Issue 9's body, so that some centres are off the
    bones."""
    rig = issue9_body(0.12)
    skeleton = rig.skeleton()
    state, bones, _ = _state(rig, skeleton, MeshTopology.build(len(rig.points), rig.triangles, device), device)
    state.project()
    state.fit_envelopes()
    plain_bone, vertex_t, vertex_offset = state.host()
    np.testing.assert_allclose(state.centre_host, bone_centre_profile(bones, rig.points, plain_bone, vertex_t,
                                                                      rig.points - vertex_offset), atol=KERNEL_ATOL)
    assert np.abs(state.centre_host).max() > 0.05
    distance = _centred_distance(state.centre_host, plain_bone, vertex_t, vertex_offset)
    open_end = state.open_end_host[plain_bone]
    past_open = ((vertex_t <= 0) & ((open_end & 1) != 0)) | ((vertex_t >= 1) & ((open_end & 2) != 0))
    assert past_open.any()
    inside = np.where(past_open, -1, plain_bone)
    expected = cap_side_branches(bones, bone_radius_profile(bones, inside, vertex_t, distance, device=device))
    assert state.radius_host.any()
    np.testing.assert_allclose(state.radius_host, expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    with_caps = cap_side_branches(bones, bone_radius_profile(bones, plain_bone, vertex_t, distance, device=device))
    assert np.abs(state.radius_host - with_caps).max() > KERNEL_ATOL + KERNEL_RTOL * np.abs(with_caps).max()
    # Move a third of bone 0's vertices onto bone 1 (a far-away bone inflates nothing now).
    moved_bone = plain_bone.copy()
    on_first = np.flatnonzero(plain_bone == plain_bone[0])
    moved_bone[on_first[::3]] = 1 if plain_bone[0] != 1 else 0
    state.set_binding(moved_bone, vertex_t)
    state.fit_envelopes()
    _, _, offset = state.host()
    sampled = np.where((moved_bone == plain_bone) & ~past_open, moved_bone, -1)
    distance = _centred_distance(state.centre_host, moved_bone, vertex_t, offset)
    expected = cap_side_branches(bones, bone_radius_profile(bones, sampled, vertex_t, distance, device=device))
    np.testing.assert_allclose(state.radius_host, expected, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
    every = bone_radius_profile(bones, moved_bone, vertex_t, distance, device=device)
    # Sampling the moved vertices too gives a profile the comparison above tells apart.
    assert np.abs(state.radius_host - every).max() > KERNEL_ATOL + KERNEL_RTOL * np.abs(every).max()


def test_laplacian_steps_replay_equals_launching_each_step(device):
    """Verify that ``relax`` (on CUDA a captured graph replayed, on the CPU plain launches) gives exactly
    the field of launching smooth_attachments_kernel step by step, for odd and even counts, twice (the
    second replay reuses the graph)."""
    rig = _coarse_armpit()
    skeleton = rig.skeleton()
    state, _, _ = _state(rig, skeleton, MeshTopology.build(len(rig.points), rig.triangles, device), device)
    rng = np.random.default_rng(9)
    field = rng.normal(size=(len(rig.points), 3))
    pinned = to_device((rng.uniform(size=len(rig.points)) < 0.2).astype(np.int32), wp.int32, state.device)
    steps = state.laplacian_steps(pinned, 0.5)
    for count in (7, 8, 7):
        expected = to_device(field, wp.vec3, state.device)
        scratch = wp.empty_like(expected)
        for k in range(count):
            source, target = (expected, scratch) if k % 2 == 0 else (scratch, expected)
            wp.launch(smooth_attachments_kernel, dim=len(rig.points),
                      inputs=[0, source, pinned, state.mesh, 0.5], outputs=[target], device=state.device)
        reference = scratch if count % 2 else expected
        result = state.relax(steps, count, to_device(field, wp.vec3, state.device))
        np.testing.assert_array_equal(result.numpy(), reference.numpy())


def test_doubtful_flags_match_reference(device):
    """Verify flag_doubtful_vertices_kernel (clamped t at an inner end, runner-up of another limb by the
    envelope score, neighbour on a non-adjacent bone, a seam at a joint's smoothing zone) equals the
    reference on a scrambled closest binding, each flag within DOUBTFUL_CUT_VERTICES vertices (float32
    scores and t at the cuts)."""
    from warpdeform.binding import bone_influence_fractions, joint_parent_bones
    from warpdeform.binding.report import (
        CLAMP_OVERSHOOT,
        DOUBTFUL_KINDS,
        RUNNER_UP_MARGIN,
        bone_inner_ends,
        doubtful_flags,
        report_envelopes,
    )

    rig = _coarse_armpit()
    skeleton = rig.skeleton()
    binding = bind(rig.points, rig.triangles, skeleton, mode="closest", device=device)
    rng = np.random.default_rng(10)
    moved = rng.uniform(size=binding.vertex_count) < 0.05
    binding.vertex_bone[moved] = rng.choice(np.nonzero(binding.bones.bone_candidate)[0], moved.sum())
    binding.vertex_t[moved] = rng.uniform(size=moved.sum())
    bones = binding.bones
    topology = MeshTopology.build(len(rig.points), rig.triangles)
    device = resolve_device(device)
    flags = doubtful_flags(binding, to_device(rig.points, wp.vec3, device), topology, device)
    attach = binding.attachment_points()
    inner = np.zeros(bones.bone_count, np.int32)  # by hand: another candidate bone ends at the head / starts at the tail
    for b in range(bones.bone_count):
        for k in range(bones.bone_count):
            if bones.bone_candidate[k] and k != b:
                inner[b] |= int(bones.bone_child[k] == bones.bone_joint[b]) | (int(bones.bone_joint[k] == bones.bone_child[b]) << 1)
    np.testing.assert_array_equal(bone_inner_ends(bones), inner)
    radius, open_end = report_envelopes(bones, binding.vertex_bone, binding.vertex_t,
                                        np.linalg.norm(rig.points - attach, axis=1), device)
    expected = ref.doubtful_flags(rig.points, attach, binding.vertex_bone, binding.vertex_t,
                                  _rings(topology, len(rig.points)), ref.bone_adjacency(bones.bone_joint, bones.bone_child),
                                  bones.bone_head, bones.bone_tail, bones.bone_candidate, inner, radius, open_end,
                                  CLAMP_OVERSHOOT, RUNNER_UP_MARGIN,
                                  (*bone_influence_fractions(bones, binding.joint_influence),
                                   joint_parent_bones(bones, skeleton), bones.bone_joint, bones.bone_child))
    for name, bit in DOUBTFUL_KINDS.items():
        assert (expected & bit).any(), name
        assert ((flags & bit) != (expected & bit)).sum() <= DOUBTFUL_CUT_VERTICES, name
