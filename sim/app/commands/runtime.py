"""How a command ends when the process is told to stop: SIGTERM and SIGHUP become `Terminated`
in the main thread, so outputs are cleaned up before the exit."""

import signal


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

    _pending.clear()

    def handler(signum, _frame):
        _pending.append(signum)
        raise Terminated(signum)

    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None:
            signal.signal(sig, handler)
