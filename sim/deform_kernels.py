"""Warp kernels of the per-frame deformation.

Per frame, in this order (`sim.deformer.Deformer.step` launches them):

1. `action_lines`: one thread per muscle. Its sites move with their segments (wrap sites where
   a line crosses a joint keep it from cutting through the joint); a cubic Hermite
   spline through them (chord-length tangents) is sampled `n_sub` times per site span; slice
   points sit at their rest arc-length fractions of the sampled length; slice frames are
   parallel-transported along the samples from the origin segment's frame (no twist flips), with
   an optional share of the insertion's twist spread along the arc length.
2. `bulge_factors` (one thread per muscle) and `bulge_slices` (one per slice): each slice keeps
   its rest offset and axes in its curve frame; the slice areas then scale by 1 + beta belly_k
   (a belly profile) with beta found by Newton steps so that the muscle's exact lofted volume
   is its rest volume, times a gain. Writes the ellipses and the anchoring rectangles (slices
   plus one rectangle at each end).
3. `anchor_skin`: one thread per skin vertex: the blend of its anchors, each re-evaluated from
   its deformed hexahedron (trilinear coordinates) or its segment (rigid local coordinates; a
   segment may spread its child's twist along its length, see `segment_point`).
4. `relax_springs`: one Jacobi iteration of edge springs plus anchor springs plus an optional
   inertia target, a gather over the CSR adjacency, for the vertices the iteration can move
   (`sim.relax_active`).
5. `face_geometry`, `region_volumes`, `restore_volume` (optional): a smooth normal offset
   around each joint that gives the skin there its rest volume back (beyond the paper: rigid
   pieces hinged at a joint centre lose volume on the inside of the bend).

`neighbour_sum` is not part of the frame: `sim.app.bench_frame` times it as the floor of one
Jacobi iteration (reading every neighbour once, nothing else).

Every kernel takes flat typed arrays, inputs first and outputs last; each output element is
written by exactly one thread (gathers, no atomics), so the same inputs give the same bits.
Positions are float32, metres.
"""

import warp as wp

from fitting.anchoring import KIND_BONE as ANCHOR_KIND_BONE
from fitting.anchoring import KIND_MUSCLE as ANCHOR_KIND_MUSCLE

#: Lengths below this (m) count as zero (coincident sites or samples).
EPS_LEN = wp.constant(1.0e-9)
#: Anchor kinds (`fitting.anchoring`): rigid on a segment, trilinear in a muscle part.
KIND_BONE = wp.constant(ANCHOR_KIND_BONE)
KIND_MUSCLE = wp.constant(ANCHOR_KIND_MUSCLE)


# --- curve helpers ----------------------------------------------------------------------------


@wp.func
def unit_or(v: wp.vec3, fallback: wp.vec3) -> wp.vec3:
    """v / |v|, or `fallback` where v is (nearly) zero."""
    n = wp.length(v)
    out = fallback
    if n > EPS_LEN:
        out = v / n
    return out


@wp.func
def transport(x: wp.vec3, a: wp.vec3, b: wp.vec3) -> wp.vec3:
    """x rotated by the minimal rotation taking unit vector a onto unit vector b (Rodrigues with
    v = a x b, c = a . b); x unchanged when a and b are opposite (no unique rotation)."""
    c = wp.dot(a, b)
    out = x
    if c > -0.999999:
        v = wp.cross(a, b)
        vx = wp.cross(v, x)
        out = x + vx + wp.cross(v, vx) / (1.0 + c)
    return out


@wp.func
def site_tangent(pts: wp.array[wp.vec3], o: int, n: int, i: int) -> wp.vec3:
    """Tangent of the site spline at site i of the muscle owning pts[o:o+n]: the unit chord at
    the ends, inside the chord-length-weighted mean of the two unit chords (Bessel's estimate,
    about unit length)."""
    out = wp.vec3(0.0, 0.0, 0.0)
    if i == 0:
        out = unit_or(pts[o + 1] - pts[o], out)
    elif i == n - 1:
        out = unit_or(pts[o + n - 1] - pts[o + n - 2], out)
    else:
        a = pts[o + i] - pts[o + i - 1]
        b = pts[o + i + 1] - pts[o + i]
        ha = wp.length(a)
        hb = wp.length(b)
        if ha <= EPS_LEN:
            out = unit_or(b, out)
        elif hb <= EPS_LEN:
            out = unit_or(a, out)
        else:
            out = (a * (hb / ha) + b * (ha / hb)) / (ha + hb)
    return out


@wp.func
def hermite_point(p0: wp.vec3, p1: wp.vec3, m0: wp.vec3, m1: wp.vec3, h: float, s: float):
    """Cubic Hermite point at s in [0, 1] of the span p0 -> p1 (length h, unit tangents m0, m1)."""
    s2 = s * s
    s3 = s2 * s
    return (
        (2.0 * s3 - 3.0 * s2 + 1.0) * p0
        + ((s3 - 2.0 * s2 + s) * h) * m0
        + (3.0 * s2 - 2.0 * s3) * p1
        + ((s3 - s2) * h) * m1
    )


@wp.func
def hermite_tangent(p0: wp.vec3, p1: wp.vec3, m0: wp.vec3, m1: wp.vec3, h: float, s: float):
    """d/ds of `hermite_point`."""
    s2 = s * s
    return (
        (6.0 * s2 - 6.0 * s) * p0
        + ((3.0 * s2 - 4.0 * s + 1.0) * h) * m0
        + (6.0 * s - 6.0 * s2) * p1
        + ((3.0 * s2 - 2.0 * s) * h) * m1
    )


@wp.func
def twist_about(u: wp.vec3, t: wp.vec3, angle: float) -> wp.vec3:
    """u (normal to unit t) rotated by `angle` radians about t."""
    return wp.cos(angle) * u + wp.sin(angle) * wp.cross(t, u)


@wp.func
def segment_point(
    p: wp.vec3,
    j: int,
    seg_rot: wp.array[wp.mat33],
    seg_trans: wp.array[wp.vec3],
    seg_heads: wp.array[wp.vec3],
    seg_axes: wp.array[wp.vec3],
    seg_inv_len: wp.array[float],
    seg_twist: wp.array[float],
) -> wp.vec3:
    """Rest point p of segment j in this frame: R_j p + t_j, after turning p about the
    segment's rest axis (through its head) by seg_twist[j] times its axial fraction in [0, 1]
    (the child's twist spread along the segment; exactly R_j p + t_j where seg_twist is 0)."""
    out = seg_rot[j] * p + seg_trans[j]
    angle = seg_twist[j]
    if angle != 0.0:
        k = seg_axes[j]
        rel = p - seg_heads[j]
        along = wp.dot(rel, k)
        a = angle * wp.clamp(along * seg_inv_len[j], 0.0, 1.0)
        c = wp.cos(a)
        turned = c * rel + wp.sin(a) * wp.cross(k, rel) + ((1.0 - c) * along) * k
        out = seg_rot[j] * (seg_heads[j] + turned) + seg_trans[j]
    return out


@wp.kernel
def action_lines(
    rest_sites: wp.array[wp.vec3],
    site_segments: wp.array[wp.int32],
    site_offsets: wp.array[wp.int32],
    seg_rot: wp.array[wp.mat33],
    seg_trans: wp.array[wp.vec3],
    seg_heads: wp.array[wp.vec3],
    seg_axes: wp.array[wp.vec3],
    seg_inv_len: wp.array[float],
    seg_twist: wp.array[float],
    wrap_from: wp.array[wp.int32],
    wrap_to: wp.array[wp.int32],
    wrap_radius: wp.array[float],
    fractions: wp.array[float],
    start_tangent_rest: wp.array[wp.vec3],
    start_u_rest: wp.array[wp.vec3],
    end_tangent_rest: wp.array[wp.vec3],
    end_u_rest: wp.array[wp.vec3],
    twist_share: float,
    n_slices: int,
    n_sub: int,
    sites: wp.array[wp.vec3],
    curve_points: wp.array[wp.vec3],
    curve_frames: wp.array[wp.mat33],
    lengths: wp.array[float],
    end_tangent: wp.array[wp.vec3],
    end_u: wp.array[wp.vec3],
    sample_points: wp.array[wp.vec3],
    sample_tangents: wp.array[wp.vec3],
    sample_u: wp.array[wp.vec3],
):
    """Per muscle m (owning sites site_offsets[m]:site_offsets[m+1], at least 2): move its sites
    with their segments (`segment_point`), place its wrap sites (wrap_from >= 0: the sites
    wrap_from / wrap_to bound its span, site_segments is the joint, wrap_radius the rest
    distance to its centre; see `sim.deform_model.wrap_sites`), sample the site spline n_sub times
    per span, and place its n_slices slices at arc-length fractions fractions[m*S:(m+1)*S]
    (increasing) of the sampled length. Frame columns (u, v, tangent): u starts as the origin
    segment's rotated rest u, carried onto the current start tangent by the minimal rotation,
    and is parallel-transported sample to sample. The end frame's twist relative to the
    insertion segment's rotated rest end u (angle theta) is spread as twist_share * theta *
    fraction. Outputs: moved sites (P),
    curve points and frames (M*S), sampled lengths (M), the transported (untwisted) end tangent
    and u (M; at rest they are the rest references), and scratch: the spline samples' points,
    unit tangents and transported u ((P - M) * n_sub; muscle m's start at
    (site_offsets[m] - m) * n_sub), computed once and read again to place the slices."""
    m = wp.tid()
    o = site_offsets[m]
    n = site_offsets[m + 1] - o
    for i in range(n):
        if wrap_from[o + i] < 0:
            sites[o + i] = segment_point(
                rest_sites[o + i],
                site_segments[o + i],
                seg_rot,
                seg_trans,
                seg_heads,
                seg_axes,
                seg_inv_len,
                seg_twist,
            )
    # Wrap sites: the point of the chord between their span's sites nearest to the joint centre,
    # pushed out to the rest distance when the chord cuts closer (a tendon over a pulley).
    for i in range(n):
        a_idx = wrap_from[o + i]
        if a_idx >= 0:
            j = site_segments[o + i]
            centre = seg_rot[j] * seg_heads[j] + seg_trans[j]
            pa = sites[a_idx]
            d = sites[wrap_to[o + i]] - pa
            tau = wp.clamp(wp.dot(centre - pa, d) / wp.max(wp.dot(d, d), EPS_LEN), 0.0, 1.0)
            near = pa + tau * d
            off = near - centre
            dist = wp.length(off)
            radius = wrap_radius[o + i]
            if dist < radius:
                fallback = seg_rot[j] * (rest_sites[o + i] - seg_heads[j])
                near = centre + radius * unit_or(off, unit_or(fallback, off))
            sites[o + i] = near

    rot0 = seg_rot[site_segments[o]]
    rot1 = seg_rot[site_segments[o + n - 1]]
    t0 = site_tangent(sites, o, n, 0)
    u0 = transport(rot0 * start_u_rest[m], rot0 * start_tangent_rest[m], t0)
    u0 = unit_or(u0 - wp.dot(u0, t0) * t0, u0)

    # Pass 1: the samples, the length and the transported u at the end.
    first = (o - m) * n_sub
    total = float(0.0)
    u = wp.vec3(u0)
    prev_p = wp.vec3(sites[o])
    prev_t = wp.vec3(t0)
    q = first
    for i in range(n - 1):
        p_a = sites[o + i]
        p_b = sites[o + i + 1]
        h = wp.length(p_b - p_a)
        m_a = site_tangent(sites, o, n, i)
        m_b = site_tangent(sites, o, n, i + 1)
        for k in range(n_sub):
            s = float(k + 1) / float(n_sub)
            p = hermite_point(p_a, p_b, m_a, m_b, h, s)
            t = unit_or(hermite_tangent(p_a, p_b, m_a, m_b, h, s), prev_t)
            total += wp.length(p - prev_p)
            u = transport(u, prev_t, t)
            sample_points[q] = p
            sample_tangents[q] = t
            sample_u[q] = u
            q += 1
            prev_p = p
            prev_t = t
    u = unit_or(u - wp.dot(u, prev_t) * prev_t, u)
    lengths[m] = total
    end_tangent[m] = prev_t
    end_u[m] = u
    target_u = transport(rot1 * end_u_rest[m], rot1 * end_tangent_rest[m], prev_t)
    theta = wp.atan2(wp.dot(wp.cross(u, target_u), prev_t), wp.dot(u, target_u))

    # Pass 2: the slices, between the samples of pass 1.
    base = m * n_slices
    k_slice = int(0)
    goal = fractions[base] * total
    walked = float(0.0)
    u = wp.vec3(u0)
    prev_p = wp.vec3(sites[o])
    prev_t = wp.vec3(t0)
    q = first
    while q < first + (n - 1) * n_sub:
        p = sample_points[q]
        t = sample_tangents[q]
        step = wp.length(p - prev_p)
        while k_slice < n_slices and goal <= walked + step:
            alpha = float(0.0)
            if step > EPS_LEN:
                alpha = (goal - walked) / step
            tan = unit_or(prev_t + alpha * (t - prev_t), prev_t)
            uk = transport(u, prev_t, tan)
            uk = unit_or(uk - wp.dot(uk, tan) * tan, uk)
            uk = twist_about(uk, tan, twist_share * theta * fractions[base + k_slice])
            curve_points[base + k_slice] = prev_p + alpha * (p - prev_p)
            curve_frames[base + k_slice] = wp.matrix_from_cols(uk, wp.cross(tan, uk), tan)
            k_slice += 1
            if k_slice < n_slices:
                goal = fractions[base + k_slice] * total
        walked += step
        u = sample_u[q]
        prev_p = p
        prev_t = t
        q += 1
    # Rounding can leave a last fraction a hair beyond the sampled length: put it at the end.
    while k_slice < n_slices:
        uk = unit_or(u - wp.dot(u, prev_t) * prev_t, u)
        uk = twist_about(uk, prev_t, twist_share * theta * fractions[base + k_slice])
        curve_points[base + k_slice] = prev_p
        curve_frames[base + k_slice] = wp.matrix_from_cols(uk, wp.cross(prev_t, uk), prev_t)
        k_slice += 1


@wp.func
def loft_volume(c0: wp.vec3, a0: wp.vec3, b0: wp.vec3, c1: wp.vec3, a1: wp.vec3, b1: wp.vec3):
    """Exact volume of the solid lofted linearly between ellipses (c0; a0, b0) and (c1; a1, b1),
    x(r, theta, s) = lerp(c, s) + r (cos theta lerp(a, s) + sin theta lerp(b, s)):
    pi (c1 - c0) . (a0 x b0 / 3 + a1 x b1 / 3 + (a0 x b1 + a1 x b0) / 6)."""
    k = wp.cross(a0, b0) / 3.0 + wp.cross(a1, b1) / 3.0
    k += (wp.cross(a0, b1) + wp.cross(a1, b0)) / 6.0
    return wp.pi * wp.dot(c1 - c0, k)


@wp.func
def muscle_volume(
    base: int,
    n_slices: int,
    origin: wp.vec3,
    insertion: wp.vec3,
    centres: wp.array[wp.vec3],
    axes0: wp.array[wp.vec3],
    axes1: wp.array[wp.vec3],
    belly: wp.array[float],
    beta: float,
    min_area_scale: float,
) -> wp.vec2:
    """Lofted volume of one muscle (cones from its origin and insertion to its end slices, m^3)
    with slice k's axes scaled by r_k = sqrt(max(min_area_scale, 1 + beta belly[k])), and its
    derivative in beta (each scaled axis a_k has d a_k / d beta = g_k a_k, g_k = belly / 2 r_k^2,
    0 where clamped)."""
    zero = wp.vec3(0.0, 0.0, 0.0)
    vol = float(0.0)
    dvol = float(0.0)
    c_prev = wp.vec3(origin)
    a_prev = wp.vec3(zero)
    b_prev = wp.vec3(zero)
    g_prev = float(0.0)
    for k in range(n_slices + 1):
        c = insertion
        a = zero
        b = zero
        g = float(0.0)
        if k < n_slices:
            i = base + k
            scale = 1.0 + beta * belly[i]
            if scale > min_area_scale:
                g = belly[i] / (2.0 * scale)
            r = wp.sqrt(wp.max(min_area_scale, scale))
            c = centres[i]
            a = r * axes0[i]
            b = r * axes1[i]
        h = c - c_prev
        same_prev = wp.cross(a_prev, b_prev)
        same = wp.cross(a, b)
        mixed = wp.cross(a_prev, b) + wp.cross(a, b_prev)
        vol += wp.pi * wp.dot(h, same_prev / 3.0 + same / 3.0 + mixed / 6.0)
        dk = (2.0 * g_prev / 3.0) * same_prev + (2.0 * g / 3.0) * same
        dk += ((g_prev + g) / 6.0) * mixed
        dvol += wp.pi * wp.dot(h, dk)
        c_prev = c
        a_prev = a
        b_prev = b
        g_prev = g
    return wp.vec2(vol, dvol)


@wp.kernel
def bulge_factors(
    curve_points: wp.array[wp.vec3],
    curve_frames: wp.array[wp.mat33],
    sites: wp.array[wp.vec3],
    site_offsets: wp.array[wp.int32],
    local_centres: wp.array[wp.vec3],
    local_axes0: wp.array[wp.vec3],
    local_axes1: wp.array[wp.vec3],
    belly: wp.array[float],
    rest_volumes: wp.array[float],
    bulge_gain: float,
    min_area_scale: float,
    n_slices: int,
    newton_steps: int,
    scratch_centres: wp.array[wp.vec3],
    scratch_axes0: wp.array[wp.vec3],
    scratch_axes1: wp.array[wp.vec3],
    beta: wp.array[float],
    volumes: wp.array[float],
):
    """Per muscle m: the unbulged slices (rest shape carried by the curve frames, written to the
    scratch arrays, M*S), their lofted volume V(0) (`volumes`), and beta = bulge_gain * b* with
    V(b*) = rest_volumes[m], by Newton steps on `muscle_volume` from 0: the belly-shaped area
    scale 1 + beta belly[k] that gives the muscle back its rest volume (0 where the volume is not
    positive)."""
    m = wp.tid()
    base = m * n_slices
    for k in range(n_slices):
        i = base + k
        frame = curve_frames[i]
        scratch_centres[i] = curve_points[i] + frame * local_centres[i]
        scratch_axes0[i] = frame * local_axes0[i]
        scratch_axes1[i] = frame * local_axes1[i]
    origin = sites[site_offsets[m]]
    insertion = sites[site_offsets[m + 1] - 1]
    v = muscle_volume(
        base,
        n_slices,
        origin,
        insertion,
        scratch_centres,
        scratch_axes0,
        scratch_axes1,
        belly,
        0.0,
        min_area_scale,
    )
    volumes[m] = v[0]
    b = float(0.0)
    target = rest_volumes[m]
    if bulge_gain != 0.0 and target > 0.0 and v[0] > 0.0:
        # Stops where a step would leave b as it is (every later step would too), and does not
        # evaluate the volume after the last step: the same b as newton_steps full steps.
        step = int(0)
        while step < newton_steps and v[1] > 0.0:
            b_next = b - (v[0] - target) / v[1]
            step += 1
            settled = b_next == b or step == newton_steps
            b = b_next
            if settled:
                break
            v = muscle_volume(
                base,
                n_slices,
                origin,
                insertion,
                scratch_centres,
                scratch_axes0,
                scratch_axes1,
                belly,
                b,
                min_area_scale,
            )
    beta[m] = bulge_gain * b


@wp.kernel
def bulge_slices(
    scratch_centres: wp.array[wp.vec3],
    scratch_axes0: wp.array[wp.vec3],
    scratch_axes1: wp.array[wp.vec3],
    sites: wp.array[wp.vec3],
    site_offsets: wp.array[wp.int32],
    box_scale: wp.array[wp.vec2],
    belly: wp.array[float],
    beta: wp.array[float],
    min_area_scale: float,
    end_box_fraction: float,
    n_slices: int,
    slice_centres: wp.array[wp.vec3],
    slice_axes0: wp.array[wp.vec3],
    slice_axes1: wp.array[wp.vec3],
    area_scale: wp.array[float],
    rect_centres: wp.array[wp.vec3],
    rect_axes0: wp.array[wp.vec3],
    rect_axes1: wp.array[wp.vec3],
):
    """Per slice i = m*S + k: area scale a = max(min_area_scale, 1 + beta[m] belly[i]), axes
    sqrt(a) times the unbulged ones. Rectangles: m*(S+2) + k + 1 is the slice's box (axes times
    box_scale); the thread of the first (last) slice also writes rectangle m*(S+2)
    (m*(S+2)+S+1): the origin (insertion) site with end_box_fraction times the unbulged box
    axes."""
    i = wp.tid()
    m = i // n_slices
    k = i - m * n_slices
    centre = scratch_centres[i]
    a0 = scratch_axes0[i]
    a1 = scratch_axes1[i]
    a = wp.max(min_area_scale, 1.0 + beta[m] * belly[i])
    r = wp.sqrt(a)
    slice_centres[i] = centre
    slice_axes0[i] = r * a0
    slice_axes1[i] = r * a1
    area_scale[i] = a
    box = box_scale[i]
    q = m * (n_slices + 2) + k + 1
    rect_centres[q] = centre
    rect_axes0[q] = (r * box[0]) * a0
    rect_axes1[q] = (r * box[1]) * a1
    if k == 0:
        rect_centres[q - 1] = sites[site_offsets[m]]
        rect_axes0[q - 1] = (end_box_fraction * box[0]) * a0
        rect_axes1[q - 1] = (end_box_fraction * box[1]) * a1
    if k == n_slices - 1:
        rect_centres[q + 1] = sites[site_offsets[m + 1] - 1]
        rect_axes0[q + 1] = (end_box_fraction * box[0]) * a0
        rect_axes1[q + 1] = (end_box_fraction * box[1]) * a1


@wp.func
def trilinear(
    c0: wp.vec3, a0: wp.vec3, b0: wp.vec3, c1: wp.vec3, a1: wp.vec3, b1: wp.vec3, x: wp.vec3
) -> wp.vec3:
    """Point of parametric coordinates x = (u, v, w) in the hexahedron spanned by the rectangles
    (c0 +- a0 +- b0) at w = 0 and (c1 +- a1 +- b1) at w = 1 (extrapolates outside [-1,1]^2 x
    [0,1]): (1-w)(c0 + u a0 + v b0) + w (c1 + u a1 + v b1)."""
    return (1.0 - x[2]) * (c0 + x[0] * a0 + x[1] * b0) + x[2] * (c1 + x[0] * a1 + x[1] * b1)


@wp.kernel
def anchor_skin(
    kinds: wp.array[wp.int32],
    indices: wp.array[wp.int32],
    coords: wp.array[wp.vec3],
    weights: wp.array[float],
    seg_rot: wp.array[wp.mat33],
    seg_trans: wp.array[wp.vec3],
    seg_heads: wp.array[wp.vec3],
    seg_axes: wp.array[wp.vec3],
    seg_inv_len: wp.array[float],
    seg_twist: wp.array[float],
    rect_centres: wp.array[wp.vec3],
    rect_axes0: wp.array[wp.vec3],
    rect_axes1: wp.array[wp.vec3],
    n_anchors: int,
    n_slices: int,
    anchored: wp.array[wp.vec3],
):
    """Per skin vertex v: the weighted mean of its n_anchors anchors (slots v*K .. v*K+K-1,
    weight 0 = unused). A bone anchor (kind 0) is rigid on segment `indices`: R p + t with p =
    coords (rest position), plus the segment's spread twist (`segment_point`). A muscle anchor
    (kind 1) has part index m*(S+1) + p, p = 0..S, the hexahedron between rectangles
    m*(S+2) + p and + p + 1, and coords (u, v, w)."""
    v = wp.tid()
    acc = wp.vec3(0.0, 0.0, 0.0)
    total = float(0.0)
    slot = v * n_anchors
    while slot < (v + 1) * n_anchors:
        wgt = weights[slot]
        if wgt > 0.0:
            idx = indices[slot]
            c = coords[slot]
            p = wp.vec3(0.0, 0.0, 0.0)
            if kinds[slot] == KIND_BONE:
                p = segment_point(
                    c, idx, seg_rot, seg_trans, seg_heads, seg_axes, seg_inv_len, seg_twist
                )
            else:
                m = idx // (n_slices + 1)
                q = idx + m
                p = trilinear(
                    rect_centres[q],
                    rect_axes0[q],
                    rect_axes1[q],
                    rect_centres[q + 1],
                    rect_axes0[q + 1],
                    rect_axes1[q + 1],
                    c,
                )
            acc += wgt * p
            total += wgt
        slot += 1
    anchored[v] = acc / total


@wp.kernel
def skinning_offsets(
    active: wp.array[wp.int32],
    anchored: wp.array[wp.vec3],
    rest: wp.array[wp.vec3],
    lbs_indices: wp.array[wp.int32],
    lbs_weights: wp.array[float],
    seg_rot: wp.array[wp.mat33],
    seg_trans: wp.array[wp.vec3],
    n_influences: int,
    limit: float,
    skinned: wp.array[wp.vec3],
    offsets: wp.array[wp.vec3],
):
    """Per vertex v of `active`: its linear-blend-skinned point L = sum_k w_k (R_k p + t_k)
    (slots v*K .. v*K+K-1 of the skin's own weights) and the anchored point's offset from it,
    anchored[v] - L, cut to at most `limit` (m) long: the anatomy bulges the skin and keeps
    its joints' shape by a few centimetres, and an offset longer than that is a muscle part
    whose action line cuts across a deep bend (a thigh muscle's in a squat), which the skin
    anchored to it would follow through the thigh."""
    v = active[wp.tid()]
    p = rest[v]
    acc = wp.vec3(0.0, 0.0, 0.0)
    slot = v * n_influences
    while slot < (v + 1) * n_influences:
        w = lbs_weights[slot]
        if w > 0.0:
            j = lbs_indices[slot]
            acc += w * (seg_rot[j] * p + seg_trans[j])
        slot += 1
    skinned[v] = acc
    offset = anchored[v] - acc
    length = wp.length(offset)
    if length > limit:
        offset = offset * (limit / length)
    offsets[v] = offset


@wp.kernel
def smooth_offsets(
    active: wp.array[wp.int32],
    offsets_in: wp.array[wp.vec3],
    adjacency_offsets: wp.array[wp.int32],
    neighbours: wp.array[wp.int32],
    rate: float,
    offsets_out: wp.array[wp.vec3],
):
    """One Jacobi step of Laplacian smoothing of the offsets over the vertices `active`:
    o_v <- (1 - rate) o_v + rate * mean of o_u over the neighbours u."""
    v = active[wp.tid()]
    start = adjacency_offsets[v]
    end = adjacency_offsets[v + 1]
    acc = wp.vec3(0.0, 0.0, 0.0)
    e = start
    while e < end:
        acc += offsets_in[neighbours[e]]
        e += 1
    mean = offsets_in[v]
    if end > start:
        mean = acc / float(end - start)
    offsets_out[v] = (1.0 - rate) * offsets_in[v] + rate * mean


@wp.kernel
def compose_targets(
    active: wp.array[wp.int32],
    skinned: wp.array[wp.vec3],
    offsets: wp.array[wp.vec3],
    targets: wp.array[wp.vec3],
):
    """targets[v] = skinned[v] + offsets[v] for the vertices `active` (the others keep theirs)."""
    v = active[wp.tid()]
    targets[v] = skinned[v] + offsets[v]


@wp.kernel
def relax_springs(
    active: wp.array[wp.int32],
    x: wp.array[wp.vec3],
    anchored: wp.array[wp.vec3],
    predicted: wp.array[wp.vec3],
    offsets: wp.array[wp.int32],
    neighbours: wp.array[wp.int32],
    rest_lengths: wp.array[float],
    edge_stiffness: float,
    anchor_stiffness: float,
    inertia: float,
    out: wp.array[wp.vec3],
):
    """One Jacobi iteration over the vertices `active` (the others keep their value in `out`):
    each moves to the weighted mean of its anchor target (weight anchor_stiffness), its
    inertial prediction (weight inertia) and, for every edge to a neighbour u, the point at the
    edge's rest length from u along the current edge when the edge is longer than that, else
    the vertex's own place (weight edge_stiffness). The springs pull but never push: skin
    resists stretching, not compression, and springs that push buckle a compressed skin (the
    inside of a bend) into sharp folds (walk, sharp-fold edge share 0.93 % with pushing, 0.47 %
    without; LBS 0.41 %). A fixed point of the rest pose stays put."""
    v = active[wp.tid()]
    xv = x[v]
    start = offsets[v]
    end = offsets[v + 1]
    # Edge targets u + s d (s = rest / max(|d|, rest): 1 for an edge no longer than its rest
    # length, the target is then v itself), summed with the stiffness applied once. Branchless:
    # whether an edge is stretched varies from edge to edge, and a branch on it mispredicts
    # (the relaxation ran twice as slow). A while loop compiles to a tighter CPU loop than
    # range() (no step-sign logic): about 15 % of this kernel.
    edge_sum = wp.vec3(0.0, 0.0, 0.0)
    e = start
    while e < end:
        xu = x[neighbours[e]]
        d = xv - xu
        dd = wp.dot(d, d)
        rest = rest_lengths[e]
        s = rest / wp.sqrt(wp.max(dd, wp.max(rest * rest, EPS_LEN * EPS_LEN)))
        edge_sum += xu + s * d
        e += 1
    acc = anchor_stiffness * anchored[v] + inertia * predicted[v] + edge_stiffness * edge_sum
    total = anchor_stiffness + inertia + edge_stiffness * float(end - start)
    out[v] = acc / total


@wp.kernel
def neighbour_sum(
    x: wp.array[wp.vec3],
    offsets: wp.array[wp.int32],
    neighbours: wp.array[wp.int32],
    out: wp.array[wp.vec3],
):
    """Per vertex v: the sum of its neighbours' positions (the gather `relax_springs` does,
    without the springs; a benchmark reference)."""
    v = wp.tid()
    acc = wp.vec3(0.0, 0.0, 0.0)
    e = offsets[v]
    while e < offsets[v + 1]:
        acc += x[neighbours[e]]
        e += 1
    out[v] = acc


@wp.kernel
def predict_inertia(
    previous: wp.array[wp.vec3],
    before: wp.array[wp.vec3],
    keep: float,
    predicted: wp.array[wp.vec3],
):
    """Verlet prediction: previous + keep * (previous - before), keep = 1 - damping."""
    v = wp.tid()
    p = previous[v]
    predicted[v] = p + keep * (p - before[v])


@wp.kernel
def face_geometry(
    x: wp.array[wp.vec3],
    faces: wp.array[wp.int32],
    centroids: wp.array[wp.vec3],
    area_vectors: wp.array[wp.vec3],
):
    """Per triangle f (vertices faces[3f:3f+3]): centroid and area vector (normal times area,
    m^2)."""
    f = wp.tid()
    a = x[faces[3 * f]]
    b = x[faces[3 * f + 1]]
    c = x[faces[3 * f + 2]]
    centroids[f] = (a + b + c) / 3.0
    area_vectors[f] = 0.5 * wp.cross(b - a, c - a)


@wp.kernel
def region_volumes(
    centroids: wp.array[wp.vec3],
    area_vectors: wp.array[wp.vec3],
    region_offsets: wp.array[wp.int32],
    region_faces: wp.array[wp.int32],
    region_weights: wp.array[float],
    seg_rot: wp.array[wp.mat33],
    seg_trans: wp.array[wp.vec3],
    seg_heads: wp.array[wp.vec3],
    volumes: wp.array[float],
):
    """Per joint j: the weighted volume measure of the skin around it, sum over its region's
    faces of w_f (centroid - c_j) . area_vector / 3 with c_j its moved centre; invariant under
    rigid motion of the region, so its change measures collapse or swelling there."""
    j = wp.tid()
    c = seg_rot[j] * seg_heads[j] + seg_trans[j]
    total = float(0.0)
    k = region_offsets[j]
    while k < region_offsets[j + 1]:
        f = region_faces[k]
        total += region_weights[k] * wp.dot(centroids[f] - c, area_vectors[f])
        k += 1
    volumes[j] = total / 3.0


@wp.kernel
def crease_weights(
    directions: wp.array[wp.vec3], low: float, high: float, weights: wp.array[float]
):
    """Per skin vertex: how much of its share of the volume deficit the restoration gives it,
    the smoothstep of |n| from `low` (0) to `high` (1), n its smoothed unit normal (directions,
    `sim.deform_frame.VOLUME_DIRECTION_STEPS`): the two sides' normals of a crease cancel as
    they are smoothed. 1 everywhere for high <= 0."""
    v = wp.tid()
    weight = float(1.0)
    if high > 0.0:
        t = wp.clamp((wp.length(directions[v]) - low) / (high - low), 0.0, 1.0)
        weight = t * t * (3.0 - 2.0 * t)
    weights[v] = weight


@wp.kernel
def region_denominators(
    region_vertex_offsets: wp.array[wp.int32],
    region_vertices: wp.array[wp.int32],
    region_weights: wp.array[float],
    crease: wp.array[float],
    max_gain: float,
    inv_denominators: wp.array[float],
):
    """Per joint region j (CSR region_vertex_offsets, region_vertices, region_weights = w_uj^2
    A_u, m^2): inv_denominators[j] = 1 / sum_u w_uj^2 A_u c_u, c_u the `crease_weights` of u,
    but at most `max_gain` times 1 / sum_u w_uj^2 A_u (0 for a region with no weight): where
    most of a region is crease its deficit is not all heaped on the little that is left."""
    j = wp.tid()
    total = float(0.0)
    plain = float(0.0)
    k = region_vertex_offsets[j]
    while k < region_vertex_offsets[j + 1]:
        total += region_weights[k] * crease[region_vertices[k]]
        plain += region_weights[k]
        k += 1
    total = wp.max(total, plain / max_gain)
    inv = float(0.0)
    if total > 0.0:
        inv = 1.0 / total
    inv_denominators[j] = inv


@wp.kernel
def restore_volume(
    x: wp.array[wp.vec3],
    directions: wp.array[wp.vec3],
    crease: wp.array[float],
    vertex_region_offsets: wp.array[wp.int32],
    vertex_regions: wp.array[wp.int32],
    vertex_region_weights: wp.array[float],
    volumes: wp.array[float],
    rest_volumes: wp.array[float],
    inv_denominators: wp.array[float],
    share: float,
    out: wp.array[wp.vec3],
):
    """Per vertex v: x + c_v delta n, n its direction (V,) made unit (the skin's vertex normals,
    smoothed: `sim.deform_frame.VOLUME_DIRECTION_STEPS`), c_v its `crease_weights` and delta =
    share * sum over the joint regions it belongs to of w_vj (rest - current volume)_j /
    sum_u w_uj^2 A_u c_u (`region_denominators`): each region's volume deficit spread over
    it as a smooth normal offset, the less into a closed crease, where it would push the two
    sides through each other."""
    v = wp.tid()
    delta = float(0.0)
    k = vertex_region_offsets[v]
    while k < vertex_region_offsets[v + 1]:
        j = vertex_regions[k]
        delta += vertex_region_weights[k] * (rest_volumes[j] - volumes[j]) * inv_denominators[j]
        k += 1
    p = x[v]
    if delta != 0.0:
        n = directions[v]
        p = p + (share * delta * crease[v]) * unit_or(n, n)
    out[v] = p


# --- metrics ---------------------------------------------------------------------------------


@wp.kernel
def winding_above(
    mesh: wp.uint64,
    points: wp.array[wp.vec3],
    max_dist: float,
    accuracy: float,
    threshold: float,
    above: wp.array[wp.int32],
):
    """above[i] = 1 if the generalised winding number of `mesh` (built with
    support_winding_number=True) at points[i] exceeds threshold, else 0. Thresholds 0.5, 1.5, ...
    count how many sheets of a self-overlapping skin cover a point; -0.5 finds inverted parts."""
    i = wp.tid()
    q = wp.mesh_query_point_sign_winding_number(mesh, points[i], max_dist, accuracy, threshold)
    above[i] = 0
    if q.result and q.sign < 0.0:
        above[i] = 1
