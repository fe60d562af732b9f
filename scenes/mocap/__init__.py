"""The bundled CMU motion-capture clips (see README.md and SOURCES.md here)."""

from pathlib import Path

MOCAP_DIR = Path(__file__).parent
WALK = MOCAP_DIR / "cmu_07_01_walk.bvh"
RUN = MOCAP_DIR / "cmu_09_01_run.bvh"
