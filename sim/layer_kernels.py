"""Warp kernels of the layer metrics (`sim.layer_metrics`): skin self-intersection.

Every kernel takes flat typed arrays, inputs first and outputs last; each output element is
written by one thread, so the same inputs give the same counts.
"""

import warp as wp


@wp.func
def segment_crosses_triangle(p: wp.vec3, q: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """1 if the segment [p, q] crosses the triangle (a, b, c) (Moller-Trumbore with the ray
    parameter in [0, 1]; a segment in the triangle's plane does not count), else 0."""
    d = q - p
    e1 = b - a
    e2 = c - a
    h = wp.cross(d, e2)
    det = wp.dot(e1, h)
    hit = int(0)
    if wp.abs(det) > 1.0e-18:
        inv = 1.0 / det
        s = p - a
        u = inv * wp.dot(s, h)
        if u >= 0.0 and u <= 1.0:
            qv = wp.cross(s, e1)
            v = inv * wp.dot(d, qv)
            if v >= 0.0 and u + v <= 1.0:
                t = inv * wp.dot(e2, qv)
                if t >= 0.0 and t <= 1.0:
                    hit = 1
    return hit


@wp.kernel
def intersecting_pairs(
    mesh: wp.uint64,
    points: wp.array[wp.vec3],
    faces: wp.array[wp.int32],
    count: wp.array[wp.int32],
):
    """count[t]: triangles u > t that share no vertex with triangle t and intersect it (an edge
    of one crosses the other), found through the BVH of `mesh` (the same points and faces)."""
    t = wp.tid()
    i0 = faces[3 * t]
    i1 = faces[3 * t + 1]
    i2 = faces[3 * t + 2]
    a = points[i0]
    b = points[i1]
    c = points[i2]
    lo = wp.min(wp.min(a, b), c)
    hi = wp.max(wp.max(a, b), c)
    query = wp.mesh_query_aabb(mesh, lo, hi)
    u = int(0)
    n = int(0)
    while wp.mesh_query_aabb_next(query, u):
        if u > t:
            j0 = faces[3 * u]
            j1 = faces[3 * u + 1]
            j2 = faces[3 * u + 2]
            shared = (j0 == i0 or j0 == i1 or j0 == i2 or j1 == i0 or j1 == i1 or j1 == i2) or (
                j2 == i0 or j2 == i1 or j2 == i2
            )
            if not shared:
                d = points[j0]
                e = points[j1]
                f = points[j2]
                hits = segment_crosses_triangle(a, b, d, e, f)
                hits += segment_crosses_triangle(b, c, d, e, f)
                hits += segment_crosses_triangle(c, a, d, e, f)
                hits += segment_crosses_triangle(d, e, a, b, c)
                hits += segment_crosses_triangle(e, f, a, b, c)
                hits += segment_crosses_triangle(f, d, a, b, c)
                if hits > 0:
                    n += 1
    count[t] = n
