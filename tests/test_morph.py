"""Muscle morphing (fitting/morph.py, paper §4.4) on an analytic case and on the real bodies.

Oracles are independent of the code under test: closed-form room in a cylinder skin with a rod
bone; Warp's winding number (`scenes.inside.signed_distance`) for "inside the skin" and, bone by
bone, for "inside a bone" on john and mary.

Tolerances: analytic case 5 um for the direct method (the polygonal cylinders deviate from the
true ones by < 1 um; float32 queries ~0.1 um), delta_s + 5 um for the iterative one; direct vs
iterative on john: |Δk| * (farthest sample length) <= delta_s + 1 um on every slice; bone
penetration <= 2 mm (the issue's bound); skin margin to within 10 um.
"""

import numpy as np
import pytest

from fitting.morph import (
    BONE_CLEARANCE_M,
    DELTA_S_M,
    FAT_MARGIN_M,
    LIMIT_BONE,
    LIMIT_DEGENERATE,
    LIMIT_MAX_DILATION,
    LIMIT_NAMES,
    LIMIT_SKIN,
    MAX_DILATION,
    RELOCATE_SLACK_M,
    morph_slices,
)
from scenes.errors import InputError
from scenes.muscle_mesh import ring_angles, slice_samples

N_RAYS = 20


# --- analytic case: a straight muscle in a cylinder skin with a rod bone ----------------------

SKIN_R, ROD_R = 0.05, 0.008
ROD_XY = np.array([0.03, 0.004])
Z_SLICES = (0.08, 0.10, 0.12, 0.14, 0.16, 0.18, 0.20)


def cylinder(radius, xy, z0, z1, n_around, n_z):
    """Closed capped cylinder along z, wound outward; vertices at half-step angles so no axis-
    aligned query ray runs along an edge."""
    th = 2.0 * np.pi * (np.arange(n_around) + 0.5) / n_around
    zs = np.linspace(z0, z1, n_z)
    ring = np.column_stack([xy[0] + radius * np.cos(th), xy[1] + radius * np.sin(th)])
    side = np.concatenate([np.column_stack([ring, np.full(n_around, z)]) for z in zs])
    verts = np.concatenate([side, [[xy[0], xy[1], z0], [xy[0], xy[1], z1]]])
    bottom, top = len(side), len(side) + 1
    j = np.arange(n_around)
    jn = (j + 1) % n_around
    faces = []
    for k in range(n_z - 1):
        a, b = k * n_around + j, k * n_around + jn
        faces += [
            np.column_stack([a, b, b + n_around]),
            np.column_stack([a, b + n_around, a + n_around]),
        ]
    faces.append(np.column_stack([np.full(n_around, bottom), jn, j]))
    last = (n_z - 1) * n_around
    faces.append(np.column_stack([np.full(n_around, top), last + j, last + jn]))
    return verts, np.concatenate(faces).astype(np.int32)


def circle_roots(c, d, centre, radius):
    """Per direction d_j (n, 2): the roots t of |c + t d_j - centre| = radius, (n, 2) sorted."""
    o = c - centre
    a = np.einsum("ij,ij->i", d, d)
    b = d @ o
    disc = b**2 - a * (o @ o - radius**2)
    s = np.sqrt(np.where(disc >= 0.0, disc, np.nan))
    return np.column_stack([(-b - s) / a, (-b + s) / a])


def exact_scale(c, a0, a1, r_pcsa, margin=FAT_MARGIN_M):
    """Closed-form k and limit of one slice in the plane z = const (2D vectors)."""
    cos, sin = ring_angles(N_RAYS)
    d = cos[:, None] * a0 + sin[:, None] * a1
    k_skin = circle_roots(c, d, np.zeros(2), SKIN_R - margin)[:, 1].min()
    t = circle_roots(c, d, ROD_XY, ROD_R)[:, 0]
    hit = np.isfinite(t) & (t > 0.0)
    k_bone = (t[hit] - BONE_CLEARANCE_M / np.linalg.norm(d[hit], axis=1)).min()
    k_max = MAX_DILATION * r_pcsa / (0.5 * (np.linalg.norm(a0) + np.linalg.norm(a1)))
    ks = [k_skin, k_bone, k_max]
    return min(ks), [LIMIT_SKIN, LIMIT_BONE, LIMIT_MAX_DILATION][int(np.argmin(ks))]


def rot(v, phi):
    c, s = np.cos(phi), np.sin(phi)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


@pytest.fixture(scope="module")
def analytic():
    """Seven slices of one straight muscle along z: skin-, bone- and max-limited circles, a
    rotated ellipse, a centre inside the rod, a centre outside the skin, a zero-size slice."""
    skin = cylinder(SKIN_R, np.zeros(2), 0.0, 0.3, 512, 7)
    rod = cylinder(ROD_R, ROD_XY, 0.02, 0.28, 256, 9)
    r0 = 0.002
    ex, ey = np.array([r0, 0.0]), np.array([0.0, r0])
    # Offsets along facet-midpoint normals of both polygons, where they touch the true circles.
    inside_rod = ROD_XY + np.array([0.003, 0.0])
    specs = [  # centre (x, y), A0, A1, PCSA radius
        (np.array([-0.02, 0.0013]), ex, ey, 0.03),  # skin
        (np.array([0.004, -0.002]), ex, ey, 0.03),  # bone
        (np.array([-0.01, 0.0]), ex, ey, 0.004),  # max dilation: k = 5
        (np.array([-0.015, 0.003]), rot([0.003, 0.0], 0.3), rot([0.0, 0.0015], 0.3), 0.03),
        (inside_rod, ex, ey, 0.03),
        (np.array([-0.06, 0.0]), ex, ey, 0.03),  # outside the skin
        (np.array([-0.02, -0.01]), 0.0 * ex, 0.0 * ey, 0.03),  # zero size
    ]
    centres = np.array([[*c, z] for (c, _, _, _), z in zip(specs, Z_SLICES, strict=True)])[None]
    axes = np.array([[[*a0, 0.0], [*a1, 0.0]] for _, a0, a1, _ in specs])[None]
    radii = np.array([[s[3] for s in specs]])
    results = {
        m: morph_slices(centres, axes, radii, *skin, *rod, method=m)
        for m in ("direct", "iterative")
    }
    # Where the documented relocation rule puts the two bad centres (in-plane projections).
    radial = (inside_rod - ROD_XY) / np.linalg.norm(inside_rod - ROD_XY)
    moved = {
        4: ROD_XY + (ROD_R + RELOCATE_SLACK_M) * radial,
        5: np.array([-(SKIN_R - FAT_MARGIN_M - RELOCATE_SLACK_M), 0.0]),
    }
    return specs, centres, axes, results, moved


@pytest.mark.parametrize("method", ["direct", "iterative"])
def test_analytic_cylinder(analytic, method):
    specs, centres, axes, results, moved = analytic
    res = results[method]
    tol = 5e-6 if method == "direct" else DELTA_S_M + 5e-6
    expected_limits = [
        LIMIT_SKIN,
        LIMIT_BONE,
        LIMIT_MAX_DILATION,
        LIMIT_SKIN,
        LIMIT_BONE,
        LIMIT_SKIN,
    ]
    for s, (c, a0, a1, r_pcsa) in enumerate(specs[:6]):
        centre = moved.get(s, c)
        np.testing.assert_allclose(res.centres[0, s, :2], centre, atol=5e-6)
        assert res.centres[0, s, 2] == pytest.approx(Z_SLICES[s], abs=1e-9)
        assert res.relocated[0, s] == (s in moved)
        k, limit = exact_scale(centre, np.asarray(a0), np.asarray(a1), r_pcsa)
        reach = np.linalg.norm(
            np.outer(ring_angles(N_RAYS)[0], a0) + np.outer(ring_angles(N_RAYS)[1], a1),
            axis=1,
        ).max()
        assert abs(res.scale[0, s] - k) * reach <= tol, (s, res.scale[0, s], k)
        # Never beyond the exact limit (the iterative method has no bone clearance).
        assert res.scale[0, s] * reach <= k * reach + BONE_CLEARANCE_M + 1e-6
        assert limit == expected_limits[s]
        assert res.limit[0, s] == limit, (s, LIMIT_NAMES[res.limit[0, s]])
    assert res.scale[0, 2] == pytest.approx(5.0, abs=1e-12)  # 2.5 * 4 mm / 2 mm
    # The moved centres have exactly the slack of room left (0.5 mm).
    assert res.scale[0, 5] * 0.002 == pytest.approx(RELOCATE_SLACK_M, abs=tol)
    assert res.limit[0, 6] == LIMIT_DEGENERATE and res.scale[0, 6] == 0.0
    np.testing.assert_array_equal(res.centres[0, 6], centres[0, 6])
    np.testing.assert_allclose(res.axes, axes * res.scale[..., None, None], rtol=0, atol=0)


def test_analytic_deterministic(analytic):
    specs, centres, axes, results, _ = analytic
    skin = cylinder(SKIN_R, np.zeros(2), 0.0, 0.3, 512, 7)
    rod = cylinder(ROD_R, ROD_XY, 0.02, 0.28, 256, 9)
    radii = np.array([[s[3] for s in specs]])
    again = morph_slices(centres, axes, radii, *skin, *rod)
    np.testing.assert_array_equal(again.scale, results["direct"].scale)
    np.testing.assert_array_equal(again.centres, results["direct"].centres)
    assert again.counts() == {"skin": 3, "bone": 2, "max_dilation": 1, "degenerate": 1}


def test_bad_input(analytic):
    _, centres, axes, _, _ = analytic
    skin = cylinder(SKIN_R, np.zeros(2), 0.0, 0.3, 16, 3)
    rod = cylinder(ROD_R, ROD_XY, 0.02, 0.28, 8, 3)
    radii = np.full(centres.shape[:2], 0.01)
    ok = (centres, axes, radii, *skin, *rod)
    cases = [
        ((centres[0], axes, radii, *skin, *rod), {}, "centres"),
        ((centres, axes[..., :2], radii, *skin, *rod), {}, "axes"),
        ((centres, axes, radii[:, :3], *skin, *rod), {}, "pcsa_radii"),
        ((centres, axes, -radii, *skin, *rod), {}, "positive"),
        ((centres * np.nan, axes, radii, *skin, *rod), {}, "NaN"),
        ((centres, axes, radii, skin[0], skin[1] + 10_000, *rod), {}, "skin_faces"),
        ((centres, axes, radii, *skin, rod[0][:0], rod[1]), {}, "bone_vertices"),
        (ok, {"method": "bisect"}, "method"),
        (ok, {"delta_d": 1e-4, "delta_s": 1e-3}, "delta_s"),
        (ok, {"fat_margin": -1.0}, "fat_margin"),
        (ok, {"n_rays": 2}, "n_rays"),
    ]
    for args, kwargs, word in cases:
        with pytest.raises(InputError, match=word):
            morph_slices(*args, **kwargs)


# --- the real bodies --------------------------------------------------------------------------


def body_inputs(name):
    """Fitted bones (the lead's placement with the bone-inside correction) and thin PCSA slices
    (0.4 * radius, sine profile) on the placed action lines, as the scaled model gives them."""
    from fitting.bone_fit import fit_bones_inside
    from fitting.place_bones import place_generic_model
    from fitting.resample import slices_from_pcsa
    from scenes.body import builtin_body
    from scenes.generic_model import load_generic_model

    generic = load_generic_model()
    body = builtin_body(name)
    placement, _ = fit_bones_inside(place_generic_model(generic, body), generic, body)
    bones = [
        placement.apply_body_points(b.vertices, [b.body] * len(b.vertices)) for b in generic.bones
    ]
    offsets = np.concatenate([[0], np.cumsum([len(v) for v in bones])])
    bone_faces = np.concatenate(
        [b.faces + o for b, o in zip(generic.bones, offsets[:-1], strict=True)]
    )
    centres, axes, radii = [], [], []
    for m in generic.muscles:
        sites = placement.apply_body_points(m.sites, m.site_bodies)
        rs = slices_from_pcsa(sites, 0.4 * m.radius)
        centres.append(rs.centres)
        axes.append(rs.axes)
        radii.append(rs.semi_axes.mean(axis=1) / 0.4)  # the slice's own PCSA radius
    return {
        "skin": (body.vertices, body.faces),
        "bones": (np.concatenate(bones), bone_faces),
        "bone_offsets": offsets,
        "face_offsets": np.concatenate([[0], np.cumsum([len(b.faces) for b in generic.bones])]),
        "slices": (np.array(centres), np.array(axes), np.array(radii)),
    }


@pytest.fixture(scope="session")
def bodies():
    out = {}
    for name in ("john", "mary"):
        data = body_inputs(name)
        data["direct"] = morph_slices(*data["slices"], *data["skin"], *data["bones"])
        out[name] = data
    return out


def bone_depth(data, points):
    """(P,) depth of points inside the deepest bone containing them (0 if none), the winding
    number of each bone mesh on its own (only points in its bounding box are asked)."""
    from scenes.inside import signed_distance

    verts, faces = data["bones"]
    vo, fo = data["bone_offsets"], data["face_offsets"]
    depth = np.zeros(len(points))
    for b in range(len(vo) - 1):
        v = verts[vo[b] : vo[b + 1]]
        f = faces[fo[b] : fo[b + 1]] - vo[b]
        sel = np.flatnonzero(np.all((points >= v.min(axis=0)) & (points <= v.max(axis=0)), 1))
        if len(sel):
            sd = signed_distance(v, f, points[sel])
            depth[sel] = np.maximum(depth[sel], -sd)
    return depth


@pytest.mark.parametrize("name", ["john", "mary"])
def test_morphed_bodies_inside_skin_and_out_of_bones(bodies, name):
    from scenes.inside import signed_distance

    data = bodies[name]
    res = data["direct"]
    centres, _, radii = data["slices"]
    samples = res.samples(N_RAYS).reshape(-1, 3)
    sdf = signed_distance(*data["skin"], samples).reshape(res.scale.shape + (N_RAYS,))
    assert np.all(sdf < 0.0), f"{np.count_nonzero(sdf >= 0.0)} samples outside the skin"
    live = res.limit != LIMIT_DEGENERATE
    assert sdf[live].max() <= -FAT_MARGIN_M + 1e-5  # the fat margin, to float32 rounding
    depth = bone_depth(data, samples)
    assert depth.max() <= 2e-3, f"a sample {depth.max() * 1e3:.2f} mm inside a bone"
    # Every slice has a recorded limit, scales are >= 0, the max dilation holds.
    assert np.all(np.isin(res.limit, np.arange(len(LIMIT_NAMES))))
    assert sum(res.counts().values()) == res.scale.size
    assert np.all(res.scale >= 0.0)
    mean_semi = 0.5 * np.linalg.norm(res.axes, axis=3).sum(axis=2)
    assert np.all(mean_semi <= MAX_DILATION * radii * (1.0 + 1e-12))
    assert np.all(res.scale[~live] == 0.0)
    # Few slices are degenerate (no admissible centre near the action line).
    assert np.count_nonzero(~live) <= 0.01 * res.scale.size
    # Slices whose centre did not move keep it exactly.
    keep = ~res.relocated
    np.testing.assert_array_equal(res.centres[keep], centres[keep])


def test_direct_matches_iterative_on_john(bodies):
    data = bodies["john"]
    direct = data["direct"]
    iterative = morph_slices(*data["slices"], *data["skin"], *data["bones"], method="iterative")
    _, axes, _ = data["slices"]
    reach = np.linalg.norm(
        slice_samples(np.zeros(axes.shape[:2] + (3,)), axes, N_RAYS), axis=3
    ).max(axis=2)
    diff = (direct.scale - iterative.scale) * reach  # displacement of the farthest sample, m
    assert np.all(np.abs(diff) <= DELTA_S_M + 1e-6), np.abs(diff).max()
    np.testing.assert_array_equal(direct.centres, iterative.centres)
    assert np.array_equal(direct.limit == LIMIT_DEGENERATE, iterative.limit == LIMIT_DEGENERATE)
    # Both name the same limit except on ties within delta_s (skin and bone equally close).
    assert np.mean(direct.limit == iterative.limit) >= 0.98
