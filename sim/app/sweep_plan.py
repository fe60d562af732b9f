"""A sweep's plan (`sim.app.sweep_run` runs it): the grid of `SimParams` values (`parse_grid`,
`expand_grid`), every run's key (`run_key`: SHA-256 of the method, the run's full SimParams,
the fit file's and the motion file's SHA-256, the frames, the drive mode and the anatomorph
version), and the runs with their labels and record paths (`plan_sweep`)."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import re
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from scenes.bvh import read_bvh
from scenes.errors import InputError
from scenes.versions import anatomorph_version
from sim.app.driven import resolve_frames
from sim.app.models import resolve_model
from sim.app.settings import apply_settings, parse_assignments
from sim.baselines import BASELINES as BASELINE_METHODS
from sim.deformer import SimParams
from sim.modes import check_mode
from sim.retarget import retarget

#: Name and version of the run records and results.json.
FORMAT_NAME = "anatomorph-sweep"
FORMAT_VERSION = 1
#: Methods of a sweep's rows: ours, then the usd-core baselines.
METHOD_OURS = "anatomorph"
BASELINES = tuple(BASELINE_METHODS)
STATUS_OK = "ok"
STATUS_FAILED = "failed"
#: Hex digits of a run key.
KEY_LENGTH = 16


# --- grid -------------------------------------------------------------------------------------


def parse_grid(items: Sequence[str] | None) -> dict[str, list[str]]:
    """The CLI's `--set name=v1,v2,...` items as {name: [text values]} (in the order given).

    The NAME=VALUE split is `sim.app.settings.parse_assignments`'s; the value is then
    split at commas. InputError for an item without '=', an empty value list or a name given
    twice.
    """

    grid: dict[str, list[str]] = {}
    for item in items or ():
        ((name, text),) = parse_assignments([item]).items()
        values = [v.strip() for v in text.split(",") if v.strip()]
        if not values:
            raise InputError(f"--set {item!r}: expected NAME=V1,V2,... with at least one value")
        if name in grid:
            raise InputError(f"--set {name}: given twice; list all its values in one --set")
        grid[name] = values
    return grid


def expand_grid(base, grid: Mapping[str, Sequence]) -> tuple[dict[str, list], list]:
    """Converted values and the Cartesian product of a grid over the dataclass `base`
    (e.g. `SimParams()`).

    Args:
        base: parameter dataclass with `validate()`; fields not in `grid` keep its values.
        grid: {field name: values}; a value is text (converted to the field's type as
            `--set name=value` does, `sim.app.settings.apply_settings`) or already of the
            field's type. Repeated values are kept once.

    Returns:
        (varied, params): varied = {name: [typed values]} in the grid's order, params = the
        validated dataclasses of every combination, the last name varying fastest.

    Raises:
        InputError: unknown name (the known ones listed), a value of the wrong type or out of
            range (the field's `validate` message), a field that cannot be swept (dicts).
    """

    hints = typing.get_type_hints(type(base))
    varied: dict[str, list] = {}
    for name, values in grid.items():
        kind = hints.get(name)
        if kind is not None and typing.get_origin(kind) is dict:
            raise InputError(f"--set {name}: a dictionary parameter cannot be swept")
        typed: list = []
        for value in values:
            # Typed values go through their text too, so 1 and "1" give the same float 1.0
            # (and the same run key).
            text = value if isinstance(value, str) else str(value)
            converted = getattr(apply_settings(base, {name: text}), name)
            if converted not in typed:
                typed.append(converted)
        if not typed:
            raise InputError(f"--set {name}: no values")
        varied[name] = typed
    names = list(varied)
    params = [
        dataclasses.replace(base, **dict(zip(names, combo, strict=True))).validate()
        for combo in itertools.product(*(varied[n] for n in names))
    ]
    return varied, params


# --- keys and hashes ----------------------------------------------------------------------------


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def run_key(
    method: str,
    params: Mapping | None,
    fit_sha256: str,
    motion_sha256: str,
    frames: tuple[int, int],
    mode: str,
    version: str,
) -> str:
    """KEY_LENGTH hex digits of SHA-256 over the canonical JSON of everything a run's result
    depends on (`params`: the full SimParams as a dict, None for a baseline)."""
    text = json.dumps(
        {
            "method": method,
            "params": None if params is None else dict(params),
            "fit": fit_sha256,
            "motion": motion_sha256,
            "frames": [int(frames[0]), int(frames[1])],
            "mode": mode,
            "anatomorph": version,
        },
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(text.encode()).hexdigest()[:KEY_LENGTH]


# --- plan ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep.

    Attributes:
        key: `run_key`.  method: METHOD_OURS or a BASELINES name ("lbs", "dqs").
        varied: {name: value} of the varied parameters (empty for a baseline).
        params: the full SimParams as a dict (None for a baseline).
        usd: path of the run's USD stage to write, or None.
    """

    key: str
    method: str
    varied: dict
    params: dict | None
    usd: str | None = None

    @property
    def label(self) -> str:
        if self.method != METHOD_OURS:
            return self.method.upper()
        return ", ".join(f"{k}={_fmt(v)}" for k, v in self.varied.items()) or "defaults"


@dataclass(frozen=True)
class SweepPlan:
    """Everything about a sweep that is known before any run (see `plan_sweep`)."""

    output: Path
    fit_path: Path
    fit_sha256: str
    motion_path: Path
    motion_sha256: str
    frames: tuple[int, int]
    mode: str
    version: str
    base_params: dict
    varied: dict[str, list]
    runs: tuple[RunSpec, ...]
    model_name: str

    @property
    def frames_text(self) -> str:
        return f"{self.frames[0]}:{self.frames[1]}"

    def run_path(self, key: str) -> Path:
        return self.output / "runs" / f"{key}.json"


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _slug(varied: Mapping) -> str:
    text = "_".join(f"{k}-{_fmt(v)}" for k, v in varied.items()) or "defaults"
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", text)[:80]


def _load_model(fit: str | os.PathLike, cache_dir: Path | None):
    """(model, fit file path): a .npz is loaded; a built-in body name is fitted once and
    cached (`sim.app.models.resolve_model`; in `cache_dir` when given)."""
    spec = str(fit)
    if spec.endswith(".npz") and not Path(spec).is_file():
        raise InputError(f"{spec}: no such fitted model file")
    model, _, path = resolve_model(spec, cache_dir)
    return model, path


def plan_sweep(
    fit: str | os.PathLike,
    motion: str | os.PathLike,
    grid: Mapping[str, Sequence] | None,
    *,
    output: str | os.PathLike,
    base_params=None,
    frames: str | tuple[int, int] | None = None,
    mode: str = "kinematic",
    usd: bool = False,
    cache_dir: str | os.PathLike | None = None,
):
    """The sweep's runs and keys. Returns (plan, model, retargeted clip slice).

    Args: as `run_sweep`.
    """

    check_mode(mode)
    output = Path(output)
    if output.exists() and not output.is_dir():
        raise InputError(f"{output}: exists and is not a folder")
    motion_path = Path(motion)
    if not motion_path.is_file():
        raise InputError(f"{motion_path}: no such BVH file")
    base = (base_params or SimParams()).validate()
    varied, combos = expand_grid(base, grid or {})
    model, fit_path = _load_model(fit, None if cache_dir is None else Path(cache_dir))
    whole = retarget(read_bvh(motion_path), model.skeleton)
    a, b = resolve_frames(whole, frames)
    fit_sha, motion_sha = file_sha256(fit_path), file_sha256(motion_path)
    version = anatomorph_version()

    def key(method, params):
        return run_key(method, params, fit_sha, motion_sha, (a, b), mode, version)

    runs = [RunSpec(key(name, None), name, {}, None) for name in BASELINES]
    for params in combos:
        p = dataclasses.asdict(params)
        k = key(METHOD_OURS, p)
        chosen = {n: p[n] for n in varied}
        stage = str(output / "usd" / f"{_slug(chosen)}-{k}.usdc") if usd else None
        runs.append(RunSpec(k, METHOD_OURS, chosen, p, stage))
    plan = SweepPlan(
        output=output,
        fit_path=fit_path,
        fit_sha256=fit_sha,
        motion_path=motion_path,
        motion_sha256=motion_sha,
        frames=(a, b),
        mode=mode,
        version=version,
        base_params=dataclasses.asdict(base),
        varied=varied,
        runs=tuple(runs),
        model_name=model.name,
    )
    return plan, model, whole.slice(a, b)
