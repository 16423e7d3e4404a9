"""Named tolerances for every numeric comparison in the tests."""

# One float32 kernel against a float64 NumPy reference (relative to the data's magnitude).
KERNEL_RTOL = 1e-5
KERNEL_ATOL = 1e-5

# Rest pose and rigid motion: relative to the mesh's bounding-box diagonal (the 1e-6).
REST_POSE_RELATIVE = 1e-6
RIGID_RELATIVE = 2e-6

# Parity of our lbs/dqs bakes with UsdSkel's own skinning, relative to the bounding-box diagonal.
USDSKEL_PARITY_RELATIVE = 1e-5

# Host-side float64 math against USD's own float64 math (Gf, UsdSkel queries).
HOST_ATOL = 1e-9

# Normals of a float32 mesh (unit vectors).
NORMAL_ATOL = 1e-5
