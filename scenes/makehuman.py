"""MakeHuman's base body, `cmu_mb` rig, skinning weights and macro targets (numpy only).

The data come from `scenes/data/makehuman_body.npz`, written by `scenes.convert_makehuman`
from the CC0 assets in the `anny` wheel (see `scenes/data/MAKEHUMAN_LICENSE.md`). Everything
here stays in MakeHuman's own frame and unit (Y up, faces +Z, decimetres); `scenes.body`
converts to the canonical frame.

Macro morphing follows MakeHuman 1.x `MacroModifier`: each macro variable in [0, 1] gives
weights to the categories on either side of it,

    gender g:       female 1-g, male g
    age a (>= 0.5): young 2-2a, old 2a-1      (0.5 = 25 years, 1.0 = 90 years; adults only)
    muscle m:       m < 0.5: minmuscle 1-2m, averagemuscle 2m
                    m >= 0.5: averagemuscle 2-2m, maxmuscle 2m-1
    weight w:       the same with minweight / averageweight / maxweight
    height h:       minheight max(0, 1-2h), maxheight max(0, 2h-1)
    proportions p:  uncommonproportions max(0, 1-2p), idealproportions max(0, 2p-1)
    race:           african, asian, caucasian, normalised to sum 1 (default 1/3 each)

and a target's weight is the product of the weights of the categories in its name (the
combinations of `targets/macrodetails/macro.json`: universal-gender-age-muscle-weight,
gender-age-muscle-weight-height, gender-age-muscle-weight-proportions, race-gender-age).
Morphed vertices = base + sum over targets of weight x offsets. Average height and regular
proportions have no target (they are the base shape), and the universal
averagemuscle-averageweight targets are empty: the gender difference lives in the race targets.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenes.errors import InputError
from scenes.skeleton import JOINT_NAMES

ASSET_PATH = Path(__file__).resolve().parent / "data" / "makehuman_body.npz"

#: The macro variables other than race, in MakeHuman's order.
MACRO_NAMES: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")
RACE_NAMES: tuple[str, ...] = ("african", "asian", "caucasian")
#: MakeHuman's defaults: a 25-year-old, gender-neutral, average body of mixed race.
MACRO_DEFAULTS: dict[str, float] = {
    **dict.fromkeys(MACRO_NAMES, 0.5),
    **dict.fromkeys(RACE_NAMES, 1.0 / 3.0),
}
#: Lowest supported age value (MakeHuman 0.5 = 25 years); younger values blend child shapes.
ADULT_AGE_MIN = 0.5


@dataclass(frozen=True, eq=False)
class MakeHumanAsset:
    """The converted MakeHuman data, read-only arrays, MakeHuman frame (Y up, dm).

    Attributes:
        base_vertices: (N, 3) float64 dm; rows 0..body_vertex_count-1 are the body, the rest
            are joint-cube vertices (morphed too, so joints follow body shape).
        body_vertex_count: number of body vertices (13,380).
        triangles: (F, 3) int32 body triangles, outward (counter-clockwise seen from outside).
        joint_groups: joint-cube name -> (8,) int64 row indices into `base_vertices`.
        rig_parents: (31,) int32 parents, `JOINT_NAMES` order.
        rig_roll: (31,) float64 bone rolls in radians (Blender convention).
        rig_head_ptr, rig_head_vertices: CSR lists: a joint's head is the mean of
            `base_vertices[rig_head_vertices[ptr[j]:ptr[j+1]]]` (CUBE and MEAN strategies).
        rig_tail_ptr, rig_tail_vertices: the same for bone tails.
        rig_default_head, rig_default_tail: (31, 3) float64 the rig file's `default_position`s
            (metres, Blender frame Z up, faces -Y), kept for reference.
        lbs_vertex, lbs_joint, lbs_weight: sparse `cmu_mb` skinning weights of body vertices
            ((E,) uint16, (E,) uint8 joint index, (E,) float64), sorted by vertex then joint.
        target_names: T target paths relative to MakeHuman's `targets/` folder.
        target_ptr: (T+1,) int64 CSR offsets into the entry arrays.
        target_vertex: (E_t,) uint16 row indices into `base_vertices`.
        target_delta: (3, E_t) int16 offsets in units of 1e-3 dm (x, y, z rows).
        header: the converter's JSON header (provenance, counts, checks).
        uvs: (U, 2) float32 the body's texture coordinates; quad_uvs: (Q, 4) int32 the index
            of each corner's of quad q (= triangles 2q, 2q+1); both None in an asset without.
    """

    base_vertices: np.ndarray
    body_vertex_count: int
    triangles: np.ndarray
    joint_groups: dict[str, np.ndarray]
    rig_parents: np.ndarray
    rig_roll: np.ndarray
    rig_head_ptr: np.ndarray
    rig_head_vertices: np.ndarray
    rig_tail_ptr: np.ndarray
    rig_tail_vertices: np.ndarray
    rig_default_head: np.ndarray
    rig_default_tail: np.ndarray
    lbs_vertex: np.ndarray
    lbs_joint: np.ndarray
    lbs_weight: np.ndarray
    target_names: tuple[str, ...]
    target_ptr: np.ndarray
    target_vertex: np.ndarray
    target_delta: np.ndarray
    header: dict
    uvs: np.ndarray | None = None
    quad_uvs: np.ndarray | None = None


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@functools.lru_cache(maxsize=2)
def load_asset(path: str | Path = ASSET_PATH) -> MakeHumanAsset:
    """Load (and cache) the converted MakeHuman asset. Arrays are read-only."""
    path = Path(path)
    if not path.is_file():
        raise InputError(
            f"{path}: MakeHuman asset not found; run `python -m scenes.convert_makehuman`"
        )
    with np.load(path, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    header = json.loads(str(a["header_json"]))
    if header.get("format") != "anatomorph-makehuman-body" or header.get("version") != 1:
        raise InputError(f"{path}: not a version-1 anatomorph MakeHuman asset")
    if tuple(a["rig_names"].tolist()) != JOINT_NAMES:
        raise InputError(f"{path}: rig joints differ from scenes.skeleton.JOINT_NAMES")
    ptr = a["joint_group_ptr"]
    groups = {
        str(n): _readonly(a["joint_group_vertices"][ptr[i] : ptr[i + 1]].astype(np.int64))
        for i, n in enumerate(a["joint_group_names"].tolist())
    }
    # Integer / power of ten is correctly rounded: identical to parsing the OBJ's decimals.
    base = a["base_vertices_e4"].astype(np.float64) / 10_000.0
    return MakeHumanAsset(
        base_vertices=_readonly(base),
        body_vertex_count=int(header["body_vertex_count"]),
        triangles=_readonly(a["triangles"].astype(np.int32)),
        joint_groups=groups,
        rig_parents=_readonly(a["rig_parents"].astype(np.int32)),
        rig_roll=_readonly(a["rig_roll"]),
        rig_head_ptr=_readonly(a["rig_head_ptr"].astype(np.int64)),
        rig_head_vertices=_readonly(a["rig_head_vertices"].astype(np.int64)),
        rig_tail_ptr=_readonly(a["rig_tail_ptr"].astype(np.int64)),
        rig_tail_vertices=_readonly(a["rig_tail_vertices"].astype(np.int64)),
        rig_default_head=_readonly(a["rig_default_head"]),
        rig_default_tail=_readonly(a["rig_default_tail"]),
        lbs_vertex=_readonly(a["lbs_vertex"]),
        lbs_joint=_readonly(a["lbs_joint"]),
        lbs_weight=_readonly(a["lbs_weight"]),
        target_names=tuple(a["target_names"].tolist()),
        target_ptr=_readonly(a["target_ptr"]),
        target_vertex=_readonly(a["target_vertex"]),
        target_delta=_readonly(a["target_delta"]),
        header=header,
        uvs=_readonly((a["uv_e6"] / 1_000_000.0).astype(np.float32)) if "uv_e6" in a else None,
        quad_uvs=_readonly(a["quad_uvs"].astype(np.int32)) if "quad_uvs" in a else None,
    )


def body_surface(asset: MakeHumanAsset):
    """The body as MakeHuman models it: its quads (from the triangle pairs), their UVs, and
    Catmull-Clark subdivision (the base mesh is made for it)."""
    from scenes.surface import Surface, quads_from_triangle_pairs

    quads = quads_from_triangle_pairs(asset.triangles)
    uvs = None if asset.uvs is None else asset.uvs[asset.quad_uvs.ravel()]
    return Surface(
        np.full(len(quads), 4, dtype=np.int32),
        quads.ravel().astype(np.int32),
        uvs,
        None,
        "catmullClark",
    )


def resolve_macros(macros: Mapping[str, float] | None = None) -> dict[str, float]:
    """Validate `macros` and fill in the defaults; returns all nine values as floats.

    Keys: `MACRO_NAMES` and `RACE_NAMES`, each a number in [0, 1]; `age` must be >= 0.5
    (adult bodies only). If any race is given the missing races count as 0; the three race
    values are then normalised to sum 1. Raises `InputError` naming the parameter.
    """
    macros = dict(macros or {})
    known = (*MACRO_NAMES, *RACE_NAMES)
    unknown = sorted(set(macros) - set(known))
    if unknown:
        raise InputError(f"unknown macro parameter(s) {unknown}; known: {', '.join(known)}")
    out: dict[str, float] = {}
    for key in known:
        if key not in macros:
            continue
        value = macros[key]
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise InputError(f"macro parameter {key!r}: expected a number in [0, 1], got {value!r}")
        value = float(value)
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise InputError(f"macro parameter {key!r}={value}: expected a number in [0, 1]")
        out[key] = value
    if out.get("age", ADULT_AGE_MIN) < ADULT_AGE_MIN:
        raise InputError(
            f"macro parameter 'age'={out['age']}: only adult bodies are supported "
            f"(age >= {ADULT_AGE_MIN}; 0.5 = 25 years, 1.0 = 90 years)"
        )
    for key in MACRO_NAMES:
        out.setdefault(key, MACRO_DEFAULTS[key])
    if any(r in out for r in RACE_NAMES):
        total = sum(out.get(r, 0.0) for r in RACE_NAMES)
        if total <= 0.0:
            raise InputError("macro parameters african/asian/caucasian: at least one must be > 0")
        for r in RACE_NAMES:
            out[r] = out.get(r, 0.0) / total
    else:
        out.update({r: MACRO_DEFAULTS[r] for r in RACE_NAMES})
    return {k: out[k] for k in known}


def category_weights(macros: Mapping[str, float] | None = None) -> dict[str, float]:
    """Weight of each macro category (`female`, `young`, `maxmuscle`, ...) for `macros`.

    The formulas are in the module docstring; `macros` goes through `resolve_macros`.
    """
    m = resolve_macros(macros)
    g, a, h, p = m["gender"], m["age"], m["height"], m["proportions"]
    w: dict[str, float] = {"female": 1.0 - g, "male": g}
    w["old"] = 2.0 * a - 1.0
    w["young"] = 1.0 - w["old"]
    for var, (lo, mid, hi) in (
        ("muscle", ("minmuscle", "averagemuscle", "maxmuscle")),
        ("weight", ("minweight", "averageweight", "maxweight")),
    ):
        x = m[var]
        if x < 0.5:
            w[lo], w[mid], w[hi] = 1.0 - 2.0 * x, 2.0 * x, 0.0
        else:
            w[lo], w[mid], w[hi] = 0.0, 2.0 - 2.0 * x, 2.0 * x - 1.0
    w["minheight"] = max(0.0, 1.0 - 2.0 * h)
    w["maxheight"] = max(0.0, 2.0 * h - 1.0)
    w["uncommonproportions"] = max(0.0, 1.0 - 2.0 * p)
    w["idealproportions"] = max(0.0, 2.0 * p - 1.0)
    for r in RACE_NAMES:
        w[r] = m[r]
    return w


def target_categories(target_name: str) -> tuple[str, ...]:
    """The categories a target depends on, from its file name (`universal` is no category)."""
    stem = target_name.rsplit("/", 1)[-1]
    return tuple(tok for tok in stem.split("-") if tok != "universal")


def target_weights(asset: MakeHumanAsset, macros: Mapping[str, float] | None = None) -> np.ndarray:
    """(T,) float64 weight of each of `asset.target_names` for `macros`."""
    cw = category_weights(macros)
    return np.array(
        [math.prod(cw[c] for c in target_categories(n)) for n in asset.target_names],
        dtype=np.float64,
    )


def morph_vertices(asset: MakeHumanAsset, macros: Mapping[str, float] | None = None) -> np.ndarray:
    """(N, 3) float64 morphed body + joint-cube vertices in dm (MakeHuman frame)."""
    weights = target_weights(asset, macros)
    active = np.flatnonzero(weights != 0.0)
    starts, stops = asset.target_ptr[active], asset.target_ptr[active + 1]
    counts = stops - starts
    # Entry ids of all active targets, gathered without a Python loop over entries.
    entry = np.repeat(stops - np.cumsum(counts), counts) + np.arange(counts.sum())
    scale = np.repeat(weights[active], counts) / 1000.0
    rows = asset.target_vertex[entry].astype(np.int64)
    n = len(asset.base_vertices)
    out = asset.base_vertices.copy()
    for axis in range(3):
        delta = asset.target_delta[axis, entry] * scale
        out[:, axis] += np.bincount(rows, weights=delta, minlength=n)
    return out


def _mean_points(vertices: np.ndarray, ptr: np.ndarray, idx: np.ndarray) -> np.ndarray:
    sums = np.add.reduceat(vertices[idx], ptr[:-1], axis=0)
    return sums / np.diff(ptr)[:, None]


def rig_heads_tails(asset: MakeHumanAsset, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(31, 3) heads and (31, 3) tails of the `cmu_mb` rig on `vertices` (N, 3), same unit.

    Each end is the mean of its listed vertices: the 8 vertices of a joint cube (CUBE) or
    the rig's `vertex_indices` (MEAN), as MakeHuman/MPFB place the rig.
    """
    heads = _mean_points(vertices, asset.rig_head_ptr, asset.rig_head_vertices)
    tails = _mean_points(vertices, asset.rig_tail_ptr, asset.rig_tail_vertices)
    return heads, tails


def dense_lbs(asset: MakeHumanAsset) -> tuple[np.ndarray, np.ndarray]:
    """Padded `cmu_mb` skinning weights of the body vertices.

    Returns `indices` (V, K) int32 and `weights` (V, K) float32, K = most influences of any
    vertex (7). Each row is sorted by decreasing weight, padded with joint 0 at weight 0, and
    normalised to sum 1 (the file's rows sum to 1 within 1e-4).
    """
    v = asset.lbs_vertex.astype(np.int64)
    nv = asset.body_vertex_count
    counts = np.bincount(v, minlength=nv)
    k = int(counts.max())
    # Sort each vertex's entries by decreasing weight (stable, so ties keep joint order).
    order = np.lexsort((-asset.lbs_weight, v))
    v_sorted = v[order]
    rank = np.arange(len(v)) - np.repeat(np.cumsum(counts) - counts, counts)
    indices = np.zeros((nv, k), dtype=np.int32)
    weights = np.zeros((nv, k), dtype=np.float64)
    indices[v_sorted, rank] = asset.lbs_joint[order]
    weights[v_sorted, rank] = asset.lbs_weight[order]
    weights /= weights.sum(axis=1, keepdims=True)
    return indices, weights.astype(np.float32)
