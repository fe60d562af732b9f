"""The application layer: the command line (`sim.app.cli`, `sim.app.commands`), the Python API
(`sim.app.api`), the animate pipeline, sweeps, plots, benches, the mocap library and
range-of-motion runners and the README pictures. It alone may import every other layer
(scenes, fitting, sim, exports); nothing below imports it (`tests/test_layers.py`).

The research API is re-exported here lazily (importing `sim.app` stays cheap):

    from sim.app import load_fit, run_clip, SimParams, sweep
    model = load_fit("john")                       # a built-in body (fitted, cached) or a .npz
    result = run_clip(model, "walk.bvh", SimParams(edge_stiffness=3.0), frames="1:61")
    print(result.metrics["strain_rms"])

See `sim.app.api` for the whole API.
"""

import importlib

_EXPORTS = {
    "load_fit": "sim.app.api",
    "prepare_clip": "sim.app.api",
    "run_clip": "sim.app.api",
    "sweep": "sim.app.sweep_run",
    "Clip": "sim.app.api",
    "RunResult": "sim.app.api",
    "DrivenClip": "sim.app.api",
    "SimParams": "sim.deformer",
    "Deformer": "sim.deformer",
    "run_sweep": "sim.app.sweep_run",
    "SweepResult": "sim.app.sweep_run",
}

#: Names offered under another name in their module.
_RENAMED = {"sweep": "run_sweep"}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), _RENAMED.get(name, name))
    raise AttributeError(f"module 'sim.app' has no attribute {name!r}")
