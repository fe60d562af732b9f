"""`anatomorph fit` end to end: outputs on success, one clear error line and nothing written on
bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from scenes.body import builtin_body, save_skeleton_json


def _fit(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "sim.app.cli", "fit", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
    )


@pytest.fixture(scope="module")
def john_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("john")
    body = builtin_body("john")
    mesh = folder / "john.ply"
    trimesh.Trimesh(np.array(body.vertices), np.array(body.faces), process=False).export(mesh)
    skeleton = folder / "john.json"
    save_skeleton_json(body, skeleton)
    return body, mesh, skeleton


def test_fit_builtin_body_writes_model_mjcf_and_report(tmp_path):
    """A fit with an anchoring parameter set from the command line: model, MJCF and report;
    the model records the parameter and its anchors follow it (the distance blend only)."""
    from fitting.fitted_model import load_fitted_model

    result = _fit(
        *("--body", "john", "-o", tmp_path / "john.fit.npz", "--report", tmp_path / "r.json"),
        *("--set", "anchoring.bone_weights=distance"),
        *("--set", "anchoring.far_skin=inf"),
    )
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "john.fit.npz").stat().st_size > 1_000_000
    assert (tmp_path / "john.xml").read_text().startswith("<mujoco")
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["criteria"]["muscle_samples_in_skin"]["fraction"] == 1.0
    assert "stage seconds" in result.stdout
    model = load_fitted_model(tmp_path / "john.fit.npz")
    assert model.metadata["fit_params"]["anchoring"]["bone_weights"] == "distance"
    bone_only = np.all((model.anchors.kinds == 0) | (model.anchors.weights == 0), axis=1)
    assert (model.anchors.distances[bone_only, 0] > 0).all()  # not the skin's weights


def _expect_clean_failure(result, tmp_path, *words):
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    assert not list(tmp_path.glob("out*")), list(tmp_path.iterdir())


def test_skin_with_holes_is_refused(john_files, tmp_path):
    body, _, skeleton = john_files
    holey = tmp_path / "holey.ply"
    trimesh.Trimesh(np.array(body.vertices), np.array(body.faces)[10:], process=False).export(holey)
    result = _fit("--skin", holey, "--skeleton", skeleton, "-o", tmp_path / "out.fit.npz")
    _expect_clean_failure(result, tmp_path, "holey.ply", "hole")


def test_joint_outside_the_skin_is_refused(john_files, tmp_path):
    _, mesh, skeleton = john_files
    data = json.loads(skeleton.read_text())
    data["joints"]["LeftHand"]["position"][0] += 0.3
    moved = tmp_path / "moved.json"
    moved.write_text(json.dumps(data))
    result = _fit("--skin", mesh, "--skeleton", moved, "-o", tmp_path / "out.fit.npz")
    _expect_clean_failure(result, tmp_path, "LeftHand", "outside")


def test_empty_mesh_is_refused(john_files, tmp_path):
    _, _, skeleton = john_files
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing here\n")
    result = _fit("--skin", empty, "--skeleton", skeleton, "-o", tmp_path / "out.fit.npz")
    _expect_clean_failure(result, tmp_path, "empty.obj")


def test_bad_parameter_and_output_folder(tmp_path):
    result = _fit("--body", "john", "-o", tmp_path / "out.fit.npz", "--set", "fat_margin=-1")
    _expect_clean_failure(result, tmp_path, "fat_margin")
    result = _fit("--body", "nobody", "-o", tmp_path / "out.fit.npz")
    _expect_clean_failure(result, tmp_path, "nobody", "john")
    (tmp_path / "file").write_text("")
    result = _fit("--body", "john", "-o", tmp_path / "file" / "out.fit.npz")
    assert result.returncode == 2 and "is not a folder" in result.stderr


def test_fit_user_skin_with_digit_landmarks(john_files, tmp_path):
    """A user skin with the template skeleton (joints + finger/toe landmarks) fits as well as
    the built-in body it came from."""
    _, mesh, skeleton = john_files
    assert '"landmarks"' in skeleton.read_text()
    out, report = tmp_path / "me.fit.npz", tmp_path / "me.json"
    result = _fit("--skin", mesh, "--skeleton", skeleton, "-o", out, "--report", report)
    assert result.returncode == 0, result.stderr
    criteria = json.loads(report.read_text())["criteria"]
    assert criteria["muscle_samples_in_skin"]["fraction"] == 1.0
    assert criteria["bone_vertices_in_skin"]["fraction"] >= 0.98
