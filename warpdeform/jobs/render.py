"""``render``: pictures of a stage's meshes, deformed live (attach, lbs, dqs) or as stored (baked).

The data's path: options checked -> stage read (``start_job``; ``baked`` opens the stage as it is) ->
per frame, every mesh's world-space points (deformed in skeleton space, then moved by the skeleton's
local-to-world transform; or the Mesh prim's own points and transform) and its colours -> one camera
(a UsdGeom.Camera at each frame's time, or one framing of the whole range's bounds) -> pictures drawn
into one reused offscreen Plotter (``warpdeform.pictures``) -> a PNG, GIF or MP4 written to a temporary
beside the output and renamed onto it only when complete. Every refusal is an
:class:`~warpdeform.errors.InputError` raised before anything is written.

Frames: ``--frames`` as usdrecord spells it; the default is the stage's start time code for a still
(``.png``) and the stage's playback range (one time code step per frame, as ``bake``) for ``.gif`` /
``.mp4``. Animation keys between frames are NOT added (a video needs even steps). Playback rate:
``timeCodesPerSecond / |step|`` frames per second (a turntable: the stage's framesPerSecond).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from warpdeform.errors import InputError
from warpdeform.files import atomic_output
from warpdeform.jobs.common import check_input_file, check_output_path, output_beside, start_job
from warpdeform.jobs.times import time_grid

__all__ = ["COLOR_MODES", "IMAGE_EXTENSIONS", "MAX_RENDER_FRAMES", "RENDER_METHODS", "default_render_path",
           "parse_color", "parse_size", "render"]

IMAGE_EXTENSIONS = (".png", ".gif", ".mp4")
"""What ``render`` writes: one still (``.png``) or an animation (``.gif``, ``.mp4``)."""
RENDER_METHODS = ("attach", "lbs", "dqs", "baked")
COLOR_MODES = ("none", "bone", "metric:NAME")
MAX_RENDER_FRAMES = 10_000
"""Most frames one render draws (about 7 minutes at 24 fps); a longer range is refused at once."""
RANGE_PERCENTILE = 99.5
"""A heat map's colour range ends at this percentile of |value| over every frame (module ``render``)."""
COLOR_BAR_RESERVE = 0.16
"""Fraction of the picture's height, at the bottom, that the automatic framing leaves to a colour bar."""
_MIN_SIZE, _MAX_SIZE = 16, 8192
"""Image width and height limits, pixels (8192: the largest offscreen framebuffer Mesa's llvmpipe
allocates)."""


def parse_size(size) -> tuple[int, int]:
    """``(width, height)`` pixels from ``"WxH"`` or a pair of whole numbers.

    Raises:
        InputError: not two whole numbers, or outside 16..8192."""
    if isinstance(size, str):
        match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", size)
        if not match:
            raise InputError(f"--size {size!r}: expected WIDTHxHEIGHT in pixels, e.g. 1280x720")
        width, height = int(match.group(1)), int(match.group(2))
    else:
        try:
            width, height = (int(v) for v in size)
        except (TypeError, ValueError):
            raise InputError(f"--size {size!r}: expected (width, height) in pixels") from None
    if not (_MIN_SIZE <= width <= _MAX_SIZE and _MIN_SIZE <= height <= _MAX_SIZE):
        raise InputError(f"--size {width}x{height}: width and height must be {_MIN_SIZE} to {_MAX_SIZE} pixels")
    return width, height


def parse_color(color: str) -> tuple[str, str | None]:
    """``("none" | "bone" | "metric", metric name or None)`` from ``--color``.

    Raises:
        InputError: an unknown mode or metric."""
    from warpdeform.pictures.metrics import METRICS

    text = str(color).strip()
    if text in ("none", "bone"):
        return text, None
    if text.startswith("metric:"):
        name = text[len("metric:"):]
        if name not in METRICS:
            raise InputError(f"--color {color!r}: unknown metric {name!r} (choose from {', '.join(METRICS)})")
        return "metric", name
    raise InputError(f"--color {color!r}: expected none, bone or metric:NAME (NAME one of "
                     f"{', '.join(METRICS)})")


def _check_picture_output(input_path: str, output: str, *, force: bool) -> str:
    """The absolute picture path after :func:`~warpdeform.jobs.common.check_output_path`'s checks."""
    return check_output_path(input_path, output, force=force, extensions=IMAGE_EXTENSIONS)


@dataclass
class _MeshFrames:
    """One mesh over the rendered frames: world-space points per frame and what colours it."""

    path: str
    triangles: np.ndarray
    points: list[np.ndarray] = field(default_factory=list)
    """(n, 3) float32 world-space points, one array per frame."""
    scalars: list[np.ndarray] = field(default_factory=list)
    """(n,) float64 metric values per frame (``metric`` colouring only)."""
    vertex_bone: np.ndarray | None = None
    """(n,) int bone (attach) or joint (lbs/dqs) index per vertex (``bone`` colouring only)."""


def render(
    input_path: str,
    output: str | None = None,
    *,
    frames: str | None = None,
    camera: str | None = None,
    size=(1280, 720),
    method: str = "attach",
    color: str = "none",
    skeleton: bool = False,
    turntable: int = 0,
    device: str | None = None,
    force: bool = False,
    seam_relax: bool = False,
) -> np.ndarray:
    """Render ``input_path``'s meshes; returns the picture(s) and writes ``output`` when given.

    Args:
        input_path: a USD file (never modified). With ``method`` attach, lbs or dqs it must hold skinned
            meshes (a UsdSkel stage); with ``baked``, any stage with Mesh prims (a point cache, a baked
            layer): their points as authored at each time.
        output: ``.png`` (one frame), ``.gif`` or ``.mp4`` (a range, or a turntable) to create; None
            writes nothing.
        frames: a usdrecord FRAMESPEC; default: the stage's start for ``.png`` (and for ``output`` None),
            its playback range for ``.gif`` / ``.mp4``.
        camera: prim path of a UsdGeom.Camera, evaluated at each frame's time (vertical field of view
            kept; the image's aspect ratio crops horizontally); None frames the bounds of every frame
            once, so motion shows against a still view.
        size: (width, height) pixels or ``"WxH"``; even numbers for ``.mp4`` (H.264's 4:2:0 chroma).
        method: ``attach``, ``lbs``, ``dqs`` (deformed live, as ``bake`` would) or ``baked`` (the stage's
            own points).
        color: ``none`` (clay), ``bone`` (each vertex's bone in the binding, ``bone_palette``; lbs/dqs:
            the joint of its largest weight; baked: the stored binding's bone) or ``metric:NAME``
            (``warpdeform.pictures.metrics``: edge-strain, distance-to-lbs, bulge, volume) with a colour
            bar over the range of every frame.
        skeleton: overlay bones (parent joint to joint) and joints (not with ``baked``).
        turntable: N > 0 renders N views of one frame turned about the up axis (``.gif`` / ``.mp4``).
        device: Warp device for deformation and metrics; None is Warp's default.
        force: replace an existing ``output``.
        seam_relax: ``attach`` only: relax each mesh's bone seams after the deformation, as ``bake
            --seam-relax`` does (:class:`~warpdeform.deform.SeamRelaxation`); metrics measure the relaxed points.

    Returns:
        (H, W, 3) uint8 for one picture, (frames, H, W, 3) uint8 for an animation or turntable.

    Raises:
        InputError: bad input or options (unknown method, colour mode or metric, bad size, missing
            camera prim, a range into ``.png``, ``turntable`` with a range, ``bone`` colour with no
            binding, ...); nothing is written.
    """
    if method not in RENDER_METHODS:
        raise InputError(f"--method {method!r}: choose from {', '.join(RENDER_METHODS)}")
    width, height = parse_size(size)
    color_mode, metric_name = parse_color(color)
    try:
        turntable = int(turntable)
    except (TypeError, ValueError):
        raise InputError(f"--turntable {turntable!r}: expected a whole number of views") from None
    if turntable < 0 or turntable > MAX_RENDER_FRAMES:
        raise InputError(f"--turntable {turntable}: expected 0 (off) to {MAX_RENDER_FRAMES} views")
    if seam_relax:
        from warpdeform.deform.seams import check_seam_relax

        check_seam_relax(method)
    if skeleton and method == "baked":
        raise InputError("--skeleton does nothing with --method baked (it shows the stage's points, no rig)")
    from warpdeform.pictures.metrics import METRICS

    if color_mode == "metric" and method == "baked" and metric_name != "edge-strain":
        raise InputError(f"--color metric:{metric_name} needs a rig; with --method baked only metric:edge-strain "
                         "(against the points' default-time values) is available")
    extension = os.path.splitext(str(output))[1].lower() if output is not None else ".png"
    if output is not None:
        source_path = ""  # an open Usd.Stage has no file the output could overwrite
        if isinstance(input_path, (str, os.PathLike)):
            check_input_file(input_path)
            source_path = os.fspath(input_path)
        output = _check_picture_output(source_path, os.fspath(output), force=force)
    animated_output = extension in (".gif", ".mp4")
    if turntable and output is not None and not animated_output:
        raise InputError(f"--turntable {turntable}: a turntable is an animation; write .gif or .mp4")
    if extension == ".mp4" and (width % 2 or height % 2):
        raise InputError(f"--size {width}x{height}: an MP4 needs an even width and height")

    if method == "baked":
        scene = _BakedScene(input_path, device)
    else:
        scene = _RigScene(input_path, method, device, color_mode, metric_name, skeleton, seam_relax=seam_relax)
    info = scene.info

    if frames is None and not (animated_output and not turntable):
        times = np.array([_start_time(info, scene.key_times)])
        stride = info.time_codes_per_second / info.frames_per_second if info.frames_per_second > 0 else 1.0
    else:
        grid = time_grid(frames, info, scene.path, scene.key_times)
        if grid.count > MAX_RENDER_FRAMES:
            raise InputError(f"{grid.what}: {grid.count} frames is over the {MAX_RENDER_FRAMES}-frame limit of render")
        times = grid.times()
        stride = abs(grid.stride)
    if len(times) > 1 and turntable:
        raise InputError(f"--turntable {turntable}: needs one frame, but {len(times)} frames were asked for "
                         "(give --frames T)")
    if len(times) > 1 and output is not None and not animated_output:
        raise InputError(f"{output}: a PNG holds one frame, but {len(times)} frames were asked for; write .gif "
                         "or .mp4, or give --frames T")
    if len(times) > MAX_RENDER_FRAMES:
        raise InputError(f"{len(times)} frames is over the {MAX_RENDER_FRAMES}-frame limit of render")
    camera_prim = _camera_prim(scene.stage, camera) if camera is not None else None
    if color_mode == "bone":
        scene.check_bone_colors()

    meshes, bones = scene.sample(times, color_mode, metric_name)
    from warpdeform.pictures import Camera, bone_palette, frame_camera, orbit_camera, shared_renderer

    up_axis = info.up_axis if info.up_axis in ("Y", "Z") else "Y"
    frame_count = len(times)
    all_points = np.concatenate([p for mesh in meshes for p in mesh.points]
                                + [b.reshape(-1, 3) for b in bones if b is not None and len(b)])
    # The whole range's bounds: one framing and one ground for every frame, so motion shows against them.
    bounds = np.stack([all_points.min(axis=0), all_points.max(axis=0)])
    if camera_prim is not None:
        cameras = [_usd_camera(camera_prim, t, Camera) for t in times]
    else:
        if turntable:
            bounds = _turntable_bounds(all_points, bounds, up_axis)
        # A heat map keeps the bottom of the picture for its colour bar.
        reserve = COLOR_BAR_RESERVE if color_mode == "metric" else 0.0
        cameras = [frame_camera(bounds, (width, height), up_axis=up_axis, bottom_reserve=reserve)] * frame_count
    if turntable:
        cameras = [orbit_camera(cameras[0], 360.0 * view / turntable, up_axis=up_axis) for view in range(turntable)]

    triangles = _joined_triangles(meshes)
    colors = None
    scalar_range = None
    spec = METRICS.get(metric_name) if metric_name else None
    if color_mode == "bone":
        bone_of_vertex = np.concatenate([mesh.vertex_bone for mesh in meshes])
        colors = bone_palette(int(bone_of_vertex.max()) + 1)[bone_of_vertex]
    elif color_mode == "metric":
        every = np.concatenate([s for mesh in meshes for s in mesh.scalars])
        finite = every[np.isfinite(every)]
        # The colour range's end: the 99.5th percentile of |value| over every frame, so a few extreme
        # vertices (a fan of tiny rest volume) do not wash out the rest; beyond it, the end colour.
        peak = float(np.percentile(np.abs(finite), RANGE_PERCENTILE)) if finite.size else 0.0
        peak = peak if peak > 0.0 else 1.0
        # One range for every frame so a colour means the same value throughout the animation; signed
        # metrics are centred on 0 (white-ish in coolwarm = unchanged).
        scalar_range = (-peak, peak) if spec.signed else (0.0, peak)

    renderer = shared_renderer((width, height))
    images = []
    for index in range(turntable or frame_count):
        frame = 0 if turntable else index
        points = np.concatenate([mesh.points[frame] for mesh in meshes])
        scalars = np.concatenate([mesh.scalars[frame] for mesh in meshes]) if color_mode == "metric" else None
        images.append(renderer.draw(
            points, triangles, camera=cameras[index], point_colors=colors, point_scalars=scalars,
            scalar_range=scalar_range, scalar_title=spec.title if spec else None,
            cmap="coolwarm" if spec is not None and spec.signed else "viridis",
            bones=bones[frame] if skeleton else None, up_axis=up_axis, ground_bounds=bounds))
    fps = info.frames_per_second if turntable else info.time_codes_per_second / stride
    fps = fps if math.isfinite(fps) and fps > 0 else 24.0
    if output is not None:
        _write_pictures(output, images, fps)
    return images[0] if len(images) == 1 and not animated_output else np.stack(images)


def _start_time(info, key_times) -> float:
    """The time of a still: the stage's startTimeCode, else its first key, else 0."""
    if info.has_time_range:
        return float(info.start_time_code)
    return float(min(key_times)) if key_times else 0.0


def _turntable_bounds(points: np.ndarray, bounds: np.ndarray, up_axis: str) -> np.ndarray:
    """A box that holds the points at every turn about the vertical axis through the bounds' centre:
    the horizontal extent is the largest horizontal distance from that axis, in both directions."""
    up_index = 1 if up_axis == "Y" else 2
    center = bounds.mean(axis=0)
    horizontal = np.delete(points - center, up_index, axis=1)
    radius = float(np.max(np.linalg.norm(horizontal, axis=1))) if len(points) else 0.0
    box = np.stack([center - radius, center + radius])
    box[:, up_index] = bounds[:, up_index]
    return box


def _joined_triangles(meshes: list[_MeshFrames]) -> np.ndarray:
    """Every mesh's triangles indexed into the concatenation of their points, (m, 3) int64."""
    joined, offset = [], 0
    for mesh in meshes:
        joined.append(mesh.triangles.astype(np.int64) + offset)
        offset += len(mesh.points[0])
    return np.concatenate(joined) if joined else np.zeros((0, 3), np.int64)


def _camera_prim(stage, path: str):
    from pxr import Sdf, UsdGeom

    if not isinstance(path, str) or not Sdf.Path.IsValidPathString(path) or not Sdf.Path(path).IsAbsolutePath():
        raise InputError(f"--camera {path!r}: not an absolute prim path (e.g. /World/Camera)")
    prim = stage.GetPrimAtPath(path)
    if not prim or not prim.IsValid():
        cameras = [str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdGeom.Camera)]
        known = f" (cameras: {', '.join(cameras[:5])})" if cameras else " (the stage has no camera)"
        raise InputError(f"--camera {path}: no prim at that path{known}")
    if not prim.IsA(UsdGeom.Camera):
        raise InputError(f"--camera {path}: is a {prim.GetTypeName() or 'typeless prim'}, not a Camera")
    return prim


def _usd_camera(prim, time: float, camera_type):
    """The ``Camera`` of a UsdGeom.Camera prim at ``time``: its world-space frustum position, view
    direction (-Z of the frustum's rotation), up (+Y) and vertical field of view."""
    from pxr import Gf, Usd, UsdGeom

    gf_camera = UsdGeom.Camera(prim).GetCamera(Usd.TimeCode(time))
    if gf_camera.projection != Gf.Camera.Perspective:
        raise InputError(f"--camera {prim.GetPath()}: is orthographic at time {time:g}; render needs a perspective camera")
    frustum = gf_camera.frustum
    position = np.array(frustum.GetPosition(), dtype=np.float64)
    rotation = frustum.GetRotation()
    forward = np.array(rotation.TransformDir(Gf.Vec3d(0.0, 0.0, -1.0)), dtype=np.float64)
    up = np.array(rotation.TransformDir(Gf.Vec3d(0.0, 1.0, 0.0)), dtype=np.float64)
    fov = float(gf_camera.GetFieldOfView(Gf.Camera.FOVVertical))
    if not (np.isfinite(position).all() and np.isfinite(forward).all() and 0.0 < fov < 180.0):
        raise InputError(f"--camera {prim.GetPath()}: unusable at time {time:g} (field of view {fov:g} degrees; "
                         "a perspective camera with a positive focal length and aperture is needed)")
    focus = float(gf_camera.focusDistance) if gf_camera.focusDistance > 0 else 1.0
    return camera_type(position=tuple(position.tolist()), focal_point=tuple((position + forward * focus).tolist()),
                       view_up=tuple(up.tolist()), view_angle_degrees=fov)


def _write_pictures(output: str, images: list[np.ndarray], fps: float) -> None:
    """Write through :func:`warpdeform.files.atomic_output`: a temporary beside ``output``, renamed onto
    it once complete, removed on any error or signal (stale ones of killed runs removed first)."""
    import imageio.v2 as imageio_v2
    import imageio.v3 as imageio_v3

    extension = os.path.splitext(output)[1].lower()
    with atomic_output(output, extension=extension) as temporary:
        if extension == ".png":
            imageio_v3.imwrite(temporary, images[0], extension=".png")
        elif extension == ".gif":
            # Pillow's GIF writer: duration per frame in milliseconds, loop=0 repeats forever.
            imageio_v3.imwrite(temporary, np.stack(images), extension=".gif", duration=1000.0 / fps, loop=0)
        else:
            # imageio-ffmpeg's H.264 writer; macro_block_size=2 keeps the requested (even) size exactly.
            with imageio_v2.get_writer(temporary, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                       macro_block_size=2, pixelformat="yuv420p", quality=8) as writer:
                for image in images:
                    writer.append_data(image)


# -- scenes ---------------------------------------------------------------------------------------


class _RigScene:
    """A UsdSkel stage deformed live with one method."""

    def __init__(self, input_path, method, device, color_mode, metric_name, skeleton, *, seam_relax=False):
        job = start_job(input_path, device=device)
        self.seam_relax = seam_relax
        self.source, self.device = job.source, job.device
        self.stage = self.source.stage
        self.info = self.source.info
        self.path = self.source.path
        self.key_times = [t for rig in self.source.rigs for t in rig.key_times]
        self.method = method
        self.color_mode, self.metric_name, self.skeleton = color_mode, metric_name, skeleton

    def check_bone_colors(self) -> None:
        if self.method == "attach":
            return
        for rig in self.source.rigs:
            for mesh in rig.meshes:
                if not mesh.joint_indices.size:
                    raise InputError(f"{self.path}: mesh {mesh.path} has no skin weights, so --color bone has no "
                                     f"joint to show with --method {self.method}")

    def sample(self, times, color_mode, metric_name):
        """Every mesh's world-space points (and colours) at every time, and the bones per time."""
        from pxr import Usd, UsdGeom

        from warpdeform.deform import SeamRelaxation, make_deformer, mesh_binding
        from warpdeform.pictures.metrics import METRICS, VertexMetrics

        source, device = self.source, self.device
        spec = METRICS.get(metric_name) if metric_name else None
        xform_cache = UsdGeom.XformCache()
        meshes: list[_MeshFrames] = []
        bones_per_time: list[list[np.ndarray]] = [[] for _ in times]
        for r, rig in enumerate(source.rigs):
            skel_prim = self.stage.GetPrimAtPath(rig.skeleton.path)
            poses = [source.joint_transforms(r, t) for t in times]
            controls = [source.joint_controls(r, t) for t in times]
            to_world = []
            for t in times:
                xform_cache.SetTime(Usd.TimeCode(t))
                to_world.append(np.array(xform_cache.GetLocalToWorldTransform(skel_prim), dtype=np.float64))
            if self.skeleton:
                children = np.flatnonzero(rig.skeleton.joint_parent >= 0)
                for ti, pose in enumerate(poses):
                    world_joints = pose[:, 3, :3] @ to_world[ti][:3, :3] + to_world[ti][3, :3]
                    bones_per_time[ti].append(np.stack(
                        [world_joints[rig.skeleton.joint_parent[children]], world_joints[children]], axis=1))
            for mesh in rig.meshes:
                needs_binding = self.method == "attach"
                binding = mesh_binding(mesh, rig.skeleton, device=device)[0] if needs_binding else None
                if spec is not None and spec.needs_lbs and not mesh.joint_indices.size:
                    raise InputError(f"{self.path}: mesh {mesh.path} has no skin weights, so there is no LBS to "
                                     "measure metric:distance-to-lbs against")
                deformer = make_deformer(self.method, rig.skeleton, mesh, binding=binding, device=device)
                relax = SeamRelaxation(deformer, mesh.triangles()) if self.seam_relax else None
                lbs = (make_deformer("lbs", rig.skeleton, mesh, device=device)
                       if spec is not None and spec.needs_lbs and self.method != "lbs" else None)
                frames = _MeshFrames(path=mesh.path, triangles=mesh.triangles())
                if color_mode == "bone":
                    frames.vertex_bone = (binding.vertex_bone.astype(np.int64) if binding is not None else
                                          np.argmax(mesh.joint_weight_matrix(rig.skeleton.joint_count), axis=1))
                measure = None
                if spec is not None:
                    measure = VertexMetrics(mesh.points_skel, frames.triangles, rig.skeleton.joint_position,
                                            rig.skeleton.joint_parent, device=device)
                for ti, pose in enumerate(poses):
                    deformer.deform(pose, None, controls[ti])
                    if relax is not None:
                        relax.apply(deformer.points, pose)
                    posed = deformer.download().astype(np.float64)
                    if measure is not None:
                        reference = None
                        if spec.needs_lbs:
                            if lbs is None:
                                reference = posed
                            else:
                                lbs.deform(pose)
                                reference = lbs.download().astype(np.float64)
                        frames.scalars.append(measure.metric(metric_name, posed, posed_joints=pose[:, 3, :3],
                                                             lbs_points=reference))
                    world = posed @ to_world[ti][:3, :3] + to_world[ti][3, :3]
                    frames.points.append(world.astype(np.float32))
                meshes.append(frames)
        bones = [np.concatenate(b) if b else np.zeros((0, 2, 3)) for b in bones_per_time]
        return meshes, bones


class _BakedScene:
    """Any stage's Mesh prims as authored (a baked layer, a point cache): no skinning."""

    def __init__(self, input_path, device):
        from pxr import Usd, UsdGeom

        from warpdeform.device import init_warp, resolve_device
        from warpdeform.usd import StageInfo, open_stage

        if isinstance(input_path, (str, os.PathLike)):
            check_input_file(input_path)
        init_warp()
        self.device = resolve_device(device)
        if isinstance(input_path, Usd.Stage):
            self.path, self.stage = input_path.GetRootLayer().identifier, input_path
        else:
            self.path = os.fspath(input_path)
            self.stage = open_stage(self.path)
        stage = self.stage
        self.info = StageInfo(
            up_axis=str(UsdGeom.GetStageUpAxis(stage)), meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
            time_codes_per_second=float(stage.GetTimeCodesPerSecond()),
            frames_per_second=float(stage.GetFramesPerSecond()), start_time_code=float(stage.GetStartTimeCode()),
            end_time_code=float(stage.GetEndTimeCode()), has_time_range=bool(stage.HasAuthoredTimeCodeRange()),
            default_prim=stage.GetDefaultPrim().GetName() if stage.GetDefaultPrim() else "")
        self.mesh_prims = []
        for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
            if not prim.IsA(UsdGeom.Mesh):
                continue
            imageable = UsdGeom.Imageable(prim)
            if imageable.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
                continue
            self.mesh_prims.append(prim)
        if not self.mesh_prims:
            raise InputError(f"{self.path}: no Mesh prim to render")
        self.key_times = sorted({t for prim in self.mesh_prims
                                 for t in UsdGeom.Mesh(prim).GetPointsAttr().GetTimeSamples()})

    def check_bone_colors(self) -> None:
        for prim in self.mesh_prims:
            if self._vertex_bone(prim) is None:
                raise InputError(f"{self.path}: mesh {prim.GetPath()} holds no binding (primvars:warpdeform:bone, "
                                 "written by warpdeform bind) and no skin weights, so --color bone with --method "
                                 "baked has no bone to show")

    @staticmethod
    def _vertex_bone(prim) -> np.ndarray | None:
        """Bone per vertex from the stored binding, else the joint of the largest skin weight."""
        from pxr import UsdGeom, UsdSkel

        point_count = len(UsdGeom.Mesh(prim).GetPointsAttr().Get() or [])
        stored = prim.GetAttribute("primvars:warpdeform:bone")
        if stored and stored.HasValue():
            values = np.asarray(stored.Get(), dtype=np.int64).reshape(-1)
            if len(values) == point_count and (values >= 0).all():
                return values
        binding = UsdSkel.BindingAPI(prim)
        indices_primvar, weights_primvar = binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()
        if indices_primvar and weights_primvar and indices_primvar.HasValue() and weights_primvar.HasValue():
            indices = np.asarray(indices_primvar.Get(), dtype=np.int64)
            weights = np.asarray(weights_primvar.Get(), dtype=np.float64)
            size = indices_primvar.GetElementSize()
            if size > 0 and len(indices) == len(weights) == point_count * size:
                indices, weights = indices.reshape(-1, size), weights.reshape(-1, size)
                return indices[np.arange(point_count), np.argmax(weights, axis=1)]
        return None

    def sample(self, times, color_mode, metric_name):
        from pxr import Usd, UsdGeom

        from warpdeform.pictures.metrics import VertexMetrics

        xform_cache = UsdGeom.XformCache()
        meshes = []
        for prim in self.mesh_prims:
            mesh = UsdGeom.Mesh(prim)
            counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
            indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
            rest = np.asarray(mesh.GetPointsAttr().Get(Usd.TimeCode.Default()) or [], dtype=np.float64).reshape(-1, 3)
            triangles = _fan_triangles(counts, indices, f"{self.path}: mesh {prim.GetPath()}")
            frames = _MeshFrames(path=str(prim.GetPath()), triangles=triangles)
            if color_mode == "bone":
                frames.vertex_bone = self._vertex_bone(prim)
            measure = None
            for t in times:
                points = np.asarray(mesh.GetPointsAttr().Get(Usd.TimeCode(t)) or [], dtype=np.float64).reshape(-1, 3)
                if len(points) == 0 or (len(triangles) and triangles.max() >= len(points)):
                    raise InputError(f"{self.path}: mesh {prim.GetPath()} has {len(points)} points at time {t:g}, "
                                     "too few for its faces")
                if not np.isfinite(points).all():
                    raise InputError(f"{self.path}: mesh {prim.GetPath()} has NaN or inf points at time {t:g}")
                if metric_name is not None:
                    if len(rest) != len(points):
                        raise InputError(f"{self.path}: mesh {prim.GetPath()} has no default-time points of the same "
                                         "count to measure metric:edge-strain against")
                    if measure is None:
                        measure = VertexMetrics(rest, triangles, device=self.device)
                    frames.scalars.append(measure.metric(metric_name, points))
                xform_cache.SetTime(Usd.TimeCode(t))
                to_world = np.array(xform_cache.GetLocalToWorldTransform(prim), dtype=np.float64)
                frames.points.append((points @ to_world[:3, :3] + to_world[3, :3]).astype(np.float32))
            meshes.append(frames)
        return meshes, [None] * len(times)


def _fan_triangles(counts: np.ndarray, indices: np.ndarray, where: str) -> np.ndarray:
    """Fan triangulation of USD faces (counts, corner indices), (m, 3) int64."""
    if counts.sum() != len(indices) or (counts < 0).any() or (len(indices) and indices.min() < 0):
        raise InputError(f"{where}: faceVertexCounts and faceVertexIndices do not match")
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    per_face = np.maximum(counts - 2, 0)
    face = np.repeat(np.arange(len(counts)), per_face)
    k = np.arange(per_face.sum()) - np.repeat(np.cumsum(per_face) - per_face, per_face)
    base = starts[face]
    return np.stack([indices[base], indices[base + k + 1], indices[base + k + 2]], axis=1)


def default_render_path(input_path: str, *, animated: bool, folder: str | None = None) -> str:
    """Where ``warpdeform render`` writes without ``-o``: ``<stem>.png`` (or ``.gif`` for a range or a
    turntable) beside the input, or in ``folder``."""
    return output_beside(input_path, ".gif" if animated else ".png", folder)
