"""`anatomorph bench`: how fast each stage runs, against the targets set in the issues.

A small registry (`BENCHMARKS`) maps a target name to a function that returns rows and details.
Every timing is warm (each benchmark runs its work once first, untimed: Warp kernels compiled and
loaded, the generic model cached) and is the median over `repeats` runs, in milliseconds
(wall clock, `time.perf_counter`). A row is::

    {"name", "unit" ("ms", "ms/frame" or "x"), "median", "target", "op" ("<=" or ">="),
     "ratio" (median / target), "pass", "paper" (the paper's reported time, text), "paper_ms"}

`target`, `op`, `ratio`, `pass` and `paper*` are None where there is none. Benchmarks of stages
that are not written yet (their module does not exist) say "not built yet" and give no number;
a benchmark that raises is reported as an error in the table and the JSON, and the command then
exits 1 (after running the other targets). Missing a target is not an error: timings depend on
the machine, which the report describes.

Contract for the benchmarks of other modules (`sim.app.bench_frame.bench_frame`,
`sim.app.bench_usd.bench_usd`): `fn(model, params, n_frames) -> dict` with a `FittedModel`,
`params=None` meaning the default parameters, and timings as keys ending in `_ms_per_frame`
(or `_ms`, `_s`) plus optional `targets_ms_per_frame` / `targets_ms` dicts keyed by the stem,
the shape `sim.app.bench_drive.bench_drive` returns. It is called once to warm up, then `repeats`
times; each timing's median is reported.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import importlib
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from fitting.fit import FitParams, fit_body
from scenes.atomic import write_text_atomic
from scenes.body import builtin_body
from scenes.errors import InputError
from scenes.json_ready import json_ready
from scenes.versions import package_versions
from sim.app.bench_drive import bench_drive
from sim.app.models import load_fit
from sim.app.warp_init import quiet_warp

FORMAT = "anatomorph-bench"
FORMAT_VERSION = 1

#: Targets: a whole warm fit within 10 s; direct morphing at least 20x faster than iterative.
FIT_TARGET_MS = 10_000.0
MORPH_SPEEDUP_TARGET = 20.0

#: The paper's reported times (§6: Pentium 4 1.8 GHz, 512 MB; 176 bones, 186 muscles).
PAPER_HARDWARE = "Pentium 4 1.8 GHz, 512 MB RAM; 176 bones, 186 muscles"
PAPER_MS = {
    "scale": ("< 1 min", 60_000.0),
    "resample": ("~3 min", 180_000.0),
    "morph": ("~4 min", 240_000.0),
    "fit": ("~8 min", 480_000.0),
}

#: Frames per call of the per-frame benchmarks (frame, usd) and of their warm-up call.
FRAME_BENCH_FRAMES = 120
WARM_FRAMES = 2
#: Frames of the walk clip used to warm the drive benchmark.
DRIVE_WARM_FRAMES = (0, 10)

VERSIONED = ("anatomorph", "warp-lang", "mujoco", "numpy", "usd-core", "musclemimic-models")


@dataclass
class BenchContext:
    """What one `anatomorph bench` run shares between benchmarks.

    Attributes:
        body: built-in body name.
        repeats: timed runs per figure (>= 1).
        drive_frames: optional frame range [a, b) of the walk clip for the drive benchmark.
        fitted: the `FittedModel` of `body` (direct morphing), made once on first use.
    """

    body: str = "john"
    repeats: int = 3
    drive_frames: tuple[int, int | None] | None = None
    fitted: object | None = field(default=None, repr=False)

    def fitted_model(self):
        """The body's FittedModel with default FitParams (fitted once and cached, not timed)."""
        if self.fitted is None:
            self.fitted = load_fit(self.body)
        return self.fitted


@dataclass(frozen=True)
class Benchmark:
    """One registry entry.

    Attributes:
        name: target name on the command line.
        summary: one line for the table header.
        run: `run(ctx, module) -> {"rows": [...], "details": {...}}`; `module` is the imported
            `requires` module (or None when `requires` is None).
        requires: module that must exist; when it does not, the target is "not built yet".
    """

    name: str
    summary: str
    run: Callable[[BenchContext, object], dict]
    requires: str | None = None


def row(
    name: str,
    unit: str,
    median: float,
    target: float | None = None,
    op: str | None = None,
    paper: tuple[str, float] | None = None,
) -> dict:
    """A table row; `ratio` = median / target, `pass` from `op` ("<=" or ">=")."""
    value = float(median)
    value = value if math.isfinite(value) else None
    ratio = passed = None
    if target is not None and value is not None:
        ratio = value / target
        passed = value <= target if op == "<=" else value >= target
    return {
        "name": name,
        "unit": unit,
        "median": value,
        "target": target,
        "op": op if target is not None else None,
        "ratio": ratio,
        "pass": passed,
        "paper": paper[0] if paper else None,
        "paper_ms": paper[1] if paper else None,
    }


_UNITS = (("_ms_per_frame", "ms/frame", 1.0), ("_ms", "ms", 1.0), ("_s", "ms", 1e3))


def rows_from_reports(reports: list[dict]) -> list[dict]:
    """Rows from bench_drive-shaped dicts: the median over `reports` of every timing key.

    Keys ending in `_ms_per_frame`, `_ms` or `_s` (converted to ms) are timings; targets come
    from `targets_ms_per_frame` / `targets_ms` keyed by the stem (a <= target)."""
    first = reports[0]
    targets = {
        "ms/frame": first.get("targets_ms_per_frame") or {},
        "ms": first.get("targets_ms") or {},
    }
    out = []
    for key, value in first.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        for suffix, unit, scale in _UNITS:
            if key.endswith(suffix):
                stem = key[: -len(suffix)]
                median = statistics.median(float(r[key]) for r in reports) * scale
                target = targets[unit].get(stem)
                label = stem.replace("_", " ")
                out.append(row(label, unit, median, target, "<=" if target is not None else None))
                break
    return out


_DRIVE_LABELS = {
    "build": "build articulated body",
    "retarget": "retarget",
    "kinematic": "kinematic drive",
    "tracked": "tracked drive",
}


def _bench_drive(ctx: BenchContext, _module) -> dict:
    """Targets: kinematic <= 0.2 ms/frame, tracked <= 5 ms/frame on the walk clip."""

    bench_drive(ctx.body, frames=DRIVE_WARM_FRAMES, repeats=1)
    report = bench_drive(ctx.body, frames=ctx.drive_frames, repeats=ctx.repeats)
    rows = rows_from_reports([report])
    for r in rows:
        r["name"] = _DRIVE_LABELS.get(r["name"], r["name"])
    a, b = report["frames"]
    note = (
        f"{report['motion']} frames {a}:{b} ({report['n_frames']} frames at "
        f"{report['fps']:.0f} fps), tracked: {report['tracked_substeps']} substeps per frame"
    )
    return {"rows": rows, "details": report, "notes": [note]}


def _bench_fit(ctx: BenchContext, _module) -> dict:
    """Targets: whole warm fit <= 10 s; direct morphing >= 20x faster than the iterative one."""

    body = builtin_body(ctx.body)
    methods = ("direct", "iterative")

    def one(method: str):
        t0 = time.perf_counter()
        model = fit_body(body, FitParams(morph_method=method))
        return time.perf_counter() - t0, model

    for method in methods:  # warm: generic model cached, Warp modules loaded
        _, model = one(method)
        if method == "direct":
            ctx.fitted = model
    whole: dict[str, list[float]] = {m: [] for m in methods}
    stages: dict[str, list[dict[str, float]]] = {m: [] for m in methods}
    method_only: dict[str, list[float]] = {m: [] for m in methods}
    for _ in range(ctx.repeats):
        for method in methods:
            seconds, model = one(method)
            whole[method].append(seconds)
            stages[method].append(dict(model.metadata["stage_seconds"]))
            method_only[method].append(model.metadata["morph"]["morph_s"])

    def med_ms(samples) -> float:
        return 1e3 * statistics.median(samples)

    rows = []
    for stage in stages["direct"][0]:
        if stage == "load":  # warm: the generic model is cached, this stage is ~0
            continue
        name = {"morph": "morph (direct)", "scale": "scale (+ bones inside skin)"}.get(stage, stage)
        paper = None if stage == "morph" else PAPER_MS.get(stage)
        rows.append(row(name, "ms", med_ms(s[stage] for s in stages["direct"]), paper=paper))
    morph = {m: med_ms(s["morph"] for s in stages[m]) for m in methods}
    rows.append(
        row("morph (iterative, paper's method)", "ms", morph["iterative"], paper=PAPER_MS["morph"])
    )
    rows.append(
        row(
            "whole fit (direct)",
            "ms",
            med_ms(whole["direct"]),
            FIT_TARGET_MS,
            "<=",
            PAPER_MS["fit"],
        )
    )
    rows.append(row("whole fit (iterative)", "ms", med_ms(whole["iterative"])))
    # The morph stage = shared set-up (bone BVH, centre relocation; identical for both methods)
    # + the method itself. The target compares the methods; the stage ratio is shown too.
    only = {m: med_ms(method_only[m]) for m in methods}
    rows.append(row("morph method only (direct)", "ms", only["direct"]))
    rows.append(row("morph method only (iterative)", "ms", only["iterative"]))
    speedup = only["iterative"] / only["direct"] if only["direct"] > 0 else math.inf
    rows.append(
        row("morph speed-up iterative/direct, methods", "x", speedup, MORPH_SPEEDUP_TARGET, ">=")
    )
    stage_speedup = morph["iterative"] / morph["direct"] if morph["direct"] > 0 else math.inf
    rows.append(row("morph speed-up, whole stage incl. shared set-up", "x", stage_speedup))
    fitted = ctx.fitted
    details = {
        "body": ctx.body,
        "repeats": ctx.repeats,
        "muscles": len(fitted.muscle_names),
        "bones": len(fitted.bone_names),
        "slices_per_muscle": int(fitted.slice_centres.shape[1]),
        "whole_fit_s": whole,
        "stage_seconds": stages,
        "paper_hardware": PAPER_HARDWARE,
    }
    note = f"paper: {PAPER_HARDWARE}; here {details['muscles']} muscles, {details['bones']} bones"
    return {"rows": rows, "details": details, "notes": [note]}


def _per_frame_bench(ctx: BenchContext, module, function: str) -> dict:
    fn = getattr(module, function, None)
    if fn is None:
        raise AttributeError(f"{module.__name__} has no function {function}()")
    model = ctx.fitted_model()
    fn(model, None, WARM_FRAMES)
    reports = [fn(model, None, FRAME_BENCH_FRAMES) for _ in range(ctx.repeats)]
    if not all(isinstance(r, dict) for r in reports):
        raise TypeError(f"{module.__name__}.{function}() must return a dict")
    details = {k: v for k, v in reports[-1].items() if not _is_timing(k)}
    rows = rows_from_reports(reports)
    if "step_over_lbs" in reports[0]:
        ratio = statistics.median(float(r["step_over_lbs"]) for r in reports)
        target = reports[0].get("target_step_over_lbs")
        rows.append(row("step / lbs", "x", ratio, target, "<=" if target else None))
    return {
        "rows": rows,
        "details": details | {"n_frames": FRAME_BENCH_FRAMES},
        "notes": [f"{FRAME_BENCH_FRAMES} frames per run"],
    }


def _is_timing(key: str) -> bool:
    return any(key.endswith(suffix) for suffix, _, _ in _UNITS)


def _bench_skeleton(ctx: BenchContext, module) -> dict:
    """A bare 50k-vertex scan: automatic skeleton + fit <= 30 s, joints and bones inside."""
    return module.bench_rows(ctx.repeats, row)


BENCHMARKS: dict[str, Benchmark] = {
    b.name: b
    for b in (
        Benchmark("drive", "articulated body driven by the CMU walk (MuJoCo)", _bench_drive),
        Benchmark("fit", "generic model fitted into the body (paper §4)", _bench_fit),
        Benchmark(
            "frame",
            "per-frame muscle and skin deformation (Warp)",
            functools.partial(_per_frame_bench, function="bench_frame"),
            requires="sim.app.bench_frame",
        ),
        Benchmark(
            "usd",
            "USD export of the animation",
            functools.partial(_per_frame_bench, function="bench_usd"),
            requires="sim.app.bench_usd",
        ),
        Benchmark(
            "skeleton",
            "a bare 50k-vertex scan: skeleton, digits and weights found, then fitted",
            _bench_skeleton,
            requires="sim.app.bench_skeleton",
        ),
    )
}


def import_if_built(module: str):
    """The module, or None when it (or a package above it) does not exist yet.

    Any other ImportError, e.g. the module exists and one of its own imports fails, is raised."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        parts = module.split(".")
        if exc.name in {".".join(parts[: i + 1]) for i in range(len(parts))}:
            return None
        raise


def run_benchmark(bench: Benchmark, ctx: BenchContext) -> dict:
    """One target's result: status "ok", "error" or "not built yet", rows, details, wall_s."""
    t0 = time.perf_counter()
    result: dict = {"status": "ok", "summary": bench.summary, "rows": [], "details": {}}
    try:
        module = None
        if bench.requires is not None:
            module = import_if_built(bench.requires)
            if module is None:
                result["status"] = "not built yet"
                result["error"] = f"module {bench.requires} does not exist"
                return result
        out = bench.run(ctx, module)
        result["rows"], result["details"] = out["rows"], json_ready(out.get("details", {}))
        result["notes"] = list(out.get("notes", []))
    except Exception as exc:  # reported in the table; the other targets still run
        result["status"] = "error"
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        result["wall_s"] = time.perf_counter() - t0
    return result


def machine_info() -> dict:
    """CPU model (/proc/cpuinfo), core counts, OS, Python and library versions."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Model", "Hardware") and value.strip():
                cpu = value.strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    versions = package_versions(VERSIONED)
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "cores_usable": usable,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "warp_device": "cpu",
        "versions": versions,
    }


def collect(
    targets: list[str],
    body: str = "john",
    repeats: int = 3,
    drive_frames: tuple[int, int | None] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Run the named benchmarks; returns the JSON-ready report (see the module docstring).

    InputError for an unknown target or body, or repeats < 1 (nothing is run then)."""

    unknown = [t for t in targets if t not in BENCHMARKS]
    if unknown:
        raise InputError(f"unknown benchmark target {unknown[0]!r}; known: {', '.join(BENCHMARKS)}")
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise InputError(f"--repeats: expected an integer >= 1, got {repeats!r}")
    builtin_body(body)  # InputError naming the known bodies
    ctx = BenchContext(body=body, repeats=repeats, drive_frames=drive_frames)
    results = {}
    for name in targets:
        if progress:
            progress(name)
        results[name] = run_benchmark(BENCHMARKS[name], ctx)
    return {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "body": body,
        "repeats": repeats,
        "results": results,
    }


def _fmt(value: float | None, unit: str) -> str:
    if value is None:
        return "n/a"
    if unit == "x":
        return f"{value:.1f}x"
    if unit == "ms" and abs(value) >= 1000:
        return f"{value / 1e3:.3g} s"
    return f"{value:.3g} {unit}"


def format_report(report: dict) -> str:
    """The readable table: machine, then one block per target."""
    m = report["machine"]
    v = m["versions"]
    lines = [
        f"machine: {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable), {m['platform']}",
        f"         python {m['python']}, warp {v.get('warp-lang')}, mujoco {v.get('mujoco')}, "
        f"numpy {v.get('numpy')}, usd-core {v.get('usd-core')}",
        f"body {report['body']}, median of {report['repeats']} warm run(s)",
    ]
    head = ("name", "median", "target", "ratio", "result", "paper")
    for name, res in report["results"].items():
        lines += ["", f"{name}: {res['summary']}  ({res['wall_s']:.1f} s)"]
        if res["status"] != "ok":
            lines.append(f"  {res['status']}: {res.get('error', '')}".rstrip(": "))
            continue
        cells = [
            (
                r["name"],
                _fmt(r["median"], r["unit"]),
                f"{r['op']} {_fmt(r['target'], r['unit'])}" if r["target"] is not None else "-",
                f"{r['ratio']:.2f}" if r["ratio"] is not None else "-",
                {True: "pass", False: "FAIL", None: "-"}[r["pass"]],
                r["paper"] or "",
            )
            for r in res["rows"]
        ]
        widths = [max(len(c) for c in col) for col in zip(head, *cells, strict=True)]
        for line in [head, *cells]:
            text = "  ".join(
                c.rjust(w) if i in (1, 2, 3) else c.ljust(w)
                for i, (c, w) in enumerate(zip(line, widths, strict=True))
            )
            lines.append("  " + text.rstrip())
        lines += [f"  {note}" for note in res.get("notes", [])]
    return "\n".join(lines)


def write_json(path: Path, report: dict) -> None:
    """Write `report` to `path` atomically (temporary file in the same folder, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(json_ready(report), indent=1, allow_nan=False) + "\n"
    write_text_atomic(path, text)


def run(args: argparse.Namespace) -> int:
    """`anatomorph bench [drive|fit|frame|usd|all] [--json OUT] [--repeats N] [--body NAME]`.

    Uses args.target, args.json, args.repeats, args.body and, when present, args.frames (a, b)
    for the drive clip. Returns 0, or 1 when a benchmark raised."""

    quiet_warp()
    target = getattr(args, "target", None) or "all"
    targets = list(BENCHMARKS) if target == "all" else [target]
    out = Path(args.json) if getattr(args, "json", None) else None
    if out is not None and out.is_dir():
        raise InputError(f"--json {out}: is a folder, expected a file name")
    tty = sys.stderr.isatty()

    def progress(name: str) -> None:
        if tty:
            print(f"bench: running {name} ...", file=sys.stderr, flush=True)

    report = collect(
        targets,
        body=getattr(args, "body", None) or "john",
        repeats=getattr(args, "repeats", 3),
        drive_frames=getattr(args, "frames", None),
        progress=progress,
    )
    print(format_report(report))
    if out is not None:
        write_json(out, report)
        print(f"\nwrote {out}")
    return 1 if any(r["status"] == "error" for r in report["results"].values()) else 0
