"""Per-frame deformation of a fitted model: `SimParams`, `Deformer`, `DeformState`.

The three kinds of objects stay apart (DESIGN.md): the static `FittedModel` and its `Anchors`
(uploaded once when the `Deformer` is made), the parameters (`SimParams`) and the per-frame
state (`DeformState`, plus the previous skin positions the Deformer keeps for inertia).

Input of a frame: every segment's rigid motion from its rest pose, p_world = R_j p_rest + t_j
(rotations (J, 3, 3), translations (J, 3), metres). A frame runs the kernels of
`sim.deform_kernels` in order:

1. action lines: sites move with their segments, with virtual wrap sites where a line crosses
   a joint (`wrap_sites`); slice frames by parallel transport, with a share of the insertion's
   twist spread along the line;
2. bulging: slice areas scaled by a belly profile so that each muscle keeps its rest volume
   (times `bulge_gain`);
3. anchoring: every skin vertex from its hexahedra and segments (`fitting.anchoring`); the
   segments in `TWIST_CHILDREN` spread their child's twist along their length, as the forearm
   turns with the hand;
4. `iterations` Jacobi relaxations of the edge and anchor springs (plus inertia if asked), each
   over the vertices it can move (`sim.relax_active`);
5. volume restoration around the limb joints (`joint_regions`, `VOLUME_JOINTS`), beyond the
   paper: rigid pieces hinged at a joint centre lose volume inside the bend, so each joint
   region's deficit is given back as a smooth offset along the skin normals.

Measured on `john` at 120 degrees of flexion (material volume within 10 cm of the joint, as in
tests/test_deformer.py; usd-core LBS 0.84 elbow, 0.79 knee): anchoring to joint-spanning muscle
parts as well gives 0.80 / 0.79; skipping them (`fitting.anchoring`) 0.86 / 0.93; with the
volume restoration 0.94 / 1.02 with the first defaults; with the current ones (2 cm anchor blend,
painted skin weights on bone-only vertices, edge_stiffness 1) 0.94 / 0.98. A 90 degree wrist
twist keeps 0.71 of the wrist cross-section without the twist spreading, 0.99 with it (now
1.00; LBS 0.52). The wrap sites change these
figures by less than 1 % (those parts are skipped); they keep the muscles themselves from
cutting through bent joints (the long triceps lengthens 9.4 % instead of 7.5 % here).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from fitting.resample import BELLY_PROFILES as _PROFILES
from scenes.errors import InputError
from scenes.skeleton import MIN_BONE_LENGTH

#: The slice area profiles of a muscle belly (`fitting.resample.BELLY_PROFILES`).
BELLY_PROFILES = tuple(_PROFILES)

#: The joints whose skin region the volume restoration keeps (by the child segment's name: the
#: shoulders, elbows, wrists, hips, knees and ankles). Only the limb hinges: restoring the spine
#: and neck regions too inflated the face and the trunk by normal offsets where no volume was
#: lost (CMU walk and run, frames 1-120: RMS edge strain 0.167 / 0.174 with every joint, 0.147
#: / 0.157 with these; whole-body max |V/V0 - 1| 0.047 / 0.042 and 0.043 / 0.035; the knee and
#: elbow region ratios unchanged).
VOLUME_JOINTS = tuple(
    f"{side}{seg}"
    for side in ("Left", "Right")
    for seg in ("Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot")
)
#: Weight of the neighbours' mean in each offset smoothing step (`SimParams.offset_smoothing`).
OFFSET_SMOOTHING_RATE = 0.5
#: Moves per frame of each muscle surface point's nearest skin vertex (`press_tracked`).
TRACK_STEPS = 8
#: A muscle surface point whose tracked skin vertex is this much (m) further than at rest asks the
#: skin's BVH for its closest point instead (`press_tracked`).
TRACK_SLACK = 0.005
#: Skin tangent planes each muscle surface point is kept under (`press_planes`).
PRESS_PLANES = 4
#: Bone tangent planes each skin vertex is kept outside of (`bone_planes`), the distance (m)
#: within which they are looked for at rest.
BONE_PLANES = 4
BONE_REACH = 0.03
#: The bones the skin is held off (names containing one of these): the kneecaps, which slide
#: under the skin of the knee while the skin follows the thigh and the shin. Holding the skin
#: off every bone pushed it out in many small places (walk: sharp-fold edge share 0.47 % ->
#: 0.84 %) for bones that the anchoring already keeps inside.
CLEARANCE_BONES = ("patella",)
#: Newton steps of the volume-keeping bulge factor (`sim.deform_kernels.bulge_factors`).
BULGE_NEWTON_STEPS = 4

#: Segment -> the child whose twist about the segment's axis it spreads along its length (the
#: forearm turns with the hand as the radius does in pronation; knee, hip and shoulder likewise).
TWIST_CHILDREN: dict[str, str] = {
    f"{side}{seg}": f"{side}{child}"
    for side in ("Left", "Right")
    for seg, child in (("Arm", "ForeArm"), ("ForeArm", "Hand"), ("UpLeg", "Leg"), ("Leg", "Foot"))
}


@dataclass(frozen=True)
class SimParams:
    """What a researcher may vary per frame (SI units; stiffnesses are relative weights).

    Attributes:
        edge_stiffness: weight of each skin edge spring in the Jacobi update (>= 0).
        anchor_stiffness: weight of the anchor spring pulling a vertex to its anchored point
            (> 0).
        iterations: Jacobi relaxation iterations per frame (>= 0; 0: the anchored skin).
        bulge_gain: share of the volume-keeping area change applied to the slices (0: slices
            keep their rest areas, 1: each muscle's lofted volume stays its rest volume).
        damping: fraction of the previous frame's velocity lost per frame, in [0, 1].
        inertia: weight of the inertial prediction previous + (1 - damping) (previous - before)
            (>= 0; 0: no secondary motion, the result depends on this frame only).
        twist_share: share in [0, 1] of the insertion segment's twist spread along each action
            line (0: pure parallel transport from the origin).
        bone_twist_share: share in [0, 1] of a `TWIST_CHILDREN` child's twist (about the
            segment's rest axis) that its parent segment's points take, growing linearly from
            the segment's head (0) to its tail (1); 0: bone anchors and sites purely rigid.
        belly_profile: how the area change is distributed along a muscle ("sine" or
            "uniform").
        curve_samples: samples per site span of the action-line spline (>= 1).
        wrap_distance: a joint whose centre lies within this distance (m) of an action-line
            span crossing it gets a virtual wrap site (`wrap_sites`); 0: none.
        volume_restore: share in [0, 1] of each joint region's skin volume deficit given back
            by a smooth normal offset after the relaxation (`joint_regions`); 0: off.
        volume_radius: radius (m) of the joint regions.
        min_area_scale: smallest slice area scale a stretched muscle may reach, in (0, 1].
        offset_smoothing: Jacobi steps (>= 0) of Laplacian smoothing of the anchored skin's
            offsets from the skin's own linear blend skinning before the relaxation: the
            anatomy's bulges and joint shapes are smooth, the crinkles where neighbouring
            vertices follow different muscle parts are not (0: the anchored skin as it is).
        bone_clearance: least distance (m, >= 0) the skin keeps from the bones under it, at most
            what it had at rest (`sim.press_kernels.bone_clearance`); the kneecaps, the shins
            and the elbows stay under the skin. Negative: off.
        press_muscles: keep the muscles under the skin (`sim.press_kernels`): each muscle
            surface point stays at least its clearance below the tangent planes of the skin
            vertices above it at rest and of the skin vertex nearest to it now (tracked from
            frame to frame, with the skin's BVH where the skin has slid away).
        muscle_clearance: that clearance (m, >= 0): a point's depth below the skin at rest,
            at most this much (a point outside the skin at rest gets this much).
    """

    # 1 rather than 0.3: on the CMU walk (frames 1-60) the RMS edge strain falls from 0.147
    # to 0.120 (usd-core LBS: 0.124) while the skin stays within 2.5 mm RMS of its anchors
    # and the elbow / knee / wrist figures hold (0.94 / 0.98 / 1.00).
    edge_stiffness: float = 1.0
    anchor_stiffness: float = 1.0
    iterations: int = 10
    bulge_gain: float = 1.0
    damping: float = 0.1
    inertia: float = 0.0
    twist_share: float = 1.0
    bone_twist_share: float = 1.0
    belly_profile: str = "sine"
    curve_samples: int = 4
    wrap_distance: float = 0.1
    volume_restore: float = 1.0
    volume_radius: float = 0.13
    min_area_scale: float = 0.1
    offset_smoothing: int = 4
    bone_clearance: float = 0.005
    press_muscles: bool = True
    muscle_clearance: float = 0.003

    def validate(self) -> SimParams:
        """Raise InputError naming the first bad field; return self."""

        def number(name: str, lo: float, lo_open: bool, hi: float | None = None) -> None:
            value = getattr(self, name)
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            ok = ok and np.isfinite(value) and (value > lo if lo_open else value >= lo)
            ok = ok and (hi is None or value <= hi)
            if not ok:
                rng = f"{'>' if lo_open else '>='} {lo}" + (f" and <= {hi}" if hi else "")
                raise InputError(f"sim parameter {name}: expected a number {rng}, got {value!r}")

        number("edge_stiffness", 0.0, False)
        number("anchor_stiffness", 0.0, True)
        if not (isinstance(self.iterations, int) and 0 <= self.iterations <= 10000):
            raise InputError(
                "sim parameter iterations: expected an integer in 0..10000, "
                f"got {self.iterations!r}"
            )
        number("bulge_gain", 0.0, False)
        number("damping", 0.0, False, 1.0)
        number("inertia", 0.0, False)
        number("twist_share", 0.0, False, 1.0)
        number("bone_twist_share", 0.0, False, 1.0)
        if self.belly_profile not in BELLY_PROFILES:
            raise InputError(
                f"sim parameter belly_profile: expected one of {', '.join(BELLY_PROFILES)}, "
                f"got {self.belly_profile!r}"
            )
        if not (isinstance(self.curve_samples, int) and 1 <= self.curve_samples <= 64):
            raise InputError(
                "sim parameter curve_samples: expected an integer in 1..64, "
                f"got {self.curve_samples!r}"
            )
        number("wrap_distance", 0.0, False)
        number("volume_restore", 0.0, False, 1.0)
        number("volume_radius", 0.0, True)
        number("min_area_scale", 0.0, True, 1.0)
        if not (isinstance(self.offset_smoothing, int) and 0 <= self.offset_smoothing <= 1000):
            raise InputError(
                "sim parameter offset_smoothing: expected an integer in 0..1000, "
                f"got {self.offset_smoothing!r}"
            )
        if not isinstance(self.press_muscles, bool):
            raise InputError(
                f"sim parameter press_muscles: expected true or false, got {self.press_muscles!r}"
            )
        number("muscle_clearance", 0.0, False)
        if not (
            isinstance(self.bone_clearance, int | float)
            and not isinstance(self.bone_clearance, bool)
            and np.isfinite(self.bone_clearance)
        ):
            raise InputError(
                f"sim parameter bone_clearance: expected a number, got {self.bone_clearance!r}"
            )
        return self


@dataclass(frozen=True, eq=False)
class DeformState:
    """One deformed frame (float32 arrays, metres; copies, not views of device memory).

    Attributes:
        skin_points: (V, 3) deformed skin.
        anchored_points: (V, 3) the anchored skin before relaxation.
        slice_centres: (M, S, 3); slice_axes: (M, S, 2, 3) ellipse axis vectors (bulged).
        area_scales: (M, S) slice area / rest area.
        sites: (P, 3) moved action-line sites (the model's, without the virtual wrap sites).
        muscle_points: (M (S n + 2), 3) every muscle's surface in the stage layout
            (`exports.usd_static.muscle_points_from_slices`: origin, S rings of n points,
            insertion), pressed under the skin when `SimParams.press_muscles` is on.
        muscle_lengths: (M,) sampled action-line lengths.
        segment_rotations: (J, 3, 3), segment_translations: (J, 3) the input motion (float64).
    """

    skin_points: np.ndarray
    anchored_points: np.ndarray
    slice_centres: np.ndarray
    slice_axes: np.ndarray
    area_scales: np.ndarray
    sites: np.ndarray
    muscle_points: np.ndarray
    muscle_lengths: np.ndarray
    segment_rotations: np.ndarray
    segment_translations: np.ndarray

    def bone_transforms(self, bone_segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per bone b (segment bone_segments[b]): rotation (B, 3, 3) and translation (B, 3)
        taking its rest vertices to this frame."""
        seg = np.asarray(bone_segments, dtype=np.intp)
        return self.segment_rotations[seg], self.segment_translations[seg]


def forward_kinematics(
    parents: np.ndarray,
    heads: np.ndarray,
    rotations: np.ndarray,
    root_translation: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Segment motions (R (J, 3, 3), t (J, 3)) of a pose given by joint rotations.

    Args:
        parents: (J,) parent indices (parents first, -1 for the root).
        heads: (J, 3) rest joint centres, metres.
        rotations: (J, 3, 3) each joint's rotation about its own head, in rest world axes,
            relative to its parent (identity: the rest pose).
        root_translation: (3,) added to the root's motion (metres), default 0.

    Returns:
        R, t such that a rest point p of segment j moves to R[j] p + t[j].
    """
    parents = np.asarray(parents)
    heads = np.asarray(heads, dtype=np.float64)
    rot = np.asarray(rotations, dtype=np.float64)
    out_r = np.empty_like(rot)
    out_t = np.empty_like(heads)
    shift = np.zeros(3) if root_translation is None else np.asarray(root_translation, float)
    for j, p in enumerate(parents):  # J = 31 joints
        if p < 0:
            out_r[j] = rot[j]
            head = heads[j] + shift
        else:
            out_r[j] = out_r[p] @ rot[j]
            head = out_r[p] @ heads[j] + out_t[p]
        out_t[j] = head - out_r[j] @ heads[j]
    return out_r, out_t


def wrap_sites(
    sites: np.ndarray,
    site_segments: np.ndarray,
    site_offsets: np.ndarray,
    parents: np.ndarray,
    heads: np.ndarray,
    max_distance: float,
) -> tuple[np.ndarray, ...]:
    """Action lines with a virtual wrap site wherever a site span crosses a joint.

    The generic model's wrapping surfaces are not part of the fitted action lines, so a muscle
    crossing a joint would cut through it when the joint bends (a quadriceps line through the
    flexed knee drags the front of the thigh inwards). For every span between two sites on
    different segments and every joint on the tree path between them whose centre h lies within
    `max_distance` (m) of the span, with its projection strictly inside the span, a wrap site
    is inserted at the point of the span nearest to h. Each frame it is the point of the chord
    between the span's two (moved) sites nearest to the moved joint centre, pushed out to its
    rest distance r from the centre when the chord comes closer (`action_lines`): an extensor
    wraps over the joint like a tendon over a pulley, a flexor bowstrings freely. Continuous,
    and exactly the straight span at rest.

    Returns sites (P', 3), segments (P',) (the joint's segment for a wrap site), offsets (M + 1,),
    wrap_from / wrap_to (P',) int32 rows of the span's sites (-1 for ordinary sites),
    wrap_radius (P',) float64 (0 for ordinary sites), and each original site's row (P,).
    """
    from fitting.anchoring import path_joints

    new_sites, new_segs, wrap_from, wrap_to, radius = [], [], [], [], []
    new_off, rows = [0], []
    for m in range(len(site_offsets) - 1):  # 416 muscles, at rest only
        pts = sites[site_offsets[m] : site_offsets[m + 1]]
        segs = site_segments[site_offsets[m] : site_offsets[m + 1]]
        for i in range(len(pts)):
            start = len(new_sites)
            rows.append(start)
            new_sites.append(pts[i])
            new_segs.append(int(segs[i]))
            wrap_from.append(-1)
            wrap_to.append(-1)
            radius.append(0.0)
            if i + 1 == len(pts) or segs[i] == segs[i + 1] or max_distance <= 0.0:
                continue
            d = pts[i + 1] - pts[i]
            dd = float(d @ d)
            if dd <= 1e-12:
                continue
            found: list[tuple[float, int, float]] = []
            for j in path_joints(parents, int(segs[i]), int(segs[i + 1])):
                tau = float((heads[j] - pts[i]) @ d) / dd
                r = float(np.linalg.norm(pts[i] + tau * d - heads[j]))
                repeated = any(
                    np.linalg.norm(heads[j] - heads[k]) < MIN_BONE_LENGTH for _, k, _ in found
                )
                if 0.05 < tau < 0.95 and r <= max_distance and not repeated:
                    found.append((tau, j, r))
            end = start + 1 + len(found)  # row the span's second site will get
            for tau, j, r in sorted(found):
                new_sites.append(pts[i] + tau * d)
                new_segs.append(j)
                wrap_from.append(start)
                wrap_to.append(end)
                radius.append(r)
        new_off.append(len(new_sites))
    return (
        np.array(new_sites, dtype=np.float64).reshape(-1, 3),
        np.array(new_segs, dtype=np.int32),
        np.array(new_off, dtype=np.int64),
        np.array(wrap_from, dtype=np.int32),
        np.array(wrap_to, dtype=np.int32),
        np.array(radius, dtype=np.float64),
        np.array(rows, dtype=np.intp),
    )


def csr(rows: np.ndarray, cols: np.ndarray, values: np.ndarray, n_rows: int):
    """CSR of (row, col, value) triples sorted by row then col: offsets (n_rows + 1,) int32,
    cols int32, values float32."""
    order = np.lexsort((cols, rows))
    offsets = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n_rows))])
    return (
        offsets.astype(np.int32),
        cols[order].astype(np.int32),
        values[order].astype(np.float32),
    )


def joint_regions(
    vertices: np.ndarray,
    faces: np.ndarray,
    heads: np.ndarray,
    radius: float,
    joints: np.ndarray | None = None,
):
    """The skin around each joint, for the volume restoration.

    Vertex weight w_vj = (1 - (d / radius)^2)^2 for rest distance d < radius to joint j's centre
    (only joints with `joints[j]` true, (J,) bool, all if None; joints whose centre repeats an
    earlier joint's within 1 cm are left out); a face's weight is the mean of its vertices'.
    Returns (region CSR over faces: offsets (J+1,), faces, weights), (vertex CSR over regions:
    offsets (V+1,), joints, weights), (vertex-face CSR: offsets (V+1,), faces) and the rest
    denominators sum_v w_vj^2 A_v (J,) (A_v a third of the area of the faces around v)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    j_count, v_count = len(heads), len(v)
    keep = np.ones(j_count, dtype=bool) if joints is None else np.asarray(joints, bool).copy()
    for j in range(j_count):
        earlier = np.flatnonzero(keep[:j])
        if keep[j] and len(earlier):
            keep[j] = np.min(np.linalg.norm(heads[earlier] - heads[j], axis=1)) >= 0.01
    dist = np.linalg.norm(v[:, None, :] - heads[None, :, :], axis=2)  # (V, J), J = 31
    w = np.where((dist < radius) & keep[None], (1.0 - (dist / radius) ** 2) ** 2, 0.0)
    vi, ji = np.nonzero(w)
    vertex_regions = csr(vi, ji, w[vi, ji], v_count)
    fw = w[f].mean(axis=1)  # (F, J)
    fi, fj = np.nonzero(fw)
    region_faces = csr(fj, fi, fw[fi, fj], j_count)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    v_area = np.bincount(f.ravel(), np.repeat(area / 3.0, 3), minlength=v_count)
    denom = (w**2 * v_area[:, None]).sum(axis=0)
    rows = f.ravel()
    cols = np.repeat(np.arange(len(f)), 3)
    vf_off, vf_faces, _ = csr(rows, cols, np.zeros(len(rows)), v_count)
    return region_faces, vertex_regions, (vf_off, vf_faces), denom


def area_weighted_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 3) unit vertex normals of a mesh (points (N, 3), faces (F, 3)): the normalised sum
    of the area vectors of each vertex's triangles (0 where they cancel)."""
    area = np.cross(
        points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]]
    )
    normals = np.zeros_like(points)
    for corner in range(3):
        np.add.at(normals, faces[:, corner], area)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)


def first_slots(
    eligible: np.ndarray, candidates: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first k eligible candidates of each row: eligible (R, C) bool, candidates (R, C)
    int, nearest first. Returns slots (R, k) int32 (-1: unused), the kept mask (R, C) and each
    kept candidate's slot (R, C) (meaningful where kept)."""
    rank = np.cumsum(eligible, axis=1)
    keep = eligible & (rank <= k)
    slots = np.full((len(candidates), k), -1, dtype=np.int32)
    rows, cols = np.nonzero(keep)
    slots[rows, rank[rows, cols] - 1] = candidates[rows, cols]
    return slots, keep, rank - 1


def vertex_neighbours(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's neighbours along the edges of triangles `faces` (F, 3), as CSR: offsets
    (V + 1,) int32 and neighbours int32, each row sorted."""
    f = np.asarray(faces, dtype=np.int64)
    pairs = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    pairs = np.unique(np.concatenate([pairs, pairs[:, ::-1]]), axis=0)
    offsets = np.concatenate([[0], np.cumsum(np.bincount(pairs[:, 0], minlength=n_vertices))])
    return offsets.astype(np.int32), pairs[:, 1].astype(np.int32)


def press_planes(
    points: np.ndarray,
    skin_vertices: np.ndarray,
    skin_faces: np.ndarray,
    k: int,
    clearance: float,
    candidates: int = 16,
) -> tuple[np.ndarray, np.ndarray]:
    """The skin planes that keep each muscle surface point under the skin (`sim.press_kernels`).

    Of the `candidates` skin vertices nearest to point x (P, 3) at rest, the k nearest whose
    tangent plane has x below it ((x - v) . n_v < 0, n_v the area-weighted vertex normal); a
    point above all of them (outside the skin at rest) gets its nearest vertex alone. Its
    clearance is its least depth below those planes, at most `clearance` (m), and `clearance`
    for a point outside at rest.

    Returns: vertices (P, k) int32 (-1: unused slot), clearance (P,) float64 metres.
    """
    from scipy.spatial import cKDTree

    x = np.asarray(points, dtype=np.float64)
    v = np.asarray(skin_vertices, dtype=np.float64)
    f = np.asarray(skin_faces, dtype=np.int64)
    normals = area_weighted_normals(v, f)
    near = cKDTree(v).query(x, k=min(candidates, len(v)))[1].reshape(len(x), -1)
    depth = -np.einsum("pcj,pcj->pc", x[:, None] - v[near], normals[near])  # (P, C)
    below = depth > 0.0
    out, keep, _ = first_slots(below, near, k)
    outside = ~below.any(axis=1)
    out[outside, 0] = near[outside, 0]
    least = np.where(keep, depth, np.inf).min(axis=1)
    limit = np.where(outside, clearance, np.minimum(least, clearance))
    return out, limit


def bone_planes(
    skin_vertices: np.ndarray,
    bone_vertices: np.ndarray,
    bone_faces: np.ndarray,
    k: int,
    reach: float,
    clearance: float,
    candidates: int = 16,
    allowed: np.ndarray | None = None,
    bone_point_segments: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bone surface planes that keep each skin vertex outside its bones (`sim.press_kernels
    .bone_clearance`).

    Of the `candidates` bone vertices nearest to a skin vertex within `reach` (m) at rest, the
    k nearest whose tangent plane has the skin vertex above it ((v - b) . n_b > 0, n_b the
    area-weighted vertex normal of the bone mesh), and, with `allowed` (V, J) bool and
    `bone_point_segments` (N,), whose segment moves the skin vertex (a neck vertebra does not
    push the skin of the head). Each slot's clearance is that height, at most `clearance` (m).

    Returns: bone vertex normals (N, 3), slots (V, k) int32 (-1: unused), clearance (V, k).
    """
    from scipy.spatial import cKDTree

    v = np.asarray(skin_vertices, dtype=np.float64)
    b = np.asarray(bone_vertices, dtype=np.float64)
    f = np.asarray(bone_faces, dtype=np.int64)
    normals = area_weighted_normals(b, f)
    dist, near = cKDTree(b).query(v, k=candidates, distance_upper_bound=reach)
    found = np.isfinite(dist)
    near = np.where(found, near, 0)
    height = np.einsum("vcj,vcj->vc", v[:, None] - b[near], normals[near])
    above = found & (height > 0.0)
    if allowed is not None:
        above &= allowed[np.arange(len(v))[:, None], np.asarray(bone_point_segments)[near]]
    slots, keep, slot = first_slots(above, near, k)
    limit = np.zeros((len(v), k))
    rows, cols = np.nonzero(keep)
    limit[rows, slot[rows, cols]] = np.minimum(height[rows, cols], clearance)
    return normals, slots, limit


def _default_reference(t: np.ndarray) -> np.ndarray:
    """(M, 3) unit vectors normal to unit tangents t (M, 3): the least aligned world axis made
    orthogonal."""
    ref = np.zeros_like(t)
    ref[np.arange(len(t)), np.argmin(np.abs(t), axis=1)] = 1.0
    ref -= np.einsum("ij,ij->i", ref, t)[:, None] * t
    return ref / np.linalg.norm(ref, axis=1, keepdims=True)


class Deformer:
    """Deforms muscles and skin of one fitted model, frame after frame.

    Args:
        model: a `fitting.fitted_model.FittedModel`.
        params: SimParams (validated; defaults if None).
        device: Warp device ("cpu" by default).
        anchors: `fitting.anchoring.Anchors` of the model; by default `model.anchors` when the
            model carries them, else computed here (`compute_anchors` with its defaults).
        skip_rigid: relax only the vertices each Jacobi iteration can move
            (`sim.relax_active`); the others keep their anchored points, as the full iteration
            would up to float rounding. Off, or with inertia, every vertex is relaxed.
        n_around: points per muscle ring of `DeformState.muscle_points` (the stage's).

    The static arrays are uploaded once. `step` keeps the last two skin results for the
    inertia term; `reset` forgets them.
    """

    def __init__(
        self,
        model,
        params: SimParams | None = None,
        device: str = "cpu",
        anchors=None,
        skip_rigid: bool = True,
        n_around: int = 12,
    ):
        import warp as wp

        from fitting.anchoring import box_scales, compute_anchors
        from sim.relax_active import active_sets, rigid_labels, seed_distances, skinning_labels

        self.params = (params or SimParams()).validate()
        self.device = device
        t0 = time.perf_counter()
        if anchors is None:
            anchors = getattr(model, "anchors", None)
        if anchors is None:
            anchors = compute_anchors(model, device=device)
        self.anchors = anchors
        t_anchor = time.perf_counter()

        centres = np.asarray(model.slice_centres, dtype=np.float64)
        axes = np.asarray(model.slice_axes, dtype=np.float64)
        fractions = np.asarray(model.slice_fractions, dtype=np.float64)
        self.n_muscles, self.n_slices = centres.shape[:2]
        m_count, s_count = self.n_muscles, self.n_slices
        sites = np.asarray(model.sites, dtype=np.float64)
        offsets = np.asarray(model.site_offsets, dtype=np.int64)
        self.n_vertices = len(model.skin_vertices)
        self.n_joints = len(model.joint_names)
        if anchors.n_vertices != self.n_vertices or anchors.n_slices != s_count:
            raise InputError(
                f"anchors: made for {anchors.n_vertices} vertices and {anchors.n_slices} slices, "
                f"the model has {self.n_vertices} and {s_count}"
            )
        if np.any(np.diff(offsets) < 2) or offsets[-1] != len(sites):
            raise InputError("site_offsets: expected at least 2 sites per muscle")
        if np.any(np.diff(fractions, axis=1) <= 0) or fractions.min() <= 0 or fractions.max() >= 1:
            raise InputError("slice_fractions: expected increasing fractions inside (0, 1)")

        def arr(values, dtype):
            return wp.array(np.ascontiguousarray(values), dtype=dtype, device=device)

        f32 = np.float32
        j_count = self.n_joints
        heads = np.asarray(model.joint_heads, dtype=np.float64)
        parents = np.asarray(model.joint_parents, dtype=np.int32)
        ext_sites, ext_segs, ext_off, w_from, w_to, w_radius, self._site_rows = wrap_sites(
            sites,
            np.asarray(model.site_segments, np.int32),
            offsets,
            parents,
            heads,
            self.params.wrap_distance,
        )
        self._wrap_from = arr(w_from, wp.int32)
        self._wrap_to = arr(w_to, wp.int32)
        self._wrap_radius = arr(w_radius.astype(f32), float)
        self.n_wrap_sites = len(ext_sites) - len(sites)
        self._rest_sites = arr(ext_sites.astype(f32), wp.vec3)
        self._site_segments = arr(ext_segs, wp.int32)
        self._site_offsets = arr(ext_off.astype(np.int32), wp.int32)
        self._fractions = arr(fractions.ravel().astype(f32), float)
        chord = ext_sites[ext_off[:-1] + 1] - ext_sites[ext_off[:-1]]
        norm = np.linalg.norm(chord, axis=1, keepdims=True)
        t_start = np.where(norm > 1e-9, chord / np.maximum(norm, 1e-300), [0.0, 0.0, 1.0])
        self._start_t = arr(t_start.astype(f32), wp.vec3)
        self._start_u = arr(_default_reference(t_start).astype(f32), wp.vec3)

        self._rot = wp.zeros(j_count, dtype=wp.mat33, device=device)
        self._trans = wp.zeros(j_count, dtype=wp.vec3, device=device)
        self._twist = wp.zeros(j_count, dtype=float, device=device)
        self._motion_host = None
        if wp.get_device(device).is_cpu:
            self._motion_host = (self._rot.numpy(), self._trans.numpy(), self._twist.numpy())
        bone = np.asarray(model.joint_tails, dtype=np.float64) - heads
        length = np.linalg.norm(bone, axis=1)
        names = list(model.joint_names)
        pairs = [
            (names.index(a), names.index(b))
            for a, b in TWIST_CHILDREN.items()
            if a in names and b in names and length[names.index(a)] > 1e-6
        ]
        self._twist_parent = np.array([a for a, _ in pairs], dtype=np.intp)
        self._twist_child = np.array([b for _, b in pairs], dtype=np.intp)
        safe = np.where(length > 1e-6, length, 1.0)
        self._twist_axis = bone / safe[:, None]
        self._seg_heads = arr(heads.astype(f32), wp.vec3)
        self._seg_axes = arr(self._twist_axis.astype(f32), wp.vec3)
        self._seg_inv_len = arr((1.0 / safe).astype(f32), float)

        ms, mr = m_count * s_count, m_count * (s_count + 2)
        self._sites = wp.empty(len(ext_sites), dtype=wp.vec3, device=device)
        self._curve_points = wp.empty(ms, dtype=wp.vec3, device=device)
        self._curve_frames = wp.empty(ms, dtype=wp.mat33, device=device)
        self._lengths = wp.empty(m_count, dtype=float, device=device)
        self._end_t_out = wp.empty(m_count, dtype=wp.vec3, device=device)
        self._end_u_out = wp.empty(m_count, dtype=wp.vec3, device=device)
        self._slice_c = wp.empty(ms, dtype=wp.vec3, device=device)
        self._slice_a0 = wp.empty(ms, dtype=wp.vec3, device=device)
        self._slice_a1 = wp.empty(ms, dtype=wp.vec3, device=device)
        self._area = wp.empty(ms, dtype=float, device=device)
        self._rect_c = wp.empty(mr, dtype=wp.vec3, device=device)
        self._rect_a = wp.empty(mr, dtype=wp.vec3, device=device)
        self._rect_b = wp.empty(mr, dtype=wp.vec3, device=device)
        n_samples = (len(ext_sites) - m_count) * self.params.curve_samples
        self._curve_samples = [wp.empty(n_samples, dtype=wp.vec3, device=device) for _ in range(3)]

        # Rest curves, by the same kernel: their frames define the slices' local coordinates
        # and their ends the references of the twist.
        self._end_t = arr(np.tile([0.0, 0.0, 1.0], (m_count, 1)).astype(f32), wp.vec3)
        self._end_u = arr(np.tile([1.0, 0.0, 0.0], (m_count, 1)).astype(f32), wp.vec3)
        eye = np.broadcast_to(np.eye(3), (self.n_joints, 3, 3))
        self._upload_motion(eye, np.zeros((self.n_joints, 3)))
        self._launch_action_lines(twist_share=0.0)
        self._end_t = arr(self._end_t_out.numpy(), wp.vec3)
        self._end_u = arr(self._end_u_out.numpy(), wp.vec3)
        self._rest_lengths = arr(self._lengths.numpy(), float)
        rest_points = self._curve_points.numpy().astype(np.float64)
        rest_frames = self._curve_frames.numpy().astype(np.float64)
        flat_axes = axes.reshape(ms, 2, 3)
        local_c = np.linalg.solve(rest_frames, (centres.reshape(ms, 3) - rest_points)[..., None])
        local_a = np.linalg.solve(rest_frames[:, None], flat_axes[..., None])[..., 0]
        self._local_c = arr(local_c[..., 0].astype(f32), wp.vec3)
        self._local_a0 = arr(local_a[:, 0].astype(f32), wp.vec3)
        self._local_a1 = arr(local_a[:, 1].astype(f32), wp.vec3)
        self._box_scales = arr(
            box_scales(axes, anchors.min_box).reshape(ms, 2).astype(f32), wp.vec2
        )

        belly = np.sin(np.pi * fractions) if self.params.belly_profile == "sine" else None
        belly = np.ones_like(fractions) if belly is None else belly
        self._belly = arr(belly.ravel().astype(f32), float)
        self._scratch_c = wp.empty(ms, dtype=wp.vec3, device=device)
        self._scratch_a0 = wp.empty(ms, dtype=wp.vec3, device=device)
        self._scratch_a1 = wp.empty(ms, dtype=wp.vec3, device=device)
        self._beta = wp.zeros(m_count, dtype=float, device=device)
        self._volumes = wp.zeros(m_count, dtype=float, device=device)
        self._rest_volumes = wp.zeros(m_count, dtype=float, device=device)
        self._launch_bulge_factors(gain=0.0)
        self._rest_volumes = arr(self._volumes.numpy(), float)

        a = anchors
        self._kinds = arr(a.kinds.ravel().astype(np.int32), wp.int32)
        self._indices = arr(a.indices.ravel().astype(np.int32), wp.int32)
        self._coords = arr(a.coords.reshape(-1, 3).astype(f32), wp.vec3)
        self._weights = arr(a.weights.ravel().astype(f32), float)
        self._adj_off = arr(a.adjacency_offsets.astype(np.int32), wp.int32)
        self._adj = arr(a.adjacency.astype(np.int32), wp.int32)
        self._adj_rest = arr(a.adjacency_rest_lengths.astype(f32), float)
        smoothing = self.params.offset_smoothing
        if skip_rigid and self.params.inertia == 0.0:
            bending = self._twist_parent if self.params.bone_twist_share > 0.0 else []
            labels = rigid_labels(a.kinds, a.indices, a.weights, np.asarray(bending, np.int64))
            if smoothing > 0:  # a target is rigid only where the skinning is rigid too
                labels[labels != skinning_labels(model.lbs_indices, model.lbs_weights)] = -1
            rings = seed_distances(
                labels, a.adjacency_offsets.astype(np.int64), a.adjacency.astype(np.int64)
            )
            # Smoothing spreads the seeds' offsets `smoothing` rings; the relaxation starts there.
            sets = active_sets(np.maximum(rings - smoothing, 0), self.params.iterations)
            smooth_set = np.flatnonzero(rings <= smoothing).astype(np.int32)
            self._active = [arr(k, wp.int32) for k in sets]
        else:
            sets = [np.arange(self.n_vertices, dtype=np.int32)] * self.params.iterations
            self._active = [arr(sets[0], wp.int32)] * self.params.iterations if sets else []
            smooth_set = np.arange(self.n_vertices, dtype=np.int32)
        self._smooth_set = arr(smooth_set, wp.int32)
        self._lbs_indices = arr(np.asarray(model.lbs_indices).ravel().astype(np.int32), wp.int32)
        self._lbs_weights = arr(np.asarray(model.lbs_weights).ravel().astype(f32), float)
        self._lbs_count = int(np.asarray(model.lbs_indices).shape[1])
        self._rest_skin = arr(np.asarray(model.skin_vertices).astype(f32), wp.vec3)
        self._skinned = wp.zeros(self.n_vertices, dtype=wp.vec3, device=device)
        self._offsets = [wp.zeros(self.n_vertices, dtype=wp.vec3, device=device) for _ in "ab"]
        self._target = wp.zeros(self.n_vertices, dtype=wp.vec3, device=device)
        self.skips_rigid = any(len(k) < self.n_vertices for k in sets)
        #: Vertex updates per frame in the relaxation, of iterations x vertices.
        self.relax_updates = int(sum(len(k) for k in sets))
        v = self.n_vertices
        rest_skin = np.asarray(model.skin_vertices, dtype=np.float64)
        faces = np.asarray(model.skin_faces, dtype=np.int32)
        regions, vert_regions, vert_faces, denom = joint_regions(
            rest_skin,
            faces,
            heads,
            self.params.volume_radius,
            joints=np.isin(names, VOLUME_JOINTS),
        )
        self._faces = arr(faces.ravel(), wp.int32)
        self._region = [arr(regions[0], wp.int32), arr(regions[1], wp.int32)]
        self._region.append(arr(regions[2], float))
        self._vert_region = [arr(vert_regions[0], wp.int32), arr(vert_regions[1], wp.int32)]
        self._vert_region.append(arr(vert_regions[2], float))
        self._vert_faces = [arr(vert_faces[0], wp.int32), arr(vert_faces[1], wp.int32)]
        self._inv_denom = arr(np.where(denom > 0, 1.0 / np.maximum(denom, 1e-30), 0.0), float)
        self._centroids = wp.empty(len(faces), dtype=wp.vec3, device=device)
        self._area_vectors = wp.empty(len(faces), dtype=wp.vec3, device=device)
        self._region_volumes = wp.zeros(j_count, dtype=float, device=device)
        self._rest_region_volumes = wp.zeros(j_count, dtype=float, device=device)
        self._upload_motion(eye, np.zeros((self.n_joints, 3)))
        self._launch_region_volumes(arr(rest_skin.astype(f32), wp.vec3))
        self._rest_region_volumes = arr(self._region_volumes.numpy(), float)
        self._setup_press(model, rest_skin, faces, n_around)
        self._setup_bone_clearance(model, rest_skin)
        self._anchored = wp.empty(v, dtype=wp.vec3, device=device)
        self._relax_buffers = [wp.empty(v, dtype=wp.vec3, device=device) for _ in range(2)]
        self._previous = wp.empty(v, dtype=wp.vec3, device=device)
        self._before = wp.empty(v, dtype=wp.vec3, device=device)
        self._predicted = wp.empty(v, dtype=wp.vec3, device=device)
        self._has_history = False
        self._frame = None
        self._skin_mesh = None
        self.setup_seconds = {
            "anchors": t_anchor - t0,
            "upload": time.perf_counter() - t_anchor,
        }

    def _setup_press(self, model, rest_skin, faces, n_around: int) -> None:
        """Rest-time part of the muscle press: every muscle surface point's skin planes and
        clearance (`press_planes`)."""
        import warp as wp

        from fitting.criteria import slice_samples

        if not (isinstance(n_around, int) and n_around >= 3):
            raise InputError(f"n_around: expected an integer >= 3, got {n_around!r}")
        dev = self.device
        theta = 2.0 * np.pi * np.arange(n_around) / n_around
        self._ring_cos = wp.array(np.cos(theta).astype(np.float32), dtype=float, device=dev)
        self._ring_sin = wp.array(np.sin(theta).astype(np.float32), dtype=float, device=dev)
        self.n_around = n_around
        c = np.asarray(model.slice_centres, dtype=np.float64)
        ax = np.asarray(model.slice_axes, dtype=np.float64)
        sites = np.asarray(model.sites, dtype=np.float64)
        offsets = np.asarray(model.site_offsets, dtype=np.int64)
        rings = slice_samples(c, ax, n_around).reshape(self.n_muscles, -1, 3)
        rest = np.concatenate(
            [sites[offsets[:-1]][:, None], rings, sites[offsets[1:] - 1][:, None]], axis=1
        ).reshape(-1, 3)
        vertices, clearance = press_planes(
            rest, rest_skin, faces, PRESS_PLANES, self.params.muscle_clearance
        )
        self._press_vertices = wp.array(vertices.ravel(), dtype=wp.int32, device=dev)
        offsets, neighbours = vertex_neighbours(faces, len(rest_skin))
        self._neighbours = [
            wp.array(offsets, dtype=wp.int32, device=dev),
            wp.array(neighbours, dtype=wp.int32, device=dev),
        ]
        from scipy.spatial import cKDTree

        distance, nearest = cKDTree(rest_skin).query(rest)
        self._rest_nearest = wp.array(nearest.astype(np.int32), dtype=wp.int32, device=dev)
        self._rest_distance = wp.array(distance.astype(np.float32), dtype=float, device=dev)
        self._nearest = wp.clone(self._rest_nearest)
        self._clearance = wp.array(clearance.astype(np.float32), dtype=float, device=dev)
        self._muscle_points = wp.empty(len(rest), dtype=wp.vec3, device=dev)
        self._skin_normals = wp.empty(self.n_vertices, dtype=wp.vec3, device=dev)

    def _setup_bone_clearance(self, model, rest_skin) -> None:
        """Rest-time part of the bone clearance: each skin vertex's bone planes (`bone_planes`)
        and the vertices that have any."""
        import warp as wp

        dev = self.device
        self._bone_active = None
        if self.params.bone_clearance < 0:
            return
        bones = np.asarray(model.bone_vertices, dtype=np.float64)
        offsets = np.asarray(model.bone_vertex_offsets, dtype=np.int64)
        chosen = [
            b for b, name in enumerate(model.bone_names) if any(k in name for k in CLEARANCE_BONES)
        ]
        if not chosen:
            return
        rows = np.concatenate([np.arange(offsets[b], offsets[b + 1]) for b in chosen])
        tris = np.concatenate(
            [
                model.bone_faces[model.bone_face_offsets[b] : model.bone_face_offsets[b + 1]]
                for b in chosen
            ]
        )
        renumber = np.full(len(bones), -1, dtype=np.int64)
        renumber[rows] = np.arange(len(rows))
        segments = np.repeat(np.asarray(model.bone_segments, np.int32), np.diff(offsets))[rows]
        bones, faces = bones[rows], renumber[tris]
        # A skin vertex is held off the bones of the segments that move it: its skinning
        # weights' and its bone anchors'.
        allowed = np.zeros((self.n_vertices, self.n_joints), dtype=bool)
        lbs_w = np.asarray(model.lbs_weights)
        rows = np.repeat(np.arange(self.n_vertices), lbs_w.shape[1])
        used = lbs_w.ravel() > 0.05
        allowed[rows[used], np.asarray(model.lbs_indices).ravel()[used]] = True
        a = self.anchors
        bone_slot = (a.kinds == 0) & (a.weights > 0)
        rows = np.repeat(np.arange(self.n_vertices), a.kinds.shape[1]).reshape(a.kinds.shape)
        allowed[rows[bone_slot], a.indices[bone_slot]] = True
        normals, slots, limit = bone_planes(
            rest_skin,
            bones,
            faces,
            BONE_PLANES,
            BONE_REACH,
            self.params.bone_clearance,
            allowed=allowed,
            bone_point_segments=segments,
        )
        active = np.flatnonzero((slots >= 0).any(axis=1)).astype(np.int32)
        if len(active) == 0:
            return
        self._bone_active = wp.array(active, dtype=wp.int32, device=dev)
        self._bone_points = wp.array(bones.astype(np.float32), dtype=wp.vec3, device=dev)
        self._bone_normals = wp.array(normals.astype(np.float32), dtype=wp.vec3, device=dev)
        self._bone_point_segments = wp.array(segments, dtype=wp.int32, device=dev)
        self._bone_slots = wp.array(slots.ravel(), dtype=wp.int32, device=dev)
        self._bone_limit = wp.array(limit.ravel().astype(np.float32), dtype=float, device=dev)

    def _launch_bone_clearance(self, skin, record: bool = False) -> list:
        import warp as wp

        from sim.press_kernels import bone_clearance

        if self._bone_active is None:
            return []
        return [
            wp.launch(
                bone_clearance,
                dim=len(self._bone_active),
                inputs=[
                    self._bone_active,
                    self._bone_points,
                    self._bone_normals,
                    self._bone_point_segments,
                    self._rot,
                    self._trans,
                    self._bone_slots,
                    self._bone_limit,
                    BONE_PLANES,
                ],
                outputs=[skin],
                device=self.device,
                record_cmd=record,
            )
        ]

    def _launch_muscle_surface(self, skin, record: bool = False):
        import warp as wp

        from sim.press_kernels import muscle_surface, press_tracked, vertex_normals

        normals = wp.launch(
            vertex_normals,
            dim=self.n_vertices,
            inputs=[skin, self._faces, *self._vert_faces],
            outputs=[self._skin_normals],
            device=self.device,
            record_cmd=record,
        )
        surface = wp.launch(
            muscle_surface,
            dim=len(self._muscle_points),
            inputs=[
                self._slice_c,
                self._slice_a0,
                self._slice_a1,
                self._sites,
                self._site_offsets,
                self._ring_cos,
                self._ring_sin,
                skin,
                self._skin_normals,
                self._press_vertices,
                self._clearance,
                self.n_slices,
                PRESS_PLANES,
                int(self.params.press_muscles),
            ],
            outputs=[self._muscle_points],
            device=self.device,
            record_cmd=record,
        )
        if not self.params.press_muscles:
            return [normals, surface]
        # Its points are this skin buffer, refitted before each press (`step`); the tree is
        # built once over the rest skin, which keeps it shallow for the poses near rest.
        wp.copy(skin, self._rest_skin)
        self._skin_mesh = wp.Mesh(points=skin, indices=self._faces)
        tracked = wp.launch(
            press_tracked,
            dim=len(self._muscle_points),
            inputs=[
                skin,
                self._skin_normals,
                *self._neighbours,
                self._faces,
                *self._vert_faces,
                self._press_vertices,
                self._clearance,
                self._rest_distance,
                self._skin_mesh.id,
                TRACK_SLACK,
                PRESS_PLANES,
                TRACK_STEPS,
            ],
            outputs=[self._nearest, self._muscle_points],
            device=self.device,
            record_cmd=record,
        )
        return [normals, surface, tracked]

    # -- frame --------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the previous frames (the next step has no inertia from the past, and the
        muscle press tracks the skin from where it was at rest)."""
        import warp as wp

        self._has_history = False
        wp.copy(self._nearest, self._rest_nearest)

    def _upload_motion(self, rotations, translations) -> None:
        rot = np.asarray(rotations, dtype=np.float64)
        trans = np.asarray(translations, dtype=np.float64)
        j = self.n_joints
        if rot.shape != (j, 3, 3) or trans.shape != (j, 3):
            raise InputError(
                f"segment motion: expected rotations ({j}, 3, 3) and translations ({j}, 3), "
                f"got {rot.shape} and {trans.shape}"
            )
        if not (np.all(np.isfinite(rot)) and np.all(np.isfinite(trans))):
            raise InputError("segment motion: contains NaN or infinite values")
        twist = self.segment_twists(rot)
        if self._motion_host is None:
            self._rot.assign(rot.astype(np.float32))
            self._trans.assign(trans.astype(np.float32))
            self._twist.assign(twist.astype(np.float32))
        else:  # CPU arrays: write through their host views, casting in place
            host_rot, host_trans, host_twist = self._motion_host
            host_rot[...] = rot
            host_trans[...] = trans
            host_twist[...] = twist

    def segment_twists(self, rotations: np.ndarray) -> np.ndarray:
        """(J,) radians each segment spreads along its length this frame: bone_twist_share
        times the twist of its `TWIST_CHILDREN` child relative to it about its rest axis
        (swing-twist split of Q = R_parent^T R_child: tau = 2 atan2(vee(Q - Q^T) . a / 2,
        (1 + trace Q) / 2)); 0 for the other segments."""
        out = np.zeros(self.n_joints)
        share = self.params.bone_twist_share
        if share == 0.0 or len(self._twist_parent) == 0:
            return out
        par, chi = self._twist_parent, self._twist_child
        q = np.swapaxes(rotations[par], 1, 2) @ rotations[chi]
        vee = np.stack(
            [q[:, 2, 1] - q[:, 1, 2], q[:, 0, 2] - q[:, 2, 0], q[:, 1, 0] - q[:, 0, 1]], 1
        )
        s = 0.5 * np.einsum("ij,ij->i", vee, self._twist_axis[par])
        c = 0.5 * (1.0 + np.trace(q, axis1=1, axis2=2))
        out[par] = share * 2.0 * np.arctan2(s, c)
        return out

    def _launch_action_lines(self, twist_share: float, record: bool = False):
        import warp as wp

        from sim.deform_kernels import action_lines

        return wp.launch(
            action_lines,
            dim=self.n_muscles,
            inputs=[
                self._rest_sites,
                self._site_segments,
                self._site_offsets,
                self._rot,
                self._trans,
                self._seg_heads,
                self._seg_axes,
                self._seg_inv_len,
                self._twist,
                self._wrap_from,
                self._wrap_to,
                self._wrap_radius,
                self._fractions,
                self._start_t,
                self._start_u,
                self._end_t,
                self._end_u,
                float(twist_share),
                self.n_slices,
                self.params.curve_samples,
            ],
            outputs=[
                self._sites,
                self._curve_points,
                self._curve_frames,
                self._lengths,
                self._end_t_out,
                self._end_u_out,
                *self._curve_samples,
            ],
            device=self.device,
            record_cmd=record,
        )

    def _launch_smoothing(self, steps: int) -> list:
        """Recorded launches of the offset smoothing (`SimParams.offset_smoothing`): offsets of
        the anchored skin from its linear blend skinning, `steps` Jacobi smoothing steps, and
        the targets skinned + smoothed offsets, all over the vertices it can change."""
        import warp as wp

        from sim.deform_kernels import compose_targets, skinning_offsets, smooth_offsets

        dev, n = self.device, len(self._smooth_set)
        launches = [
            wp.launch(
                skinning_offsets,
                dim=n,
                inputs=[
                    self._smooth_set,
                    self._target,
                    self._rest_skin,
                    self._lbs_indices,
                    self._lbs_weights,
                    self._rot,
                    self._trans,
                    self._lbs_count,
                ],
                outputs=[self._skinned, self._offsets[0]],
                device=dev,
                record_cmd=True,
            )
        ]
        for k in range(steps):
            launches.append(
                wp.launch(
                    smooth_offsets,
                    dim=n,
                    inputs=[
                        self._smooth_set,
                        self._offsets[k % 2],
                        self._adj_off,
                        self._adj,
                        OFFSET_SMOOTHING_RATE,
                    ],
                    outputs=[self._offsets[(k + 1) % 2]],
                    device=dev,
                    record_cmd=True,
                )
            )
        launches.append(
            wp.launch(
                compose_targets,
                dim=n,
                inputs=[self._smooth_set, self._skinned, self._offsets[steps % 2]],
                outputs=[self._target],
                device=dev,
                record_cmd=True,
            )
        )
        return launches

    def _launch_bulge_factors(self, gain: float, record: bool = False):
        import warp as wp

        from sim.deform_kernels import bulge_factors

        return wp.launch(
            bulge_factors,
            dim=self.n_muscles,
            inputs=[
                self._curve_points,
                self._curve_frames,
                self._sites,
                self._site_offsets,
                self._local_c,
                self._local_a0,
                self._local_a1,
                self._belly,
                self._rest_volumes,
                float(gain),
                float(self.params.min_area_scale),
                self.n_slices,
                BULGE_NEWTON_STEPS,
            ],
            outputs=[
                self._scratch_c,
                self._scratch_a0,
                self._scratch_a1,
                self._beta,
                self._volumes,
            ],
            device=self.device,
            record_cmd=record,
        )

    def _launch_region_volumes(self, x, record: bool = False) -> list:
        import warp as wp

        from sim.deform_kernels import face_geometry, region_volumes

        faces = wp.launch(
            face_geometry,
            dim=len(self._centroids),
            inputs=[x, self._faces],
            outputs=[self._centroids, self._area_vectors],
            device=self.device,
            record_cmd=record,
        )
        volumes = wp.launch(
            region_volumes,
            dim=self.n_joints,
            inputs=[
                self._centroids,
                self._area_vectors,
                *self._region,
                self._rot,
                self._trans,
                self._seg_heads,
            ],
            outputs=[self._region_volumes],
            device=self.device,
            record_cmd=record,
        )
        return [faces, volumes]

    def _record_frame(self) -> tuple[list, object]:
        """The frame's kernel launches, recorded once (their arguments never change: the
        parameters are fixed and every buffer is allocated up front), as (stage name, launches)
        pairs in order, and the array that holds the final skin."""
        import warp as wp

        from sim.deform_kernels import (
            anchor_skin,
            bulge_slices,
            predict_inertia,
            relax_springs,
            restore_volume,
        )

        p = self.params
        dev = self.device
        bulge = [
            self._launch_bulge_factors(p.bulge_gain, record=True),
            wp.launch(
                bulge_slices,
                dim=self.n_muscles * self.n_slices,
                inputs=[
                    self._scratch_c,
                    self._scratch_a0,
                    self._scratch_a1,
                    self._sites,
                    self._site_offsets,
                    self._box_scales,
                    self._belly,
                    self._beta,
                    float(p.min_area_scale),
                    float(self.anchors.end_box_fraction),
                    self.n_slices,
                ],
                outputs=[
                    self._slice_c,
                    self._slice_a0,
                    self._slice_a1,
                    self._area,
                    self._rect_c,
                    self._rect_a,
                    self._rect_b,
                ],
                device=dev,
                record_cmd=True,
            ),
        ]
        anchor = wp.launch(
            anchor_skin,
            dim=self.n_vertices,
            inputs=[
                self._kinds,
                self._indices,
                self._coords,
                self._weights,
                self._rot,
                self._trans,
                self._seg_heads,
                self._seg_axes,
                self._seg_inv_len,
                self._twist,
                self._rect_c,
                self._rect_a,
                self._rect_b,
                self.anchors.k_nearest,
                self.n_slices,
            ],
            outputs=[self._anchored],
            device=dev,
            record_cmd=True,
        )
        # The relaxation's targets: the anchored skin, pushed off the bones, then smoothed (the
        # smoothing spreads the push around).
        smooth = self._launch_bone_clearance(self._target, record=True)
        if p.offset_smoothing > 0:
            smooth += self._launch_smoothing(p.offset_smoothing)
        target = self._target if smooth else self._anchored
        relax = []
        use_inertia = p.inertia > 0.0
        if use_inertia:
            relax.append(
                wp.launch(
                    predict_inertia,
                    dim=self.n_vertices,
                    inputs=[self._previous, self._before, float(1.0 - p.damping)],
                    outputs=[self._predicted],
                    device=dev,
                    record_cmd=True,
                )
            )
        predicted = self._predicted if use_inertia else target
        current = target
        for it in range(p.iterations):
            out = self._relax_buffers[it % 2]
            relax.append(
                wp.launch(
                    relax_springs,
                    dim=len(self._active[it]),
                    inputs=[
                        self._active[it],
                        current,
                        target,
                        predicted,
                        self._adj_off,
                        self._adj,
                        self._adj_rest,
                        float(p.edge_stiffness),
                        float(p.anchor_stiffness),
                        float(p.inertia),
                    ],
                    outputs=[out],
                    device=dev,
                    record_cmd=True,
                )
            )
            current = out
        volume = []
        if p.volume_restore > 0.0:
            volume = self._launch_region_volumes(current, record=True)
            out = (
                self._relax_buffers[p.iterations % 2]
                if current is not target
                else self._relax_buffers[0]
            )
            volume.append(
                wp.launch(
                    restore_volume,
                    dim=self.n_vertices,
                    inputs=[
                        current,
                        self._area_vectors,
                        *self._vert_faces,
                        *self._vert_region,
                        self._region_volumes,
                        self._rest_region_volumes,
                        self._inv_denom,
                        float(p.volume_restore),
                    ],
                    outputs=[out],
                    device=dev,
                    record_cmd=True,
                )
            )
            current = out
        stages = [
            ("action_lines", [self._launch_action_lines(p.twist_share, record=True)]),
            ("bulge", bulge),
            ("anchor", [anchor]),
            ("smooth", smooth),
            ("relax", relax),
            ("volume", volume),
            ("bones", self._launch_bone_clearance(current, record=True)),
            ("press", self._launch_muscle_surface(current, record=True)),
        ]
        return stages, current

    def step(
        self,
        segment_rotations: np.ndarray,
        segment_translations: np.ndarray,
        timings: dict[str, float] | None = None,
    ) -> DeformState:
        """Deform one frame.

        Args:
            segment_rotations: (J, 3, 3) R_j, segment_translations: (J, 3) t_j (metres): a rest
                point p of segment j is at R_j p + t_j in this frame.
            timings: if given, seconds per stage are added to it ("upload", "action_lines",
                "bulge", "anchor", "relax", "volume", "press", "download"), with a device sync after
                each.

        Returns:
            DeformState of this frame.
        """
        import warp as wp

        if self._frame is None:
            self._frame = self._record_frame()
        stages, current = self._frame
        smoothing = any(name == "smooth" and launches for name, launches in stages)
        target = self._target if smoothing else self._anchored
        p = self.params
        dev = self.device
        clock = [time.perf_counter()]

        def mark(name: str) -> None:
            if timings is not None:
                wp.synchronize_device(dev)
                now = time.perf_counter()
                timings[name] = timings.get(name, 0.0) + now - clock[0]
                clock[0] = now

        self._upload_motion(segment_rotations, segment_translations)
        mark("upload")
        use_inertia = p.inertia > 0.0
        for name, launches in stages:
            if name == "smooth" and smoothing:  # the vertices it skips keep their anchors
                wp.copy(self._target, self._anchored)
            if name == "relax" and use_inertia and not self._has_history:
                wp.copy(self._previous, target)
                wp.copy(self._before, target)
            if name == "press" and self._skin_mesh is not None:
                self._skin_mesh.refit()
            if name == "relax" and self.skips_rigid:  # vertices an iteration skips stay anchored
                for buffer in self._relax_buffers[: min(p.iterations, 2)]:
                    wp.copy(buffer, target)
            for cmd in launches:
                cmd.launch()
            mark(name)
        if use_inertia:
            wp.copy(self._before, self._previous)
            wp.copy(self._previous, current)
            self._has_history = True
        m, s = self.n_muscles, self.n_slices
        axes = np.stack([self._slice_a0.numpy(), self._slice_a1.numpy()], axis=1)
        state = DeformState(
            skin_points=current.numpy().copy(),
            anchored_points=self._anchored.numpy().copy(),
            slice_centres=self._slice_c.numpy().reshape(m, s, 3).copy(),
            slice_axes=axes.reshape(m, s, 2, 3),
            area_scales=self._area.numpy().reshape(m, s).copy(),
            sites=self._sites.numpy()[self._site_rows],
            muscle_points=self._muscle_points.numpy().copy(),
            muscle_lengths=self._lengths.numpy().copy(),
            segment_rotations=np.array(segment_rotations, dtype=np.float64),
            segment_translations=np.array(segment_translations, dtype=np.float64),
        )
        mark("download")
        return state

    def rest_lengths(self) -> np.ndarray:
        """(M,) sampled action-line lengths at rest, metres (the bulging reference)."""
        return self._rest_lengths.numpy().astype(np.float64)

    def rectangles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The last frame's anchoring rectangles: centres, half-axes a, b, each (M, S+2, 3)."""
        shape = (self.n_muscles, self.n_slices + 2, 3)
        return (
            self._rect_c.numpy().reshape(shape).astype(np.float64),
            self._rect_a.numpy().reshape(shape).astype(np.float64),
            self._rect_b.numpy().reshape(shape).astype(np.float64),
        )
