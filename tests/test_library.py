"""A mocap library onto one fit (`sim.app.library`, `anatomorph animate FIT --motion FOLDER`): one
stage per clip, clips done with the same inputs skipped, failures listed, worker processes."""

from __future__ import annotations

import subprocess
import sys

import pytest

from scenes.mocap import WALK
from sim.app.library import clip_paths, run_library, stage_key

RUN = WALK.parent / "cmu_09_01_run.bvh"


def _cut(src, start: int, count: int) -> str:
    """BVH text of `count` frames of `src` from `start` (the hierarchy kept)."""
    lines = src.read_text().replace("\r\n", "\n").replace("\r", "\n").split("\n")
    m = lines.index("MOTION")
    rows = [line for line in lines[m + 3 :] if line.strip()]
    return "\n".join([*lines[: m + 1], f"Frames: {count}", lines[m + 2], *rows[start:][:count]])


@pytest.fixture(scope="module")
def fit_path(john_fit):
    return john_fit


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    clips = tmp_path_factory.mktemp("clips")
    for i, (src, start) in enumerate([(WALK, 1), (WALK, 100), (RUN, 1)]):
        (clips / f"clip_{i}.bvh").write_text(_cut(src, start, 8))
    (clips / "broken.bvh").write_text(WALK.read_text()[:3000])
    (clips / "notes.txt").write_text("not a clip")
    return clips


def test_folder_of_clips_with_workers(fit_path, folder, tmp_path):
    out = tmp_path / "stages"
    cmd = [sys.executable, "-m", "sim.app.cli", "animate", str(fit_path), "--motion", str(folder)]
    result = subprocess.run(
        [*cmd, "-o", str(out), "--workers", "2"], capture_output=True, text=True
    )
    assert result.returncode == 2, result.stdout + result.stderr  # a bad clip: input error
    assert sorted(p.name for p in out.glob("*.usdc")) == [f"clip_{i}.usdc" for i in range(3)]
    lines = result.stdout.splitlines()
    assert "3 written" in lines[-3] and "1 failed" in lines[-3]
    assert lines[-2] == "failed clips:" and "broken.bvh:" in lines[-1]
    assert "found the end of the file" in lines[-1]
    assert not list(out.glob(".*tmp*")), "a failed clip left a temporary file"

    # Same inputs: everything is skipped and nothing rewritten.
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*.usdc")}
    clips = clip_paths([str(folder)])
    assert [c.name for c in clips] == ["broken.bvh", "clip_0.bvh", "clip_1.bvh", "clip_2.bvh"]
    options = {
        "mode": "kinematic",
        "frames": None,
        "sim_params": None,
        "mapping": None,
        "rest_frame": "auto",
        "fps": None,
        "layers": ("skin", "muscles", "bones", "skeleton"),
        "normals": None,
    }
    # Each stage records its key; the same command again skips every clip.
    keys = {p.name: stage_key(p) for p in out.glob("*.usdc")}
    assert all(keys.values())
    again = subprocess.run([*cmd, "-o", str(out)], capture_output=True, text=True)
    assert "0 written" in again.stdout and "3 skipped" in again.stdout, again.stdout
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.usdc")} == before

    # Other options: the stages are redone (here by the Python API, at 30 fps, one clip).
    lines = []
    results = run_library(
        fit_path, clips[1:2], out, options | {"fps": 30.0}, {}, report=lines.append
    )
    assert [r.status for r in results] == ["done"] and "wrote" in lines[0]
    assert stage_key(out / "clip_0.usdc") != keys["clip_0.usdc"]


def test_bad_library_arguments(tmp_path, folder):
    from scenes.errors import InputError

    with pytest.raises(InputError, match="no .bvh files"):
        clip_paths([str(tmp_path)])
    with pytest.raises(InputError, match="no such BVH file or folder"):
        clip_paths([str(tmp_path / "missing")])
    other = tmp_path / "other"
    other.mkdir()
    (other / "clip_0.bvh").write_text("x")
    with pytest.raises(InputError, match="same name"):
        clip_paths([str(folder), str(other / "clip_0.bvh")])
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "sim.app.cli",
            "animate",
            "john",
            "--motion",
            str(folder),
            "-o",
            "x.usdc",
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "give a folder for -o" in result.stderr


def test_clips_on_a_dask_cluster(fit_path, folder, tmp_path):
    """The same clips on a Dask scheduler: the stages come back byte for byte as local runs
    write them (the workers see only the bytes they were sent)."""
    from distributed import LocalCluster

    clips = clip_paths([str(folder)])
    options = {"frames": "0:4", "layers": ("skin", "skeleton")}
    local = run_library(fit_path, clips[1:3], tmp_path / "local", options, {}, report=print)
    with LocalCluster(
        n_workers=1, processes=True, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        remote = run_library(
            fit_path,
            clips[:3],
            tmp_path / "remote",
            options,
            {},
            report=print,
            cluster=cluster.scheduler_address,
        )
    assert [r.status for r in local] == ["done", "done"]
    assert [r.status for r in remote] == ["failed", "done", "done"]
    assert remote[0].clip == str(clips[0]) and "broken.bvh:" in remote[0].message
    for name in ("clip_0.usdc", "clip_1.usdc"):
        from pxr import Usd, UsdGeom

        a = Usd.Stage.Open(str(tmp_path / "local" / name))
        b = Usd.Stage.Open(str(tmp_path / "remote" / name))
        pa = UsdGeom.Mesh(a.GetPrimAtPath("/Body/Skin")).GetPointsAttr()
        pb = UsdGeom.Mesh(b.GetPrimAtPath("/Body/Skin")).GetPointsAttr()
        assert pa.GetTimeSamples() == pb.GetTimeSamples() == [0.0, 1.0, 2.0, 3.0]
        for t in pa.GetTimeSamples():
            assert list(pa.Get(t)) == list(pb.Get(t))
