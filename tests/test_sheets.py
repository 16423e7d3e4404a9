"""Comparison sheets (``compare --sheet``) and binding pictures (``bind --picture``), issue 11 items 2-3.

CPU only and small: the chain stage of tests/meshes.py. The layout and the frame chooser are checked
without rendering; the jobs render through pyvista offscreen (EGL, see PEERS.md section 6).
"""

from __future__ import annotations

import argparse
import copy
import os

import numpy as np
import pytest
from meshes import write_chain_stage

from warpdeform.binding import bind_mesh_with_report, binding_report
from warpdeform.binding.report import GAP_RATIO
from warpdeform.errors import InputError
from warpdeform.pictures.binding import (
    GAP_COLOR,
    VIOLATION_COLOR,
    binding_colors,
    binding_marks,
    draw_marks,
    project_points,
)
from warpdeform.pictures.sheet import choose_frames, compose_sheet, frame_differences, method_table
from warpdeform.usd import SkelStage

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

TIMES = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> str:
    # Bend that grows then shrinks: the methods differ most mid-animation, not at an end.
    folder = tmp_path_factory.mktemp("chain")
    rotations = np.zeros((len(TIMES), 3, 4))
    rotations[..., 3] = 1.0
    angles = [0.0, 0.5, 1.1, 0.8, 1.3, 0.2]
    for i, angle in enumerate(angles):
        rotations[i, 1] = [0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2)]
    return write_chain_stage(folder / "chain.usda", times=TIMES, rotations=rotations)


# ---------------------------------------------------------------------------------------------- parsing


def _compare_parser() -> argparse.ArgumentParser:
    """The real CLI parser, with the sheet options added to ``compare`` unless cli.py already has them."""
    from warpdeform.cli import build_parser
    from warpdeform.jobs.sheet import add_sheet_args

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    if "--sheet" not in sub.choices["compare"]._option_string_actions:
        add_sheet_args(sub.choices["compare"])
    return parser


def _compare_main(argv: list[str]) -> int:
    """``warpdeform compare ... --sheet``: cli.main once it is wired, else the wiring README describes
    (sheet_params before any work, compare, then run_sheet); exit status as main's."""
    from warpdeform import cli

    if "--sheet" in cli.build_parser()._subparsers._group_actions[0].choices["compare"]._option_string_actions:
        return cli.main(argv)
    from warpdeform.jobs import compare
    from warpdeform.jobs.sheet import run_sheet, sheet_params

    try:
        args = _compare_parser().parse_args(argv)
        params = sheet_params(args)
        report = compare(args.input, frames=args.frames, methods=params.methods if params else ("attach",),
                         settings=cli.joint_settings(args))
        if params is not None:
            run_sheet(params, report=report)
    except InputError:
        return 2
    return 0


# ---------------------------------------------------------------------------------------------- frames


def test_choose_frames_picks_largest_difference_with_spacing():
    d = np.array([0.1, 0.9, 0.95, 0.9, 0.2, 0.3, 0.1, 0.5, 0.6, 0.4, 0.1, 0.0])
    # 12 frames, 3 wanted: spacing 12 // 6 = 2 frames. Largest 2 (0.95); 1, 3 too close; 8 (0.6);
    # 7 too close; 5 (0.3) is 3 from 2 and 3 from 8.
    assert choose_frames(d, 3) == [2, 5, 8]
    # A short range has no spacing: the three largest, ties to the earlier frame.
    assert choose_frames([0.5, 0.7, 0.7, 0.1, 0.7], 3) == [1, 2, 4]
    assert choose_frames([0.5, np.nan], 3) == [0, 1]
    assert choose_frames([], 3) == []


def test_frame_differences_is_the_largest_pairwise_vertex_distance():
    rng = np.random.default_rng(3)
    posed = {m: rng.normal(size=(4, 7, 3)) for m in ("attach", "lbs", "dqs")}
    expected = [max(np.linalg.norm(posed[a][f] - posed[b][f], axis=1).max()
                    for a, b in (("attach", "lbs"), ("attach", "dqs"), ("lbs", "dqs"))) for f in range(4)]
    np.testing.assert_allclose(frame_differences(posed), expected)


def test_sheet_shows_the_frames_where_methods_differ_most(chain, tmp_path):
    """run_sheet's default frames against a NumPy ranking of the deformers' own points."""
    from warpdeform.deform import make_deformer, mesh_binding
    from warpdeform.jobs.sheet import run_sheet, sheet_params

    source = SkelStage(chain)
    rig = source.rigs[0]
    mesh = rig.meshes[0]
    binding, _ = mesh_binding(mesh, rig.skeleton, None, device="cpu")
    deformers = {m: make_deformer(m, rig.skeleton, mesh, binding=binding, device="cpu") for m in ("attach", "lbs", "dqs")}
    worst = []
    for t in TIMES:
        pose = source.joint_transforms(0, t)
        points = {}
        for m, deformer in deformers.items():
            deformer.deform(pose, None, source.joint_controls(0, t))
            points[m] = deformer.download().astype(np.float64).copy()
        worst.append(max(np.abs(np.linalg.norm(points[a] - points[b], axis=1)).max()
                         for a in points for b in points if a < b))
    # 6 frames, 3 wanted: spacing 6 // 6 = 1 frame between picks (the chooser's rule).
    ranked = [int(i) for i in np.argsort(-np.asarray(worst), kind="stable")]
    expected = []
    for i in ranked:
        if all(abs(i - j) > 1 for j in expected) and len(expected) < 3:
            expected.append(i)
    for i in ranked:
        if len(expected) < 3 and i not in expected:
            expected.append(i)
    expected_times = [TIMES[i] for i in sorted(expected)]
    assert len(set(expected_times)) == 3

    out = tmp_path / "sheet.png"
    args = _compare_parser().parse_args(["compare", chain, "--sheet", str(out), "--sheet-cell", "160x120"])
    result = run_sheet(sheet_params(args))
    assert result["frames"] == expected_times
    np.testing.assert_allclose(result["differences"], [worst[TIMES.index(t)] for t in expected_times], rtol=1e-4)
    from PIL import Image

    image = np.asarray(Image.open(out).convert("RGB"))
    assert [image.shape[1], image.shape[0]] == result["size"]
    assert [p.name for p in tmp_path.iterdir()] == ["sheet.png"]  # no temporary left behind


# ---------------------------------------------------------------------------------------------- layout


def test_sheet_layout_cells_and_tables():
    rows, columns, w, h = 3, 3, 90, 60
    colors = [[(20 + 70 * r, 30 + 60 * c, 200) for c in range(columns)] for r in range(rows)]
    cells = [[np.full((h, w, 3), colors[r][c], np.uint8) for c in range(columns)] for r in range(rows)]
    tables = [[("Tube (10 points)", ""), ("whole-mesh volume change, min", f"-{c}.00%"), ("max bulge", "0.1")]
              for c in range(columns)]
    sheet = compose_sheet(cells, title="chain.usda", subtitle="frames 1, 2, 3", column_titles=["attach", "lbs", "dqs"],
                          row_titles=["t = 1", "t = 2", "t = 3"], tables=tables)
    image, layout = sheet.image, sheet.layout
    assert image.shape == (layout.height, layout.width, 3)
    assert layout.width == columns * w + (columns + 1) * layout.gap
    for r in range(rows):
        for c in range(columns):
            x0, y0, x1, y1 = layout.cell_box(r, c)
            assert (x1 - x0, y1 - y0) == (w, h)
            # The row title sits in the top-left corner; the rest of the cell is the cell untouched.
            np.testing.assert_array_equal(image[y0 + h // 2:y1, x0:x1], cells[r][c][h // 2:])
    for c in range(columns):
        x0, y0, x1, y1 = layout.table_box(c)
        assert y0 >= layout.cell_box(rows - 1, c)[3] and y1 == layout.height
        region = image[y0:y1, x0:x1]
        assert (region.min(axis=2) < 128).sum() > 50, f"no table text under column {c}"
        x0, y0, x1, y1 = layout.header_box(c)
        assert (image[y0:y1, x0:x1].min(axis=2) < 128).any(), f"no method name over column {c}"
    assert (image[:layout.title_height].min(axis=2) < 128).any()
    with pytest.raises(ValueError):
        compose_sheet([cells[0], cells[1][:2]], title="", column_titles=["a"] * 3, row_titles=["1", "2"], tables=tables)


def test_method_table_follows_compare_report():
    report = {"meshes": [{"path": "/Rig/Tube", "points": 10, "binding": "repair", "methods": {
        "attach": {"summary": {"volume_change_min": -1.5, "same_side_max": 3, "bulge_max": float("nan")},
                   "worst_zone": {"joint": "j0/j1", "time": 2.0}}}}]}
    lines = dict(method_table(report, "attach"))
    assert lines["whole-mesh volume change, min"] == "-1.50%"
    assert lines["new same-side intersecting pairs (folds), max"] == "3"
    assert lines["max bulge d'/d - 1 in zones"] == "-"
    assert lines["worst zone"] == "j1 at 2"
    assert method_table(report, "dqs") == []


# ---------------------------------------------------------------------------------------------- options


@pytest.mark.parametrize("extra", [
    ["--sheet", "{dir}/sheet.jpg"],                                   # not a PNG
    ["--sheet", "{dir}/sheet.png", "--methods", "attach"],            # one method: nothing to compare
    ["--sheet", "{dir}/missing/sheet.png"],                           # no such folder
    ["--sheet", "{dir}/sheet.png", "--sheet-cell", "12"],             # not WxH
    ["--sheet", "{dir}/sheet.png", "--sheet-frames", "1,,3"],         # empty frame
    ["--sheet", "{dir}/sheet.png", "--sheet-frames", "1:20"],         # more than 12 rows
    ["--sheet-frames", "1,2"],                                        # sheet option without --sheet
    ["--sheet", "{dir}/exists.png"],                                  # exists, no --force
])
def test_compare_sheet_bad_options_exit_2_nothing_written(chain, tmp_path, extra):
    (tmp_path / "exists.png").write_bytes(b"keep")
    before = sorted(os.listdir(tmp_path))
    argv = ["compare", chain] + [item.format(dir=tmp_path) for item in extra]
    assert _compare_main(argv) == 2
    assert sorted(os.listdir(tmp_path)) == before
    assert (tmp_path / "exists.png").read_bytes() == b"keep"


def test_sheet_frames_option_and_cells_differ(chain, tmp_path):
    """--sheet-frames shows exactly those frames; cells of different frames and methods differ (each
    cell is its own render, not a repeat of the first)."""
    from PIL import Image

    from warpdeform.jobs.sheet import run_sheet, sheet_params

    out = tmp_path / "s.png"
    args = _compare_parser().parse_args(["compare", chain, "--methods", "attach,lbs", "--sheet", str(out),
                                         "--sheet-frames", "1,5", "--sheet-cell", "160x120"])
    result = run_sheet(sheet_params(args))
    assert result["frames"] == [1.0, 5.0]
    image = np.asarray(Image.open(out).convert("RGB"))
    boxes = result["cell_boxes"]
    assert len(boxes) == 2 and all(len(row) == 2 for row in boxes)
    crop = {(r, c): image[boxes[r][c][1]:boxes[r][c][3], boxes[r][c][0]:boxes[r][c][2]] for r in range(2) for c in range(2)}
    assert all(cell.shape == (120, 160, 3) for cell in crop.values())
    assert np.abs(crop[0, 0].astype(int) - crop[1, 0]).sum() > 1000   # frame 1 vs 5 (attach)
    assert np.abs(crop[1, 0].astype(int) - crop[1, 1]).sum() > 100    # attach vs lbs at the bent frame


# ---------------------------------------------------------------------------------------------- binding


def _bone(bones, joint, child):
    return int(np.nonzero((np.asarray(bones.bone_joint) == joint) & (np.asarray(bones.bone_child) == child))[0][0])


@pytest.fixture(scope="module")
def broken_binding(tmp_path_factory):
    """A four-joint chain bound by ``closest``, then a ring of vertices just past joint 2 moved onto bone
    0 -> 1 (not adjacent to 2 -> 3): adjacency violations and gaps where it meets bone 2 -> 3."""
    path = write_chain_stage(tmp_path_factory.mktemp("broken") / "chain4.usda", joint_x=(0.0, 2.0, 4.0, 6.0))
    source = SkelStage(path)
    rig = source.rigs[0]
    mesh = rig.meshes[0]
    binding, _ = bind_mesh_with_report(mesh, rig.skeleton, mode="closest", device="cpu")
    broken = copy.deepcopy(binding)
    points = np.asarray(mesh.points_skel, np.float64)
    ring = (points[:, 0] > 4.05) & (points[:, 0] < 4.5)
    assert ring.any()
    broken.vertex_bone = broken.vertex_bone.copy()
    broken.vertex_t = broken.vertex_t.copy()
    broken.vertex_bone[ring] = _bone(broken.bones, 0, 1)
    broken.vertex_t[ring] = 1.0
    return broken, points, np.asarray(mesh.triangles()), ring


def test_binding_marks_match_report_and_numpy(broken_binding):
    binding, points, triangles, _ring = broken_binding
    marks = binding_marks(binding, points, triangles, device="cpu")
    report = binding_report(binding, points, triangles, device="cpu")
    assert report.adjacency_violations > 0 and report.gap_fraction > 0
    assert len(marks.violation_edges) == report.adjacency_violations
    assert len(marks.gap_edges) == round(report.gap_fraction * report.edge_count)
    # The report's "neighbour" doubtful vertices are the endpoints of the adjacency violations.
    np.testing.assert_array_equal(marks.violation_vertices, report.doubtful_vertices["neighbour"])

    # Independently, in NumPy: every triangle edge once, bones adjacent when they share a joint.
    edges = np.unique(np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1),
                      axis=0)
    bones = binding.bones
    ends = np.stack([bones.bone_joint, bones.bone_child], axis=1)
    bu, bv = binding.vertex_bone[edges[:, 0]], binding.vertex_bone[edges[:, 1]]
    shares = np.array([len({*ends[a]} & {*ends[b]} - {-1}) > 0 for a, b in zip(bu, bv, strict=True)])
    violation = (bu != bv) & ~shares
    attach = binding.attachment_points()
    ratio = (np.linalg.norm(attach[edges[:, 0]] - attach[edges[:, 1]], axis=1)
             / np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1))
    np.testing.assert_array_equal(marks.violation_edges, edges[violation])
    np.testing.assert_array_equal(marks.gap_edges, edges[ratio > GAP_RATIO])

    palette = np.array([[10, 200, 30], [40, 50, 220], [200, 200, 10], [90, 20, 90], [5, 5, 5]], np.uint8)
    colors = binding_colors(binding.vertex_bone, palette, marks)
    is_violation = np.all(colors == VIOLATION_COLOR, axis=1)
    is_gap = np.all(colors == GAP_COLOR, axis=1)
    np.testing.assert_array_equal(np.nonzero(is_violation)[0], marks.violation_vertices)
    np.testing.assert_array_equal(np.nonzero(is_gap)[0], np.setdiff1d(marks.gap_vertices, marks.violation_vertices))
    plain = ~(is_violation | is_gap)
    np.testing.assert_array_equal(colors[plain], palette[binding.vertex_bone[plain]])


def test_marks_are_drawn_where_vtk_projects_the_vertices(broken_binding):
    """An unlit render through a frame_camera: the projected mesh vertices land on the mesh's pixels
    (project_points agrees with VTK), and every marked vertex's pixel carries its mark colour."""
    from warpdeform.pictures import frame_camera, render_image

    binding, points, triangles, _ring = broken_binding
    marks = binding_marks(binding, points, triangles, device="cpu")
    size = (320, 200)
    camera = frame_camera(np.stack([points.min(axis=0), points.max(axis=0)]), size)
    image = render_image(points, triangles, size=size, camera=camera, ground=False, lit=False,
                    point_colors=np.full((len(points), 3), 40, np.uint8))
    pixels, in_front = project_points(points, camera, size)
    assert in_front.all()
    xy = np.clip(np.round(pixels).astype(int), 0, [size[0] - 1, size[1] - 1])
    on_mesh = (image[xy[:, 1], xy[:, 0]] < 128).all(axis=1)
    assert on_mesh.mean() > 0.9
    drawn = draw_marks(image, points, marks, camera, line_width=3)
    for vertices, color in ((marks.violation_vertices, VIOLATION_COLOR),):
        hits = [tuple(drawn[xy[v, 1], xy[v, 0]]) == color for v in vertices]
        assert np.mean(hits) > 0.8
    gap_only = np.setdiff1d(marks.gap_vertices, marks.violation_vertices)
    gap_hits = [tuple(drawn[xy[v, 1], xy[v, 0]]) in (GAP_COLOR, VIOLATION_COLOR) for v in gap_only]
    assert np.mean(gap_hits) > 0.8


def test_binding_picture_writes_png_and_refuses_bad_path(chain, tmp_path):
    from PIL import Image

    from warpdeform.jobs.sheet import run_binding_picture

    out = tmp_path / "binding.png"
    result = run_binding_picture(chain, str(out), size=(320, 200))
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape == (200, 320, 3)
    assert result["meshes"][0]["violation_edges"] == 0
    assert (image[8:60, 8:20] == VIOLATION_COLOR).all(axis=2).any()   # the legend's swatch
    with pytest.raises(InputError):
        run_binding_picture(chain, str(out), size=(320, 200))          # exists, no force
    with pytest.raises(InputError):
        run_binding_picture(chain, str(tmp_path / "b.gif"), size=(320, 200))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["binding.png"]
