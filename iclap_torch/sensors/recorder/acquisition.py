"""The acquisition loop: frames from a sensor, with poses, into a journal and contact readings.

See :mod:`iclap_torch.sensors.recorder` for the steps and the journal format.
"""

from __future__ import annotations

import errno
import os
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal, cast

import numpy as np

from ..._checks import finite_number, integer
from ...data import DatasetLock, DatasetLockedError, SensorSpec, append_exploration, sensor_mismatch
from ..driver import WTSDisconnected, WTSError, WTSSensor, WTSTimeout
from ..poses import PoseSource
from .contacts import ContactTracker, Readings, select_readings
from .failures import RecordingError, describe_os_error
from .journal import Journal, append_record, default_journal_path

__all__ = ["Recording", "acquire", "record_exploration"]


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


class _Stream:
    """The state of one acquisition, fed frame by frame (module docstring, steps 3-4).

    Unwraps the u32 device clock, averages the baseline, attaches a pose to
    every later frame, journals it and tracks contacts.
    """

    def __init__(
        self,
        spec: SensorSpec,
        poses,
        clock: str,
        *,
        baseline_frames: int,
        threshold: float,
        min_taxels: int,
        mode: str,
        journal: Journal | None,
    ) -> None:
        self.poses = poses
        self.clock = clock
        self.baseline_frames = int(baseline_frames)
        self.seg: dict[str, Any] = dict(threshold=threshold, min_taxels=min_taxels, mode=mode)
        self.journal = journal
        self.shape = spec.shape
        self.base_buf: list[np.ndarray] = []
        self.baseline: np.ndarray | None = None
        self.tracker: ContactTracker | None = None
        self.frames: list[np.ndarray] = []
        self.ts_list: list[int] = []
        self.pos_list: list[np.ndarray] = []
        self.quat_list: list[np.ndarray | None] = []
        self.any_q = False
        self.t0: int | None = None
        self.offset: float | None = None
        self.last_ts: int | None = None
        self.wrap = 0
        self.contacts = 0

    def _unwrap(self, ts: int) -> int:
        if self.last_ts is not None and ts < self.last_ts - (1 << 31):
            self.wrap += 1 << 32
        self.last_ts = ts
        return ts + self.wrap

    def add(self, frame) -> str:
        """Take one frame: "baseline" (averaged into the baseline), "contact" (it ended a
        contact, counted in ``contacts``) or "frame"."""
        ts = self._unwrap(frame.timestamp_ms)
        if self.t0 is None:
            self.t0 = ts
            if self.journal is not None:
                self.journal.write({"t0_ms": int(ts)})
        host = frame.host_time if np.isfinite(frame.host_time) else time.time()
        off = host - ts / 1000.0
        self.offset = off if self.offset is None else min(self.offset, off)
        if self.baseline is None:
            self._add_baseline(frame.values)
            return "baseline"
        p, qv = self._pose(ts)
        if self.journal is not None:  # first: a frame the journal could not take is not recorded at all
            self.journal.write(
                {
                    "t": int(ts),
                    "h": round(host, 6),
                    "v": frame.values.ravel().tolist(),
                    "p": p.tolist() if np.all(np.isfinite(p)) else None,
                    "q": qv.tolist() if qv is not None and np.all(np.isfinite(qv)) else None,
                }
            )
        self.frames.append(frame.values)
        self.ts_list.append(ts)
        self.pos_list.append(p)
        self.quat_list.append(qv)
        if len(cast(ContactTracker, self.tracker).update(frame.values)):  # set with the baseline
            self.contacts += 1
            return "contact"
        return "frame"

    def _add_baseline(self, values: np.ndarray) -> None:
        self.base_buf.append(values.astype(np.float64))
        if len(self.base_buf) < self.baseline_frames:
            return
        self.baseline = np.clip(np.rint(np.mean(self.base_buf, axis=0)), 0, 65535).astype(np.uint16)
        self.tracker = ContactTracker(self.baseline, **self.seg)
        if self.journal is not None:
            self.journal.write({"baseline": self.baseline.ravel().tolist(), "n": len(self.base_buf)}, sync=True)

    def _pose(self, ts: int) -> tuple[np.ndarray, np.ndarray | None]:
        t0, offset = cast(int, self.t0), cast(float, self.offset)  # set by the first add()
        tq = (ts - t0) / 1000.0 if self.clock == "device" else ts / 1000.0 + offset
        p, q = self.poses.poses_at(np.array([tq]))
        qv = None if q is None else np.asarray(q, np.float64).reshape(4)
        self.any_q |= qv is not None
        return np.asarray(p, np.float64).reshape(3), qv

    def elapsed_s(self) -> float:
        """Device time since the first frame, s."""
        return (self.ts_list[-1] - cast(int, self.t0)) / 1000.0 if self.ts_list else 0.0

    def flush(self) -> None:
        """End of stream: count a contact still open."""
        if self.tracker is not None and len(self.tracker.flush()):
            self.contacts += 1

    def readings(self) -> Readings:
        rows, cols = self.shape
        f = np.stack(self.frames) if self.frames else np.zeros((0, rows, cols), np.uint16)
        p = np.asarray(self.pos_list, np.float64).reshape(-1, 3)
        q = None
        if self.any_q:
            q = np.asarray([x if x is not None else [np.nan] * 4 for x in self.quat_list], np.float64).reshape(-1, 4)
        rel = (np.asarray(self.ts_list, np.int64) - (self.t0 or 0)) / 1000.0
        return select_readings(f, p, q, rel, self.baseline, **self.seg)


def _finish_journal(jr: Journal, end: str, stats: dict) -> tuple[OSError | None, Path | None]:
    """Write the end record and close; (the write failure or None, a rescued copy if the file vanished)."""
    if jr.failed is None:
        try:
            jr.write({"end": end, "stats": stats}, sync=True)
        except OSError:
            pass
    rescued = None
    if jr.failed is not None and (jr.failed.errno in (errno.ENOENT, errno.ESTALE) or not jr.path.exists()):
        rescued = jr.rescue()
    try:
        jr.close()
    except OSError:
        pass
    return jr.failed, rescued


def _check_acquire_args(
    poses, rate_hz, duration_s, max_contacts, baseline_frames, mode, threshold=50.0, min_taxels=1
) -> str:
    """Validate :func:`acquire`'s arguments (before a journal is created); returns the pose clock."""
    finite_number("threshold", threshold, unit="counts")
    integer("min_taxels", min_taxels, 1)
    # the device's interval is a u16 of ms: 65,535 ms at most, i.e. 1000 / 65535 frames/s at least
    if not (isinstance(rate_hz, (int, float)) and 1000.0 / 65535 <= rate_hz <= 1000):
        raise ValueError(f"rate_hz: must be in [{1000.0 / 65535:.4f}, 1000] frames/s, got {rate_hz!r}")
    if duration_s is not None and not duration_s > 0:
        raise ValueError(f"duration_s: must be > 0 s or None, got {duration_s!r}")
    if max_contacts is not None and int(max_contacts) < 1:
        raise ValueError(f"max_contacts: must be >= 1 or None, got {max_contacts!r}")
    if int(baseline_frames) < 1:
        raise ValueError(f"baseline_frames: must be >= 1, got {baseline_frames}")
    if mode not in ("peak", "all"):
        raise ValueError(f"mode: expected 'peak' or 'all', got {mode!r}")
    clock = getattr(poses, "clock", "host")
    if clock not in ("host", "device") or not hasattr(poses, "poses_at"):
        raise ValueError("poses: expected a pose source with poses_at(timestamps) and clock 'host' or 'device'")
    return clock


def _run(
    sensor: WTSSensor,
    stream: _Stream,
    prog: _Progress,
    status,
    *,
    frame_timeout_s,
    duration_s,
    max_contacts,
    on_contact,
) -> str:
    """Feed frames to ``stream`` until a stop condition; returns the end reason."""
    try:
        for frame in sensor.frames(timeout=frame_timeout_s):
            kind = stream.add(frame)
            if kind == "baseline":
                continue
            if kind == "contact":
                if on_contact is not None and on_contact(stream.readings(), stream.contacts):
                    return "recognized"
                if max_contacts is not None and stream.contacts >= max_contacts:
                    return "contacts"
            prog.show(status())
            if duration_s is not None and stream.elapsed_s() >= duration_s:
                return "duration"
    except KeyboardInterrupt:
        return "interrupted"
    except WTSDisconnected:
        return "disconnected"
    except WTSTimeout:
        return "timeout"
    return "stopped"


def acquire(
    sensor: WTSSensor,
    poses: PoseSource,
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
    progress: IO[str] | Literal["stderr"] | None = "stderr",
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

    Raises:
        RecordingError: the journal could not be created or written (disk
            full, I/O error, read-only or vanished folder); the acquisition
            stopped at once, the journal is valid up to its last whole line,
            and the message says what it holds and how to recover it.
    """
    clock = _check_acquire_args(poses, rate_hz, duration_s, max_contacts, baseline_frames, mode, threshold, min_taxels)
    if isinstance(progress, str) and progress == "stderr":
        progress = sys.stderr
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
    out = (journal_header or {}).get("out")
    try:
        jr = Journal(journal, header) if journal is not None else None
    except OSError as exc:
        raise RecordingError(
            f"cannot create the journal {journal}: {describe_os_error(exc)}; nothing was recorded",
            cause=exc,
            journal=None,
            frames=0,
            contacts=0,
            out=out,
        ) from exc
    stream = _Stream(
        spec,
        poses,
        clock,
        baseline_frames=baseline_frames,
        threshold=threshold,
        min_taxels=min_taxels,
        mode=mode,
        journal=jr,
    )
    prog = _Progress(progress)

    def status() -> str:
        s = sensor.stats
        return f"{len(stream.frames)} frames  {stream.contacts} contacts  {s.dropped} dropped  {s.crc_errors} crc errors  {s.resyncs} resyncs"

    end = "stopped"
    failure: OSError | None = None
    try:
        sensor.start_periodic(interval_ms)
        try:
            end = _run(
                sensor,
                stream,
                prog,
                status,
                frame_timeout_s=frame_timeout_s,
                duration_s=duration_s,
                max_contacts=max_contacts,
                on_contact=on_contact,
            )
        except OSError as exc:
            if jr is None or jr.failed is not exc:
                raise
            failure, end = exc, "write-error"
        if end != "disconnected":
            try:
                sensor.stop_periodic()
            except WTSError:
                pass
        if end not in ("contacts", "recognized"):
            stream.flush()
    finally:
        stats = sensor.stats.as_dict()
        rescued = None
        if jr is not None:
            failure, rescued = _finish_journal(jr, end, stats)
    prog.done(status() + f"  ({end})")
    if failure is not None:
        jr = cast(Journal, jr)  # a journal failure needs a journal
        vanished = rescued is not None
        where = f"{jr.path}" + (
            f" (deleted with its folder; the lines written so far were rescued to {rescued})" if vanished else ""
        )
        raise RecordingError(
            f"recording stopped after {len(stream.frames)} frames: {describe_os_error(failure)} writing the journal {where}",
            cause=failure,
            journal=rescued or jr.path,
            frames=jr.frames,
            contacts=stream.contacts,
            out=out,
        ) from failure
    return Recording(
        spec, stream.readings(), len(stream.frames), stream.contacts, end, stats, None if jr is None else jr.path
    )


def record_exploration(
    sensor: WTSSensor,
    poses: PoseSource,
    *,
    object_name: str,
    out: str | os.PathLike,
    journal: str | os.PathLike | None = None,
    **kwargs: Any,
) -> tuple[Recording, int | None, int | None]:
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

    Raises:
        RecordingError: the journal or the dataset could not be written; the
            message holds the ``iclap recover`` command.
    """
    if not object_name:
        raise ValueError("object_name: must be a non-empty string")
    _check_target(out, sensor)  # before anything is recorded: a dataset of another sensor is found at once
    journal = Path(journal) if journal is not None else default_journal_path(out, object_name)
    header = {"object": object_name, "out": str(Path(out).resolve()), **kwargs.pop("journal_header", {})}
    rec = acquire(sensor, poses, journal=journal, journal_header=header, **kwargs)
    if len(rec.readings.frames) == 0:
        return rec, None, None
    # the append and the journal's 'saved' record under the journal folder's lock, as in recover_journal, so
    # that a recover of this journal meanwhile cannot append it a second time
    lock = DatasetLock(journal.parent, purpose="save journal")
    try:
        with lock:
            oid, index = append_exploration(out, rec.readings.to_exploration(0, 0), object_name, rec.sensor)
            marked = _mark_saved(journal, out, oid, index)
    except (OSError, ValueError) as exc:  # disk full, read-only, locked by another writer, invalid dataset.json, ...
        what = (
            describe_os_error(exc) if isinstance(exc, OSError) and not isinstance(exc, DatasetLockedError) else str(exc)
        )
        raise RecordingError(
            f"recorded, but could not add the exploration to {out}: {what}",
            cause=exc,
            journal=journal,
            frames=rec.frames,
            contacts=rec.contacts,
            out=out,
        ) from exc
    if marked is not None:
        warnings.warn(
            f"saved exploration {index} of object {oid} in {out}, but could not mark the journal {journal} as saved ({marked}); do not recover it again",
            RuntimeWarning,
            stacklevel=2,
        )
    return rec, oid, index


def _check_target(out, sensor) -> None:
    """ValueError naming ``out`` when it holds a dataset that this sensor's explorations cannot join (another
    array, pitch or full scale; an unreadable dataset.json): append_exploration's check, before recording."""
    if not hasattr(sensor, "sensor_spec") or not (Path(out) / "dataset.json").is_file():
        return  # no dataset yet: nothing to join, and no command sent to the device
    try:
        msg = sensor_mismatch(out, sensor.sensor_spec())
    except ValueError as exc:  # DatasetFormatError
        raise ValueError(f"out: {exc}") from None
    if msg:
        raise ValueError(f"out: {out}: {msg} (record into another dataset)")


def _mark_saved(journal: Path, out: str | os.PathLike, oid: int, index: int) -> OSError | None:
    """Append the journal's ``saved`` record; the error if that failed (the exploration is saved all the same)."""
    try:
        append_record(journal, {"saved": {"dataset": str(Path(out).resolve()), "object_id": oid, "index": index}})
    except OSError as exc:
        return exc
    return None
