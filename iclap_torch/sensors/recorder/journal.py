"""The recording journal ``*.wtsj.jsonl``: writer, reader, default path.

UTF-8 JSON lines, append-only, flushed to the OS after every line and
``os.fsync``'d at least every ``fsync_s`` (0.5 s); the record kinds are listed
in :mod:`iclap_torch.sensors.recorder`. :func:`read_journal` tolerates a
truncated or corrupt *last* line (a crash mid-write) and nothing else.
"""

from __future__ import annotations

import errno
import json
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...data import SensorSpec

__all__ = [
    "JOURNAL_FORMAT",
    "JOURNAL_VERSION",
    "JournalError",
    "Journal",
    "JournalContents",
    "read_journal",
    "append_record",
    "default_journal_path",
]

JOURNAL_FORMAT = "iclap-wts-journal"
JOURNAL_VERSION = 1


class JournalError(ValueError):
    """A journal file is not readable (bad header, corruption before the last line)."""


def _open_exclusive(path: Path):
    return open(path, "x+b", buffering=0)  # readable too: a vanished journal is rescued through it


class Journal:
    """Append-only JSON-lines journal (see the module docstring).

    Each record is one unbuffered write of one whole line. If a write fails
    (disk full, I/O error, a read-only or vanished folder), the file is cut
    back to its last whole line, :attr:`failed` keeps the error and nothing
    more is written, so the journal stays readable up to that line.

    Args:
        path: file to create (parent folders are created; an existing file is an error).
        header: the header fields (``format`` and ``version`` are added).
        fsync_s: longest time between two ``os.fsync`` calls, s; each fsync
            also checks that ``path`` is still this journal (not deleted with its folder).
        opener: ``opener(path) -> binary file object`` (default: exclusive create,
            unbuffered); tests pass fault-injecting files.

    Attributes:
        size: bytes of whole lines written.
        frames: frame records written.
        failed: the OSError that stopped the journal, or None.
    """

    def __init__(
        self, path: str | os.PathLike, header: dict, *, fsync_s: float = 0.5, opener: Callable | None = None
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = (opener or _open_exclusive)(self.path)
        self._id = self._identity()
        self.fsync_s = float(fsync_s)
        self._last_sync = time.monotonic()
        self.size = 0
        self.frames = 0
        self.failed: OSError | None = None
        self.write({"format": JOURNAL_FORMAT, "version": JOURNAL_VERSION, **header}, sync=True)

    def _identity(self) -> tuple[int, int]:
        st = os.fstat(self._fh.fileno())
        return (st.st_dev, st.st_ino)

    def write(self, record: dict, *, sync: bool = False) -> None:
        """Append one record (one line); fsync if ``sync`` or ``fsync_s`` elapsed.

        Raises:
            OSError: the write or fsync failed (also kept in :attr:`failed`); or
                an earlier one did (nothing is written after a failure).
        """
        if self.failed is not None:
            raise self.failed
        data = (json.dumps(record, separators=(",", ":")) + "\n").encode("utf-8")
        try:
            view = memoryview(data)
            while view:
                n = self._fh.write(view)
                view = view[len(view) if n is None else n :]
            now = time.monotonic()
            if sync or now - self._last_sync >= self.fsync_s:
                self._sync()
                self._last_sync = now
        except OSError as exc:
            self.failed = exc
            self._cut()
            raise
        self.size += len(data)
        self.frames += "v" in record

    def _sync(self) -> None:
        os.fsync(self._fh.fileno())
        try:
            st = os.stat(self.path)
            same = (st.st_dev, st.st_ino) == self._id
        except FileNotFoundError:
            same = False
        if not same:
            raise FileNotFoundError(
                errno.ENOENT, "the journal was deleted or replaced (its folder vanished?)", str(self.path)
            )

    def _cut(self) -> None:
        """Cut the file back to its last whole line (best effort)."""
        try:
            os.ftruncate(self._fh.fileno(), self.size)
        except (OSError, ValueError):
            pass

    def rescue(self, folder: str | os.PathLike | None = None) -> Path | None:
        """Copy the whole lines written so far to ``folder`` (default the temp folder); the copy's path, or None.

        For a journal whose file vanished: its bytes are still readable through the open file.
        """
        try:
            fd = self._fh.fileno()
            data = os.pread(fd, self.size, 0) if hasattr(os, "pread") else b""
            if len(data) != self.size or not data:
                return None
            folder = Path(folder or tempfile.gettempdir())
            dest = folder / f"iclap-rescued-{os.getpid()}-{self.path.name}"
            with open(dest, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            return dest
        except (OSError, ValueError):
            return None

    def close(self) -> None:
        """fsync and close. After a failure: close quietly (nothing more is written)."""
        if self._fh.closed:
            return
        if self.failed is not None:
            try:
                self._fh.close()
            except OSError:
                pass
            return
        try:
            self._sync()
        except OSError as exc:
            self.failed = exc
            try:
                self._fh.close()
            except OSError:
                pass
            raise
        self._fh.close()


@dataclass
class JournalContents:
    """A parsed journal.

    Attributes:
        header: the header record.
        baseline: (rows, cols) uint16 or None (crash before the baseline was complete).
        timestamps_ms: (T,) int64 device timestamps, ms (unwrapped).
        host_times: (T,) float64 host receipt times, Unix s.
        frames: (T, rows, cols) uint16 counts.
        positions: (T, 3) mm, NaN rows without a pose.
        orientations: (T, 4) (NaN rows) or None when no record has one.
        end: the end reason, or None (interrupted).
        saved: the ``saved`` record or None.
        truncated: the last line was incomplete or corrupt (dropped).
    """

    header: dict
    baseline: np.ndarray | None
    timestamps_ms: np.ndarray
    host_times: np.ndarray
    frames: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray | None
    end: str | None = None
    saved: dict | None = None
    truncated: bool = False
    stats: dict = field(default_factory=dict)

    @property
    def sensor(self) -> SensorSpec:
        s = self.header["sensor"]
        return SensorSpec(s["name"], s["rows"], s["cols"], tuple(s["pitch_mm"]), s["full_scale"])


def _unwrap_ms(ts: np.ndarray) -> np.ndarray:
    ts = np.asarray(ts, np.int64)
    if ts.size < 2:
        return ts
    d = np.diff(ts)
    wraps = np.concatenate([[0], np.cumsum(d < -(1 << 31))])
    return ts + wraps * (1 << 32)


def read_journal(path: str | os.PathLike) -> JournalContents:
    """Parse a journal; a truncated / corrupt *last* line is dropped (``truncated``).

    Raises:
        JournalError: missing or wrong header, or a corrupt or invalid line
            before the last; the message names the file and the line.
    """
    path = Path(path)
    if not path.is_file():
        raise JournalError(f"journal: {str(path)!r} does not exist")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise JournalError(f"journal: {str(path)!r} cannot be read ({exc})") from None
    lines = raw.split(b"\n")
    truncated = False
    if lines and lines[-1] == b"":
        lines.pop()
    elif lines:
        truncated = True  # no newline after the last record: it may be cut
    records = []
    for i, line in enumerate(lines):
        try:
            rec = json.loads(line.decode("utf-8"))
            if not isinstance(rec, dict):
                raise ValueError("not an object")
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:
            if i == len(lines) - 1:
                truncated = True
                break
            raise JournalError(f"journal: {str(path)!r} line {i + 1} is corrupt ({str(exc)[:200]})") from None
        records.append(rec)
    else:
        if truncated:
            truncated = False  # the unterminated last line parsed completely
    if not records or records[0].get("format") != JOURNAL_FORMAT:
        raise JournalError(f"journal: {str(path)!r} does not start with an {JOURNAL_FORMAT!r} header")
    header = records[0]
    if header.get("version") != JOURNAL_VERSION:
        raise JournalError(f"journal: {str(path)!r} has unknown version {str(header.get('version'))[:40]!r}")
    try:
        s = header["sensor"]
        spec = SensorSpec(str(s["name"]), s["rows"], s["cols"], tuple(s["pitch_mm"]), s["full_scale"])
        if not all(isinstance(s[k], int) and not isinstance(s[k], bool) for k in ("rows", "cols", "full_scale")):
            raise ValueError("rows, cols and full_scale must be integers")
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise JournalError(f"journal: {str(path)!r} header lacks a valid 'sensor' ({str(exc)[:100]})") from None
    for key, ok in (
        ("threshold", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)),
        ("min_taxels", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1),
        ("mode", lambda v: v in ("peak", "all")),
    ):
        if key in header and not ok(header[key]):
            raise JournalError(f"journal: {str(path)!r} header field {key!r} is invalid: {str(header[key])[:40]!r}")
    try:
        return _parse_records(path, header, records, spec.rows, spec.cols, truncated)
    except JournalError:
        raise
    except (KeyError, TypeError, ValueError, OverflowError) as exc:  # a field of the wrong type
        raise JournalError(
            f"journal: {str(path)!r} holds an invalid record ({type(exc).__name__}: {str(exc)[:200]})"
        ) from None


def _counts(value, n: int, what: str, path: Path, line: int) -> list:
    if not isinstance(value, list) or len(value) != n:
        raise JournalError(f"journal: {str(path)!r} line {line}: {what!r} must hold {n} values")
    if not all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x <= 65535 for x in value):
        raise JournalError(f"journal: {str(path)!r} line {line}: {what!r} must hold integer counts in [0, 65535]")
    return value


def _vector(value, n: int, what: str, path: Path, line: int) -> list:
    if value is None:
        return [np.nan] * n
    if (
        not isinstance(value, list)
        or len(value) != n
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
    ):
        raise JournalError(f"journal: {str(path)!r} line {line}: {what!r} must be {n} numbers or null")
    return value


def _parse_records(
    path: Path, header: dict, records: list[dict], rows: int, cols: int, truncated: bool
) -> JournalContents:
    n = rows * cols
    baseline = None
    ts, host, vals, pos, quat = [], [], [], [], []
    any_q = False
    end = saved = None
    stats: dict = {}
    for i, rec in enumerate(records[1:], start=2):
        if "v" in rec:
            vals.append(_counts(rec["v"], n, "v", path, i))
            t = rec.get("t")
            if not isinstance(t, int) or isinstance(t, bool) or not (-(1 << 62) < t < (1 << 62)):
                raise JournalError(f"journal: {str(path)!r} line {i}: 't' must be an integer device time in ms")
            ts.append(t)
            h = rec.get("h", np.nan)
            host.append(float(h) if isinstance(h, (int, float)) and not isinstance(h, bool) else np.nan)
            pos.append(_vector(rec.get("p"), 3, "p", path, i))
            q = rec.get("q")
            any_q |= q is not None
            quat.append(_vector(q, 4, "q", path, i))
        elif "t0_ms" in rec:
            if not isinstance(rec["t0_ms"], int) or isinstance(rec["t0_ms"], bool):
                raise JournalError(f"journal: {str(path)!r} line {i}: 't0_ms' must be an integer")
            header = {**header, "t0_ms": rec["t0_ms"]}
        elif "baseline" in rec:
            baseline = np.asarray(_counts(rec["baseline"], n, "baseline", path, i), np.uint16).reshape(rows, cols)
        elif "end" in rec:
            end = str(rec["end"])
            stats = dict(rec["stats"]) if isinstance(rec.get("stats"), dict) else {}
        elif "saved" in rec:
            if not isinstance(rec["saved"], dict):
                raise JournalError(f"journal: {str(path)!r} line {i}: 'saved' must be an object")
            saved = dict(rec["saved"])
    frames = np.asarray(vals, np.uint16).reshape(-1, rows, cols)
    return JournalContents(
        header=header,
        baseline=baseline,
        timestamps_ms=_unwrap_ms(np.asarray(ts, np.int64)),
        host_times=np.asarray(host, np.float64),
        frames=frames,
        positions=np.asarray(pos, np.float64).reshape(-1, 3),
        orientations=np.asarray(quat, np.float64).reshape(-1, 4) if any_q else None,
        end=end,
        saved=saved,
        truncated=truncated,
        stats=stats,
    )


def append_record(path: str | os.PathLike, record: dict) -> None:
    """Append one record line to a closed journal and fsync it (``saved`` records).

    A journal whose last line lacks its ``\\n`` (a writer stopped between the record and its newline) gets the
    newline first, so the record stays a line of its own and the journal parseable."""
    with open(path, "a+b") as fh:
        fh.seek(0, os.SEEK_END)
        if fh.tell():
            fh.seek(-1, os.SEEK_END)
            lead = b"" if fh.read(1) == b"\n" else b"\n"
        else:
            lead = b""
        fh.write(lead + json.dumps(record).encode("utf-8") + b"\n")
        fh.flush()
        os.fsync(fh.fileno())


def default_journal_path(out_dir: str | os.PathLike, object_name: str) -> Path:
    """``OUT/journals/<object>_<YYYYmmdd-HHMMSS>.wtsj.jsonl`` (unique)."""
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in object_name) or "object"
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(out_dir) / "journals"
    p = base / f"{safe}_{stamp}.wtsj.jsonl"
    k = 1
    while p.exists():
        p = base / f"{safe}_{stamp}_{k}.wtsj.jsonl"
        k += 1
    return p
