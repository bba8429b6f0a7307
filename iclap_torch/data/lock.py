"""An advisory, cross-process lock on a dataset folder (``DIR/.iclap.lock``).

Every write to a dataset (append, recover, import, save, ``iclap check
--repair``) holds it, so that concurrent writers (two recording stations
sharing a folder, ``iclap recover`` during a recording) are serialised and
allocate object ids and exploration indices from the index as it is now.
Readers do not lock: writes replace files atomically (:mod:`.durable`), so a
reader sees either the old or the new ``dataset.json``.

The lock is ``fcntl.flock`` on POSIX (``msvcrt.locking`` on Windows, not
exercised by the Linux CI): the kernel releases it when the holder exits,
also on ``kill -9``, so a crashed writer never leaves a stale lock. The
holder writes who it is (pid, host, command, since) into the lock file; a
writer that gives up after ``timeout_s`` names it in :class:`DatasetLockedError`.
The lock is re-entrant within a thread (``save_dataset`` inside
``append_exploration``).
"""

from __future__ import annotations

import json
import os
import socket
import sys
import threading
import time
from pathlib import Path

__all__ = ["LOCK_NAME", "DEFAULT_TIMEOUT_S", "DatasetLockedError", "DatasetLock", "lock_holder"]

LOCK_NAME = ".iclap.lock"
DEFAULT_TIMEOUT_S = 60.0
_WIN_LOCK_OFFSET = 1 << 20  # Windows locks one byte far past the holder text, which stays readable

_held = threading.local()  # {resolved dir: depth} of the locks this thread holds


class DatasetLockedError(TimeoutError):
    """Another process holds a dataset's write lock longer than the timeout."""


def _try_lock(fd: int) -> bool:
    if sys.platform == "win32":  # pragma: no cover - Windows (the same test as os.name == "nt")
        import msvcrt

        os.lseek(fd, _WIN_LOCK_OFFSET, os.SEEK_SET)
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
            return True
        except OSError:
            return False
    import fcntl

    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False


def _unlock(fd: int) -> None:
    if sys.platform == "win32":  # pragma: no cover - Windows
        import msvcrt

        os.lseek(fd, _WIN_LOCK_OFFSET, os.SEEK_SET)
        msvcrt.locking(fd, msvcrt.LK_UNLCK, 1)
        return
    import fcntl

    fcntl.flock(fd, fcntl.LOCK_UN)


def lock_holder(root: str | os.PathLike) -> dict | None:
    """Who last held (or holds) the lock of dataset folder ``root``: {pid, host, command, since}, or None."""
    try:
        text = (Path(root) / LOCK_NAME).read_bytes()[:4096].decode("utf-8", "replace").strip("\0 \n")
        info = json.loads(text) if text else None
        return info if isinstance(info, dict) else None
    except (OSError, ValueError):
        return None


def _describe(info: dict | None) -> str:
    if not info:
        return "an unknown process (no holder recorded yet)"
    since = info.get("since")
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(since)) if isinstance(since, (int, float)) else "?"
    return f"pid {info.get('pid')} on {info.get('host')} ({info.get('command')!s}) since {when}"


class DatasetLock:
    """``with DatasetLock(dir, timeout_s=60):`` hold the write lock of dataset folder ``dir``.

    Args:
        root: the dataset folder (created if missing).
        timeout_s: longest wait for another holder, s (0: fail at once; None: wait forever).
        purpose: a short word for the holder record (e.g. "append").

    Raises:
        DatasetLockedError: (on enter) the timeout passed; the message names the holder.
    """

    def __init__(
        self, root: str | os.PathLike, *, timeout_s: float | None = DEFAULT_TIMEOUT_S, purpose: str = "write"
    ) -> None:
        if timeout_s is not None and not (isinstance(timeout_s, (int, float)) and timeout_s >= 0):
            raise ValueError(f"timeout_s: must be >= 0 s or None, got {timeout_s!r}")
        self.root = Path(root)
        self.timeout_s = timeout_s
        self.purpose = purpose
        self._fd: int | None = None
        self._key: str | None = None

    def __enter__(self) -> DatasetLock:
        self.root.mkdir(parents=True, exist_ok=True)
        self._key = str(self.root.resolve())
        depth = getattr(_held, "depth", None)
        if depth is None:
            depth = _held.depth = {}
        if depth.get(self._key):
            depth[self._key] += 1
            return self
        fd = os.open(self.root / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        start = time.monotonic()
        wait = 0.005
        while not _try_lock(fd):
            waited = time.monotonic() - start
            if self.timeout_s is not None and waited >= self.timeout_s:
                os.close(fd)
                raise DatasetLockedError(
                    f"dataset: {self.root} is locked by {_describe(lock_holder(self.root))}; gave up after {waited:.1f} s "
                    f"(another recording, recover or import writing to it? wait for it to finish, or raise the timeout)"
                )
            time.sleep(min(wait, max(0.0, (self.timeout_s or 1.0) - waited)))
            wait = min(0.1, wait * 2)
        record = json.dumps(
            {
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "command": f"{self.purpose}: {' '.join(sys.argv)[:200]}",
                "since": time.time(),
            }
        )
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, record.encode() + b"\n")
        self._fd = fd
        depth[self._key] = 1
        return self

    def __exit__(self, *exc) -> None:
        depth = _held.depth
        depth[self._key] -= 1
        if depth[self._key] or self._fd is None:
            return
        del depth[self._key]
        fd, self._fd = self._fd, None
        try:
            _unlock(fd)
        finally:
            os.close(fd)
