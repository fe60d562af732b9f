"""Pull the scaled generic bones inside the skin (target: >= 98 % of bone vertices inside).

After steps 1-4 of §4.2 (`fitting.place_bones`) about 8 % of the bone vertices of a MakeHuman
body lie outside its skin: MakeHuman places some joints differently from the generic model (the
head's tail above the skin, the hips ~3.5 cm lateral of the generic hip centres relative to the
pelvis), and girths differ (thin fingers and neck). `fit_bones_inside` corrects the maps, not
the bones: for every map whose bones poke out it finds a translation of the map's skin origin
(`skin_heads`), a reduction of its `cross_scale` (toward the map's axis) and, for leaf maps, a
reduction of its `axial_scale` (toward its origin).

Method (deterministic, batched over all maps): the closest skin point c and signed distance d of
each bone vertex q near the surface (Warp kernel `fitting.bone_fit_kernels.closest_point_sign`)
linearise the distance, d(q + dq) ~ d + n . dq with n the outward direction, and dq = J theta is
linear in a map's 5 correction parameters theta (translation, axial and cross factors). Per map
we minimise
    sum_vertices w max(0, d + margin + n . J theta)^2 + PRIOR_WEIGHT sum_vertices |q(theta) - q_0|^2
(w: Huber-like weights, `HUBER_M`; q_0: the uncorrected positions) by a Gauss-Newton step with an
inner active-set loop and bounds, re-query the skin and repeat (`max_iterations`, or until no
vertex moves more than `STEP_TOLERANCE_M`).

Which corrections a map may take (the rule):
- Only corrections that leave its pinned joints where they are. The pinned joints are the hips,
  knees, ankles, shoulders, elbows and wrists (`PINNED_JOINTS`); each is the origin of its own
  segment's map and the tail of its parent segment's map. A translation moves every point, so a
  map with a pinned joint is never translated; an axial factor keeps the map's origin; a cross
  factor keeps its axis. So thigh, shank, upper arm, forearm, hip-joint and shoulder-girdle maps
  only shrink across their axis; hand and foot maps (pinned at the wrist/ankle origin) too.
  Checked numerically on the joints (`PIN_TOLERANCE_M`).
- Axial shrink only for leaf maps (no other map starts where the map ends: the head, the distal
  phalanges, the toes): shrinking a map with children would open a gap at the child joint.
- The segments of one chain (`fitting.scaling.CHAINS`, e.g. pelvis, lumbar spine and ribcage)
  take one shared correction, so the chain stays one map and the spine stays continuous.
- Free to translate: the trunk chain, the neck, the head, every finger, thumb and toe map.
- Bounds: cross factors >= `MIN_CROSS`, axial factors >= `MIN_AXIAL` of the placement's own
  (never grown), translations at most `MAX_TRANSLATION_M`.

Speed: the winding-number sign costs ~30x a closest-point query. Signed distance is 1-Lipschitz,
so a vertex whose distance d_r at a reference point r exceeds |q - r| cannot have changed side,
and |d(q) - d_r| <= |q - r| bounds it: a first pass queries one vertex per `CELL_M` voxel and
bounds the others from it; later passes query only vertices whose bound may put them within
`BAND_M` of the margin, and the kernel skips the winding number where the bound certifies the
sign. Iterations use every `SAMPLE_STRIDE`-th vertex of each bone; the final check is exact for
every vertex (the same winding-number test as `scenes.inside.points_inside`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from fitting.place_bones import Placement
from fitting.scaling import SegmentMaps

#: Joints that the tests pin to the skin skeleton (1e-6 m), by their cmu_mb (segment) name.
PINNED_JOINTS: tuple[str, ...] = tuple(
    f"{side}{j}"
    for side in ("Left", "Right")
    for j in ("UpLeg", "Leg", "Foot", "Arm", "ForeArm", "Hand")
)
#: Lower bounds on the cross and axial factors, relative to the placement's own.
MIN_CROSS = 0.75
MIN_AXIAL = 0.9
#: Upper bound on a map's total translation, metres.
MAX_TRANSLATION_M = 0.015
#: Voxel size of the first-pass representatives, metres.
CELL_M = 0.004
#: Vertices this far inside the margin still enter the solve (as inactive constraints), metres.
BAND_M = 0.003
#: Weight of the prior (squared motion of each bone vertex from its uncorrected place) against
#: the squared depth by which a vertex misses the margin.
PRIOR_WEIGHT = 0.01
#: Rows more than this outside the margin pull like a Huber loss (linearly), metres: a few
#: vertices far out (a joint-convention mismatch) must not shrink a whole bone.
HUBER_M = 0.003
#: Iterations use every SAMPLE_STRIDE-th bone vertex (the final check uses all).
SAMPLE_STRIDE = 4
#: Iterations stop when no sampled vertex moved more than this in the last step, metres.
STEP_TOLERANCE_M = 1e-4
#: Inner active-set iterations per step.
INNER_ITERATIONS = 8
#: Tolerance of the "leaves pinned joints fixed" and "leaf map" tests, metres.
PIN_TOLERANCE_M = 1e-9
#: Slack added to distance bounds for the float32 queries, metres.
BOUND_SLACK_M = 1e-6
_LEAF_TOLERANCE_M = 1e-6
#: Keeps a map's normal equations regular when its vertices leave a parameter undetermined.
_RIDGE = 1e-12
#: Parameter columns: translation x, y, z, axial, cross.
_T, _A, _C = slice(0, 3), 3, 4


class SkinQuery:
    """A skin as a Warp mesh with winding-number support, for closest-point + sign queries.

    Coordinates are shifted to the skin's bounding-box centre before the float32 conversion.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, device: str = "cpu"):
        import warp as wp

        vertices = np.asarray(vertices, dtype=np.float64)
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        self.centre = 0.5 * (lo + hi)
        self.extent = float(np.linalg.norm(hi - lo))
        self.device = device
        self.mesh = wp.Mesh(
            points=wp.array(
                (vertices - self.centre).astype(np.float32), dtype=wp.vec3, device=device
            ),
            indices=wp.array(
                np.asarray(faces, dtype=np.int32).ravel(), dtype=wp.int32, device=device
            ),
            support_winding_number=True,
        )

    def query(
        self,
        points: np.ndarray,
        ref_points: np.ndarray | None = None,
        ref_dist: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Closest skin points (P, 3), outward directions (P, 3), signed distances (P,) (metres,
        negative inside, float64 from float32 queries) and the number of winding-number
        evaluations, for `points` (P, 3). `ref_points`/`ref_dist` (P, 3)/(P,): points of known
        signed distance that may certify the sign (see the kernel); None = no certificates."""
        import warp as wp

        from fitting.bone_fit_kernels import closest_point_sign
        from scenes.inside import WINDING_ACCURACY, WINDING_THRESHOLD

        n = len(points)
        if n == 0:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), 0
        if ref_points is None:
            ref_points, ref_dist = points, np.zeros(n)
        far = float(np.abs(points - self.centre).max())
        dev = self.device
        f32 = lambda a: wp.array(  # noqa: E731
            (np.asarray(a) - self.centre).astype(np.float32), dtype=wp.vec3, device=dev
        )
        closest = wp.empty(n, dtype=wp.vec3, device=dev)
        normal = wp.empty(n, dtype=wp.vec3, device=dev)
        dist = wp.empty(n, dtype=float, device=dev)
        used = wp.empty(n, dtype=wp.int32, device=dev)
        wp.launch(
            closest_point_sign,
            dim=n,
            inputs=[
                self.mesh.id,
                f32(points),
                f32(ref_points),
                wp.array(np.asarray(ref_dist, dtype=np.float32), dtype=float, device=dev),
                2.0 * (self.extent + far) + 1.0,
                BOUND_SLACK_M,
                WINDING_ACCURACY,
                WINDING_THRESHOLD,
            ],
            outputs=[closest, normal, dist, used],
            device=dev,
        )
        return (
            closest.numpy().astype(np.float64) + self.centre,
            normal.numpy().astype(np.float64),
            dist.numpy().astype(np.float64),
            int(used.numpy().sum()),
        )


class DistanceBounds:
    """Per-vertex signed-distance knowledge: an exact value at a reference point, so that
    |d(q) - ref_dist| <= |q - ref_point| for any current q (1-Lipschitz)."""

    def __init__(self, skin: SkinQuery, points: np.ndarray):
        self.skin = skin
        self.winding_evaluations = 0
        self.queries = 0
        cells = np.floor((points - points.min(axis=0)) / CELL_M).astype(np.int64)
        keys = np.ravel_multi_index(cells.T, tuple(cells.max(axis=0) + 1))
        _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        _, _, d, used = skin.query(points[first])
        self.winding_evaluations += used
        self.queries += len(first)
        self.ref_point = points[first][inverse]
        self.ref_dist = d[inverse]

    def bounds(self, points: np.ndarray, subset: np.ndarray | None = None):
        """Lower and upper bounds (N,) on the signed distance at `points` (N, 3): all vertices,
        or the vertices `subset` (N,) when given."""
        ref_point, ref_dist = self.ref_point, self.ref_dist
        if subset is not None:
            ref_point, ref_dist = ref_point[subset], ref_dist[subset]
        slack = np.linalg.norm(points - ref_point, axis=1) + BOUND_SLACK_M
        return ref_dist - slack, ref_dist + slack

    def query_exact(self, points: np.ndarray, rows: np.ndarray, subset: np.ndarray | None = None):
        """Query `rows` of `points` (all vertices, or the vertices `subset`) exactly; they become
        their own references. Returns closest points, outward directions and signed distances
        of those rows."""
        vertex = rows if subset is None else subset[rows]
        closest, normal, d, used = self.skin.query(
            points[rows], self.ref_point[vertex], self.ref_dist[vertex]
        )
        self.winding_evaluations += used
        self.queries += len(rows)
        self.ref_point[vertex] = points[rows]
        self.ref_dist[vertex] = d
        return closest, normal, d


def bone_points(placement: Placement, generic) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All generic bone vertices (N, 3) in metres, the index (N,) of the map each uses and its
    index (N,) within its own bone mesh (sampling by it takes the same share of every bone)."""
    verts = np.concatenate([b.vertices for b in generic.bones])
    ids = np.concatenate(
        [np.full(len(b.vertices), placement.body_map[b.body], dtype=np.intp) for b in generic.bones]
    )
    local = np.concatenate([np.arange(len(b.vertices)) for b in generic.bones])
    return verts, ids, local


def allowed_corrections(placement: Placement, generic) -> np.ndarray:
    """(M, 3) bool per map of `placement.maps`: may it translate, shrink axially, shrink across
    its axis (columns in that order). See the module docstring for the rule."""
    maps = placement.maps
    skel = generic.skeleton
    names = list(maps.names)
    count = len(names)
    pins: list[list[np.ndarray]] = [[] for _ in range(count)]
    for joint in PINNED_JOINTS:
        j = skel.index(joint)
        point = skel.heads[j]
        for seg in (joint, skel.names[skel.parents[j]]):
            pins[names.index(seg)].append(point)
    allowed = np.ones((count, 3), dtype=bool)
    diag = np.stack([maps.axial_scale, maps.cross_scale, maps.cross_scale], axis=1)
    for i in range(count):  # ~70 maps, a few pins each
        for p in pins[i]:
            u = diag[i] * (maps.generic_frames[i].T @ (p - maps.generic_heads[i]))
            allowed[i, 0] = False
            allowed[i, 1] &= abs(u[0]) <= PIN_TOLERANCE_M
            allowed[i, 2] &= np.hypot(u[1], u[2]) <= PIN_TOLERANCE_M
    ends = maps.generic_heads + maps.generic_frames[:, :, 0] * maps.generic_lengths[:, None]
    gap = np.linalg.norm(ends[:, None, :] - maps.generic_heads[None, :, :], axis=2)
    np.fill_diagonal(gap, np.inf)
    leaf = gap.min(axis=1) > _LEAF_TOLERANCE_M
    allowed[:, 1] &= leaf
    return allowed


def tied_maps(maps: SegmentMaps) -> np.ndarray:
    """(M,) group index per map: maps with identical parameters (the segments of one chain,
    `fitting.scaling.CHAINS`) form one group and take one correction, so a chain stays one map."""
    fields = (
        maps.generic_heads.reshape(len(maps.names), -1),
        maps.skin_heads,
        maps.generic_frames.reshape(len(maps.names), -1),
        maps.skin_frames.reshape(len(maps.names), -1),
        maps.axial_scale[:, None],
        maps.cross_scale[:, None],
    )
    table = np.concatenate(fields, axis=1)
    _, first, inverse = np.unique(table, axis=0, return_index=True, return_inverse=True)
    return first[inverse.ravel()]


def _jacobian_rows(maps: SegmentMaps, q: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(N, 3, 5) dq/dtheta for points q (N, 3) on maps `ids` (N,): theta = (t, ka - 1, kc - 1)."""
    frames = maps.skin_frames[ids]
    u = np.einsum("nab,na->nb", frames, q - maps.skin_heads[ids])
    jac = np.zeros((len(q), 3, 5))
    jac[:, :, _T] = np.eye(3)
    jac[:, :, _A] = frames[:, :, 0] * u[:, 0:1]
    jac[:, :, _C] = frames[:, :, 1] * u[:, 1:2] + frames[:, :, 2] * u[:, 2:3]
    return jac


def _per_map_sum(values: np.ndarray, ids: np.ndarray, count: int) -> np.ndarray:
    """Sum of `values` (N, ...) grouped by `ids` (N,), shape (count, ...); deterministic."""
    flat = values.reshape(len(values), -1)
    out = np.stack(
        [np.bincount(ids, weights=flat[:, k], minlength=count) for k in range(flat.shape[1])],
        axis=1,
    )
    return out.reshape((count,) + values.shape[1:])


def _solve_step(
    g: np.ndarray,
    r: np.ndarray,
    ids: np.ndarray,
    prior_a: np.ndarray,
    prior_b: np.ndarray,
    free: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    t_room: np.ndarray,
) -> np.ndarray:
    """One Gauss-Newton step on  sum_rows w h(r + g . theta) + theta' A0 theta + 2 b0' theta,
    h(x) = max(0, x)^2, w = min(1, HUBER_M / r) (a Huber-like bound on the pull of rows far
    outside), batched over maps, with box bounds and a bound on the translation length.

    g: (R, 5) n . J per constraint row; r: (R,) d + margin; ids: (R,) map per row;
    prior_a, prior_b: (M, 5, 5), (M, 5) the prior's quadratic and linear parts; free: (M, 5) bool;
    lower/upper: (M, 5) bounds on theta; t_room: (M,) largest translation length this step.
    Returns theta (M, 5), zero where not free.
    """
    count = len(prior_a)
    theta = np.zeros((count, 5))
    fixed = ~free
    # Huber: rows deeper outside than HUBER_M pull with a bounded force
    weight = np.minimum(1.0, HUBER_M / np.maximum(r, 1e-12))
    eye = np.eye(5)
    for _ in range(INNER_ITERATIONS):
        active = r + np.einsum("rk,rk->r", g, theta[ids]) > 0.0
        ga, ia, wa = g[active], ids[active], weight[active, None]
        a = _per_map_sum(wa[:, :, None] * ga[:, :, None] * ga[:, None, :], ia, count) + prior_a
        b = _per_map_sum(wa * ga * r[active, None], ia, count) + prior_b
        # optimum over the free parameters with the fixed ones held at their values
        b = b + np.einsum("mkl,ml->mk", a, np.where(fixed, theta, 0.0))
        keep = ~(fixed[:, :, None] | fixed[:, None, :])
        a = np.where(keep, a, 0.0) + fixed[:, :, None] * eye + _RIDGE * eye
        b = np.where(fixed, 0.0, b)
        new = np.where(fixed, theta, -np.linalg.solve(a, b[:, :, None])[:, :, 0])
        clipped = np.clip(new, lower, upper)
        t_len = np.linalg.norm(clipped[:, _T], axis=1)
        over = t_len > t_room
        clipped[over, _T] *= (t_room[over] / t_len[over])[:, None]
        fixed = fixed | (clipped != new)
        theta = clipped
    return np.where(free, theta, 0.0)


def _apply_theta(maps: SegmentMaps, theta: np.ndarray) -> SegmentMaps:
    return dataclasses.replace(
        maps,
        skin_heads=maps.skin_heads + theta[:, _T],
        axial_scale=maps.axial_scale * (1.0 + theta[:, _A]),
        cross_scale=maps.cross_scale * (1.0 + theta[:, _C]),
    )


def correct_maps(
    maps: SegmentMaps,
    points: np.ndarray,
    ids: np.ndarray,
    skin_vertices: np.ndarray,
    skin_faces: np.ndarray,
    allowed: np.ndarray,
    *,
    groups: np.ndarray | None = None,
    sample_key: np.ndarray | None = None,
    margin: float = 0.001,
    max_iterations: int = 6,
    device: str = "cpu",
) -> tuple[SegmentMaps, dict]:
    """Correct `maps` so that the generic `points` (N, 3, metres) on maps `ids` (N,) lie at least
    `margin` (metres) inside the skin (`skin_vertices` (V, 3) metres, `skin_faces` (F, 3)).

    allowed: (M, 3) bool per map (translate, axial shrink, cross shrink).
    groups: (M,) int, maps with the same value take one shared correction (default: none tied);
        a group takes only the corrections all of its members allow.
    sample_key: (N,) int; iterations work on the points whose key is a multiple of
        `SAMPLE_STRIDE` (default: every SAMPLE_STRIDE-th point); the final check covers all.
    Returns the corrected maps and a JSON-ready report: per-map corrections and outside counts,
    overall inside fractions before/after, iterations, query counts, seconds.

    Long because the iterations share their state (the maps, the sampled points, the Warp
    scene, the running report) and read as one loop; the steps that stand alone are functions
    of their own (`_jacobian_rows`, `_solve_step`, `_apply_theta`, `_check`).
    """
    t_start = time.perf_counter()
    points = np.asarray(points, dtype=np.float64)
    ids = np.asarray(ids, dtype=np.intp)
    count = len(maps.names)
    groups = np.arange(count) if groups is None else np.asarray(groups)
    _, first_member, group_of = np.unique(groups, return_index=True, return_inverse=True)
    n_groups = len(first_member)
    n_vertices = np.bincount(ids, minlength=count)
    has_points = n_vertices > 0
    allowed = np.asarray(allowed, dtype=bool)
    if allowed.shape != (count, 3) or groups.shape != (count,) or ids.shape != (len(points),):
        raise ValueError(
            f"expected allowed ({count}, 3), groups ({count},), ids ({len(points)},); got "
            f"{allowed.shape}, {groups.shape}, {ids.shape}"
        )
    # a group's correction: what all of its members allow
    group_allowed = np.ones((n_groups, 3), dtype=bool)
    np.logical_and.at(group_allowed, group_of, allowed)
    group_allowed &= (np.bincount(group_of, weights=n_vertices, minlength=n_groups) > 0)[:, None]
    free = np.concatenate([np.repeat(group_allowed[:, :1], 3, axis=1), group_allowed[:, 1:]], 1)

    skin = SkinQuery(skin_vertices, skin_faces, device)
    start = maps
    q = maps.apply(points, ids)
    dist = DistanceBounds(skin, q)
    before = _check(dist, q, ids, count, margin)
    t_setup = time.perf_counter() - t_start

    key = np.arange(len(points)) if sample_key is None else np.asarray(sample_key)
    sample = np.flatnonzero(key % SAMPLE_STRIDE == 0)
    s_points, s_ids = points[sample], ids[sample]
    s_groups = group_of[s_ids]
    s_q0 = s_q = q[sample]
    history = []
    for _ in range(max_iterations):
        _, upper_bound = dist.bounds(s_q, sample)
        rows = np.flatnonzero((upper_bound > -(margin + BAND_M)) & free[s_groups].any(axis=1))
        _, normal, d = dist.query_exact(s_q, rows, sample)
        near = d > -(margin + BAND_M)
        rows, normal, d = rows[near], normal[near], d[near]
        violating = int((d > -margin).sum())
        entry = {"rows": len(rows), "violating": violating, "max_step_m": 0.0}
        history.append(entry)
        if violating == 0:
            break
        g = np.einsum("ra,rak->rk", normal, _jacobian_rows(maps, s_q[rows], s_ids[rows]))
        # prior: PRIOR_WEIGHT * sum over the sampled vertices of |q + J delta - q_start|^2
        jac = _jacobian_rows(maps, s_q, s_ids)
        prior_a = PRIOR_WEIGHT * _per_map_sum(
            np.einsum("nak,nal->nkl", jac, jac), s_groups, n_groups
        )
        prior_b = -PRIOR_WEIGHT * _per_map_sum(
            np.einsum("nak,na->nk", jac, s_q0 - s_q), s_groups, n_groups
        )
        ka = (maps.axial_scale / start.axial_scale)[first_member]
        kc = (maps.cross_scale / start.cross_scale)[first_member]
        lower = np.full((n_groups, 5), -np.inf)
        upper = np.full((n_groups, 5), np.inf)
        lower[:, _A], upper[:, _A] = MIN_AXIAL / ka - 1.0, 1.0 / ka - 1.0
        lower[:, _C], upper[:, _C] = MIN_CROSS / kc - 1.0, 1.0 / kc - 1.0
        moved = np.linalg.norm(maps.skin_heads - start.skin_heads, axis=1)[first_member]
        theta = _solve_step(
            g,
            d + margin,
            s_groups[rows],
            prior_a,
            prior_b,
            free,
            lower,
            upper,
            np.maximum(MAX_TRANSLATION_M - moved, 0.0),
        )
        maps = _apply_theta(maps, theta[group_of])
        new_q = maps.apply(s_points, s_ids)
        entry["max_step_m"] = float(np.abs(new_q - s_q).max())
        s_q = new_q
        if entry["max_step_m"] < STEP_TOLERANCE_M:
            break
    t_iterations = time.perf_counter() - t_start - t_setup
    q = maps.apply(points, ids)
    after = _check(dist, q, ids, count, margin)
    per_map = []
    for i in np.flatnonzero(has_points):
        shift = maps.skin_heads[i] - start.skin_heads[i]
        ka = maps.axial_scale[i] / start.axial_scale[i]
        kc = maps.cross_scale[i] / start.cross_scale[i]
        if before["outside"][i] == 0 and not shift.any() and ka == 1.0 and kc == 1.0:
            continue
        per_map.append(
            {
                "name": maps.names[i],
                "vertices": int(n_vertices[i]),
                "allowed": "".join(
                    k for k, a in zip("tac", group_allowed[group_of[i]], strict=True) if a
                ),
                "group": [maps.names[j] for j in np.flatnonzero(group_of == group_of[i])],
                "translation_m": [float(x) for x in shift],
                "axial_factor": float(ka),
                "cross_factor": float(kc),
                "outside_before": int(before["outside"][i]),
                "outside_after": int(after["outside"][i]),
                "max_outside_before_m": float(before["max_outside"][i]),
                "max_outside_after_m": float(after["max_outside"][i]),
            }
        )
    n = len(points)
    report = {
        "vertices": n,
        "margin_m": float(margin),
        "inside_before": float(1.0 - before["outside"].sum() / n),
        "inside_after": float(1.0 - after["outside"].sum() / n),
        "inside_margin_before": float(1.0 - before["shallow"].sum() / n),
        "inside_margin_after": float(1.0 - after["shallow"].sum() / n),
        "iterations": history,
        "queries": int(dist.queries),
        "winding_evaluations": int(dist.winding_evaluations),
        "seconds": {
            "setup": t_setup,
            "iterations": t_iterations,
            "total": time.perf_counter() - t_start,
        },
        "maps": per_map,
    }
    return maps, report


def _check(dist: DistanceBounds, q: np.ndarray, ids: np.ndarray, count: int, margin: float) -> dict:
    """Exact per-map counts (M,) of points outside the skin and of points less than `margin`
    deep (outside included), and the largest outside distances (M,), at all positions q."""
    _, upper_bound = dist.bounds(q)
    rows = np.flatnonzero(upper_bound > -margin)
    _, _, d = dist.query_exact(q, rows)
    out = d > 0.0
    max_out = np.zeros(count)
    np.maximum.at(max_out, ids[rows[out]], d[out])
    return {
        "outside": np.bincount(ids[rows[out]], minlength=count),
        "shallow": np.bincount(ids[rows[d > -margin]], minlength=count),
        "max_outside": max_out,
    }


def fit_bones_inside(
    placement: Placement,
    generic,
    body,
    *,
    margin: float = 0.001,
    max_iterations: int = 6,
    device: str = "cpu",
) -> tuple[Placement, dict]:
    """Correct `placement` (from `fitting.place_bones.place_generic_model(generic, body)`) so the
    generic bones lie inside `body`'s skin, `margin` metres deep where the rule allows.

    Returns a new Placement (maps and segments replaced, body_map kept) and a JSON-ready report
    (see `correct_maps`; each map entry also says which corrections it was allowed).
    """
    points, ids, local = bone_points(placement, generic)
    allowed = allowed_corrections(placement, generic)
    maps, report = correct_maps(
        placement.maps,
        points,
        ids,
        body.vertices,
        body.faces,
        allowed,
        groups=tied_maps(placement.maps),
        sample_key=local,
        margin=margin,
        max_iterations=max_iterations,
        device=device,
    )
    n_seg = len(placement.segments.names)
    segments = dataclasses.replace(
        placement.segments,
        skin_heads=maps.skin_heads[:n_seg].copy(),
        axial_scale=maps.axial_scale[:n_seg].copy(),
        cross_scale=maps.cross_scale[:n_seg].copy(),
    )
    return dataclasses.replace(placement, segments=segments, maps=maps), report
