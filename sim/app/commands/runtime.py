"""Process-wide settings for commands that use Warp."""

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


class Terminated(BaseException):
    """Raised in the main thread when the process gets SIGTERM or SIGHUP, so `with` blocks
    and `finally` clauses run (temporary files removed, worker processes stopped) before the
    command exits with 128 + the signal number. A BaseException, like KeyboardInterrupt, so
    `except Exception` handlers do not swallow it."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"terminated by signal {signum}")
        self.signum = signum


_pending: list[int] = []


def check_terminated() -> None:
    """Raise `Terminated` again if a termination signal arrived and its exception was lost
    (C++ code that calls back into Python, such as usd-core's module loading, may swallow
    it); long loops call this at each step (`sim.app.commands.progress`)."""
    if _pending:
        raise Terminated(_pending[0])


def raise_on_termination() -> None:
    """Turn SIGTERM and SIGHUP into `Terminated` for the rest of the process (main thread)."""
    import signal

    _pending.clear()

    def handler(signum, _frame):
        _pending.append(signum)
        raise Terminated(signum)

    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None:
            signal.signal(sig, handler)
