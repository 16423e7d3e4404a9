"""Named tolerances for every numeric comparison in the tests.

Every ``np.testing.assert_allclose`` names both its ``rtol`` and its ``atol`` here (``rtol=EXACT`` makes a
comparison purely absolute); results that must be bit for bit equal use ``assert_array_equal``.
"""

# No slack at all. As an ``rtol`` it makes a comparison purely absolute.
EXACT = 0.0

# One float32 kernel against a float64 NumPy reference (relative to the data's magnitude, data of order 1).
KERNEL_RTOL = 1e-5
KERNEL_ATOL = 1e-5

# A chain of dependent float32 steps against a float64 reference: the full attachment model (rotations,
# their powers, length adjustment, crease) and the binding's reprojection and repair (projection, then
# visibility); ten times KERNEL_ATOL.
KERNEL_CHAIN_ATOL = 1e-4

# The same float32 computation of an order-1 point by two routes: a bake on CPU and on CUDA (which may
# contract to FMA), a joint-plane vertex bound to the parent bone or to the child bone, a baked extent
# against the baked points. Absolute, with rtol=EXACT.
FLOAT32_ATOL = 1e-5

# Our float32 skinned points against UsdSkel's own float32 ComputeSkinnedPoints (points a few units from
# the origin), in skeleton space, and moved to the mesh's own space through two more float32-rounded
# transforms.
USDSKEL_POINTS_ATOL = 1e-5
USDSKEL_POINTS_IN_MESH_SPACE_ATOL = 2e-5

# The visible projection's margin (second best - best) / |v - a|: a ratio of float32 differences.
MARGIN_RTOL = 1e-3
MARGIN_ATOL = 1e-4

# The binding report's largest gap ratio |a_j - a_i| / |v_j - v_i|, float32 attachments.
GAP_RATIO_RTOL = 1e-4

# Edges whose gap ratio may fall either side of the report's cut (3.0) in float32 against float64.
GAP_CUT_EDGES = 2

# Vertices whose doubtful flags (binding report) may fall either side of a cut (the clamp overshoot, the
# runner-up margin) in float32 against float64, per flag.
DOUBTFUL_CUT_VERTICES = 2

# kernels/math.py's inline sin_cos against float64 sine and cosine, arguments up to 1e4 in magnitude
# (its docstring's bound; measured 9.2e-8).
SIN_COS_ATOL = 2e-7

# Float32 sums of a few order-1 terms against exact values: the unit cube's volume from its 12
# triangles (FLOAT32_SUM_ATOL), one triangle's volume term (FLOAT32_ROUNDING_ATOL).
FLOAT32_SUM_ATOL = 1e-6
FLOAT32_ROUNDING_ATOL = 1e-7

# Dihedral angles in degrees from float32 normals (acos is steep near 0 degrees).
ANGLE_DEGREES_ATOL = 1e-4

# METHOD.md 11.8's LBS joint thickness cos(theta / 2), measured on the capped cylinder's rings.
LBS_THICKNESS_ATOL = 1e-3

# The automatic influence L_j = 1.5 r_j, r_j measured on a 24-sided tube (not a circle).
INFLUENCE_RTOL = 1e-3

# A leaf bone's tail reaches the farthest vertex beyond it along the centroid direction, not exactly
# along the bone it continues (test_rig's four fingertip points).
LEAF_TAIL_ATOL = 0.05

# METHOD.md's baselines on the cylinder elbow at 135 degrees (compare --json): LBS's worst zone volume
# change (-21.98 %) within half a percentage point, DQS's bulge (0.107) within 0.01.
BASELINE_VOLUME_PERCENT_ATOL = 0.5
BASELINE_BULGE_ATOL = 0.01

# Rest pose and rigid motion: relative to the mesh's bounding-box diagonal (the 1e-6).
REST_POSE_RELATIVE = 1e-6
RIGID_RELATIVE = 2e-6

# Parity of our lbs/dqs bakes with UsdSkel's own skinning, relative to the bounding-box diagonal.
USDSKEL_PARITY_RELATIVE = 1e-5

# Host-side float64 math against an independent float64 computation (USD's Gf and UsdSkel, the NumPy
# and SciPy references, analytic values).
HOST_ATOL = 1e-9

# Host-side float64 math on data that carries float32 rounding: a binding's t and offsets (stored as
# float32), points jittered by 1e-7.
HOST_FLOAT32_ATOL = 1e-6

# A float64 identity that only round-off separates (the polar factors multiplied back, a quaternion
# product against two rotations in turn).
FLOAT64_ROUNDING_ATOL = 1e-12

# Committed usd_examples/ against a fresh regeneration: float64 generator math may round differently
# across NumPy and BLAS builds before it is written as float32 text.
GENERATED_EXAMPLE_ATOL = 1e-6

# Normals of a float32 mesh (unit vectors).
NORMAL_ATOL = 1e-5

# Corners whose authored rest normals agree this closely share a smoothing group
# (warpdeform.deform.geometry quantises them to 1e-4).
SAME_NORMAL_ATOL = 1e-4

# Contraction keeps a tube within its length: float64 sparse solves, a few ulps of slack.
CONTRACTION_SLACK = 1e-6

# A marching-cubes vertex of a capsule body against the capsule surface it lies on, in grid cells (the
# linear interpolation along a cell edge cuts the corner of surfaces curved on the scale of a cell:
# fingers of 1-2 cells' radius reach 0.46 cells on the randomised family).
MARCHING_CUBES_SURFACE_CELLS = 0.5

# Pictures (tests/test_render.py). Per-vertex metric kernels (float32) against their float64 NumPy
# references: ratios of order 1 (edge strain, bulge) and a ratio of two float32 sums of tetrahedron
# volumes (the fan volume change, whose rest fans can be small: relative slack).
PICTURE_METRIC_RTOL = 1e-4
PICTURE_METRIC_ATOL = 1e-4
# A rendered mesh's coverage against the independent rasterisation of its triangles: the smallest
# intersection-over-union accepted (the 95 %); edge pixels of MSAA may fall either side.
COVERAGE_MIN_IOU = 0.95
# A heat map read back at a vertex's pixel: within this many steps of the 256-entry colour map beyond the
# values of the vertex's one-ring (the pixel lies in one of its triangles, whose values interpolate them).
HEATMAP_LUT_STEPS = 1.5
# Bone colours read back from a lit picture: the largest hue distance (hue in [0, 1)) of a pixel to its
# bone's palette hue for 90 % of the coloured pixels (the light kit's warm and cool lights tint slightly).
BONE_HUE_ATOL = 0.01
# Sketch camera (SKETCH.md section 1): our float64 pixel of a USD camera against
# Gf.Frustum.ComputeViewMatrix() * ComputeProjectionMatrix() (float64 too, pixels of order 1000).
FRUSTUM_PIXEL_ATOL = 1e-9

# G-buffer (SKETCH.md 5.2) against a float64 NumPy Moller-Trumbore cast of the same rays:
# - face ids agree on at least this fraction of pixels (the 99.9 %);
# - a disagreement is allowed only where the reference's hit lies this close (smallest barycentric) to
#   a shared edge, where either face is right and float32 picks one;
# - barycentrics: float32 ray-triangle round-off over triangles ~0.3 units across, amplified on grazing
#   hits near the outline (1.8e-5 measured on the two-sphere test mesh);
# - view depth relative to itself (float32 of an order-5 depth), and the hit positions projected back
#   onto their pixel centres, in pixels.
GBUFFER_FACE_AGREEMENT = 0.999
GBUFFER_EDGE_TIE = 1e-4
BARYCENTRIC_ATOL = 1e-4
GBUFFER_DEPTH_RTOL = 1e-5
GBUFFER_REPROJECTION_PX = 1e-3

# Arc-length resampling of a finely drawn polyline (400 points on a circle of radius 100 px): the chord
# between two samples falls short of their arc-length step where it cuts a polyline corner.
STROKE_SPACING_RTOL = 1e-3

# Sketch posing (SKETCH.md 9.1, 9.3; tests/test_sketch_pose.py): strokes synthesised from a known target
# pose, solved from the rest pose.
# - the projected solved joints against the projected target joints, pixels (the 0.5 px; the
#   arc-length correspondence of 256-sample strokes that cut the polyline's corners leaves ~0.1 px);
# - the in-plane angle of every projected bone against the target's, degrees (the 1 degree);
# - a reachable target with stretch on (SKETCH.md 9.1: < 0.05 px), and the stretch factor it finds
#   against the stroke's 1.25 in view_plane mode: the strokes' arc-length correspondence (~0.1 px over
#   bones of 75-95 px) moves each factor by up to 0.2 % (sphere mode reaches a target a little inside a
#   bone's length by tilting it in depth instead, so its factors are not compared);
# - a stroke rotated rigidly about the chain root (SKETCH.md 9.3.4): exact up to the solver tolerance;
# - knot moved away and back (SKETCH.md 9.3.5): the pose agrees to this many radians.
POSE_JOINT_PX = 0.5
POSE_ANGLE_DEGREES = 1.0
POSE_STRETCH_PX = 0.05
POSE_STRETCH_RTOL = 3e-3
POSE_EXACT_PX = 1e-3
KNOT_IDEMPOTENCE_RAD = 1e-8
# - SKETCH.md 9.1's curve_px_max of an exactly reachable target (its "< 1 px"), with strokes whose
#   knots are the joints joined by straight segments (knot_type "polyline"): a Catmull-Rom curve through
#   a polyline drawn with sharp corners bulges up to 1.9 px between its knots, which the curve metric
#   would charge the solver for (0.09 px measured with polyline knots).
POSE_CURVE_PX = 1.0

# Silhouette over-sketching (SKETCH.md 6; tests/test_sketch_surface.py): strokes 3-5 px outside a silhouette
# part (sine bumps) on a 2342-vertex sphere (160x120, perspective and orthographic), the packaged arm
# (320x180) and CesiumMan (320x240):
# - the stroke's distance to the re-rendered, re-extracted silhouette (the mean < 1 px and
#   max < 2.5 px; measured 0.21-0.41 px mean and 0.53-1.71 px max, the largest on CesiumMan where a
#   stroke end meets a sharp turn of the contour: the silhouette pixel centres sit up to half a pixel
#   inside the true contour, and pixel tracing cuts corners);
# - libigl's ARAP (spokes energy) against the NumPy/SciPy local-global reference on a 98-vertex sphere,
#   scene units (measured 5e-6 over 0.26 displacements: libigl fits the rotations in single precision).
SURFACE_SILHOUETTE_MEAN_PX = 1.0
SURFACE_SILHOUETTE_MAX_PX = 2.5
ARAP_REFERENCE_ATOL = 5e-5

# Surface edit layers (SKETCH.md 6.6; tests/test_edits.py), points a few units from the origin in float32:
# - the attachment frame kernel's rotation of s plus a' against the attachment kernel's own output with
#   length adjustment, crease and clamp off (the same float32 operations in two kernels);
# - a baked edit read back in each frame's vertex frames, R^T L^-1 (p_edited - p_plain), against the stored
#   w(f) delta: the float32 rounding of the edited point (ulp ~5e-7 at |p| ~ 5) through the frame;
# - the LBS polar / DQS frames (rotation matrix entries) against float64 NumPy: Warp's float32 svd3 of a
#   scaled, blended matrix (2.8e-7 measured on the tube).
# Measured: 9.6e-7, 1.5e-7 and 2.8e-7 (the bound is float32 rounding of order-5 points with 10x margin).
EDIT_FRAME_ATOL = 1e-5
EDIT_BAKE_ATOL = 1e-5
EDIT_SKIN_FRAME_ATOL = 1e-5

# The interactive viewer (tests/test_viewer.py):
# - VIEWER_CAMERA_PX: the SketchCamera the viewer derives from its VTK camera against VTK's own
#   world -> display transform (float64 both; VTK composes the view and projection matrices in another
#   order), pixels;
# - VIEWER_POSE_ATOL: the viewer's solved pose against the pose `warpdeform pose` writes from the viewer's
#   saved document: the same float64 solve on both sides, read back from the layer's float32 quaternions and
#   translations (rounding ~6e-8 of unit quaternions), so entries of the joint-to-skeleton transforms of a
#   7-unit arm agree to float32 rounding.
VIEWER_CAMERA_PX = 1e-6
VIEWER_POSE_ATOL = 1e-5

# Blender's corner normals against the USD normals it imported (unit vectors): Blender stores custom
# normals in its own compressed per-corner space (measured 4.7e-4 on the baked arm).
BLENDER_NORMAL_ATOL = 2e-3
