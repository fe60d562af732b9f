"""Warp kernels of the fit-quality queries (`fitting.criteria_scene`) and of the per-frame layer
metrics: inside a closed skin by a first-hit ray vote, the distance to one of several meshes,
and the signed distance to a union of parts by their winding numbers.

Flat typed arrays, inputs first and outputs last; one thread writes each output element, so
the same inputs give the same bits. Positions are float32, metres.
"""

import numpy as np
import warp as wp

#: Ray directions of the skin inside test: generic (no axis or mesh-edge alignment), unnormalised.
SKIN_RAYS = np.array([[0.5773503, 0.5773503, 0.5773503], [-0.3, 0.81, -0.5], [0.7, -0.2, -0.68]])


@wp.kernel
def first_hit_inside_kernel(
    mesh: wp.uint64,
    points: wp.array[wp.vec3],
    directions: wp.array[wp.vec3],
    max_t: float,
    inside: wp.array[wp.int32],
):
    """inside[i] = 1 if most rays from points[i] along `directions` (R,) first hit a triangle
    from its back (the point is inside a closed outward-wound mesh), else 0. A ray that hits
    nothing within max_t votes outside; casting stops once a side has the majority."""
    i = wp.tid()
    p = points[i]
    n = directions.shape[0]
    votes_in = wp.int32(0)
    votes_out = wp.int32(0)
    for r in range(n):
        if 2 * votes_in <= n and 2 * votes_out < n:  # still undecided
            q = wp.mesh_query_ray(mesh, p, wp.normalize(directions[r]), max_t)
            if q.result and q.sign < 0.0:
                votes_in += 1
            else:
                votes_out += 1
    inside[i] = wp.where(2 * votes_in > n, 1, 0)


@wp.kernel
def closest_distance_kernel(
    mesh_ids: wp.array[wp.uint64],
    points: wp.array[wp.vec3],
    point_mesh: wp.array[wp.int32],
    max_dist: float,
    distance: wp.array[float],
):
    """distance[i] = unsigned distance from points[i] to mesh mesh_ids[point_mesh[i]]; NaN if
    no triangle lies within max_dist."""
    i = wp.tid()
    p = points[i]
    mesh = mesh_ids[point_mesh[i]]
    q = wp.mesh_query_point_no_sign(mesh, p, max_dist)
    if q.result:
        distance[i] = wp.length(p - wp.mesh_eval_position(mesh, q.face, q.u, q.v))
    else:
        distance[i] = wp.nan


@wp.func
def segment_distance(p: wp.vec3, a: wp.vec3, b: wp.vec3):
    """Distance from p to the segment [a, b]."""
    ab = b - a
    t = wp.clamp(wp.dot(p - a, ab) / wp.max(wp.dot(ab, ab), 1.0e-30), 0.0, 1.0)
    return wp.length(p - (a + t * ab))


@wp.kernel
def union_signed_distance_kernel(
    points: wp.array[wp.vec3],
    max_dist: wp.array[float],
    mesh_ids: wp.array[wp.uint64],
    box_lo: wp.array[wp.vec3],
    box_hi: wp.array[wp.vec3],
    cap_start: wp.array[wp.int32],
    cap_a: wp.array[wp.vec3],
    cap_b: wp.array[wp.vec3],
    cap_r: wp.array[float],
    accuracy: float,
    threshold: float,
    outside_too: int,
    distance: wp.array[float],
    part: wp.array[wp.int32],
):
    """Signed distance to a union of parts (meshes mesh_ids (B,)): the minimum over parts of
    each part's signed distance.

    Inside some part (winding number > threshold): distance[i] = -(depth in the deepest
    containing part), part[i] = that part. Else, if outside_too != 0: the least distance to a
    part surface below max_dist[i] and that part; otherwise (or when no surface is nearer)
    max_dist[i] and -1. Ties go to the lower index. The winding number is evaluated only where
    a part can contain the point: inside its bounding box [box_lo, box_hi] and, if the part
    has capsules (cap_start[b] < cap_start[b+1]), within cap_r of one of its segments
    [cap_a, cap_b] (a necessary condition the caller guarantees).
    """
    i = wp.tid()
    p = points[i]
    best = max_dist[i]
    best_part = wp.int32(-1)
    depth = wp.float32(0.0)
    inside_part = wp.int32(-1)
    for b in range(mesh_ids.shape[0]):
        lo = box_lo[b]
        hi = box_hi[b]
        gap = wp.length(wp.max(wp.max(lo - p, p - hi), wp.vec3(0.0)))
        mesh = mesh_ids[b]
        reasons = wp.int32(0)  # > 0: the part may contain p
        if gap == 0.0:
            if cap_start[b] == cap_start[b + 1]:
                reasons += 1
            for k in range(cap_start[b], cap_start[b + 1]):
                if segment_distance(p, cap_a[k], cap_b[k]) <= cap_r[k]:
                    reasons += 1
        if reasons > 0:
            # any point in the box has its closest surface point within the box diagonal
            q = wp.mesh_query_point_sign_winding_number(
                mesh, p, wp.length(hi - lo) + 1.0e-3, accuracy, threshold
            )
            if q.result:
                d = wp.length(p - wp.mesh_eval_position(mesh, q.face, q.u, q.v))
                if q.sign < 0.0:
                    if d > depth or inside_part < 0:
                        depth = d
                        inside_part = b
                elif outside_too != 0 and d < best:
                    best = d
                    best_part = b
        elif outside_too != 0 and inside_part < 0 and gap < best:
            q = wp.mesh_query_point_no_sign(mesh, p, best)
            if q.result:
                d = wp.length(p - wp.mesh_eval_position(mesh, q.face, q.u, q.v))
                if d < best:
                    best = d
                    best_part = b
    if inside_part >= 0:
        distance[i] = -depth
        part[i] = inside_part
    else:
        distance[i] = best
        part[i] = best_part
