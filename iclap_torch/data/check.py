"""``iclap check DIR [--repair]``: list what is wrong with a dataset folder, repair the safe part.

Problems found (each a :class:`Problem`):

* ``index``: ``dataset.json`` is missing or invalid (not repairable here);
* ``file``: a listed ``.npz`` is missing or unreadable (not repairable: its
  readings are gone; ``iclap recover`` rebuilds it from its journal if there
  is one, or remove the entry by hand);
* ``orphan``: an ``.npz`` that the index does not list (a writer that died
  between writing it and updating the index, or a stray file);
* ``temp``: a hidden ``.*.tmp`` file of an interrupted atomic write.

``--repair`` fixes the safe kinds, ``orphan`` and ``temp``, by *moving* the
files into ``DIR/orphans/`` (never deleting anything), holding the dataset's
write lock. A check holds the lock too, so it never reports the temp file
of a writer that is still running.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from .durable import TMP_SUFFIX, fsync_dir
from .io import DatasetFormatError, _read_index, load_exploration
from .lock import DEFAULT_TIMEOUT_S, DatasetLock

__all__ = ["Problem", "CheckReport", "check_dataset", "ORPHANS_DIR"]

ORPHANS_DIR = "orphans"
REPAIRABLE = ("orphan", "temp")


@dataclass
class Problem:
    """One problem of a dataset folder: ``kind`` (index, file, orphan, temp), the file, what is wrong."""

    kind: str
    path: Path
    message: str
    repaired: bool = False

    @property
    def repairable(self) -> bool:
        return self.kind in REPAIRABLE

    def __str__(self) -> str:
        tag = "repaired" if self.repaired else ("repairable" if self.repairable else "not repairable")
        return f"{self.kind}: {self.message} [{tag}]"


@dataclass
class CheckReport:
    """Outcome of :func:`check_dataset`: the folder, its problems, and the explorations that load."""

    root: Path
    problems: list[Problem] = field(default_factory=list)
    explorations: int = 0
    objects: int = 0

    @property
    def ok(self) -> bool:
        """No problem left (all found were repaired, or none)."""
        return all(p.repaired for p in self.problems)


def _move_aside(root: Path, f: Path) -> Path:
    dest_dir = root / ORPHANS_DIR
    dest_dir.mkdir(exist_ok=True)
    name = f.name.lstrip(".")
    dest, k = dest_dir / name, 0
    while dest.exists():
        k += 1
        dest = dest_dir / f"{name}.{k}"
    os.replace(f, dest)
    return dest


def check_dataset(
    path: str | os.PathLike, *, repair: bool = False, lock_timeout_s: float | None = DEFAULT_TIMEOUT_S
) -> CheckReport:
    """Check the dataset folder ``path`` (every listed file is read in full).

    Args:
        path: the dataset folder.
        repair: move orphan ``.npz`` and temp files into ``path/orphans/``.
        lock_timeout_s: longest wait for a writer holding the dataset's lock, s.

    Returns:
        A :class:`CheckReport`.

    Raises:
        DatasetLockedError: a writer held the lock for ``lock_timeout_s``.
        ValueError: ``path`` is not a folder.
    """
    root = Path(path)
    if not root.is_dir():
        raise ValueError(f"path: {str(root)!r} is not a folder")
    report = CheckReport(root)
    with DatasetLock(root, timeout_s=lock_timeout_s, purpose="check --repair" if repair else "check"):
        listed: set[str] = set()
        try:
            _, sensor, objects, entries = _read_index(root)
        except DatasetFormatError as exc:
            report.problems.append(Problem("index", root / "dataset.json", str(exc)))
            entries, sensor, objects = [], None, []
        report.objects = len(objects)
        for oid, idx, fname in entries:
            listed.add(fname)
            try:
                load_exploration(root / fname, oid, idx, sensor)
                report.explorations += 1
            except DatasetFormatError as exc:
                report.problems.append(Problem("file", root / fname, f"{exc} (exploration {idx} of object {oid})"))
        if not report.problems:  # orphans are only known against a valid index
            for f in sorted(root.glob("*.npz")):
                if f.name not in listed:
                    report.problems.append(Problem("orphan", f, f"{f}: .npz not listed in dataset.json"))
        for f in sorted(root.glob(f".*{TMP_SUFFIX}")):
            report.problems.append(Problem("temp", f, f"{f}: temp file of an interrupted write"))
        if repair:
            for p in report.problems:
                if p.repairable and p.path.exists():
                    dest = _move_aside(root, p.path)
                    p.message += f"; moved to {dest}"
                    p.repaired = True
            if any(p.repaired for p in report.problems):
                fsync_dir(root)
    return report
