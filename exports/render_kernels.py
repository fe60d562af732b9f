"""Warp kernels of the preview renderer (`exports.render`): one thread per pixel sample.

A sample's ray meets, in this order: the opaque mesh (muscles, bones, opaque skin; nearest hit by
`wp.mesh_query_ray`), the floor plane z = floor_z, and up to `max_layers` hits of the translucent
mesh (skin) in front of whichever of those is nearer, composited front to back. The floor takes a
shadow ray toward the key light (`wp.mesh_query_ray_anyhit` on both meshes). Colours are linear
RGB; the caller averages samples and encodes sRGB. No atomics: every thread writes its own sample.
"""

import warp as wp

#: Rays restart this far (metres) past a translucent hit, so they do not meet the same triangle.
LAYER_EPS = wp.constant(1.0e-5)
FAR = wp.constant(1.0e6)


@wp.func
def face_forward_normal(
    indices: wp.array[wp.int32],
    normals: wp.array[wp.vec3],
    face: int,
    u: float,
    v: float,
    face_normal: wp.vec3,
    d: wp.vec3,
):
    """The smooth (vertex-interpolated) normal at a hit, on the face normal's side, turned
    toward the viewer (two-sided: meshes need not be consistently wound)."""
    n = (
        u * normals[indices[3 * face + 0]]
        + v * normals[indices[3 * face + 1]]
        + (1.0 - u - v) * normals[indices[3 * face + 2]]
    )
    if wp.dot(n, face_normal) < 0.0:
        n = -n
    n_len = wp.length(n)
    if n_len < 1.0e-12:
        n = face_normal
    else:
        n = n / n_len
    if wp.dot(face_normal, d) > 0.0:
        n = -n
    return n


@wp.func
def shade(
    base: wp.vec3, n: wp.vec3, d: wp.vec3, light: wp.vec3, key: float, fill: float, ambient: float
):
    """Lambert key light + a fill light from the camera + hemispheric ambient + a Blinn-Phong
    highlight; n faces the viewer, d is the unit ray direction, light points toward the light."""
    diffuse = wp.max(wp.dot(n, light), 0.0)
    facing = wp.max(-wp.dot(n, d), 0.0)
    sky = ambient * (0.75 + 0.25 * n[2])
    h = wp.normalize(light - d)
    spec = 0.18 * wp.pow(wp.max(wp.dot(n, h), 0.0), 48.0) * wp.where(diffuse > 0.0, 1.0, 0.0)
    c = base * (key * diffuse + fill * facing + sky)
    return c + wp.vec3(spec, spec, spec)


@wp.func
def background(d: wp.vec3, sky_top: wp.vec3, sky_horizon: wp.vec3):
    """Sky gradient: horizon colour at and below the horizon, sky_top from ~25 degrees up."""
    s = wp.clamp(d[2] * 2.5, 0.0, 1.0)
    return sky_horizon + wp.sqrt(s) * (sky_top - sky_horizon)


@wp.kernel
def render_samples(
    sample_pixel: wp.array[wp.int32],
    sample_offset: wp.array[wp.vec2],
    width: int,
    height: int,
    eye: wp.vec3,
    forward: wp.vec3,
    right: wp.vec3,
    up: wp.vec3,
    has_opaque: int,
    opaque_mesh: wp.uint64,
    opaque_indices: wp.array[wp.int32],
    opaque_normals: wp.array[wp.vec3],
    opaque_face_color: wp.array[wp.vec3],
    has_translucent: int,
    translucent_mesh: wp.uint64,
    translucent_indices: wp.array[wp.int32],
    translucent_normals: wp.array[wp.vec3],
    translucent_face_color: wp.array[wp.vec3],
    translucent_face_alpha: wp.array[float],
    max_layers: int,
    rim: float,
    clip_plane: wp.vec4,
    has_floor: int,
    floor_z: float,
    floor_centre: wp.vec3,
    floor_radius: float,
    floor_color: wp.vec3,
    grid_spacing: float,
    light: wp.vec3,
    key: float,
    fill: float,
    ambient: float,
    shadow_strength: float,
    sky_top: wp.vec3,
    sky_horizon: wp.vec3,
    out_color: wp.array[wp.vec3],
    out_coverage: wp.array[float],
):
    """Sample s: the colour (linear RGB) of pixel sample_pixel[s] (row-major, width x height) at
    sub-pixel offset sample_offset[s] (in [0, 1)^2 from the pixel's top-left corner), and 1 if
    its ray met a mesh, else 0.

    Camera: pinhole at `eye`; the ray through image point (x, y) in [-1, 1]^2 (x right, y up) is
    forward + x right + y up (right / up carry the half-extents of the image plane at distance 1).
    Translucent hits on the positive side of clip_plane (n . p > w) are skipped (cut-away).

    Over 100 lines because one thread follows its ray through every layer and the floor's
    shadow ray, and that state stays in one place; normals, shading and the sky are `wp.func`s.
    """
    s = wp.tid()
    pix = sample_pixel[s]
    px = pix % width
    py = pix / width
    off = sample_offset[s]
    x = 2.0 * (float(px) + off[0]) / float(width) - 1.0
    y = 1.0 - 2.0 * (float(py) + off[1]) / float(height)
    d = wp.normalize(forward + x * right + y * up)

    coverage = float(0.0)
    t_end = FAR
    behind = background(d, sky_top, sky_horizon)

    # Nearest opaque surface.
    if has_opaque != 0:
        hit = wp.mesh_query_ray(opaque_mesh, eye, d, FAR)
        if hit.result:
            t_end = hit.t
            coverage = 1.0
            n = face_forward_normal(
                opaque_indices, opaque_normals, hit.face, hit.u, hit.v, hit.normal, d
            )
            behind = shade(opaque_face_color[hit.face], n, d, light, key, fill, ambient)

    # Floor, if nearer, with the body's shadow toward the key light.
    if has_floor != 0 and d[2] < 0.0 and eye[2] > floor_z:
        t_floor = (floor_z - eye[2]) / d[2]
        if t_floor < t_end:
            t_end = t_floor
            p = eye + t_floor * d
            lit = float(1.0)
            start = p + wp.vec3(0.0, 0.0, 1.0e-4)
            if has_opaque != 0:
                if wp.mesh_query_ray_anyhit(opaque_mesh, start, light, FAR):
                    lit = 1.0 - shadow_strength
            if lit > 0.999 and has_translucent != 0:
                if wp.mesh_query_ray_anyhit(translucent_mesh, start, light, FAR):
                    lit = 1.0 - shadow_strength
            # Faint grid lines every grid_spacing metres, ~1.5 % of a cell wide.
            gx = p[0] / grid_spacing - wp.floor(p[0] / grid_spacing)
            gy = p[1] / grid_spacing - wp.floor(p[1] / grid_spacing)
            line = wp.min(wp.min(gx, 1.0 - gx), wp.min(gy, 1.0 - gy))
            grid = wp.where(line < 0.015, 0.88, 1.0)
            diffuse = wp.max(light[2], 0.0)
            c = floor_color * grid * (key * diffuse * lit + ambient * (0.6 + 0.4 * lit))
            # Fade into the horizon colour away from the body.
            r = wp.length(wp.vec3(p[0] - floor_centre[0], p[1] - floor_centre[1], 0.0))
            fade = wp.clamp((r - floor_radius) / floor_radius, 0.0, 1.0)
            behind = c + fade * (sky_horizon - c)

    # Translucent layers in front of it, front to back.
    if has_translucent != 0:
        acc = wp.vec3(0.0, 0.0, 0.0)
        transmit = float(1.0)
        o = eye
        t_left = t_end
        layer = int(0)
        while layer < max_layers and t_left > 0.0:
            hit = wp.mesh_query_ray(translucent_mesh, o, d, t_left)
            if not hit.result:
                break
            p = o + hit.t * d
            o = p + LAYER_EPS * d
            t_left = t_left - hit.t - LAYER_EPS
            n_c = wp.vec3(clip_plane[0], clip_plane[1], clip_plane[2])
            if wp.dot(n_c, p) > clip_plane[3]:
                continue
            coverage = 1.0
            layer += 1
            n = face_forward_normal(
                translucent_indices, translucent_normals, hit.face, hit.u, hit.v, hit.normal, d
            )
            # More opaque where the surface turns away (a Fresnel-like rim outlines the body).
            a0 = translucent_face_alpha[hit.face]
            grazing = 1.0 - wp.abs(wp.dot(n, d))
            alpha = a0 + (1.0 - a0) * rim * grazing * grazing * grazing
            c = shade(translucent_face_color[hit.face], n, d, light, key, fill, ambient)
            acc = acc + (transmit * alpha) * c
            transmit = transmit * (1.0 - alpha)
            if transmit < 0.004:
                break
        behind = acc + transmit * behind

    out_color[s] = behind
    out_coverage[s] = coverage
