"""Per-frame physics: the MuJoCo articulated body (`sim.articulated`), BVH retargeting
(`sim.retarget`, `sim.name_maps`), the drive (`sim.drive`, `sim.grounding`), the Warp
deformation (`sim.deformer` and its kernels), the metrics (`sim.metrics`,
`sim.layer_metrics`) and the usd-core skinning baselines (`sim.baselines`).

It imports scenes and fitting, never the application layer `sim.app` (the command line, the
Python API, sweeps, benches), which is built on top of it.
"""
