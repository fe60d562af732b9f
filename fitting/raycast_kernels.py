"""Warp kernels for nearest ray/triangle hits (paper §4.3 step 3, eqs. 2-3).

`moller_trumbore_nearest` is Möller & Trumbore's test (float64), brute force over all triangles
for each ray; `mesh_query_nearest` asks a `wp.Mesh` BVH the same question (`wp.mesh_query_ray`,
float32) and is the cross-check. Both are two-sided (a ray from inside a muscle hits the back of
its exit triangle), one thread per ray, no atomics: the same bits for the same inputs.
"""

import warp as wp

#: Rays within this sine of a triangle's plane count as parallel to it.
PARALLEL_EPS = wp.constant(wp.float64(1.0e-12))


@wp.kernel
def moller_trumbore_nearest(
    tri_v0: wp.array[wp.vec3d],
    tri_e1: wp.array[wp.vec3d],
    tri_e2: wp.array[wp.vec3d],
    origins: wp.array[wp.vec3d],
    dirs: wp.array[wp.vec3d],
    min_t: wp.float64,
    max_t: wp.float64,
    out_t: wp.array[wp.float64],
    out_tri: wp.array[wp.int32],
):
    """Per ray r: the least t in (min_t, max_t) with origins[r] + t dirs[r] on a triangle f
    (corner tri_v0[f], edges tri_e1[f] = V1 - V0, tri_e2[f] = V2 - V0; (F,) each, precomputed so
    the inner loop reads three contiguous arrays, ~1.5x faster than gathering vertices), and
    that triangle (lowest index on ties); max_t and -1 if none. t is in multiples of
    |dirs[r]|. Float64 throughout: in float32 the t of rays that meet small triangles far from
    their origin carries errors of ~1e-5 of the mesh size."""
    r = wp.tid()
    o = origins[r]
    d = dirs[r]
    zero = wp.float64(0.0)
    d_len2 = wp.dot(d, d)
    best_t = max_t
    best = wp.int32(-1)
    for f in range(tri_v0.shape[0]):
        e1 = tri_e1[f]
        e2 = tri_e2[f]
        p = wp.cross(d, e2)
        det = wp.dot(e1, p)
        if det == zero:
            continue
        # Eq. 3 with the division by det postponed to accepted hits (sign folded in): faster.
        sgn = wp.sign(det)
        adet = wp.abs(det)
        tv = o - tri_v0[f]
        u = wp.dot(tv, p) * sgn
        if u < zero or u > adet:
            continue
        q = wp.cross(tv, e1)
        v = wp.dot(d, q) * sgn
        if v < zero or u + v > adet:
            continue
        t = wp.dot(e2, q) * sgn
        if t > min_t * adet and t < best_t * adet:
            # |det| = |d . (e1 x e2)|: a ray within PARALLEL_EPS (sine) of the triangle's plane
            # is parallel to it. Tested last: only candidate hits pay for the cross product.
            n = wp.cross(e1, e2)
            if det * det > PARALLEL_EPS * PARALLEL_EPS * d_len2 * wp.dot(n, n):
                best_t = t / adet
                best = wp.int32(f)
    out_t[r] = best_t
    out_tri[r] = best


@wp.kernel
def mesh_query_nearest(
    mesh: wp.uint64,
    origins: wp.array[wp.vec3],
    dirs: wp.array[wp.vec3],
    max_t: float,
    out_t: wp.array[float],
    out_tri: wp.array[wp.int32],
):
    """Per ray r: nearest hit of `mesh` by `wp.mesh_query_ray`; max_t and -1 if none."""
    r = wp.tid()
    hit = wp.mesh_query_ray(mesh, origins[r], dirs[r], max_t)
    if hit.result:
        out_t[r] = hit.t
        out_tri[r] = hit.face
    else:
        out_t[r] = max_t
        out_tri[r] = -1
