"""Parameter sweeps: the Cartesian product of `SimParams` values on one fitted model and one clip,
run in worker processes (or on a Dask cluster), with the LBS/DQS baselines beside every table.

This module runs them (the executors, the run records, `run_sweep`); `sim.app.sweep_plan` makes
the plan and the keys, `sim.app.sweep_tables` the tables. One sweep,
`run_sweep(fit, motion, grid, output=OUT)`:

1. **Plan.** `grid` maps SimParams names to lists of values (`parse_grid` reads the CLI's
   `--set name=v1,v2`; each value is converted and validated by `sim.app.settings`, so a
   bad value stops the sweep before any work). Every run, and the two baselines, get a key: the
   first 16 hex digits of the SHA-256 of (method, the run's full SimParams, the fit file's
   SHA-256, the motion file's SHA-256, frames A:B, drive mode, anatomorph version).
2. **Skip what is done.** A run is done when OUT/runs/KEY.json holds its finished record
   (status ok or failed; written atomically by this process as soon as the run's result
   arrives). Killing a sweep and running the same command again therefore computes only the
   missing runs. A run that raised is recorded as failed with its error and is not retried;
   a run lost to a dying worker process is reported but not recorded, so a re-run retries it.
3. **Drive once.** The clip is retargeted and driven (kinematic or tracked) once in this
   process; the segment motions (F, J, 3, 3) / (F, J, 3) and the fit file's path go to every
   worker in a `RunContext`. Each worker loads the FittedModel (with its skin anchors) once
   (the pool's initializer), not per run (a model without stored anchors gets them computed
   once here and sent along).
4. **Runs.** Ours: a fresh `sim.deformer.Deformer` with the run's SimParams steps every frame
   (per-frame wall time measured around `Deformer.step`; a NaN or inf skin raises
   `SimulationDiverged` and fails the run); optional USD per run in OUT/usd/. Baselines: the
   same segment motions skinned with the `cmu_mb` weights by usd-core (`sim.baselines`,
   linear and dual quaternion). All runs are scored by `sim.metrics.run_metrics`.
5. **Tables and plots.** OUT/results.csv and OUT/results.json (one row per run and per
   baseline: key, method, status, error, parameters, metrics, seconds) and OUT/plots/*.png
   (`sim.app.plots`).

Workers: `concurrent.futures.ProcessPoolExecutor` with the "spawn" start method (this process
has Warp and MuJoCo loaded; forking a process with their threads is unsafe); `workers=1` runs in
this process. Workers end with the sweep: an exception or SIGTERM in this process terminates
them, and each worker watches its parent and exits within `PARENT_POLL_S` once the sweep
process is gone (SIGKILL, a crash), so no orphan keeps computing.

`cluster=ADDRESS` hands the same runs to an existing Dask distributed scheduler
(`distributed.Client(ADDRESS)`, `client.map`, `as_completed`). Dask rather than Ray: it is pure
pip (already a dependency, no separate runtime or object store to install and run), its
futures have ProcessPoolExecutor semantics (the local and the cluster path share one loop), and
`distributed.LocalCluster` gives CI a real scheduler with worker processes on the loopback
interface. The context is scattered to the workers once (the fit file travels as bytes, so the
workers need not see this machine's files; they need anatomorph installed), each worker process
keeps its loaded model between runs, and the results come back to this process, which writes
the records. Use workers with one thread each (runs inside one worker process are serialised).
With `usd=True` the workers write the stages to OUT/usd/, which they must be able to reach.

Tables hold NaN where a metric is undefined (e.g. no anchor residual for LBS): "nan" in the
CSV, null in the JSON.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import math
import multiprocessing
import os
import socket
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from fitting.anchoring import Anchors
from fitting.fitted_model import load_fitted_model
from scenes.atomic import write_text_atomic
from scenes.errors import InputError
from scenes.json_ready import json_ready
from sim.app.api import (
    clip_layer_metrics,
    clip_metrics,
    deform_clip,
    model_anchors,
    skin_clip,
)
from sim.app.dask_jobs import CONNECT_TIMEOUT_S, cluster_results
from sim.app.driven import DrivenClip, drive_clip
from sim.app.plots import plot_sweep
from sim.app.sweep_plan import (
    FORMAT_NAME,
    FORMAT_VERSION,
    KEY_LENGTH,
    METHOD_OURS,
    STATUS_FAILED,
    STATUS_OK,
    RunSpec,
    SweepPlan,
    plan_sweep,
)
from sim.app.sweep_tables import write_tables
from sim.app.warp_init import quiet_warp
from sim.deformer import SimParams
from sim.layer_metrics import layer_rows

# --- one run ------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class RunContext:
    """What a worker needs for every run of a sweep (picklable plain data).

    Attributes:
        token: identifies the context (fit, motion, frames, mode).
        fit_path: the .fit.npz on this machine; fit_bytes: its content (cluster workers).
        anchors: `Anchors.to_arrays()`, or None when the fit file carries its anchors.
        clip: the `DrivenClip`.
        usd_metadata: JSON-ready dict stored in each run's USD stage.
    """

    token: str
    fit_path: str
    anchors: dict | None
    clip: DrivenClip
    usd_metadata: dict
    fit_bytes: bytes | None = None
    device: str = "cpu"


@dataclass(eq=False)
class LoadedContext:
    """A `RunContext` with its model and anchors loaded (one per worker process)."""

    context: RunContext
    model: object
    anchors: object


def load_context(context: RunContext) -> LoadedContext:
    """Load the FittedModel (from fit_bytes when given, else fit_path) and the anchors."""

    quiet_warp()
    if context.fit_bytes is not None:
        with tempfile.TemporaryDirectory(prefix="anatomorph-fit-") as tmp:
            path = Path(tmp) / "model.fit.npz"
            path.write_bytes(context.fit_bytes)
            model = load_fitted_model(path)
    else:
        model = load_fitted_model(context.fit_path)
    if context.anchors is None:
        return LoadedContext(context, model, model_anchors(model))
    return LoadedContext(context, model, Anchors.from_arrays(context.anchors))


def execute_run(spec: RunSpec, loaded: LoadedContext) -> dict:
    """Run one `RunSpec` and return its outcome: {key, status, error, traceback, metrics,
    seconds, usd, host, pid}. An exception of the run (not KeyboardInterrupt) is caught and
    returned as status "failed" with "Type: message"."""

    ctx = loaded.context
    start = time.perf_counter()
    out = {"key": spec.key, "host": socket.gethostname(), "pid": os.getpid(), "usd": None}
    try:
        if spec.method == METHOD_OURS:
            params = SimParams(**spec.params).validate()
            rows = layer_rows(ctx.clip.n_frames)
            points, anchored, secs, muscles = deform_clip(
                loaded.model,
                loaded.anchors,
                ctx.clip,
                params,
                usd=spec.usd,
                usd_metadata={**ctx.usd_metadata, "sim_params": spec.params, "run": spec.key},
                device=ctx.device,
                muscle_rows=rows,
            )
            out["usd"] = spec.usd
        else:
            points, secs = skin_clip(loaded.model, ctx.clip, spec.method)
            anchored = muscles = None
        metrics = clip_metrics(loaded.model, ctx.clip, points, anchored, secs, ctx.device)
        metrics.update(clip_layer_metrics(loaded.model, ctx.clip, points, muscles, ctx.device))
        out.update(status=STATUS_OK, error=None, traceback=None, metrics=metrics)
    except Exception as exc:
        out.update(
            status=STATUS_FAILED,
            error=f"{type(exc).__name__}: {exc}",
            traceback=traceback.format_exc(limit=-4),
            metrics={},
            usd=None,
        )
    out["seconds"] = time.perf_counter() - start
    return out


# Per worker process: the loaded context (set by the pool initializer or the first cluster task).
_PROCESS: dict[str, LoadedContext] = {}
_PROCESS_LOCK = threading.Lock()


#: Seconds between a worker's checks that the sweep process that started it still runs.
PARENT_POLL_S = 0.5


def _exit_with_parent(parent_pid: int) -> None:
    """End this worker process soon after the sweep process `parent_pid` ends, however it
    ended (SIGKILL included): a daemon thread polls the parent pid, which changes when this
    process is re-parented."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="parent watchdog", daemon=True).start()


def _init_worker(context: RunContext, parent_pid: int | None = None) -> None:
    if parent_pid is not None:
        _exit_with_parent(parent_pid)
    _PROCESS.clear()
    _PROCESS[context.token] = load_context(context)


def _pool_task(spec: RunSpec) -> dict:
    (loaded,) = _PROCESS.values()
    return execute_run(spec, loaded)


def _cluster_task(spec: RunSpec, context: RunContext) -> dict:
    with _PROCESS_LOCK:
        loaded = _PROCESS.get(context.token)
        if loaded is None:
            _PROCESS.clear()
            loaded = _PROCESS[context.token] = load_context(context)
        return execute_run(spec, loaded)


# --- records ------------------------------------------------------------------------------------


def make_record(plan: SweepPlan, spec: RunSpec, outcome: Mapping) -> dict:
    """The finished record of one run (what OUT/runs/KEY.json holds)."""
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "key": spec.key,
        "method": spec.method,
        "label": spec.label,
        "varied": dict(spec.varied),
        "params": spec.params,
        "status": outcome["status"],
        "error": outcome.get("error"),
        "metrics": dict(outcome.get("metrics") or {}),
        "seconds": float(outcome.get("seconds", math.nan)),
        "usd": outcome.get("usd"),
        "fit_sha256": plan.fit_sha256,
        "motion_sha256": plan.motion_sha256,
        "frames": plan.frames_text,
        "mode": plan.mode,
        "anatomorph": plan.version,
        "host": outcome.get("host"),
        "pid": outcome.get("pid"),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "traceback": outcome.get("traceback"),
    }


def write_record(path: Path, record: Mapping) -> None:
    write_text_atomic(path, json.dumps(json_ready(record), indent=1) + "\n")


def read_record(path: Path, key: str) -> dict | None:
    """A finished record from OUT/runs/KEY.json, or None (missing, unreadable, another key or
    format). Nulls in the metrics come back as NaN; names (a worst place) stay text."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not (
        isinstance(record, dict)
        and record.get("format") == FORMAT_NAME
        and record.get("format_version") == FORMAT_VERSION
        and record.get("key") == key
        and record.get("status") in (STATUS_OK, STATUS_FAILED)
    ):
        return None
    record["metrics"] = {
        k: v if isinstance(v, str) else math.nan if v is None else float(v)
        for k, v in (record.get("metrics") or {}).items()
    }
    return record


def _is_done(plan: SweepPlan, spec: RunSpec) -> dict | None:
    record = read_record(plan.run_path(spec.key), spec.key)
    if record is None:
        return None
    if spec.usd and record["status"] == STATUS_OK:
        if not (record.get("usd") and Path(record["usd"]).is_file()):
            return None  # asked for a stage this finished run did not write
    return record


# --- the sweep ----------------------------------------------------------------------------------


@dataclass
class SweepResult:
    """What `run_sweep` did.

    Attributes:
        plan: the `SweepPlan`.  rows: one record per run (baselines first), as in results.json.
        computed: keys computed now (finished or failed).  skipped: keys already done.
        lost: keys whose worker process died (not recorded; a re-run retries them).
        results_csv, results_json: the tables.  plots: the PNGs.  seconds: wall time.
    """

    plan: SweepPlan
    rows: list[dict]
    computed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)
    results_csv: Path | None = None
    results_json: Path | None = None
    plots: list[Path] = field(default_factory=list)
    seconds: float = 0.0

    def row(self, **varied) -> dict:
        """The row of our run with these varied values (or method="lbs"/"dqs")."""
        method = varied.pop("method", METHOD_OURS)
        for row in self.rows:
            if row["method"] == method and all(
                row["varied"].get(k) == v for k, v in varied.items()
            ):
                return row
        raise KeyError(f"no run with method={method} {varied}")

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.rows if r["status"] != STATUS_OK]


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def run_sweep(
    fit: str | os.PathLike,
    motion: str | os.PathLike,
    grid: Mapping[str, Sequence] | None = None,
    *,
    output: str | os.PathLike,
    base_params=None,
    frames: str | tuple[int, int] | None = None,
    mode: str = "kinematic",
    workers: int | None = None,
    usd: bool = False,
    cluster: str | None = None,
    cache_dir: str | os.PathLike | None = None,
    plots: bool = True,
    progress: Callable[[int, int], None] | None = None,
    on_record: Callable[[dict], None] | None = None,
) -> SweepResult:
    """Run a parameter sweep (module docstring) and write OUT/results.csv, OUT/results.json,
    OUT/runs/KEY.json and OUT/plots/*.png.

    Args:
        fit: a .fit.npz file or a built-in body name (fitted once, cached in `cache_dir`).
        motion: the BVH clip.
        grid: {SimParams name: values} (text as on the CLI, or typed); None: one run with
            `base_params`.
        output: the sweep folder OUT.
        base_params: SimParams for the names not in `grid` (default SimParams()).
        frames: 'A:B' clip frames or (a, b); None: the whole clip (from frame 1 when frame 0
            is the BVH's rest pose).
        mode: "kinematic" or "tracked" drive (done once for all runs).
        workers: worker processes (default min(2, CPUs)); 1 runs in this process.
        usd: also write each run's USD stage to OUT/usd/.
        cluster: address of a Dask distributed scheduler ("tcp://host:8786"); `workers` is
            then ignored.
        cache_dir: where fits of built-in bodies are cached (default `sim.app.cache`).
        plots: write the PNG plots.
        progress: progress(done, total) over the runs to compute.
        on_record: called with each finished record right after its file is written.

    Returns:
        SweepResult. Runs that fail are in its rows with status "failed" and their error;
        bad arguments raise InputError before any run.
    """
    t0 = time.perf_counter()
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise InputError(f"--workers {workers!r}: expected a whole number >= 1")
    if cluster is not None:
        probe_scheduler(cluster)  # before any work, within CLUSTER_TIMEOUT_S
    plan, model, moved = plan_sweep(
        fit,
        motion,
        grid,
        output=output,
        base_params=base_params,
        frames=frames,
        mode=mode,
        usd=usd,
        cache_dir=cache_dir,
    )
    (plan.output / "runs").mkdir(parents=True, exist_ok=True)
    records, pending = _done_and_pending(plan)
    result = SweepResult(plan=plan, rows=[], skipped=list(records))
    if pending:
        context = _make_context(plan, model, moved, for_cluster=cluster is not None)

        def finished(spec: RunSpec, outcome: dict) -> None:
            record = make_record(plan, spec, outcome)
            write_record(plan.run_path(spec.key), record)
            records[spec.key] = read_record(plan.run_path(spec.key), spec.key) or record
            result.computed.append(spec.key)
            if on_record is not None:
                on_record(records[spec.key])
            if progress is not None:
                progress(len(result.computed), len(pending))

        if cluster is not None:
            lost = _run_cluster(cluster, context, pending, finished)
        else:
            lost = _run_local(workers or default_workers(), context, pending, finished)
        for spec, error in lost:
            result.lost.append(spec.key)
            records[spec.key] = make_record(
                plan, spec, {"status": STATUS_FAILED, "error": error, "metrics": {}}
            )
    result.rows = [records[s.key] for s in plan.runs]
    result.results_csv, result.results_json = write_tables(plan, result.rows)
    if plots:
        result.plots = plot_sweep(
            result.rows,
            plan.varied,
            plan.output / "plots",
            caption=(
                f"{plan.model_name} · {plan.motion_path.name} frames {plan.frames_text} · "
                f"{plan.mode}"
            ),
        )
    result.seconds = time.perf_counter() - t0
    return result


def _done_and_pending(plan: SweepPlan) -> tuple[dict[str, dict], list[RunSpec]]:
    """The finished records of `plan`'s runs by key, and the runs still to compute."""
    records: dict[str, dict] = {}
    pending: list[RunSpec] = []
    for spec in plan.runs:
        done = _is_done(plan, spec)
        if done is None:
            pending.append(spec)
        else:
            records[spec.key] = done
    return records, pending


def _make_context(plan: SweepPlan, model, moved, for_cluster: bool) -> RunContext:
    quiet_warp()
    clip = drive_clip(model, moved, plan.mode, first_frame=plan.frames[0])
    carried = getattr(model, "anchors", None) is not None
    anchors = None if carried else model_anchors(model).to_arrays()
    token = hashlib.sha256(
        f"{plan.fit_sha256}:{plan.motion_sha256}:{plan.frames_text}:{plan.mode}".encode()
    ).hexdigest()[:KEY_LENGTH]
    return RunContext(
        token=token,
        fit_path=str(plan.fit_path),
        anchors=anchors,
        clip=clip,
        usd_metadata={
            "anatomorph": plan.version,
            "motion": str(plan.motion_path),
            "frames": plan.frames_text,
            "mode": plan.mode,
            "model": plan.model_name,
            "fit": str(plan.fit_path),
            "sweep": str(plan.output),
        },
        fit_bytes=plan.fit_path.read_bytes() if for_cluster else None,
    )


def _run_local(
    workers: int,
    context: RunContext,
    pending: list[RunSpec],
    finished: Callable[[RunSpec, dict], None],
) -> list[tuple[RunSpec, str]]:
    """Run `pending` in this process (workers == 1) or a spawn ProcessPoolExecutor; returns the
    runs lost to a dying worker process with the error text."""
    if workers == 1:
        loaded = load_context(context)
        for spec in pending:
            finished(spec, execute_run(spec, loaded))
        return []

    lost: list[tuple[RunSpec, str]] = []
    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(pending)),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
        initargs=(context, os.getpid()),
    )
    try:
        futures = {pool.submit(_pool_task, spec): spec for spec in pending}
        for future in as_completed(futures):
            spec = futures[future]
            try:
                outcome = future.result()
            except BrokenProcessPool as exc:
                lost.append((spec, f"worker process died ({exc}); re-run the sweep to retry"))
                continue
            finished(spec, outcome)
    except BaseException:
        # Ctrl-C, SIGTERM (sim.app.commands.runtime.Terminated), an error: the runs in flight
        # are given up (their records were never written, so a re-run does them) and the
        # workers stopped now rather than left computing.
        _stop_workers(pool)
        raise
    pool.shutdown(wait=True)
    return lost


def _stop_workers(pool) -> None:
    """Cancel what has not started and terminate the worker processes of `pool`."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5.0)
        if process.is_alive():
            process.kill()


#: Seconds a `--cluster` address has to answer as a Dask scheduler.
CLUSTER_TIMEOUT_S = CONNECT_TIMEOUT_S


def probe_scheduler(address: str, timeout_s: float = CLUSTER_TIMEOUT_S) -> None:
    """InputError unless a Dask scheduler answers at `address` within `timeout_s` (a
    `distributed.Client` would wait forever on a port that accepts and then says nothing)."""

    from distributed.core import rpc

    async def identity() -> dict:
        remote = rpc(address, timeout=timeout_s)
        try:
            return await remote.identity()
        finally:
            await remote.close_rpc()

    try:
        info = asyncio.run(asyncio.wait_for(identity(), timeout_s))
    except TimeoutError:
        raise InputError(
            f"--cluster {address}: no answer as a Dask scheduler within {timeout_s:g} s"
        ) from None
    except (OSError, ValueError, TypeError) as exc:
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"--cluster {address}: cannot reach a Dask scheduler ({detail})") from None
    except Exception as exc:  # a protocol error from something that is not a scheduler
        raise InputError(
            f"--cluster {address}: does not answer as a Dask scheduler ({type(exc).__name__})"
        ) from None
    kind = info.get("type") if isinstance(info, dict) else None
    if kind != "Scheduler":
        raise InputError(
            f"--cluster {address}: answers as {kind or 'something else'}, not a Dask scheduler"
        )


def _run_cluster(
    address: str,
    context: RunContext,
    pending: list[RunSpec],
    finished: Callable[[RunSpec, dict], None],
) -> list[tuple[RunSpec, str]]:
    """The same runs on a Dask distributed scheduler at `address`; returns the runs lost with
    the reason (not recorded, so a re-run retries them)."""
    lost: list[tuple[RunSpec, str]] = []
    keys = [f"anatomorph-run-{spec.key}" for spec in pending]
    for spec, outcome, error in cluster_results(
        address, _cluster_task, pending, keys, "context", context
    ):
        if error is not None:
            lost.append((spec, f"cluster: {type(error).__name__}: {error}; re-run to retry"))
            continue
        finished(spec, outcome)
    return lost
