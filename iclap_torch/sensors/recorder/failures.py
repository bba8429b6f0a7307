"""Clean failures of a recording: what happened, what the journal holds, how to recover it.

:class:`RecordingError` is raised by :func:`~.acquisition.acquire` and
:func:`~.acquisition.record_exploration` when the output cannot be written
(disk full, I/O error, a read-only or vanished folder, a dataset locked by
another writer). Its message is one line: what happened, how many frames and
contacts the journal holds (valid up to its last whole line), and the exact
``iclap recover`` command. ``iclap record`` prints it and exits with
:data:`EXIT_WRITE_FAILED`; a sensor lost mid-recording exits with
:data:`EXIT_SENSOR_LOST` (what was received is saved).
"""

from __future__ import annotations

import errno
import os
import shlex
from pathlib import Path

__all__ = [
    "RecordingError",
    "EXIT_NO_READINGS",
    "EXIT_USAGE",
    "EXIT_WRITE_FAILED",
    "EXIT_SENSOR_LOST",
    "describe_os_error",
    "recover_command",
]

EXIT_NO_READINGS = 1  # recorded, but no contact reading: nothing added
EXIT_USAGE = 2  # bad arguments, sensor not found, bad journal, ...
EXIT_WRITE_FAILED = 3  # the journal or the dataset could not be written
EXIT_SENSOR_LOST = 4  # the sensor vanished or stopped sending mid-recording

_WHAT = {
    errno.ENOSPC: "disk full",
    errno.EDQUOT: "disk quota exceeded",
    errno.EIO: "I/O error",
    errno.EROFS: "read-only file system",
    errno.ENOENT: "output folder vanished",
    errno.ESTALE: "output folder vanished (stale network handle)",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
}


def describe_os_error(exc: OSError) -> str:
    """A short cause for a write failure (``disk full``, ``I/O error``, ...) with the OS message."""
    what = _WHAT.get(exc.errno or -1, "write failed")
    detail = exc.strerror or str(exc)
    return f"{what} ({detail})" if detail and detail.lower() != what else what


def recover_command(journal: str | os.PathLike, out: str | os.PathLike | None) -> str:
    """The exact shell command that turns ``journal`` into an exploration of ``out``."""
    cmd = ["iclap", "recover", str(journal)]
    if out is not None:
        cmd += ["--out", str(out)]
    return " ".join(shlex.quote(c) for c in cmd)


class RecordingError(RuntimeError):
    """A recording stopped because its output could not be written.

    Attributes:
        cause: the OSError (or DatasetLockedError) behind it.
        journal: the journal file to recover (a rescued copy if the folder vanished), or None.
        frames: frame records the journal holds.
        contacts: contacts among them (an open one counted).
        out: the dataset folder.
        exit_code: :data:`EXIT_WRITE_FAILED`.
    """

    exit_code = EXIT_WRITE_FAILED

    def __init__(
        self,
        what: str,
        *,
        cause: BaseException | None,
        journal: Path | None,
        frames: int,
        contacts: int,
        out: str | os.PathLike | None = None,
    ) -> None:
        self.cause = cause
        self.journal = journal
        self.frames = int(frames)
        self.contacts = int(contacts)
        self.out = out
        if journal is not None:
            tail = (
                f"the journal {journal} holds {self.frames} frames and {self.contacts} contacts (valid up to its last whole line); "
                f"once fixed, run: {recover_command(journal, out)}"
            )
        else:
            tail = f"{self.frames} frames and {self.contacts} contacts were received; no journal could be kept"
        super().__init__(f"{what}; {tail}")
