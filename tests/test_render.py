"""The Warp ray-casting preview renderer on known scenes and on john's real fit.

Analytic checks: a unit icosphere (subdivisions=5) seen by a pinhole camera at distance D on its
axis has a circular silhouette of radius f tan(asin(1 / D)) pixels (f: focal length in pixels);
the same sphere above the floor with the key light straight up casts a disc shadow of radius 1
under its centre, where the floor's light drops by a factor fixed by the shading formula. The
fitted model's skin moved rigidly across the view moves its silhouette by f * shift / depth.
PNG files are decoded by a small independent reader below (chunk CRCs, zlib, PNG row filters).
"""

from __future__ import annotations

import argparse
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import trimesh

from exports.contact_sheet import (
    contact_sheet,
    mp4_available,
    write_animation,
    write_png,
)
from exports.render import (
    Camera,
    RenderSettings,
    fit_picture,
    fitted_scene,
    frame_camera,
    prepare_scene,
    render,
    render_fitted,
    render_stage_frames,
)
from exports.scene_mesh import SceneMesh
from exports.stage_reader import StageReader
from exports.usd_static import StageStatic
from exports.usd_writer import UsdAnimationWriter
from scenes.errors import InputError
from sim.app.commands import preview

#: Silhouette area against the analytic disc (the issue's bound); the icosphere's inscribed
#: polytope alone is ~0.05 % smaller.
AREA_RTOL = 0.02
SPHERE_D = 5.0
W, H = 320, 240


def analytic_disc_area(camera: Camera, radius: float, distance: float) -> float:
    """Pixels covered by a sphere of `radius` on the optical axis at `distance`."""
    r_px = camera.focal_px * np.tan(np.arcsin(radius / distance))
    return float(np.pi * r_px**2)


def unit_sphere(centre=(0.0, 0.0, 0.0), color=(0.8, 0.3, 0.2), opacity=1.0) -> SceneMesh:
    s = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    return SceneMesh(np.asarray(s.vertices) + centre, np.asarray(s.faces), color, opacity)


def axis_camera(w: int = W, h: int = H) -> Camera:
    return Camera((0.0, -SPHERE_D, 0.0), (0.0, 0.0, 0.0), w, h, 30.0)


def pixel_rays(camera: Camera) -> np.ndarray:
    """(H, W, 3) unit ray directions through the pixel centres, as the kernel makes them."""
    f, r, u = camera.basis()
    x = 2.0 * (np.arange(camera.width) + 0.5) / camera.width - 1.0
    y = 1.0 - 2.0 * (np.arange(camera.height) + 0.5) / camera.height
    d = f + x[None, :, None] * r + y[:, None, None] * u
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


# -- a small PNG reader (independent of Pillow) ------------------------------------------------


def read_png(path: Path) -> np.ndarray:
    """Decode an 8-bit RGB, non-interlaced PNG; checks the signature and every chunk's CRC."""
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, ihdr, names = 8, b"", None, []
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])
        assert zlib.crc32(kind + body) == crc, f"bad CRC in {kind!r}"
        names.append(kind)
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    assert names[0] == b"IHDR" and names[-1] == b"IEND"
    width, height, depth, color_type, _, _, interlace = ihdr
    assert (depth, color_type, interlace) == (8, 2, 0)
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(height, 1 + 3 * width)
    out = np.zeros((height, 3 * width), dtype=np.int32)
    prev = np.zeros(3 * width, dtype=np.int32)
    for y in range(height):
        kind, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        if kind == 0:
            cur = line
        elif kind == 2:
            cur = (line + prev) % 256
        else:  # sub / average / Paeth depend on the pixel to the left: one pixel at a time
            cur = np.zeros_like(line)
            for i in range(len(line)):
                a = cur[i - 3] if i >= 3 else 0
                b = prev[i]
                c = prev[i - 3] if i >= 3 else 0
                if kind == 1:
                    pred = a
                elif kind == 3:
                    pred = (a + b) // 2
                else:
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                cur[i] = (line[i] + pred) % 256
        out[y] = cur
        prev = cur
    return out.reshape(height, width, 3).astype(np.uint8)


# -- fixtures ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sphere_scene():
    return prepare_scene([unit_sphere()])


@pytest.fixture(scope="module")
def model(john_model):
    return john_model


@pytest.fixture(scope="module")
def stage_path(tmp_path_factory, model):
    """Three frames of john: a turn about z and a walk along -Y (rigid motions)."""
    from scipy.spatial.transform import Rotation

    static = StageStatic.from_fitted(model)
    path = tmp_path_factory.mktemp("stage") / "walk.usdc"
    poses = []
    with UsdAnimationWriter(path, fps=30.0, static=static) as out:
        for f in range(3):
            pose = np.eye(4)
            pose[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.4 * f]).as_matrix()
            pose[:3, 3] = (0.05 * f, -0.25 * f, 0.0)
            r, t = pose[:3, :3], pose[:3, 3]
            origins, insertions = static.muscle_ends(model.sites @ r.T + t)
            slices = (model.slice_centres @ r.T + t, model.slice_axes @ r.T, origins, insertions)
            out.write_frame(
                f,
                model.skin_vertices @ r.T + t,
                muscle_slices=slices,
                segment_xforms=pose @ static.rest_xforms,
            )
            poses.append(pose)
    return path, poses, static


# -- known scenes ------------------------------------------------------------------------------


@pytest.mark.parametrize("antialias", ["adaptive", "full", "none"])
def test_sphere_silhouette_area(sphere_scene, antialias):
    cam = axis_camera()
    res = render(sphere_scene, cam, RenderSettings(floor=False, antialias=antialias))
    expected = analytic_disc_area(cam, 1.0, SPHERE_D)
    area = float(res.coverage.sum())
    assert abs(area - expected) <= AREA_RTOL * expected, (area, expected)
    # Measured: adaptive and full 26,243.2, none 26,236 px against 26,254.0 (-0.04 / -0.07 %).
    assert abs(area - expected) <= 0.005 * expected
    # The picture agrees with the coverage: fully covered pixels differ from the empty
    # scene's, uncovered ones are its exact bits.
    empty = render(prepare_scene([]), cam, RenderSettings(floor=False, antialias=antialias))
    changed = np.any(res.image != empty.image, axis=-1)
    assert changed[res.coverage == 1.0].all()
    assert not changed[res.coverage == 0.0].any()
    if antialias == "none":
        assert set(np.unique(res.coverage)) <= {0.0, 1.0}
    else:
        partial = (res.coverage > 0) & (res.coverage < 1)
        # Fractional coverage lies on the silhouette ring only (radius 91.4 px +- 2 px).
        yy, xx = np.nonzero(partial)
        rad = np.hypot(xx + 0.5 - W / 2, yy + 0.5 - H / 2)
        r_px = np.sqrt(expected / np.pi)
        assert partial.sum() > 2 * np.pi * r_px * 0.5
        assert np.abs(rad - r_px).max() < 2.0


def test_translucent_sphere_covers_the_same_disc():
    cam = axis_camera()
    opaque = render(prepare_scene([unit_sphere()]), cam, RenderSettings(floor=False))
    glass = render(prepare_scene([unit_sphere(opacity=0.4)]), cam, RenderSettings(floor=False))
    assert float(glass.coverage.sum()) == pytest.approx(float(opaque.coverage.sum()), rel=0.002)
    # The centre pixel blends the sphere's front and back layers with the sky behind them.
    c = glass.linear[H // 2, W // 2]
    sky = render(prepare_scene([]), cam, RenderSettings(floor=False)).linear[H // 2, W // 2]
    assert not np.allclose(c, sky, atol=0.02)
    assert not np.allclose(c, opaque.linear[H // 2, W // 2], atol=0.02)


def test_cutaway_removes_the_translucent_half():
    """Clip plane x > 0 through the sphere's centre and the optical axis: only the left half
    of the translucent sphere's disc stays (half the analytic area, within 2 %)."""
    cam = axis_camera()
    s = RenderSettings(floor=False, clip_plane=(1.0, 0.0, 0.0, 0.0))
    res = render(prepare_scene([unit_sphere(opacity=0.4)]), cam, s)
    expected = 0.5 * analytic_disc_area(cam, 1.0, SPHERE_D)
    assert float(res.coverage.sum()) == pytest.approx(expected, rel=AREA_RTOL)
    assert res.coverage[:, W // 2 + 1 :].max() == 0.0
    assert res.coverage[H // 2, W // 2 - 80 : W // 2 - 1].min() == 1.0
    # Opaque meshes are never cut.
    solid = render(prepare_scene([unit_sphere()]), cam, s)
    assert float(solid.coverage.sum()) == pytest.approx(2 * expected, rel=AREA_RTOL)


def test_per_mesh_colours():
    red = unit_sphere((-1.2, 0.0, 0.0), (0.8, 0.1, 0.1))
    blue = unit_sphere((1.2, 0.0, 0.0), (0.1, 0.1, 0.8))
    cam = Camera((0.0, -8.0, 0.0), (0.0, 0.0, 0.0), W, H, 40.0)
    res = render(prepare_scene([red, blue]), cam, RenderSettings(floor=False))
    f = cam.focal_px
    for x_world, channel in ((-1.2, 0), (1.2, 2)):
        px = int(W / 2 + f * x_world / 8.0)
        c = res.linear[H // 2, px]
        assert c[channel] > 2.5 * c[1], c


def test_floor_shadow_is_the_disc_under_the_sphere():
    """Light straight up: the shadow of a unit sphere centred 2 m above the floor is the unit
    disc under it; there the floor's colour is the unshadowed one times
    (key * 0.45 + ambient * (0.6 + 0.4 * 0.45)) / (key + ambient)."""
    s = RenderSettings(
        antialias="none", light_elevation_deg=90.0, floor_radius=100.0, grid_spacing=100.0
    )
    cam = Camera((0.0, -7.0, 6.0), (0.0, 0.0, 0.5), W, H, 40.0)
    lit = render(prepare_scene([]), cam, s)
    shaded = render(prepare_scene([unit_sphere((0.0, 0.0, 2.0))]), cam, s)
    d = pixel_rays(cam)
    t = -cam.eye[2] / np.minimum(d[..., 2], -1e-9)
    p = np.asarray(cam.eye) + t[..., None] * d
    rho = np.hypot(p[..., 0], p[..., 1])
    floor = (d[..., 2] < 0) & (shaded.coverage == 0)
    inside, outside = floor & (rho < 0.98), floor & (rho > 1.02)
    assert inside.sum() > 2000 and outside.sum() > 20000
    lit_f = 1.0 - s.shadow_strength
    factor = (s.key * lit_f + s.ambient * (0.6 + 0.4 * lit_f)) / (s.key + s.ambient)
    ratio = shaded.linear[inside] / lit.linear[inside]
    np.testing.assert_allclose(ratio, factor, rtol=1e-5)
    np.testing.assert_array_equal(shaded.linear[outside], lit.linear[outside])


def test_framing_keeps_the_box_inside_with_its_margin():
    box = np.array([[-0.5, -0.3, 0.0], [0.5, 0.2, 1.8]])
    for view in ("front", "side", "back"):
        cam = frame_camera(box, view, W, H, margin=0.1)
        f, r, u = cam.basis()
        corners = np.array([[x, y, z] for x in box[:, 0] for y in box[:, 1] for z in box[:, 2]])
        rel = corners - np.asarray(cam.eye)
        depth = rel @ f
        x = (rel @ r) / np.dot(r, r) / depth
        y = (rel @ u) / np.dot(u, u) / depth
        extent = max(np.abs(x).max(), np.abs(y).max())
        # The tighter side touches the margin: |x| or |y| reaches 0.9 of the half-image.
        assert extent == pytest.approx(0.9, abs=1e-9)
    front = frame_camera(box, "front", W, H)
    assert front.basis()[0][1] > 0.95  # looks along +Y at the subject, who faces -Y


# -- the fitted model --------------------------------------------------------------------------


def test_render_is_deterministic(model):
    a = render_fitted(model, "front", 160, 120)
    b = render_fitted(model, "front", 160, 120)
    assert a.shape == (120, 160, 3) and a.dtype == np.uint8
    assert a.tobytes() == b.tobytes()


def test_image_moves_with_the_body(model):
    """Skin only (opaque), fixed camera; the skin shifted 0.1 m to the subject's left moves its
    silhouette right by f * 0.1 / depth pixels (depth of the body centre; the body's own depth
    spread of ~0.25 m in ~5 m gives the 4 % tolerance)."""
    shift = np.array([0.1, 0.0, 0.0])
    skin = SceneMesh(model.skin_vertices, model.skin_faces, (0.8, 0.7, 0.6))
    moved = SceneMesh(model.skin_vertices + shift, model.skin_faces, (0.8, 0.7, 0.6))
    s = RenderSettings(floor=False)
    bounds = prepare_scene([skin]).bounds
    cam = frame_camera(bounds, "front", W, H)
    a = render(prepare_scene([skin]), cam, s)
    b = render(prepare_scene([moved]), cam, s)
    changed = np.any(a.image != b.image, axis=-1).mean()
    assert changed > 0.01
    cols = np.arange(W) + 0.5
    rows = np.arange(H) + 0.5
    cx = [float((c.coverage * cols).sum() / c.coverage.sum()) for c in (a, b)]
    cy = [float((c.coverage * rows[:, None]).sum() / c.coverage.sum()) for c in (a, b)]
    depth = float(np.dot(bounds.mean(axis=0) - np.asarray(cam.eye), cam.basis()[0]))
    expected = cam.focal_px * 0.1 / depth
    assert cx[1] - cx[0] == pytest.approx(expected, rel=0.04)
    assert abs(cy[1] - cy[0]) < 0.05 * expected
    assert float(b.coverage.sum()) == pytest.approx(float(a.coverage.sum()), rel=0.01)


def test_fitted_scene_parts(model):
    meshes = {m.name: m for m in fitted_scene(model, 0.35)}
    assert set(meshes) == {"skin", "muscles", "bones"}
    assert meshes["skin"].opacity == 0.35 and meshes["muscles"].opacity == 1.0
    colors = np.asarray(meshes["muscles"].color)
    assert len(np.unique(colors, axis=0)) == len(set(model.muscle_groups))
    assert "skin" not in {m.name for m in fitted_scene(model, 0.0)}
    with pytest.raises(InputError, match="skin_opacity"):
        fitted_scene(model, 1.5)


def test_fit_picture_and_png(model, tmp_path):
    path = fit_picture(model, tmp_path / "fit.png", width=120, height=180)
    img = read_png(path)
    assert [p.name for p in tmp_path.iterdir()] == ["fit.png"]  # no temporary file left
    tiles = [
        img[img.shape[0] - 180 - 8 - 24 : img.shape[0] - 8 - 24, 8 + i * 128 : 128 + i * 128]
        for i in range(3)
    ]
    assert img.shape[1] == 3 * 120 + 4 * 8
    assert all(t.shape == (180, 120, 3) for t in tiles)
    # front and back differ; each tile shows the body (not the plain background).
    assert np.abs(tiles[0].astype(int) - tiles[2].astype(int)).mean() > 1.0
    assert all(t.std() > 5 for t in tiles)


def test_png_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    img[10:20] = 128  # flat rows so the encoder picks several filter types
    path = write_png(tmp_path / "x.png", img)
    np.testing.assert_array_equal(read_png(path), img)
    with pytest.raises(InputError, match=r"\.png"):
        write_png(tmp_path / "x.jpg", img)


def test_contact_sheet_layout():
    tiles = [np.full((30, 40, 3), v, np.uint8) for v in (10, 90, 170, 250, 60)]
    sheet = contact_sheet(tiles, ["a", "b", "c", "d", "e"], columns=3, padding=4, font_size=10)
    label_h = 16
    assert sheet.shape == (2 * (30 + label_h) + 3 * 4, 3 * 40 + 4 * 4, 3)
    for i, t in enumerate(tiles):
        r, c = divmod(i, 3)
        y, x = 4 + r * (30 + label_h + 4), 4 + c * (40 + 4)
        np.testing.assert_array_equal(sheet[y : y + 30, x : x + 40], t)
        strip = sheet[y + 30 : y + 30 + label_h, x : x + 40]
        assert strip.min() < 120  # the label is drawn
    with pytest.raises(ValueError, match="same size"):
        contact_sheet([tiles[0], np.zeros((5, 5, 3), np.uint8)])


def test_animation_file(tmp_path):
    from PIL import Image

    frames = [np.full((24, 32, 3), v, np.uint8) for v in (0, 120, 240)]
    gif = write_animation(tmp_path / "a.gif", frames, fps=10)
    with Image.open(gif) as im:
        assert im.n_frames == 3 and im.size == (32, 24)
    mp4 = write_animation(tmp_path / "a.mp4", frames, fps=10)
    assert mp4.suffix == (".mp4" if mp4_available() else ".gif")
    assert mp4.stat().st_size > 0


# -- USD stages --------------------------------------------------------------------------------


def test_stage_reader_returns_the_written_geometry(stage_path, model):
    path, poses, static = stage_path
    reader = StageReader(path)
    assert (reader.start, reader.end, reader.fps, reader.body) == (0.0, 2.0, 30.0, model.name)
    for f in (0, 2):
        r, t = poses[f][:3, :3], poses[f][:3, 3]
        parts = {m.name: m for m in reader.meshes(f)}
        np.testing.assert_array_equal(
            parts["skin"].points, (model.skin_vertices @ r.T + t).astype(np.float32)
        )
        # Bones, in the stage's order (by segment): float32 segment-local points under float64
        # transforms (the writer's tolerance).
        order = np.argsort(static.bone_segments, kind="stable")
        want_bones = np.concatenate([model.bone_mesh(int(b))[0] for b in order]) @ r.T + t
        np.testing.assert_allclose(parts["bones"].points, want_bones, atol=2e-6)
        muscles = np.concatenate([m.points for n, m in parts.items() if "/Muscles/" in n])
        assert len(muscles) == static.muscle_point_count
        origins, insertions = static.muscle_ends(model.sites @ r.T + t)
        want = static.muscle_points(
            model.slice_centres @ r.T + t, model.slice_axes @ r.T, origins, insertions
        )
        np.testing.assert_allclose(np.sort(muscles, axis=0), np.sort(want, axis=0), atol=2e-6)
    with pytest.raises(InputError, match=r"outside the stage's frames 0\.\.2"):
        reader.meshes(3)


def test_stage_frames_and_preview_command(stage_path, tmp_path):
    path, _, _ = stage_path
    images = render_stage_frames(path, [0, 2], "side", 160, 120)
    assert len(images) == 2 and images[0].shape == (120, 160, 3)
    assert np.abs(images[0].astype(int) - images[1].astype(int)).mean() > 1.0

    args = argparse.Namespace(
        stage=str(path),
        frames="0,1,2",
        output=str(tmp_path / "sheet.png"),
        width=160,
        height=120,
        view="side",
        skin_opacity=0.35,
        columns=None,
        fixed_camera=False,
        fps=None,
    )
    assert preview.run(args) == 0
    sheet = read_png(tmp_path / "sheet.png")
    assert sheet.shape[1] == 3 * 160 + 4 * 8
    args.output, args.frames = str(tmp_path / "walk.gif"), "0:3"
    assert preview.run(args) == 0
    from PIL import Image

    with Image.open(tmp_path / "walk.gif") as im:
        assert im.n_frames == 3 and im.size == (160, 120)

    for frames, message in (("0,7", "outside the stage's frames"), ("a,b", "--frames")):
        args.frames = frames
        with pytest.raises(InputError, match=message):
            preview.run(args)
    args.frames, args.view = "0", "top"
    with pytest.raises(InputError, match="--view"):
        preview.run(args)


def test_stage_that_is_not_anatomorphs(tmp_path):
    from pxr import Usd, UsdGeom

    path = tmp_path / "other.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Xform.Define(stage, "/World")
    stage.GetRootLayer().Save()
    with pytest.raises(InputError, match="/Body/Skin"):
        StageReader(path)
    with pytest.raises(InputError, match="no such file"):
        StageReader(tmp_path / "missing.usdc")


def test_adaptive_antialiasing_matches_full_supersampling(model):
    """Adaptive AA spends the 4 extra samples only where neighbours differ; on john's fit the
    result stays within a fraction of a grey level of supersampling every pixel."""
    scene = prepare_scene(fitted_scene(model))
    cam = frame_camera(scene.bounds, "front", 200, 150)
    adaptive = render(scene, cam)
    full = render(scene, cam, RenderSettings(antialias="full"))
    assert adaptive.samples[1] < 0.5 * full.samples[1]
    diff = np.abs(adaptive.image.astype(int) - full.image.astype(int))
    assert diff.mean() < 0.3, diff.mean()
