"""Check a USD file with usd-core's validation framework (`UsdValidation`).

`validate_stage` opens the file and runs a `UsdValidation.ValidationContext` made of every
validator the registry can load (core, UsdGeom, UsdSkel, UsdShade, UsdPhysics, UsdUtils, ...),
as `usdchecker` would; usd-core does not ship `usdchecker` or `UsdUtils.ComplianceChecker`.
"""

from __future__ import annotations

import os
from pathlib import Path

from scenes.errors import InputError


def validation_issues(path: str | os.PathLike) -> list[tuple[str, str, str]]:
    """Every issue the registered validators report on the stage at `path`:
    (severity "Error" | "Warn" | "Info", validator name, message) tuples."""
    from pxr import Usd, UsdValidation

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such USD file")
    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise InputError(f"{path}: usd-core cannot open it as a stage")
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    out = []
    for error in context.Validate(stage):
        if error.HasNoError():
            continue
        validator = error.GetValidator()
        name = validator.GetMetadata().name if validator is not None else error.GetName()
        out.append((error.GetType().displayName, str(name), error.GetErrorAsString()))
    return out


def validate_stage(path: str | os.PathLike, *, include_warnings: bool = False) -> list[str]:
    """Messages of the errors (and, with `include_warnings`, the warnings) that usd-core's
    registered validators report on the stage at `path`; an empty list means it passed."""
    keep = {"Error", "Warn"} if include_warnings else {"Error"}
    return [f"{sev}: {name}: {msg}" for sev, name, msg in validation_issues(path) if sev in keep]
