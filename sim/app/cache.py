"""The one place anatomorph keeps caches: `$ANATOMORPH_CACHE` when set, else
`$XDG_CACHE_HOME/anatomorph`, else `~/.cache/anatomorph`. Nothing is cached in the repository or
beside a command's output. (Warp keeps its compiled kernels in its own cache, `~/.cache/warp`.)

Layout: `fits/BODY-DIGEST.fit.npz`, the default-parameter fits of the built-in bodies
(`sim.app.models`)."""

import os
from pathlib import Path

#: Environment variable naming the cache folder.
CACHE_ENV = "ANATOMORPH_CACHE"


def cache_root() -> Path:
    """The cache folder (not created here)."""
    chosen = os.environ.get(CACHE_ENV, "").strip()
    if chosen:
        return Path(chosen).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "anatomorph"


def fit_cache_dir() -> Path:
    """Where fits of built-in bodies are cached."""
    return cache_root() / "fits"
