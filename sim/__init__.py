"""Per-frame work: the MuJoCo articulated body, BVH retargeting, Warp deformation kernels,
metrics and the command line."""
