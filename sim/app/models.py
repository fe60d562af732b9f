"""A fitted model from what a user names, in one place for the command line, the Python API,
sweeps, the range-of-motion runner, the benches and the README pictures: a .fit.npz file is
loaded; a built-in body name (`anatomorph bodies`) is fitted with default parameters once and
cached in `sim.app.cache.fit_cache_dir()`.

A cached fit is reused only when it was made by the same fit: the file name's digest covers
the default `FitParams`, the versions of the packages that decide the result
(`scenes.versions.FIT_PACKAGES`) and the bytes of the fitting code and its inputs (the
`fitting` and `scenes` packages with the built-in bodies' data), so a fit made before a change
of any of them is fitted again, never reused; the versions stored in the file are compared as
well."""

from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path

from fitting.fit import FitParams, fit_body, fit_params_json
from fitting.fitted_model import load_fitted_model
from fitting.npz_io import ContainerError
from scenes.body import BUILTIN_BODIES, builtin_body
from scenes.errors import InputError
from scenes.versions import package_versions
from sim.app.cache import fit_cache_dir

#: The packages whose files decide a fit (their .py files and data, hashed into the cache key).
FIT_SOURCES = ("fitting", "scenes")


@functools.cache
def fit_source_digest() -> str:
    """SHA-256 over the relative paths and bytes of the fitting code and its inputs (every
    file of `FIT_SOURCES` but caches), computed once per process."""
    root = Path(__file__).resolve().parents[2]
    digest = hashlib.sha256()
    for package in FIT_SOURCES:
        for path in sorted((root / package).rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts:
                digest.update(str(path.relative_to(root)).encode() + b"\0")
                digest.update(path.read_bytes())
    return digest.hexdigest()


def cache_path(name: str, cache_dir: Path | None = None) -> Path:
    """Where the default-parameter fit of the built-in body `name` is cached (`cache_dir`,
    default `fit_cache_dir()`): NAME-DIGEST.fit.npz, DIGEST from the fit parameters, the
    package versions and the fitting code (module docstring)."""

    text = json.dumps(
        {
            "params": fit_params_json(FitParams()),
            "versions": package_versions(),
            "source": fit_source_digest(),
        },
        sort_keys=True,
    )
    folder = Path(cache_dir) if cache_dir is not None else fit_cache_dir()
    return folder / f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:12]}.fit.npz"


def _reusable(model, name: str) -> bool:
    """Whether a cached fit was made by this fit of the body `name`."""

    return (
        model.name == name
        and model.metadata.get("fit_params") == fit_params_json(FitParams())
        and model.metadata.get("versions") == package_versions()
        and model.surface is not None  # a fit from before the skin's quads and UVs were kept
    )


def resolve_model(spec: str, cache_dir: Path | None = None, progress=None):
    """A FittedModel from a .npz path, or from a built-in body name (fitted with default
    parameters and cached as `cache_path(NAME, cache_dir)`; an unreadable or stale cache file
    is fitted again). Returns (model, how, path) with how in {"loaded", "cached", "fitted"} and
    path the fit file."""

    spec = str(spec)
    if spec.endswith(".npz"):
        return load_fitted_model(spec), "loaded", Path(spec)
    if spec not in BUILTIN_BODIES:
        raise InputError(
            f"{spec!r} is neither a fitted model (.npz) nor a built-in body "
            f"({', '.join(BUILTIN_BODIES)})"
        )
    cache = cache_path(spec, cache_dir)
    if cache.is_file():
        try:
            model = load_fitted_model(cache)
            if _reusable(model, spec):
                return model, "cached", cache
        except ContainerError:
            pass
    model = fit_body(builtin_body(spec), FitParams(), progress=progress)
    cache.parent.mkdir(parents=True, exist_ok=True)
    model.save(cache)
    return model, "fitted", cache


def load_fit(spec, cache_dir: Path | None = None):
    """`resolve_model(spec, cache_dir)`'s model alone."""
    return resolve_model(spec, cache_dir)[0]
