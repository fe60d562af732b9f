"""Target skins: the `Body` type, built-in MakeHuman bodies and user-supplied skins.

Built-in bodies are MakeHuman's base mesh morphed by macro parameters (`scenes.makehuman`),
converted to the canonical frame (Z up, faces -Y, left +X, metres) and placed with the feet on
the floor (min z = 0) and the pelvis joint (`Hips` head) over x = y = 0. Their skeleton is the
`cmu_mb` rig placed on the morphed joint cubes, and their LBS weights are MakeHuman's.

User skins: `load_user_body(mesh, skeleton_json)`. The skeleton JSON format (version 1)::

    {
      "format": "anatomorph-skeleton",
      "version": 1,
      "unit": "m",              # optional: "m" (default), "dm", "cm", "mm" or metres per unit
      "up": "Z",                # optional: "Z" (default, canonical: faces -Y, left +X) or "Y"
                                #   (Y up, faces +Z, left +X, as MakeHuman / BVH), or any
                                #   signed axis ("-Z", "+X", ...) together with "front"
      "front": "-Y",            # optional: the axis the subject faces (default -Y for Z up,
                                #   +Z for Y up; required for other up axes)
      "joints": {
        "Hips":      {"position": [x, y, z], "parent": null},
        "LHipJoint": {"position": [x, y, z], "parent": "Hips"},
        "LeftUpLeg": {"position": [x, y, z], "parent": "LHipJoint", "tail": [x, y, z]},
        ...
      }
    }

`unit`, `up` and `front` apply to the mesh file and to every position. All 31 `cmu_mb` joints
(`scenes.skeleton.JOINT_NAMES`) are required with their `cmu_mb` parents; `position` is the
joint centre (bone head) and must lie inside the skin. `tail` is optional: by default a joint's
tail is the mean of its children's heads (children whose head coincides with the joint's, such
as LHipJoint/RHipJoint under Hips, are left out), and a leaf's tail extends the parent bone's
direction by `LEAF_TAIL_FRACTION` of the parent bone's length. `save_skeleton_json(body, path)`
writes this format (with tails) for any body, so a built-in body gives a template.

Optional `"landmarks": {"joint-l-finger-2-1": [x, y, z], ...}`: extra named skin joints
beyond the 31 (the MakeHuman joint-cube names: `joint-{l,r}-hand`, `joint-{l,r}-finger-N-K`
for fingers N = 1..5 and K = 1..4 from knuckle to tip, `joint-{l,r}-toe-3-1` and `-3-4`). With
them the fit places every finger, thumb and toe bone on the skin's own digit joints
(`fitting.digits`); without them digit bones follow their hand and foot segments. Templates
from built-in bodies carry all of them.

The skin must be a closed (watertight), consistently wound triangle mesh; it may be wound
inward (it is then flipped). Exact duplicate vertices (STL, split seams) are welded and
unreferenced vertices dropped before the checks. User skins with a skeleton JSON carry no
skinning weights: they get `nearest_bone_weights` (each vertex bound to its 2 nearest bones,
weights proportional to 1 / distance^2) so LBS baselines still run.

A skin without a skeleton JSON (`load_user_body(mesh)`) is rigged automatically by
`scenes.autorig`: unit, up axis and facing from the mesh, the MakeHuman template registered
to it, and its joints, landmarks and painted weights carried over.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scenes.atomic import write_text_atomic
from scenes.errors import InputError, SkinError
from scenes.frames import MAKEHUMAN_UNIT_M, yup_points_to_canonical
from scenes.mesh_volume import mesh_volume
from scenes.skeleton import JOINT_INDEX, JOINT_NAMES, JOINT_PARENTS, JOINT_TABLE, Skeleton

SKELETON_FORMAT = "anatomorph-skeleton"
SKELETON_VERSION = 1
UNITS_M: dict[str, float] = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001}
#: A leaf bone's default length as a fraction of its parent bone's length.
LEAF_TAIL_FRACTION = 0.5
#: Influences per vertex of the fallback weights for user skins.
FALLBACK_INFLUENCES = 2
#: The landmarks the fit places digit bones on (`fitting.digits`): with any landmark given,
#: all of these are required.
DIGIT_LANDMARKS: tuple[str, ...] = tuple(
    name
    for side in ("l", "r")
    for name in (
        f"joint-{side}-hand",
        *(f"joint-{side}-finger-{n}-{k}" for n in range(1, 6) for k in range(1, 5)),
        f"joint-{side}-toe-3-1",
        f"joint-{side}-toe-3-4",
    )
)
#: A digit landmark may lie this far outside the skin (fingertip joint cubes touch it), m.
LANDMARK_OUTSIDE_M = 0.01
#: Plausible heights of a body (the skin's vertical extent after `unit`), m.
HEIGHT_RANGE_M = (0.3, 3.0)
#: The joints' vertical spread over the skin's height (0.9 on the built-in bodies).
JOINT_SPREAD_RANGE = (0.5, 1.2)
#: The skin's vertical extent over its largest horizontal one must be at least this (a T-pose
#: spans about its height; a Y-up mesh declared Z up spans its depth vertically).
MIN_UPRIGHT_RATIO = 0.6

#: Built-in bodies: one-line description and MakeHuman macro parameters (see scenes.makehuman).
BUILTIN_BODIES: dict[str, dict] = {
    "john": {
        "description": "average adult male",
        "macros": {"gender": 1.0, "age": 0.5, "muscle": 0.5, "weight": 0.5, "height": 0.5},
    },
    "eric": {
        "description": "tall, thin adult male",
        "macros": {"gender": 1.0, "age": 0.5, "muscle": 0.25, "weight": 0.05, "height": 0.58},
    },
    "mary": {
        "description": "average adult female",
        "macros": {"gender": 0.0, "age": 0.5, "muscle": 0.5, "weight": 0.5, "height": 0.55},
    },
    "max": {
        "description": "muscular, heavy adult male",
        "macros": {"gender": 1.0, "age": 0.5, "muscle": 0.9, "weight": 0.85, "height": 0.5},
    },
}


@dataclass(frozen=True, eq=False)
class Body:
    """A target skin with its rest skeleton, canonical frame, metres.

    Attributes:
        name: body name.
        vertices: (V, 3) float64 skin vertex positions, metres.
        faces: (F, 3) int32 triangles, outward (counter-clockwise seen from outside).
        skeleton: the 31-joint `cmu_mb` rest skeleton.
        lbs_indices: (V, K) int32 joint indices of each vertex's influences.
        lbs_weights: (V, K) float32 weights, padded with 0 (index 0), rows sum to 1.
        macros: MakeHuman macro parameters used (all nine resolved values); empty for user skins.
        source: where the body came from (e.g. "makehuman:anny==0.6.2" or a file path).
        landmarks: extra named skin points beyond the 31 joints, metres: for built-in bodies the
            centre of every MakeHuman joint cube (e.g. "joint-l-finger-2-3", "joint-l-toe-3-4"),
            which the fit uses to place finger and toe bones; empty for user skins.
        lbs_painted: the LBS weights were painted by an artist (MakeHuman's cmu_mb weights:
            built-in bodies, and scans rigged by `scenes.autorig`, which carries them over),
            not the `nearest_bone_weights` fallback of user skins with a skeleton JSON.
        surface: the skin as given (`scenes.surface.Surface`: polygons, UVs, texture), whose
            triangulation is `faces`; None where only triangles are known.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    skeleton: Skeleton
    lbs_indices: np.ndarray
    lbs_weights: np.ndarray
    macros: dict[str, float] = field(default_factory=dict)
    source: str = ""
    landmarks: dict[str, np.ndarray] = field(default_factory=dict)
    lbs_painted: bool = True
    surface: Any = None

    def __post_init__(self) -> None:
        v, f = self.vertices, self.faces
        if v.ndim != 2 or v.shape[1] != 3 or v.dtype != np.float64:
            raise ValueError(f"vertices must be (V, 3) float64, got {v.shape} {v.dtype}")
        if f.ndim != 2 or f.shape[1] != 3 or f.dtype != np.int32:
            raise ValueError(f"faces must be (F, 3) int32, got {f.shape} {f.dtype}")
        shape = self.lbs_indices.shape
        if shape != self.lbs_weights.shape or shape[0] != len(v):
            raise ValueError(f"lbs_indices/lbs_weights must be (V, K), got {shape}")
        if self.lbs_indices.dtype != np.int32 or self.lbs_weights.dtype != np.float32:
            raise ValueError("lbs_indices must be int32 and lbs_weights float32")

    @property
    def height_m(self) -> float:
        """Vertical (z) extent of the skin, metres."""
        return float(self.vertices[:, 2].max() - self.vertices[:, 2].min())

    @property
    def volume_m3(self) -> float:
        """Signed volume enclosed by the skin, m^3 (positive for outward winding)."""
        return mesh_volume(self.vertices, self.faces)

    @property
    def mass_kg(self) -> float:
        """Mass estimate: volume x 1000 kg/m^3 (the density of water), kg."""
        return self.volume_m3 * 1000.0

    def lbs_dense(self) -> np.ndarray:
        """(V, J) float32 dense skinning weight matrix, J = number of joints."""
        dense = np.zeros((len(self.vertices), len(self.skeleton.names)), dtype=np.float32)
        rows = np.repeat(np.arange(len(self.vertices)), self.lbs_indices.shape[1])
        np.add.at(dense, (rows, self.lbs_indices.ravel()), self.lbs_weights.ravel())
        return dense

    def to_trimesh(self):
        """The skin as a `trimesh.Trimesh` (vertex order kept, no processing)."""
        import trimesh

        return trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)


def _readonly(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.setflags(write=False)


# --- built-in bodies --------------------------------------------------------------------------


def body_from_macros(macros: Mapping[str, float] | None = None, name: str = "custom") -> Body:
    """A MakeHuman body for `macros` (see `scenes.makehuman.resolve_macros`), placed with
    min z = 0 and the `Hips` head at x = y = 0. Bad macros raise `InputError`."""
    from scenes import makehuman as mh

    resolved = mh.resolve_macros(macros)
    asset = mh.load_asset()
    morphed = mh.morph_vertices(asset, resolved)
    heads_mh, tails_mh = mh.rig_heads_tails(asset, morphed)
    nv = asset.body_vertex_count
    vertices = yup_points_to_canonical(morphed[:nv], MAKEHUMAN_UNIT_M)
    heads = yup_points_to_canonical(heads_mh, MAKEHUMAN_UNIT_M)
    tails = yup_points_to_canonical(tails_mh, MAKEHUMAN_UNIT_M)
    hips = heads[JOINT_INDEX["Hips"]]
    shift = np.array([-hips[0], -hips[1], -vertices[:, 2].min()])
    vertices, heads, tails = vertices + shift, heads + shift, tails + shift
    indices, weights = mh.dense_lbs(asset)
    faces = np.array(asset.triangles, dtype=np.int32)
    _readonly(vertices, heads, tails, indices, weights, faces)
    skeleton = Skeleton(JOINT_NAMES, np.array(JOINT_PARENTS), heads, tails)
    _readonly(skeleton.parents)
    source = f"makehuman:{asset.header['source']['requirement']}"
    landmarks = {
        group: yup_points_to_canonical(morphed[rows].mean(axis=0), MAKEHUMAN_UNIT_M) + shift
        for group, rows in asset.joint_groups.items()
    }
    _readonly(*landmarks.values())
    return Body(
        name,
        vertices,
        faces,
        skeleton,
        indices,
        weights,
        resolved,
        source,
        landmarks,
        surface=mh.body_surface(asset),
    )


@functools.lru_cache(maxsize=len(BUILTIN_BODIES))
def builtin_body(name: str) -> Body:
    """One of `BUILTIN_BODIES` (cached; arrays are read-only). Unknown name -> InputError."""
    if name not in BUILTIN_BODIES:
        raise InputError(f"unknown built-in body {name!r}; known: {', '.join(BUILTIN_BODIES)}")
    return body_from_macros(BUILTIN_BODIES[name]["macros"], name=name)


# --- mesh checks ------------------------------------------------------------------------------


def weld_exact_duplicates(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge bit-identical vertices, drop unreferenced vertices and collapsed faces.

    Vertex order is kept (first occurrence); a mesh without duplicates or unused vertices
    comes back unchanged.
    """
    _, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    canonical = first[inverse.ravel()]  # each vertex -> its first identical copy
    faces = canonical[faces]
    faces = faces[
        (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    ]
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.ravel()] = True
    new_index = np.cumsum(used) - 1
    return vertices[used], new_index[faces]


def edge_report(faces: np.ndarray) -> dict[str, int]:
    """Topology counts of a triangle mesh.

    Returns `boundary_edges` (undirected edges used by one face), `holes` (connected loops of
    boundary edges), `nonmanifold_edges` (used by more than two faces) and `misoriented_edges`
    (interior edges traversed twice in the same direction: inconsistent winding).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    uniq, counts = np.unique(undirected, axis=0, return_counts=True)
    boundary = uniq[counts == 1]
    holes = 0
    if len(boundary):
        nodes, local = np.unique(boundary, return_inverse=True)
        local = local.reshape(-1, 2)
        n = len(nodes)
        graph = coo_matrix((np.ones(len(local)), (local[:, 0], local[:, 1])), shape=(n, n))
        holes = int(connected_components(graph, directed=False)[0])
    _, dir_counts = np.unique(directed, axis=0, return_counts=True)
    return {
        "boundary_edges": len(boundary),
        "holes": holes,
        "nonmanifold_edges": int(np.sum(counts > 2)),
        "misoriented_edges": int(np.sum(dir_counts > 1)),
    }


def check_skin(vertices: np.ndarray, faces: np.ndarray, where: str) -> np.ndarray:
    """Validate a skin; returns its faces wound outward. Raises SkinError naming `where`."""
    if len(vertices) == 0 or len(faces) == 0:
        raise SkinError(
            f"{where}: the mesh is empty ({len(vertices)} vertices, {len(faces)} faces)"
        )
    if not np.all(np.isfinite(vertices)):
        raise SkinError(f"{where}: the mesh has non-finite vertex coordinates")
    report = edge_report(faces)
    if report["boundary_edges"]:
        raise SkinError(
            f"{where}: the skin is not watertight: {report['holes']} holes / "
            f"{report['boundary_edges']} boundary edges"
        )
    if report["nonmanifold_edges"]:
        raise SkinError(
            f"{where}: the skin is not manifold: {report['nonmanifold_edges']} edges are "
            "shared by more than two faces"
        )
    if report["misoriented_edges"]:
        raise SkinError(
            f"{where}: inconsistent winding: {report['misoriented_edges']} edges are traversed "
            "twice in the same direction (neighbouring faces point opposite ways)"
        )
    if mesh_volume(vertices, faces) < 0.0:
        faces = faces[:, ::-1].copy()
    return faces


# --- skeleton JSON ----------------------------------------------------------------------------


def _xyz(value, where: str) -> np.ndarray:
    arr = None
    numbers = isinstance(value, list | tuple) and all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in value
    )
    if numbers:  # JSON true/false/strings are not coordinates
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            arr = None
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise SkinError(f"{where}: expected a list of 3 finite numbers, got {value!r}")
    return arr


def _unit_m(value, where: str) -> float:
    if isinstance(value, str) and value in UNITS_M:
        return UNITS_M[value]
    if isinstance(value, int | float) and not isinstance(value, bool):
        if math.isfinite(value) and value > 0:
            return float(value)
    raise SkinError(
        f"{where}: expected one of {', '.join(map(repr, UNITS_M))} or metres per unit (> 0), "
        f"got {value!r}"
    )


#: The facing implied by the two classic up axes.
DEFAULT_FRONT = {"Z": "-Y", "+Z": "-Y", "Y": "+Z", "+Y": "+Z"}


def _to_canonical(points: np.ndarray, unit_m: float, rotation: np.ndarray) -> np.ndarray:
    return (np.asarray(points, dtype=np.float64) @ rotation.T) * unit_m


def file_rotation(up: str, front: str | None, where: str) -> np.ndarray:
    """(3, 3) rotation file axes -> canonical for skeleton-JSON `up` / `front` values."""
    from scenes.frames import axes_to_canonical

    if front is None:
        if up not in DEFAULT_FRONT:
            raise SkinError(f"{where}: field 'front' is required with up {up!r}")
        front = DEFAULT_FRONT[up]
    try:
        return axes_to_canonical(up, front)
    except ValueError as exc:
        raise SkinError(f"{where}: fields 'up' / 'front': {exc}") from None


def _skeleton_file_json(path: Path):
    """The JSON value in `path`; SkinError naming the file when it cannot be read or parsed."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SkinError(f"{path}: skeleton file not found") from None
    except IsADirectoryError:
        raise SkinError(f"{path}: is a folder, expected a skeleton JSON file") from None
    except OSError as exc:
        raise SkinError(f"{path}: cannot read the skeleton file ({exc.strerror})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SkinError(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise SkinError(f"{path}: not valid JSON (nested too deeply)") from None


def read_skeleton_json(path: str | Path) -> dict:
    """Parse and validate a skeleton JSON (format above).

    Returns {"unit_m": float, "up": str, "rotation": (3, 3) file axes -> canonical,
    "heads": (31, 3), "tails": (31, 3) with NaN rows where no tail was given, "landmarks"},
    positions in the file's unit and axes. Raises SkinError.
    """
    path = Path(path)
    data = _skeleton_file_json(path)
    if not isinstance(data, dict):
        raise SkinError(f"{path}: expected a JSON object at the top level")
    allowed = {"format", "version", "unit", "up", "front", "joints", "name", "landmarks"}
    extra = sorted(set(data) - allowed)
    if extra:
        raise SkinError(f"{path}: unknown field(s) {extra}; allowed: {sorted(allowed)}")
    if data.get("format") != SKELETON_FORMAT:
        raise SkinError(f"{path}: field 'format': expected {SKELETON_FORMAT!r}")
    if data.get("version") != SKELETON_VERSION:
        raise SkinError(f"{path}: field 'version': expected {SKELETON_VERSION}")
    unit_m = _unit_m(data.get("unit", "m"), f"{path}: field 'unit'")
    up = data.get("up", "Z")
    front = data.get("front")
    axes = {f"{sign}{a}" for sign in ("", "+", "-") for a in "XYZ"}
    if up not in axes:
        raise SkinError(f"{path}: field 'up': expected 'Z', 'Y' or a signed axis, got {up!r}")
    if front is not None and front not in axes:
        raise SkinError(f"{path}: field 'front': expected a signed axis, got {front!r}")
    rotation = file_rotation(up, front, str(path))
    joints = data.get("joints")
    if not isinstance(joints, dict):
        raise SkinError(f"{path}: field 'joints': expected an object of joint name -> joint")
    unknown = sorted(set(joints) - set(JOINT_NAMES))
    missing = [n for n in JOINT_NAMES if n not in joints]
    if unknown or missing:
        parts = []
        if missing:
            parts.append(f"missing joint(s) {missing}")
        if unknown:
            parts.append(f"unknown joint(s) {unknown}")
        raise SkinError(
            f"{path}: field 'joints': {'; '.join(parts)}; the 31 cmu_mb joints are required: "
            + ", ".join(JOINT_NAMES)
        )
    heads = np.zeros((len(JOINT_NAMES), 3))
    tails = np.full((len(JOINT_NAMES), 3), np.nan)
    for name, parent in JOINT_TABLE:
        joint = joints[name]
        where = f"{path}: joints.{name}"
        if not isinstance(joint, dict):
            raise SkinError(f"{where}: expected an object with 'position' and 'parent'")
        extra = sorted(set(joint) - {"position", "parent", "tail"})
        if extra:
            raise SkinError(f"{where}: unknown field(s) {extra}; allowed: position, parent, tail")
        if "position" not in joint:
            raise SkinError(f"{where}: field 'position' is missing")
        heads[JOINT_INDEX[name]] = _xyz(joint["position"], f"{where}.position")
        expected = parent or None
        if joint.get("parent", "<missing>") != expected:
            raise SkinError(
                f"{where}.parent: expected {expected!r} (the cmu_mb hierarchy), "
                f"got {joint.get('parent', '<missing>')!r}"
            )
        if "tail" in joint:
            tails[JOINT_INDEX[name]] = _xyz(joint["tail"], f"{where}.tail")
    landmarks = data.get("landmarks", {})
    if not isinstance(landmarks, dict):
        raise SkinError(f"{path}: field 'landmarks': expected an object of name -> [x, y, z]")
    if landmarks:
        from scenes.makehuman import load_asset

        known = set(load_asset().joint_groups)
        unknown = sorted(set(landmarks) - known)
        missing = [n for n in DIGIT_LANDMARKS if n not in landmarks]
        if unknown or missing:
            parts = [f"missing {', '.join(missing[:10])}"] if missing else []
            parts += [f"unknown {', '.join(unknown[:10])}"] if unknown else []
            raise SkinError(
                f"{path}: field 'landmarks': {'; '.join(parts)}; landmarks are MakeHuman "
                f"joint-cube names, and with any given the {len(DIGIT_LANDMARKS)} hand, "
                "finger and toe ones are required (joint-{l,r}-hand, joint-{l,r}-finger-N-K "
                "for N, K = 1..4... see README; a template from `save_skeleton_json` has them)"
            )
    points = {k: _xyz(v, f"{path}: landmarks.{k}") for k, v in landmarks.items()}
    return {
        "unit_m": unit_m,
        "up": up,
        "rotation": rotation,
        "heads": heads,
        "tails": tails,
        "landmarks": points,
    }


def default_tails(heads: np.ndarray, parents: np.ndarray = JOINT_PARENTS) -> np.ndarray:
    """(J, 3) bone tails from heads: mean of the children's heads (children coinciding with the
    joint left out); a leaf extends its parent bone by `LEAF_TAIL_FRACTION`.

    A joint whose children all coincide with it, or a leaf whose parent bone has zero length,
    gets a tail 5 cm above its head (a placeholder direction, documented rather than guessed).
    """
    count = len(heads)
    tails = np.empty_like(heads)
    eps = 1e-9 * max(1.0, float(np.abs(heads).max()))
    for j in range(count):  # 31 joints, not a hot path
        kids = [c for c in range(count) if parents[c] == j]
        kids = [c for c in kids if np.linalg.norm(heads[c] - heads[j]) > eps]
        if kids:
            tails[j] = heads[kids].mean(axis=0)
            continue
        p = parents[j]
        direction = heads[j] - heads[p] if p >= 0 else np.zeros(3)
        if np.linalg.norm(direction) > eps:
            tails[j] = heads[j] + LEAF_TAIL_FRACTION * direction
        else:
            tails[j] = heads[j] + np.array([0.0, 0.0, 0.05])
    return tails


def save_skeleton_json(
    body: Body,
    path: str | Path,
    *,
    unit: str | float = "m",
    up: str = "Z",
    front: str | None = None,
) -> None:
    """Write `body`'s skeleton in the skeleton JSON format, with tails and landmarks.

    By default in canonical metres (Z up); `unit`, `up` and `front` write it in a mesh
    file's own unit and axes instead (e.g. those `scenes.scan_frame` found), so the JSON
    goes with that file unchanged.
    """
    unit_m = _unit_m(unit, "unit")
    inverse = file_rotation(up, front, "save_skeleton_json").T

    def out(p: np.ndarray) -> list[float]:
        return [float(x) for x in (inverse @ np.asarray(p, dtype=np.float64)) / unit_m]

    sk = body.skeleton
    head = {
        "format": SKELETON_FORMAT,
        "version": SKELETON_VERSION,
        "name": body.name,
        "unit": unit,
        "up": up,
    }
    if front is not None:
        head["front"] = front
    lines = ["{"] + [f" {json.dumps(k)}: {json.dumps(v)}," for k, v in head.items()]
    lines.append(' "joints": {')
    for j, name in enumerate(sk.names):
        p = int(sk.parents[j])
        joint = {
            "position": out(sk.heads[j]),
            "parent": sk.names[p] if p >= 0 else None,
            "tail": out(sk.tails[j]),
        }
        comma = "," if j < len(sk.names) - 1 else ""
        lines.append(f"  {json.dumps(name)}: {json.dumps(joint)}{comma}")
    if body.landmarks:
        lines.append(" },")
        lines.append(' "landmarks": {')
        names = sorted(body.landmarks)
        for k, name in enumerate(names):
            comma = "," if k < len(names) - 1 else ""
            xyz = out(body.landmarks[name])
            lines.append(f"  {json.dumps(name)}: {json.dumps(xyz)}{comma}")
    lines += [" }", "}", ""]
    _write_text_atomic(Path(path), "\n".join(lines))


def _write_text_atomic(path: Path, text: str) -> None:
    write_text_atomic(path, text)


# --- user skins -------------------------------------------------------------------------------


def nearest_bone_weights(
    vertices: np.ndarray, skeleton: Skeleton, k: int = FALLBACK_INFLUENCES
) -> tuple[np.ndarray, np.ndarray]:
    """Fallback LBS weights: each vertex bound to its `k` nearest bones (head-tail segments).

    Weights are proportional to 1 / (d^2 + 1e-8 m^2), d the distance to the segment, and
    normalised per vertex. Returns (V, k) int32 indices and (V, k) float32 weights.
    """
    heads, tails = skeleton.heads, skeleton.tails
    seg = tails - heads  # (J, 3)
    seg_len2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-18)
    k = min(k, len(heads))
    idx = np.empty((len(vertices), k), dtype=np.int32)
    w = np.empty((len(vertices), k), dtype=np.float64)
    for start in range(0, len(vertices), 16384):  # chunks bound the (n, J, 3) temporary
        rel = vertices[start : start + 16384, None, :] - heads[None, :, :]
        t = np.clip(np.einsum("vjk,jk->vj", rel, seg) / seg_len2, 0.0, 1.0)
        d2 = np.sum((rel - t[..., None] * seg[None]) ** 2, axis=2)
        near = np.argsort(d2, axis=1, kind="stable")[:, :k]
        idx[start : start + 16384] = near
        w[start : start + 16384] = 1.0 / (np.take_along_axis(d2, near, axis=1) + 1e-8)
    w /= w.sum(axis=1, keepdims=True)
    return idx, w.astype(np.float32)


#: Mesh formats a skin may come in (suffix -> name), all read by trimesh.
MESH_FORMATS = {".obj": "OBJ", ".ply": "PLY", ".stl": "STL", ".glb": "GLB", ".gltf": "glTF"}
MESH_FORMATS |= {".off": "OFF"}


def _load_mesh(mesh_path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    if mesh_path.is_dir():
        raise SkinError(f"{mesh_path}: is a folder, expected a mesh file")
    if not mesh_path.is_file():
        raise SkinError(f"{mesh_path}: mesh file not found")
    kind = MESH_FORMATS.get(mesh_path.suffix.lower())
    if kind is None:
        raise SkinError(
            f"{mesh_path}: unknown mesh format {mesh_path.suffix or '(no suffix)'!r}; expected "
            + ", ".join(sorted(MESH_FORMATS))
        )
    try:
        loaded = trimesh.load(str(mesh_path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        # (random bytes in an .obj make it guess a text encoding and fail on that)
        detail = "" if isinstance(exc, ImportError) else f": {str(exc).splitlines()[0][:200]}"
        raise SkinError(
            f"{mesh_path}: not a readable {kind} mesh (trimesh cannot parse it{detail})"
        ) from None
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    if faces.ndim != 2 or (len(faces) and faces.shape[1] != 3):
        raise SkinError(f"{mesh_path}: expected a triangle mesh")
    return vertices.reshape(-1, 3), faces.reshape(-1, 3)


def _unit_hint(height_m: float, unit_m: float) -> str:
    """The `unit` that would make a skin `height_m` tall (read with `unit_m`) about 1.7 m."""
    raw = height_m / unit_m
    best = min(UNITS_M, key=lambda u: abs(math.log(raw * UNITS_M[u] / 1.7)))
    return f"; with 'unit': {best!r} it would be {raw * UNITS_M[best]:.3g} m"


def check_scale_and_axes(
    vertices: np.ndarray, heads: np.ndarray, spec: dict, mesh_path: Path, skeleton_path: Path
) -> None:
    """Cheap checks (before any fitting) that the skin and the skeleton are in the same unit,
    the unit is right and Z is up: SkinError saying which looks wrong and what to set."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    extent = hi - lo
    height = float(extent[2])
    horizontal = float(max(extent[0], extent[1]))
    other = "Y" if spec["up"] == "Z" else "Z"
    wrong_up = (
        f"{skeleton_path}: field 'up': with 'up' {spec['up']!r} the body does not stand along "
        f"Z (skin {extent[0]:.3g} x {extent[1]:.3g} x {height:.3g} m in x, y, z"
    )
    if height < MIN_UPRIGHT_RATIO * horizontal:
        raise SkinError(f"{wrong_up}); is the file {other}-up? then set 'up': {other!r}")
    spread = float(np.ptp(heads[:, 2]))
    ratio = height / spread if spread > 0 else math.inf
    lo_r, hi_r = JOINT_SPREAD_RANGE
    if not (1.0 / hi_r <= ratio <= 1.0 / lo_r):
        raise SkinError(
            f"{mesh_path.name} and {skeleton_path.name}: the joints span {spread:.3g} m "
            f"vertically but the skin {height:.3g} m (x{ratio:.3g}; a body's joints span about "
            "0.9 of its height): are the mesh and the skeleton positions in the same unit and "
            "axes? Both are read with the JSON's 'unit' and 'up'"
        )
    if not (HEIGHT_RANGE_M[0] <= height <= HEIGHT_RANGE_M[1]):
        raise SkinError(
            f"{skeleton_path}: field 'unit': the skin {mesh_path.name} is {height:.3g} m tall "
            f"with 'unit' {spec['unit_m']:g} m, expected {HEIGHT_RANGE_M[0]:g} to "
            f"{HEIGHT_RANGE_M[1]:g} m{_unit_hint(height, spec['unit_m'])}"
        )
    head = heads[JOINT_INDEX["Head"], 2]
    feet = max(heads[JOINT_INDEX["LeftFoot"], 2], heads[JOINT_INDEX["RightFoot"], 2])
    if not head > heads[JOINT_INDEX["Hips"], 2] > feet:
        raise SkinError(
            f"{wrong_up}, the head not above the hips above the feet); is the file upside "
            f"down or {other}-up?"
        )


def load_user_body(
    mesh_path: str | Path,
    skeleton_json_path: str | Path | None = None,
    name: str | None = None,
    *,
    unit: str | float | None = None,
    up: str | None = None,
    report: list[str] | None = None,
) -> Body:
    """A user skin: any mesh trimesh reads (OBJ, PLY, STL, GLB...; scenes are flattened)
    plus a skeleton JSON (format in the module docstring), or none.

    With a skeleton JSON, positions are kept where they are (only the unit and up axis are
    converted); nothing is re-centred; LBS weights are the `nearest_bone_weights` fallback.
    Without one, `scenes.autorig.rig_scan` finds the unit, up axis and facing (`unit`, `up`
    override them), the 31 joints, the digit landmarks and the template's painted weights
    (`lbs_painted` is then True); its summary lines are appended to `report` if given. Raises
    SkinError for an empty, non-watertight or inconsistently wound skin, for bad or outside
    joints and for a mesh that is not a plausible person in a rest pose.
    """
    mesh_path = Path(mesh_path)
    if skeleton_json_path is None:
        return _auto_rigged_body(mesh_path, name, unit, up, report)
    from scenes.inside import signed_distance

    skeleton_json_path = Path(skeleton_json_path)
    spec = read_skeleton_json(skeleton_json_path)
    surface = None
    if mesh_path.suffix.lower() == ".obj" and mesh_path.is_file():
        from scenes.surface import read_obj

        vertices, surface = read_obj(mesh_path)
        faces = surface.triangles()
    else:
        vertices, faces = _load_mesh(mesh_path)
    if len(vertices) == 0 or len(faces) == 0:
        raise SkinError(
            f"{mesh_path}: the mesh is empty ({len(vertices)} vertices, {len(faces)} faces)"
        )
    count = len(vertices)
    vertices, faces = weld_exact_duplicates(vertices, faces)
    if len(vertices) != count:
        surface = None  # welded: the given polygons no longer index these vertices
    vertices = _to_canonical(vertices, spec["unit_m"], spec["rotation"])
    checked = check_skin(vertices, faces, str(mesh_path))
    if surface is not None and not np.array_equal(checked, faces):
        surface = surface.reversed()  # wound inward in the file: turned outward
    faces = checked
    heads = _to_canonical(spec["heads"], spec["unit_m"], spec["rotation"])
    given = _to_canonical(spec["tails"], spec["unit_m"], spec["rotation"])
    tails = np.where(np.isnan(given), default_tails(heads), given)

    check_scale_and_axes(vertices, heads, spec, mesh_path, skeleton_json_path)
    dist = signed_distance(vertices, faces, heads)
    outside = np.flatnonzero(~(dist < 0.0))
    if len(outside):
        listed = ", ".join(f"{JOINT_NAMES[j]} ({dist[j]:.4f} m outside)" for j in outside)
        raise SkinError(
            f"{skeleton_json_path}: joint position(s) outside the skin {mesh_path.name}: {listed}"
        )
    skeleton = Skeleton(JOINT_NAMES, np.array(JOINT_PARENTS), heads, tails)
    indices, weights = nearest_bone_weights(vertices, skeleton)
    faces = faces.astype(np.int32)
    landmarks = {
        k: _to_canonical(np.asarray(v)[None], spec["unit_m"], spec["rotation"])[0]
        for k, v in spec["landmarks"].items()
    }
    if landmarks:
        digits = [n for n in DIGIT_LANDMARKS if n in landmarks]
        far = signed_distance(vertices, faces, np.array([landmarks[n] for n in digits]))
        bad = np.flatnonzero(~(far <= LANDMARK_OUTSIDE_M))
        if len(bad):
            listed = ", ".join(f"{digits[i]} ({far[i]:.3f} m outside)" for i in bad[:8])
            raise SkinError(
                f"{skeleton_json_path}: landmark(s) outside the skin {mesh_path.name} by more "
                f"than {LANDMARK_OUTSIDE_M:g} m: {listed}"
            )
    return Body(
        name=name or mesh_path.stem,
        vertices=vertices,
        faces=faces,
        skeleton=skeleton,
        lbs_indices=indices,
        lbs_weights=weights,
        lbs_painted=False,
        macros={},
        source=str(mesh_path),
        landmarks=landmarks,
        surface=surface,
    )


def _auto_rigged_body(
    mesh_path: Path, name: str | None, unit, up, report: list[str] | None
) -> Body:
    body, rig_report = auto_rig_user_body(mesh_path, name, unit=unit, up=up)
    if report is not None:
        report.extend(rig_report.lines())
    return body


def auto_rig_user_body(
    mesh_path: str | Path,
    name: str | None = None,
    *,
    unit: str | float | None = None,
    up: str | None = None,
):
    """Read a skin and rig it with `scenes.autorig.rig_scan`: (Body, RigReport). The report's
    `scan_frame` is the detected unit / up / facing of the file. Raises SkinError."""
    from scenes.autorig import rig_scan

    mesh_path = Path(mesh_path)
    if isinstance(unit, str) and unit not in UNITS_M:
        raise SkinError(f"--unit: expected one of {', '.join(UNITS_M)}, got {unit!r}")
    vertices, faces = _load_mesh(mesh_path)
    if len(vertices) == 0 or len(faces) == 0:
        raise SkinError(
            f"{mesh_path}: the mesh is empty ({len(vertices)} vertices, {len(faces)} faces)"
        )
    vertices, faces = weld_exact_duplicates(vertices, faces)
    # Winding is checked on the file's axes: the frame rotation is proper, so it keeps it.
    faces = check_skin(vertices, faces, str(mesh_path))
    return rig_scan(vertices, faces, str(mesh_path), unit=unit, up=up, name=name or mesh_path.stem)
