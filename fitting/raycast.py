"""Nearest ray/triangle hits for any triangle mesh (paper §4.3 step 3), on a Warp device.

`cast_rays` is the Möller-Trumbore kernel in float64, brute force over the triangles (right for
muscle meshes of a few thousand triangles); `cast_rays_mesh` answers the same question through a
`wp.Mesh` BVH and `wp.mesh_query_ray` (the cross-check, and the fast path for big meshes such
as a skin). Both return t = inf and tri = -1 for rays that hit nothing before max_t.
"""

from __future__ import annotations

import numpy as np

from scenes.errors import InputError


def _check_mesh(vertices: np.ndarray, faces: np.ndarray, dtype=np.float32):
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise InputError(f"vertices: expected a non-empty array of shape (V, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InputError("vertices: contains NaN or infinite coordinates")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise InputError(f"faces: expected a non-empty array of shape (F, 3), got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise InputError(f"faces: expected integer vertex indices, got dtype {f.dtype}")
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(
            f"faces: vertex indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]"
        )
    return v.astype(dtype), f.astype(np.int32).ravel()


def _check_rays(origins: np.ndarray, dirs: np.ndarray, dtype=np.float32):
    o = np.asarray(origins)
    d = np.asarray(dirs)
    if o.ndim != 2 or o.shape[1] != 3:
        raise InputError(f"origins: expected an array of shape (R, 3), got {o.shape}")
    if d.shape != o.shape:
        raise InputError(f"dirs: expected shape {o.shape} like origins, got {d.shape}")
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
        raise InputError("origins/dirs: contain NaN or infinite values")
    if np.any(np.einsum("ij,ij->i", d, d) == 0.0):
        raise InputError("dirs: contains zero-length ray directions")
    return o.astype(dtype), d.astype(dtype)


def _finish(t, tri) -> tuple[np.ndarray, np.ndarray]:
    t = t.numpy().astype(np.float64)
    tri = tri.numpy()
    t[tri < 0] = np.inf
    return t, tri


def _max_t(max_t: float, dtype) -> float:
    if not max_t > 0.0:
        raise InputError(f"max_t: expected a positive distance, got {max_t}")
    return float(min(max_t, np.finfo(dtype).max))


def cast_rays(
    vertices: np.ndarray,
    faces: np.ndarray,
    origins: np.ndarray,
    dirs: np.ndarray,
    max_t: float = np.inf,
    device: str = "cpu",
    min_t: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of each ray on a triangle mesh, Möller-Trumbore brute force (Warp kernel).

    Args:
        vertices: (V, 3) mesh vertices, metres.
        faces: (F, 3) integer vertex indices; winding does not matter (two-sided).
        origins: (R, 3) ray origins.
        dirs: (R, 3) ray directions, non-zero; t is measured in multiples of |dirs[r]|, so pass
            unit vectors to get distances.
        max_t: hits at t >= max_t are ignored.
        device: Warp device, "cpu" by default.
        min_t: hits at t <= min_t are ignored (0: strictly positive hits).

    Returns:
        t (R,) float64 nearest hit parameter (inf where none), tri (R,) int32 index of the hit
        triangle (-1 where none; the lowest index when several share the nearest t).

    Computed in float64 (vertices are not rounded to float32), so it is also the accuracy
    reference for `cast_rays_mesh`, which works in float32.
    """
    import warp as wp

    from fitting.raycast_kernels import moller_trumbore_nearest

    v, f = _check_mesh(vertices, faces, np.float64)
    o, d = _check_rays(origins, dirs, np.float64)
    n = len(o)
    if n == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int32)
    tri = v[f.reshape(-1, 3)]
    out_t = wp.empty(n, dtype=wp.float64, device=device)
    out_tri = wp.empty(n, dtype=wp.int32, device=device)
    wp.launch(
        moller_trumbore_nearest,
        dim=n,
        inputs=[
            wp.array(np.ascontiguousarray(tri[:, 0]), dtype=wp.vec3d, device=device),
            wp.array(tri[:, 1] - tri[:, 0], dtype=wp.vec3d, device=device),
            wp.array(tri[:, 2] - tri[:, 0], dtype=wp.vec3d, device=device),
            wp.array(o, dtype=wp.vec3d, device=device),
            wp.array(d, dtype=wp.vec3d, device=device),
            wp.float64(min_t),
            wp.float64(_max_t(max_t, np.float64)),
        ],
        outputs=[out_t, out_tri],
        device=device,
    )
    return _finish(out_t, out_tri)


def build_warp_mesh(vertices: np.ndarray, faces: np.ndarray, device: str = "cpu"):
    """A `wp.Mesh` (BVH) of the triangle mesh (vertices (V, 3), faces (F, 3)) on `device`;
    build once and pass to `cast_rays_mesh(..., mesh=...)` when casting many batches."""
    import warp as wp

    v, f = _check_mesh(vertices, faces)
    return wp.Mesh(
        points=wp.array(v, dtype=wp.vec3, device=device),
        indices=wp.array(f, dtype=wp.int32, device=device),
    )


def cast_rays_mesh(
    vertices: np.ndarray | None,
    faces: np.ndarray | None,
    origins: np.ndarray,
    dirs: np.ndarray,
    max_t: float = np.inf,
    device: str = "cpu",
    mesh=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of each ray through a `wp.Mesh` BVH (`wp.mesh_query_ray`, float32); same
    arguments and results as `cast_rays` (hits at t >= 0; t within a few 1e-6 of the mesh size of
    `cast_rays`' except for rays grazing a triangle). Pass a prebuilt `mesh` (from
    `build_warp_mesh`, on the same device) to skip the BVH build; vertices/faces are then
    ignored and may be None."""
    import warp as wp

    from fitting.raycast_kernels import mesh_query_nearest

    if mesh is None:
        mesh = build_warp_mesh(vertices, faces, device)
    o, d = _check_rays(origins, dirs)
    n = len(o)
    if n == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int32)
    out_t = wp.empty(n, dtype=float, device=device)
    out_tri = wp.empty(n, dtype=wp.int32, device=device)
    wp.launch(
        mesh_query_nearest,
        dim=n,
        inputs=[
            mesh.id,
            wp.array(o, dtype=wp.vec3, device=device),
            wp.array(d, dtype=wp.vec3, device=device),
            _max_t(max_t, np.float32),
        ],
        outputs=[out_t, out_tri],
        device=device,
    )
    return _finish(out_t, out_tri)
