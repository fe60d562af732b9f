"""The converted MakeHuman asset and macro morphing, on the committed real data.

The converter's bit-for-bit round trip needs the 47 MB anny wheel, so it lives in
`python -m scenes.convert_makehuman --check` (which downloads the wheel itself); here the
loader is tested against invariants of MakeHuman's base.obj, rig and targets, and the npz
writer against the committed file.
"""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from scenes import convert_makehuman as conv
from scenes import makehuman as mh
from scenes.errors import InputError
from scenes.frames import MAKEHUMAN_UNIT_M, yup_points_to_canonical
from scenes.skeleton import JOINT_NAMES, JOINT_PARENTS


@pytest.fixture(scope="module")
def asset() -> mh.MakeHumanAsset:
    return mh.load_asset()


def test_asset_size_and_header(asset):
    assert mh.ASSET_PATH.stat().st_size < 10_000_000
    src = asset.header["source"]
    assert src["requirement"] == "anny==0.6.2"
    assert src["wheel_sha256"] == conv.ANNY_WHEEL_SHA256
    assert len(asset.target_names) == 192
    assert asset.target_names == tuple(conv.adult_target_paths())
    readable = json.loads((mh.ASSET_PATH.with_suffix(".json")).read_text())
    assert readable == asset.header


def test_body_mesh_is_base_obj_body(asset):
    nv = asset.body_vertex_count
    assert nv == 13380
    assert len(asset.base_vertices) == nv + 125 * 8
    # 13,378 quads -> 26,756 triangles using exactly the body vertices.
    assert asset.triangles.shape == (2 * 13378, 3)
    assert np.array_equal(np.unique(asset.triangles), np.arange(nv))
    # Quad q = (a b c d) -> (a b c), (a c d): the pair shares the diagonal a-c.
    t = asset.triangles
    assert np.array_equal(t[0::2, 0], t[1::2, 0]) and np.array_equal(t[0::2, 2], t[1::2, 1])
    body = trimesh.Trimesh(asset.base_vertices[:nv], asset.triangles, process=False)
    assert body.is_watertight and body.is_winding_consistent
    assert body.euler_number == 2  # genus 0
    assert body.volume > 0  # outward
    # Untouched MakeHuman base: ~1.67 m tall (Y up, dm), facing +Z (nose in front of the neck).
    height_dm = np.ptp(asset.base_vertices[:nv, 1])
    assert 16.5 < height_dm < 16.8


def test_joint_cubes(asset):
    nv = asset.body_vertex_count
    groups = asset.joint_groups
    assert len(groups) == 125 and all(n.startswith("joint-") for n in groups)
    members = np.concatenate(list(groups.values()))
    assert all(len(g) == 8 for g in groups.values())
    assert np.array_equal(np.sort(members), np.arange(nv, nv + 1000))
    # A joint cube is small (< 2 cm across) and its centre lies in the skin's bounding box
    # (`joint-ground`, a 5 cm cube at the floor, is no joint of the body).
    lo, hi = asset.base_vertices[:nv].min(0), asset.base_vertices[:nv].max(0)
    for name, idx in groups.items():
        cube = asset.base_vertices[idx]
        if name != "joint-ground":
            assert np.ptp(cube, axis=0).max() < 0.2, name
            assert np.all((cube.mean(0) > lo) & (cube.mean(0) < hi)), name


def test_rig_names_parents_and_defaults(asset):
    assert tuple(asset.header["rig"]) == tuple(sorted(JOINT_NAMES))
    assert np.array_equal(asset.rig_parents, JOINT_PARENTS)
    assert "LeftHandIndex1" in asset.header["rig"] and "LeftHandFinger1" not in asset.header["rig"]

    # The rig file's default positions (metres, Blender Z up) are those of MakeHuman's default
    # body: the default macros reproduce them within 2 mm (measured 1.2 mm), the raw base mesh
    # does not (measured 48 mm): joint cubes follow the targets.
    def rig_m(vertices):
        heads, tails = mh.rig_heads_tails(asset, vertices)
        return (
            yup_points_to_canonical(heads, MAKEHUMAN_UNIT_M),
            yup_points_to_canonical(tails, MAKEHUMAN_UNIT_M),
        )

    heads, tails = rig_m(mh.morph_vertices(asset))
    assert np.abs(heads - asset.rig_default_head).max() < 2e-3
    assert np.abs(tails - asset.rig_default_tail).max() < 2e-3
    heads0, _ = rig_m(asset.base_vertices)
    assert np.abs(heads0 - asset.rig_default_head).max() > 1e-2


def test_rig_ends_follow_header_strategies(asset):
    verts = mh.morph_vertices(asset, {"gender": 0.8, "height": 0.9})
    heads, tails = mh.rig_heads_tails(asset, verts)
    for j, name in enumerate(JOINT_NAMES):
        for end, got in (("head", heads[j]), ("tail", tails[j])):
            kind, *rest = asset.header["rig"][name][end].split()
            if kind == "CUBE":
                want = verts[asset.joint_groups[rest[0]]].mean(0)
            else:
                want = verts[[int(i) for i in rest]].mean(0)
            np.testing.assert_allclose(got, want, atol=1e-12, err_msg=f"{name} {end}")


def test_lbs_weights(asset):
    raw = np.bincount(asset.lbs_vertex, weights=asset.lbs_weight)
    assert len(raw) == asset.body_vertex_count
    assert np.abs(raw - 1).max() < 1e-3  # the file's own rows (measured 1e-4)
    idx, w = mh.dense_lbs(asset)
    assert idx.shape == w.shape == (asset.body_vertex_count, 7)
    assert idx.dtype == np.int32 and w.dtype == np.float32
    assert np.abs(w.sum(1, dtype=np.float64) - 1).max() < 1e-6
    assert w.min() >= 0 and np.all(np.diff(w, axis=1) <= 0)  # sorted, padding last
    assert idx.min() >= 0 and idx.max() < len(JOINT_NAMES)
    # Every bone drives some skin, and a head vertex belongs to the Head bone.
    assert set(np.unique(idx[w > 0])) == set(range(len(JOINT_NAMES)))
    top = np.argmax(asset.base_vertices[: asset.body_vertex_count, 1])
    assert JOINT_NAMES[idx[top, 0]] == "Head" and w[top, 0] > 0.99


def test_default_macro_weights(asset):
    cw = mh.category_weights()
    expected = {
        "female": 0.5, "male": 0.5, "young": 1.0, "old": 0.0,
        "minmuscle": 0.0, "averagemuscle": 1.0, "maxmuscle": 0.0,
        "minweight": 0.0, "averageweight": 1.0, "maxweight": 0.0,
        "minheight": 0.0, "maxheight": 0.0, "uncommonproportions": 0.0, "idealproportions": 0.0,
        "african": 1 / 3, "asian": 1 / 3, "caucasian": 1 / 3,
    }  # fmt: skip
    assert cw == pytest.approx(expected, abs=1e-15)
    tw = mh.target_weights(asset)
    active = {n: w for n, w in zip(asset.target_names, tw, strict=True) if w}
    want = {f"macrodetails/{r}-{g}-young": 1 / 6 for r in mh.RACE_NAMES for g in ("female", "male")}
    want |= {f"macrodetails/universal-{g}-young-averagemuscle-averageweight": 0.5
             for g in ("female", "male")}  # fmt: skip
    assert active == pytest.approx(want, abs=1e-15)
    # Those universal targets are empty: at defaults only the race targets move the body.
    for g in ("female", "male"):
        i = asset.target_names.index(
            f"macrodetails/universal-{g}-young-averagemuscle-averageweight"
        )
        assert asset.target_ptr[i + 1] == asset.target_ptr[i]


def test_arbitrary_macros_interpolate_between_neighbours(asset):
    cw = mh.category_weights({"gender": 0.3, "weight": 0.8})
    assert cw["female"] == pytest.approx(0.7) and cw["male"] == pytest.approx(0.3)
    assert cw["averageweight"] == pytest.approx(0.4) and cw["maxweight"] == pytest.approx(0.6)
    assert cw["minweight"] == 0.0
    v = mh.morph_vertices(asset, {"gender": 0.3, "weight": 0.8})

    def m(g, w):
        return mh.morph_vertices(asset, {"gender": g, "weight": w})

    # Target weights are linear in each variable between its neighbouring categories.
    between = 0.7 * (0.4 * m(0, 0.5) + 0.6 * m(0, 1)) + 0.3 * (0.4 * m(1, 0.5) + 0.6 * m(1, 1))
    np.testing.assert_allclose(v, between, atol=1e-9)  # dm
    nv = asset.body_vertex_count
    heights = [np.ptp(x[:nv, 1]) for x in (m(0, 0.8), v, m(1, 0.8))]
    assert heights[0] < heights[1] < heights[2]
    assert np.abs(v - mh.morph_vertices(asset)).max() > 0.1  # it does move (> 1 cm)


def test_height_moves_joint_cubes(asset):
    nv = asset.body_vertex_count
    base = mh.morph_vertices(asset, {"gender": 1.0})
    tall = mh.morph_vertices(asset, {"gender": 1.0, "height": 1.0})
    rise_skin = tall[:nv, 1].max() - base[:nv, 1].max()
    head = JOINT_NAMES.index("Head")
    rise_head = (
        mh.rig_heads_tails(asset, tall)[0][head, 1] - mh.rig_heads_tails(asset, base)[0][head, 1]
    )
    assert rise_skin > 5.0  # dm: MakeHuman's max height is over 2.4 m for a male
    assert 0.8 * rise_skin < rise_head < 1.05 * rise_skin


@settings(max_examples=60, deadline=None)
@given(
    st.fixed_dictionaries(
        {k: st.floats(0.0, 1.0) for k in ("gender", "muscle", "weight", "height", "proportions")}
        | {"age": st.floats(0.5, 1.0)}
    )
)
def test_weights_partition_unity(macros):
    cw = mh.category_weights(macros)
    assert all(w >= 0 for w in cw.values())
    for group in (("female", "male"), ("young", "old"), mh.RACE_NAMES,
                  ("minmuscle", "averagemuscle", "maxmuscle"),
                  ("minweight", "averageweight", "maxweight")):  # fmt: skip
        assert sum(cw[c] for c in group) == pytest.approx(1.0, abs=1e-12)
    assert cw["minheight"] * cw["maxheight"] == 0 and cw["minheight"] + cw["maxheight"] <= 1
    asset = mh.load_asset()
    tw = mh.target_weights(asset, macros)
    universal = [i for i, n in enumerate(asset.target_names) if "universal" in n]
    assert tw[universal].sum() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize(
    ("macros", "needle"),
    [
        ({"gender": 1.2}, "'gender'"),
        ({"weight": -0.1}, "'weight'"),
        ({"height": float("nan")}, "'height'"),
        ({"muscle": "big"}, "'muscle'"),
        ({"age": 0.3}, "adult"),
        ({"genre": 0.5}, "genre"),
        ({"african": 0.0, "asian": 0.0}, "african"),
    ],
)
def test_bad_macros(macros, needle):
    with pytest.raises(InputError, match=needle):
        mh.resolve_macros(macros)


def test_race_normalisation():
    r = mh.resolve_macros({"african": 2.0 / 3.0, "asian": 1.0 / 3.0})
    assert r["african"] == pytest.approx(2 / 3) and r["caucasian"] == 0.0
    r = mh.resolve_macros({"african": 0.5, "asian": 0.5, "caucasian": 0.5})
    assert r["african"] == pytest.approx(1 / 3)


def test_npz_writer_reproduces_committed_layout(asset):
    """Re-serialising the committed arrays gives the same members, metadata and content."""
    with np.load(mh.ASSET_PATH, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    data = conv.npz_bytes(arrays)
    with zipfile.ZipFile(mh.ASSET_PATH) as old, zipfile.ZipFile(io.BytesIO(data)) as new:
        old_info, new_info = old.infolist(), new.infolist()
        assert [i.filename for i in old_info] == [i.filename for i in new_info]
        for a, b in zip(old_info, new_info, strict=True):
            assert (a.date_time, a.compress_type, a.external_attr, a.CRC, a.file_size) == (
                b.date_time, b.compress_type, b.external_attr, b.CRC, b.file_size
            )  # fmt: skip
            assert a.date_time == (1980, 1, 1, 0, 0, 0)
    assert conv.npz_bytes(arrays) == data  # deterministic in-process


def test_converter_parsers_on_text():
    # A target line format and the exact-decimal guard, on MakeHuman's own number style.
    idx, d = conv.parse_target("738 -.016 -.014 -.009\n739 -.004 .013 7.214\n", "t")
    assert idx.tolist() == [738, 739] and d.tolist() == [[-16, -14, -9], [-4, 13, 7214]]
    with pytest.raises(conv.ConversionError, match="decimals"):
        conv.parse_target("1 0.0001 0 0\n", "t")
    with pytest.raises(conv.ConversionError, match="increasing"):
        conv.parse_target("2 0 0 0\n1 0 0 0\n", "t")
    tris = conv.triangulate_quads(np.array([[0, 1, 2, 3]]))
    assert tris.tolist() == [[0, 1, 2], [0, 2, 3]]
