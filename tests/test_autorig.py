"""Bare scans rigged from the MakeHuman template: frame detection, joint accuracy on a
re-tessellated body with known joints, the `skeleton` command and a fit without a skeleton."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from scenes.body import auto_rig_user_body, load_user_body
from scenes.errors import SkinError
from scenes.frames import YUP_TO_CANONICAL, axes_to_canonical, axis_vector
from scenes.inside import signed_distance
from scenes.scan_frame import candidate_rotations
from scenes.skeleton import JOINT_NAMES
from sim.app.bench_skeleton import joint_errors_cm, make_scan


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """A random adult in a T-pose, decimated to 5k vertices, 1 mm noise, millimetres, Y up,
    turned 12 degrees about the vertical."""
    folder = tmp_path_factory.mktemp("scan")
    return make_scan(folder, "random:7", "T", "decimated", 5000, "mm", "Y", turn_deg=12.0, seed=3)


@pytest.fixture(scope="module")
def rigged(scan):
    body, report = auto_rig_user_body(scan.path)
    return body, report.lines(), report.scan_frame


def test_frames_are_proper_rotations():
    assert np.array_equal(axes_to_canonical("Y", "+Z"), YUP_TO_CANONICAL)
    assert np.array_equal(axes_to_canonical("Z", "-Y"), np.eye(3))
    rots = candidate_rotations()
    assert len(rots) == 24
    assert len({r.tobytes() for r, _, _ in rots}) == 24
    for r, up, front in rots:
        assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
        assert np.array_equal(r @ axis_vector(up), [0.0, 0.0, 1.0])
        assert np.array_equal(r @ axis_vector(front), [0.0, -1.0, 0.0])
    with pytest.raises(ValueError, match="different axes"):
        axes_to_canonical("Y", "-Y")


def test_scan_frame_joints_and_weights(scan, rigged):
    body, report, frame = rigged
    assert any("unit mm, up +Y, facing +Z" in line and "T pose" in line for line in report)
    assert abs(frame.heading_deg + 12.0) <= 2.0
    errors = joint_errors_cm(scan, body, frame)
    joints = np.concatenate([errors[g] for g in errors if g != "digit landmarks"])
    assert len(joints) == len(JOINT_NAMES)
    assert joints.mean() <= 1.5 and joints.max() <= 3.0, errors
    assert errors["digit landmarks"].mean() <= 1.5
    assert body.lbs_painted
    assert np.allclose(body.lbs_weights.sum(axis=1), 1.0, atol=1e-5)
    assert (signed_distance(body.vertices, body.faces, body.skeleton.heads) < 0).all()
    assert 1.0 < body.height_m < 2.3


def test_transferred_weights_match_the_template(scan, rigged):
    """Each scan vertex's strongest joint is the one the template paints at that spot."""
    from scipy.spatial import cKDTree

    from scenes import makehuman as mh
    from scenes.autorig import full_template
    from scenes.scan_frame import heading_rotation
    from scenes.template_pose import T_POSE_ANGLES, template_rig
    from sim.app.bench_skeleton import random_macros

    body, _, frame = rigged
    rig = template_rig()
    truth, _ = full_template(mh.resolve_macros(random_macros(7)), T_POSE_ANGLES)
    truth = truth @ heading_rotation(np.radians(12.0)).T
    _, near = cKDTree(truth[: rig.body_count]).query(frame.axes_from_canonical(body.vertices))
    painted = rig.weights[near].argmax(axis=1)
    assert np.mean(body.lbs_indices[:, 0] == painted) > 0.95


def test_skeleton_command_writes_a_loadable_file(scan, rigged, tmp_path):
    from sim.app.cli import main

    out = tmp_path / "scan.skeleton.json"
    assert main(["skeleton", str(scan.path), "-o", str(out)]) == 0
    data = json.loads(out.read_text())
    assert (data["unit"], data["up"], data["front"]) == ("mm", "+Y", "+Z")
    assert set(data["joints"]) == set(JOINT_NAMES) and "joint-l-finger-2-1" in data["landmarks"]
    picture = tmp_path / "scan.skeleton.png"
    assert picture.stat().st_size > 10_000
    loaded = load_user_body(scan.path, out)
    body, _, frame = rigged
    turn = frame.axes_from_canonical  # the JSON describes the file's axes, no heading turn
    assert np.allclose(loaded.skeleton.heads, turn(body.skeleton.heads), atol=1e-9)
    assert np.allclose(loaded.vertices, turn(body.vertices), atol=1e-9)
    assert not loaded.lbs_painted  # a given skeleton gets the fallback weights


def test_implausible_meshes_are_refused_before_slow_work(tmp_path, scan):
    box = tmp_path / "box.obj"
    trimesh.creation.box((0.4, 0.3, 1.7)).export(box)
    with pytest.raises(SkinError, match=r"does not look like a person .* 1\.700 m tall"):
        load_user_body(box)
    pebble = tmp_path / "pebble.obj"
    trimesh.creation.icosphere(radius=0.2).export(pebble)
    with pytest.raises(SkinError, match=r"0\.4 units tall .* expected a person 1\.0-2\.3 m"):
        load_user_body(pebble)
    with pytest.raises(SkinError, match="with --unit m; expected a person"):
        load_user_body(scan.path, unit="m")


def test_fit_without_a_skeleton_uses_the_transferred_weights(scan, tmp_path, capsys):
    """`anatomorph fit --skin scan.obj` with no skeleton: rigged, fitted, weights marked
    painted (so the skin anchoring's "auto" bone weights take them)."""
    from sim.app.cli import main

    out, report = tmp_path / "scan.fit.npz", tmp_path / "report.json"
    args = ["fit", "--skin", str(scan.path), "-o", str(out), "--report", str(report)]
    assert main([*args, "--no-picture", "--no-mjcf"]) == 0
    printed = capsys.readouterr().out
    assert "scan frame: unit mm, up +Y, facing +Z" in printed
    assert "bone vertices inside skin" in printed
    meta = json.loads(report.read_text())
    assert meta["lbs_weights"] == "painted"
    assert meta["criteria"]["bone_vertices_in_skin"]["fraction"] >= 0.98
    assert out.stat().st_size > 1_000_000
    assert main(["fit", "--body", "john", "-o", str(out), "--unit", "cm"]) == 2
