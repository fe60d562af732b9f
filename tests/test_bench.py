"""`anatomorph bench`: the report's structure, the registry, errors. No timing assertions: the
numbers must be positive and finite and agree with each other (ratio = median / target)."""

import argparse
import dataclasses
import json
import math

import pytest

from scenes.errors import InputError
from sim.app.commands.bench import (
    BENCHMARKS,
    collect,
    format_report,
    import_if_built,
    rows_from_reports,
    run,
    run_benchmark,
)
from sim.app.commands.bench import BenchContext as Ctx

ROW_KEYS = {"name", "unit", "median", "target", "op", "ratio", "pass", "paper", "paper_ms"}


def _args(**kw):
    base = {"target": "drive", "json": None, "repeats": 1, "body": "john"}
    return argparse.Namespace(**(base | kw))


def _check_rows(rows):
    for r in rows:
        assert set(r) == ROW_KEYS, r
        assert math.isfinite(r["median"]) and r["median"] > 0, r
        if r["target"] is None:
            assert r["op"] is r["ratio"] is r["pass"] is None, r
        else:
            assert r["ratio"] == pytest.approx(r["median"] / r["target"], rel=1e-12)
            ok = r["median"] <= r["target"] if r["op"] == "<=" else r["median"] >= r["target"]
            assert r["pass"] is ok, r


def test_bench_drive_writes_the_json_report(tmp_path, capsys):
    out = tmp_path / "reports" / "bench.json"  # the folder is created
    assert run(_args(json=str(out), frames=(0, 30))) == 0
    report = json.loads(out.read_text())
    assert sorted(p.name for p in out.parent.iterdir()) == ["bench.json"]  # no temp file left
    assert (report["format"], report["version"], report["body"]) == ("anatomorph-bench", 1, "john")
    m = report["machine"]
    assert m["cpu"] and m["cores"] >= 1 and 1 <= m["cores_usable"] <= m["cores"]
    assert all(m["versions"][d] for d in ("warp-lang", "mujoco", "numpy"))
    assert list(report["results"]) == ["drive"]
    drive = report["results"]["drive"]
    assert drive["status"] == "ok" and drive["wall_s"] > 0
    rows = {r["name"]: r for r in drive["rows"]}
    assert set(rows) == {"build articulated body", "retarget", "kinematic drive", "tracked drive"}
    _check_rows(drive["rows"])
    assert rows["build articulated body"]["unit"] == "ms"
    assert (rows["kinematic drive"]["target"], rows["kinematic drive"]["op"]) == (0.2, "<=")
    assert (rows["tracked drive"]["target"], rows["tracked drive"]["unit"]) == (5.0, "ms/frame")
    assert drive["details"]["n_frames"] == 30 and drive["details"]["frames"] == [1, 31]
    # The table printed what the JSON holds.
    text = capsys.readouterr().out
    assert "kinematic drive" in text and "<= 0.2 ms/frame" in text and str(out) in text
    verdict = "pass" if rows["tracked drive"]["pass"] else "FAIL"
    assert any("tracked drive" in line and verdict in line for line in text.splitlines())


def test_bench_fit_reports_stages_and_morph_speedup():
    report = collect(["fit"], repeats=1)
    fit = report["results"]["fit"]
    assert fit["status"] == "ok", fit.get("error")
    _check_rows(fit["rows"])
    rows = {r["name"]: r for r in fit["rows"]}
    whole = rows["whole fit (direct)"]
    assert (whole["target"], whole["op"], whole["paper"]) == (10_000.0, "<=", "~8 min")
    speedup = rows["morph speed-up iterative/direct, methods"]
    assert (speedup["unit"], speedup["target"], speedup["op"]) == ("x", 20.0, ">=")
    only = rows["morph method only (direct)"]["median"], rows["morph method only (iterative)"]
    assert speedup["median"] == pytest.approx(only[1]["median"] / only[0], rel=1e-12)
    stage = rows["morph speed-up, whole stage incl. shared set-up"]
    morph = rows["morph (direct)"]["median"], rows["morph (iterative, paper's method)"]["median"]
    assert stage["median"] == pytest.approx(morph[1] / morph[0], rel=1e-12)
    assert rows["scale (+ bones inside skin)"]["paper_ms"] == 60_000.0
    assert rows["resample"]["paper"] == "~3 min"
    details = fit["details"]
    assert details["muscles"] == 416 and len(details["stage_seconds"]["iterative"]) == 1
    # Stage times are parts of the whole fit.
    stages = details["stage_seconds"]["direct"][0]
    assert sum(stages.values()) <= details["whole_fit_s"]["direct"][0]
    assert "~4 min" in format_report(report)


def test_missing_module_is_not_built_yet():
    bench = dataclasses.replace(BENCHMARKS["frame"], requires="sim.app.bench_not_written_yet")
    result = run_benchmark(bench, Ctx(repeats=1))
    assert result["status"] == "not built yet" and result["rows"] == []
    report = {"machine": _machine(), "body": "john", "repeats": 1, "results": {"frame": result}}
    assert "not built yet: module sim.app.bench_not_written_yet does not exist" in format_report(
        report
    )
    assert import_if_built("no_such_package_anatomorph.sub") is None


def test_import_error_inside_an_existing_module_is_an_error(tmp_path, monkeypatch):
    (tmp_path / "bench_broken_anatomorph.py").write_text("import dependency_absent_anatomorph\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModuleNotFoundError, match="dependency_absent_anatomorph"):
        import_if_built("bench_broken_anatomorph")
    bench = dataclasses.replace(BENCHMARKS["usd"], requires="bench_broken_anatomorph")
    result = run_benchmark(bench, Ctx(repeats=1))
    assert result["status"] == "error"
    assert "ModuleNotFoundError" in result["error"] and "dependency_absent" in result["error"]


def test_a_failing_benchmark_is_reported_and_exits_1(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert run(_args(json=str(out), frames=(1000, 1010))) == 1  # the walk has 317 frames
    drive = json.loads(out.read_text())["results"]["drive"]
    assert drive["status"] == "error" and drive["rows"] == []
    assert drive["error"].startswith("InputError:") and "non-empty range" in drive["error"]
    assert "error: InputError:" in capsys.readouterr().out


def test_bad_arguments_raise_input_error_before_running():
    with pytest.raises(InputError, match="unknown built-in body 'nobody'"):
        collect(["drive"], body="nobody")
    with pytest.raises(InputError, match="--repeats: expected an integer >= 1, got 0"):
        collect(["drive"], repeats=0)
    with pytest.raises(InputError, match="unknown benchmark target 'gpu'"):
        collect(["gpu"])


def test_rows_from_reports_take_medians_and_targets():
    reports = [
        {"step_ms_per_frame": t, "setup_s": s, "n_frames": 9, "targets_ms_per_frame": {"step": 2.0}}
        for t, s in ((1.0, 0.5), (3.0, 0.1), (2.5, 0.2))
    ]
    step, setup = rows_from_reports(reports)
    assert (step["name"], step["median"], step["ratio"], step["pass"]) == ("step", 2.5, 1.25, False)
    assert (setup["name"], setup["unit"], setup["median"], setup["target"]) == (
        "setup",
        "ms",
        pytest.approx(200.0),
        None,
    )


def _machine():
    from sim.app.commands.bench import machine_info

    return machine_info()
