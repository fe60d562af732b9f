"""Warp kernels for muscle morphing (paper §4.4), used by `fitting.morph`.

One thread per query point or per ray, flat typed arrays (inputs first, outputs last), no
atomics: the same bits for the same inputs.

Signs. Skin: `wp.mesh_query_point`'s sign (a vote of three ray first-hits; the skin is closed
and consistently wound), which agrees with the winding number on 400k points within ~3 cm of
john's and mary's skins; the cheaper angle-weighted pseudo-normal sign
(`mesh_query_point_sign_normal`) gets 8 (john) and 100 (mary) of them wrong, some 1 cm outside
between the fingers, so it is not used. Where a point is known to be inside (it lies on a ray
from an inside centre before the ray's first skin hit) only the unsigned distance is queried.
Bones: a sample stops at a bone surface, i.e. when its path from the slice centre crosses a
bone triangle (ray queries, two-sided: right for open and flipped meshes too); the inside test
of points (slice centres) is the generalised winding number
(`mesh_query_point_sign_winding_number`, the mesh built with support_winding_number=True).
"""

import warp as wp


@wp.func
def _grad(off: wp.vec3, d: float, sign: float, face_normal: wp.vec3) -> wp.vec3:
    """Unit gradient of a signed distance: from the closest point towards the query point when
    outside (sign > 0), away from it when inside; the face normal when the point is on it."""
    if d > 0.0:
        return off * (sign / d)
    return face_normal


@wp.func
def _signed_closest(
    mesh: wp.uint64, p: wp.vec3, face: int, u: float, v: float, sign: float, on_surface: wp.vec3
):
    """Signed distance sign |p - x| from p to its closest mesh point x (face, u, v) and the
    unit gradient (`_grad`; `on_surface` where p lies on the mesh)."""
    off = p - wp.mesh_eval_position(mesh, face, u, v)
    d = wp.length(off)
    return sign * d, _grad(off, d, sign, on_surface)


@wp.kernel
def skin_sdf(
    mesh: wp.uint64,
    points: wp.array[wp.vec3],
    max_dist: float,
    dist: wp.array[float],
    grad: wp.array[wp.vec3],
):
    """dist[i]: signed distance of points[i] to a closed skin (negative inside, ray-vote sign);
    grad[i]: its unit gradient (-grad goes deeper into the skin). NaN and zero where no face lies
    within max_dist (pass a bound larger than the scene)."""
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point(mesh, p, max_dist)
    if q.result:
        normal = wp.mesh_eval_face_normal(mesh, q.face)
        d, g = _signed_closest(mesh, p, q.face, q.u, q.v, q.sign, normal)
        dist[i] = d
        grad[i] = g
    else:
        dist[i] = wp.nan
        grad[i] = wp.vec3(0.0, 0.0, 0.0)


@wp.kernel
def skin_depth_known_inside(
    mesh: wp.uint64,
    points: wp.array[wp.vec3],
    use_sign: wp.array[wp.int32],
    max_dist: float,
    dist: wp.array[float],
    grad: wp.array[wp.vec3],
):
    """Signed distance of points known to be inside the skin: -(unsigned distance), with the
    gradient pointing away from the closest point (towards the skin). Where signed[i] != 0 the
    sign is queried instead (ray vote), for points whose ray saw a suspicious first hit. Points
    with no face within max_dist get -max_dist (deep inside) and a zero gradient."""
    i = wp.tid()
    p = points[i]
    if use_sign[i] != 0:
        q = wp.mesh_query_point(mesh, p, max_dist)
        if q.result:
            normal = wp.mesh_eval_face_normal(mesh, q.face)
            d, g = _signed_closest(mesh, p, q.face, q.u, q.v, q.sign, normal)
            dist[i] = d
            grad[i] = g
        else:
            dist[i] = -max_dist
            grad[i] = wp.vec3(0.0, 0.0, 0.0)
    else:
        q = wp.mesh_query_point_no_sign(mesh, p, max_dist)
        if q.result:
            normal = wp.mesh_eval_face_normal(mesh, q.face)
            d, g = _signed_closest(mesh, p, q.face, q.u, q.v, -1.0, normal)
            dist[i] = d
            grad[i] = g
        else:
            dist[i] = -max_dist
            grad[i] = wp.vec3(0.0, 0.0, 0.0)


@wp.kernel
def bone_sdf(
    mesh: wp.uint64,
    points: wp.array[wp.vec3],
    max_dist: float,
    accuracy: float,
    threshold: float,
    dist: wp.array[float],
    grad: wp.array[wp.vec3],
):
    """Signed distance to the union of the bones, the sign from the winding number (> threshold:
    inside, dist < 0); grad points out of the bones. Points with no face within max_dist get
    dist = max_dist, grad = 0 (pass a bound larger than the scene)."""
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist, accuracy, threshold)
    if q.result:
        d, g = _signed_closest(mesh, p, q.face, q.u, q.v, q.sign, wp.vec3(0.0, 0.0, 0.0))
        dist[i] = d
        grad[i] = g
    else:
        dist[i] = max_dist
        grad[i] = wp.vec3(0.0, 0.0, 0.0)


@wp.kernel
def slice_samples_admissible(
    skin: wp.uint64,
    bones: wp.uint64,
    slice_ids: wp.array[wp.int32],
    centres: wp.array[wp.vec3],
    axis0: wp.array[wp.vec3],
    axis1: wp.array[wp.vec3],
    scale_good: wp.array[float],
    scale: wp.array[float],
    margin: wp.array[float],
    cos_theta: wp.array[float],
    sin_theta: wp.array[float],
    max_dist: float,
    skin_violation: wp.array[wp.int32],
    in_bone: wp.array[wp.int32],
):
    """The iterative method's test, the definitions taken literally: thread a * n + j is sample
    j (n = len(cos_theta)) of slice s = slice_ids[a], p(k) = centres[s] + k d with
    d = cos_j axis0[s] + sin_j axis1[s], tested at k = scale[a], its last admissible scale
    being scale_good[a].

    skin_violation = 1 unless the signed distance of p(scale) to the skin (ray-vote sign, no
    distance bound short of max_dist) is <= -margin[s]. in_bone = 1 if the sample entered a
    bone since its last admissible position: the segment p(scale_good) -> p(scale) crosses a
    bone triangle (two-sided, so open and flipped bone meshes stop it too)."""
    tid = wp.tid()
    n = cos_theta.shape[0]
    a = tid / n
    j = tid - a * n
    s = slice_ids[a]
    d = cos_theta[j] * axis0[s] + sin_theta[j] * axis1[s]
    k = scale[a]
    p = centres[s] + k * d
    viol = int(1)
    q = wp.mesh_query_point(skin, p, max_dist)
    if q.result:
        dist = wp.length(p - wp.mesh_eval_position(skin, q.face, q.u, q.v))
        if q.sign < 0.0 and dist >= margin[s]:
            viol = 0
    skin_violation[tid] = viol
    entered = int(0)
    k_good = scale_good[a]
    if k > k_good and wp.length(d) > 0.0:
        # t is in multiples of |d|, so the segment is t in (0, k - k_good].
        if wp.mesh_query_ray_anyhit(bones, centres[s] + k_good * d, d, k - k_good):
            entered = 1
    in_bone[tid] = entered


@wp.kernel
def cast_room(
    skin: wp.uint64,
    bones: wp.uint64,
    origins: wp.array[wp.vec3],
    dirs: wp.array[wp.vec3],
    reach: wp.array[float],
    skin_extra: float,
    t_skin: wp.array[float],
    cos_skin: wp.array[float],
    skin_front: wp.array[wp.int32],
    t_bone: wp.array[float],
):
    """The direct method's ray cast: per ray r from origins[r] along the unit dirs[r], only as far
    as the ray needs to look: reach[r] (the max dilation's distance) + skin_extra for the skin,
    and up to the skin hit (at most reach[r]) for the bones.

    Outputs t_skin[r], the distance to the first skin hit; cos_skin[r] = |n . dir|, the cosine of
    the angle between the ray and that triangle's normal; skin_front[r] = 1 if the triangle was
    hit from the front (a ray from inside should leave through a back face: a front hit means it
    slipped through a crack); t_bone[r], the distance to the first bone hit (two-sided triangles,
    so open or flipped bone meshes stop a ray too). Where nothing is hit: t = inf, cosine 1,
    skin_front 0."""
    r = wp.tid()
    o = origins[r]
    d = dirs[r]
    inf = wp.inf
    reach_skin = reach[r] + skin_extra
    hs = wp.mesh_query_ray(skin, o, d, reach_skin)
    bone_reach = reach[r]
    if hs.result:
        t_skin[r] = hs.t
        cos_skin[r] = wp.abs(wp.dot(hs.normal, d))
        skin_front[r] = wp.where(hs.sign > 0.0, 1, 0)
        bone_reach = wp.min(bone_reach, hs.t)
    else:
        t_skin[r] = inf
        cos_skin[r] = 1.0
        skin_front[r] = 0
    hb = wp.mesh_query_ray(bones, o, d, bone_reach)
    if hb.result:
        t_bone[r] = hb.t
    else:
        t_bone[r] = inf
