"""A sweep's tables: OUT/results.csv and OUT/results.json, one row per run and per baseline
(`write_tables`), and the short text summary the command prints (`summary_table`). NaN where a
metric is undefined (no anchor residual for LBS): "nan" in the CSV, null in the JSON
(`scenes.json_ready`)."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from scenes.atomic import write_text_atomic
from scenes.json_ready import json_ready
from sim.app.sweep_plan import FORMAT_NAME, FORMAT_VERSION, STATUS_OK, SweepPlan


def metric_names(rows: Iterable[Mapping]) -> list[str]:
    """Metric keys over all rows, in first-seen order."""
    names: dict[str, None] = {}
    for row in rows:
        names.update(dict.fromkeys(row.get("metrics") or {}))
    return list(names)


def _csv_value(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else str(value))
    return str(value)


def write_tables(plan: SweepPlan, rows: list[dict]) -> tuple[Path, Path]:
    """OUT/results.csv and OUT/results.json (atomic). CSV columns: key, method, label,
    status, the varied parameters, the other SimParams fields, the metrics, seconds, usd,
    error; baseline rows leave the parameters empty."""

    metrics = metric_names(rows)
    varied = list(plan.varied)
    others = [n for n in plan.base_params if n not in plan.varied]
    header = ["key", "method", "label", "status", *varied, *others, *metrics, "seconds", "usd"]
    header.append("error")
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        params = row.get("params") or {}
        values = [row["key"], row["method"], row["label"], row["status"]]
        values += [params.get(n) for n in varied + others]
        values += [row["metrics"].get(m, math.nan) for m in metrics]
        values += [row.get("seconds"), row.get("usd"), row.get("error")]
        writer.writerow([_csv_value(v) for v in values])
    csv_path = write_text_atomic(plan.output / "results.csv", buf.getvalue())
    document = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "anatomorph": plan.version,
        "model": plan.model_name,
        "fit": str(plan.fit_path),
        "fit_sha256": plan.fit_sha256,
        "motion": str(plan.motion_path),
        "motion_sha256": plan.motion_sha256,
        "frames": plan.frames_text,
        "mode": plan.mode,
        "varied": plan.varied,
        "base_params": plan.base_params,
        "metrics": metrics,
        "runs": [{k: v for k, v in row.items() if k != "traceback"} for row in rows],
    }
    json_path = write_text_atomic(
        plan.output / "results.json", json.dumps(json_ready(document), indent=1) + "\n"
    )
    return csv_path, json_path


def summary_table(rows: Sequence[Mapping], metrics: Sequence[str] | None = None) -> str:
    """A plain-text table of the rows (label, status, a few metrics) for the terminal."""
    metrics = list(
        metrics
        or (
            "volume_max_abs_dev",
            "strain_rms",
            "flipped_fraction",
            "jitter_ratio",
            "muscle_outside_share_max",
            "muscle_outside_max_m",
            "bone_outside_excess_max_m",
            "self_intersections_max",
            "sharp_fold_share_max",
            "frame_median_ms",
        )
    )
    head = ["run", "status", *metrics]
    lines = [head]
    for row in rows:
        cells = [row["label"], row["status"]]
        for m in metrics:
            v = row["metrics"].get(m, math.nan)
            if isinstance(v, str):
                cells.append(v)
                continue
            cells.append("-" if not math.isfinite(v) else f"{v:.4g}")
        lines.append(cells)
    widths = [max(len(line[i]) for line in lines) for i in range(len(head))]
    text = ["  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)) for line in lines]
    for row in rows:
        if row["status"] != STATUS_OK:
            text.append(f"{row['label']}: {row.get('error')}")
    return "\n".join(text)
