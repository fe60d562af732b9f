"""Per-frame work: the MuJoCo articulated body, BVH retargeting, Warp deformation kernels,
metrics, sweeps and the command line.

The research API is re-exported here lazily (importing `sim` stays cheap):

    from sim import load_fit, run_clip, SimParams, sweep
    model = load_fit("john")                       # a built-in body (fitted, cached) or a .npz
    result = run_clip(model, "walk.bvh", SimParams(edge_stiffness=3.0), frames="1:61")
    print(result.metrics["strain_rms"])

See `sim.api` for the whole API.
"""

_EXPORTS = {
    "load_fit": "sim.api",
    "prepare_clip": "sim.api",
    "run_clip": "sim.api",
    "sweep": "sim.api",
    "Clip": "sim.api",
    "RunResult": "sim.api",
    "DrivenClip": "sim.api",
    "SimParams": "sim.deformer",
    "Deformer": "sim.deformer",
    "run_sweep": "sim.sweep",
    "SweepResult": "sim.sweep",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'sim' has no attribute {name!r}")
