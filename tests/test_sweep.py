"""Parameter sweeps (`sim.app.sweep_run`, `sim.app.plots`, `anatomorph sweep`, `sim.app.api`) on the
built-in body john and the CMU walk: a 3 x 2 sweep on 60 frames killed midway and completed by a
re-run, a run that diverges recorded while the sweep goes on, the same runs on a Dask
LocalCluster, the Python API agreeing with the sweep's rows.

Tolerances: metrics of the same run key computed in two places (worker pool, Dask worker, this
process) are compared exactly (the same inputs give the same bits on the CPU); only the
per-frame wall times differ.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from scenes.errors import InputError
from scenes.mocap import WALK
from sim.app.sweep_plan import expand_grid, parse_grid, run_key
from sim.app.sweep_run import read_record, run_sweep
from sim.deformer import SimParams

STIFFNESS = (0.1, 1.0, 10.0)
ITERATIONS = (5, 20)
GRID = {"edge_stiffness": list(STIFFNESS), "iterations": list(ITERATIONS)}
FRAMES = "1:61"
SMALL_FRAMES = "1:11"
#: A stiffness that passes validation but overflows float32 in the spring update (NaN skin).
DIVERGING = 1e38
TIME_KEYS = ("frame_median_ms", "frame_mean_ms")
#: The subprocess sweep must write its first run file within this many seconds.
KILL_TIMEOUT = 120.0


@pytest.fixture(scope="module")
def fit_path(john_fit):
    return john_fit


def _run_files(out):
    return {p.name: p.read_bytes() for p in (out / "runs").glob("[!.]*.json")}


@pytest.fixture(scope="module")
def resumed(fit_path, tmp_path_factory):
    """The 3 x 2 sweep started in a subprocess, killed (SIGKILL to its process group, workers
    included) as soon as its first run file appears, then run again here."""
    out = tmp_path_factory.mktemp("sweep")
    script = textwrap.dedent(
        f"""
        from sim.app.sweep_run import run_sweep
        run_sweep({str(fit_path)!r}, {str(WALK)!r}, {GRID!r}, output={str(out)!r},
                  frames={FRAMES!r}, workers=2)
        """
    )
    log = open(out.parent / "killed_sweep.log", "w")
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )
    try:
        deadline = time.monotonic() + KILL_TIMEOUT
        while not _run_files(out):
            assert proc.poll() is None, (out.parent / "killed_sweep.log").read_text()
            assert time.monotonic() < deadline, "no run finished in time"
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        log.close()
    before = _run_files(out)
    assert not (out / "results.csv").exists()  # the sweep did not get to its tables
    result = run_sweep(fit_path, WALK, GRID, output=out, frames=FRAMES, workers=2)
    return before, result


def test_kill_and_rerun_completes_only_the_missing_runs(resumed):
    before, result = resumed
    keys = [spec.key for spec in result.plan.runs]
    assert len(keys) == 2 + 6 and len(set(keys)) == 8
    done_before = {name.removesuffix(".json") for name in before}
    assert 1 <= len(done_before) < 8
    assert set(result.skipped) == done_before
    assert sorted(result.computed) == sorted(set(keys) - done_before)
    after = _run_files(result.plan.output)
    assert set(after) == {f"{k}.json" for k in keys}
    for name, data in before.items():  # finished runs were not redone
        assert after[name] == data
    assert result.lost == [] and result.failed == []


def test_sweep_writes_tables_and_plots(resumed):
    from PIL import Image

    _, result = resumed
    out = result.plan.output
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["method"] for r in rows] == ["lbs", "dqs"] + ["anatomorph"] * 6
    assert {r["status"] for r in rows} == {"ok"}
    assert [(float(r["edge_stiffness"]), int(r["iterations"])) for r in rows[2:]] == [
        (k, i) for k in STIFFNESS for i in ITERATIONS
    ]
    assert rows[0]["edge_stiffness"] == "" and rows[0]["anchor_residual_rms"] == "nan"
    doc = json.loads((out / "results.json").read_text())
    assert doc["frames"] == FRAMES and doc["mode"] == "kinematic"
    assert doc["varied"] == {"edge_stiffness": list(STIFFNESS), "iterations": list(ITERATIONS)}
    assert [r["key"] for r in doc["runs"]] == [r["key"] for r in rows]
    for run in doc["runs"]:
        assert math.isfinite(run["metrics"]["strain_rms"])
        assert math.isfinite(run["metrics"]["jitter_ratio"])
        assert (run["metrics"]["anchor_residual_rms"] is None) == (run["method"] != "anatomorph")
        assert run["params"] is None or run["params"]["anchor_stiffness"] == 1.0
    # Every numeric metric but the bones' own jitter, against both parameters (the worst
    # places are names, in the tables only).
    places = {m for r in doc["runs"] for m, v in r["metrics"].items() if isinstance(v, str)}
    assert {"muscle_outside_worst_group", "bone_outside_worst"} <= places
    metrics = [m for m in doc["metrics"] if m != "jitter_bones" and m not in places]
    expected = {out / "plots" / f"{m}-vs-{p}.png" for m in metrics for p in GRID}
    assert set(result.plots) == expected and len(expected) == 2 * len(metrics)
    for path in expected:
        with Image.open(path) as img:
            assert img.format == "PNG" and img.size[0] > 600 and img.size[1] > 400


def test_strain_falls_with_edge_stiffness(resumed):
    """Stiffer edge springs pull the skin's edges toward their rest lengths: the RMS and 99th
    percentile strain fall with edge_stiffness at both iteration counts (by > 2 % per step),
    and more iterations relax further at the stiff end."""
    _, result = resumed
    with open(result.plan.output / "results.csv", newline="") as fh:
        ours = [r for r in csv.DictReader(fh) if r["method"] == "anatomorph"]
    strain = {
        (float(r["edge_stiffness"]), int(r["iterations"])): (
            float(r["strain_rms"]),
            float(r["strain_p99"]),
        )
        for r in ours
    }
    for it in ITERATIONS:
        for col in (0, 1):
            column = [strain[k, it][col] for k in STIFFNESS]
            assert all(b < 0.98 * a for a, b in itertools.pairwise(column)), column
    assert strain[10.0, 20][0] < 0.9 * strain[10.0, 5][0]


def _namespace(**kw):
    base = dict(
        body=None,
        fit=None,
        motion=str(WALK),
        set=None,
        output=None,
        workers=2,
        frames=FRAMES,
        mode="kinematic",
        usd=False,
        cluster=None,
    )
    base.update(kw)
    return argparse.Namespace(**base)


def test_cli_command_on_a_finished_sweep(resumed, fit_path, capsys):
    from sim.app.commands import sweep as command

    _, result = resumed
    sets = ["edge_stiffness=0.1,1,10", "iterations=5,20"]
    args = _namespace(fit=str(fit_path), set=sets, output=str(result.plan.output))
    assert command.run(args) == 0
    text = capsys.readouterr().out
    assert "0 computed, 8 already done, 0 failed" in text
    lines = text.splitlines()
    assert any(line.startswith("LBS ") for line in lines)
    assert any(line.startswith("DQS ") for line in lines)
    assert any(line.startswith("edge_stiffness=10, iterations=20") for line in lines)
    # --body john finds its fit in the cache (fit_path is a copy of it): the same fit file
    # hash, so the same keys and nothing to compute.
    assert command.run(_namespace(body="john", set=sets, output=str(result.plan.output))) == 0
    assert "0 computed, 8 already done, 0 failed" in capsys.readouterr().out
    with pytest.raises(InputError, match="exactly one"):
        command.run(_namespace(output=str(result.plan.output)))
    with pytest.raises(InputError, match="iterations"):
        command.run(_namespace(fit=str(fit_path), set=["iterations=5,-1"], output="unused"))


@pytest.fixture(scope="module")
def with_failure(fit_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("failing")
    grid = {"edge_stiffness": [1.0, DIVERGING], "iterations": [5]}
    result = run_sweep(fit_path, WALK, grid, output=out, frames=SMALL_FRAMES, workers=2, usd=True)
    return grid, result


def test_failing_run_is_recorded_and_the_sweep_goes_on(with_failure, fit_path):
    from pxr import Usd

    grid, result = with_failure
    status = {r["label"]: r["status"] for r in result.rows}
    assert status == {
        "LBS": "ok",
        "DQS": "ok",
        "edge_stiffness=1, iterations=5": "ok",
        "edge_stiffness=1e+38, iterations=5": "failed",
    }
    bad = result.row(edge_stiffness=DIVERGING)
    assert bad["error"].startswith("SimulationDiverged: frame 1: NaN or inf in the skin")
    assert bad["usd"] is None and bad["metrics"] == {}
    on_disk = read_record(result.plan.run_path(bad["key"]), bad["key"])
    assert on_disk["status"] == "failed" and "Traceback" in on_disk["traceback"]
    good = result.row(edge_stiffness=1.0)
    stage = Usd.Stage.Open(good["usd"])
    points = stage.GetPrimAtPath("/Body/Skin").GetAttribute("points")
    assert points.GetTimeSamples() == [float(f) for f in range(1, 11)]
    assert sorted(p.name for p in (result.plan.output / "usd").iterdir()) == [
        os.path.basename(good["usd"])
    ]
    # A failed run is finished: the same sweep again computes nothing.
    again = run_sweep(
        fit_path, WALK, grid, output=result.plan.output, frames=SMALL_FRAMES, usd=True
    )
    assert again.computed == [] and len(again.skipped) == 4
    with open(result.plan.output / "results.csv", newline="") as fh:
        rows = {r["label"]: r for r in csv.DictReader(fh)}
    failed_row = rows["edge_stiffness=1e+38, iterations=5"]
    assert failed_row["error"] == bad["error"] and failed_row["strain_rms"] == "nan"
    assert float(rows["edge_stiffness=1, iterations=5"]["strain_rms"]) > 0


def _same_metrics(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if key not in TIME_KEYS:
            assert a[key] == b[key] or (math.isnan(a[key]) and math.isnan(b[key])), key


def test_cluster_runs_give_the_local_results(with_failure, fit_path, tmp_path):
    from distributed import LocalCluster

    grid, local = with_failure
    with LocalCluster(
        n_workers=2,
        processes=True,
        threads_per_worker=1,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        remote = run_sweep(
            fit_path,
            WALK,
            grid,
            output=tmp_path / "cluster",
            frames=SMALL_FRAMES,
            cluster=cluster.scheduler_address,
        )
    assert sorted(remote.computed) == sorted(s.key for s in local.plan.runs)
    for mine, theirs in zip(local.rows, remote.rows, strict=True):
        assert mine["key"] == theirs["key"] and mine["status"] == theirs["status"]
        assert theirs["pid"] != os.getpid()
        _same_metrics(mine["metrics"], theirs["metrics"])
    assert remote.row(edge_stiffness=DIVERGING)["error"].startswith("SimulationDiverged")


def test_api_run_clip_matches_the_sweep(with_failure, fit_path):
    from sim.app.api import load_fit, prepare_clip

    _, local = with_failure
    model = load_fit(fit_path)
    clip = prepare_clip(model, WALK, frames=SMALL_FRAMES)
    run = clip.run(SimParams(edge_stiffness=1.0, iterations=5))
    assert run.skin_points.shape == (10, len(model.skin_vertices), 3)
    assert run.frame_seconds.shape == (10,) and run.seconds > 0
    _same_metrics(run.metrics, local.row(edge_stiffness=1.0)["metrics"])
    lbs = clip.baseline("lbs", keep_points=False)
    assert lbs.skin_points is None
    _same_metrics(lbs.metrics, local.row(method="lbs")["metrics"])


def test_grid_parsing_and_keys():
    assert parse_grid(["edge_stiffness=0.1, 1,10", "iterations=5,20"]) == {
        "edge_stiffness": ["0.1", "1", "10"],
        "iterations": ["5", "20"],
    }
    varied, params = expand_grid(SimParams(), parse_grid(["edge_stiffness=0.1,1,10,1.0"]))
    assert varied == {"edge_stiffness": [0.1, 1.0, 10.0]}  # 1 and 1.0 are one value
    varied, params = expand_grid(SimParams(), GRID)
    assert [(p.edge_stiffness, p.iterations) for p in params] == [
        (k, i) for k in STIFFNESS for i in ITERATIONS
    ]
    assert expand_grid(SimParams(), {"iterations": [5]}) == expand_grid(
        SimParams(), {"iterations": ["5"]}
    )
    varied, _ = expand_grid(SimParams(), {"edge_stiffness": np.logspace(-1, 1, 3)})
    assert varied == {"edge_stiffness": [0.1, 1.0, 10.0]}
    assert all(type(v) is float for v in varied["edge_stiffness"])
    for items, words in (
        (["stiffness=1"], "unknown parameter"),
        (["iterations=-1"], "iterations"),
        (["iterations=2.5"], "expected int"),
        (["edge_stiffness=nan"], "edge_stiffness"),
    ):
        with pytest.raises(InputError, match=words):
            expand_grid(SimParams(), parse_grid(items))
    with pytest.raises(InputError, match="at least one value"):
        parse_grid(["edge_stiffness=,"])
    with pytest.raises(InputError, match="given twice"):
        parse_grid(["iterations=5", "iterations=20"])
    args = ("anatomorph", {"a": 1.0}, "f" * 64, "m" * 64, (1, 61), "kinematic", "0.1.0")
    key = run_key(*args)
    assert len(key) == 16 and run_key(*args) == key
    for i, other in enumerate(("lbs", {"a": 2.0}, "g" * 64, "n" * 64, (1, 60), "tracked", "0.2.0")):
        changed = list(args)
        changed[i] = other
        assert run_key(*changed) != key, i
    assert np.unique([run_key(*args[:4], (1, k), *args[5:]) for k in range(2, 50)]).size == 48
