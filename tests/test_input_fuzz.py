"""Property-based tests, one per input kind: real files (john's skin and skeleton, a fitted
model, the CMU walk, a stage written by `animate`) and option values, mutated at random, are
either accepted or refused with our own error type (`InputError` and its subclasses), never
another exception."""

import io
import json
import zipfile

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fitting.fit import FitParams
from fitting.fitted_model import load_fitted_model
from fitting.npz_io import HEADER_KEY
from scenes.body import builtin_body, load_user_body, save_skeleton_json
from scenes.errors import InputError
from scenes.mocap import WALK
from sim.deformer import SimParams

FUZZ = settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**20), 10**20)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def _accepted_or_ours(call):
    """Run `call()`; True if it was accepted, False if refused with an InputError. Any other
    exception fails the test."""
    try:
        call()
    except InputError as exc:
        assert str(exc).strip() and "\n" not in str(exc).strip(), repr(exc)
        return False
    return True


@st.composite
def byte_mutations(draw, data: bytes):
    """`data` with a few bytes changed, a slice removed or inserted, or cut short."""
    out = bytearray(data)
    kind = draw(st.sampled_from(["flip", "cut", "delete", "insert"]))
    at = draw(st.integers(0, max(0, len(out) - 1)))
    if kind == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(out) - 1))
            out[i] = draw(st.integers(0, 255))
    elif kind == "cut":
        del out[at:]
    elif kind == "delete":
        del out[at : at + draw(st.integers(1, 4096))]
    else:
        out[at:at] = draw(st.binary(min_size=1, max_size=64))
    return bytes(out)


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:6]):
            yield from _paths(v, (*prefix, i))


@st.composite
def json_mutations(draw, doc):
    """A deep copy of `doc` with one value somewhere replaced by random JSON or removed."""
    doc = json.loads(json.dumps(doc))
    paths = [p for p in _paths(doc) if p]
    path = draw(st.sampled_from(paths))
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    if draw(st.booleans()) and isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent[path[-1]] = draw(JSON_VALUES)
    return doc


# --- skin meshes and skeleton JSON ---------------------------------------------------------------


@pytest.fixture(scope="module")
def user_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("user")
    body = builtin_body("john")
    mesh = trimesh.Trimesh(np.array(body.vertices), np.array(body.faces), process=False)
    obj, ply = folder / "john.obj", folder / "john.ply"
    mesh.export(obj)
    mesh.export(ply)
    skeleton = folder / "john.json"
    save_skeleton_json(body, skeleton)
    return {"obj": obj, "ply": ply, "skeleton": skeleton}


@FUZZ
@given(data=st.data(), kind=st.sampled_from(["obj", "ply"]))
def test_mutated_skin_meshes(user_files, tmp_path, data, kind):
    original = user_files[kind].read_bytes()
    mesh = tmp_path / f"skin.{kind}"
    mesh.write_bytes(data.draw(byte_mutations(original)))
    _accepted_or_ours(lambda: load_user_body(mesh, user_files["skeleton"]))


@FUZZ
@given(data=st.data())
def test_mutated_skeleton_json(user_files, tmp_path, data):
    doc = json.loads(user_files["skeleton"].read_text())
    skeleton = tmp_path / "skeleton.json"
    if data.draw(st.booleans()):
        skeleton.write_text(json.dumps(data.draw(json_mutations(doc))))
    else:
        skeleton.write_bytes(data.draw(byte_mutations(user_files["skeleton"].read_bytes())))
    _accepted_or_ours(lambda: load_user_body(user_files["ply"], skeleton))


# --- fitted models --------------------------------------------------------------------------------


def _header(path):
    with zipfile.ZipFile(path) as z:
        return json.loads(np.load(io.BytesIO(z.read(f"{HEADER_KEY}.npy"))).tobytes())


def _with_header(src, dst, doc):
    buf = io.BytesIO()
    np.save(buf, np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8))
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            same = item.filename != f"{HEADER_KEY}.npy"
            zout.writestr(item, zin.read(item.filename) if same else buf.getvalue())


@FUZZ
@given(data=st.data())
def test_mutated_fit_files(john_fit, tmp_path, data):
    from fitting.npz_io import ContainerError

    bad = tmp_path / "model.fit.npz"
    if data.draw(st.booleans()):
        _with_header(john_fit, bad, data.draw(json_mutations(_header(john_fit))))
    else:
        raw = john_fit.read_bytes()
        bad.write_bytes(data.draw(byte_mutations(raw)))
    try:
        load_fitted_model(bad)
    except ContainerError as exc:
        assert str(bad) in str(exc)


# --- BVH clips ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def john_skeleton(john_fit):
    return load_fitted_model(john_fit).skeleton


@st.composite
def motion_mutations(draw, text: str):
    """The walk cut to 30 frames with some motion values replaced (huge, NaN, words)."""
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("Frame Time")) + 1
    lines = lines[: start + 30]
    lines[start - 2] = "Frames: 30"
    for _ in range(draw(st.integers(1, 5))):
        row = draw(st.integers(start, len(lines) - 1))
        values = lines[row].split()
        col = draw(st.integers(0, len(values) - 1))
        values[col] = draw(
            st.sampled_from(["1e308", "-1e300", "nan", "inf", "1e5", "x", "", "0 0"])
            | st.floats(allow_nan=False, width=32).map(repr)
        )
        lines[row] = " ".join(values)
    return "\n".join(lines) + "\n"


@FUZZ
@given(data=st.data())
def test_mutated_bvh_motion_on_our_skeleton(john_skeleton, tmp_path, data):
    from scenes.bvh import read_bvh
    from sim.app.animate import check_motion, mapping_warnings
    from sim.retarget import retarget

    clip = tmp_path / "clip.bvh"
    clip.write_text(data.draw(motion_mutations(WALK.read_text())))

    def play():
        moved = retarget(read_bvh(clip), john_skeleton)
        mapping_warnings(moved, strict=True)
        check_motion(moved)

    _accepted_or_ours(play)


# --- stages for preview ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_stage(john_fit, tmp_path_factory):
    from sim.app.animate import animate

    path = tmp_path_factory.mktemp("stage") / "walk.usdc"
    animate(load_fitted_model(john_fit), WALK, path, frames="1:3")
    return path


@settings(FUZZ, max_examples=8)
@given(data=st.data())
def test_mutated_stages_for_preview(small_stage, tmp_path, data):
    from exports.stage_reader import StageReader

    stage = tmp_path / "stage.usdc"
    stage.write_bytes(data.draw(byte_mutations(small_stage.read_bytes())))

    def read():
        reader = StageReader(stage)
        reader.meshes(reader.start)

    _accepted_or_ours(read)


# --- option values --------------------------------------------------------------------------------

OPTION_TEXT = st.text(max_size=12) | st.sampled_from(
    ["nan", "inf", "-inf", "1e400", "-0", "0x10", "1_000", " 3 ", "true", "1,2", "key:1,x"]
)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(
    params=st.sampled_from([SimParams(), FitParams()]),
    name_index=st.integers(0, 200),
    value=OPTION_TEXT,
)
def test_set_values(params, name_index, value):
    from sim.app.settings import apply_settings, settable_names

    names = settable_names(params)
    name = names[name_index % len(names)]
    _accepted_or_ours(lambda: apply_settings(params, {name: value}))


@settings(max_examples=150, deadline=None, derandomize=True)
@given(text=OPTION_TEXT | st.from_regex(r"-?\d{0,4}:?-?\d{0,4}:?-?\d{0,3}", fullmatch=True))
def test_frames_values(text):
    from sim.app.commands.preview import parse_frames as preview_frames
    from sim.app.driven import parse_frames
    from sim.app.sweep_plan import parse_grid

    _accepted_or_ours(lambda: parse_frames(text, 317))
    _accepted_or_ours(lambda: preview_frames(text, 1.0, 316.0))
    _accepted_or_ours(lambda: parse_grid([f"iterations={text}"]))
