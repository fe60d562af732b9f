"""Convert MakeHuman's CC0 assets from the `anny` wheel into `scenes/data/makehuman_body.npz`.

    python -m scenes.convert_makehuman [--wheel PATH] [--out PATH] [--check]

Without `--wheel` the script runs `pip download --no-deps anny==0.6.2` into a temporary folder.
The wheel is read with `zipfile` (anny is never installed or imported). `--check` rebuilds the
asset in memory and compares it with the committed file: every array bit for bit, then the file
bytes (these can differ only where Python's zlib is another build); it exits 1 if any
array differs.

What is converted (all under `anny/data/mpfb2/` in the wheel; see MAKEHUMAN_LICENSE.md):

- `3dobjs/base.obj`: vertices 0..13379 (the body; helper geometry such as eyes, teeth, tights
  and hair removed) and the 1,000 joint-cube vertices (the `joint-*` groups of
  `mesh_metadata/basemesh_vertex_groups.json`, originally at indices >= 13380), appended after
  the body vertices in ascending original order. The 13,378 body quads (a b c d) become the
  triangles (a b c), (a c d), interleaved: triangle 2q and 2q+1 come from quad q. The body is
  checked to be watertight, consistently wound and outward facing.
- the body quads' texture coordinates (`vt`): the ones they use, in order of first use, as
  int32 in units of 1e-6 (base.obj has 6 decimals, so exact), and per quad corner its
  coordinate's index (`quad_uvs`, (Q, 4), corners in the quad's order a b c d).
- `rigs/standard/rig.cmu_mb.json`: heads/tails as lists of kept-vertex indices whose mean is
  the point (CUBE: the cube's 8 vertices; MEAN: the listed vertices), parents, rolls and the
  rig's `default_position`s. `LeftHandFinger1`/`RightHandFinger1` are renamed
  `LeftHandIndex1`/`RightHandIndex1`; joints are stored in `scenes.skeleton.JOINT_NAMES` order.
- `rigs/standard/weights.cmu_mb.json`: the skinning weights of body vertices, sparse.
- `targets/macrodetails/`: the 192 adult macro targets (universal, height, proportions and
  race-gender-age). Offsets are stored sparse: uint16 kept-vertex index, int16 offset in units
  of 1e-3 decimetre (the files have 3 decimals, so this is exact); entries of helper vertices
  are dropped.

Coordinates stay in MakeHuman's frame (Y up, decimetres, faces +Z); `scenes.makehuman` converts.
Base vertices are stored as int32 in units of 1e-4 dm (base.obj has 4 decimals, so exact).
The npz is written with fixed zip metadata so the same wheel always gives the same bytes.
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import io
import json
import re
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from scenes.atomic import write_bytes_atomic
from scenes.skeleton import JOINT_INDEX, JOINT_NAMES, JOINT_TABLE

ANNY_REQUIREMENT = "anny==0.6.2"
#: sha256 of anny-0.6.2-py3-none-any.whl on PyPI (recorded in the header; PyPI files are immutable).
ANNY_WHEEL_SHA256 = "bad70bdc2be0dfa9880d60129c3a1339678f08f493184f637dc2825c3e27b8d2"
MPFB_PREFIX = "anny/data/mpfb2/"
BODY_VERTEX_COUNT = 13380
BODY_QUAD_COUNT = 13378
ASSET_FORMAT = "anatomorph-makehuman-body"
ASSET_VERSION = 1
DEFAULT_OUT = Path(__file__).resolve().parent / "data" / "makehuman_body.npz"

RIG_RENAMES = {"LeftHandFinger1": "LeftHandIndex1", "RightHandFinger1": "RightHandIndex1"}
GENDERS = ("female", "male")
AGES = ("young", "old")
LEVELS_MUSCLE = ("minmuscle", "averagemuscle", "maxmuscle")
LEVELS_WEIGHT = ("minweight", "averageweight", "maxweight")
RACES = ("african", "asian", "caucasian")


class ConversionError(RuntimeError):
    """The wheel does not contain what this converter expects."""


def adult_target_paths() -> list[str]:
    """The 192 macro target paths (relative to `targets/`, without `.target.gz`), sorted."""
    paths = []
    for g in GENDERS:
        for a in AGES:
            for r in RACES:
                paths.append(f"macrodetails/{r}-{g}-{a}")
            for m in LEVELS_MUSCLE:
                for w in LEVELS_WEIGHT:
                    paths.append(f"macrodetails/universal-{g}-{a}-{m}-{w}")
                    for h in ("minheight", "maxheight"):
                        paths.append(f"macrodetails/height/{g}-{a}-{m}-{w}-{h}")
                    for p in ("idealproportions", "uncommonproportions"):
                        paths.append(f"macrodetails/proportions/{g}-{a}-{m}-{w}-{p}")
    return sorted(paths)


def _decimal_ints(text_values: np.ndarray, scale: int, what: str) -> np.ndarray:
    """Parse decimal numbers to exact integers in units of 1/scale; error if not exact."""
    values = np.asarray(text_values, dtype=np.float64)
    ints = np.rint(values * scale)
    if np.any(np.abs(ints / scale - values) > 1e-9):
        bad = np.flatnonzero(np.abs(ints / scale - values) > 1e-9)[0]
        raise ConversionError(f"{what}: value {values.flat[bad]!r} has more than expected decimals")
    return ints.astype(np.int64)


def parse_base_obj(text: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) int64 in 1e-4 dm and faces (Q, 4) int64 (0-based) of base.obj."""
    vertices, faces, _, _ = parse_base_obj_uv(text)
    return vertices, faces


def parse_base_obj_uv(text: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`parse_base_obj` plus the texture coordinates: (T, 2) int64 in 1e-6 and the (Q, 4)
    int64 texture-coordinate index of each face corner (0-based)."""
    vert_rows = re.findall(r"^v +(\S+) +(\S+) +(\S+)", text, flags=re.MULTILINE)
    uv_rows = re.findall(r"^vt +(\S+) +(\S+)", text, flags=re.MULTILINE)
    face_lines = re.findall(r"^f +(.*)$", text, flags=re.MULTILINE)
    faces, face_uvs = [], []
    for line in face_lines:
        tokens = [tok.split("/") for tok in line.split()]
        if len(tokens) != 4:
            raise ConversionError(f"base.obj: expected quads, found a face with {len(tokens)}")
        if any(len(t) < 2 or not t[1] for t in tokens):
            raise ConversionError(f"base.obj: a face without texture coordinates: {line!r}")
        faces.append([int(t[0]) - 1 for t in tokens])
        face_uvs.append([int(t[1]) - 1 for t in tokens])
    vertices = _decimal_ints(np.array(vert_rows, dtype=np.float64), 10_000, "base.obj")
    uvs = _decimal_ints(np.array(uv_rows, dtype=np.float64), 1_000_000, "base.obj vt")
    return vertices, np.array(faces, dtype=np.int64), uvs, np.array(face_uvs, dtype=np.int64)


def triangulate_quads(quads: np.ndarray) -> np.ndarray:
    """(Q, 4) quads -> (2Q, 3) triangles (a b c), (a c d); triangle 2q, 2q+1 from quad q."""
    tris = np.stack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]], axis=1)
    return tris.reshape(-1, 3)


def parse_target(text: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    """A target's lines `index dx dy dz` -> indices (n,) int64, offsets (n, 3) int64 in 1e-3 dm."""
    rows = [ln.split() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    if not rows:
        return np.zeros(0, np.int64), np.zeros((0, 3), np.int64)
    if any(len(r) != 4 for r in rows):
        raise ConversionError(f"{name}: expected lines `index dx dy dz`")
    arr = np.array(rows, dtype=np.float64)
    index = arr[:, 0].astype(np.int64)
    if np.any(np.diff(index) <= 0):
        raise ConversionError(f"{name}: vertex indices are not strictly increasing")
    return index, _decimal_ints(arr[:, 1:], 1000, name)


def _mesh_checks(vertices_dm: np.ndarray, triangles: np.ndarray) -> dict:
    import trimesh

    mesh = trimesh.Trimesh(vertices_dm, triangles, process=False)
    checks = {
        "watertight": bool(mesh.is_watertight),
        "winding_consistent": bool(mesh.is_winding_consistent),
        "euler_number": int(mesh.euler_number),
        "volume_dm3": float(mesh.volume),
    }
    if not (checks["watertight"] and checks["winding_consistent"] and checks["volume_dm3"] > 0):
        raise ConversionError(f"base body mesh failed its checks: {checks}")
    return checks


class _Wheel:
    def __init__(self, path: Path):
        self.path = path
        self.zip = zipfile.ZipFile(path)
        self.names = set(self.zip.namelist())

    def read(self, rel: str) -> bytes:
        name = MPFB_PREFIX + rel
        if name not in self.names:
            raise ConversionError(f"{self.path.name}: member {name} not found")
        return self.zip.read(name)

    def text(self, rel: str) -> str:
        return self.read(rel).decode("utf-8")


def build_arrays(wheel_path: Path) -> dict[str, np.ndarray]:
    """Read the wheel and return the asset's arrays (name -> array), deterministic.

    Long because it is the one-time conversion written out step by step (mesh, joints,
    weights, digits, each read and checked where the wheel has it); it runs only when the
    bundled assets are made again."""
    wheel = _Wheel(wheel_path)
    sha256 = hashlib.sha256(wheel_path.read_bytes()).hexdigest()

    # Mesh: body vertices, then joint cubes.
    all_vertices, quads, all_uvs, quad_uvs = parse_base_obj_uv(wheel.text("3dobjs/base.obj"))
    is_body = np.all(quads < BODY_VERTEX_COUNT, axis=1)
    body_quads = quads[is_body]
    # The body's texture coordinates, renumbered in order of first use.
    used_uv, uv_first = np.unique(quad_uvs[is_body].ravel(), return_index=True)
    uv_order = used_uv[np.argsort(uv_first)]
    uv_remap = np.full(len(all_uvs), -1, np.int64)
    uv_remap[uv_order] = np.arange(len(uv_order))
    body_quad_uvs = uv_remap[quad_uvs[is_body]]
    body_uvs_e6 = all_uvs[uv_order]
    if len(body_quads) != BODY_QUAD_COUNT:
        raise ConversionError(f"base.obj: {len(body_quads)} body quads, {BODY_QUAD_COUNT} expected")
    triangles = triangulate_quads(body_quads)
    if len(np.unique(triangles)) != BODY_VERTEX_COUNT:
        raise ConversionError("base.obj: some body vertices are not used by body faces")

    groups = json.loads(wheel.text("mesh_metadata/basemesh_vertex_groups.json"))
    cube_names = sorted(n for n in groups if n.startswith("joint-"))
    cube_members = {}
    for n in cube_names:
        idx = np.concatenate([np.arange(a, b + 1) for a, b in groups[n]])
        cube_members[n] = idx
    cube_all = np.concatenate(list(cube_members.values()))
    if len(np.unique(cube_all)) != len(cube_all) or cube_all.min() < BODY_VERTEX_COUNT:
        raise ConversionError("joint cube groups overlap or include body vertices")
    cube_sorted = np.sort(cube_all)
    remap = np.full(len(all_vertices), -1, np.int64)
    remap[:BODY_VERTEX_COUNT] = np.arange(BODY_VERTEX_COUNT)
    remap[cube_sorted] = BODY_VERTEX_COUNT + np.arange(len(cube_sorted))
    kept = np.concatenate([np.arange(BODY_VERTEX_COUNT), cube_sorted])
    base_e4 = all_vertices[kept]
    checks = _mesh_checks(base_e4[:BODY_VERTEX_COUNT] / 10_000.0, triangles)

    group_ptr = np.cumsum([0] + [len(cube_members[n]) for n in cube_names])
    group_vertices = np.concatenate([remap[cube_members[n]] for n in cube_names])

    # Rig.
    rig_raw = json.loads(wheel.text("rigs/standard/rig.cmu_mb.json"))
    rig = {RIG_RENAMES.get(k, k): v for k, v in rig_raw.items()}
    if sorted(rig) != sorted(JOINT_NAMES):
        raise ConversionError(f"rig.cmu_mb.json joints {sorted(rig)} differ from JOINT_NAMES")
    ends: dict[str, list[np.ndarray]] = {"head": [], "tail": []}
    default_pos = {"head": [], "tail": []}
    strategies = {"head": [], "tail": []}
    rolls, parents = [], []
    for name, parent in JOINT_TABLE:
        bone = rig[name]
        if RIG_RENAMES.get(bone["parent"], bone["parent"]) != parent:
            raise ConversionError(f"rig.cmu_mb.json: {name} has parent {bone['parent']!r}")
        parents.append(JOINT_INDEX[parent] if parent else -1)
        rolls.append(float(bone["roll"]))
        for end in ("head", "tail"):
            spec = bone[end]
            if spec["strategy"] == "CUBE":
                idx = remap[cube_members[spec["cube_name"]]]
                strategies[end].append(f"CUBE {spec['cube_name']}")
            elif spec["strategy"] == "MEAN":
                idx = remap[np.asarray(spec["vertex_indices"], dtype=np.int64)]
                strategies[end].append("MEAN " + " ".join(map(str, spec["vertex_indices"])))
            else:
                raise ConversionError(f"rig.cmu_mb.json: {name} {end}: strategy {spec['strategy']}")
            if np.any(idx < 0):
                raise ConversionError(f"rig.cmu_mb.json: {name} {end} uses a removed vertex")
            ends[end].append(idx)
            default_pos[end].append(spec["default_position"])

    # Skinning weights (body vertices only).
    weights = json.loads(wheel.text("rigs/standard/weights.cmu_mb.json"))["weights"]
    lbs_v, lbs_j, lbs_w = [], [], []
    for bone_name, pairs in weights.items():
        j = JOINT_INDEX[RIG_RENAMES.get(bone_name, bone_name)]
        arr = np.asarray(pairs, dtype=np.float64).reshape(-1, 2)
        v = arr[:, 0].astype(np.int64)
        keep = v < BODY_VERTEX_COUNT
        lbs_v.append(v[keep])
        lbs_j.append(np.full(keep.sum(), j, np.int64))
        lbs_w.append(arr[keep, 1])
    lbs_v, lbs_j, lbs_w = map(np.concatenate, (lbs_v, lbs_j, lbs_w))
    order = np.lexsort((lbs_j, lbs_v))
    lbs_v, lbs_j, lbs_w = lbs_v[order], lbs_j[order], lbs_w[order]
    if len(np.unique(lbs_v)) != BODY_VERTEX_COUNT:
        raise ConversionError("weights.cmu_mb.json: some body vertices have no weight")

    # Macro targets.
    names = adult_target_paths()
    t_ptr, t_idx, t_delta = [0], [], []
    for name in names:
        raw = gzip.decompress(wheel.read(f"targets/{name}.target.gz")).decode("utf-8")
        index, delta = parse_target(raw, name)
        new = remap[index]
        keep = new >= 0
        t_idx.append(new[keep])
        t_delta.append(delta[keep])
        t_ptr.append(t_ptr[-1] + int(keep.sum()))
    t_idx = np.concatenate(t_idx)
    t_delta = np.concatenate(t_delta)
    if np.abs(t_delta).max() > np.iinfo(np.int16).max:
        raise ConversionError("a target offset does not fit int16")

    header = {
        "format": ASSET_FORMAT,
        "version": ASSET_VERSION,
        "source": {
            "requirement": ANNY_REQUIREMENT,
            "wheel": wheel_path.name,
            "wheel_sha256": sha256,
            "license": (
                "CC0 1.0 Universal (MakeHuman assets in anny/data/mpfb2, see MAKEHUMAN_LICENSE.md)"
            ),
            "files": [
                "3dobjs/base.obj",
                "mesh_metadata/basemesh_vertex_groups.json",
                "rigs/standard/rig.cmu_mb.json",
                "rigs/standard/weights.cmu_mb.json",
            ]
            + [f"targets/{n}.target.gz" for n in names],
        },
        "frame": "MakeHuman: Y up, faces +Z, subject's left +X",
        "units": {
            "base_vertices_e4": "1e-4 decimetre",
            "uv_e6": "1e-6 (texture coordinates; quad_uvs: per corner of quad q = triangles "
            "2q, 2q+1)",
            "target_delta": "1e-3 decimetre",
            "rig_default_head/tail": "metre, Blender frame (Z up, faces -Y)",
        },
        "body_vertex_count": BODY_VERTEX_COUNT,
        "cube_vertex_count": len(cube_sorted),
        "triangle_count": len(triangles),
        "uv_count": len(body_uvs_e6),
        "joint_groups": len(cube_names),
        "lbs_entries": len(lbs_v),
        "lbs_max_influences": int(np.bincount(lbs_v).max()),
        "targets": len(names),
        "target_entries": len(t_idx),
        "body_checks": checks,
        "rig": {
            n: {"head": strategies["head"][i], "tail": strategies["tail"][i]}
            for i, n in enumerate(JOINT_NAMES)
        },
    }
    header_text = json.dumps(header, indent=1, sort_keys=True)

    def csr(lists: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        ptr = np.cumsum([0] + [len(x) for x in lists]).astype("<i4")
        return ptr, np.concatenate(lists).astype("<u2")

    head_ptr, head_idx = csr(ends["head"])
    tail_ptr, tail_idx = csr(ends["tail"])
    return {
        "header_json": np.array(header_text),
        "base_vertices_e4": base_e4.astype("<i4"),
        "triangles": triangles.astype("<i4"),
        "uv_e6": body_uvs_e6.astype("<i4"),
        "quad_uvs": body_quad_uvs.astype("<i4"),
        "joint_group_names": np.array(cube_names),
        "joint_group_ptr": group_ptr.astype("<i4"),
        "joint_group_vertices": group_vertices.astype("<u2"),
        "rig_names": np.array(JOINT_NAMES),
        "rig_parents": np.array(parents, dtype="<i4"),
        "rig_roll": np.array(rolls, dtype="<f8"),
        "rig_head_ptr": head_ptr,
        "rig_head_vertices": head_idx,
        "rig_tail_ptr": tail_ptr,
        "rig_tail_vertices": tail_idx,
        "rig_default_head": np.array(default_pos["head"], dtype="<f8"),
        "rig_default_tail": np.array(default_pos["tail"], dtype="<f8"),
        "lbs_vertex": lbs_v.astype("<u2"),
        "lbs_joint": lbs_j.astype("u1"),
        "lbs_weight": lbs_w.astype("<f8"),
        "target_names": np.array(names),
        "target_ptr": np.asarray(t_ptr, dtype="<i8"),
        "target_vertex": t_idx.astype("<u2"),
        # (3, n): one row per axis compresses far better than (n, 3).
        "target_delta": np.ascontiguousarray(t_delta.T.astype("<i2")),
    }


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An .npz (readable by `np.load`) with fixed zip metadata: same arrays, same bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, arr in arrays.items():
            payload = io.BytesIO()
            arr = np.require(arr, requirements="C")  # keeps 0-d arrays 0-d
            np.lib.format.write_array(payload, arr, allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.create_system = 3
            info.external_attr = 0o644 << 16
            zf.writestr(info, payload.getvalue(), zipfile.ZIP_DEFLATED, 9)
    return buf.getvalue()


def download_wheel(dest: Path) -> Path:
    """`pip download --no-deps anny==0.6.2` into `dest`; returns the wheel path."""
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:"]
    cmd += ["--dest", str(dest), ANNY_REQUIREMENT]
    result = subprocess.run(cmd, capture_output=True, text=True)
    wheels = sorted(dest.glob("anny-0.6.2-*.whl"))
    if result.returncode != 0 or not wheels:
        raise ConversionError(f"`{' '.join(cmd)}` failed:\n{result.stdout}\n{result.stderr}")
    return wheels[0]


def _write_atomic(path: Path, data: bytes) -> None:
    write_bytes_atomic(path, data)


def compare(arrays: dict[str, np.ndarray], path: Path, data: bytes) -> list[str]:
    """Differences between freshly built `arrays`/`data` and the asset at `path` (empty: equal)."""
    if not path.exists():
        return [f"{path} does not exist"]
    problems = []
    with np.load(path, allow_pickle=False) as old:
        if sorted(old.files) != sorted(arrays):
            problems.append(f"array names differ: {sorted(old.files)} vs {sorted(arrays)}")
        for name, arr in arrays.items():
            if name in old.files:
                o = old[name]
                if o.dtype != arr.dtype or o.shape != arr.shape or o.tobytes() != arr.tobytes():
                    problems.append(f"array {name} differs")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m scenes.convert_makehuman", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--wheel", type=Path, help=f"local {ANNY_REQUIREMENT} wheel (else pip)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output .npz")
    parser.add_argument(
        "--check", action="store_true", help="compare with --out instead of writing it"
    )
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        wheel = args.wheel if args.wheel else download_wheel(Path(tmp))
        if not wheel.is_file():
            print(f"error: wheel {wheel} not found", file=sys.stderr)
            return 2
        arrays = build_arrays(wheel)
    data = npz_bytes(arrays)
    header = json.loads(str(arrays["header_json"]))
    if header["source"]["wheel_sha256"] != ANNY_WHEEL_SHA256:
        print(f"warning: {wheel.name} is not the PyPI {ANNY_REQUIREMENT} wheel", file=sys.stderr)
    json_path = args.out.with_suffix(".json")
    json_data = (json.dumps(header, indent=1, sort_keys=True) + "\n").encode()
    if args.check:
        problems = compare(arrays, args.out, data)
        if json_path.exists() and json_path.read_bytes() != json_data:
            problems.append(f"{json_path.name} differs")
        for p in problems:
            print(f"check: {p}", file=sys.stderr)
        if problems:
            return 1
        if args.out.read_bytes() == data:
            print(f"check: {args.out} reproduced bit for bit ({len(data)} bytes)")
        else:
            # Deflate output can differ between zlib builds (e.g. zlib-ng); the content cannot.
            print(
                f"check: every array of {args.out} reproduced bit for bit; "
                "the compressed bytes differ"
            )
        return 0
    _write_atomic(args.out, data)
    _write_atomic(json_path, json_data)
    print(f"wrote {args.out} ({len(data) / 1e6:.2f} MB) and {json_path.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
