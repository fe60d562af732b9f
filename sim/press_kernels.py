"""Warp kernels that keep the muscles under the deformed skin (the last stage of a frame).

The skin and the muscles are layers: where the skin comes closer to a muscle than it was at
rest, the muscle is pressed flat under it rather than passing through. `muscle_surface` builds
every muscle's surface points in the stage layout (`exports.usd_static`: per muscle its origin,
S rings of n points, its insertion) from the bulged slices and the moved sites, then presses each
point below the tangent planes of a few skin vertices that were near it and above it at rest
(`sim.deformer.press_planes`): a point closer than its clearance to such a plane, or beyond it,
moves along the plane's normal until it is the clearance inside. Several planes rather than
one because the skin slides over the muscles: the plane of the one nearest vertex at rest
tilts away in a crease and would let the muscle through.

One thread per surface point, gathers only, so the same inputs give the same bits.
"""

import warp as wp


@wp.kernel
def vertex_normals(
    skin: wp.array[wp.vec3],
    skin_faces: wp.array[wp.int32],
    vertex_face_offsets: wp.array[wp.int32],
    vertex_faces: wp.array[wp.int32],
    normals: wp.array[wp.vec3],
):
    """Per skin vertex: the unit sum of its triangles' area vectors (zero where they cancel)."""
    v = wp.tid()
    n = wp.vec3(0.0)
    k = vertex_face_offsets[v]
    while k < vertex_face_offsets[v + 1]:
        f = vertex_faces[k]
        a = skin[skin_faces[3 * f]]
        n += wp.cross(skin[skin_faces[3 * f + 1]] - a, skin[skin_faces[3 * f + 2]] - a)
        k += 1
    length = wp.length(n)
    if length > 0.0:
        n = n / length
    normals[v] = n


@wp.kernel
def muscle_surface(
    slice_c: wp.array[wp.vec3],
    slice_a0: wp.array[wp.vec3],
    slice_a1: wp.array[wp.vec3],
    sites: wp.array[wp.vec3],
    site_offsets: wp.array[wp.int32],
    ring_cos: wp.array[float],
    ring_sin: wp.array[float],
    skin: wp.array[wp.vec3],
    skin_normals: wp.array[wp.vec3],
    point_vertices: wp.array[wp.int32],
    clearance: wp.array[float],
    n_slices: int,
    n_planes: int,
    press: int,
    points: wp.array[wp.vec3],
):
    """points[i]: surface point i of muscle m = i / (S n + 2) (n = ring_cos.shape[0]).

    Row 0 of a muscle is its origin (first site), the last row its insertion (last site), the
    rows between ring s, angle k: c + cos_k A0 + sin_k A1 of slice (m, s). With press != 0 the
    point x is then taken below the tangent planes of its skin vertices point_vertices[i K ..
    i K + K - 1] (K = n_planes, -1: unused) in turn: x -= e n_v with e = (x - skin[v]) . n_v +
    clearance[i] whenever e > 0 (n_v the vertex's unit normal).
    """
    i = wp.tid()
    n = ring_cos.shape[0]
    per = n_slices * n + 2
    m = i // per
    r = i - m * per
    x = wp.vec3(0.0)
    if r == 0:
        x = sites[site_offsets[m]]
    elif r == per - 1:
        x = sites[site_offsets[m + 1] - 1]
    else:
        s = (r - 1) // n
        k = r - 1 - s * n
        j = m * n_slices + s
        x = slice_c[j] + ring_cos[k] * slice_a0[j] + ring_sin[k] * slice_a1[j]
    if press != 0:
        c = clearance[i]
        q = i * n_planes
        while q < (i + 1) * n_planes:
            v = point_vertices[q]
            if v >= 0:
                normal = skin_normals[v]
                e = wp.dot(x - skin[v], normal) + c
                if e > 0.0:
                    x = x - e * normal
            q += 1
    points[i] = x


@wp.kernel
def bone_clearance(
    active: wp.array[wp.int32],
    bone_points: wp.array[wp.vec3],
    bone_normals: wp.array[wp.vec3],
    bone_point_segments: wp.array[wp.int32],
    seg_rot: wp.array[wp.mat33],
    seg_trans: wp.array[wp.vec3],
    vertex_points: wp.array[wp.int32],
    clearance: wp.array[float],
    n_planes: int,
    skin: wp.array[wp.vec3],
):
    """In place, per skin vertex v of `active`: v is taken outside the tangent planes of its bone
    points (slots v K .. v K + K - 1 of vertex_points, K = n_planes, -1: unused) by at least the
    slot's clearance: with the bone point b and its normal n moved by their segment,
    v += e n whenever e = clearance - (v - b) . n > 0. Each thread reads and writes its own
    vertex only."""
    v = active[wp.tid()]
    x = skin[v]
    q = v * n_planes
    while q < (v + 1) * n_planes:
        b = vertex_points[q]
        if b >= 0:
            s = bone_point_segments[b]
            point = seg_rot[s] * bone_points[b] + seg_trans[s]
            normal = seg_rot[s] * bone_normals[b]
            e = clearance[q] - wp.dot(x - point, normal)
            if e > 0.0:
                x = x + e * normal
        q += 1
    skin[v] = x
