"""Pictures (issue 11): ``warpdeform render`` and ``warpdeform.pictures`` checked against independent
NumPy references: a pinhole projection and triangle rasteriser for coverage and visibility, matplotlib's
colour maps for heat-map read-back, and NumPy loops for the per-vertex metric kernels. CPU, small meshes.
"""

import colorsys
import math
import os

import imageio.v2 as imageio_v2
import imageio.v3 as imageio_v3
import matplotlib
import numpy as np
import pytest
from meshes import write_chain_stage
from pxr import Gf, Usd, UsdGeom
from tolerances import (
    BONE_HUE_ATOL,
    COVERAGE_MIN_IOU,
    HEATMAP_LUT_STEPS,
    PICTURE_METRIC_ATOL,
    PICTURE_METRIC_RTOL,
)

import warpdeform as wd
from warpdeform.cli import main
from warpdeform.deform import make_deformer
from warpdeform.errors import InputError
from warpdeform.jobs.render import _usd_camera
from warpdeform.pictures import Camera, bone_palette, frame_camera, render_image
from warpdeform.pictures.metrics import VertexMetrics, skeleton_segments

SIZE = (480, 360)


# -- independent references ---------------------------------------------------------------------


def project(points, camera: Camera, size):
    """Pinhole projection, written from the camera's definition (not the package's code): (n, 2) pixel
    coordinates (x right, y down; pixel (c, r) has its centre at (c + 0.5, r + 0.5)) and (n,) depth along
    the view direction."""
    position = np.asarray(camera.position, float)
    forward = np.asarray(camera.focal_point, float) - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(camera.view_up, float))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    offset = np.asarray(points, float) - position
    x, y, depth = offset @ right, offset @ up, offset @ forward
    width, height = size
    tan_half = math.tan(math.radians(camera.view_angle_degrees) / 2.0)
    ndc_x = x / (depth * tan_half * width / height)
    ndc_y = y / (depth * tan_half)
    return np.stack([(ndc_x + 1.0) * 0.5 * width, (1.0 - ndc_y) * 0.5 * height], axis=1), depth


def rasterise(pixels, depth, triangles, size):
    """Front-most triangle per pixel centre, (H, W) int (-1: none), by edge functions on each
    triangle's bounding box and depth interpolated as 1/z (perspective-correct)."""
    width, height = size
    nearest = np.full((height, width), np.inf)
    owner = np.full((height, width), -1)
    for index, (a, b, c) in enumerate(triangles):
        corners = pixels[[a, b, c]]
        if (depth[[a, b, c]] <= 0).any():
            continue
        low = np.maximum(np.floor(corners.min(axis=0) - 0.5).astype(int), 0)
        high = np.minimum(np.ceil(corners.max(axis=0) + 0.5).astype(int), [width - 1, height - 1])
        if (high < low).any():
            continue
        cols, rows = np.meshgrid(np.arange(low[0], high[0] + 1), np.arange(low[1], high[1] + 1))
        px, py = cols + 0.5, rows + 0.5
        (x0, y0), (x1, y1), (x2, y2) = corners
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if abs(area) < 1e-12:
            continue
        w0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area
        w1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area
        w2 = 1.0 - w0 - w1
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        inverse_depth = w0 / depth[a] + w1 / depth[b] + w2 / depth[c]
        z = 1.0 / np.where(inside, inverse_depth, 1.0)
        region_rows, region_cols = rows[inside], cols[inside]
        closer = z[inside] < nearest[region_rows, region_cols]
        nearest[region_rows[closer], region_cols[closer]] = z[inside][closer]
        owner[region_rows[closer], region_cols[closer]] = index
    return owner


def edge_strain_reference(rest, posed, triangles):
    """Mean posed / rest length of each vertex's unique edges, minus 1 (a loop over edges)."""
    edges = set()
    for a, b, c in triangles:
        for i, j in ((a, b), (b, c), (c, a)):
            if i != j:
                edges.add((min(i, j), max(i, j)))
    total, count = np.zeros(len(rest)), np.zeros(len(rest))
    for i, j in edges:
        rest_length = np.linalg.norm(rest[j] - rest[i])
        if rest_length > 0:
            ratio = np.linalg.norm(posed[j] - posed[i]) / rest_length
            for k in (i, j):
                total[k] += ratio
                count[k] += 1
    return np.where(count > 0, total / np.maximum(count, 1) - 1.0, 0.0)


def closest_on_segments(point, heads, tails):
    """(segment, t, distance) of the closest point of the segments to ``point`` (first one on ties)."""
    best = (0, 0.0, np.inf)
    for s, (head, tail) in enumerate(zip(heads, tails, strict=True)):
        axis = tail - head
        length_sq = axis @ axis
        t = 0.0 if length_sq <= 0 else float(np.clip((point - head) @ axis / length_sq, 0.0, 1.0))
        distance = np.linalg.norm(point - (head + t * axis))
        if distance < best[2]:
            best = (s, t, distance)
    return best


def bulge_reference(rest, posed, rest_segments, posed_segments):
    values = np.zeros(len(rest))
    for i in range(len(rest)):
        rest_distance = closest_on_segments(rest[i], *rest_segments)[2]
        posed_distance = closest_on_segments(posed[i], *posed_segments)[2]
        values[i] = posed_distance / rest_distance - 1.0 if rest_distance > 0 else 0.0
    return values


def volume_reference(rest, posed, triangles, rest_segments, posed_segments):
    values = np.zeros(len(rest))
    for i in range(len(rest)):
        s, t, _ = closest_on_segments(rest[i], *rest_segments)
        rest_anchor = rest_segments[0][s] + t * (rest_segments[1][s] - rest_segments[0][s])
        posed_anchor = posed_segments[0][s] + t * (posed_segments[1][s] - posed_segments[0][s])
        rest_volume = posed_volume = 0.0
        for tri in triangles[(triangles == i).any(axis=1)]:
            a, b, c = rest[tri] - rest_anchor
            rest_volume += a @ np.cross(b, c) / 6.0
            a, b, c = posed[tri] - posed_anchor
            posed_volume += a @ np.cross(b, c) / 6.0
        values[i] = posed_volume / rest_volume - 1.0 if abs(rest_volume) > 1e-12 else 0.0
    return values


# -- fixtures -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """The chain stage of tests/meshes.py: 3 joints along x, a tube, an elbow bend over times 1..3."""
    folder = tmp_path_factory.mktemp("render")
    return write_chain_stage(folder / "chain.usda")


@pytest.fixture(scope="module")
def posed_chain(chain):
    """(rest skeleton-space points, posed points at time 3 with attach, triangles, source, pose)."""
    source = wd.SkelStage(chain)
    rig = source.rigs[0]
    mesh = rig.meshes[0]
    pose = source.joint_transforms(0, 3.0)
    deformer = make_deformer("attach", rig.skeleton, mesh, device="cpu")
    deformer.deform(pose, None)
    return mesh.points_skel, deformer.download().astype(np.float64), mesh.triangles(), source, pose


def _listing(folder):
    return sorted(os.listdir(folder))


# -- pictures -----------------------------------------------------------------------------------


def test_image_has_the_requested_size_and_type(chain):
    """Verify render returns (H, W, 3) uint8 of --size for a still and writes a PNG of that size."""
    image = wd.render(chain, size=(200, 120), device="cpu")
    assert image.shape == (120, 200, 3) and image.dtype == np.uint8
    assert image.std() > 0  # something was drawn
    output = os.path.join(os.path.dirname(chain), "size.png")
    written = wd.render(chain, output, size="160x96", device="cpu")
    assert imageio_v3.imread(output).shape == (96, 160, 3) == written.shape


def test_coverage_matches_an_independent_projection(posed_chain):
    """Verify the non-background pixels of a lit render (no ground) are the pixels an independent pinhole
    projection + rasterisation of the mesh's triangles covers: IoU >= 95 %."""
    _, posed, triangles, _, _ = posed_chain
    # A camera off the automatic framing's defaults, so the projection is not trivially centred.
    camera = frame_camera(np.stack([posed.min(0), posed.max(0)]), SIZE, azimuth=-50.0, elevation=35.0)
    background = (0.0, 1.0, 0.0)  # pure green: clay shading never produces it
    image = render_image(posed, triangles, size=SIZE, camera=camera, ground=False, background=background)
    drawn = np.abs(image.astype(int) - np.array(background) * 255).sum(axis=2) > 96
    pixels, depth = project(posed, camera, SIZE)
    expected = rasterise(pixels, depth, triangles, SIZE) >= 0
    iou = (drawn & expected).sum() / (drawn | expected).sum()
    print(f"coverage IoU {iou:.4f} over {expected.sum()} expected pixels")
    assert expected.sum() > 0.05 * SIZE[0] * SIZE[1]
    assert iou >= COVERAGE_MIN_IOU


def test_frame_camera_keeps_the_bounds_in_the_picture():
    """Verify frame_camera's view holds all 8 corners of the bounds inside the image, and fills it
    (some corner within 15 % of an edge), at several angles and aspect ratios."""
    bounds = np.array([[-1.0, 0.0, -0.5], [3.0, 2.0, 0.5]])
    corners = np.array([[x, y, z] for x in bounds[:, 0] for y in bounds[:, 1] for z in bounds[:, 2]])
    for size, azimuth, elevation in (((640, 360), 30, 15), ((300, 600), -120, 60), ((500, 500), 90, -10)):
        pixels, depth = project(corners, frame_camera(bounds, size, azimuth=azimuth, elevation=elevation), size)
        assert (depth > 0).all()
        margin = np.minimum(pixels, np.array(size) - pixels) / np.array(size)
        assert (margin > 0).all()
        assert margin.min() < 0.15
    # A reserve at the bottom (the colour bar's room) stays free of the box.
    for reserve in (0.16, 0.3):
        size = (640, 360)
        pixels, _ = project(corners, frame_camera(bounds, size, bottom_reserve=reserve), size)
        assert (pixels[:, 1] > 0).all() and (pixels[:, 1] < (1.0 - reserve) * size[1]).all()


def test_bone_colors_give_one_hue_per_bone_carrying_vertices(chain, posed_chain):
    """Verify --color bone draws exactly as many distinct palette hues as bones that carry vertices,
    and nearly every coloured pixel's hue is its bone's (shading changes brightness, not hue)."""
    source = posed_chain[3]
    from warpdeform.deform import mesh_binding

    binding, _ = mesh_binding(source.rigs[0].meshes[0], source.rigs[0].skeleton, device="cpu")
    carrying = np.unique(binding.vertex_bone)
    image = wd.render(chain, frames="3", color="bone", size=SIZE, device="cpu")
    palette = bone_palette(binding.bones.bone_count)
    palette_hsv = matplotlib.colors.rgb_to_hsv(palette / 255.0)
    pixel_hsv = matplotlib.colors.rgb_to_hsv(image.reshape(-1, 3) / 255.0)
    coloured = pixel_hsv[pixel_hsv[:, 1] > 0.25]  # the ground and background are grey
    distance = np.abs(coloured[:, None, 0] - palette_hsv[None, :, 0])
    distance = np.minimum(distance, 1.0 - distance)
    nearest = distance.argmin(axis=1)
    counts = np.bincount(nearest, minlength=len(palette))
    shown = np.flatnonzero(counts > 0.01 * len(coloured))
    print(f"bones carrying vertices {carrying.tolist()}, hues shown {shown.tolist()}, pixels {counts.tolist()}")
    assert shown.tolist() == carrying.tolist()
    assert np.percentile(distance.min(axis=1), 90) <= BONE_HUE_ATOL


def test_bone_palette_is_stable_and_distinct():
    """Verify bone_palette gives distinct colours for 256 bones and a colour independent of the count."""
    palette = bone_palette(256)
    assert palette.dtype == np.uint8 and palette.shape == (256, 3)
    assert len(np.unique(palette, axis=0)) == 256
    np.testing.assert_array_equal(bone_palette(7), palette[:7])
    hues = [colorsys.rgb_to_hsv(*(c / 255.0))[0] for c in palette[:8]]
    gaps = np.abs(np.subtract.outer(hues, hues))
    gaps = np.minimum(gaps, 1 - gaps)[np.triu_indices(8, 1)]
    assert gaps.min() > 0.05  # the first 8 bones (most rigs' limbs) differ clearly in hue


def test_heat_map_colour_maps_back_to_the_metric(posed_chain):
    """Verify an unlit heat map's pixel at every visible vertex inverts (nearest of viridis's 256 colours)
    to a value within the vertex's one-ring values, give or take 1.5 colour-map steps, and the median
    error is within one step."""
    rest, posed, triangles, _, _ = posed_chain
    values = VertexMetrics(rest, triangles, device="cpu").metric("edge-strain", posed)
    low, high = float(values.min()), float(values.max())
    camera = frame_camera(np.stack([posed.min(0), posed.max(0)]), SIZE, azimuth=10.0, elevation=20.0)
    image = render_image(posed, triangles, size=SIZE, camera=camera, point_scalars=values,
                         scalar_range=(low, high), cmap="viridis", ground=False, lit=False)
    lut = (matplotlib.colormaps["viridis"].resampled(256)(np.arange(256))[:, :3] * 255.0)
    pixels, depth = project(posed, camera, SIZE)
    owner = rasterise(pixels, depth, triangles, SIZE)
    step = (high - low) / 256.0
    errors, checked = [], 0
    for vertex in range(len(posed)):
        col, row = np.floor(pixels[vertex]).astype(int)
        if not (0 <= col < SIZE[0] and 0 <= row < SIZE[1]):
            continue
        front = owner[row, col]
        if front < 0 or vertex not in triangles[front]:
            continue  # hidden behind another part of the mesh, or on the silhouette
        ring = np.unique(triangles[(triangles == vertex).any(axis=1)])
        colour = image[row, col].astype(float)
        index = int(np.argmin(((lut - colour) ** 2).sum(axis=1)))
        read = low + (index + 0.5) * step
        slack = HEATMAP_LUT_STEPS * step
        assert values[ring].min() - slack <= read <= values[ring].max() + slack, (vertex, read, values[ring])
        errors.append(abs(read - values[vertex]))
        checked += 1
    print(f"heat map: {checked} visible vertices read back, median error {np.median(errors) / step:.2f} steps")
    assert checked > 0.2 * len(posed)
    assert np.median(errors) <= step


def test_metric_job_draws_a_colour_bar(chain):
    """Verify --color metric:NAME renders every metric, with the colour bar's colours (the map's
    coolwarm or viridis) present at the bottom centre of the picture."""
    for name, cmap in (("edge-strain", "coolwarm"), ("distance-to-lbs", "viridis"), ("bulge", "coolwarm"),
                       ("volume", "coolwarm")):
        image = wd.render(chain, frames="3", color=f"metric:{name}", size=SIZE, device="cpu")
        strip = image[int(0.8 * SIZE[1]):, int(0.2 * SIZE[0]):int(0.8 * SIZE[0])]
        ends = matplotlib.colormaps[cmap]([0.0, 1.0])[:, :3] * 255
        for end in ends:
            assert (np.abs(strip.reshape(-1, 3) - end).sum(axis=1) < 30).any(), (name, end)


def test_usd_camera_is_read_at_each_frame(chain, tmp_path):
    """Verify a UsdGeom.Camera becomes the pinhole it describes (position, -Z view, +Y up, vertical
    field of view 2 atan(aperture / 2 / focal length)) at each time, and --camera renders through it."""
    stage = Usd.Stage.Open(chain)
    layer_path = str(tmp_path / "with_camera.usda")
    stage.GetRootLayer().Export(layer_path)
    stage = Usd.Stage.Open(layer_path)
    camera = UsdGeom.Camera.Define(stage, "/Cam")
    camera.CreateFocalLengthAttr(35.0)
    camera.CreateVerticalApertureAttr(20.0)
    translate = camera.AddTranslateOp()
    translate.Set(Gf.Vec3d(2.0, 1.0, 12.0), 1.0)
    translate.Set(Gf.Vec3d(4.0, 1.0, 12.0), 3.0)
    stage.GetRootLayer().Save()
    for time, x in ((1.0, 2.0), (2.0, 3.0), (3.0, 4.0)):
        pinhole = _usd_camera(stage.GetPrimAtPath("/Cam"), time, Camera)
        np.testing.assert_allclose(pinhole.position, (x, 1.0, 12.0), rtol=PICTURE_METRIC_RTOL, atol=PICTURE_METRIC_ATOL)
        direction = np.subtract(pinhole.focal_point, pinhole.position)
        np.testing.assert_allclose(direction / np.linalg.norm(direction), (0, 0, -1), rtol=PICTURE_METRIC_RTOL,
                                   atol=PICTURE_METRIC_ATOL)
        np.testing.assert_allclose(pinhole.view_up, (0, 1, 0), rtol=PICTURE_METRIC_RTOL, atol=PICTURE_METRIC_ATOL)
        np.testing.assert_allclose(pinhole.view_angle_degrees, math.degrees(2 * math.atan(10.0 / 35.0)),
                                   rtol=PICTURE_METRIC_RTOL, atol=PICTURE_METRIC_ATOL)
    frames = wd.render(layer_path, frames="1:3", camera="/Cam", size=(160, 120), device="cpu")
    assert frames.shape == (3, 120, 160, 3)
    assert np.abs(frames[0].astype(int) - frames[2].astype(int)).sum() > 0  # the camera moved
    camera.CreateProjectionAttr(UsdGeom.Tokens.orthographic)
    with pytest.raises(InputError, match="orthographic"):
        _usd_camera(stage.GetPrimAtPath("/Cam"), 1.0, Camera)


# -- animations ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "frames", "turntable", "count"), [
    ("anim.gif", "1:3x0.5", 0, 5),
    ("anim.mp4", "1:3x0.25", 0, 9),
    ("turn.gif", "2", 6, 6),
])
def test_animation_frame_counts_match_the_spec(chain, tmp_path, name, frames, turntable, count):
    """Verify GIF and MP4 outputs hold one frame per time code of --frames (or per turntable view)."""
    output = str(tmp_path / name)
    code = main(["render", chain, "-o", output, "--frames", frames, "--size", "96x64", "--quiet",
                 *(["--turntable", str(turntable)] if turntable else [])])
    assert code == 0
    if name.endswith(".gif"):
        read = imageio_v3.imread(output, index=None)
        assert read.shape[:3] == (count, 64, 96)
    else:
        with imageio_v2.get_reader(output, format="FFMPEG") as reader:
            assert reader.count_frames() == count
            assert reader.get_data(0).shape == (64, 96, 3)
    assert _listing(tmp_path) == [name]  # no temporary left beside it


def test_baked_points_render_like_the_live_deformation(chain, tmp_path):
    """Verify --method baked draws the stage's own points: a bake of attach renders the same picture as
    attach deformed live (same camera framing from the same points)."""
    baked = str(tmp_path / "chain.baked.usda")
    wd.bake(chain, baked, frames="1:3", device="cpu")
    live = wd.render(chain, frames="3", size=SIZE, device="cpu")
    stored = wd.render(baked, frames="3", size=SIZE, method="baked", device="cpu")
    differing = (np.abs(live.astype(int) - stored.astype(int)).sum(axis=2) > 24).mean()
    print(f"baked vs live: {differing:.4%} of pixels differ")
    assert differing < 0.002


def test_seam_relaxed_render_draws_the_relaxed_bake(chain, tmp_path):
    """Verify ``render --seam-relax`` draws what ``bake --seam-relax`` writes (the relaxed bake rendered
    with --method baked gives the same picture), and that it differs from the plain picture where the
    elbow bends."""
    baked = str(tmp_path / "chain.relaxed.usda")
    wd.bake(chain, baked, frames="1:3", device="cpu", seam_relax=True)
    relaxed = wd.render(chain, frames="3", size=SIZE, device="cpu", seam_relax=True)
    stored = wd.render(baked, frames="3", size=SIZE, method="baked", device="cpu")
    plain = wd.render(chain, frames="3", size=SIZE, device="cpu")
    assert (np.abs(relaxed.astype(int) - stored.astype(int)).sum(axis=2) > 24).mean() < 0.002
    assert (np.abs(relaxed.astype(int) - plain.astype(int)).sum(axis=2) > 24).mean() > 0.0


# -- refusals -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def point_cache(tmp_path_factory):
    """A plain USD point cache, no UsdSkel: one quad-strip Mesh whose points move over times 1..3."""
    path = str(tmp_path_factory.mktemp("cache") / "cache.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(1.0)
    stage.SetEndTimeCode(3.0)
    mesh = UsdGeom.Mesh.Define(stage, "/Cache/Strip")
    columns = 6
    rest = np.array([[x, y, 0.0] for y in (0.0, 1.0) for x in range(columns)], dtype=np.float32)
    mesh.CreateFaceVertexCountsAttr([4] * (columns - 1))
    mesh.CreateFaceVertexIndicesAttr([i for c in range(columns - 1) for i in (c, c + 1, columns + c + 1, columns + c)])
    mesh.CreatePointsAttr(rest.tolist())
    for time in (1.0, 2.0, 3.0):
        moved = rest * np.array([1.0 + 0.1 * (time - 1.0), 1.0, 1.0], dtype=np.float32)
        mesh.GetPointsAttr().Set(moved.tolist(), time)
    stage.GetRootLayer().Save()
    return path


def test_baked_renders_any_point_cache(point_cache, tmp_path):
    """Verify --method baked renders a plain point cache (no skeleton), edge strain included."""
    output = str(tmp_path / "cache.gif")
    assert main(["render", point_cache, "-o", output, "--method", "baked", "--frames", "1:3",
                 "--color", "metric:edge-strain", "--size", "96x64", "--quiet"]) == 0
    assert imageio_v3.imread(output, index=None).shape[:3] == (3, 64, 96)


REFUSALS = [
    (["--color", "metric:wobble"], "out.png", "unknown metric"),
    (["--color", "rainbow"], "out.png", "expected none, bone or metric"),
    (["--size", "10x10"], "out.png", "16 to 8192"),
    (["--size", "big"], "out.png", "WIDTHxHEIGHT"),
    (["--size", "97x64", "--frames", "1:2"], "out.mp4", "even width and height"),
    (["--camera", "/NoSuchCamera"], "out.png", "no prim at that path"),
    (["--camera", "/Rig"], "out.png", "not a Camera"),
    (["--turntable", "4", "--frames", "1:3"], "out.gif", "needs one frame"),
    (["--turntable", "4"], "out.png", "a turntable is an animation"),
    (["--frames", "1:3"], "out.png", "a PNG holds one frame"),
    ([], "out.jpg", "must end in .png, .gif, .mp4"),
    (["--method", "wave"], "out.png", "invalid choice"),
    (["--turntable", "-1"], "out.gif", "--turntable -1"),
    (["--frames", "1:"], "out.gif", "END is missing"),
    (["--seam-relax", "--method", "lbs"], "out.png", "--seam-relax does nothing with --method lbs"),
]


@pytest.mark.parametrize(("options", "name", "message"), REFUSALS)
def test_bad_options_exit_2_and_write_nothing(chain, tmp_path, capsys, options, name, message):
    """Verify each bad option gets one error line, exit status 2, and nothing is written."""
    output = str(tmp_path / name)
    assert main(["render", chain, "-o", output, *options]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and message in error[0], error
    assert _listing(tmp_path) == []


@pytest.mark.parametrize(("options", "message"), [
    (["--color", "bone"], "no binding"),
    (["--skeleton"], "--skeleton does nothing with --method baked"),
    (["--color", "metric:bulge"], "needs a rig"),
])
def test_baked_refusals_exit_2_and_write_nothing(point_cache, tmp_path, capsys, options, message):
    """Verify the options a point cache cannot serve (bone colours without a stored binding or skin
    weights, a skeleton, rig metrics) are refused with exit 2 and nothing written."""
    output = str(tmp_path / "out.png")
    assert main(["render", point_cache, "-o", output, "--method", "baked", *options]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and message in error[0], error
    assert _listing(tmp_path) == []


def test_existing_output_needs_force(chain, tmp_path, capsys):
    """Verify an existing picture is kept without --force (exit 2) and replaced with it."""
    output = tmp_path / "still.png"
    output.write_bytes(b"keep")
    assert main(["render", chain, "-o", str(output), "--size", "64x48"]) == 2
    assert output.read_bytes() == b"keep"
    capsys.readouterr()
    assert main(["render", chain, "-o", str(output), "--size", "64x48", "--force", "--quiet"]) == 0
    assert imageio_v3.imread(output).shape == (48, 64, 3)


def test_api_without_output_writes_nothing(chain):
    """Verify render(output=None) returns a still or a (frames, H, W, 3) stack and writes no file."""
    folder = os.path.dirname(chain)
    before = _listing(folder)
    still = wd.render(chain, size=(64, 48), device="cpu")
    stack = wd.render(chain, frames="1:3", size=(64, 48), device="cpu", skeleton=True)
    assert still.shape == (48, 64, 3) and stack.shape == (3, 48, 64, 3)
    assert _listing(folder) == before


# -- metric kernels -----------------------------------------------------------------------------


def test_metric_kernels_equal_their_numpy_references(posed_chain):
    """Verify the four per-vertex metric kernels against NumPy loops on the bent tube (edge strain,
    distance, skeleton bulge, fan volume change)."""
    rest, posed, triangles, source, pose = posed_chain
    skeleton = source.rigs[0].skeleton
    measure = VertexMetrics(rest, triangles, skeleton.joint_position, skeleton.joint_parent, device="cpu")
    rest_segments = skeleton_segments(skeleton.joint_position, skeleton.joint_parent)
    posed_segments = skeleton_segments(pose[:, 3, :3], skeleton.joint_parent)
    tolerance = {"rtol": PICTURE_METRIC_RTOL, "atol": PICTURE_METRIC_ATOL}
    np.testing.assert_allclose(measure.edge_strain(posed), edge_strain_reference(rest, posed, triangles), **tolerance)
    shifted = posed + np.array([0.3, -0.4, 0.0])
    np.testing.assert_allclose(measure.distance(posed, shifted), np.full(len(posed), 0.5), **tolerance)
    np.testing.assert_allclose(measure.bulge(posed, pose[:, 3, :3]),
                               bulge_reference(rest, posed, rest_segments, posed_segments), **tolerance)
    np.testing.assert_allclose(measure.volume_change(posed, pose[:, 3, :3]),
                               volume_reference(rest, posed, triangles, rest_segments, posed_segments), **tolerance)
    # Rigid motion of the whole mesh and skeleton changes no metric.
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    moved, joints = rest @ turn + 2.0, skeleton.joint_position @ turn + 2.0
    for values in (measure.edge_strain(moved), measure.bulge(moved, joints), measure.volume_change(moved, joints)):
        np.testing.assert_allclose(values, 0.0, **tolerance)



def test_ground_stays_put_between_frames(posed_chain):
    """Verify that with one camera and one ground_bounds (what render passes for an animation) the
    ground and background pixels away from the mesh are the same in two frames whose mesh moved."""
    _, posed, triangles, _, _ = posed_chain
    moved = posed + np.array([0.0, 0.8, 0.0])
    bounds = np.stack([np.minimum(posed.min(0), moved.min(0)), np.maximum(posed.max(0), moved.max(0))])
    camera = frame_camera(bounds, SIZE)
    first = render_image(posed, triangles, size=SIZE, camera=camera, ground_bounds=bounds)
    second = render_image(moved, triangles, size=SIZE, camera=camera, ground_bounds=bounds)
    near_mesh = np.zeros(SIZE[::-1], bool)
    for points in (posed, moved):
        pixels, depth = project(points, camera, SIZE)
        covered = rasterise(pixels, depth, triangles, SIZE) >= 0
        # Two pixels of margin: MSAA edges and the light kit's shading reach just past the silhouette.
        for dr in range(-2, 3):
            for dc in range(-2, 3):
                near_mesh |= np.roll(np.roll(covered, dr, axis=0), dc, axis=1)
    away = ~near_mesh
    same = (first[away] == second[away]).all(axis=1).mean()
    print(f"ground: {same:.4%} of {away.sum()} pixels away from the mesh identical")
    assert same > 0.999
