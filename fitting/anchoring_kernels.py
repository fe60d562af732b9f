"""Warp kernels of the rest-time anchoring queries (`fitting.anchoring`): which component is
nearest a point, answered with `wp.mesh_query_point_no_sign`.

Flat typed arrays, inputs first and outputs last; each output element is written by one thread,
so the same inputs give the same bits. Positions are float32, metres.
"""

import warp as wp


@wp.kernel
def closest_on_mesh(
    mesh: wp.uint64,
    points: wp.array[wp.vec3],
    max_dist: float,
    dist: wp.array[float],
    face: wp.array[wp.int32],
):
    """Per point: distance to the closest point of `mesh` and its face; max_dist and -1 when no
    face lies within max_dist."""
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_no_sign(mesh, p, max_dist)
    if q.result:
        dist[i] = wp.length(p - wp.mesh_eval_position(mesh, q.face, q.u, q.v))
        face[i] = q.face
    else:
        dist[i] = max_dist
        face[i] = -1


@wp.kernel
def nearest_meshes(
    meshes: wp.array[wp.uint64],
    points: wp.array[wp.vec3],
    bound: wp.array[float],
    k: int,
    dist: wp.array[float],
    comp: wp.array[wp.int32],
    face: wp.array[wp.int32],
):
    """Per point i: the k meshes (components) whose closest points are nearest, within bound[i],
    sorted by distance (ties: lower mesh index first), in slots i*k .. i*k+k-1: distance, mesh
    index and closest face; unused slots keep bound[i], -1, -1. Each query is bounded by the
    current k-th distance, so far meshes cost one bounding-box test."""
    i = wp.tid()
    p = points[i]
    base = i * k
    for j in range(k):
        dist[base + j] = bound[i]
        comp[base + j] = -1
        face[base + j] = -1
    for c in range(meshes.shape[0]):
        worst = dist[base + k - 1]
        q = wp.mesh_query_point_no_sign(meshes[c], p, worst)
        if q.result:
            d = wp.length(p - wp.mesh_eval_position(meshes[c], q.face, q.u, q.v))
            if d < worst:
                j = k - 1
                while j > 0 and dist[base + j - 1] > d:
                    dist[base + j] = dist[base + j - 1]
                    comp[base + j] = comp[base + j - 1]
                    face[base + j] = face[base + j - 1]
                    j -= 1
                dist[base + j] = d
                comp[base + j] = c
                face[base + j] = q.face
