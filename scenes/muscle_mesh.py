"""Muscle surfaces from slice ellipses: the ring points and the closed loft that joins them.

A muscle of S slices (ellipse centre c_k, axis vectors A0_k, A1_k whose lengths are the
semi-axes) is drawn as `[origin, ring 0 .. ring S-1, insertion]`, ring k point j =
c_k + cos(theta_j) A0_k + sin(theta_j) A1_k with theta_j = 2 pi j / n. Its faces are triangle
fans to the origin and the insertion plus two triangles per ring segment, wound
counter-clockwise seen from outside (outward normals, positive volume), watertight for any
slice shapes. The fit, the per-frame deformation and the writers all use these, so a muscle
looks the same everywhere. Metres in, metres out.

A muscle's surface as shown and pressed has more rings than it has slices
(`surface_ring_count`): its S slices, and between them and the ends further rings
interpolated linearly, as many in each interval of the chain [origin, slice 0 .. slice S-1,
insertion] as keeps the intervals' steps most even (`ring_layout`, from the rest shape). Before
it is pressed it has the loft's shape; the press can bend it every 2-3 cm. With the slices
alone a band is 6-15 cm long; on the inside of a bend (the tensor fasciae latae over the hip
crease, the finger extensors over a bent wrist, the semitendinosus behind a bent knee) its
straight middle came 8-11 mm out of the skin while every ring point was pressed inside.
"""

from __future__ import annotations

import numpy as np

from scenes.errors import InputError


def ring_angles(n_around: int) -> tuple[np.ndarray, np.ndarray]:
    """cos theta_j, sin theta_j for theta_j = 2 pi j / n_around, j = 0 .. n_around - 1: two
    (n_around,) float64 arrays."""
    theta = 2.0 * np.pi * np.arange(n_around) / n_around
    return np.cos(theta), np.sin(theta)


def slice_samples(centres: np.ndarray, axes: np.ndarray, n_around: int) -> np.ndarray:
    """Rim points c + cos theta_j A0 + sin theta_j A1 of ellipses: centres (..., 3), axes
    (..., 2, 3) -> (..., n_around, 3) float64, in the input's unit."""
    cos, sin = ring_angles(n_around)
    c = np.asarray(centres, dtype=np.float64)
    a = np.asarray(axes, dtype=np.float64)
    return c[..., None, :] + cos[:, None] * a[..., None, 0, :] + sin[:, None] * a[..., None, 1, :]


#: The surface has as many rings as `SURFACE_SUBDIVISION` per interval of the chain would give
#: (`surface_ring_count`), spread over the intervals by their length (`ring_layout`).
SURFACE_SUBDIVISION = 3


def surface_ring_count(n_slices: int, subdivision: int = SURFACE_SUBDIVISION) -> int:
    """Rings R = (S + 1) k - 1 of the surface of a muscle of S slices (k = `subdivision`)."""
    return (n_slices + 1) * subdivision - 1


def _chain(centres, origins, insertions, dtype):
    c = np.asarray(centres, dtype=dtype)
    first = c[:, :1] if origins is None else np.asarray(origins, dtype=dtype)[:, None]
    last = c[:, -1:] if insertions is None else np.asarray(insertions, dtype=dtype)[:, None]
    return np.concatenate([first, c, last], axis=1)


def ring_layout(
    slice_centres: np.ndarray,
    origins: np.ndarray | None = None,
    insertions: np.ndarray | None = None,
    n_rings: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Where each surface ring lies on the chain [origin, slice 0 .. slice S-1, insertion].

    Interval i of the chain (length L_i, from chain point i to i + 1) gets e_i interior rings
    at t = 1 / (e_i + 1) .. e_i / (e_i + 1), and every slice is a ring; the R - S interior
    rings go one at a time to the interval of largest L_i / (e_i + 1) (the first on a tie).

    Args:
        slice_centres (M, S, 3) rest centres; origins / insertions (M, 3) or None (the first /
        last slice centre); n_rings: R >= S (default `surface_ring_count(S)`).

    Returns:
        links (M, R) int32: ring r blends chain points links[m, r] and links[m, r] + 1;
        t (M, R) float64 in [0, 1): the share of the second.
    """
    chain = _chain(slice_centres, origins, insertions, np.float64)
    m_count, s_count = chain.shape[0], chain.shape[1] - 2
    n_rings = surface_ring_count(s_count) if n_rings is None else int(n_rings)
    if n_rings < s_count:
        raise InputError(f"n_rings: expected at least {s_count} (one per slice), got {n_rings}")
    lengths = np.linalg.norm(np.diff(chain, axis=1), axis=-1)
    extra = np.zeros((m_count, s_count + 1), dtype=np.int64)
    rows = np.arange(m_count)
    for _ in range(n_rings - s_count):
        extra[rows, np.argmax(lengths / (extra + 1), axis=1)] += 1
    links = np.zeros((m_count, n_rings), dtype=np.int32)
    t = np.zeros((m_count, n_rings))
    for m in range(m_count):
        r = 0
        for i in range(s_count + 1):
            for j in range(1, extra[m, i] + 1):
                links[m, r], t[m, r] = i, j / (extra[m, i] + 1)
                r += 1
            if i < s_count:
                links[m, r] = i + 1
                r += 1
    return links, t


def surface_rings(
    slice_centres: np.ndarray,
    slice_axes: np.ndarray,
    origins: np.ndarray | None = None,
    insertions: np.ndarray | None = None,
    layout: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The surface's ring ellipses from the slices (module docstring): ring r of muscle m is
    the linear blend, by t[m, r], of the chain's ellipses links[m, r] and links[m, r] + 1 (the
    ends' axes are 0).

    Args:
        slice_centres (M, S, 3), slice_axes (M, S, 2, 3); origins / insertions (M, 3) or None
        (the first / last slice centre), any float dtype; layout: `ring_layout` (links, t) of
        the rest shape (default: the layout of these slices).

    Returns:
        centres (M, R, 3) and axes (M, R, 2, 3) in the centres' dtype.
    """
    c = np.asarray(slice_centres)
    dtype = c.dtype if c.dtype.kind == "f" else np.float64
    links, t = ring_layout(c, origins, insertions) if layout is None else layout
    chain_c = _chain(c, origins, insertions, dtype)
    ax = np.asarray(slice_axes, dtype=dtype)
    zero = np.zeros_like(ax[:, :1])
    chain_a = np.concatenate([zero, ax, zero], axis=1)
    rows = np.arange(len(c))[:, None]
    links = np.asarray(links, dtype=np.int64)
    t = np.asarray(t).astype(dtype)
    c0, c1 = chain_c[rows, links], chain_c[rows, links + 1]
    a0, a1 = chain_a[rows, links], chain_a[rows, links + 1]
    return c0 + t[..., None] * (c1 - c0), a0 + t[..., None, None] * (a1 - a0)


def loft_faces(n_slices: int, n_around: int) -> tuple[np.ndarray, np.ndarray]:
    """Faces of one muscle surface and the part each face belongs to.

    Returns:
        faces (2 S n, 3) int32, indices into the muscle's own `[origin, rings, insertion]`
        points: the origin fan, then for every band between ring k and ring k + 1 the
        triangles (a, next a, a of the next ring), then those (next a, next of the next ring,
        a of the next ring), then the insertion fan. parts (2 S n,) int32 in 0 .. S: the fan
        at the origin is part 0, the band after ring k is part k + 1, the insertion fan part S.
    """
    if n_around < 3:
        raise InputError(f"n_around: expected at least 3 points per ring, got {n_around}")
    if n_slices < 1:
        raise InputError(f"n_slices: expected at least 1 slice, got {n_slices}")
    s, n = n_slices, n_around
    j = np.arange(n)
    jn = (j + 1) % n
    last = 1 + s * n
    # Rings run counter-clockwise about the tangent, so (a, next a, a of the next ring) faces out.
    start_fan = np.column_stack([np.zeros(n, int), 1 + jn, 1 + j])
    end_fan = np.column_stack([np.full(n, last), 1 + (s - 1) * n + j, 1 + (s - 1) * n + jn])
    k = np.arange(s - 1)[:, None]
    a = 1 + k * n + j
    b = 1 + k * n + jn
    c = a + n
    d = b + n
    side = np.concatenate(
        [np.stack([a, b, c], axis=-1).reshape(-1, 3), np.stack([b, d, c], axis=-1).reshape(-1, 3)]
    )
    faces = np.concatenate([start_fan, side, end_fan]).astype(np.int32)
    band = np.repeat(np.arange(1, s), n)
    parts = np.concatenate([np.zeros(n, int), band, band, np.full(n, s)]).astype(np.int32)
    return faces, parts


def loft_edges(n_rings: int, n_around: int, n_muscles: int = 1) -> np.ndarray:
    """(E, 2) int64 edges of `n_muscles` lofts of `loft_faces(n_rings, n_around)` laid end to
    end (muscle m's points at m P .. m P + P - 1, P = n_rings n_around + 2), the smaller
    index first, each edge once."""
    one, _ = loft_faces(n_rings, n_around)
    pairs = np.sort(np.concatenate([one[:, [0, 1]], one[:, [1, 2]], one[:, [2, 0]]]), axis=1)
    pairs = np.unique(pairs, axis=0).astype(np.int64)
    per = n_rings * n_around + 2
    return (pairs[None] + (per * np.arange(n_muscles))[:, None, None]).reshape(-1, 2)


def muscle_meshes(
    slice_centres: np.ndarray,
    slice_axes: np.ndarray,
    n_around: int = 20,
    origins: np.ndarray | None = None,
    insertions: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed meshes of all M muscles at once (module docstring).

    slice_centres (M, S, 3) and slice_axes (M, S, 2, 3), metres. Without `origins` /
    `insertions` (M, 3) the ends are the first and last slice centres (flat caps), which gives
    each muscle's belly only, without its tapering ends.

    Returns:
        vertices (M (S n + 2), 3) float64 metres, faces (M 2 S n, 3) int32 indices into
        `vertices`, vertex offsets (M + 1,) int64 (muscle m owns vertices offsets[m]:offsets[m+1]).
    """
    centres = np.asarray(slice_centres, dtype=np.float64)
    m_count, s_count = centres.shape[:2]
    faces0, _ = loft_faces(s_count, n_around)
    first = centres[:, 0] if origins is None else np.asarray(origins, dtype=np.float64)
    last = centres[:, -1] if insertions is None else np.asarray(insertions, dtype=np.float64)
    rings = slice_samples(centres, slice_axes, n_around).reshape(m_count, s_count * n_around, 3)
    verts = np.concatenate([first[:, None], rings, last[:, None]], axis=1)
    per = verts.shape[1]
    faces = faces0[None, :, :] + (per * np.arange(m_count))[:, None, None]
    offsets = per * np.arange(m_count + 1, dtype=np.int64)
    return verts.reshape(-1, 3), faces.reshape(-1, 3).astype(np.int32), offsets


def muscle_capsules(
    slice_centres: np.ndarray,
    slice_axes: np.ndarray,
    origins: np.ndarray | None = None,
    insertions: np.ndarray | None = None,
    margin: float = 1.0e-5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Capsules that contain every muscle of `muscle_meshes` (for culling inside tests).

    Muscle m's chain is [origin, c_0 .. c_{S-1}, insertion] with radii [0, R_0 .. R_{S-1}, 0],
    R_s = sqrt(|A0|^2 + |A1|^2) >= |cos t A0 + sin t A1| for every t. The mesh between two
    consecutive chain points lies in the convex hull of their rings, hence within
    max(R_k, R_k+1) of the segment joining them; so does every point where the mesh's winding
    number is non-zero (each band between two rings, closed by its planar ring caps, is a
    closed surface in that hull). Radii get `margin` metres for float32 rounding.

    Returns: start (M+1,) int32 (muscle m owns capsules start[m]:start[m+1]), a (C, 3), b (C, 3),
    r (C,), C = M (S + 1).
    """
    centres = np.asarray(slice_centres, dtype=np.float64)
    m_count, s_count = centres.shape[:2]
    first = centres[:, 0] if origins is None else np.asarray(origins, dtype=np.float64)
    last = centres[:, -1] if insertions is None else np.asarray(insertions, dtype=np.float64)
    chain = np.concatenate([first[:, None], centres, last[:, None]], axis=1)
    radius = np.sqrt(np.square(np.asarray(slice_axes, dtype=np.float64)).sum(axis=(2, 3)))
    radius = np.pad(radius, ((0, 0), (1, 1)))
    r = np.maximum(radius[:, :-1], radius[:, 1:]) + margin
    start = ((s_count + 1) * np.arange(m_count + 1)).astype(np.int32)
    return start, chain[:, :-1].reshape(-1, 3), chain[:, 1:].reshape(-1, 3), r.ravel()
