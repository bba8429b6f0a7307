"""Recording explorations from a live WTS sensor, crash-safe.

The acquisition (:func:`acquire`) is shared by ``iclap record`` and
``iclap recognize``:

1. *get matrix info* / *sensor type* give the :class:`~iclap_torch.data.SensorSpec`;
2. periodic acquisition starts at ``rate_hz`` (interval ``round(1000 / rate_hz)`` ms);
3. the first ``baseline_frames`` frames (no contact!) are averaged into the
   idle-load baseline;
4. every later frame gets a pose (:mod:`.poses`) and is appended to the
   journal; contacts are found live with
   :func:`iclap_torch.data.segment_contacts` (the one documented contact
   segmentation, shared with the simulator);
5. at the end the readings are ``segment_contacts(frames, baseline,
   threshold, min_taxels, mode)`` of all frames; readings without a pose
   within the pose source's ``max_gap_s`` are rejected and counted.

Journal (``*.wtsj.jsonl``): UTF-8 JSON lines, append-only, flushed to the OS
after every line and ``os.fsync``'d at least every ``fsync_s`` (0.5 s), so a
``kill -9`` or a pulled cable loses at most the last second::

    {"format": "iclap-wts-journal", "version": 1, "sensor": {...SensorSpec...},
     "object": NAME, "out": DATASET_DIR|null, "rate_hz": 5.0, "threshold": 50.0,
     "min_taxels": 1, "mode": "peak", "poses": SPEC, "clock": "host"|"device",
     "started": UNIX_S, "port": PORT}
    {"t0_ms": DEVICE_MS}                   first periodic frame; reading timestamps are s since it
    {"baseline": [rows*cols ints, row-major], "n": BASELINE_FRAMES}
    {"t": DEVICE_MS, "h": HOST_UNIX_S, "v": [rows*cols ints], "p": [x, y, z] mm | null, "q": [w, x, y, z] | null}
    ...
    {"end": "duration"|"contacts"|"interrupted"|"disconnected"|"timeout"|"stopped", "stats": {...}}
    {"saved": {"dataset": DIR, "object_id": ID, "index": I}}

:func:`recover_journal` reads such a file, tolerating a truncated or
corrupt last line, and rebuilds the exploration exactly as the recorder would.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..data import Exploration, SensorSpec, segment_contacts
from ..data.io import append_exploration as _append
from .driver import WTSDisconnected, WTSError, WTSSensor, WTSTimeout

__all__ = [
    "JOURNAL_FORMAT",
    "JournalError",
    "Journal",
    "JournalContents",
    "read_journal",
    "ContactTracker",
    "Recording",
    "acquire",
    "record_exploration",
    "recover_journal",
    "append_exploration",
    "readings_from_journal",
]

JOURNAL_FORMAT = "iclap-wts-journal"
JOURNAL_VERSION = 1


class JournalError(ValueError):
    """A journal file is not readable (bad header, corruption before the last line)."""


class Journal:
    """Append-only JSON-lines journal (see the module docstring).

    Args:
        path: file to create (parent folders are created; an existing file is an error).
        header: the header fields (``format`` and ``version`` are added).
        fsync_s: longest time between two ``os.fsync`` calls, s.
    """

    def __init__(self, path, header: dict, *, fsync_s: float = 0.5) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "x", encoding="utf-8")
        self.fsync_s = float(fsync_s)
        self._last_sync = time.monotonic()
        self.write({"format": JOURNAL_FORMAT, "version": JOURNAL_VERSION, **header}, sync=True)

    def write(self, record: dict, *, sync: bool = False) -> None:
        """Append one record; flush it to the OS; fsync if ``sync`` or ``fsync_s`` elapsed."""
        self._fh.write(json.dumps(record, separators=(",", ":")) + "\n")
        self._fh.flush()
        now = time.monotonic()
        if sync or now - self._last_sync >= self.fsync_s:
            os.fsync(self._fh.fileno())
            self._last_sync = now

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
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


def read_journal(path) -> JournalContents:
    """Parse a journal; a truncated / corrupt *last* line is dropped (``truncated``).

    Raises:
        JournalError: missing or wrong header, or a corrupt line before the last.
    """
    path = Path(path)
    if not path.is_file():
        raise JournalError(f"journal: {str(path)!r} does not exist")
    raw = path.read_bytes()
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
        except (ValueError, UnicodeDecodeError) as exc:
            if i == len(lines) - 1:
                truncated = True
                break
            raise JournalError(f"journal: {str(path)!r} line {i + 1} is corrupt ({exc})") from None
        records.append(rec)
    else:
        if truncated:
            truncated = False  # the unterminated last line parsed completely
    if not records or records[0].get("format") != JOURNAL_FORMAT:
        raise JournalError(f"journal: {str(path)!r} does not start with an {JOURNAL_FORMAT!r} header")
    header = records[0]
    if header.get("version") != JOURNAL_VERSION:
        raise JournalError(f"journal: {str(path)!r} has unknown version {header.get('version')!r}")
    try:
        s = header["sensor"]
        rows, cols = int(s["rows"]), int(s["cols"])
    except (KeyError, TypeError, ValueError):
        raise JournalError(f"journal: {str(path)!r} header lacks a valid 'sensor'") from None
    n = rows * cols
    baseline = None
    ts, host, vals, pos, quat = [], [], [], [], []
    any_q = False
    end = saved = None
    stats: dict = {}
    for i, rec in enumerate(records[1:], start=2):
        if "v" in rec:
            v = rec["v"]
            if not isinstance(v, list) or len(v) != n:
                raise JournalError(f"journal: {str(path)!r} line {i}: 'v' must hold {n} values")
            ts.append(int(rec["t"]))
            host.append(float(rec.get("h", np.nan)))
            vals.append(v)
            p = rec.get("p")
            pos.append(p if p is not None else [np.nan] * 3)
            q = rec.get("q")
            any_q |= q is not None
            quat.append(q if q is not None else [np.nan] * 4)
        elif "t0_ms" in rec:
            header = {**header, "t0_ms": int(rec["t0_ms"])}
        elif "baseline" in rec:
            b = rec["baseline"]
            if not isinstance(b, list) or len(b) != n:
                raise JournalError(f"journal: {str(path)!r} line {i}: 'baseline' must hold {n} values")
            baseline = np.asarray(b, np.uint16).reshape(rows, cols)
        elif "end" in rec:
            end = str(rec["end"])
            stats = dict(rec.get("stats") or {})
        elif "saved" in rec:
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


@dataclass
class Readings:
    """Contact readings picked from a frame stream (not yet tied to an object)."""

    frames: np.ndarray  # (T, rows, cols) uint16
    positions: np.ndarray  # (T, 3) mm
    timestamps: np.ndarray  # (T,) s since the first frame of the acquisition
    orientations: np.ndarray | None
    baseline: np.ndarray | None
    frame_indices: np.ndarray  # (T,) indices into the journal's frames
    rejected: int  # contact readings without a pose

    def to_exploration(self, object_id: int, index: int) -> Exploration:
        return Exploration(object_id, index, self.frames, self.positions, self.timestamps, self.orientations, self.baseline)


def _select_readings(frames, positions, orientations, rel_s, baseline, *, threshold, min_taxels, mode) -> Readings:
    rows, cols = frames.shape[1:] if frames.ndim == 3 else (0, 0)
    if len(frames):
        idx = segment_contacts(frames, baseline, threshold=threshold, min_taxels=min_taxels, mode=mode)
    else:
        idx = np.zeros(0, np.int64)
    ok = np.all(np.isfinite(positions[idx]), axis=1) if len(idx) else np.zeros(0, bool)
    q = None
    if orientations is not None and len(idx):
        ok &= np.all(np.isfinite(orientations[idx]), axis=1)
    keep = idx[ok]
    if orientations is not None:
        q = orientations[keep]
    return Readings(
        frames=frames[keep].reshape(-1, rows, cols) if len(frames) else frames,
        positions=positions[keep],
        timestamps=rel_s[keep],
        orientations=q,
        baseline=baseline,
        frame_indices=keep,
        rejected=int(len(idx) - len(keep)),
    )


def readings_from_journal(contents: JournalContents) -> Readings:
    """The contact readings of a journal, as the recorder selects them (module docstring, step 5)."""
    h = contents.header
    t0 = h.get("t0_ms")
    ts = contents.timestamps_ms
    if t0 is None:
        t0 = int(ts[0]) if len(ts) else 0
    rel = (ts - int(t0)) / 1000.0
    return _select_readings(
        contents.frames,
        contents.positions,
        contents.orientations,
        rel,
        contents.baseline,
        threshold=float(h.get("threshold", 50.0)),
        min_taxels=int(h.get("min_taxels", 1)),
        mode=str(h.get("mode", "peak")),
    )


class ContactTracker:
    """Live contact segmentation, consistent with ``segment_contacts`` over the whole stream.

    ``update(frame)`` returns the indices (into all frames seen) of the
    readings of a contact that just ended (empty array otherwise): a frame is
    in contact per ``segment_contacts(frame[None], baseline, threshold,
    min_taxels, mode="all")`` and the readings of a finished run are
    ``segment_contacts(run, baseline, ..., mode=mode)``.
    """

    def __init__(self, baseline, *, threshold: float = 50.0, min_taxels: int = 1, mode: str = "peak") -> None:
        segment_contacts(np.zeros((0,) + np.asarray(baseline).shape), baseline, threshold=threshold, min_taxels=min_taxels, mode=mode)
        self.baseline = np.asarray(baseline)
        self.kw = dict(threshold=threshold, min_taxels=min_taxels)
        self.mode = mode
        self._run: list[np.ndarray] = []
        self._run_start = 0
        self._n = 0
        self.contacts = 0

    def update(self, frame: np.ndarray) -> np.ndarray:
        active = len(segment_contacts(np.asarray(frame)[None], self.baseline, mode="all", **self.kw)) == 1
        i = self._n
        self._n += 1
        if active:
            if not self._run:
                self._run_start = i
            self._run.append(np.asarray(frame))
            return np.zeros(0, np.int64)
        return self.flush()

    def flush(self) -> np.ndarray:
        """End an open contact (end of stream); its reading indices, or empty."""
        if not self._run:
            return np.zeros(0, np.int64)
        idx = self._run_start + segment_contacts(np.stack(self._run), self.baseline, mode=self.mode, **self.kw)
        self._run = []
        self.contacts += 1
        return idx


@dataclass
class Recording:
    """Outcome of :func:`acquire`.

    Attributes:
        sensor: the SensorSpec read from the device.
        readings: the selected contact :class:`Readings`.
        frames: frames recorded after the baseline.
        contacts: contacts seen.
        end: why it stopped.
        stats: the sensor's line statistics (dict).
        journal: the journal path or None.
    """

    sensor: SensorSpec
    readings: Readings
    frames: int
    contacts: int
    end: str
    stats: dict
    journal: Path | None


class _Progress:
    def __init__(self, stream, every_s: float = 0.5) -> None:
        self.stream = stream
        self.every = every_s
        self.last = 0.0
        self.tty = bool(getattr(stream, "isatty", lambda: False)())

    def show(self, text: str, force: bool = False) -> None:
        if self.stream is None:
            return
        now = time.monotonic()
        if not force and now - self.last < (self.every if self.tty else 5.0):
            return
        self.last = now
        if self.tty:
            self.stream.write("\r" + text + "   ")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def done(self, text: str) -> None:
        if self.stream is None:
            return
        self.stream.write(("\r" if self.tty else "") + text + "\n")
        self.stream.flush()


def acquire(
    sensor: WTSSensor,
    poses,
    *,
    rate_hz: float = 5.0,
    duration_s: float | None = None,
    max_contacts: int | None = None,
    baseline_frames: int = 5,
    threshold: float = 50.0,
    min_taxels: int = 1,
    mode: str = "peak",
    journal: str | os.PathLike | None = None,
    journal_header: dict | None = None,
    on_contact: Callable[[Readings, int], bool] | None = None,
    progress="stderr",
    frame_timeout_s: float | None = None,
) -> Recording:
    """Acquire one exploration from a sensor (see the module docstring).

    Args:
        sensor: an open :class:`WTSSensor`.
        poses: a pose source (``clock`` attribute "host" or "device", ``poses_at``).
        rate_hz: frames per second requested from the sensor (> 0, <= 1000).
        duration_s: stop after this much device time, s (None: no limit).
        max_contacts: stop after this many contacts (None: no limit).
        baseline_frames: idle frames averaged into the baseline (>= 1).
        threshold, min_taxels, mode: contact segmentation, see ``segment_contacts``.
        journal: journal file to write (None: none).
        journal_header: extra header fields (e.g. object name, output dataset).
        on_contact: ``on_contact(readings_so_far, contact_number) -> stop?``
            called after every finished contact.
        progress: stream for the progress line (default ``sys.stderr`` at call time; None: silent).
        frame_timeout_s: no frame for this long ends the acquisition ("timeout").

    Returns:
        :class:`Recording`. Ctrl-C, a disconnect or a frame timeout end the
        acquisition cleanly with the frames received so far.
    """
    if not (isinstance(rate_hz, (int, float)) and 0 < rate_hz <= 1000):
        raise ValueError(f"rate_hz: must be in (0, 1000] frames/s, got {rate_hz!r}")
    if duration_s is not None and not duration_s > 0:
        raise ValueError(f"duration_s: must be > 0 s or None, got {duration_s!r}")
    if max_contacts is not None and int(max_contacts) < 1:
        raise ValueError(f"max_contacts: must be >= 1 or None, got {max_contacts!r}")
    if int(baseline_frames) < 1:
        raise ValueError(f"baseline_frames: must be >= 1, got {baseline_frames}")
    if mode not in ("peak", "all"):
        raise ValueError(f"mode: expected 'peak' or 'all', got {mode!r}")
    if isinstance(progress, str) and progress == "stderr":
        progress = sys.stderr
    clock = getattr(poses, "clock", "host")
    if clock not in ("host", "device") or not hasattr(poses, "poses_at"):
        raise ValueError("poses: expected a pose source with poses_at(timestamps) and clock 'host' or 'device'")
    spec = sensor.sensor_spec()
    interval_ms = max(1, int(round(1000.0 / rate_hz)))
    if frame_timeout_s is None:
        frame_timeout_s = max(2.0, 10 * interval_ms / 1000.0)
    header = {
        "sensor": spec.to_json(),
        "rate_hz": float(rate_hz),
        "interval_ms": interval_ms,
        "threshold": float(threshold),
        "min_taxels": int(min_taxels),
        "mode": mode,
        "baseline_frames": int(baseline_frames),
        "clock": clock,
        "started": time.time(),
        "port": str(sensor.port),
        **(journal_header or {}),
    }
    jr = Journal(journal, header) if journal is not None else None
    prog = _Progress(progress)
    base_buf: list[np.ndarray] = []
    baseline = None
    tracker = None
    frames: list[np.ndarray] = []
    ts_list: list[int] = []
    pos_list: list[np.ndarray] = []
    quat_list: list[np.ndarray | None] = []
    any_q = False
    t0 = None
    offset = None
    last_ts = None
    wrap = 0
    end = "stopped"
    contacts = 0
    rows, cols = spec.shape

    def readings_so_far() -> Readings:
        f = np.stack(frames) if frames else np.zeros((0, rows, cols), np.uint16)
        p = np.asarray(pos_list, np.float64).reshape(-1, 3)
        q = None
        if any_q:
            q = np.asarray([x if x is not None else [np.nan] * 4 for x in quat_list], np.float64).reshape(-1, 4)
        rel = (np.asarray(ts_list, np.int64) - (t0 or 0)) / 1000.0
        return _select_readings(f, p, q, rel, baseline, threshold=threshold, min_taxels=min_taxels, mode=mode)

    def status() -> str:
        s = sensor.stats
        return (
            f"{len(frames)} frames  {contacts} contacts  {s.dropped} dropped  {s.crc_errors} crc errors  "
            f"{s.resyncs} resyncs"
        )

    try:
        sensor.start_periodic(interval_ms)
        try:
            for frame in sensor.frames(timeout=frame_timeout_s):
                ts = frame.timestamp_ms
                if last_ts is not None and ts < last_ts - (1 << 31):
                    wrap += 1 << 32
                last_ts = ts
                ts = ts + wrap
                if t0 is None:
                    t0 = ts
                    if jr is not None:
                        jr.write({"t0_ms": int(t0)})
                host = frame.host_time if np.isfinite(frame.host_time) else time.time()
                off = host - ts / 1000.0
                offset = off if offset is None else min(offset, off)
                if baseline is None:
                    base_buf.append(frame.values.astype(np.float64))
                    if len(base_buf) >= baseline_frames:
                        baseline = np.clip(np.rint(np.mean(base_buf, axis=0)), 0, 65535).astype(np.uint16)
                        tracker = ContactTracker(baseline, threshold=threshold, min_taxels=min_taxels, mode=mode)
                        if jr is not None:
                            jr.write({"baseline": baseline.ravel().tolist(), "n": len(base_buf)}, sync=True)
                    continue
                tq = (ts - t0) / 1000.0 if clock == "device" else ts / 1000.0 + offset
                p, q = poses.poses_at(np.array([tq]))
                p = np.asarray(p, np.float64).reshape(3)
                qv = None if q is None else np.asarray(q, np.float64).reshape(4)
                any_q |= qv is not None
                frames.append(frame.values)
                ts_list.append(ts)
                pos_list.append(p)
                quat_list.append(qv)
                if jr is not None:
                    jr.write(
                        {
                            "t": int(ts),
                            "h": round(host, 6),
                            "v": frame.values.ravel().tolist(),
                            "p": p.tolist() if np.all(np.isfinite(p)) else None,
                            "q": qv.tolist() if qv is not None and np.all(np.isfinite(qv)) else None,
                        }
                    )
                done = tracker.update(frame.values)
                if len(done):
                    contacts += 1
                    if on_contact is not None and on_contact(readings_so_far(), contacts):
                        end = "recognized"
                        break
                    if max_contacts is not None and contacts >= max_contacts:
                        end = "contacts"
                        break
                prog.show(status())
                if duration_s is not None and (ts - t0) / 1000.0 >= duration_s:
                    end = "duration"
                    break
        except KeyboardInterrupt:
            end = "interrupted"
        except WTSDisconnected:
            end = "disconnected"
        except WTSTimeout:
            end = "timeout"
        if end not in ("disconnected",):
            try:
                sensor.stop_periodic()
            except WTSError:
                pass
        if tracker is not None and end not in ("contacts", "recognized"):
            if len(tracker.flush()):
                contacts += 1
    finally:
        stats = sensor.stats.as_dict()
        if jr is not None:
            try:
                jr.write({"end": end, "stats": stats}, sync=True)
            finally:
                jr.close()
    prog.done(status() + f"  ({end})")
    return Recording(spec, readings_so_far(), len(frames), contacts, end, stats, None if jr is None else jr.path)


def append_exploration(dataset_dir, readings: Readings, object_name: str, sensor: SensorSpec) -> tuple[int, int]:
    """Add readings as a new exploration of ``object_name`` to a dataset directory.

    See :func:`iclap_torch.data.append_exploration` (creates the dataset or
    the object if new, next free index, npz then index written atomically).

    Returns:
        (object_id, index).
    """
    return _append(dataset_dir, readings.to_exploration(0, 0), object_name, sensor)


def default_journal_path(out_dir, object_name: str) -> Path:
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


def record_exploration(
    sensor: WTSSensor,
    poses,
    *,
    object_name: str,
    out: str | os.PathLike,
    journal: str | os.PathLike | None = None,
    **kwargs,
) -> tuple[Recording, int, int]:
    """Record one exploration and append it to the dataset ``out``.

    Args:
        sensor, poses: see :func:`acquire`.
        object_name: the explored object (added to the dataset if new).
        out: dataset directory (created if needed).
        journal: journal path (default :func:`default_journal_path`).
        **kwargs: passed to :func:`acquire` (rate_hz, duration_s, ...).

    Returns:
        (recording, object_id, index); (recording, None, None) when no contact
        reading was recorded (nothing is appended; the journal is kept).
    """
    if not object_name:
        raise ValueError("object_name: must be a non-empty string")
    journal = Path(journal) if journal is not None else default_journal_path(out, object_name)
    header = {"object": object_name, "out": str(Path(out).resolve()), **kwargs.pop("journal_header", {})}
    rec = acquire(sensor, poses, journal=journal, journal_header=header, **kwargs)
    if len(rec.readings.frames) == 0:
        return rec, None, None
    oid, index = append_exploration(out, rec.readings, object_name, rec.sensor)
    with open(journal, "a", encoding="utf-8") as fh:
        fh.write(json.dumps({"saved": {"dataset": str(Path(out).resolve()), "object_id": oid, "index": index}}) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    return rec, oid, index


def recover_journal(path, out: str | os.PathLike | None = None, *, force: bool = False) -> tuple[JournalContents, Readings, tuple[int, int] | None]:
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
    contents = read_journal(path)
    if contents.baseline is None:
        raise JournalError(f"journal: {str(path)!r} ends before the baseline was recorded; nothing to recover")
    readings = readings_from_journal(contents)
    if len(readings.frames) == 0:
        raise JournalError(f"journal: {str(path)!r} holds {len(contents.frames)} frames but no contact reading with a pose")
    target = out if out is not None else contents.header.get("out")
    if not target:
        return contents, readings, None
    if contents.saved is not None and not force:
        raise JournalError(
            f"journal: {str(path)!r} was already saved as exploration {contents.saved.get('index')} of object "
            f"{contents.saved.get('object_id')} in {contents.saved.get('dataset')}; pass force to append again"
        )
    name = contents.header.get("object") or Path(path).stem
    oid, index = append_exploration(target, readings, str(name), contents.sensor)
    if contents.truncated:  # cut the partial last line so the journal stays parseable
        raw = Path(path).read_bytes()
        with open(path, "r+b") as fh:
            fh.truncate(raw.rfind(b"\n") + 1)
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(json.dumps({"saved": {"dataset": str(Path(target).resolve()), "object_id": oid, "index": index, "recovered": True}}) + "\n")
    return contents, readings, (oid, index)
