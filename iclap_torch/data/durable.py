"""Durable file writes: temp file + ``fsync`` + atomic ``os.replace`` + ``fsync`` of the folder.

Every file of a dataset (``dataset.json`` and each ``.npz``) is written by
:func:`atomic_write`: the bytes go to a hidden temp file in the same folder
(``.NAME.XXXX.tmp``), which is flushed and ``fsync``'d, renamed over ``NAME``
with ``os.replace`` (atomic on POSIX and Windows), and then the folder itself
is ``fsync``'d so that the rename survives a power loss. A crash at any point
leaves either the old file or the new one, never a mix; at worst a hidden
``.tmp`` file stays behind, which no loader reads and ``iclap check --repair``
removes.

Fault injection: :func:`set_fault_hook` installs ``hook(step, path)``, called
at each step of every write (:data:`WRITE_STEPS`, plus the steps of
``append_exploration`` and ``save_dataset`` in :mod:`.io`), so that a test can
kill the process (``os.kill(os.getpid(), signal.SIGKILL)``) or raise at any of
them. The environment variable ``ICLAP_FAULT_KILL_AT=N`` kills the process
with SIGKILL at the N-th step (1-based), and ``ICLAP_FAULT_LOG=PATH`` appends
every step to PATH; both are read once, at import, for subprocess tests.
"""

from __future__ import annotations

import os
import signal
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["WRITE_STEPS", "atomic_write", "fsync_dir", "fault_point", "set_fault_hook", "TMP_SUFFIX"]

TMP_SUFFIX = ".tmp"
# The steps of one atomic_write, in order.
WRITE_STEPS = ("tmp-created", "tmp-written", "tmp-synced", "replaced", "dir-synced")

_hook: Callable[[str, Path], None] | None = None


def set_fault_hook(hook: Callable[[str, Path], None] | None) -> Callable[[str, Path], None] | None:
    """Install ``hook(step, path)`` (None: remove it); returns the previous hook."""
    global _hook
    old, _hook = _hook, hook
    return old


def fault_point(step: str, path: str | os.PathLike) -> None:
    """Call the fault hook, if any, at write step ``step`` of ``path``."""
    if _hook is not None:
        _hook(step, Path(path))


def _env_hook() -> Callable[[str, Path], None] | None:
    kill_at = os.environ.get("ICLAP_FAULT_KILL_AT")
    log = os.environ.get("ICLAP_FAULT_LOG")
    if not kill_at and not log:
        return None
    n = int(kill_at) if kill_at else 0
    count = [0]

    def hook(step: str, path: Path) -> None:
        count[0] += 1
        if log:
            with open(log, "a", encoding="utf-8") as fh:
                fh.write(f"{count[0]} {step} {path.name}\n")
                fh.flush()
        if count[0] == n:
            os.kill(os.getpid(), signal.SIGKILL)

    return hook


_hook = _env_hook()


def fsync_dir(path: str | os.PathLike) -> None:
    """``fsync`` a folder, so that renames and new names in it are durable (no-op on Windows)."""
    if os.name == "nt":  # NTFS has no directory fsync; renames are journaled by the filesystem
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _share_like(fd: int, path: Path) -> None:
    """Give the temp file (``mkstemp`` makes it 0600) the mode of the file it replaces, or for a new file the
    mode a plain ``open`` would give it (0666 less the umask: 0644 under umask 022, 0664 under 002), so that a
    write never takes other users' or the group's access away (two recording stations sharing a folder)."""
    if not hasattr(os, "fchmod"):  # Windows: no POSIX modes
        return
    try:
        mode = path.stat().st_mode & 0o777
    except FileNotFoundError:
        mode = 0o666 & ~_umask()
    os.fchmod(fd, mode)


def _umask() -> int:
    """The process's umask, read without changing it (``os.umask`` sets it, racing other threads): Linux's
    /proc/self/status, else 022."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return 0o022


def atomic_write(path: str | os.PathLike, write: Callable) -> None:
    """Write ``path`` atomically and durably: ``write(fh)`` fills a temp file that replaces it.

    Args:
        path: the file to write; its folder must exist.
        write: ``write(fh)`` writes the content to the binary file object ``fh``.

    On any error (or KeyboardInterrupt) the temp file is removed and ``path``
    is left as it was.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    try:
        _share_like(fd, path)
        fault_point("tmp-created", path)
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            fault_point("tmp-written", path)
            os.fsync(fh.fileno())
        fault_point("tmp-synced", path)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    fault_point("replaced", path)
    fsync_dir(path.parent)
    fault_point("dir-synced", path)
