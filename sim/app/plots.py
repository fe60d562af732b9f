"""Sweep plots: every metric against every varied parameter, as PNG (matplotlib's Agg canvas
through `matplotlib.figure.Figure`, no pyplot state).

One picture per (metric, parameter): x = the parameter's values (log axis when they are all
positive and span a decade or more, e.g. stiffnesses; categories for text values), y = the
metric (`METRIC_INFO`: title, unit, scale), one line per setting of the other varied
parameters, and the LBS / DQS baselines (usd-core skinning of the same motion) as horizontal
reference lines. Failed runs leave a gap and are named under the plot.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from scenes.atomic import atomic_output

#: metric key -> (title, y-axis label with unit, factor from the stored SI value to that unit).
METRIC_INFO: dict[str, tuple[str, str, float]] = {
    "volume_mean_abs_dev": ("Skin volume change, mean over frames", "mean |V/V0 - 1|", 1.0),
    "volume_max_abs_dev": ("Skin volume change, worst frame", "max |V/V0 - 1|", 1.0),
    "strain_rms": ("Edge strain, RMS over edges and frames", "RMS of |e|/|e0| - 1", 1.0),
    "strain_p99": ("Edge strain, 99th percentile", "99th percentile of ||e|/|e0| - 1|", 1.0),
    "flipped_fraction": ("Flipped triangles, all frames", "fraction of triangles", 1.0),
    "flipped_max_frame": ("Flipped triangles, worst frame", "fraction of triangles", 1.0),
    "knee_left_region_ratio": ("Left knee volume at its most flexed frame", "V / V_rest", 1.0),
    "knee_right_region_ratio": ("Right knee volume at its most flexed frame", "V / V_rest", 1.0),
    "elbow_left_region_ratio": ("Left elbow volume at its most flexed frame", "V / V_rest", 1.0),
    "elbow_right_region_ratio": ("Right elbow volume at its most flexed frame", "V / V_rest", 1.0),
    "wrist_left_section_ratio": ("Left wrist section at its largest twist", "A / A_rest", 1.0),
    "wrist_right_section_ratio": ("Right wrist section at its largest twist", "A / A_rest", 1.0),
    "jitter_skin": ("Skin jitter", "RMS second difference (mm / frame^2)", 1000.0),
    "jitter_ratio": ("Skin jitter relative to the bones'", "skin / bones (1 = as smooth)", 1.0),
    "anchor_residual_rms": ("Distance to the anchored skin, RMS", "distance (mm)", 1000.0),
    "anchor_residual_max": ("Distance to the anchored skin, max", "distance (mm)", 1000.0),
    "frame_median_ms": ("Time per frame, median", "wall time (ms)", 1.0),
    "frame_mean_ms": ("Time per frame, mean", "wall time (ms)", 1.0),
}
#: Metrics not plotted: the bones' own jitter is the same in every run (the jitter reference).
SKIPPED_METRICS = frozenset({"jitter_bones"})
#: SimParams field -> axis label with its unit.
PARAM_LABELS: dict[str, str] = {
    "edge_stiffness": "edge stiffness (relative weight)",
    "anchor_stiffness": "anchor stiffness (relative weight)",
    "iterations": "relaxation iterations per frame",
    "bulge_gain": "bulge gain (share of the volume-keeping change)",
    "damping": "damping (share of velocity lost per frame)",
    "inertia": "inertia (relative weight)",
    "twist_share": "action-line twist share",
    "bone_twist_share": "bone twist share",
    "belly_profile": "belly profile",
    "curve_samples": "curve samples per site span",
    "wrap_distance": "wrap distance (m)",
    "min_area_scale": "smallest slice area scale",
}
#: Baseline reference lines: (legend, colour, line style); greys, apart from the run colours.
BASELINE_STYLE = {
    "lbs": ("LBS (usd-core)", "0.1", "--"),
    "dqs": ("DQS (usd-core)", "0.5", "-."),
}
OURS = "anatomorph"


def _fmt(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _numeric(values: Sequence) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def log_axis(values: Sequence) -> bool:
    """True for numeric values, all > 0, spanning a factor of 10 or more."""
    return _numeric(values) and min(values) > 0 and max(values) / min(values) >= 10.0


def _value(row: Mapping, metric: str) -> float:
    if row.get("status") != "ok":
        return math.nan
    v = (row.get("metrics") or {}).get(metric, math.nan)
    return math.nan if v is None else float(v)


def plot_metric(
    rows: Sequence[Mapping],
    varied: Mapping[str, Sequence],
    metric: str,
    param: str,
    path: str | Path,
    *,
    caption: str | None = None,
    dpi: int = 110,
) -> Path | None:
    """One PNG: `metric` against the varied parameter `param` (module docstring). `rows` are
    sweep records (method, status, varied, metrics, label). None when neither our runs nor the
    baselines have a finite value of the metric (nothing written)."""
    from matplotlib.figure import Figure

    title, ylabel, scale = METRIC_INFO.get(metric, (metric.replace("_", " "), metric, 1.0))
    values = list(varied[param])
    ours = [r for r in rows if r.get("method") == OURS]
    baselines = [r for r in rows if r.get("method") in BASELINE_STYLE]
    finite = [v for r in ours + baselines if math.isfinite(v := _value(r, metric))]
    if not finite:
        return None
    numeric = _numeric(values)
    order = sorted(values) if numeric else values
    xs = order if numeric else list(range(len(order)))
    others = [n for n in varied if n != param and len(varied[n]) > 1]

    fig = Figure(figsize=(7.2, 4.6), dpi=dpi, layout="constrained")
    ax = fig.add_subplot()
    failed: list[str] = []
    for combo in itertools.product(*(varied[n] for n in others)):
        setting = dict(zip(others, combo, strict=True))
        ys = []
        for x in order:
            want = {**setting, param: x}
            match = [r for r in ours if all(r["varied"].get(k) == v for k, v in want.items())]
            y = _value(match[0], metric) if match else math.nan
            if match and match[0].get("status") != "ok":
                failed.append(match[0].get("label", str(want)))
            ys.append(y * scale)
        label = ", ".join(f"{k} = {_fmt(v)}" for k, v in setting.items()) or "anatomorph"
        ax.plot(xs, ys, marker="o", linewidth=1.6, label=label)
    for row in baselines:
        y = _value(row, metric)
        if math.isfinite(y):
            name, colour, style = BASELINE_STYLE[row["method"]]
            ax.axhline(y * scale, color=colour, linestyle=style, linewidth=1.4, label=name)
    if log_axis(order):
        ax.set_xscale("log")
        ax.minorticks_off()
    ax.set_xticks(xs)
    ax.set_xticklabels([_fmt(v) for v in order])
    ax.set_xlabel(PARAM_LABELS.get(param, param.replace("_", " ")))
    ax.set_ylabel(ylabel)
    ax.set_title(f"{title}\nvs {PARAM_LABELS.get(param, param).split(' (')[0]}", fontsize=11)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best", framealpha=0.85)
    notes = []
    if caption:
        notes.append(caption)
    if failed:
        notes.append("failed (not shown): " + "; ".join(dict.fromkeys(failed)))
    if notes:
        fig.supxlabel("\n".join(notes), fontsize=7, color="0.35", x=0.01, ha="left")
    path = Path(path)
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return path


def plot_sweep(
    rows: Sequence[Mapping],
    varied: Mapping[str, Sequence],
    output_dir: str | Path,
    *,
    metrics: Sequence[str] | None = None,
    caption: str | None = None,
) -> list[Path]:
    """Every metric (default: all in the rows but `SKIPPED_METRICS`) against every parameter
    with two or more values, as OUTPUT_DIR/METRIC-vs-PARAM.png. Returns the files written."""
    if metrics is None:
        seen: dict[str, None] = {}
        for row in rows:
            seen.update(dict.fromkeys(row.get("metrics") or {}))
        numeric = {
            m
            for row in rows
            for m, v in (row.get("metrics") or {}).items()
            if isinstance(v, int | float)
        }
        metrics = [m for m in seen if m not in SKIPPED_METRICS and m in numeric]
    out = Path(output_dir)
    written = []
    for param, values in varied.items():
        if len(values) < 2:
            continue
        for metric in metrics:
            path = plot_metric(
                rows, varied, metric, param, out / f"{metric}-vs-{param}.png", caption=caption
            )
            if path is not None:
                written.append(path)
    return written
