"""Progress of a long command on stderr: a tqdm bar on a terminal, else (a log file, a pipe,
a batch job) one plain line every `LOG_INTERVAL_S` seconds from a background thread, so a long
run is never silent, even while one step (a frame with many iterations) takes longer."""

from __future__ import annotations

import sys
import threading
import time

from sim.app.commands.runtime import check_terminated

#: Seconds between progress lines when stderr is not a terminal.
LOG_INTERVAL_S = 5.0


class Progress:
    """`update_to(done, total)` / `note(text)` / `close()`; `desc` and `unit` as tqdm's."""

    def __init__(
        self,
        desc: str,
        unit: str,
        total: int | None = None,
        stream=None,
        interval_s: float = LOG_INTERVAL_S,
    ) -> None:
        self.desc, self.unit, self.total = desc, unit, total
        self.stream = stream or sys.stderr
        self.interval_s = interval_s
        self.done = 0
        self.text = ""
        self.start = time.monotonic()
        self._bar = None
        self._stop = threading.Event()
        self._thread = None
        isatty = getattr(self.stream, "isatty", None)
        if isatty is not None and isatty():
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=desc, unit=unit, file=self.stream)
        else:
            self._thread = threading.Thread(target=self._log, name=f"{desc} progress", daemon=True)
            self._thread.start()

    def update_to(self, done: int, total: int | None = None) -> None:
        """`done` of `total` (or of the total given before) finished."""
        check_terminated()
        if total is not None:
            self.total = total
        if self._bar is not None:
            self._bar.total = self.total
            self._bar.update(done - self._bar.n)
        self.done = done

    def note(self, text: str) -> None:
        """What is running now (a stage name)."""
        check_terminated()
        self.text = text
        if self._bar is not None:
            self._bar.set_postfix_str(text)

    def _log(self) -> None:
        while not self._stop.wait(self.interval_s):
            print(self.line(), file=self.stream, flush=True)

    def line(self, now: float | None = None) -> str:
        """The plain progress line: done/total, percent, elapsed and estimated time left."""
        elapsed = (now if now is not None else time.monotonic()) - self.start
        parts = [f"{self.desc}: {self.done}"]
        if not self.total and not self.done:
            parts = [f"{self.desc}: preparing"]
        elif self.total:
            parts[0] += f"/{self.total} {self.unit}s ({100.0 * self.done / self.total:.0f} %)"
        else:
            parts[0] += f" {self.unit}s"
        if self.text:
            parts.append(self.text)
        parts.append(f"{elapsed:.0f} s elapsed")
        if self.total and self.done:
            parts.append(f"about {elapsed * (self.total - self.done) / self.done:.0f} s left")
        return ", ".join(parts)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self._bar is not None:
            self._bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
