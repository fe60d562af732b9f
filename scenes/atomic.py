"""Atomic file output: write a temporary file next to the target, then rename it over the
target, so an interrupted run never leaves a half-written file under the output name and an
existing file stays untouched until the new one is complete. Files get the usual permissions
(0666 less the umask), not mkstemp's 0600.

Temporary files are named `.NAME.pidPID.XXXXXXXX<suffix>` (hidden, beside the target, tagged
with the writing process). An exception, Ctrl-C or SIGTERM (`sim.app.commands.runtime` turns it
into an exception) removes them; a process killed outright (SIGKILL, power loss) cannot, so
every new temporary file of a target first removes that target's leftovers: those of processes
that no longer run, and untagged ones (`.NAME.XXXXXXXX.tmp`, older writers) not modified for
`STALE_UNTAGGED_S` seconds.
"""

from __future__ import annotations

import contextlib
import functools
import os
import re
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

#: Untagged temporary files younger than this may belong to a running writer and are kept.
STALE_UNTAGGED_S = 600.0
#: Suffixes our writers give temporary files (untagged leftovers are matched on these only).
_TEMP_SUFFIXES = (".tmp", ".tmp.usdc", ".tmp.usda", ".png", ".mp4")


def new_file_mode() -> int:
    """0666 less the process umask, found without setting the umask: `os.umask` can only
    read it by changing it, and a file that another thread (Dask, a writer) creates in between
    would get the wrong permissions. Linux states it in /proc/self/status; elsewhere a probe
    file created with 0666 shows what the kernel leaves of it."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with tempfile.TemporaryDirectory() as folder:
        fd = os.open(os.path.join(folder, "probe"), os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
        try:
            return os.fstat(fd).st_mode & 0o777
        finally:
            os.close(fd)


#: `new_file_mode()` of this process, found once (the umask is not expected to change).
_file_mode = functools.cache(new_file_mode)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True  # another user's process (or not a pid we can ask about): keep its file
    return True


def stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Leftover temporary files of the target `path` (see the module docstring) that no
    running process is writing."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    tagged = re.compile(rf"^\.{re.escape(path.name)}\.pid(\d+)\..+$")
    untagged = re.compile(
        rf"^\.{re.escape(path.name)}\.[a-z0-9_]{{8}}"
        rf"({'|'.join(re.escape(s) for s in _TEMP_SUFFIXES)})$"
    )
    out = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return []
    now = time.time()
    for entry in entries:
        if not entry.name.startswith(f".{path.name}."):
            continue
        try:
            if not entry.is_file(follow_symlinks=False):
                continue
            m = tagged.match(entry.name)
            if m:
                if not _pid_alive(int(m.group(1))):
                    out.append(Path(entry.path))
            elif untagged.match(entry.name):
                if now - entry.stat(follow_symlinks=False).st_mtime > STALE_UNTAGGED_S:
                    out.append(Path(entry.path))
        except OSError:
            continue
    return out


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Delete `stale_temporaries(path)`; returns the files removed."""
    removed = []
    for stale in stale_temporaries(path):
        with contextlib.suppress(OSError):
            stale.unlink()
            removed.append(stale)
    return removed


def new_temporary(path: str | os.PathLike, suffix: str = ".tmp") -> Path:
    """Create an empty temporary file for the target `path` in its folder (the folder is
    created if missing), after removing the target's stale leftovers; returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.pid{os.getpid()}.", suffix=suffix, dir=path.parent
    )
    os.close(fd)
    return Path(tmp)


def publish(tmp: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Give the finished temporary file `tmp` the usual permissions and rename it onto
    `path`; returns `path`."""
    os.chmod(tmp, _file_mode())
    os.replace(tmp, path)
    return Path(path)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path in the target's folder; on normal exit it replaces `path`, on an
    exception it is deleted. `suffix` lets writers that pick a format by extension (USD) see
    the right one."""
    path = Path(path)
    tmp_path = new_temporary(path, suffix)
    try:
        yield tmp_path
        publish(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically; returns the path."""
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 `text` to `path` atomically; returns the path."""
    return write_bytes_atomic(path, text.encode("utf-8"))
