"""Rest-time skin anchoring (paper §5, Wilhelms & Van Gelder 1997) and the skin's edge springs.

Every skin vertex is tied to the underlying component nearest to it, found with Warp mesh
queries (`wp.mesh_query_point_no_sign`) against the muscle surfaces and the bones:

- a **muscle part**: muscle m has S slices and S + 1 parts: part 0 from its origin site to
  slice 0, part p from slice p-1 to slice p, part S from slice S-1 to its insertion site. Its
  surface for the query is the lofted ellipse rings (`n_around` points) with fans to the end
  sites. Part p is anchored in the hexahedron spanned by rectangles p and p + 1 of the muscle's
  S + 2 rectangles: rectangle k + 1 is slice k's box (centre c, half-axes box_scale * (A0, A1),
  the ellipse axes stretched to at least `min_box` so that thin muscles do not give
  ill-conditioned maps), rectangle 0 (S + 1) is the origin (insertion) site with
  `end_box_fraction` times the first (last) slice's box axes. Parts that span a joint (the
  joint's projection on the action line falls between their two rectangles, and
  `joint_part_margin` parts either side) are skipped with `skip_joint_parts`: their hexahedra
  blend two segments' motions linearly, and around a bent joint that collapses the skin like
  linear blend skinning. Muscles whose slices lie farther than `max_centre_offset` from their
  site polyline are skipped too: their slices do not follow the line, so their hexahedra would
  swing on long lever arms. The vertex's parametric
  trilinear coordinates (u, v, w), x = (1-w)(c0 + u a0 + v b0) + w (c1 + u a1 + v b1), are
  solved by Newton iterations; vertices outside the box get extrapolated coordinates. Muscles
  with a slice thinner than `min_semi_axis` (degenerate slices of the fit) are not used.
- a **bone**: the bones of one segment together are one component; the anchor is the vertex's
  rest position, i.e. rigid local coordinates of the segment (rest transforms are identity).

With `k_nearest` > 1 the k nearest components (distinct muscles or segments, distances to their
surfaces) are blended with weights smoothstep(1 - (d_i - d_0) / blend_width), so a vertex
between two components follows both and the seams between parts do not crease. A muscle
candidate whose Newton solve fails (no convergence, a folded map, or coordinates beyond
`max_extrapolation`) is dropped if it is a blend partner, and becomes a rigid anchor on the
segment of the nearest bone if it is the closest component (`Anchors.fallbacks` counts those).

Skin weights for the bones: a vertex anchored to bones only (no muscle part among its anchors)
takes the skin's own LBS weights instead (its `k_nearest` largest, renormalised), when those
were painted by an artist (`bone_weights`): rigid pieces blended by the distance gaps meet in
creases where a painted weight map blends smoothly (under the chin, between skull, neck and
upper spine). Not where the painted weights follow only bones much farther away than the
nearest bone (`far_painted_share`): MakeHuman paints the mouth's inner wall, which reaches
back to within a centimetre of the neck vertebrae, to the head alone, and a nod then takes the
wall through the vertebrae (john walk: 26 mm beyond rest); there the distance blend takes over.
The rest position is the anchor of every segment, as for any bone anchor.

Far skin: a vertex of the pelvis or a thigh (`FAR_SKIN_SEGMENTS`) farther than `far_skin` from
every muscle and bone (the groin and the perineum, 3.5-8 cm from the adductors on john) is no
more moved by its nearest muscle part than by its neighbours': anchored to it alone, the
perineum followed the left and the right adductor as the thighs swung apart and folded between
them. Over `far_skin_blend` such a vertex's anchors give way to its skinning, the weights a
bone-only vertex takes (`far_skin_share`, `_fade_far_skin`).

Springs: every skin edge, with its rest length, as an edge list and as a CSR adjacency (both
directions) for the deterministic Jacobi gather of `sim.deform_kernels.relax_springs`.

The result, `Anchors`, is plain arrays (`to_arrays` / `from_arrays`) to be stored in the
`FittedModel` file. The per-frame evaluation is `sim.deform_kernels.anchor_skin`;
`evaluate_anchors` is its NumPy float64 reference.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np

from scenes.errors import InputError
from scenes.muscle_mesh import loft_faces, slice_samples

#: Anchor kinds: rigid on a bone segment, trilinear in a muscle part (the per-frame kernels
#: test against the same values).
KIND_BONE = 0
KIND_MUSCLE = 1
#: `AnchorParams.bone_weights` choices.
BONE_WEIGHTS = ("auto", "skin", "distance")
#: Skin weights below this are dropped (a 0.1 % influence moves nothing visibly, and every
#: extra segment makes a vertex non-rigid for `sim.relax_active`).
MIN_SKIN_WEIGHT = 1e-3
#: Painted skin weights give way to the distance blend where the bones they follow are all
#: farther than PAINTED_FAR_RATIO times the nearest bone plus PAINTED_FAR_M (m), fully
#: PAINTED_FAR_BLEND_M / 2 beyond that (`far_painted_share`). On john 104 vertices give way
#: in part or in full: the inner wall of the mouth beside the neck vertebrae, the skin over
#: the shoulder blades and two over the sacrum.
PAINTED_FAR_RATIO = 2.0
PAINTED_FAR_M = 0.01
PAINTED_FAR_BLEND_M = 0.01
#: The segments whose far skin gives way to its skinning (`AnchorParams.far_skin`): a vertex
#: whose largest LBS weight is on one of these. The pelvis and the thighs: there the far skin
#: (the groin, the perineum) lies between two limbs that swing apart. Not the shoulder: the far
#: skin of the armpit is what the shoulder's muscles hold up when the arm rises (with it, max's
#: shoulder blade came 2.4 mm out at 170 degrees of forward flexion, 0.6 without).
FAR_SKIN_SEGMENTS = ("Hips", "LHipJoint", "RHipJoint", "LeftUpLeg", "RightUpLeg")
#: Prefix of the `Anchors.to_arrays` keys.
ARRAY_PREFIX = "anchor_"


@dataclass(frozen=True)
class AnchorParams:
    """Settings of the anchoring (SI units).

    Attributes:
        k_nearest: components blended per vertex (1: the closest only).
        blend_width: a candidate farther than d_0 + blend_width (m) gets weight 0.
        min_box: smallest half-extent (m) of a hexahedron rectangle along each slice axis.
        end_box_fraction: end rectangles' half-axes / the adjacent slice box's (1: the end
            parts are prisms, which extrapolate far better than tapered boxes).
        max_extrapolation: trilinear solutions with |u| or |v| above this, or w outside
            [-max_extrapolation / 4, 1 + max_extrapolation / 4], are rejected (far outside a
            box the map is ill-conditioned).
        max_centre_offset: muscles with a slice centre farther than this (m) from their site
            polyline are not anchored to (their slices do not follow their action line).
        skip_joint_parts: do not anchor to muscle parts that span a joint (module doc).
        joint_part_margin: also skip this many parts on either side of such a part (they sit
            on the straight action line through the joint and swing with it).
        min_semi_axis: muscles with a slice semi-axis below this (m) are not anchored to.
        n_around: points per ring of the muscle surfaces used for the closest-component query.
        newton_iters: Newton iterations of the trilinear solve.
        newton_tol: accepted residual of the solve, m.
        max_dist: farthest a component may be from a vertex, m.
        bone_weights: how a vertex anchored to bones only blends them: "skin" (the skin's LBS
            weights), "distance" (the distance-gap blend above) or "auto" ("skin" when the
            fitted model's weights are painted, metadata "lbs_weights" == "painted", as for the
            built-in bodies; else "distance": the nearest-bone fallback of a user skin is cruder
            than the distance blend), except where the painted weights follow only bones far
            beyond the nearest one (`far_painted_share`: the mouth's inner wall beside the
            neck vertebrae). On the CMU walk "skin" flips fewer triangles (most of the
            difference under the chin) and lowers the RMS edge strain; on a user skin's
            fallback weights it raises the strain.
        far_skin: a vertex farther than this (m, >= 0; inf: never) from every muscle and bone
            gives way to its skinning (`far_skin_share`): the skin's painted weights where
            `bone_weights` takes them, else its nearest bone.
        far_skin_blend: ... fully this much (m, > 0) farther.
    """

    k_nearest: int = 3
    # 2 cm rather than 1: the seams between neighbouring components crease less (a lower RMS
    # edge strain on the CMU walk) while the elbow and knee volumes at 120 degrees and the
    # twisted wrist hold; wider blends cost knee volume.
    blend_width: float = 0.02
    min_box: float = 0.01
    end_box_fraction: float = 1.0
    max_extrapolation: float = 8.0
    max_centre_offset: float = 0.03
    skip_joint_parts: bool = True
    joint_part_margin: int = 1
    min_semi_axis: float = 1e-4
    n_around: int = 16
    newton_iters: int = 30
    newton_tol: float = 1e-9
    max_dist: float = 1.0
    bone_weights: str = "auto"
    # 3 + 3 cm (john: 282 vertices in part or in full, max 368). On the CMU walk the groin and
    # the perineum, 3.5-8 cm from the adductors they were anchored to, sheared between the
    # thighs: john's sharp folds 0.57 -> 0.55 %, self-intersecting pairs 596 -> 589, max's
    # squat 1.00 -> 0.94 % and 522 -> 476. From 2 cm the fade reaches muscle-driven skin: a
    # thigh muscle point 7.6 mm out of john's walk and mary's folds up again.
    far_skin: float = 0.03
    far_skin_blend: float = 0.03

    def validate(self) -> AnchorParams:
        """Raise InputError naming the first bad field; return self."""
        if not (isinstance(self.k_nearest, int) and 1 <= self.k_nearest <= 8):
            raise InputError(
                f"anchor parameter k_nearest: expected an integer in 1..8, got {self.k_nearest}"
            )
        for name in (
            "blend_width",
            "min_box",
            "end_box_fraction",
            "max_extrapolation",
            "max_centre_offset",
            "newton_tol",
            "max_dist",
            "far_skin_blend",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(
                    f"anchor parameter {name}: expected a positive number, got {value}"
                )
        if not (self.far_skin >= 0):
            raise InputError(f"anchor parameter far_skin: expected >= 0 m, got {self.far_skin}")
        if not (np.isfinite(self.min_semi_axis) and self.min_semi_axis >= 0):
            raise InputError(
                f"anchor parameter min_semi_axis: expected >= 0 m, got {self.min_semi_axis}"
            )
        if not (isinstance(self.n_around, int) and 3 <= self.n_around <= 256):
            raise InputError(
                f"anchor parameter n_around: expected an integer in 3..256, got {self.n_around}"
            )
        if self.bone_weights not in BONE_WEIGHTS:
            raise InputError(
                f"anchor parameter bone_weights: expected one of {', '.join(BONE_WEIGHTS)}, "
                f"got {self.bone_weights!r}"
            )
        if not (isinstance(self.newton_iters, int) and 1 <= self.newton_iters <= 1000):
            raise InputError(
                "anchor parameter newton_iters: expected an integer in 1..1000, "
                f"got {self.newton_iters}"
            )
        return self


@dataclass(frozen=True, eq=False)
class Anchors:
    """Anchors of V skin vertices (K slots each) and the skin's E edge springs.

    Attributes:
        kinds: (V, K) int32 KIND_BONE (0) or KIND_MUSCLE (1); unused slots have weight 0.
        indices: (V, K) int32 segment index (bone) or muscle part m * (S + 1) + p (muscle).
        coords: (V, K, 3) float64 rest position in metres (bone) or (u, v, w) (muscle).
        weights: (V, K) float64, rows sum to 1, sorted by distance (by weight for the
            vertices that took the skin's weights, `AnchorParams.bone_weights`, or gave way to
            them, `AnchorParams.far_skin`).
        distances: (V, K) float64 vertex-to-component-surface distance at rest, m (0 unused,
            and 0 for the vertices that took or gave way to the skin's weights).
        spring_edges: (E, 2) int32 skin edges (i < j), each once.
        spring_rest_lengths: (E,) float64 rest lengths, m.
        adjacency_offsets: (V + 1,) int32 CSR offsets: vertex v's springs are
            adjacency[o[v]:o[v+1]] with rest lengths adjacency_rest_lengths[o[v]:o[v+1]].
        adjacency: (2E,) int32 neighbour vertex of each directed spring.
        adjacency_rest_lengths: (2E,) float64, m.
        part_mask: (M, S + 1) bool, the muscle parts vertices could be anchored to.
        n_slices: S.  min_box, end_box_fraction: the rectangle rules used (see module doc).
        fallbacks: closest muscle components that fell back to a rigid bone anchor.
    """

    kinds: np.ndarray
    indices: np.ndarray
    coords: np.ndarray
    weights: np.ndarray
    distances: np.ndarray
    spring_edges: np.ndarray
    spring_rest_lengths: np.ndarray
    adjacency_offsets: np.ndarray
    adjacency: np.ndarray
    adjacency_rest_lengths: np.ndarray
    part_mask: np.ndarray
    n_slices: int
    min_box: float
    end_box_fraction: float
    fallbacks: int = 0
    stats: dict = field(default_factory=dict, compare=False)

    @property
    def n_vertices(self) -> int:
        return int(self.kinds.shape[0])

    @property
    def k_nearest(self) -> int:
        return int(self.kinds.shape[1])

    def to_arrays(self) -> dict[str, np.ndarray]:
        """All fields but `stats` as arrays keyed "anchor_<field>" (scalars as 0-d arrays)."""
        return {
            ARRAY_PREFIX + f.name: np.asarray(getattr(self, f.name))
            for f in fields(self)
            if f.name != "stats"
        }

    @classmethod
    def from_arrays(cls, arrays) -> Anchors:
        """Inverse of `to_arrays` (any mapping with those keys, e.g. an opened .npz); extra keys
        are ignored. InputError naming the missing keys or a shape mismatch."""
        names = [f.name for f in fields(cls) if f.name != "stats"]
        missing = [ARRAY_PREFIX + n for n in names if ARRAY_PREFIX + n not in arrays]
        if missing:
            raise InputError(f"anchors: missing arrays {missing}")
        get = {n: np.asarray(arrays[ARRAY_PREFIX + n]) for n in names}
        scalars = {
            "n_slices": int(get.pop("n_slices")),
            "min_box": float(get.pop("min_box")),
            "end_box_fraction": float(get.pop("end_box_fraction")),
            "fallbacks": int(get.pop("fallbacks")),
        }
        out = cls(**get, **scalars)
        out.check()
        return out

    def check(self) -> None:
        """InputError if the arrays do not fit together."""
        v, k = self.kinds.shape
        expect = {
            "indices": (v, k),
            "coords": (v, k, 3),
            "weights": (v, k),
            "distances": (v, k),
            "adjacency_offsets": (v + 1,),
        }
        for name, shape in expect.items():
            if getattr(self, name).shape != shape:
                raise InputError(
                    f"anchors: {name} has shape {getattr(self, name).shape}, expected {shape}"
                )
        e = len(self.spring_edges)
        if self.spring_edges.shape != (e, 2) or self.spring_rest_lengths.shape != (e,):
            raise InputError("anchors: spring_edges / spring_rest_lengths shapes disagree")
        if self.adjacency.shape != (2 * e,) or self.adjacency_rest_lengths.shape != (2 * e,):
            raise InputError("anchors: adjacency arrays must hold both directions of every edge")
        if int(self.adjacency_offsets[-1]) != 2 * e:
            raise InputError("anchors: adjacency_offsets[-1] must equal 2 E")
        if self.part_mask.ndim != 2 or self.part_mask.shape[1] != self.n_slices + 1:
            raise InputError(
                f"anchors: part_mask has shape {self.part_mask.shape}, expected (M, S + 1)"
            )


# --- rectangles and the trilinear map --------------------------------------------------------


def box_scales(slice_axes: np.ndarray, min_box: float) -> np.ndarray:
    """(M, S, 2) factors >= 1 that stretch each ellipse axis vector to at least min_box (m);
    1 for zero axes."""
    length = np.linalg.norm(np.asarray(slice_axes, dtype=np.float64), axis=-1)
    with np.errstate(divide="ignore"):
        return np.where(length > 0.0, np.maximum(1.0, min_box / np.maximum(length, 1e-300)), 1.0)


def anchor_rectangles(
    slice_centres: np.ndarray,
    slice_axes: np.ndarray,
    origins: np.ndarray,
    insertions: np.ndarray,
    min_box: float,
    end_box_fraction: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The S + 2 rectangles of every muscle (module doc): centres, half-axes a and b, each
    (M, S + 2, 3) metres, from slice centres (M, S, 3), slice axes (M, S, 2, 3) and the
    origin / insertion sites (M, 3)."""
    c = np.asarray(slice_centres, dtype=np.float64)
    ax = np.asarray(slice_axes, dtype=np.float64)
    box = ax * box_scales(ax, min_box)[..., None]
    centres = np.concatenate([origins[:, None], c, insertions[:, None]], axis=1)
    ends_a = end_box_fraction * box[:, [0, -1], 0]
    ends_b = end_box_fraction * box[:, [0, -1], 1]
    a = np.concatenate([ends_a[:, :1], box[:, :, 0], ends_a[:, 1:]], axis=1)
    b = np.concatenate([ends_b[:, :1], box[:, :, 1], ends_b[:, 1:]], axis=1)
    return centres, a, b


def trilinear_eval(coords, c0, a0, b0, c1, a1, b1) -> np.ndarray:
    """x(u, v, w) = (1-w)(c0 + u a0 + v b0) + w (c1 + u a1 + v b1); all (N, 3)."""
    u, v, w = coords[:, 0:1], coords[:, 1:2], coords[:, 2:3]
    return (1.0 - w) * (c0 + u * a0 + v * b0) + w * (c1 + u * a1 + v * b1)


def solve_trilinear(
    points: np.ndarray, c0, a0, b0, c1, a1, b1, iters: int = 30, tol: float = 1e-9
) -> tuple[np.ndarray, np.ndarray]:
    """Parametric trilinear coordinates (u, v, w) of points (N, 3) in N hexahedra (rectangle
    arrays (N, 3) each, see `trilinear_eval`), by Newton iterations from the projection onto
    the centre line; extrapolates outside the box.

    Returns coords (N, 3) and ok (N,) bool: residual below tol (m) and the Jacobian's
    determinant of the same sign as at the box centre (the map is not folded there)."""
    x = np.asarray(points, dtype=np.float64)
    axis = c1 - c0
    w = np.einsum("ij,ij->i", x - c0, axis) / np.maximum(np.einsum("ij,ij->i", axis, axis), 1e-30)
    w = np.clip(w, -2.0, 3.0)
    coords = np.zeros((len(x), 3))
    coords[:, 2] = w

    def jacobian(cd):
        u, v, ww = cd[:, 0:1], cd[:, 1:2], cd[:, 2:3]
        ju = (1.0 - ww) * a0 + ww * a1
        jv = (1.0 - ww) * b0 + ww * b1
        jw = c1 - c0 + u * (a1 - a0) + v * (b1 - b0)
        return np.stack([ju, jv, jw], axis=2)

    for _ in range(iters):
        r = x - trilinear_eval(coords, c0, a0, b0, c1, a1, b1)
        jac = jacobian(coords)
        det = np.linalg.det(jac)
        good = np.abs(det) > 1e-30
        step = np.zeros_like(coords)
        if np.any(good):
            step[good] = np.linalg.solve(jac[good], r[good][:, :, None])[:, :, 0]
        # Damp huge steps (far extrapolation from a poor start) so Newton cannot jump branches.
        size = np.linalg.norm(step, axis=1, keepdims=True)
        coords = coords + step * np.minimum(1.0, 4.0 / np.maximum(size, 1e-300))
    resid = np.linalg.norm(x - trilinear_eval(coords, c0, a0, b0, c1, a1, b1), axis=1)
    centre = np.tile([0.0, 0.0, 0.5], (len(x), 1))
    same_side = np.linalg.det(jacobian(coords)) * np.linalg.det(jacobian(centre)) > 0.0
    return coords, (resid <= tol) & same_side & np.all(np.isfinite(coords), axis=1)


def evaluate_anchors(
    anchors: Anchors,
    rect_centres: np.ndarray,
    rect_axes0: np.ndarray,
    rect_axes1: np.ndarray,
    seg_rot: np.ndarray | None = None,
    seg_trans: np.ndarray | None = None,
) -> np.ndarray:
    """NumPy float64 reference of `sim.deform_kernels.anchor_skin`: anchored positions (V, 3)
    from rectangles (M, S + 2, 3) each and segment transforms (J, 3, 3), (J, 3) (identity when
    omitted)."""
    s = anchors.n_slices
    kinds, idx = anchors.kinds.ravel(), anchors.indices.ravel()
    coords = anchors.coords.reshape(-1, 3)
    w = anchors.weights.ravel()
    out = np.zeros_like(coords)
    bone = (kinds == KIND_BONE) & (w > 0)
    if seg_rot is None:
        out[bone] = coords[bone]
    else:
        j = idx[bone]
        out[bone] = np.einsum("nab,nb->na", seg_rot[j], coords[bone]) + seg_trans[j]
    mus = (kinds == KIND_MUSCLE) & (w > 0)
    m = idx[mus] // (s + 1)
    q = idx[mus] + m  # rectangle index m (S + 2) + p
    rc = rect_centres.reshape(-1, 3)
    ra = rect_axes0.reshape(-1, 3)
    rb = rect_axes1.reshape(-1, 3)
    out[mus] = trilinear_eval(coords[mus], rc[q], ra[q], rb[q], rc[q + 1], ra[q + 1], rb[q + 1])
    out = (out * w[:, None]).reshape(anchors.n_vertices, -1, 3).sum(axis=1)
    return out / anchors.weights.sum(axis=1, keepdims=True)


# --- springs ---------------------------------------------------------------------------------


def skin_springs(vertices: np.ndarray, faces: np.ndarray):
    """Edge springs of a triangle mesh: edges (E, 2) int32 (i < j, sorted), rest lengths (E,),
    CSR offsets (V + 1,) int32, neighbours (2E,) int32 and their rest lengths (2E,)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    pairs = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    pairs = np.sort(pairs, axis=1)
    edges = np.unique(pairs, axis=0)
    rest = np.linalg.norm(v[edges[:, 1]] - v[edges[:, 0]], axis=1)
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])
    lengths = np.concatenate([rest, rest])
    order = np.lexsort((dst, src))
    counts = np.bincount(src, minlength=len(v))
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    return (
        edges.astype(np.int32),
        rest,
        offsets,
        dst[order].astype(np.int32),
        lengths[order],
    )


# --- component surfaces -------------------------------------------------------------------------


def muscle_surfaces(
    slice_centres: np.ndarray,
    slice_axes: np.ndarray,
    origins: np.ndarray,
    insertions: np.ndarray,
    n_around: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surfaces of M muscles: vertices (M, S n + 2, 3), faces (2 S n, 3) (local indices, the
    same for every muscle) and each face's part (2 S n,) in 0..S. The faces are those of
    `scenes.muscle_mesh.loft_faces` grouped part by part (a stable sort), so each part's faces
    are contiguous in the query meshes."""
    m, s = np.shape(slice_centres)[:2]
    rings = slice_samples(slice_centres, slice_axes, n_around).reshape(m, s * n_around, 3)
    verts = np.concatenate([origins[:, None], rings, insertions[:, None]], axis=1)
    faces, parts = loft_faces(s, n_around)
    order = np.argsort(parts, kind="stable")
    return verts, faces[order], parts[order]


def path_joints(parents: np.ndarray, a: int, b: int) -> list[int]:
    """Joints (named by their child segment) crossed from segment a to segment b in the tree."""
    up_a, up_b = [int(a)], [int(b)]
    while parents[up_a[-1]] >= 0:
        up_a.append(int(parents[up_a[-1]]))
    while parents[up_b[-1]] >= 0:
        up_b.append(int(parents[up_b[-1]]))
    common = next(x for x in up_a if x in up_b)
    return up_a[: up_a.index(common)] + up_b[: up_b.index(common)][::-1]


def joint_parts(
    sites: np.ndarray,
    site_segments: np.ndarray,
    site_offsets: np.ndarray,
    slice_fractions: np.ndarray,
    parents: np.ndarray,
    heads: np.ndarray,
    margin: int = 0,
) -> np.ndarray:
    """(M, S + 1) bool: muscle parts that span a joint, and `margin` parts either side.

    For each site span whose two sites lie on different segments, every joint on the tree path
    between them is projected onto the span; its arc-length fraction along the site polyline
    falls into one part (part p covers slice fractions [f_{p-1}, f_p], f_{-1} = 0, f_S = 1),
    which is marked."""
    m_count, s_count = slice_fractions.shape
    out = np.zeros((m_count, s_count + 1), dtype=bool)
    for m in range(m_count):  # 416 muscles, rest time
        pts = sites[site_offsets[m] : site_offsets[m + 1]]
        segs = site_segments[site_offsets[m] : site_offsets[m + 1]]
        lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        total = lengths.sum()
        if total <= 0:
            continue
        cum = np.concatenate([[0.0], np.cumsum(lengths)])
        for i in np.flatnonzero(segs[:-1] != segs[1:]):
            d = pts[i + 1] - pts[i]
            dd = float(d @ d)
            if dd <= 1e-12:
                continue
            for j in path_joints(parents, int(segs[i]), int(segs[i + 1])):
                tau = np.clip(float((heads[j] - pts[i]) @ d) / dd, 0.0, 1.0)
                f = (cum[i] + tau * lengths[i]) / total
                k = int(np.searchsorted(slice_fractions[m], f))
                out[m, max(0, k - margin) : k + margin + 1] = True
    return out


def centre_offsets(
    slice_centres: np.ndarray, sites: np.ndarray, site_offsets: np.ndarray
) -> np.ndarray:
    """(M, S) distance (m) of every slice centre from its muscle's site polyline."""
    centres = np.asarray(slice_centres, dtype=np.float64)
    out = np.empty(centres.shape[:2])
    for m in range(len(centres)):  # 416 muscles, rest time
        pts = sites[site_offsets[m] : site_offsets[m + 1]]
        a, d = pts[:-1], np.diff(pts, axis=0)
        rel = centres[m][:, None, :] - a[None]
        t = np.clip(np.einsum("sni,ni->sn", rel, d) / np.maximum(np.sum(d * d, 1), 1e-24), 0, 1)
        out[m] = np.linalg.norm(rel - t[..., None] * d[None], axis=2).min(axis=1)
    return out


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _model_arrays(model):
    """Validated arrays of a FittedModel-like object."""
    v = np.asarray(model.skin_vertices, dtype=np.float64)
    f = np.asarray(model.skin_faces)
    centres = np.asarray(model.slice_centres, dtype=np.float64)
    axes = np.asarray(model.slice_axes, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise InputError(f"skin_vertices: expected (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= len(v):
        raise InputError("skin_faces: expected (F, 3) indices into skin_vertices")
    if centres.ndim != 3 or centres.shape[2] != 3 or axes.shape != centres.shape[:2] + (2, 3):
        raise InputError(
            f"slice_centres {centres.shape} / slice_axes {axes.shape}: expected (M, S, 3) and "
            "(M, S, 2, 3)"
        )
    offsets = np.asarray(model.site_offsets, dtype=np.int64)
    if offsets.shape != (len(centres) + 1,) or np.any(np.diff(offsets) < 2):
        raise InputError("site_offsets: expected (M + 1,) offsets, at least 2 sites per muscle")
    sites = np.asarray(model.sites, dtype=np.float64)
    return v, f, centres, axes, sites[offsets[:-1]], sites[offsets[1:] - 1]


def top_skin_weights(
    lbs_indices: np.ndarray, lbs_weights: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's k largest LBS weights (ties: the earlier slot; weights below
    MIN_SKIN_WEIGHT dropped), renormalised, padded with weight 0 on segment 0: (V, k) int32
    segments and (V, k) float64 weights."""
    idx = np.asarray(lbs_indices, dtype=np.int64)
    w = np.asarray(lbs_weights, dtype=np.float64)
    order = np.argsort(-w, axis=1, kind="stable")[:, :k]
    top_i = np.take_along_axis(idx, order, axis=1)
    top_w = np.take_along_axis(w, order, axis=1)
    if top_i.shape[1] < k:
        pad = ((0, 0), (0, k - top_i.shape[1]))
        top_i, top_w = np.pad(top_i, pad), np.pad(top_w, pad)
    top_w = np.where(top_w >= MIN_SKIN_WEIGHT, top_w, 0.0)
    top_i = np.where(top_w > 0.0, top_i, 0)
    total = top_w.sum(axis=1, keepdims=True)
    if np.any(total <= 0.0):
        raise InputError("anchoring: a skin vertex has no positive LBS weight")
    return top_i.astype(np.int32), top_w / total


def _usable_muscles(model, centres: np.ndarray, axes: np.ndarray, p: AnchorParams):
    """Which muscles and parts a vertex may be anchored to: eligible (M,) bool, skip (M, S+1)
    bool (parts spanning a joint, `joint_parts`) and off_line (M,) bool (a slice centre more
    than max_centre_offset from the muscle's site polyline)."""
    m_count, s_count = centres.shape[:2]
    semi = np.linalg.norm(axes, axis=-1)
    eligible = np.all(semi >= max(p.min_semi_axis, 1e-12), axis=(1, 2))
    if not np.any(eligible):
        raise InputError("anchoring: no muscle has slices thicker than min_semi_axis")
    skip = np.zeros((m_count, s_count + 1), dtype=bool)
    if p.skip_joint_parts:
        skip = joint_parts(
            np.asarray(model.sites, dtype=np.float64),
            np.asarray(model.site_segments),
            np.asarray(model.site_offsets),
            np.asarray(model.slice_fractions, dtype=np.float64),
            np.asarray(model.joint_parents),
            np.asarray(model.joint_heads, dtype=np.float64),
            p.joint_part_margin,
        )
    sites_all = np.asarray(model.sites, dtype=np.float64)
    offsets_all = np.asarray(model.site_offsets)
    off_line = centre_offsets(centres, sites_all, offsets_all).max(axis=1) > p.max_centre_offset
    eligible &= ~np.all(skip, axis=1) & ~off_line
    return eligible, skip, off_line


def _nearest_components(model, verts, surf_v, muscle_faces, p: AnchorParams, device: str):
    """The Warp queries: per skin vertex (V,) the k nearest components (the eligible muscles'
    surfaces `surf_v` (N, P, 3) with their allowed `muscle_faces`, then each segment's bones).

    Returns dist (V, k) metres, comp (V, k) component index (-1: none; >= N: bone segment
    segments[comp - N]), face (V, k) closest face in that component, segments (B,) the bone
    segments in component order, fallback_segment (V,) the nearest bone's segment, and the
    seconds spent up to the bone query and on the component query."""
    import warp as wp

    from fitting.anchoring_kernels import closest_on_mesh, nearest_meshes

    t_start = time.perf_counter()
    n_vert, k = len(verts), p.k_nearest
    bone_v = np.asarray(model.bone_vertices, dtype=np.float64)
    bone_f = np.asarray(model.bone_faces, dtype=np.int64)
    face_off = np.asarray(model.bone_face_offsets, dtype=np.int64)
    face_segment = np.repeat(np.asarray(model.bone_segments, np.int32), np.diff(face_off))
    segments = np.unique(face_segment)

    pts = wp.array(verts.astype(np.float32), dtype=wp.vec3, device=device)
    keep = []  # meshes must stay alive while their ids are in use

    def make_mesh(vertices, tri):
        mesh = wp.Mesh(
            points=wp.array(np.asarray(vertices, np.float32), dtype=wp.vec3, device=device),
            indices=wp.array(np.asarray(tri, np.int32).ravel(), dtype=wp.int32, device=device),
        )
        keep.append(mesh)
        return mesh

    def closest(mesh):
        dist = wp.empty(n_vert, dtype=float, device=device)
        face = wp.empty(n_vert, dtype=wp.int32, device=device)
        wp.launch(
            closest_on_mesh,
            dim=n_vert,
            inputs=[mesh.id, pts, float(p.max_dist)],
            outputs=[dist, face],
            device=device,
        )
        return dist.numpy().astype(np.float64), face.numpy()

    # Nearest bone of every vertex (also the fallback for failed muscle solves).
    bone_dist, bone_face = closest(make_mesh(bone_v, bone_f))
    if np.any(bone_face < 0):
        raise InputError(f"anchoring: skin vertices farther than {p.max_dist} m from every bone")
    fallback_segment = face_segment[bone_face]
    t_query = time.perf_counter()

    # Components: each eligible muscle (its own surface), then each segment's bones.
    all_tri = np.concatenate([f + surf_v.shape[1] * i for i, f in enumerate(muscle_faces)])
    mus_dist, _ = closest(make_mesh(surf_v.reshape(-1, 3), all_tri))
    d0 = np.minimum(mus_dist, bone_dist)
    meshes = [make_mesh(surf_v[i], f).id for i, f in enumerate(muscle_faces)]
    for seg in segments:
        sel = np.flatnonzero(face_segment == seg)
        used, local = np.unique(bone_f[sel], return_inverse=True)
        meshes.append(make_mesh(bone_v[used], local.reshape(-1, 3)).id)
    bound = d0 + (p.blend_width if k > 1 else 0.0) + 1e-4
    dist = wp.empty(n_vert * k, dtype=float, device=device)
    comp = wp.empty(n_vert * k, dtype=wp.int32, device=device)
    face = wp.empty(n_vert * k, dtype=wp.int32, device=device)
    wp.launch(
        nearest_meshes,
        dim=n_vert,
        inputs=[
            wp.array(np.array(meshes, dtype=np.uint64), dtype=wp.uint64, device=device),
            pts,
            wp.array(bound.astype(np.float32), dtype=float, device=device),
            k,
        ],
        outputs=[dist, comp, face],
        device=device,
    )
    dist = dist.numpy().astype(np.float64).reshape(n_vert, k)
    comp = comp.numpy().reshape(n_vert, k)
    face = face.numpy().reshape(n_vert, k)
    keep.clear()
    t_near = time.perf_counter()
    if np.any(comp[:, 0] < 0):
        raise InputError("anchoring: a skin vertex found no component (max_dist too small?)")
    seconds = {"bone_query": t_query - t_start, "components": t_near - t_query}
    return dist, comp, face, segments, fallback_segment, seconds


def _muscle_coordinates(geometry, candidates, p: AnchorParams, out):
    """Trilinear coordinates of every muscle candidate in its part's hexahedron, written into
    out = (kinds, indices, coords, weights) (V, k) in place. A failed primary becomes rigid on
    the nearest bone's segment; a failed secondary drops out (weight 0).

    geometry = (verts (V, 3), centres (M, S, 3), axes (M, S, 2, 3), origins (M, 3),
    insertions (M, 3)); candidates = (comp, face, is_mus (V, k), mus_ids (N,), the allowed
    faces' parts per eligible muscle, fallback_segment (V,)). Returns ok (C,) per candidate,
    si (C,) its slot and primary (C,) the failed primaries."""
    verts, centres, axes, origins, insertions = geometry
    comp, face, is_mus, mus_ids, muscle_face_parts, fallback_segment = candidates
    kinds, indices, coords, weights = out
    s_count = centres.shape[1]
    rc, ra, rb = anchor_rectangles(
        centres, axes, origins, insertions, p.min_box, p.end_box_fraction
    )
    vi, si = np.nonzero(is_mus)
    muscle = mus_ids[comp[vi, si]]
    part_offsets = np.concatenate([[0], np.cumsum([len(fp) for fp in muscle_face_parts])])
    all_parts = np.concatenate(muscle_face_parts).astype(np.int64)
    part = all_parts[part_offsets[comp[vi, si]] + face[vi, si]]
    uvw, ok = solve_trilinear(
        verts[vi],
        rc[muscle, part],
        ra[muscle, part],
        rb[muscle, part],
        rc[muscle, part + 1],
        ra[muscle, part + 1],
        rb[muscle, part + 1],
        p.newton_iters,
        p.newton_tol,
    )
    lim = p.max_extrapolation
    ok &= (np.abs(uvw[:, :2]).max(axis=1) <= lim) & (uvw[:, 2] >= -lim / 4)
    ok &= uvw[:, 2] <= 1.0 + lim / 4
    indices[vi, si] = muscle * (s_count + 1) + part
    coords[vi, si] = uvw
    # A failed primary becomes rigid on the nearest bone's segment; a failed secondary drops out.
    primary = ~ok & (si == 0)
    bad_v, bad_s = vi[~ok], si[~ok]
    kinds[bad_v, bad_s] = KIND_BONE
    indices[bad_v, bad_s] = fallback_segment[bad_v]
    coords[bad_v, bad_s] = verts[bad_v]
    weights[bad_v[bad_s > 0], bad_s[bad_s > 0]] = 0.0
    return ok, si, primary


def painted_bone_distances(model, verts: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance (V, k) from each vertex (V, 3) to the nearest bone vertex of each of its
    segments (V, k) (inf where a segment has no bones), metres."""
    from scipy.spatial import cKDTree

    bone_v = np.asarray(model.bone_vertices, dtype=np.float64)
    offsets = np.asarray(model.bone_vertex_offsets, dtype=np.int64)
    vertex_segment = np.repeat(np.asarray(model.bone_segments, np.int64), np.diff(offsets))
    out = np.full(segments.shape, np.inf)
    for seg in np.unique(segments):
        rows, cols = np.nonzero(segments == seg)
        points = bone_v[vertex_segment == seg]
        if len(points):
            out[rows, cols] = cKDTree(points).query(verts[rows])[0]
    return out


def far_painted_share(model, verts, s_idx, s_w, nearest_bone: np.ndarray) -> np.ndarray:
    """(V,) in [0, 1]: how far the skin's painted weights reach past the nearest bone. Where
    every segment they follow has its bones much farther away than the nearest bone
    (`PAINTED_FAR_RATIO` times it, plus `PAINTED_FAR_M`), the painted weights move the vertex
    through that bone: the inner wall of the mouth beside the neck vertebrae is painted to the
    head, the skin over the shoulder blades to the chest. Smoothstep over `PAINTED_FAR_BLEND_M`
    so that such a patch does not meet its neighbours in a seam."""
    reach = np.where(s_w > 0.0, painted_bone_distances(model, verts, s_idx), np.inf).min(axis=1)
    excess = reach - PAINTED_FAR_RATIO * nearest_bone - PAINTED_FAR_M
    return _smoothstep(excess / PAINTED_FAR_BLEND_M + 0.5)


def _blend_slots(idx_a, w_a, idx_b, w_b, share, k: int):
    """Per vertex, (1 - share) of the slots (idx_a, w_a) plus share of (idx_b, w_b) (each
    (k,)), merged by segment, the k largest kept and renormalised: (k,) int32, (k,) float64."""
    total: dict[int, float] = {}
    for i, w in zip(idx_a, w_a, strict=True):
        total[int(i)] = total.get(int(i), 0.0) + (1.0 - share) * float(w)
    for i, w in zip(idx_b, w_b, strict=True):
        total[int(i)] = total.get(int(i), 0.0) + share * float(w)
    top = sorted((w, -i) for i, w in total.items() if w > 0.0)[::-1][:k]
    idx = np.zeros(k, dtype=np.int32)
    weights = np.zeros(k)
    for slot, (w, neg_i) in enumerate(top):
        idx[slot], weights[slot] = -neg_i, w
    return idx, weights / weights.sum()


def _use_skin_weights(model, p: AnchorParams, verts: np.ndarray, out) -> np.ndarray:
    """Where `p.bone_weights` asks for the skin's own weights ("skin", or "auto" on painted
    weights), vertices anchored to bones only take their k largest LBS weights instead, written
    into out = (kinds, indices, coords, weights, distances) (V, k) in place; with "auto", where
    those weights follow only bones far beyond the nearest one (`far_painted_share`), the
    distance blend is kept in that share. Returns (V,) bool: the vertices that took skin weights."""
    kinds, indices, coords, weights, distances = out
    painted = getattr(model, "metadata", {}).get("lbs_weights") == "painted"
    skin_weighted = np.zeros(len(verts), dtype=bool)
    if p.bone_weights == "skin" or (p.bone_weights == "auto" and painted):
        skin_weighted = np.all((kinds == KIND_BONE) | (weights == 0.0), axis=1)
        s_idx, s_w = top_skin_weights(model.lbs_indices, model.lbs_weights, p.k_nearest)
        share = np.zeros(len(verts))
        if p.bone_weights == "auto":
            rows = np.flatnonzero(skin_weighted)
            share[rows] = far_painted_share(
                model, verts[rows], s_idx[rows], s_w[rows], distances[rows, 0]
            )
        for v in np.flatnonzero(share > 0.0):
            s_idx[v], s_w[v] = _blend_slots(
                s_idx[v], s_w[v], indices[v], weights[v], share[v], p.k_nearest
            )
        kinds[skin_weighted] = KIND_BONE
        indices[skin_weighted] = s_idx[skin_weighted]
        weights[skin_weighted] = s_w[skin_weighted]
        coords[skin_weighted] = verts[skin_weighted][:, None, :]
        distances[skin_weighted] = 0.0
    return skin_weighted


def dominant_segments(lbs_indices: np.ndarray, lbs_weights: np.ndarray) -> np.ndarray:
    """(V,) int64: each vertex's segment of largest LBS weight (lbs_indices, lbs_weights (V, w))."""
    idx, w = np.asarray(lbs_indices), np.asarray(lbs_weights)
    return idx[np.arange(len(idx)), np.argmax(w, axis=1)].astype(np.int64)


def far_skin_share(distances: np.ndarray, p: AnchorParams) -> np.ndarray:
    """(V,) in [0, 1]: how much of a vertex's anchoring gives way to its skinning, from the
    distance (V,) m to its nearest component: 0 up to `far_skin`, smoothstep to 1 at
    `far_skin` + `far_skin_blend`."""
    return _smoothstep((np.asarray(distances, dtype=np.float64) - p.far_skin) / p.far_skin_blend)


def _fade_far_skin(model, p: AnchorParams, verts, candidates, fallback_segment, out) -> np.ndarray:
    """Where a vertex of `candidates` (V,) bool painted mostly to a `FAR_SKIN_SEGMENTS` segment
    lies farther than `p.far_skin` from every component (`far_skin_share`), blend its anchors
    with its skinning: the skin's k largest LBS weights where `_use_skin_weights` would take
    them, else rigid on the nearest bone's segment `fallback_segment` (V,). Written into
    out = (kinds, indices, coords, weights, distances) (V, k) in place: a blended vertex's
    slots are its k largest merged anchors by weight, renormalised (bone anchors at the
    vertex's rest position, distance 0). Returns (V,) bool: the blended vertices."""
    kinds, indices, coords, weights, distances = out
    k = p.k_nearest
    names = list(model.skeleton.names)
    segments = [names.index(n) for n in FAR_SKIN_SEGMENTS if n in names]
    dominant = dominant_segments(model.lbs_indices, model.lbs_weights)
    candidates = candidates & np.isin(dominant, segments)
    share = np.where(candidates, far_skin_share(distances[:, 0], p), 0.0)
    rows = np.flatnonzero(share > 0.0)
    painted = getattr(model, "metadata", {}).get("lbs_weights") == "painted"
    if p.bone_weights == "skin" or (p.bone_weights == "auto" and painted):
        s_idx, s_w = top_skin_weights(model.lbs_indices, model.lbs_weights, k)
    else:
        s_idx, s_w = np.zeros((len(verts), k), np.int32), np.zeros((len(verts), k))
        s_idx[:, 0], s_w[:, 0] = fallback_segment, 1.0
    for v in rows:
        merged: dict[tuple[int, int], list] = {}
        for slot in range(k):
            if weights[v, slot] > 0.0:
                key = (int(kinds[v, slot]), int(indices[v, slot]))
                entry = merged.setdefault(key, [0.0, coords[v, slot].copy()])
                entry[0] += (1.0 - share[v]) * weights[v, slot]
            if s_w[v, slot] > 0.0:
                entry = merged.setdefault((KIND_BONE, int(s_idx[v, slot])), [0.0, verts[v]])
                entry[0] += share[v] * s_w[v, slot]
        top = sorted(merged.items(), key=lambda item: (-item[1][0], item[0]))[:k]
        total = sum(entry[0] for _, entry in top)
        kinds[v], indices[v], weights[v], distances[v] = KIND_BONE, 0, 0.0, 0.0
        coords[v] = verts[v]
        for slot, ((kind, index), (w, c)) in enumerate(top):
            kinds[v, slot], indices[v, slot], weights[v, slot] = kind, index, w / total
            coords[v, slot] = c
    return share > 0.0


def compute_anchors(model, params: AnchorParams | None = None, device: str = "cpu") -> Anchors:
    """Anchor every skin vertex of a `FittedModel` (module doc) and build its springs.

    Args:
        model: a `fitting.fitted_model.FittedModel` (skin, bones with segments, sites, slices).
        params: AnchorParams (defaults if None).
        device: Warp device of the mesh queries.

    The steps: the usable muscles and parts (`_usable_muscles`), their surfaces, the nearest
    components of every vertex (`_nearest_components`), blend weights from the distance gaps,
    the trilinear coordinates of the muscle candidates (a failed primary falls back to its
    nearest bone), the skin's own weights for vertices on bones only, then the springs.
    """
    p = (params or AnchorParams()).validate()
    t_start = time.perf_counter()
    verts, faces, centres, axes, origins, insertions = _model_arrays(model)
    n_vert, (m_count, s_count) = len(verts), centres.shape[:2]
    k = p.k_nearest
    eligible, skip, off_line = _usable_muscles(model, centres, axes, p)
    mus_ids = np.flatnonzero(eligible).astype(np.int32)
    surf_v, surf_f, surf_part = muscle_surfaces(
        centres[mus_ids], axes[mus_ids], origins[mus_ids], insertions[mus_ids], p.n_around
    )
    # Per muscle: the faces of the parts it may be anchored to, and their parts.
    muscle_faces = [surf_f[~skip[m][surf_part]] for m in mus_ids]
    muscle_face_parts = [surf_part[~skip[m][surf_part]] for m in mus_ids]
    t_query = time.perf_counter()
    dist, comp, face, segments, fallback_segment, seconds = _nearest_components(
        model, verts, surf_v, muscle_faces, p, device
    )
    t_near = time.perf_counter()

    # Weights from the distance gaps; slots with no candidate get weight 0.
    gap = (dist - dist[:, :1]) / p.blend_width
    weights = np.where(comp >= 0, _smoothstep(1.0 - gap), 0.0)
    weights[:, 0] = 1.0
    n_mus = len(mus_ids)
    is_mus = (comp >= 0) & (comp < n_mus)
    is_bone = comp >= n_mus
    kinds = np.where(is_mus, KIND_MUSCLE, KIND_BONE).astype(np.int32)
    indices = np.zeros((n_vert, k), dtype=np.int32)
    coords = np.zeros((n_vert, k, 3))
    indices[is_bone] = segments[comp[is_bone] - n_mus]
    coords[is_bone] = np.broadcast_to(verts[:, None], (n_vert, k, 3))[is_bone]

    # Trilinear coordinates of the muscle candidates; failed solves fall back or drop out.
    ok, si, primary = _muscle_coordinates(
        (verts, centres, axes, origins, insertions),
        (comp, face, is_mus, mus_ids, muscle_face_parts, fallback_segment),
        p,
        (kinds, indices, coords, weights),
    )
    weights = weights / weights.sum(axis=1, keepdims=True)
    distances = np.where(comp >= 0, dist, 0.0)
    out = (kinds, indices, coords, weights, distances)
    skin_weighted = _use_skin_weights(model, p, verts, out)
    far = _fade_far_skin(model, p, verts, ~skin_weighted, fallback_segment, out)

    edges, rest, offsets, nbrs, nbr_rest = skin_springs(verts, faces)
    t_end = time.perf_counter()
    used = weights > 0
    stats = {
        "vertices": n_vert,
        "k_nearest": k,
        "muscles_used": int(n_mus),
        "muscles_excluded": int(m_count - n_mus),
        "joint_parts_skipped": int(skip.sum()),
        "muscles_off_their_line": int(off_line.sum()),
        "primary_muscle_fraction": float(np.mean(kinds[:, 0] == KIND_MUSCLE)),
        "blended_vertex_fraction": float(np.mean(used.sum(axis=1) > 1)),
        "fallbacks": int(primary.sum()),
        "dropped_secondary": int((~ok & (si > 0)).sum()),
        "skin_weighted_vertices": int(skin_weighted.sum()),
        "far_skin_vertices": int(far.sum()),
        "mean_distance_m": float(dist[:, 0].mean()),
        "seconds": {
            "bone_query": round(t_query - t_start + seconds["bone_query"], 4),
            "components": round(seconds["components"], 4),
            "solve_and_springs": round(t_end - t_near, 4),
        },
    }
    return Anchors(
        kinds=kinds,
        indices=indices,
        coords=coords,
        weights=weights,
        distances=distances,
        spring_edges=edges,
        spring_rest_lengths=rest,
        adjacency_offsets=offsets,
        adjacency=nbrs,
        adjacency_rest_lengths=nbr_rest,
        part_mask=eligible[:, None] & ~skip,
        n_slices=int(s_count),
        min_box=float(p.min_box),
        end_box_fraction=float(p.end_box_fraction),
        fallbacks=int(primary.sum()),
        stats=stats,
    )
