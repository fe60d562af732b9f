"""Motion capture to USD end to end (`sim.app.animate`, `anatomorph animate`) on john and the
walk."""

import subprocess
import sys

import numpy as np
import pytest

from scenes.mocap import WALK
from sim.app.animate import animate
from sim.app.driven import segment_motion

FRAMES = "1:25"


@pytest.fixture(scope="module")
def john(john_model, john_fit):
    return john_model, john_fit


@pytest.fixture(scope="module")
def stage(john, tmp_path_factory):
    model, _ = john
    out = tmp_path_factory.mktemp("usd") / "walk.usdc"
    result = animate(model, WALK, out, frames=FRAMES)
    return out, result


def test_stage_has_the_clips_frames_and_time_codes(stage):
    from pxr import Usd

    path, result = stage
    st = Usd.Stage.Open(str(path))
    assert result.frames == 24
    assert st.GetStartTimeCode() == 1 and st.GetEndTimeCode() == 24
    assert st.GetTimeCodesPerSecond() == 120 and st.GetFramesPerSecond() == 120
    points = st.GetPrimAtPath("/Body/Skin").GetAttribute("points")
    assert points.GetTimeSamples() == [float(f) for f in range(1, 25)]


def test_resampled_stage_has_the_new_rate(john, tmp_path):
    """--fps 30 from the 120 fps walk: frames 1..24 of the clip (0.2 s) become 6 frames at
    30 fps, time codes from 0 (the clip's 1/120 s, rounded); only the asked layers exist."""
    from pxr import Usd

    model, _ = john
    out = tmp_path / "walk30.usdc"
    result = animate(model, WALK, out, frames="1:25", fps=30, layers=("skin", "skeleton"))
    st = Usd.Stage.Open(str(out))
    assert result.fps == 30 and result.clip_fps == pytest.approx(120.0, rel=1e-4)
    assert st.GetTimeCodesPerSecond() == 30 and st.GetFramesPerSecond() == 30
    assert result.frames == 6 and result.first_frame == 0
    assert (st.GetStartTimeCode(), st.GetEndTimeCode()) == (0, 5)
    points = st.GetPrimAtPath("/Body/Skin").GetAttribute("points")
    assert points.GetTimeSamples() == [float(f) for f in range(6)]
    assert st.GetPrimAtPath("/Body/Skeleton").IsValid()
    assert not st.GetPrimAtPath("/Body/Muscles").IsValid()
    assert not st.GetPrimAtPath("/Body/Bones").IsValid()
    assert set(result.layer_bytes) == {"skin", "skeleton"}
    assert result.layer_bytes["skin"] > 100 * result.layer_bytes["skeleton"] > 0
    layout = st.GetRootLayer().customLayerData["anatomorph"]
    assert list(layout["layers"]) == ["skin", "skeleton"] and layout["fps"] == 30


def test_summary_metrics_agree_with_sim_metrics(john, stage):
    from pxr import Usd

    from sim.metrics import edge_strain, volume_deviation

    model, _ = john
    path, result = stage
    st = Usd.Stage.Open(str(path))
    points = st.GetPrimAtPath("/Body/Skin").GetAttribute("points")
    frames = np.stack([np.asarray(points.Get(f), dtype=np.float64) for f in range(1, 25)])
    volume = volume_deviation(frames, model.skin_vertices, model.skin_faces)
    strain = edge_strain(frames, model.skin_vertices, model.skin_faces)
    assert result.metrics["volume_max_abs_dev"] == pytest.approx(volume["max_abs_dev"], rel=1e-9)
    assert result.metrics["volume_mean_abs_dev"] == pytest.approx(volume["mean_abs_dev"], rel=1e-9)
    assert result.metrics["strain_rms"] == pytest.approx(strain["rms"], rel=1e-9)


def test_skin_points_equal_the_deformer_bit_for_bit(john, stage):
    from pxr import Usd, UsdGeom

    from scenes.bvh import read_bvh
    from sim.articulated import articulated_from_fitted
    from sim.deformer import Deformer
    from sim.drive import drive
    from sim.grounding import ground_motion
    from sim.retarget import retarget

    model, _ = john
    path, _ = stage
    art = articulated_from_fitted(model)
    moved = retarget(read_bvh(WALK), model.skeleton).slice(1, 25)
    moved, _, _ = ground_motion(moved, model.skin_vertices, model.lbs_indices, model.lbs_weights)
    rot, trans = segment_motion(drive(art, moved), art.rest_rotations, model.joint_heads)
    deformer = Deformer(model)
    expected = {}
    for i in range(24):
        state = deformer.step(rot[i], trans[i])
        if i + 1 in (1, 12, 24):
            expected[i + 1] = np.asarray(state.skin_points, dtype=np.float32)
    st = Usd.Stage.Open(str(path))
    mesh = UsdGeom.Mesh(st.GetPrimAtPath("/Body/Skin"))
    for frame, points in expected.items():
        written = np.asarray(mesh.GetPointsAttr().Get(frame), dtype=np.float32)
        assert written.tobytes() == points.tobytes(), frame
        lo, hi = np.asarray(mesh.GetExtentAttr().Get(frame))
        assert np.all(written >= lo) and np.all(written <= hi)


def test_skeleton_and_validation(john, stage):
    from pxr import Usd, UsdSkel

    from exports.usd_validate import validate_stage

    model, _ = john
    path, _ = stage
    st = Usd.Stage.Open(str(path))
    skeleton = UsdSkel.Skeleton(st.GetPrimAtPath("/Body/Skeleton"))
    joints = [str(j).rsplit("/", 1)[-1] for j in skeleton.GetJointsAttr().Get()]
    assert joints == list(model.joint_names)
    assert validate_stage(path) == []


def test_interrupted_export_leaves_previous_file(john, tmp_path):
    model, _ = john
    out = tmp_path / "walk.usdc"
    out.write_bytes(b"previous")

    def stop(done, total):
        if done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        animate(model, WALK, out, frames="1:10", progress=stop)
    assert out.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["walk.usdc"]


def _animate_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "sim.app.cli", "animate", *map(str, args)],
        capture_output=True,
        text=True,
    )


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["nobody", "--motion", WALK], ["nobody", "john"]),
        (["FIT", "--motion", "missing.bvh"], ["missing.bvh"]),
        (["FIT", "--motion", "BROKEN"], ["broken.bvh:"]),
        (["FIT", "--motion", WALK, "--frames", "300:400"], ["--frames", "0..316"]),
        (["FIT", "--motion", WALK, "--set", "stiffness=2"], ["unknown parameter"]),
        (["FIT", "--motion", WALK, "--set", "iterations=-1"], ["iterations"]),
        (["FIT", "--motion", WALK, "--fps", "0"], ["--fps"]),
        (["FIT", "--motion", WALK, "--layers", "skin,hair"], ["--layers", "muscles"]),
        (["FIT", "--motion", WALK, "--rest-frame", "first"], ["--rest-frame", "auto"]),
    ],
)
def test_bad_input_gives_one_error_line(john, tmp_path, args, words):
    _, fit_path = john
    broken = tmp_path / "broken.bvh"
    broken.write_text(WALK.read_text()[:3000])
    args = [fit_path if a == "FIT" else broken if a == "BROKEN" else a for a in args]
    result = _animate_cli(*args, "-o", tmp_path / "out.usdc")
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    assert not (tmp_path / "out.usdc").exists()


def test_output_folder_that_is_a_file_is_refused(john, tmp_path):
    _, fit_path = john
    (tmp_path / "file").write_text("")
    result = _animate_cli(fit_path, "--motion", WALK, "-o", tmp_path / "file" / "out.usdc")
    assert result.returncode == 2 and "is not a folder" in result.stderr


def test_cli_writes_gif_and_per_frame_normals(john, tmp_path):
    from PIL import Image
    from pxr import Usd, UsdGeom

    _, fit_path = john
    out, gif = tmp_path / "run.usdc", tmp_path / "run.gif"
    result = _animate_cli(
        fit_path,
        "--motion",
        WALK,
        "-o",
        out,
        "--frames",
        "1:7",
        "--normals",
        "per_frame",
        "--gif",
        gif,
    )
    assert result.returncode == 0, result.stderr
    with Image.open(gif) as image:
        assert image.n_frames == 6
    stage = Usd.Stage.Open(str(out))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Body/Skin"))
    assert len(mesh.GetNormalsAttr().GetTimeSamples()) == 6


def test_a_cached_fit_with_other_anchoring_defaults_is_refitted(john, tmp_path):
    """The cache of a built-in body is reused only if its fit and anchoring parameters are
    today's defaults: a cache written before the anchoring parameters were recorded (or with
    other ones) is fitted again."""
    import dataclasses

    from fitting.fit import FitParams, fit_params_json
    from sim.app.models import cache_path, resolve_model

    model, _ = john
    assert model.metadata["fit_params"] == fit_params_json(FitParams())
    assert "blend_width" in model.metadata["fit_params"]["anchoring"]
    model.save(cache_path("john", tmp_path))
    assert resolve_model("john", tmp_path)[1] == "cached"
    old = {k: v for k, v in model.metadata["fit_params"].items() if k != "anchoring"}
    stale = dataclasses.replace(model, metadata=model.metadata | {"fit_params": old})
    stale.save(cache_path("john", tmp_path))
    refit, how, _ = resolve_model("john", tmp_path)
    assert how == "fitted" and refit.metadata["fit_params"] == fit_params_json(FitParams())


def test_a_cached_fit_made_by_other_package_versions_is_refitted(john, tmp_path):
    """The versions stored in a cached fit must be today's: a fit made by another numpy (or
    warp, mujoco, musclemimic-models, anatomorph) is fitted again, never reused."""
    import dataclasses

    from scenes.versions import package_versions
    from sim.app.models import cache_path, resolve_model

    model, _ = john
    assert model.metadata["versions"] == package_versions()
    older = model.metadata["versions"] | {"numpy": "1.0.0"}
    stale = dataclasses.replace(model, metadata=model.metadata | {"versions": older})
    stale.save(cache_path("john", tmp_path))
    refit, how, path = resolve_model("john", tmp_path)
    assert how == "fitted" and path == cache_path("john", tmp_path)
    assert refit.metadata["versions"] == package_versions()
    assert resolve_model("john", tmp_path)[1] == "cached"
