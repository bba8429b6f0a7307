"""Recovery: an interrupted (or any) journal back into an exploration of its dataset."""

from __future__ import annotations

import os
from pathlib import Path

from ...data import DatasetLock, append_exploration
from .contacts import Readings, readings_from_journal
from .journal import JournalContents, JournalError, append_record, read_journal

__all__ = ["recover_journal"]


def recover_journal(
    path: str | os.PathLike, out: str | os.PathLike | None = None, *, force: bool = False
) -> tuple[JournalContents, Readings, tuple[int, int] | None]:
    """Turn a (possibly interrupted) journal into an exploration.

    Args:
        path: the journal file.
        out: dataset directory to append to (default: the journal's ``out``;
            pass ``False``-y and no header ``out`` to only parse).
        force: append even if the journal says it was already saved.

    Returns:
        (contents, readings, (object_id, index) or None if nothing was written).

    Raises:
        JournalError: unreadable journal or no baseline in it.
    """
    if out is not None and not out:  # only parse: nothing is written, no lock
        return _recover(path, out, force)
    # two recovers of one journal at once must not both append it: the check of its 'saved' record, the append
    # and the record are one step under a lock on the journal's folder (released by the kernel on kill -9)
    with DatasetLock(Path(path).parent, purpose="recover journal"):
        return _recover(path, out, force)


def _recover(
    path: str | os.PathLike, out: str | os.PathLike | None, force: bool
) -> tuple[JournalContents, Readings, tuple[int, int] | None]:
    contents = read_journal(path)
    if contents.baseline is None:
        raise JournalError(f"journal: {str(path)!r} ends before the baseline was recorded; nothing to recover")
    readings = readings_from_journal(contents)
    if len(readings.frames) == 0:
        raise JournalError(
            f"journal: {str(path)!r} holds {len(contents.frames)} frames but no contact reading with a pose"
        )
    target = out if out is not None else contents.header.get("out")
    if not target:
        return contents, readings, None
    if contents.saved is not None and not force:
        raise JournalError(
            f"journal: {str(path)!r} was already saved as exploration {contents.saved.get('index')} of object "
            f"{contents.saved.get('object_id')} in {contents.saved.get('dataset')}; pass force=True (iclap recover --force) to append again"
        )
    name = contents.header.get("object") or Path(path).stem
    oid, index = append_exploration(target, readings.to_exploration(0, 0), str(name), contents.sensor)
    if contents.truncated:  # cut the partial last line so the journal stays parseable
        raw = Path(path).read_bytes()
        with open(path, "r+b") as fh:
            fh.truncate(raw.rfind(b"\n") + 1)
    append_record(
        path, {"saved": {"dataset": str(Path(target).resolve()), "object_id": oid, "index": index, "recovered": True}}
    )
    return contents, readings, (oid, index)
