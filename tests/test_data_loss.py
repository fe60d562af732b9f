"""Nothing of the user's is overwritten: outputs that are inputs or files anatomorph did not
write are refused before any work, built-in fits are cached apart from the user's fits, and
interrupted runs leave no temporary files (SIGTERM) or have them cleaned by the next run
(SIGKILL); sweep workers end with their parent."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
from cli_helpers import error_line, run_cli, write_user_body

from scenes.atomic import atomic_output, stale_temporaries
from scenes.mocap import WALK

pytestmark = pytest.mark.usefixtures("keep_signal_handlers")
#: Clip frames of the quick runs.
SHORT = ("--frames", "1:3")


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """john's skin as a user scan (PLY) with its skeleton JSON and a texture beside it."""
    folder = tmp_path_factory.mktemp("scan")
    _, mesh, skeleton = write_user_body(folder, "scan")
    return folder, mesh, skeleton


def _snapshot(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


def test_report_on_the_skeleton_is_refused_before_work(scan, capsys, tmp_path):
    folder, mesh, skeleton = scan
    before = _snapshot(folder)
    code, _, err = run_cli(
        capsys, "fit", "--skin", mesh, "--skeleton", skeleton, "-o", tmp_path / "me.fit.npz",
        "--report", skeleton,
    )  # fmt: skip
    assert code == 2
    assert "--report" in error_line(err) and "input --skeleton" in err
    assert _snapshot(folder) == before and list(tmp_path.iterdir()) == []


def test_fit_picture_never_replaces_a_texture_beside_the_scan(scan, capsys, tmp_path):
    _, mesh, skeleton = scan
    local = tmp_path / "scan.ply"
    shutil.copyfile(mesh, local)
    texture = tmp_path / "scan.png"
    texture.write_bytes(b"\x89PNG\r\n\x1a\n a texture of the user")
    code, _, err = run_cli(
        capsys, "fit", "--skin", local, "--skeleton", skeleton, "-o", tmp_path / "scan.fit.npz"
    )
    assert code == 2
    assert "fit picture" in error_line(err) and "--no-picture" in err
    assert texture.read_bytes().endswith(b"a texture of the user")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan.ply", "scan.png"]


def test_summary_json_on_an_input_is_refused(john_fit, capsys, tmp_path):
    mapping = tmp_path / "names.json"
    mapping.write_text(json.dumps({"Hips": "Hips"}))
    clip = tmp_path / "walk.bvh"
    shutil.copyfile(WALK, clip)
    stage = tmp_path / "walk.usdc"
    for summary, words in ((mapping, "input --mapping"), (clip, "expected a .json")):
        code, _, err = run_cli(
            capsys, "animate", john_fit, "--motion", clip, "--mapping", mapping, "-o", stage,
            "--summary-json", summary,
        )  # fmt: skip
        assert code == 2 and words in error_line(err)
    assert mapping.read_text() == json.dumps({"Hips": "Hips"})
    assert clip.read_bytes() == WALK.read_bytes()
    assert not stage.exists()


def test_output_onto_the_fit_or_a_foreign_file_is_refused(john_fit, capsys, tmp_path):
    foreign = tmp_path / "shot.usda"
    foreign.write_text("#usda 1.0\n(doc = 'the layout department')\n")
    gif = tmp_path / "w.gif"
    gif.write_bytes(b"GIF89a someone else's")
    cases = [
        (("-o", foreign), "anatomorph did not write"),
        (("-o", tmp_path / "w.usdc", "--gif", gif), "anatomorph did not write"),
        (("-o", tmp_path / "w.usdc", "--gif", tmp_path / "w.png"), "expected a .gif or .mp4"),
        (("-o", tmp_path / "w.usdc", "--summary-json", foreign), "expected a .json"),
        (("-o", tmp_path / "w.usdc", "--summary-json", gif / "s.json"), "not a folder"),
    ]
    for extra, words in cases:
        code, _, err = run_cli(capsys, "animate", john_fit, "--motion", WALK, *extra)
        assert code == 2 and words in error_line(err), (extra, err)
    assert "the layout department" in foreign.read_text()
    assert gif.read_bytes() == b"GIF89a someone else's"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shot.usda", "w.gif"]
    code, _, err = run_cli(capsys, "fit", "--body", "john", "-o", john_fit.parent)
    assert code == 2 and "expected a .npz" in error_line(err)
    folder = tmp_path / "x.fit.npz"
    folder.mkdir()
    code, _, err = run_cli(capsys, "fit", "--body", "john", "-o", folder)
    assert code == 2 and "existing folder" in error_line(err)
    assert list(tmp_path.glob("*.xml")) == []


def test_animate_body_name_caches_apart_and_keeps_the_users_fit(
    john_fit, capsys, tmp_path, anatomorph_cache
):
    # the user's own fit, under the name the old cache used
    mine = tmp_path / "john.fit.npz"
    shutil.copyfile(john_fit, mine)
    os.utime(mine, (1_000_000_000, 1_000_000_000))
    before = mine.read_bytes()
    stage = tmp_path / "walk.usdc"
    code, _, err = run_cli(capsys, "animate", "john", "--motion", WALK, "-o", stage, *SHORT)
    assert code == 0, err
    assert f"{mine} is left untouched" in err
    assert mine.read_bytes() == before and mine.stat().st_mtime == 1_000_000_000
    from sim.app.models import cache_path

    cached = cache_path("john")
    code, _out, err = run_cli(capsys, "animate", "john", "--motion", WALK, "-o", stage, *SHORT)
    assert code == 0 and f"(cached: {cached})" in err
    assert cached.parent == anatomorph_cache / "fits" and cached.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["john.fit.npz", "walk.usdc"]
    assert mine.read_bytes() == before


def _wait_for(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


def _long_animate(fit, stage):
    return subprocess.Popen(
        [sys.executable, "-m", "sim.app.cli", "animate", str(fit), "--motion", str(WALK), "-o",
         str(stage), "--set", "iterations=200"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _temporaries(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_sigterm_removes_the_temporary_stage(john_fit, tmp_path):
    stage = tmp_path / "walk.usdc"
    proc = _long_animate(john_fit, stage)
    try:
        _wait_for(lambda: _temporaries(tmp_path), 120, "no temporary stage appeared")
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "terminated by signal" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_sigkill_leftover_is_removed_by_the_next_run(john_fit, capsys, tmp_path):
    stage = tmp_path / "walk.usdc"
    proc = _long_animate(john_fit, stage)
    try:
        _wait_for(lambda: _temporaries(tmp_path), 120, "no temporary stage appeared")
        proc.kill()
        proc.wait()
    finally:
        proc.kill()
    (left,) = _temporaries(tmp_path)
    assert f".pid{proc.pid}." in left
    code, _, err = run_cli(capsys, "animate", john_fit, "--motion", WALK, "-o", stage, *SHORT)
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["walk.usdc"]


def test_stale_temporaries_are_those_of_dead_processes_and_old_untagged_ones(tmp_path):
    target = tmp_path / "out.json"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    dead_pid = int(dead.stdout)
    files = {
        "dead": tmp_path / f".out.json.pid{dead_pid}.abcd1234.tmp",
        "alive": tmp_path / f".out.json.pid{os.getppid()}.abcd1234.tmp",
        "old_untagged": tmp_path / ".out.json.abcd1234.tmp",
        "new_untagged": tmp_path / ".out.json.efgh5678.tmp",
        "other_target": tmp_path / f".other.json.pid{dead_pid}.abcd1234.tmp",
        "user_file": tmp_path / ".out.json.notes",
    }
    for path in files.values():
        path.write_text("x")
    os.utime(files["old_untagged"], (time.time() - 3600, time.time() - 3600))
    assert sorted(stale_temporaries(target)) == sorted([files["dead"], files["old_untagged"]])
    with atomic_output(target) as tmp:
        assert f".pid{os.getpid()}." in tmp.name
        tmp.write_text("{}")
    left = {p.name for p in tmp_path.iterdir()}
    assert left == {"out.json"} | {
        files[k].name for k in files if k not in ("dead", "old_untagged")
    }


def _children(pid):
    import psutil

    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_sweep_workers_end_with_their_parent_and_finished_runs_are_kept(
    john_fit, tmp_path, sig, capsys
):
    import psutil

    out = tmp_path / "sweep"
    # runs: LBS, DQS (quick), then three of ours, slower the more iterations
    args = ["sweep", "--fit", john_fit, "--motion", WALK, "-o", out, "--frames", "1:11",
            "--workers", "2", "--set", "iterations=5,100,150"]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim.app.cli", *map(str, args)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        runs = out / "runs"
        _wait_for(lambda: runs.is_dir() and any(runs.glob("[!.]*.json")), 180, "no run finished")
        workers = [p for p in _children(proc.pid) if "python" in p.name().lower()]
        assert workers, "no worker processes"
        proc.send_signal(sig)
        proc.wait(timeout=60)
        _, alive = psutil.wait_procs(workers, timeout=20)
        assert alive == [], f"workers still running after {sig!r}: {alive}"
    finally:
        proc.kill()
        proc.communicate()
    if sig == signal.SIGTERM:
        assert proc.returncode == 128 + signal.SIGTERM
    done = {p.name: p.read_bytes() for p in runs.glob("[!.]*.json")}
    assert 1 <= len(done) < 5
    rerun = [a if a != "2" else "1" for a in args]  # in this process: no workers to start
    code, text, err = run_cli(capsys, *rerun)
    assert code == 0, err
    assert f"{5 - len(done)} computed, {len(done)} already done, 0 failed" in text
    after = {p.name: p.read_bytes() for p in runs.glob("[!.]*.json")}
    assert len(after) == 5 and all(after[name] == data for name, data in done.items())
