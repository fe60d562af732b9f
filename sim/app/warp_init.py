"""Warp started quietly, for every part of the application that runs kernels."""

import os
import sys


def quiet_warp() -> None:
    """Initialise Warp without its start-up banner, and without the native library's
    'Could not find or load the NVIDIA CUDA driver' line that it prints on every machine
    without a GPU (it goes straight to file descriptor 2, so it is silenced there for the
    duration of `wp.init()` only). Python errors from init still propagate."""
    import warp as wp

    wp.config.log_level = wp.LOG_ERROR
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
