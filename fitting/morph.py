"""Muscle morphing (paper §4.4): grow each elliptic slice until the body stops it.

A slice is an ellipse with centre c and axis vectors A0, A1 (|A_i| = semi-axes); its samples
are c + k d_j, d_j = cos θ_j A0 + sin θ_j A1, θ_j = 2πj/n, j = 0..n-1, for a scale k >= 0 (the
shape is kept). Morphing gives every slice the largest k such that every sample stays
admissible all the way out from the centre (for every k' in [0, k]):

- skin: the sample is at least `fat_margin` inside the skin (signed distance <= -fat_margin, a
  distance to the surface, not along the ray);
- bone: its path from the centre has not crossed a bone surface (it stops at the surface);
- max dilation: k * mean semi-axis <= max_dilation * PCSA radius of the slice.

`MorphResult.limit` records which one stopped each slice (`LIMIT_NAMES`): skin, bone,
max_dilation, or degenerate (zero axes, or no admissible centre found: k = 0).

Two methods, which agree to within the shrink step δs (as a displacement of the farthest
sample):

- "iterative", the paper's reference: from the centre (k = 0) dilate in steps that move the
  farthest sample by δd until a sample is not admissible (or k reaches the max), then shrink by
  δs until all are admissible again. All slices advance together, each step one batched Warp
  query of the samples of the slices still moving, which takes the definitions literally: a
  signed distance to the skin (with its sign, no distance bound) and a segment/triangle test
  from the sample's last admissible position for the bones. It shares none of the direct
  method's shortcuts, which is what makes it a check of them. (The paper starts from the scaled
  slice, k = 1; starting at the centre, no sample can jump over a thin skin fold between the
  centre and the scaled ellipse.)
- "direct": one ray per sample direction from the centre, cast against the skin (first hit
  t_s, angle to its normal) and the bones (first hit t_b). The room for the margin along a ray
  is first estimated as t_s - margin / cos(angle) (exact for a flat skin); k0 = the smallest
  room / |d_j|, capped by the bones' t_b / |d_j| and the max dilation. Then a bracketed Newton
  iteration on the worst sample's excess depth F(k) = max_j sdf(c + k d_j) + margin settles
  the skin limit on the real samples (one batched unsigned-distance query of the samples that
  could be within the margin per pass, a few passes over a shrinking set): the result is
  admissible by the same test as the iterative method's and, for a skin-limited slice, has its
  worst sample within DIRECT_TOL_M of the margin.
  Samples on a ray before its first skin hit are inside the skin by construction, so only
  distances are queried (a ray that meets a front face first slipped through a crack; its
  slice gets real sign queries); a sample nearer to the centre than the centre's depth minus
  margin minus PROBE_BAND_M needs no query at all (the distance is 1-Lipschitz).

Inside tests. The skin is closed and consistently wound (scenes.body checks it); its sign is
Warp's three-ray vote (`mesh_query_point`), which matches the winding number on the MakeHuman
skins where the cheaper pseudo-normal sign does not (see `fitting.morph_kernels`). The bones
are not all closed: 26 of the 102 MyoFullBody meshes have small holes, the ribcage is an open
shell (630 boundary edges), 4 meshes have a few flipped faces. So the dilation stops at bone
*surfaces* (two-sided ray/segment tests: an open or flipped triangle stops a sample as well as
a good one), while the inside test of points (is a slice centre inside a bone?) is the
generalised winding number of the union of the bones (> 0.5), which a hole or a flipped face
only perturbs within about its own size, whereas ray parity breaks along every ray through a
hole and a pseudo-normal sign is wrong wherever the closest face is flipped.

Centres. After scaling, some slice centres lie outside the skin-minus-margin (face, neck and
hand muscles near the skin; action lines cutting corners) or inside a bone (lines passing over
joints). Before dilating, every inadmissible centre is moved, by the same deterministic rule
for both methods, to an admissible point: up to RELOCATE_ITERS projection steps along the
signed-distance gradients, into the skin until fat_margin + RELOCATE_SLACK_M deep and out of the
bones until RELOCATE_SLACK_M outside, each step in the slice plane (the minimal in-plane move
for a locally flat surface) unless the gradient is within 30 degrees of the plane normal or
the in-plane steps stop reducing the violation, when it is taken in 3D. Where projection fails
(skin and bone pushing the centre back and forth), the nearest admissible point of a fixed
stencil is taken: RELOCATE_PLANE_DIRECTIONS directions in the slice plane and the 26 directions
of a cube's faces, edges and corners, at radii RELOCATE_RADII_M (0.5 mm to 10 cm, smallest
radius first, then stencil order). A centre with no admissible point there (skin and bone closer
than the margin allows) makes the slice degenerate (k = 0): its centre is moved by the same
rules to a point inside the skin and outside the bones with no fat margin, or failing that
inside the skin only, or else left where it was. `relocated` marks the moved centres.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from fitting.warp_scene import ShiftedScene
from scenes.errors import InputError
from scenes.muscle_mesh import ring_angles, slice_samples

LIMIT_SKIN = 0
LIMIT_BONE = 1
LIMIT_MAX_DILATION = 2
LIMIT_DEGENERATE = 3
#: Names of the `MorphResult.limit` codes, indexed by code.
LIMIT_NAMES = ("skin", "bone", "max_dilation", "degenerate")

#: Default fat layer between muscles and the skin surface (m).
FAT_MARGIN_M = 0.003
#: Default maximum dilation: k * mean semi-axis <= MAX_DILATION * PCSA radius.
MAX_DILATION = 2.5
#: Default dilation step of the iterative method: displacement of the farthest sample (m).
DELTA_D_M = 1e-3
#: Default shrink step of the iterative method (m); also how closely the two methods agree.
DELTA_S_M = 1e-4
#: Samples per slice.
N_RAYS = 20

#: Direct method: samples stop this far (m) short of the first bone triangle on their ray.
BONE_CLEARANCE_M = 1e-5
#: Direct method: Newton steps aim this much (m) deeper than the fat margin.
MARGIN_AIM_M = 1e-6
#: Direct method: the refinement stops when the worst sample is within this (m) of the margin.
DIRECT_TOL_M = 2e-6
#: Direct method: most refinement passes.
DIRECT_MAX_PASSES = 40
#: Direct method: distances are only resolved within margin + this (m) of the skin.
PROBE_BAND_M = 0.01
#: Direct method: smallest cosine used for the margin along a grazing ray and as Newton slope.
MIN_COSINE = 0.2
#: Centre relocation: depth beyond the limits (m) a moved centre aims at, and most steps.
RELOCATE_SLACK_M = 5e-4
RELOCATE_ITERS = 12
#: Centre relocation, when projection fails: search radii (m) and in-plane directions.
RELOCATE_RADII_M = tuple(5e-4 * 1.5**i for i in range(14))
RELOCATE_PLANE_DIRECTIONS = 20
#: Centre relocation: a step stays in the slice plane if the gradient's in-plane part is at
#: least this long (the gradient at least 30 degrees away from the plane normal).
IN_PLANE_MIN = 0.5


@dataclass(frozen=True)
class MorphResult:
    """Morphed slices of M muscles x S slices.

    Attributes:
        centres: (M, S, 3) slice centres, metres (relocated ones moved, see the module doc).
        axes: (M, S, 2, 3) morphed axis vectors scale * (A0, A1), metres.
        scale: (M, S) float64, the factor k >= 0 applied to the input axes.
        limit: (M, S) int8, what stopped each slice: `limit_names[code]`.
        limit_names: names of the codes ("skin", "bone", "max_dilation", "degenerate").
        relocated: (M, S) bool, whether the centre was moved before dilating.
        stats: method, parameters, per-limit counts, relocation count and largest move (m),
            timings in seconds ("setup_s" BVH builds, "relocate_s", "morph_s" the method itself,
            "total_s"; direct also "cast_s", "refine_s") and sample query counts.
    """

    centres: np.ndarray
    axes: np.ndarray
    scale: np.ndarray
    limit: np.ndarray
    limit_names: tuple[str, ...] = LIMIT_NAMES
    relocated: np.ndarray | None = None
    stats: dict = field(default_factory=dict)

    def counts(self) -> dict[str, int]:
        """Number of slices stopped by each limit."""
        return {n: int(np.count_nonzero(self.limit == c)) for c, n in enumerate(self.limit_names)}

    def samples(self, n_rays: int = N_RAYS) -> np.ndarray:
        """(M, S, n_rays, 3) sample points of the morphed slices, metres."""
        return slice_samples(self.centres, self.axes, n_rays)


# --- input checks -----------------------------------------------------------------------------


def _finite(x, name: str, tail: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 + len(tail) or a.shape[2:] != tail:
        want = "(M, S" + "".join(f", {d}" for d in tail) + ")"
        raise InputError(f"{name}: expected an array of shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: contains NaN or infinite values")
    return a


def _mesh(vertices, faces, name: str) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise InputError(f"{name}_vertices: expected a non-empty (V, 3) array, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InputError(f"{name}_vertices: contains NaN or infinite coordinates")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise InputError(f"{name}_faces: expected a non-empty (F, 3) array, got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer) or f.min() < 0 or f.max() >= len(v):
        raise InputError(f"{name}_faces: expected integer vertex indices in [0, {len(v) - 1}]")
    return v, f.astype(np.int32)


def _number(value, name: str, allow_zero: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = np.nan
    if not np.isfinite(x) or x < 0.0 or (x == 0.0 and not allow_zero):
        kind = "a non-negative" if allow_zero else "a positive"
        raise InputError(f"{name}: expected {kind} number, got {value!r}")
    return x


# --- Warp queries on the skin and the bones ---------------------------------------------------


class _MorphScene(ShiftedScene):
    """The skin and the union of the bones (with winding numbers) as Warp BVHs, shifted by
    -`origin` (`ShiftedScene`)."""

    def __init__(self, skin_v, skin_f, bone_v, bone_f, device: str):
        super().__init__(skin_v, skin_f, device)
        self.bones = self.wp.Mesh(
            points=self.vec3(bone_v), indices=self.ints(bone_f.ravel()), support_winding_number=True
        )

    def _far(self, points: np.ndarray) -> float:
        """A distance larger than any from these points to the meshes."""
        p = np.asarray(points).reshape(-1, 3) - self.origin
        return 2.0 * (self.extent + float(np.abs(p).max(initial=0.0))) + 1.0

    def skin_sdf(self, points: np.ndarray):
        """Signed distance (P,) to the skin (negative inside) and its unit gradient (P, 3)."""
        from fitting.morph_kernels import skin_sdf

        wp = self.wp
        d, g = self.launch(
            skin_sdf,
            len(points),
            [self.skin.id, self.vec3(points), self._far(points)],
            [float, wp.vec3],
        )
        return d.astype(np.float64), g.astype(np.float64)

    def skin_depth(self, points: np.ndarray, use_sign: np.ndarray, max_dist: float):
        """Signed distance (P,) and gradient (P, 3) of points known to be inside the skin (an
        unsigned query), except where `use_sign` (P,) asks for the sign; -max_dist for points
        farther than max_dist from the skin."""
        from fitting.morph_kernels import skin_depth_known_inside

        wp = self.wp
        d, g = self.launch(
            skin_depth_known_inside,
            len(points),
            [self.skin.id, self.vec3(points), self.ints(use_sign), float(max_dist)],
            [float, wp.vec3],
        )
        return d.astype(np.float64), g.astype(np.float64)

    def bone_sdf(self, points: np.ndarray):
        """Signed distance (P,) to the union of the bones (winding-number sign) and gradient."""
        from fitting.morph_kernels import bone_sdf
        from scenes.inside import WINDING_ACCURACY, WINDING_THRESHOLD

        wp = self.wp
        d, g = self.launch(
            bone_sdf,
            len(points),
            [
                self.bones.id,
                self.vec3(points),
                self._far(points),
                WINDING_ACCURACY,
                WINDING_THRESHOLD,
            ],
            [float, wp.vec3],
        )
        return d.astype(np.float64), g.astype(np.float64)

    def cast(self, origins, dirs, reach, skin_extra: float):
        """Per ray (`cast_room`): first skin hit distance, |cos| of its angle to the normal,
        whether it was a front face (bool), first bone hit distance; inf where none."""
        from fitting.morph_kernels import cast_room

        t_s, cos_s, front, t_b = self.launch(
            cast_room,
            len(origins),
            [
                self.skin.id,
                self.bones.id,
                self.vec3(origins),
                self.vec3(dirs, shift=False),
                self.floats(reach),
                float(skin_extra),
            ],
            [float, float, self.wp.int32, float],
        )
        f64 = np.float64
        return t_s.astype(f64), cos_s.astype(f64), front.astype(bool), t_b.astype(f64)


# --- centre relocation (shared by both methods) ------------------------------------------------


def _project_step(grad: np.ndarray, amount: np.ndarray, normal: np.ndarray, plane: np.ndarray):
    """Steps (P, 3) that raise a signed distance with unit gradient `grad` (P, 3) by `amount`
    (P,) to first order: in the plane of unit normal `normal` (P, 3) where `plane` (P,) and the
    gradient's in-plane part is at least IN_PLANE_MIN long, else along the gradient."""
    g_plane = grad - np.einsum("ij,ij->i", grad, normal)[:, None] * normal
    g2 = np.einsum("ij,ij->i", g_plane, g_plane)
    in_plane = plane & (g2 >= IN_PLANE_MIN**2)
    step = grad * amount[:, None]
    step[in_plane] = g_plane[in_plane] * (amount[in_plane] / g2[in_plane])[:, None]
    return step


def _admissible_points(scene: _MorphScene, points: np.ndarray, margin: float, use_bones: bool):
    """(P,) bool: at least `margin` inside the skin and (if use_bones) outside the bones; and
    the skin signed distance (P,)."""
    ds, _ = scene.skin_sdf(points)
    good = ds <= -margin
    if use_bones and good.any():
        db, _ = scene.bone_sdf(points[good])
        good[np.flatnonzero(good)[db < 0.0]] = False
    return good, ds


def _project(scene: _MorphScene, centres, normals, margin: float, use_bones: bool, todo):
    """Projection steps moving the centres of rows `todo` until at least `margin` inside the
    skin and (if use_bones) outside the bones; a centre whose violation does not shrink by a
    tenth in a step continues with 3D steps. Returns centres (N, 3), ok (N,) bool, the skin
    signed distance at the returned centres (N,) (NaN outside todo), and the steps taken."""
    c = centres.copy()
    ok = np.zeros(len(c), dtype=bool)
    depth = np.full(len(c), np.nan)
    plane = np.ones(len(c), dtype=bool)
    previous = np.full(len(c), np.inf)
    idx = np.flatnonzero(todo)
    steps = 0
    while len(idx):
        ds, gs = scene.skin_sdf(c[idx])
        depth[idx] = ds
        if use_bones:
            db, gb = scene.bone_sdf(c[idx])
        else:
            db, gb = np.ones(len(idx)), np.zeros((len(idx), 3))
        bad_skin, bad_bone = ds > -margin, db < 0.0
        good = ~(bad_skin | bad_bone)
        ok[idx[good]] = True
        if steps == RELOCATE_ITERS or good.all():
            break
        steps += 1
        keep = ~good
        idx, ds, gs, db, gb = idx[keep], ds[keep], gs[keep], db[keep], gb[keep]
        bad_skin, bad_bone = bad_skin[keep], bad_bone[keep]
        violation = np.maximum(np.maximum(ds + margin, -db), 0.0)
        plane[idx] &= violation < 0.9 * previous[idx]
        previous[idx] = violation
        move = np.zeros((len(idx), 3))
        if bad_skin.any():
            i = idx[bad_skin]
            amount = ds[bad_skin] + margin + RELOCATE_SLACK_M
            move[bad_skin] -= _project_step(gs[bad_skin], amount, normals[i], plane[i])
        if bad_bone.any():
            i = idx[bad_bone]
            amount = RELOCATE_SLACK_M - db[bad_bone]
            move[bad_bone] += _project_step(gb[bad_bone], amount, normals[i], plane[i])
        c[idx] += move
    return c, ok, depth, steps


def _stencil(normals: np.ndarray, a0: np.ndarray, n_plane: int) -> np.ndarray:
    """Search directions (N, n_plane + 26, 3) around each centre: n_plane unit directions in the
    slice plane (from A0's direction), then the 26 directions of a cube's faces, edges and
    corners. Slices without a plane (zero axes) get zero in-plane directions."""
    ref = a0 - np.einsum("ij,ij->i", a0, normals)[:, None] * normals
    ref /= np.maximum(np.linalg.norm(ref, axis=1, keepdims=True), 1e-300)
    other = np.cross(normals, ref)
    th = 2.0 * np.pi * np.arange(n_plane) / n_plane
    in_plane = np.cos(th)[None, :, None] * ref[:, None] + np.sin(th)[None, :, None] * other[:, None]
    cube = np.array(
        [(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if x or y or z],
        dtype=np.float64,
    )
    cube /= np.linalg.norm(cube, axis=1, keepdims=True)
    return np.concatenate([in_plane, np.broadcast_to(cube, (len(normals), 26, 3))], axis=1)


def _search(scene: _MorphScene, centres, normals, a0, margin: float, use_bones: bool, todo):
    """For rows `todo`: the nearest admissible point c + r e over the radii RELOCATE_RADII_M
    (smallest first) and the `_stencil` directions e (first in order on ties). Returns points
    (N, 3), found (N,) bool."""
    c = centres.copy()
    found = np.zeros(len(c), dtype=bool)
    idx = np.flatnonzero(todo)
    if len(idx) == 0:
        return c, found
    dirs = _stencil(normals[idx], a0[idx], RELOCATE_PLANE_DIRECTIONS)  # (T, D, 3)
    for r in RELOCATE_RADII_M:
        if len(idx) == 0:
            break
        cand = (centres[idx][:, None, :] + r * dirs).reshape(-1, 3)
        good, _ = _admissible_points(scene, cand, margin, use_bones)
        good = good.reshape(len(idx), -1)
        hit = good.any(axis=1)
        first = np.argmax(good, axis=1)
        c[idx[hit]] = cand.reshape(len(idx), -1, 3)[hit, first[hit]]
        found[idx[hit]] = True
        idx, dirs = idx[~hit], dirs[~hit]
    return c, found


def _relocate(scene: _MorphScene, centres, normals, a0, margin: float):
    """Admissible centres (module doc). Returns centres (N, 3), ok (N,) bool (admissible for
    dilation), their skin signed distance (N,), and the number of projection steps."""
    every = np.ones(len(centres), dtype=bool)
    c, ok, depth, steps = _project(scene, centres, normals, margin, True, every)
    if not ok.all():
        c2, found = _search(scene, centres, normals, a0, margin, True, ~ok)
        if found.any():
            c[found] = c2[found]
            ok |= found
            depth[found] = scene.skin_sdf(c[found])[0]
    failed = ~ok
    # Degenerate slices: the nearest point inside the skin and outside the bones, else inside
    # the skin only, else the original centre.
    for use_bones in (True, False):
        if not failed.any():
            break
        c2, ok2, _, s2 = _project(scene, centres, normals, 0.0, use_bones, failed)
        steps += s2
        c3, found = _search(scene, centres, normals, a0, 0.0, use_bones, failed & ~ok2)
        ok2 |= found
        c2[found] = c3[found]
        c[failed & ok2] = c2[failed & ok2]
        failed &= ~ok2
    c[failed] = centres[failed]
    return c, ok, depth, steps


# --- the two methods ----------------------------------------------------------------------------


def _direct(
    scene: _MorphScene,
    c,
    depth,
    u,
    lengths,
    k_max,
    margin,
    alive,
    cos,
    sin,
    axes0,
    axes1,
    delta_s: float,
):
    """Direct method on the flattened slices (N,) and their rays (N, n): k (N,), limit (N,).

    Long because its steps share their arrays: one ray cast of every slice against the skin
    and the bones, the first k from the hits, then passes that check the suspect rays' skin
    depth and lower k until none is left (with which limit stopped each slice); split, each
    piece would take and return most of them."""
    n_slices, n = lengths.shape
    ids = np.flatnonzero(alive)
    k = np.zeros(n_slices)
    limit = np.full(n_slices, LIMIT_DEGENERATE, dtype=np.int8)
    if len(ids) == 0:
        return k, limit, {}
    count = len(ids)
    lens = lengths[ids]  # (A, n)
    lmax = lens.max(axis=1)
    moving = lens > 0.0
    inv_len = np.where(moving, 1.0 / np.where(moving, lens, 1.0), 0.0)
    dirs = u[ids]  # (A, n, 3)
    t0 = time.perf_counter()
    reach = k_max[ids][:, None] * lens + BONE_CLEARANCE_M
    t_s, cos_s, front, t_b = scene.cast(
        np.repeat(c[ids], n, axis=0),
        dirs.reshape(-1, 3),
        reach.reshape(-1),
        margin / MIN_COSINE + 1e-3,
    )
    t_s, cos_s, t_b = (x.reshape(count, n) for x in (t_s, cos_s, t_b))
    # A first skin hit seen from the front: the ray slipped through a crack between triangles,
    # so "before the hit = inside" does not hold; such slices get real sign queries.
    suspect = front.reshape(count, n).any(axis=1)
    tau = np.clip(t_s - (margin + MARGIN_AIM_M) / np.maximum(cos_s, MIN_COSINE), 0.0, t_s)
    k_skin = np.where(moving, tau * inv_len, np.inf).min(axis=1)
    k_hit = np.where(moving, t_s * inv_len, np.inf).min(axis=1)
    k_bone = np.where(moving, np.maximum(t_b - BONE_CLEARANCE_M, 0.0) * inv_len, np.inf).min(1)
    cap = np.minimum(k_bone, k_max[ids])
    cap_limit = np.where(k_max[ids] <= k_bone, LIMIT_MAX_DILATION, LIMIT_BONE).astype(np.int8)
    t1 = time.perf_counter()

    # Bracketed Newton on F(k) = max_j sdf(c + k d_j) + margin: lo admissible, hi not.
    lo = np.zeros(count)
    hi = k_hit.copy()
    kk = np.minimum(k_skin, cap)
    rows = np.arange(count)
    bound = margin + PROBE_BAND_M
    centre_depth = -depth[ids]
    passes = queried = 0
    while len(rows) and passes < DIRECT_MAX_PASSES:
        passes += 1
        s = ids[rows]
        reach_now = kk[rows][:, None] * lens[rows]  # (R, n) distance of each sample from c
        # Excess bound from the centre's depth (1-Lipschitz): sure values need no query.
        excess = margin - (centre_depth[rows][:, None] - reach_now)
        grad = np.zeros(excess.shape + (3,))
        ask = excess > -PROBE_BAND_M
        if ask.any():
            r_i, j_i = np.nonzero(ask)
            p = c[s[r_i]] + kk[rows[r_i]][:, None] * (
                cos[j_i][:, None] * axes0[s[r_i]] + sin[j_i][:, None] * axes1[s[r_i]]
            )
            d, g = scene.skin_depth(p, suspect[rows[r_i]], bound)
            excess[r_i, j_i] = d + margin
            grad[r_i, j_i] = g
            queried += len(p)
        worst = np.argmax(excess, axis=1)
        pick = np.arange(len(rows))
        f = excess[pick, worst]
        ok = f <= 0.0
        lo[rows[ok]] = kk[rows[ok]]
        hi[rows[~ok]] = kk[rows[~ok]]
        slope = np.maximum(np.einsum("ij,ij->i", grad[pick, worst], dirs[rows, worst]), MIN_COSINE)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(
                moving[rows, worst], (f + MARGIN_AIM_M) / (slope * lens[rows, worst]), 0.0
            )
        proposal = np.minimum(kk[rows] - step, cap[rows])
        r_lo, r_hi = lo[rows], hi[rows]
        inside = (proposal > r_lo) & (proposal < r_hi)
        mid = np.where(np.isfinite(r_hi), 0.5 * (r_lo + r_hi), cap[rows])
        proposal = np.where(inside, proposal, mid)
        done = (
            (ok & (kk[rows] >= cap[rows]))
            | (ok & (f >= -DIRECT_TOL_M))
            | ((r_hi - r_lo) * lmax[rows] <= 0.1 * delta_s)
        )
        kk[rows] = proposal
        rows = rows[~done]
    at_cap = lo >= cap * (1.0 - 1e-12)
    k[ids] = lo
    limit[ids] = np.where(at_cap, cap_limit, LIMIT_SKIN)
    return (
        k,
        limit,
        {
            "cast_s": t1 - t0,
            "refine_s": time.perf_counter() - t1,
            "refine_passes": passes,
            "refine_unconverged": len(rows),
            "sample_queries": int(queried),
            "suspect_slices": int(suspect.sum()),
        },
    )


def _iterative(
    scene: _MorphScene,
    c,
    lengths,
    k_max,
    margin,
    alive,
    cos,
    sin,
    axes0,
    axes1,
    delta_d: float,
    delta_s: float,
):
    """The paper's dilate-δd / shrink-δs iteration on all slices at once: k (N,), limit (N,)."""
    from fitting.morph_kernels import slice_samples_admissible

    wp = scene.wp
    n_slices, n = lengths.shape
    lmax = lengths.max(axis=1)
    ids = np.flatnonzero(alive)
    k_good = np.zeros(n_slices)  # last admissible scale
    k_eval = np.zeros(n_slices)  # last tested scale
    limit = np.full(n_slices, LIMIT_DEGENERATE, dtype=np.int8)
    dk_d = np.zeros(n_slices)
    dk_s = np.zeros(n_slices)
    dk_d[ids] = delta_d / lmax[ids]
    dk_s[ids] = delta_s / lmax[ids]
    shrinking = np.zeros(n_slices, dtype=bool)
    inputs = [
        scene.vec3(c),
        scene.vec3(axes0, shift=False),
        scene.vec3(axes1, shift=False),
    ]
    m_w = scene.floats(np.full(n_slices, margin))
    cos_w, sin_w = scene.floats(cos), scene.floats(sin)
    far = scene._far(c[ids]) if len(ids) else 1.0
    active = ids
    steps = queries = 0
    while len(active):
        steps += 1
        shr = shrinking[active]
        k_next = np.where(
            shr,
            np.maximum(k_eval[active] - dk_s[active], 0.0),
            np.minimum(k_good[active] + dk_d[active], k_max[active]),
        )
        viol, bone = scene.launch(
            slice_samples_admissible,
            len(active) * n,
            [
                scene.skin.id,
                scene.bones.id,
                scene.ints(active),
                *inputs,
                scene.floats(k_good[active]),
                scene.floats(k_next),
                m_w,
                cos_w,
                sin_w,
                far,
            ],
            [wp.int32, wp.int32],
        )
        queries += len(viol)
        bad_skin = viol.reshape(-1, n).any(axis=1)
        bad_bone = bone.reshape(-1, n).any(axis=1)
        ok = ~(bad_skin | bad_bone)
        k_eval[active] = k_next
        k_good[active[ok]] = k_next[ok]
        at_max = ok & ~shr & (k_next >= k_max[active])
        limit[active[at_max]] = LIMIT_MAX_DILATION
        failed = ~ok
        limit[active[failed]] = np.where(bad_skin[failed], LIMIT_SKIN, LIMIT_BONE)
        shrinking[active[failed]] = True
        # k = 0 (the admissible centre) ends a shrink even if float32 rounding says otherwise.
        active = active[~((ok & shr) | at_max | (shr & (k_next <= 0.0)))]
    return k_good, limit, {"steps": steps, "sample_queries": int(queries)}


# ---------------------------------------------------------------------------------------------


def morph_slices(
    centres: np.ndarray,
    axes: np.ndarray,
    pcsa_radii: np.ndarray,
    skin_vertices: np.ndarray,
    skin_faces: np.ndarray,
    bone_vertices: np.ndarray,
    bone_faces: np.ndarray,
    *,
    method: str = "direct",
    fat_margin: float = FAT_MARGIN_M,
    max_dilation: float = MAX_DILATION,
    delta_d: float = DELTA_D_M,
    delta_s: float = DELTA_S_M,
    n_rays: int = N_RAYS,
    device: str = "cpu",
) -> MorphResult:
    """Scale every slice as far as the skin, the bones and the max dilation allow (§4.4).

    Over 100 lines only for its documented arguments, their checks and the statistics it
    reports: the work is `_relocate`, then `_direct` or `_iterative`.

    Args:
        centres: (M, S, 3) slice centres, metres (canonical frame).
        axes: (M, S, 2, 3) slice axis vectors A0, A1 (|A_i| = semi-axes), metres.
        pcsa_radii: (M, S) positive PCSA radius of each slice (m): the morphed slice has
            k * (|A0| + |A1|) / 2 <= max_dilation * pcsa_radii.
        skin_vertices, skin_faces: the skin, (V, 3) metres and (F, 3) int, closed and wound
            outward.
        bone_vertices, bone_faces: the union of all bone meshes, (Vb, 3) metres and (Fb, 3) int;
            need not be closed.
        method: "direct" (ray casts, default) or "iterative" (the paper's reference).
        fat_margin: every sample ends at least this far (m) inside the skin.
        max_dilation: the largest mean semi-axis, as a multiple of the PCSA radius.
        delta_d, delta_s: iterative method: dilation and shrink steps as displacements (m) of
            the farthest sample of a slice (0 < delta_s <= delta_d); delta_s also bounds the
            direct method's refinement.
        n_rays: samples (and rays) per slice, >= 3.
        device: Warp device.

    Returns:
        MorphResult. Every sample of a slice that is not degenerate is at least fat_margin
        inside the skin and has not crossed a bone surface on its way out from the centre.

    Raises:
        InputError: arrays of the wrong shape or with NaN, bad faces, bad parameters.
    """
    t_start = time.perf_counter()
    c_in = _finite(centres, "centres", (3,))
    ax = _finite(axes, "axes", (2, 3))
    radii = _finite(pcsa_radii, "pcsa_radii", ())
    if ax.shape[:2] != c_in.shape[:2] or radii.shape != c_in.shape[:2]:
        raise InputError(
            f"centres {c_in.shape}, axes {ax.shape}, pcsa_radii {radii.shape}: expected the same "
            "(M, S) leading shape"
        )
    if np.any(radii <= 0.0):
        raise InputError("pcsa_radii: expected positive radii (m)")
    skin_v, skin_f = _mesh(skin_vertices, skin_faces, "skin")
    bone_v, bone_f = _mesh(bone_vertices, bone_faces, "bone")
    if method not in ("direct", "iterative"):
        raise InputError(f"method: expected 'direct' or 'iterative', got {method!r}")
    fat_margin = _number(fat_margin, "fat_margin", allow_zero=True)
    max_dilation = _number(max_dilation, "max_dilation")
    delta_d = _number(delta_d, "delta_d")
    delta_s = _number(delta_s, "delta_s")
    if delta_s > delta_d:
        raise InputError(f"delta_s: expected at most delta_d = {delta_d} m, got {delta_s}")
    if isinstance(n_rays, bool) or int(n_rays) != n_rays or n_rays < 3:
        raise InputError(f"n_rays: expected an integer >= 3, got {n_rays!r}")
    n_rays = int(n_rays)

    shape = c_in.shape[:2]
    c0 = c_in.reshape(-1, 3)
    a0 = ax[:, :, 0].reshape(-1, 3)
    a1 = ax[:, :, 1].reshape(-1, 3)
    cos, sin = ring_angles(n_rays)
    d = cos[None, :, None] * a0[:, None, :] + sin[None, :, None] * a1[:, None, :]  # (N, n, 3)
    lengths = np.linalg.norm(d, axis=2)
    u = d / np.where(lengths > 0.0, lengths, 1.0)[..., None]
    mean_semi = 0.5 * (np.linalg.norm(a0, axis=1) + np.linalg.norm(a1, axis=1))
    sized = lengths.max(axis=1) > 0.0
    k_max = np.zeros(len(c0))
    k_max[sized] = max_dilation * radii.reshape(-1)[sized] / mean_semi[sized]
    normal = np.cross(a0, a1)
    nlen = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = normal / np.where(nlen > 0.0, nlen, 1.0)

    t0 = time.perf_counter()
    scene = _MorphScene(skin_v, skin_f, bone_v, bone_f, device)
    t1 = time.perf_counter()
    c, ok, depth, reloc_steps = _relocate(scene, c0, normal, a0, fat_margin)
    moved = np.linalg.norm(c - c0, axis=1)
    alive = ok & sized
    t2 = time.perf_counter()
    if method == "direct":
        k, limit, extra = _direct(
            scene, c, depth, u, lengths, k_max, fat_margin, alive, cos, sin, a0, a1, delta_s
        )
    else:
        k, limit, extra = _iterative(
            scene, c, lengths, k_max, fat_margin, alive, cos, sin, a0, a1, delta_d, delta_s
        )
    t3 = time.perf_counter()

    stats = {
        "method": method,
        "slices": len(c0),
        "n_rays": n_rays,
        "fat_margin_m": fat_margin,
        "max_dilation": max_dilation,
        "delta_d_m": delta_d,
        "delta_s_m": delta_s,
        "counts": {name: int(np.count_nonzero(limit == i)) for i, name in enumerate(LIMIT_NAMES)},
        "relocated": int(np.count_nonzero(moved > 0.0)),
        "relocation_max_m": float(moved.max(initial=0.0)),
        "relocation_steps": int(reloc_steps),
        "setup_s": t1 - t0,
        "relocate_s": t2 - t1,
        "morph_s": t3 - t2,
        "total_s": t3 - t_start,
        **extra,
    }
    return MorphResult(
        centres=c.reshape(*shape, 3),
        axes=ax * k.reshape(shape)[..., None, None],
        scale=k.reshape(shape),
        limit=limit.reshape(shape),
        relocated=(moved > 0.0).reshape(shape),
        stats=stats,
    )
