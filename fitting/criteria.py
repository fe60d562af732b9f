"""Fit-quality criteria (the paper's own open problem): how well a fitted anatomy sits in a skin.

`fit_criteria` takes a fit as plain arrays (skin, bones, muscle slices, segment scale factors)
and returns a JSON-ready dict (only dict, list, str, int, float, None); `format_criteria_table`
turns it into a short table for the command line. Every criterion is one function below with
its formula, units (metres) and sign. Definitions:

- Muscle slice samples: for slice (c, A0, A1) of every muscle, the n points
  c + cos(theta_k) A0 + sin(theta_k) A1, theta_k = 2 pi k / n (the ellipse rim; the same points
  are the ring vertices of `scenes.muscle_mesh` with n_around = n).
- Inside the skin: the skin is closed and consistently wound outward (`scenes.body` checks
  this), so a point is inside when the first surface hit along a ray from it is seen from the
  back (dot(ray, outward normal) > 0); three rays in fixed generic directions vote (majority).
  This agrees with the winding number on the real bodies (0 of 144k bone vertices differ) at a
  third of its cost; the pseudo-normal sign of `wp.mesh_query_point_sign_normal` is cheaper
  still but wrong for some points 1-2 cm from the MakeHuman skin, so it is not used.
- Inside a bone: per bone, the generalised winding number (Warp's fast winding number, inside
  when > 0.5), tested only for points inside that bone's bounding box. MyoFullBody bone
  meshes are not all closed (26 of 102 have small holes, the ribcage is an open set of ribs)
  and 4 have a few flipped faces: the winding number changes only near such defects, whereas a
  ray parity or normal test flips whole regions. Per bone rather than over a union of all
  bones because overlapping bones would add up and a hole in one bone must not leak into
  others.
- Distances are Euclidean distances to the closest point of a triangle mesh (Warp BVH queries
  in float32 after shifting everything to the skin's bounding-box centre, ~0.1 um at 1 m).

Everything is computed on the Warp device `device` (default "cpu") without atomics, so the
same inputs give the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from fitting.symmetry import mirror_x, pair_left_right
from scenes.errors import InputError
from scenes.mesh_volume import part_volumes
from scenes.muscle_mesh import muscle_capsules, muscle_meshes, slice_samples

if TYPE_CHECKING:
    from fitting.criteria_scene import CriteriaScene

CRITERIA_FORMAT = "anatomorph-fit-criteria"
CRITERIA_VERSION = 1
#: How many entries the "worst ..." lists keep.
WORST_COUNT = 10


# --- input checks ---------------------------------------------------------------------------


def _array(value, name: str, shape: tuple, dtype=np.float64) -> np.ndarray:
    """`value` as an array of `shape` (None = any size); InputError naming `name` otherwise."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: expected an array of shape {_shape_text(shape)}") from exc
    if arr.ndim != len(shape) or any(
        s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)
    ):
        raise InputError(f"{name}: expected shape {_shape_text(shape)}, got {arr.shape}")
    if dtype is np.float64:
        if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise InputError(f"{name}: expected numbers, got dtype {arr.dtype}")
        arr = arr.astype(np.float64)
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{name}: contains NaN or infinite values")
    elif not np.issubdtype(arr.dtype, np.integer):
        raise InputError(f"{name}: expected integer indices, got dtype {arr.dtype}")
    return arr


def _shape_text(shape: tuple) -> str:
    return "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"


def _names(value, name: str, count: int) -> tuple[str, ...]:
    names = tuple(str(n) for n in value)
    if len(names) != count:
        raise InputError(f"{name}: expected {count} names, got {len(names)}")
    return names


def _faces(faces: np.ndarray, n_vertices: int, name: str) -> np.ndarray:
    if len(faces) == 0:
        raise InputError(f"{name}: expected at least one triangle")
    if faces.min() < 0 or faces.max() >= n_vertices:
        raise InputError(
            f"{name}: vertex indices must lie in [0, {n_vertices - 1}], "
            f"got [{faces.min()}, {faces.max()}]"
        )
    return faces.astype(np.int32)


# --- the criteria ---------------------------------------------------------------------------


def _f(x) -> float:
    return float(x)


def _percentiles(values: np.ndarray, qs: Sequence[int], prefix: str = "p") -> dict[str, float]:
    if len(values) == 0:
        return {f"{prefix}{q}_m": 0.0 for q in qs}
    got = np.percentile(values, qs)
    return {f"{prefix}{q}_m": _f(v) for q, v in zip(qs, got, strict=True)}


def inside_skin_criterion(
    scene: CriteriaScene, points: np.ndarray, group: np.ndarray, names: Sequence[str], label: str
) -> dict[str, Any]:
    """Fraction of `points` (P, 3) inside the skin, and the worst groups.

    Returns: fraction = #inside / P (1.0 is best); outside = P - #inside; max_outside_m = the
    largest distance from an outside point to the skin surface (metres, 0 when none) and
    max_outside_name, the group it belongs to ("" when none) -- not necessarily the first of
    the worst groups, which are ranked by share; and
    `worst_<label>`: up to WORST_COUNT groups (group[i] indexes `names`) with the largest
    outside fraction (#outside / #points of the group; ties: larger max_outside_m), each with
    its outside count and max_outside_m; groups with no point outside are not listed.
    """
    inside = scene.inside_skin(points)
    outside_idx = np.nonzero(~inside)[0]
    dist = np.zeros(len(points))
    dist[outside_idx] = scene.distance(points[outside_idx], scene.skin_ids)
    n_groups = len(names)
    total = np.bincount(group, minlength=n_groups)
    out_count = np.bincount(group[outside_idx], minlength=n_groups)
    worst_dist = np.zeros(n_groups)
    np.maximum.at(worst_dist, group[outside_idx], dist[outside_idx])
    frac = out_count / np.maximum(total, 1)
    order = [g for g in np.lexsort((-worst_dist, -frac)) if out_count[g] > 0][:WORST_COUNT]
    return {
        "fraction": _f(inside.mean()) if len(points) else 1.0,
        "points": len(points),
        "outside": len(outside_idx),
        "max_outside_m": _f(dist.max()) if len(points) else 0.0,
        "max_outside_name": names[int(group[np.argmax(dist)])] if len(outside_idx) else "",
        f"worst_{label}": [
            {
                "name": names[g],
                "outside_fraction": _f(frac[g]),
                "outside": int(out_count[g]),
                "max_outside_m": _f(worst_dist[g]),
            }
            for g in order
        ],
    }


def penetration_criterion(
    scene: CriteriaScene, samples: np.ndarray, muscle: np.ndarray, muscle_names, bone_names
) -> dict[str, Any]:
    """How deep muscle slice samples (P, 3) lie inside bones, metres (>= 0).

    depth_i = distance from sample i to the surface of the bone containing it (the deepest one
    if several do), 0 when no bone contains it (see the module docstring for the per-bone
    winding-number test). Reports max_m = max_i depth_i, p95_m = 95th percentile of depth over
    the penetrating samples (depth > 0; 0 when none), their count and fraction of all samples,
    and `worst_muscles`: up to WORST_COUNT muscles by their deepest sample, with that bone.
    """
    signed, bone = scene.union_distance("bones", samples)
    depth = np.maximum(-signed, 0.0)
    hit = depth > 0.0
    n_muscles = len(muscle_names)
    worst = np.zeros(n_muscles)
    np.maximum.at(worst, muscle, depth)
    # the bone of each muscle's deepest sample (its first sample at that depth)
    deepest = np.full(n_muscles, -1)
    at_worst = np.nonzero(hit & (depth == worst[muscle]))[0]
    first_muscles, first = np.unique(muscle[at_worst], return_index=True)
    deepest[first_muscles] = bone[at_worst[first]]
    order = [m for m in np.lexsort((np.arange(n_muscles), -worst)) if worst[m] > 0][:WORST_COUNT]
    return {
        "max_m": _f(depth.max()) if len(depth) else 0.0,
        **_percentiles(depth[hit], [95]),
        "penetrating_samples": int(hit.sum()),
        "fraction": _f(hit.mean()) if len(depth) else 0.0,
        "worst_muscles": [
            {"name": muscle_names[m], "bone": bone_names[deepest[m]], "depth_m": _f(worst[m])}
            for m in order
        ],
    }


def fat_thickness_criterion(
    scene: CriteriaScene, skin_v: np.ndarray, muscle_v: np.ndarray, muscle_f: np.ndarray
) -> dict[str, Any]:
    """Fat-layer thickness between muscles and skin, per skin vertex, metres.

    For skin vertex p: t(p) = min over muscles of the signed distance from p to that muscle's
    closed mesh (`muscle_meshes`; the signed distance to their union): positive outside every
    muscle, and inside one minus the depth in the deepest containing muscle (a muscle through
    the skin). Only vertices whose nearest underlying tissue is muscle count: no bone surface
    closer than |t(p)| and not inside a bone; elsewhere (scalp, shins, knuckles) the skin lies on
    bone and there is no muscle-skin fat layer to measure. Per skin vertex rather than per
    muscle sample because the fat layer is a property of the skin surface: a sample of a deep
    muscle is far from the skin for good reason. MakeHuman vertices are roughly evenly
    spread, so the percentiles are close to area-weighted ones. Reports p5/p50/p95 and min_m
    (None when no vertex counts), the number of muscle-covered vertices, their fraction of all
    skin vertices, and how many of them lie inside a muscle.
    """
    # outside all muscles the union's signed distance is the distance to the nearest surface
    t = scene.distance(skin_v, scene.union_mesh(muscle_v, muscle_f))
    signed, inside = scene.union_distance("muscles", skin_v)
    t[inside >= 0] = signed[inside >= 0]
    _, bone = scene.union_distance("bones", skin_v, np.abs(t))
    covered = t[bone < 0]
    stats: dict[str, Any]
    if len(covered):
        stats = {**_percentiles(covered, [5, 50, 95]), "min_m": _f(covered.min())}
    else:
        stats = {"p5_m": None, "p50_m": None, "p95_m": None, "min_m": None}
    return {
        **stats,
        "muscle_covered_vertices": len(covered),
        "muscle_covered_fraction": _f(len(covered) / len(skin_v)),
        "vertices_inside_muscle": int((covered < 0.0).sum()),
    }


def scale_factor_criterion(
    segment_names: Sequence[str], axial_scale: np.ndarray, cross_scale: np.ndarray
) -> dict[str, Any]:
    """Per-segment scale factors of §4.2: axial = LS/LC (skin over generic segment length) and
    cross (across the segment axis; LS/LC unless overridden), dimensionless, by segment name,
    with their ranges."""
    return {
        "segments": {
            n: {"axial": _f(a), "cross": _f(c)}
            for n, a, c in zip(segment_names, axial_scale, cross_scale, strict=True)
        },
        "axial_min": _f(axial_scale.min()),
        "axial_max": _f(axial_scale.max()),
        "cross_min": _f(cross_scale.min()),
        "cross_max": _f(cross_scale.max()),
    }


def volume_criterion(
    skin_v, skin_f, bone_v, bone_f, bone_offsets, muscle_v, muscle_f, muscle_offsets
) -> dict[str, Any]:
    """Bone and muscle volume as fractions of the skin volume.

    skin_m3 = enclosed skin volume; bone_m3 = sum over bones of `part_volumes` (estimates for
    open bone meshes); muscle_m3 = sum over muscles of their closed `muscle_meshes` volumes
    (overlapping muscles count twice: this is the volume of muscle tissue the fit claims, not
    of their union). Fractions = part / skin_m3 (dimensionless, both expected well below 1).
    """
    skin_m3 = float(part_volumes(skin_v, skin_f, np.array([0, len(skin_v)]))[0])
    if not skin_m3 > 0.0:
        raise InputError(f"skin: enclosed volume {skin_m3:.3g} m^3 is not positive")
    bone_m3 = float(part_volumes(bone_v, bone_f, bone_offsets).sum())
    muscle_m3 = float(part_volumes(muscle_v, muscle_f, muscle_offsets).sum())
    return {
        "skin_m3": skin_m3,
        "bone_m3": bone_m3,
        "muscle_m3": muscle_m3,
        "bone_fraction": bone_m3 / skin_m3,
        "muscle_fraction": muscle_m3 / skin_m3,
    }


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else 0.0


def muscle_symmetry_criterion(
    slice_centres: np.ndarray, muscle_names: Sequence[str], sagittal_x: float
) -> dict[str, Any]:
    """Left/right symmetry of the muscles, metres.

    For each pair (`pair_left_right`) and slice s: d = |c_left[s] - mirror(c_right[s])|, the
    distance between the left slice centre and the mirror image (about x = sagittal_x) of its
    right partner; 0 for a symmetric fit, 2 |shift| for a symmetric fit moved sideways by shift.
    Reports rms_m and max_m over all pairs and slices, the pair count, unpaired names and the
    worst pairs by their max d.
    """
    pairs, unpaired = pair_left_right(muscle_names)
    if pairs:
        left, right = np.array(pairs).T
        d = np.linalg.norm(slice_centres[left] - mirror_x(slice_centres[right], sagittal_x), axis=2)
        worst_d = d.max(axis=1)
    else:
        d, worst_d = np.zeros((0, 1)), np.zeros(0)
    order = np.lexsort((np.arange(len(pairs)), -worst_d))[:WORST_COUNT]
    return {
        "pairs": len(pairs),
        "unpaired": unpaired,
        "rms_m": _rms(d.ravel()),
        "max_m": _f(d.max()) if d.size else 0.0,
        "worst_pairs": [
            {
                "left": muscle_names[pairs[k][0]],
                "right": muscle_names[pairs[k][1]],
                "max_m": _f(worst_d[k]),
            }
            for k in order
        ],
    }


def bone_symmetry_criterion(
    scene: CriteriaScene, bone_v, bone_offsets, bone_names: Sequence[str], sagittal_x: float
) -> dict[str, Any]:
    """Left/right symmetry of the bones, metres.

    For each pair (`pair_left_right`): centroid distance = |mean(left vertices) -
    mirror(mean(right vertices))| (0 when symmetric, 2 |shift| for a sideways shift); surface
    distance = distance from each left vertex to the mirrored right surface and from each right
    vertex to the mirrored left surface (computed as the mirrored vertex against the
    unmirrored partner mesh; vertex order need not correspond, and does not in MyoFullBody's
    legs). Reports centroid rms/max over pairs, surface rms/max over all those vertices, and
    the worst pairs by their max surface distance (a two-sided Hausdorff distance).
    """
    pairs, unpaired = pair_left_right(bone_names)
    centroid = np.zeros(len(pairs))
    surface_parts, pair_of_vertex = [], []
    pts, which = [], []
    for k, (lb, rb) in enumerate(pairs):
        lv = bone_v[bone_offsets[lb] : bone_offsets[lb + 1]]
        rv = bone_v[bone_offsets[rb] : bone_offsets[rb + 1]]
        centroid[k] = np.linalg.norm(lv.mean(axis=0) - mirror_x(rv.mean(axis=0), sagittal_x))
        pts += [mirror_x(rv, sagittal_x), mirror_x(lv, sagittal_x)]
        which += [np.full(len(rv), lb, np.int32), np.full(len(lv), rb, np.int32)]
        pair_of_vertex.append(np.full(len(rv) + len(lv), k))
    if pairs:
        ids = scene.parts["bones"][1]
        surface = scene.distance(np.concatenate(pts), ids, np.concatenate(which))
        owner = np.concatenate(pair_of_vertex)
        surface_parts = np.zeros(len(pairs))
        np.maximum.at(surface_parts, owner, surface)
    else:
        surface, surface_parts = np.zeros(0), np.zeros(0)
    order = np.lexsort((np.arange(len(pairs)), -surface_parts))[:WORST_COUNT]
    return {
        "pairs": len(pairs),
        "unpaired": unpaired,
        "centroid_rms_m": _rms(centroid),
        "centroid_max_m": _f(centroid.max()) if len(pairs) else 0.0,
        "surface_rms_m": _rms(surface),
        "surface_max_m": _f(surface.max()) if len(surface) else 0.0,
        "worst_pairs": [
            {
                "left": bone_names[pairs[k][0]],
                "right": bone_names[pairs[k][1]],
                "surface_max_m": _f(surface_parts[k]),
                "centroid_m": _f(centroid[k]),
            }
            for k in order
        ],
    }


# --- the whole pass -------------------------------------------------------------------------


def _bone_arrays(bone_vertices, bone_faces, bone_offsets, bone_names):
    """`fit_criteria`'s bone arguments checked: vertices (N, 3), faces (K, 3) int32, offsets
    (B+1,) int64, names (B,) and each face's bone (K,)."""
    bone_v = _array(bone_vertices, "bone_vertices", (None, 3))
    bone_f = _faces(_array(bone_faces, "bone_faces", (None, 3), int), len(bone_v), "bone_faces")
    offsets = _array(bone_offsets, "bone_offsets", (None,), int).astype(np.int64)
    if len(offsets) < 2 or offsets[0] != 0 or offsets[-1] != len(bone_v):
        raise InputError(
            f"bone_offsets: expected B+1 >= 2 values from 0 to {len(bone_v)} (bone_vertices), "
            f"got {offsets[:3].tolist()}...{offsets[-1:].tolist()}"
        )
    if np.any(np.diff(offsets) < 3):
        bad = int(np.argmax(np.diff(offsets) < 3))
        raise InputError(f"bone_offsets: bone {bad} has fewer than 3 vertices")
    n_bones = len(offsets) - 1
    bone_names = _names(bone_names, "bone_names", n_bones)
    owner = np.searchsorted(offsets, bone_f, side="right") - 1
    if np.any(owner != owner[:, :1]):
        bad = int(np.argmax(np.any(owner != owner[:, :1], axis=1)))
        raise InputError(
            f"bone_faces: triangle {bad} {bone_f[bad].tolist()} joins vertices of different "
            f"bones {sorted(set(owner[bad].tolist()))} (indices are global into bone_vertices)"
        )
    face_bone = owner[:, 0]
    faceless = np.setdiff1d(np.arange(n_bones), face_bone)
    if len(faceless):
        raise InputError(f"bone_faces: bone {bone_names[faceless[0]]!r} has no triangles")
    return bone_v, bone_f, offsets, bone_names, face_bone


def _muscle_arrays(slice_centres, slice_axes, muscle_names, muscle_origins, muscle_insertions):
    """`fit_criteria`'s muscle arguments checked: centres (M, S, 3), axes (M, S, 2, 3), names
    (M,) and the action-line ends [origins, insertions] ((M, 3) each or None)."""
    centres = _array(slice_centres, "slice_centres", (None, None, 3))
    n_muscles, n_slices = centres.shape[:2]
    if n_muscles == 0 or n_slices == 0:
        raise InputError(f"slice_centres: expected at least one muscle and slice, {centres.shape}")
    axes = _array(slice_axes, "slice_axes", (n_muscles, n_slices, 2, 3))
    muscle_names = _names(muscle_names, "muscle_names", n_muscles)
    ends = [
        None if e is None else _array(e, name, (n_muscles, 3))
        for e, name in (
            (muscle_origins, "muscle_origins"),
            (muscle_insertions, "muscle_insertions"),
        )
    ]
    return centres, axes, muscle_names, ends


def fit_criteria(
    *,
    skin_vertices: np.ndarray,
    skin_faces: np.ndarray,
    bone_vertices: np.ndarray,
    bone_faces: np.ndarray,
    bone_offsets: np.ndarray,
    bone_names: Sequence[str],
    slice_centres: np.ndarray,
    slice_axes: np.ndarray,
    muscle_names: Sequence[str],
    segment_names: Sequence[str],
    axial_scale: np.ndarray,
    cross_scale: np.ndarray,
    n_samples: int = 20,
    device: str = "cpu",
    muscle_origins: np.ndarray | None = None,
    muscle_insertions: np.ndarray | None = None,
    sagittal_x: float | None = None,
) -> dict[str, Any]:
    """All fit-quality criteria of a fit, as a JSON-ready dict (see the module docstring).

    Over 100 lines only for its argument list, their documentation and the result's layout:
    the checks are `_bone_arrays` / `_muscle_arrays`, the work the `*_criterion` functions.

    Args:
        skin_vertices: (V, 3) skin, metres; skin_faces: (F, 3) triangles, closed, outward.
        bone_vertices: (N, 3) every bone's vertices, bone after bone, metres.
        bone_faces: (K, 3) triangles, indices into `bone_vertices` (global, not per bone); each
            triangle's vertices belong to one bone.
        bone_offsets: (B+1,) bone b owns vertices bone_offsets[b]:bone_offsets[b+1].
        bone_names: B names (left/right by `pair_left_right`; pass MyoFullBody's mesh names,
            whose geom names spell some left hand bones differently: `firstmc_l` / `1mc_r`).
        slice_centres: (M, S, 3) muscle slice centres, metres.
        slice_axes: (M, S, 2, 3) slice ellipse axis vectors A0, A1 (lengths = semi-axes).
        muscle_names: M names.
        segment_names: J segment names; axial_scale, cross_scale: (J,) their LS/LC factors.
        n_samples: samples per slice rim (at least 3).
        device: Warp device.
        muscle_origins, muscle_insertions: (M, 3) action-line ends, used only to close the
            muscle meshes for the volume and fat criteria (default: flat caps at the first and
            last slice).
        sagittal_x: x of the left/right mirror plane, metres (built-in bodies: 0.0); default
            the mean x of the skin vertices.

    Raises:
        InputError: an array of the wrong shape, non-finite values, bad indices or offsets,
            name lists of the wrong length, a bone without triangles, a non-positive skin
            volume; the message names the argument.
    """
    skin_v = _array(skin_vertices, "skin_vertices", (None, 3))
    if len(skin_v) == 0:
        raise InputError("skin_vertices: expected at least one vertex")
    skin_f = _faces(_array(skin_faces, "skin_faces", (None, 3), int), len(skin_v), "skin_faces")
    bone_v, bone_f, offsets, bone_names, face_bone = _bone_arrays(
        bone_vertices, bone_faces, bone_offsets, bone_names
    )
    n_bones = len(offsets) - 1
    centres, axes, muscle_names, ends = _muscle_arrays(
        slice_centres, slice_axes, muscle_names, muscle_origins, muscle_insertions
    )
    n_muscles, n_slices = centres.shape[:2]
    segment_names = _names(segment_names, "segment_names", len(segment_names))
    axial = _array(axial_scale, "axial_scale", (len(segment_names),))
    cross = _array(cross_scale, "cross_scale", (len(segment_names),))
    if not (isinstance(n_samples, int | np.integer) and n_samples >= 3):
        raise InputError(f"n_samples: expected an integer >= 3, got {n_samples!r}")
    x0 = float(skin_v[:, 0].mean()) if sagittal_x is None else float(sagittal_x)
    if not math.isfinite(x0):
        raise InputError(f"sagittal_x: expected a finite number, got {sagittal_x!r}")

    samples = slice_samples(centres, axes, n_samples).reshape(-1, 3)
    sample_muscle = np.repeat(np.arange(n_muscles), n_slices * n_samples)
    vertex_bone = np.repeat(np.arange(n_bones), np.diff(offsets))
    muscle_v, muscle_f, muscle_off = muscle_meshes(centres, axes, n_samples, *ends)
    from fitting.criteria_scene import CriteriaScene

    scene = CriteriaScene(skin_v, skin_f, device)
    scene.add_parts("bones", bone_v, bone_f, offsets, face_bone)
    muscle_of_face = np.repeat(np.arange(n_muscles), len(muscle_f) // n_muscles)
    capsules = muscle_capsules(centres, axes, *ends)
    scene.add_parts("muscles", muscle_v, muscle_f, muscle_off, muscle_of_face, capsules)
    return {
        "format": CRITERIA_FORMAT,
        "version": CRITERIA_VERSION,
        "counts": {
            "skin_vertices": len(skin_v),
            "bones": n_bones,
            "bone_vertices": len(bone_v),
            "muscles": n_muscles,
            "slices_per_muscle": n_slices,
            "samples_per_slice": int(n_samples),
            "muscle_samples": len(samples),
        },
        "muscle_samples_in_skin": inside_skin_criterion(
            scene, samples, sample_muscle, muscle_names, "muscles"
        ),
        "bone_vertices_in_skin": inside_skin_criterion(
            scene, bone_v, vertex_bone, bone_names, "bones"
        ),
        "muscle_bone_penetration": penetration_criterion(
            scene, samples, sample_muscle, muscle_names, bone_names
        ),
        "fat_thickness": fat_thickness_criterion(scene, skin_v, muscle_v, muscle_f),
        "scale_factors": scale_factor_criterion(segment_names, axial, cross),
        "volumes": volume_criterion(
            skin_v, skin_f, bone_v, bone_f, offsets, muscle_v, muscle_f, muscle_off
        ),
        "symmetry": {
            "sagittal_x_m": x0,
            "plane": "given" if sagittal_x is not None else "skin mean x",
            "muscles": muscle_symmetry_criterion(centres, muscle_names, x0),
            "bones": bone_symmetry_criterion(scene, bone_v, offsets, bone_names, x0),
        },
    }


# --- the table ------------------------------------------------------------------------------


def _mm(x: float | None) -> str:
    return "-" if x is None else f"{1000.0 * x:.1f} mm"


def _pct(x: float) -> str:
    return f"{100.0 * x:.2f} %"


def format_criteria_table(criteria: dict[str, Any]) -> str:
    """A compact two-column summary of `fit_criteria`'s dict (or its JSON loaded back)."""
    muscles_in, bones_in = criteria["muscle_samples_in_skin"], criteria["bone_vertices_in_skin"]
    pen, fat = criteria["muscle_bone_penetration"], criteria["fat_thickness"]
    scale, volume, mirror = criteria["scale_factors"], criteria["volumes"], criteria["symmetry"]

    def worst(items: list, key: str = "name") -> str:
        return f", worst {items[0][key]}" if items else ""

    def outside(c: dict, label: str) -> str:
        # The farthest point and the largest share outside often belong to different groups.
        far = f" ({c['max_outside_name']})" if c.get("max_outside_name") else ""
        items = c[f"worst_{label}"]
        share = ""
        if items:
            w = items[0]
            share = f", largest share out {w['name']} ({_pct(w['outside_fraction'])})"
        return f"max {_mm(c['max_outside_m'])}{far}{share}"

    rows = [
        (
            "muscle samples inside skin",
            f"{_pct(muscles_in['fraction'])} ({muscles_in['outside']} of "
            f"{muscles_in['points']} out, "
            f"{outside(muscles_in, 'muscles')})",
        ),
        (
            "bone vertices inside skin",
            f"{_pct(bones_in['fraction'])} ({bones_in['outside']} of {bones_in['points']} out, "
            f"{outside(bones_in, 'bones')})",
        ),
        (
            "muscle samples in bone: max / p95",
            f"{_mm(pen['max_m'])} / {_mm(pen['p95_m'])} ({pen['penetrating_samples']} samples, "
            f"{_pct(pen['fraction'])}{worst(pen['worst_muscles'])})",
        ),
        (
            "fat layer p5 / p50 / p95",
            f"{_mm(fat['p5_m'])} / {_mm(fat['p50_m'])} / {_mm(fat['p95_m'])} "
            f"({fat['muscle_covered_vertices']} skin vertices over muscle, "
            f"{fat['vertices_inside_muscle']} inside one)",
        ),
        (
            "scale LS/LC axial / cross",
            f"{scale['axial_min']:.3f}..{scale['axial_max']:.3f} / "
            f"{scale['cross_min']:.3f}..{scale['cross_max']:.3f} "
            f"({len(scale['segments'])} segments)",
        ),
        (
            "volume bone / muscle of skin",
            f"{_pct(volume['bone_fraction'])} / {_pct(volume['muscle_fraction'])} "
            f"(skin {1000.0 * volume['skin_m3']:.1f} L)",
        ),
        (
            "symmetry muscles rms / max",
            f"{_mm(mirror['muscles']['rms_m'])} / {_mm(mirror['muscles']['max_m'])} "
            f"({mirror['muscles']['pairs']} pairs, plane x = {mirror['sagittal_x_m']:.4f} m)",
        ),
        (
            "symmetry bones centroid / surface",
            f"{_mm(mirror['bones']['centroid_rms_m'])} / "
            f"{_mm(mirror['bones']['surface_rms_m'])} rms, "
            f"max {_mm(mirror['bones']['surface_max_m'])} ({mirror['bones']['pairs']} pairs)",
        ),
    ]
    width = max(len(k) for k, _ in rows)
    lines = [f"{'fit criterion'.ljust(width)}  value", f"{'-' * width}  {'-' * 5}"]
    lines += [f"{k.ljust(width)}  {v}" for k, v in rows]
    return "\n".join(lines)
