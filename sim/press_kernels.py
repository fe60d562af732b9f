"""Warp kernels that keep the muscles under the deformed skin (the last stage of a frame).

The skin and the muscles are layers: where the skin comes closer to a muscle than it was at
rest, the muscle is pressed flat under it rather than passing through. `muscle_surface` builds
every muscle's surface points in the stage layout (`exports.usd_static`: per muscle its origin,
S rings of n points, its insertion) from the bulged slices and the moved sites, then presses each
point below the tangent planes of a few skin vertices that were near it and above it at rest
(`sim.deform_model.press_planes`): a point closer than its clearance to such a plane, or beyond it,
moves along the plane's normal until it is the clearance inside. Several planes rather than
one because the skin slides over the muscles: the plane of the one nearest vertex at rest
tilts away in a crease and would let the muscle through. `press_tracked` then follows the skin
as it slides: each point keeps the skin vertex nearest to it from frame to frame and is pressed
under that vertex's planes and its neighbours' (a muscle's chord that cuts across the inside of
a deep bend meets skin that was elsewhere at rest).

One thread per surface point, gathers only, so the same inputs (and, for `press_tracked`, the
same frames before them since the last `Deformer.reset`) give the same bits.
"""

import numpy as np
import warp as wp

from fitting.criteria_kernels import SKIN_RAYS

#: The inside test (`inside_by_rays`): longest ray (m, longer than any body), most crossings
#: counted along one ray, and the step past each crossing (m).
RAY_LENGTH = wp.constant(10.0)
RAY_HITS = wp.constant(16)
RAY_STEP = wp.constant(1.0e-5)
#: Its three directions: those of the fit's inside test, normalised.
_UNIT_RAYS = SKIN_RAYS / np.linalg.norm(SKIN_RAYS, axis=1, keepdims=True)
RAY_A = wp.constant(wp.vec3(*_UNIT_RAYS[0]))
RAY_B = wp.constant(wp.vec3(*_UNIT_RAYS[1]))
RAY_C = wp.constant(wp.vec3(*_UNIT_RAYS[2]))


@wp.kernel
def face_cross(skin: wp.array[wp.vec3], skin_faces: wp.array[wp.int32], crosses: wp.array[wp.vec3]):
    """Per triangle f (corners skin_faces[3f:3f+3] = a, b, c): (b - a) x (c - a), twice its
    area vector (m^2)."""
    f = wp.tid()
    a = skin[skin_faces[3 * f]]
    crosses[f] = wp.cross(skin[skin_faces[3 * f + 1]] - a, skin[skin_faces[3 * f + 2]] - a)


@wp.kernel
def vertex_normals(
    crosses: wp.array[wp.vec3],
    vertex_face_offsets: wp.array[wp.int32],
    vertex_faces: wp.array[wp.int32],
    normals: wp.array[wp.vec3],
):
    """Per skin vertex: the unit sum of its triangles' area vectors (`face_cross` or
    `sim.deform_kernels.face_geometry`: any common scale; CSR vertex_face_offsets,
    vertex_faces), zero where they cancel. Each triangle's cross product once rather than once
    per corner: the normals, wanted four times a frame, cost half."""
    v = wp.tid()
    n = wp.vec3(0.0)
    k = vertex_face_offsets[v]
    while k < vertex_face_offsets[v + 1]:
        n += crosses[vertex_faces[k]]
        k += 1
    length = wp.length(n)
    if length > 0.0:
        n = n / length
    normals[v] = n


@wp.func
def chain_ellipse(
    slice_c: wp.array[wp.vec3],
    slice_a0: wp.array[wp.vec3],
    slice_a1: wp.array[wp.vec3],
    origin: wp.vec3,
    insertion: wp.vec3,
    m: int,
    n_slices: int,
    link: int,
):
    """Centre and axes of ellipse `link` of muscle m's chain [origin (axes 0), slice 0 ..
    slice S-1, insertion (axes 0)] (`scenes.muscle_mesh.surface_rings`)."""
    if link == 0:
        return origin, wp.vec3(0.0), wp.vec3(0.0)
    if link > n_slices:
        return insertion, wp.vec3(0.0), wp.vec3(0.0)
    j = m * n_slices + link - 1
    return slice_c[j], slice_a0[j], slice_a1[j]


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
    ring_links: wp.array[wp.int32],
    ring_t: wp.array[float],
    n_slices: int,
    n_rings: int,
    n_planes: int,
    press: int,
    points: wp.array[wp.vec3],
):
    """points[i]: surface point i of muscle m = i / (R n + 2) (n = ring_cos.shape[0], R =
    n_rings).

    Row 0 of a muscle is its origin (first site), the last row its insertion (last site), the
    rows between ring r, angle q: c + cos_q A0 + sin_q A1 of the ellipse that blends, by t =
    ring_t[m R + r], the chain's ellipses ring_links[m R + r] and the next (`chain_ellipse`,
    `scenes.muscle_mesh.surface_rings`). With press != 0 the
    point x is then taken below the tangent planes of its skin vertices point_vertices[i K ..
    i K + K - 1] (K = n_planes, -1: unused) in turn: x -= e n_v with e = (x - skin[v]) . n_v +
    clearance[i] whenever e > 0 (n_v the vertex's unit normal).
    """
    i = wp.tid()
    n = ring_cos.shape[0]
    per = n_rings * n + 2
    m = i // per
    r = i - m * per
    origin = sites[site_offsets[m]]
    insertion = sites[site_offsets[m + 1] - 1]
    x = origin
    if r == per - 1:
        x = insertion
    elif r > 0:
        ring = (r - 1) // n
        k = r - 1 - ring * n
        link = ring_links[m * n_rings + ring]
        t = ring_t[m * n_rings + ring]
        c0, p0, q0 = chain_ellipse(
            slice_c, slice_a0, slice_a1, origin, insertion, m, n_slices, link
        )
        centre = c0
        a0 = p0
        a1 = q0
        if t > 0.0:
            c1, p1, q1 = chain_ellipse(
                slice_c, slice_a0, slice_a1, origin, insertion, m, n_slices, link + 1
            )
            centre = c0 + t * (c1 - c0)
            a0 = p0 + t * (p1 - p0)
            a1 = q0 + t * (q1 - q0)
        x = centre + ring_cos[k] * a0 + ring_sin[k] * a1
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


@wp.func
def crossings_along(skin_mesh: wp.uint64, b: wp.vec3, direction: wp.vec3):
    """The skin's winding number at b counted along one ray: +1 for every triangle the ray
    leaves through (hit from its back), -1 for every one it enters (at most RAY_HITS)."""
    count = int(0)
    origin = b
    hits = int(0)
    while hits < RAY_HITS:
        q = wp.mesh_query_ray(skin_mesh, origin, direction, RAY_LENGTH)
        if q.result:
            if q.sign < 0.0:
                count += 1
            else:
                count -= 1
            origin = origin + (q.t + RAY_STEP) * direction
            hits += 1
        else:
            hits = RAY_HITS
    return count


@wp.func
def inside_by_rays(skin_mesh: wp.uint64, b: wp.vec3):
    """Whether b lies inside the skin: along most of three rays in generic directions (`RAY_A`,
    `RAY_B`, `RAY_C`) the skin winds round b (`crossings_along` > 0),
    so a point inside two overlapping sheets of skin (a thigh pressed into the belly) is
    inside, as the generalised winding number of `sim.layer_metrics` has it."""
    votes = int(0)
    if crossings_along(skin_mesh, b, RAY_A) > 0:
        votes += 1
    if crossings_along(skin_mesh, b, RAY_B) > 0:
        votes += 1
    if votes == 1:
        if crossings_along(skin_mesh, b, RAY_C) > 0:
            votes += 1
    return votes >= 2


@wp.func
def depth_under_skin(
    b: wp.vec3,
    skin_mesh: wp.uint64,
    skin_normals: wp.array[wp.vec3],
    skin_faces: wp.array[wp.int32],
    reach: float,
):
    """(depth, outward, face, closest): how far b lies inside the skin (m, negative outside):
    the distance to the closest skin point c, signed by the skin's normal there (the vertex
    normals interpolated, which do not depend on which of several equally near faces is found,
    as a face's own normal would in a crease), that normal, the closest face (-1: none within
    `reach`) and c. Half the cost of the pseudo-normal sign query; where that normal says
    outside, `inside_by_rays` decides (a few points a frame)."""
    q = wp.mesh_query_point_no_sign(skin_mesh, b, reach)
    if q.result:
        f = q.face * 3
        n = (
            q.u * skin_normals[skin_faces[f]]
            + q.v * skin_normals[skin_faces[f + 1]]
            + (1.0 - q.u - q.v) * skin_normals[skin_faces[f + 2]]
        )
        length = wp.length(n)
        if length > 0.0:
            n = n / length
            c = wp.mesh_eval_position(skin_mesh, q.face, q.u, q.v)
            d = wp.length(c - b)
            if wp.dot(c - b, n) < 0.0:
                # In a tight crease (the armpit, the groin) the interpolated normal can face
                # the wrong way; rays settle whether b is really outside.
                if not inside_by_rays(skin_mesh, b):
                    d = -d
            return d, n, q.face, c
    return 0.0, wp.vec3(0.0), -1, b


@wp.kernel
def bone_depths(
    bone_points: wp.array[wp.vec3],
    skin_mesh: wp.uint64,
    skin_normals: wp.array[wp.vec3],
    skin_faces: wp.array[wp.int32],
    reach: float,
    depth: wp.array[float],
):
    """depth[i]: how far bone_points[i] lies inside the skin (`depth_under_skin`), NaN where no
    face lies within `reach` (m)."""
    i = wp.tid()
    d, _out, f, _c = depth_under_skin(bone_points[i], skin_mesh, skin_normals, skin_faces, reach)
    if f < 0:
        d = wp.nan
    depth[i] = d


@wp.func
def ask_push(
    b: wp.vec3,
    bone_normal: wp.vec3,
    clearance: float,
    skin_mesh: wp.uint64,
    skin_normals: wp.array[wp.vec3],
    skin_faces: wp.array[wp.int32],
    reach: float,
    min_facing: float,
    outside_facing: float,
    push: wp.array[float],
):
    """The bone press's ask of one moved bone point b (outward normal `bone_normal`): the skin
    must lie at least `clearance` (m) outside it (`depth_under_skin`, within `reach`, m); where
    it lies closer by e, each vertex of the closest face asks to be pushed out by e (push (V,)
    keeps the largest ask: an atomic max, which does not depend on the order of the threads).
    Only where the way out and the bone's normal agree (cosine >= `min_facing`, or >=
    `outside_facing` for a point outside the skin, d < 0) is that skin over the bone: in a
    crease the closest skin can be the other side's (the belly's over the thigh's bone).
    Returns 1 where it asked, or where the point is outside the skin but its closest skin faces
    away (a second pass looks again once the skin round it has been pushed: a neck vertebra
    7-17 mm into the mouth, whose nearest wall is edge-on to it: mary walk 1.9 -> 1.4 mm beyond
    rest), else 0. The skin's triangles are larger than the bones' sharp features (the
    trochanters, the edges of the shoulder blades), so the bone is tested against the skin's
    faces, not the skin's vertices against the bone."""
    d, out, face, _c = depth_under_skin(b, skin_mesh, skin_normals, skin_faces, reach)
    e = clearance - d
    asked = int(0)
    if face >= 0 and e > 0.0:
        facing = wp.dot(out, bone_normal)
        if facing >= min_facing or (d < 0.0 and facing >= outside_facing):
            f = face * 3
            wp.atomic_max(push, skin_faces[f], e)
            wp.atomic_max(push, skin_faces[f + 1], e)
            wp.atomic_max(push, skin_faces[f + 2], e)
            asked = 1
        elif d < 0.0:
            asked = 1
    return asked


@wp.kernel
def bone_press_requests(
    bone_points: wp.array[wp.vec3],
    bone_normals: wp.array[wp.vec3],
    bone_point_segments: wp.array[wp.int32],
    seg_rot: wp.array[wp.mat33],
    seg_trans: wp.array[wp.vec3],
    clearance: wp.array[float],
    skin_normals: wp.array[wp.vec3],
    skin_faces: wp.array[wp.int32],
    skin_mesh: wp.uint64,
    reach: float,
    min_facing: float,
    outside_facing: float,
    testing: wp.array[wp.int32],
    push: wp.array[float],
    asking: wp.array[wp.int32],
):
    """Per bone point i with testing[i] != 0 (rest coordinates and outward normal, moved by its
    segment): its `ask_push` against the skin's BVH, asking[i] the result (0 where not tested:
    the second pass tests only the points that asked in the first)."""
    i = wp.tid()
    asking[i] = 0
    if testing[i] == 0:
        return
    s = bone_point_segments[i]
    rot = seg_rot[s]
    b = rot * bone_points[i] + seg_trans[s]
    asking[i] = ask_push(
        b,
        rot * bone_normals[i],
        clearance[i],
        skin_mesh,
        skin_normals,
        skin_faces,
        reach,
        min_facing,
        outside_facing,
        push,
    )


@wp.func
def walk_to_nearest(
    x: wp.vec3,
    v: int,
    skin: wp.array[wp.vec3],
    neighbour_offsets: wp.array[wp.int32],
    neighbours: wp.array[wp.int32],
    steps: int,
):
    """The skin vertex reached from vertex v by at most `steps` moves over the vertex graph
    (CSR neighbour_offsets, neighbours) towards x, each to the nearest neighbour while that is
    nearer to x than the vertex it stands on."""
    best = wp.length_sq(x - skin[v])
    step = int(0)
    while step < steps:
        moved = v
        k = neighbour_offsets[v]
        while k < neighbour_offsets[v + 1]:
            u = neighbours[k]
            d = wp.length_sq(x - skin[u])
            if d < best:
                best = d
                moved = u
            k += 1
        if moved == v:
            step = steps
        else:
            v = moved
            step += 1
    return v


@wp.func
def closest_on_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """The barycentric weights (of a, b, c) of the point of triangle abc closest to p (the
    Voronoi-region walk of Ericson, Real-Time Collision Detection, 5.1.5)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return wp.vec3(1.0, 0.0, 0.0)
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return wp.vec3(0.0, 1.0, 0.0)
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        return wp.vec3(1.0 - t, t, 0.0)
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return wp.vec3(0.0, 0.0, 1.0)
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        return wp.vec3(1.0 - t, 0.0, t)
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return wp.vec3(0.0, 1.0 - t, t)
    total = va + vb + vc
    if total <= 0.0:  # degenerate (zero-area) triangle: its nearest corner
        return wp.vec3(1.0, 0.0, 0.0)
    v = vb / total
    w = vc / total
    return wp.vec3(1.0 - v - w, v, w)


@wp.kernel
def bone_press_tracked(
    bone_points: wp.array[wp.vec3],
    bone_normals: wp.array[wp.vec3],
    bone_point_segments: wp.array[wp.int32],
    seg_rot: wp.array[wp.mat33],
    seg_trans: wp.array[wp.vec3],
    clearance: wp.array[float],
    rest_depth: wp.array[float],
    skin: wp.array[wp.vec3],
    skin_normals: wp.array[wp.vec3],
    skin_faces: wp.array[wp.int32],
    neighbour_offsets: wp.array[wp.int32],
    neighbours: wp.array[wp.int32],
    vertex_face_offsets: wp.array[wp.int32],
    vertex_faces: wp.array[wp.int32],
    skin_mesh: wp.uint64,
    reach: float,
    min_facing: float,
    outside_facing: float,
    near: float,
    slack: float,
    steps: int,
    nearest: wp.array[wp.int32],
    push: wp.array[float],
    asking: wp.array[wp.int32],
):
    """The first pass of the bone press (`ask_push` per bone point i, skin in metres), with
    the skin over each point tracked from frame to frame so that the BVH is asked only where a
    push may be due. nearest[i] (in place) walks the skin's vertex graph towards the moved point
    b (`walk_to_nearest`); the closest point of that vertex's triangles gives a distance t and,
    by the interpolated vertex normals there, a side. Where b is inside by that side, t >=
    `near` (m: the clearance and a margin for nearer skin off the vertex's triangles) and t is
    no more than `slack` (m) beyond rest_depth[i] (further: the walk may have stopped in a
    fold), the point's own skin is clear of it and it asks nothing (asking[i] = 0); elsewhere
    `ask_push` decides, as in `bone_press_requests`. Each thread writes its own nearest[i]."""
    i = wp.tid()
    asking[i] = 0
    s = bone_point_segments[i]
    rot = seg_rot[s]
    b = rot * bone_points[i] + seg_trans[s]
    v = walk_to_nearest(b, nearest[i], skin, neighbour_offsets, neighbours, steps)
    nearest[i] = v
    best = float(1.0e30)
    side = float(0.0)
    k = vertex_face_offsets[v]
    while k < vertex_face_offsets[v + 1]:
        f = 3 * vertex_faces[k]
        ia = skin_faces[f]
        ib = skin_faces[f + 1]
        ic = skin_faces[f + 2]
        w = closest_on_triangle(b, skin[ia], skin[ib], skin[ic])
        c = w[0] * skin[ia] + w[1] * skin[ib] + w[2] * skin[ic]
        distance = wp.length_sq(c - b)
        if distance < best:
            best = distance
            side = wp.dot(
                c - b, w[0] * skin_normals[ia] + w[1] * skin_normals[ib] + w[2] * skin_normals[ic]
            )
        k += 1
    t = wp.sqrt(best)
    if side > 0.0 and t >= near and t <= rest_depth[i] + slack:
        return
    asking[i] = ask_push(
        b,
        rot * bone_normals[i],
        clearance[i],
        skin_mesh,
        skin_normals,
        skin_faces,
        reach,
        min_facing,
        outside_facing,
        push,
    )


@wp.kernel
def spread_push(
    offsets: wp.array[wp.int32],
    neighbours: wp.array[wp.int32],
    push: wp.array[float],
    share: float,
    spread: wp.array[float],
):
    """spread[v] = max(push[v], share * the largest push of v's neighbours (CSR offsets,
    neighbours)): a push reaches one ring further, falling off, so the skin bends over a bone
    instead of creasing around the three vertices of one face."""
    v = wp.tid()
    e = push[v]
    k = offsets[v]
    while k < offsets[v + 1]:
        e = wp.max(e, share * push[neighbours[k]])
        k += 1
    spread[v] = e


@wp.kernel
def apply_push(
    normals: wp.array[wp.vec3],
    spread: wp.array[float],
    push: wp.array[float],
    skin: wp.array[wp.vec3],
):
    """In place per skin vertex v: skin[v] += spread[v] normals[v] (m); push[v] = 0 for the
    next frame's asks."""
    v = wp.tid()
    e = spread[v]
    if e > 0.0:
        skin[v] = skin[v] + e * normals[v]
    push[v] = 0.0


@wp.kernel
def press_tracked(
    skin: wp.array[wp.vec3],
    skin_normals: wp.array[wp.vec3],
    neighbour_offsets: wp.array[wp.int32],
    neighbours: wp.array[wp.int32],
    skin_faces: wp.array[wp.int32],
    crosses: wp.array[wp.vec3],
    vertex_face_offsets: wp.array[wp.int32],
    vertex_faces: wp.array[wp.int32],
    point_vertices: wp.array[wp.int32],
    clearance: wp.array[float],
    rest_distance: wp.array[float],
    skin_mesh: wp.uint64,
    slack: float,
    near: float,
    n_planes: int,
    steps: int,
    nearest: wp.array[wp.int32],
    points: wp.array[wp.vec3],
):
    """In place, per muscle surface point i (skin and points in metres; crosses (F,) the skin
    triangles' `face_cross`, of the same skin):

    1. nearest[i], or the nearer of its rest-time plane vertices point_vertices[i K .. i K + K
       - 1] (K = n_planes, -1: unused), walks the skin's vertex graph (CSR neighbour_offsets,
       neighbours) towards points[i]: at most `steps` moves, each to the nearest neighbour
       while that is nearer.
    2. If the vertex found is more than `slack` (m) further from the point than the point was
       from the skin at rest (rest_distance[i]), or the point is less than `near` (m) under
       its tangent plane and one of its triangles is turned against its normal, the walk may
       be caught in a fold: the skin's BVH (`skin_mesh`, refitted this frame) gives the
       closest skin point instead (`depth_under_skin`), its nearest corner becomes the vertex,
       and a point outside the skin there is put clearance[i] under that closest point along
       its triangle's normal.
    3. The point is taken below the tangent planes of the vertex, of its neighbours and of its
       triangles by clearance[i], one after the other as in `muscle_surface`, skipping the
       planes that face against the vertex's normal (folded skin).
    4. Where the skin is folded (steps 2 or 3), rays (`inside_by_rays`) check that the point
       ended inside; one left outside goes through its closest skin point to clearance[i]
       beyond it.

    The walk starts from the last frame's vertex, so it follows the skin as it slides over the
    muscles: where a muscle's chord cuts across the inside of a bend (behind the knee, in the
    hip crease, under the arm) the rest-time planes of `muscle_surface` belong to skin that has
    slid away, and these do not. Each thread reads and writes its own point and vertex only.
    """
    i = wp.tid()
    x = points[i]
    v = nearest[i]
    best = wp.length_sq(x - skin[v])
    q = i * n_planes
    while q < (i + 1) * n_planes:
        u = point_vertices[q]
        if u >= 0:
            d = wp.length_sq(x - skin[u])
            if d < best:
                best = d
                v = u
        q += 1
    v = walk_to_nearest(x, v, skin, neighbour_offsets, neighbours, steps)
    best = wp.length_sq(x - skin[v])
    c = clearance[i]
    reach = wp.sqrt(best)
    # A walk that ends in a fold (a triangle of its vertex turned against the vertex's normal,
    # the hip's crease in a sit) may have stopped short of nearer skin across the fold.
    up = skin_normals[v]
    folded = bool(False)
    if wp.dot(x - skin[v], up) > -near:
        k = vertex_face_offsets[v]
        while k < vertex_face_offsets[v + 1]:
            if wp.dot(crosses[vertex_faces[k]], up) < 0.0:
                folded = True
            k += 1
    if reach > rest_distance[i] + slack or folded:
        depth, _out, f, closest = depth_under_skin(
            x, skin_mesh, skin_normals, skin_faces, reach + slack
        )
        if f >= 0:
            for corner in range(3):
                u = skin_faces[3 * f + corner]
                d = wp.length_sq(x - skin[u])
                if corner == 0 or d < best:
                    best = d
                    v = u
            if depth < 0.0:
                normal = crosses[f]
                if wp.length(normal) > 0.0:
                    x = closest - c * wp.normalize(normal)
    nearest[i] = v
    up = skin_normals[v]
    e = wp.dot(x - skin[v], up) + c
    if e > 0.0:
        x = x - e * up
    # A plane that faces against the vertex's normal belongs to skin folded over in a crease
    # (the hip's in a sit): its "below" can be outside (pressing under it pushed a buttock
    # muscle point 3.5 cm out through the fold), so it is skipped, and where one was, rays
    # tell whether the point ended inside.
    k = neighbour_offsets[v]
    while k < neighbour_offsets[v + 1]:
        u = neighbours[k]
        normal = skin_normals[u]
        e = wp.dot(x - skin[u], normal) + c
        if e > 0.0:
            if wp.dot(normal, up) > 0.0:
                x = x - e * normal
            else:
                folded = True
        k += 1
    k = vertex_face_offsets[v]
    while k < vertex_face_offsets[v + 1]:
        f = vertex_faces[k]
        a = skin[skin_faces[3 * f]]
        normal = crosses[f]
        length = wp.length(normal)
        if length > 0.0:
            normal = normal / length
            e = wp.dot(x - a, normal) + c
            if e > 0.0:
                if wp.dot(normal, up) > 0.0:
                    x = x - e * normal
                else:
                    folded = True
        k += 1
    if folded and not inside_by_rays(skin_mesh, x):
        # Outside in a fold, where no normal can be trusted: through the closest skin point
        # to the clearance beyond it.
        hit = wp.mesh_query_point_no_sign(skin_mesh, x, RAY_LENGTH)
        if hit.result:
            closest = wp.mesh_eval_position(skin_mesh, hit.face, hit.u, hit.v)
            gap = closest - x
            if wp.length(gap) > 0.0:
                x = closest + c * wp.normalize(gap)
    points[i] = x


@wp.func
def edge_push(
    a: wp.vec3,
    b: wp.vec3,
    start: int,
    skin: wp.array[wp.vec3],
    skin_normals: wp.array[wp.vec3],
    neighbour_offsets: wp.array[wp.int32],
    neighbours: wp.array[wp.int32],
    clearance: float,
    min_length: float,
    steps: int,
):
    """How far (m) and along which unit direction the middle of the muscle edge a-b must move
    to lie `clearance` under the tangent plane of its nearest skin vertex (found by walking
    from vertex `start`); 0 for an edge shorter than `min_length`, a middle already under, or
    a vertex whose normal faces against `start`'s."""
    if wp.length(b - a) < min_length:
        return 0.0, wp.vec3(0.0)
    middle = 0.5 * (a + b)
    v = walk_to_nearest(middle, start, skin, neighbour_offsets, neighbours, steps)
    up = skin_normals[v]
    e = wp.dot(middle - skin[v], up) + clearance
    if e > 0.0:
        return e, up
    return 0.0, up


@wp.func
def stays_under(
    x: wp.vec3, own: int, clearance: float, skin: wp.array[wp.vec3], normals: wp.array[wp.vec3]
):
    """Whether x is at least `clearance` under the tangent plane of skin vertex `own`."""
    return wp.dot(x - skin[own], normals[own]) + clearance <= 0.0


@wp.kernel
def edge_pushes(
    before: wp.array[wp.vec3],
    skin: wp.array[wp.vec3],
    skin_normals: wp.array[wp.vec3],
    neighbour_offsets: wp.array[wp.int32],
    neighbours: wp.array[wp.int32],
    clearance: wp.array[float],
    nearest: wp.array[wp.int32],
    edges: wp.array[wp.int32],
    points_per_muscle: int,
    min_length: float,
    steps: int,
    pushes: wp.array[float],
    directions: wp.array[wp.vec3],
):
    """Per muscle mesh edge k (ends a = edges[2k] < b = edges[2k + 1], rows of `before`; a
    muscle owns `points_per_muscle` rows, its first and last its origin and insertion): the
    push its middle needs (`edge_push`, from a's tracked vertex nearest[a]), and how far
    each end moves for it, pushes[2k] (a) and pushes[2k + 1] (b) along -directions[k]: both
    by the push, or one by twice it where the other cannot take it (an origin or insertion,
    which stay, or a point the push would take above its own tracked vertex's tangent plane,
    `stays_under`: in the inside of a bent elbow the two ends lie under skin facing opposite
    ways); an end the push would take above its own plane gets 0."""
    k = wp.tid()
    a = edges[2 * k]
    b = edges[2 * k + 1]
    e, up = edge_push(
        before[a],
        before[b],
        nearest[a],
        skin,
        skin_normals,
        neighbour_offsets,
        neighbours,
        clearance[a],
        min_length,
        steps,
    )
    directions[k] = up
    ea = float(0.0)
    eb = float(0.0)
    if e > 0.0:
        ra = a - (a // points_per_muscle) * points_per_muscle
        rb = b - (b // points_per_muscle) * points_per_muscle
        ok_a = ra != 0 and ra != points_per_muscle - 1
        ok_b = rb != 0 and rb != points_per_muscle - 1
        if ok_a:
            ok_a = stays_under(before[a] - e * up, nearest[a], clearance[a], skin, skin_normals)
        if ok_b:
            ok_b = stays_under(before[b] - e * up, nearest[b], clearance[b], skin, skin_normals)
        if ok_a and ok_b:
            ea = e
            eb = e
        elif ok_a:
            if stays_under(before[a] - 2.0 * e * up, nearest[a], clearance[a], skin, skin_normals):
                ea = 2.0 * e
        elif ok_b:
            if stays_under(before[b] - 2.0 * e * up, nearest[b], clearance[b], skin, skin_normals):
                eb = 2.0 * e
    pushes[2 * k] = ea
    pushes[2 * k + 1] = eb


@wp.kernel
def apply_edge_pushes(
    before: wp.array[wp.vec3],
    pushes: wp.array[float],
    directions: wp.array[wp.vec3],
    point_edge_offsets: wp.array[wp.int32],
    point_edges: wp.array[wp.int32],
    skin: wp.array[wp.vec3],
    skin_normals: wp.array[wp.vec3],
    neighbour_offsets: wp.array[wp.int32],
    neighbours: wp.array[wp.int32],
    nearest: wp.array[wp.int32],
    skin_mesh: wp.uint64,
    steps: int,
    points: wp.array[wp.vec3],
):
    """points[i] = before[i] moved by the largest of its edges' pushes (`edge_pushes`; its
    slots 2k + end are point_edges[point_edge_offsets[i] .. point_edge_offsets[i + 1] - 1])
    that leaves it under the tangent plane of the skin vertex nearest to where it lands (a
    walk from its tracked vertex nearest[i]) and inside the skin (`inside_by_rays` on
    `skin_mesh`, the BVH of this skin), or before[i]: far from the edge's middle the skin can
    face another way, and across the gluteal cleft a push took a point 18 mm out through the
    other buttock (the walk alone let a psoas point 12.6 mm out at the perineum)."""
    i = wp.tid()
    x = before[i]
    chosen = x
    limit = float(1.0e30)
    tries = int(0)
    while tries < 8:
        best = float(0.0)
        slot = int(-1)
        for q in range(point_edge_offsets[i], point_edge_offsets[i + 1]):
            e = pushes[point_edges[q]]
            if e > best and e < limit:
                best = e
                slot = point_edges[q]
        if slot < 0:
            tries = 8
        else:
            pushed = x - best * directions[slot // 2]
            v = walk_to_nearest(pushed, nearest[i], skin, neighbour_offsets, neighbours, steps)
            under = wp.dot(pushed - skin[v], skin_normals[v]) <= 0.0
            if under and inside_by_rays(skin_mesh, pushed):
                chosen = pushed
                tries = 8
            else:
                limit = best
                tries += 1
    points[i] = chosen
