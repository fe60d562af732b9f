"""Warp kernel for closest skin points with an inside/outside sign (used by `fitting.bone_fit`).

`closest_point_sign` answers, per query point, the closest point on a `wp.Mesh`, the signed
distance (negative inside) and the outward direction. The sign is the generalised winding number
(`wp.mesh_query_point_sign_winding_number`, threshold 0.5), the same test as
`scenes.inside.points_inside`, unless a reference point certifies it: a point closer to its
reference than the reference's distance to the surface cannot have crossed the surface (the
straight segment between them stays off it), so it has the reference's sign. The winding number
costs ~30x a closest-point query; the certificate lets most queries skip it. One thread per
query, no atomics: the same bits for the same inputs.
"""

import warp as wp

#: Distances below this (mesh units) count as "on the surface": the outward direction then
#: comes from the face normal.
ON_SURFACE = wp.constant(1.0e-7)


@wp.kernel
def closest_point_sign(
    mesh: wp.uint64,
    points: wp.array[wp.vec3],
    ref_points: wp.array[wp.vec3],
    ref_dist: wp.array[float],
    max_dist: float,
    slack: float,
    accuracy: float,
    threshold: float,
    closest: wp.array[wp.vec3],
    normal: wp.array[wp.vec3],
    signed_dist: wp.array[float],
    used_winding: wp.array[wp.int32],
):
    """Per query i: closest[i] on the mesh, signed_dist[i] = +-|points[i] - closest[i]|
    (negative inside), normal[i] the outward unit direction at the query ((p - c) / d, or the
    face normal on the surface), used_winding[i] = 1 where the winding number was evaluated.

    ref_points[i], ref_dist[i]: a point whose signed distance is known (ref_dist 0 = none).
    When |points[i] - ref_points[i]| + slack < |ref_dist[i]| the sign of ref_dist[i] is taken
    (slack covers the float32 rounding of the reference's distance).
    No face within max_dist: closest = points[i], signed_dist = NaN, normal = 0.
    """
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_no_sign(mesh, p, max_dist)
    if not q.result:
        closest[i] = p
        normal[i] = wp.vec3(0.0)
        signed_dist[i] = wp.nan
        used_winding[i] = 0
        return
    c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
    dist = wp.length(p - c)
    rd = ref_dist[i]
    sign = float(0.0)
    if wp.length(p - ref_points[i]) + slack < wp.abs(rd):
        sign = wp.sign(rd)
        used_winding[i] = 0
    else:
        w = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist, accuracy, threshold)
        sign = w.sign
        used_winding[i] = 1
    closest[i] = c
    signed_dist[i] = sign * dist
    if dist > ON_SURFACE:
        normal[i] = (p - c) / (sign * dist)
    else:
        normal[i] = wp.mesh_eval_face_normal(mesh, q.face)
