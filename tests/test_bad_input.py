"""Bad input of every kind gets one error line naming the file and what is wrong, exit 2 (bad
input) or 3 (numerical trouble), and nothing written; nothing ends in a traceback."""

import io
import json
import resource
import signal
import socket
import subprocess
import sys
import threading
import time
import zipfile

import numpy as np
import pytest
import trimesh
from cli_helpers import error_line, run_cli, write_user_body

from fitting.fitted_model import load_fitted_model
from fitting.npz_io import HEADER_KEY, ContainerError
from scenes.errors import InputError
from scenes.mocap import WALK
from sim.app.commands.progress import Progress

pytestmark = pytest.mark.usefixtures("keep_signal_handlers")
SHORT = ("--frames", "1:3")


@pytest.fixture(scope="module")
def john_files(tmp_path_factory):
    """john's skin (PLY) and skeleton JSON (metres, Z up), the template of the user files."""
    body, mesh, skeleton = write_user_body(tmp_path_factory.mktemp("john"), "john")
    return body, mesh, json.loads(skeleton.read_text())


def _write_user(folder, body, skeleton, *, mesh_scale=1.0, points=None, edit=None):
    """A skin PLY and skeleton JSON in `folder`: the mesh scaled by `mesh_scale` and/or with
    its points mapped by `points`, the skeleton (positions mapped by `points` too) edited by
    `edit(dict)`."""
    v = np.array(body.vertices) * mesh_scale
    data = json.loads(json.dumps(skeleton))
    if points is not None:
        v = points(v)
        for joint in data["joints"].values():
            joint["position"] = points(np.array([joint["position"]]))[0].tolist()
            joint["tail"] = points(np.array([joint["tail"]]))[0].tolist()
        data["landmarks"] = {
            k: points(np.array([p]))[0].tolist() for k, p in data["landmarks"].items()
        }
    if edit is not None:
        edit(data)
    mesh, sk = folder / "skin.ply", folder / "skin.json"
    trimesh.Trimesh(v, np.array(body.faces), process=False).export(mesh)
    sk.write_text(json.dumps(data))
    return mesh, sk


def _fit_fails(capsys, tmp_path, mesh, skeleton, *words):
    out = tmp_path / "out" / "me.fit.npz"
    code, _, err = run_cli(capsys, "fit", "--skin", mesh, "--skeleton", skeleton, "-o", out)
    line = error_line(err)
    assert code == 2
    for w in words:
        assert w in line, line
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []
    return line


def _yup(v):
    return np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1)


def _scale(f):
    return lambda v: v * f


def test_skeleton_path_that_is_a_folder(john_files, capsys, tmp_path):
    _, mesh, _ = john_files
    _fit_fails(capsys, tmp_path, mesh, tmp_path, "is a folder")


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda d: d["landmarks"].pop("joint-l-finger-2-4"), ("missing joint-l-finger-2-4",)),
        (lambda d: d["landmarks"].update({"joint-l-finger-9": [0, 0, 1]}), ("unknown",)),
        (lambda d: d["landmarks"]["joint-r-finger-3-4"].__setitem__(0, -2.0), ("outside",)),
        (lambda d: d["joints"]["Hips"]["position"].__setitem__(0, True), ("joints.Hips",)),
        (lambda d: d["landmarks"]["joint-l-hand"].__setitem__(2, False), ("joint-l-hand",)),
    ],
    ids=["landmark-missing", "landmark-unknown", "landmark-2m-out", "true-joint", "false-mark"],
)
def test_bad_landmarks_and_booleans(john_files, capsys, tmp_path, edit, words):
    body, _, skeleton = john_files
    mesh, sk = _write_user(tmp_path, body, skeleton, edit=edit)
    _fit_fails(capsys, tmp_path, mesh, sk, *words)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"mesh_scale": 100.0}, ("same unit",)),  # skin in cm, skeleton in m
        ({"points": _scale(100.0)}, ("field 'unit'", "'cm'")),  # both cm, labelled m
        ({"edit": lambda d: d.update(unit="cm")}, ("field 'unit'", "'m'")),  # m labelled cm
        ({"points": _yup}, ("field 'up'", "'Y'")),  # Y-up files declared Z
    ],
    ids=["skin-cm-skeleton-m", "cm-labelled-m", "m-labelled-cm", "y-up-declared-z"],
)
def test_units_and_up_axis_are_checked_before_fitting(john_files, capsys, tmp_path, kwargs, words):
    body, _, skeleton = john_files
    mesh, sk = _write_user(tmp_path, body, skeleton, **kwargs)
    _fit_fails(capsys, tmp_path, mesh, sk, *words)


def test_y_up_files_declared_y_are_accepted(john_files, tmp_path):
    from scenes.body import load_user_body

    body, _, skeleton = john_files
    mesh, sk = _write_user(tmp_path, body, skeleton, points=_yup, edit=lambda d: d.update(up="Y"))
    user = load_user_body(mesh, sk)
    assert user.height_m == pytest.approx(body.height_m, abs=1e-6)


def test_random_bytes_as_a_skin(john_files, capsys, tmp_path):
    _, _, skeleton = john_files
    sk = tmp_path / "sk.json"
    sk.write_text(json.dumps(skeleton))
    for suffix in (".obj", ".ply", ".stl", ".glb"):
        mesh = tmp_path / f"noise{suffix}"
        mesh.write_bytes(np.random.default_rng(7).bytes(20000))
        line = _fit_fails(capsys, tmp_path, mesh, sk, str(mesh))
        assert "charset" not in line and "module" not in line.lower()


def _rewrite_header(src, dst, header_bytes):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == f"{HEADER_KEY}.npy":
                buf = io.BytesIO()
                np.save(buf, np.frombuffer(header_bytes, dtype=np.uint8))
                data = buf.getvalue()
            zout.writestr(item, data)


def test_fit_files_with_a_list_header_or_empty_metadata(john_fit, capsys, tmp_path):
    with zipfile.ZipFile(john_fit) as z:
        raw = np.load(io.BytesIO(z.read(f"{HEADER_KEY}.npy"))).tobytes()
    header = json.loads(raw)
    empty_meta = dict(header, metadata={})
    names_short = json.loads(raw)
    names_short["metadata"]["muscle_names"] = names_short["metadata"]["muscle_names"][:-1]
    for name, doc in (("list", [1, 2]), ("empty", empty_meta), ("short", names_short)):
        bad = tmp_path / f"{name}.fit.npz"
        _rewrite_header(john_fit, bad, json.dumps(doc).encode())
        with pytest.raises(ContainerError, match=name):
            load_fitted_model(bad)
        stage = tmp_path / f"{name}.usdc"
        code, _, err = run_cli(capsys, "animate", bad, "--motion", WALK, "-o", stage, *SHORT)
        assert code == 2 and str(bad) in error_line(err)
        assert not stage.exists()


def _limited_file_size(limit):
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


@pytest.mark.parametrize("command", ["animate", "fit"])
def test_a_full_disk_is_one_line(john_fit, tmp_path, command):
    """Writes beyond RLIMIT_FSIZE fail with EFBIG, as writes to a full disk fail with ENOSPC."""
    if command == "animate":
        args = [
            "animate",
            john_fit,
            "--motion",
            WALK,
            "-o",
            tmp_path / "w.usdc",
            "--frames",
            "1:40",
        ]
    else:
        args = ["fit", "--body", "john", "-o", tmp_path / "j.fit.npz", "--no-picture"]
    result = subprocess.run(
        [sys.executable, "-m", "sim.app.cli", *map(str, args)],
        capture_output=True,
        text=True,
        preexec_fn=_limited_file_size(3_000_000),
    )
    assert result.returncode == 2, result.stderr
    line = error_line(result.stderr)
    assert "too large" in line.lower()
    leftovers = [p.name for p in tmp_path.iterdir()]
    assert leftovers == [], leftovers  # no temporary, and no MJCF without its model


@pytest.fixture(scope="module")
def stage(john_fit, tmp_path_factory):
    from sim.app.animate import animate

    path = tmp_path_factory.mktemp("stage") / "walk.usdc"
    animate(load_fitted_model(john_fit), WALK, path, frames="1:4")
    return path


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (("--columns", "0"), "--columns"),
        (("--fps", "0"), "--fps"),
        (("--frames", "9:2"), "--frames"),
        (("--width", "0"), "--width"),
    ],
)
def test_preview_options(stage, capsys, tmp_path, extra, words):
    code, _, err = run_cli(capsys, "preview", stage, "-o", tmp_path / "p.gif", *extra)
    assert code == 2 and words in error_line(err)
    assert list(tmp_path.iterdir()) == []


def test_preview_of_a_truncated_stage_or_a_bvh(stage, capsys, tmp_path):
    cut = tmp_path / "cut.usdc"
    cut.write_bytes(stage.read_bytes()[: stage.stat().st_size // 2])
    disguised = tmp_path / "walk.usdc"
    disguised.write_bytes(WALK.read_bytes())
    for given, words in ((cut, "truncated"), (disguised, "cannot open"), (WALK, "USD stage")):
        code, _, err = run_cli(capsys, "preview", given, "-o", tmp_path / "p.png")
        assert code == 2 and str(given) in error_line(err) and words in err, err
    assert not (tmp_path / "p.png").exists()


@pytest.mark.parametrize(
    ("frames", "words"), [("5:2", "reversed"), ("0:0", "empty"), ("0:100000", "outside")]
)
def test_frames_say_empty_reversed_or_outside(john_fit, capsys, tmp_path, frames, words):
    code, _, err = run_cli(
        capsys, "animate", john_fit, "--motion", WALK, "-o", tmp_path / "w.usdc", "--frames", frames
    )
    assert code == 2 and words in error_line(err)


def _edited_walk(tmp_path, *, rename=None, jump_frame=None):
    lines = WALK.read_text().splitlines()
    if rename:
        lines = [ln.replace(f"JOINT {rename[0]}", f"JOINT {rename[1]}") for ln in lines]
    if jump_frame is not None:
        first = next(i for i, ln in enumerate(lines) if ln.startswith("Frame Time")) + 1
        values = lines[first + jump_frame].split()
        values[0] = str(float(values[0]) + 1e5)  # 1 km in the clip's inches
        lines[first + jump_frame] = " ".join(values)
    path = tmp_path / "edited.bvh"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_unmapped_joints_warn_and_strict_fails(john_fit, capsys, tmp_path):
    clip = _edited_walk(tmp_path, rename=("LThumb", "Gizmo"))
    stage = tmp_path / "w.usdc"
    code, _, err = run_cli(capsys, "animate", john_fit, "--motion", clip, "-o", stage, *SHORT)
    assert code == 0, err
    warnings = [ln for ln in err.splitlines() if "warning:" in ln]
    assert len(warnings) == 2
    assert "not mapped" in warnings[0] and warnings[0].endswith("Gizmo")
    assert "no BVH joint drives" in warnings[1] and warnings[1].endswith("LThumb")
    stage.unlink()
    code, _, err = run_cli(
        capsys, "animate", john_fit, "--motion", clip, "-o", stage, "--strict", *SHORT
    )
    assert code == 2 and "unmapped BVH joints: Gizmo" in error_line(err)
    assert not stage.exists()


@pytest.mark.parametrize("mode", ["kinematic", "tracked"])
def test_impossible_motion_names_the_clip_frame(john_fit, capsys, tmp_path, mode):
    clip = _edited_walk(tmp_path, jump_frame=7)
    stage = tmp_path / "w.usdc"
    args = ("animate", john_fit, "--motion", clip, "-o", stage, "--mode", mode, "--frames", "2:20")
    code, _, err = run_cli(capsys, *args)
    assert code == 2 and "clip frame 7" in error_line(err)
    assert not stage.exists()


def test_progress_lines_when_stderr_is_not_a_terminal():
    stream = io.StringIO()
    with Progress("animate", "frame", total=10, stream=stream, interval_s=0.05) as bar:
        bar.update_to(4)
        time.sleep(0.3)
    lines = stream.getvalue().splitlines()
    assert len(lines) >= 2
    assert lines[-1].startswith("animate: 4/10 frames (40 %)") and "left" in lines[-1]


def test_cluster_address_that_does_not_answer_fails_within_the_timeout():
    from sim.app.sweep_run import probe_scheduler

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    held = []
    threading.Thread(target=lambda: held.append(server.accept()), daemon=True).start()
    start = time.monotonic()
    with pytest.raises(InputError, match="no answer as a Dask scheduler within 2 s"):
        probe_scheduler(f"tcp://127.0.0.1:{server.getsockname()[1]}", timeout_s=2.0)
    assert time.monotonic() - start < 10.0
    server.close()
    with pytest.raises(InputError, match="cannot reach"):
        probe_scheduler("nonsense://nowhere", timeout_s=2.0)
