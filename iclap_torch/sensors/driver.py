"""Host-side driver of a Weiss WTS tactile sensor module (serial / USB CDC-ACM)."""

from __future__ import annotations

import os
import struct
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, fields
from typing import NamedTuple, Protocol, cast

import numpy as np

from ..data import SensorSpec
from .protocol import CMD, STATUS, PacketParser, decode_frame_payload, encode_packet, status_name

__all__ = [
    "Frame",
    "MatrixInfo",
    "SystemInfo",
    "SensorStats",
    "WTSSensor",
    "WTSError",
    "WTSStatusError",
    "WTSTimeout",
    "WTSDisconnected",
]

_POLL_S = 0.02  # serial read timeout while waiting
_EXPIRE_S = 0.05  # idle time after which a held-back fragment is dropped

_CMD_NAMES = {v: k for k, v in vars(CMD).items() if not k.startswith("_")}


class WTSError(Exception):
    """Base class of WTS driver errors."""


class WTSStatusError(WTSError):
    """The device answered a command with a non-zero status.

    Attributes:
        command: command id (u8).
        status: status code.
        status_name: its name, e.g. ``"FEATURE_NOT_SUPPORTED"``.
    """

    def __init__(self, command: int, status: int) -> None:
        self.command = int(command)
        self.status = int(status)
        self.status_name = status_name(self.status)
        super().__init__(
            f"WTS command 0x{self.command:02X} ({_CMD_NAMES.get(self.command, '?')}) failed with status "
            f"{self.status} {self.status_name}"
        )


class WTSTimeout(WTSError, TimeoutError):
    """No (valid) answer from the device in time."""


class WTSDisconnected(WTSError, ConnectionError):
    """The serial port vanished (cable pulled, device reset, pty closed)."""


class Frame(NamedTuple):
    """One tactile frame.

    Attributes:
        timestamp_ms: device time stamp, ms (u32 device clock).
        values: (rows, cols) uint16 counts, row-major as on the pad.
        host_time: ``time.time()`` when the host received it, s (NaN if unknown).
    """

    timestamp_ms: int
    values: np.ndarray
    host_time: float = float("nan")

    @property
    def timestamp(self) -> float:
        """Device time stamp in s."""
        return self.timestamp_ms / 1000.0


class MatrixInfo(NamedTuple):
    """Answer of *get matrix info*: ``rows``, ``cols``, cell size in mm, ``full_scale`` counts."""

    rows: int
    cols: int
    cell_width_mm: float
    cell_height_mm: float
    full_scale: int


class SystemInfo(NamedTuple):
    """Answer of *get system info*: device ``type``, ``hw_revision``, ``firmware`` ("a.b.c.d"), ``serial_number``."""

    type: int
    hw_revision: int
    firmware: str
    serial_number: int


@dataclass
class SensorStats:
    """Line statistics of a :class:`WTSSensor`.

    Attributes:
        bytes: bytes received.
        packets: valid packets received.
        crc_errors: packets dropped for a bad checksum (never returned).
        resyncs: times the parser skipped garbage / lost bytes to the next preamble.
        dropped: periodic frames missing according to the device timestamps
            (gaps longer than 1.5 frame intervals).
        malformed: valid-CRC packets with an impossible payload (ignored).
        frames: periodic frames received.
    """

    bytes: int = 0
    packets: int = 0
    crc_errors: int = 0
    resyncs: int = 0
    dropped: int = 0
    malformed: int = 0
    frames: int = 0

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class SerialLike(Protocol):
    """An open serial line as :class:`WTSSensor` uses it (a ``serial.Serial`` or a test double)."""

    timeout: float | None

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...


class WTSSensor:
    """A WTS tactile sensor on a serial line.

    Args:
        port: a pyserial port name or URL (``/dev/ttyACM0``, ``/dev/pts/3``,
            ``loop://``, ``socket://host:port``, ``wtsemu://NAME`` for an
            in-process :class:`WTSEmulator`), or an already open serial-like
            object with ``read(n)``, ``write(b)`` and ``timeout``.
        baudrate: line speed; ignored by USB CDC-ACM devices and ptys.
        timeout: seconds to wait for an answer before :class:`WTSTimeout`.
        retries: extra attempts of a command after a timeout (all commands
            of this driver are idempotent).

    Frames that arrive while a command is pending are kept for
    :meth:`frames`; a vanished port raises :class:`WTSDisconnected` but the
    frames already received stay readable.
    """

    def __init__(
        self, port: str | os.PathLike | SerialLike, baudrate: int = 115200, timeout: float = 1.0, *, retries: int = 0
    ) -> None:
        if not (isinstance(timeout, (int, float)) and timeout > 0):
            raise ValueError(f"timeout: must be > 0 s, got {timeout!r}")
        if int(retries) < 0:
            raise ValueError(f"retries: must be >= 0, got {retries}")
        self.timeout = float(timeout)
        self.retries = int(retries)
        if isinstance(port, (str, bytes)) or hasattr(port, "__fspath__"):
            import serial

            url = str(port)
            try:
                self._ser = serial.serial_for_url(url, baudrate=int(baudrate), timeout=_POLL_S)
            except (serial.SerialException, OSError, ValueError) as exc:
                raise WTSDisconnected(f"port: cannot open {url!r}: {exc}") from exc
            self._owns = True
            self.port = url
        elif hasattr(port, "read") and hasattr(port, "write"):
            self._ser = port
            self._owns = False
            self.port = getattr(port, "port", None) or repr(port)
            try:
                port.timeout = _POLL_S
            except Exception:  # noqa: BLE001 - some serial-likes have a fixed timeout
                pass
        else:
            raise ValueError(f"port: expected a port name/URL or an open serial object, got {type(port).__name__}")
        self._parser = PacketParser(max_payload=4096)
        self._responses: deque = deque()
        self._frames: deque[Frame] = deque()
        self._shape: tuple[int, int] | None = None
        self._info: MatrixInfo | None = None
        self._interval_ms: float | None = None
        self._min_gap: float | None = None
        self._gap_sum, self._gap_n = 0.0, 0
        self._last_ts: int | None = None
        self._last_rx = time.monotonic()
        self._disconnected: str | None = None
        self._closed = False
        self.periodic = False
        self._stats_extra = SensorStats()

    # ------------------------------------------------------------------ I/O
    @property
    def stats(self) -> SensorStats:
        """Current :class:`SensorStats` (a snapshot)."""
        p = self._parser.stats
        e = self._stats_extra
        return SensorStats(p.bytes, p.packets, p.crc_errors, p.resyncs, e.dropped, e.malformed, e.frames)

    def _lost(self, exc: BaseException | str) -> WTSDisconnected:
        if self._disconnected is None:
            self._disconnected = str(exc)
        self.periodic = False
        return WTSDisconnected(f"port {self.port}: disconnected ({self._disconnected})")

    def _write(self, data: bytes) -> None:
        if self._closed:
            raise WTSError("sensor is closed")
        if self._disconnected is not None:
            raise self._lost(self._disconnected)
        try:
            self._ser.write(data)
            flush = getattr(self._ser, "flush", None)
            if flush is not None:
                flush()
        except Exception as exc:  # noqa: BLE001 - SerialException, OSError, ValueError on closed fd
            raise self._lost(exc) from exc

    def _pump(self) -> None:
        """Read what is available (waiting at most ~20 ms) and dispatch packets."""
        if self._disconnected is not None:
            raise self._lost(self._disconnected)
        try:
            n = getattr(self._ser, "in_waiting", 0) or 1
            data = self._ser.read(max(1, min(int(n), 65536)))
        except Exception as exc:  # noqa: BLE001
            raise self._lost(exc) from exc
        now = time.monotonic()
        if data:
            self._last_rx = now
            packets = self._parser.feed(data)
        elif self._parser.pending and now - self._last_rx > _EXPIRE_S:
            packets = self._parser.expire()
        else:
            packets = []
        for pkt in packets:
            self._dispatch(pkt)

    def _dispatch(self, pkt) -> None:
        host_time = time.time()
        if pkt.id == CMD.PERIODIC_FRAME:
            shape = self._shape
            if shape is None or len(pkt.payload) != 5 + 2 * shape[0] * shape[1]:
                self._stats_extra.malformed += 1
                return
            ts, _flags, values = decode_frame_payload(pkt.payload, *shape)
            self._note_timestamp(ts)
            self._stats_extra.frames += 1
            self._frames.append(Frame(int(ts), values, host_time))
            return
        if len(pkt.payload) < 2:
            self._stats_extra.malformed += 1
            return
        status = struct.unpack_from("<H", pkt.payload)[0]
        self._responses.append((pkt.id, status, pkt.payload[2:]))

    def _note_timestamp(self, ts: int) -> None:
        last = self._last_ts
        self._last_ts = ts
        if last is None or ts <= last:
            return
        gap = float(ts - last)
        if self._min_gap is None or gap < self._min_gap:
            self._min_gap = gap
        if gap <= 1.5 * self._min_gap:  # a normal gap: running mean of the frame period
            self._gap_sum += gap
            self._gap_n += 1
        observed = self._gap_sum / self._gap_n if self._gap_n else self._min_gap
        # a requested interval shorter than the device can deliver (the WTS streams at most ~270 fps) is not a
        # drop: the period is at least the shortest gap seen
        expected = max(self._interval_ms, self._min_gap) if self._interval_ms else observed
        if expected and gap > 1.5 * expected:
            self._stats_extra.dropped += int(round(gap / expected)) - 1

    def command(
        self, command: int, payload: bytes = b"", *, timeout: float | None = None, retries: int | None = None
    ) -> bytes:
        """Send a command and wait for its answer.

        Args:
            command: command id (u8), see :class:`~iclap_torch.sensors.protocol.CMD`.
            payload: request parameters.
            timeout: seconds per attempt (default: the sensor's ``timeout``).
            retries: extra attempts after a timeout (default: the sensor's).

        Returns:
            The response parameters after the status word.

        Raises:
            WTSStatusError (non-zero status), WTSTimeout, WTSDisconnected.
        """
        timeout = self.timeout if timeout is None else float(timeout)
        retries = self.retries if retries is None else int(retries)
        packet = encode_packet(command, payload)
        for _attempt in range(retries + 1):
            self._responses.clear()
            self._write(packet)
            deadline = time.monotonic() + timeout
            while True:
                while self._responses:
                    cid, status, params = self._responses.popleft()
                    if cid != command:
                        continue  # a late answer to an earlier command
                    if status != 0:
                        raise WTSStatusError(command, status)
                    return params
                if time.monotonic() >= deadline:
                    break
                self._pump()
        raise WTSTimeout(
            f"port {self.port}: no answer to command 0x{command:02X} ({_CMD_NAMES.get(command, '?')}) "
            f"within {timeout:g} s ({retries + 1} attempt(s))"
        )

    # ------------------------------------------------------------ commands
    def loop(self, data: bytes = b"") -> bytes:
        """Loop (echo) command: the device returns ``data``."""
        return self.command(CMD.LOOP, bytes(data))

    def matrix_info(self) -> MatrixInfo:
        """Matrix geometry: rows, cols, cell size (mm), full-scale output (counts)."""
        params = self.command(CMD.MATRIX_INFO)
        if len(params) < 10:
            raise WTSError(f"matrix info: expected 10 parameter bytes, got {len(params)}")
        res_x, res_y, cw, ch, fs = struct.unpack_from("<5H", params)
        info = MatrixInfo(int(res_y), int(res_x), cw / 100.0, ch / 100.0, int(fs))
        self._info = info
        self._shape = (info.rows, info.cols)
        self._parser.max_payload = max(512, 2 + 5 + 2 * info.rows * info.cols)
        return info

    def sensor_type(self) -> str:
        """The device's sensor type string, e.g. ``"WTS0614-34A"``."""
        return self.command(CMD.SENSOR_TYPE).split(b"\0", 1)[0].decode("ascii", "replace").strip()

    def system_info(self) -> SystemInfo:
        """Device type, hardware revision, firmware version ``"a.b.c.d"`` and serial number."""
        params = self.command(CMD.SYSTEM_INFO)
        if len(params) < 8:
            raise WTSError(f"system info: expected 8 parameter bytes, got {len(params)}")
        typ, hw, fw, serial_no = struct.unpack_from("<BBHI", params)
        firmware = ".".join(str((fw >> s) & 0xF) for s in (12, 8, 4, 0))
        return SystemInfo(int(typ), int(hw), firmware, int(serial_no))

    def temperature(self) -> float:
        """Device temperature in degC (i16 in units of 0.1 degC)."""
        params = self.command(CMD.TEMPERATURE)
        if len(params) < 2:
            raise WTSError(f"temperature: expected 2 parameter bytes, got {len(params)}")
        return struct.unpack_from("<h", params)[0] / 10.0

    def sensor_spec(self) -> SensorSpec:
        """A :class:`~iclap_torch.data.SensorSpec` from matrix info and sensor type."""
        info = self.matrix_info()
        name = self.sensor_type() or "WTS"
        return SensorSpec(name, info.rows, info.cols, (info.cell_width_mm, info.cell_height_mm), info.full_scale)

    def _ensure_shape(self) -> tuple[int, int]:
        if self._shape is None:
            self.matrix_info()
        return cast("tuple[int, int]", self._shape)  # set by matrix_info()

    def read_frame(self) -> Frame:
        """Read one frame (uncompressed) on request: timestamp and (rows, cols) uint16 values."""
        rows, cols = self._ensure_shape()
        params = self.command(CMD.READ_FRAME, b"\x00")
        try:
            ts, _flags, values = decode_frame_payload(params, rows, cols)
        except ValueError as exc:
            raise WTSError(f"read frame: {exc}") from exc
        return Frame(int(ts), values, time.time())

    def start_periodic(self, interval_ms: int = 0) -> None:
        """Start periodic acquisition: one frame every ``interval_ms`` ms (0: as fast as possible).

        A device that another session left streaming (a recorder killed mid-recording) is taken over: stopped,
        its frames discarded, started again at ``interval_ms``. Starting twice in this session raises
        :class:`WTSStatusError` (ALREADY_RUNNING)."""
        if not 0 <= int(interval_ms) <= 0xFFFF:
            raise ValueError(f"interval_ms: must be 0..65535 ms, got {interval_ms}")
        self._ensure_shape()
        payload = struct.pack("<BH", 0, int(interval_ms))
        try:
            self.command(CMD.START_PERIODIC, payload)
        except WTSStatusError as exc:
            if exc.status != STATUS["ALREADY_RUNNING"] or self.periodic:  # this session started it: a caller's error
                raise
            # a previous session (a recorder killed mid-recording) left the device streaming: take it
            # over; its frames are not this session's
            self.command(CMD.STOP_PERIODIC)
            self.drain()
            self.command(CMD.START_PERIODIC, payload)
        self.periodic = True
        self._interval_ms = float(interval_ms) if interval_ms else None
        self._min_gap = None
        self._gap_sum, self._gap_n = 0.0, 0
        self._last_ts = None

    def stop_periodic(self) -> None:
        """Stop periodic acquisition (frames already received stay in :meth:`frames`)."""
        self.command(CMD.STOP_PERIODIC)
        self.periodic = False

    def tare(self) -> None:
        """Tare the sensor matrix (payload format unconfirmed; sent without parameters)."""
        self.command(CMD.TARE)

    def get_threshold(self) -> int:
        return struct.unpack_from("<H", self.command(CMD.GET_THRESHOLD))[0]

    def set_threshold(self, value: int) -> None:
        self.command(CMD.SET_THRESHOLD, struct.pack("<H", int(value)))

    def read_periodic(self, timeout: float | None = None) -> Frame:
        """The next periodic frame (buffered ones first).

        Raises WTSTimeout if none arrives within ``timeout`` s (default: the
        sensor's), WTSDisconnected once the buffer is empty and the port is gone.
        """
        timeout = self.timeout if timeout is None else float(timeout)
        deadline = time.monotonic() + timeout
        while not self._frames:
            if self._disconnected is not None:
                raise self._lost(self._disconnected)
            if time.monotonic() >= deadline:
                raise WTSTimeout(f"port {self.port}: no periodic frame within {timeout:g} s")
            self._pump()
        return self._frames.popleft()

    def frames(self, timeout: float | None = None) -> Iterator[Frame]:
        """Iterate over periodic frames until an error (WTSTimeout / WTSDisconnected) or ``break``."""
        while True:
            yield self.read_periodic(timeout)

    def drain(self) -> list[Frame]:
        """All frames received so far and not yet returned (reads what is waiting on the line)."""
        try:
            self._pump()
        except WTSDisconnected:
            pass
        out = list(self._frames)
        self._frames.clear()
        return out

    # --------------------------------------------------------------- close
    def close(self) -> None:
        """Stop periodic acquisition if running (best effort) and close an owned port."""
        if self._closed:
            return
        if self.periodic and self._disconnected is None:
            try:
                self.stop_periodic()
            except WTSError:
                pass
        self._closed = True
        if self._owns:
            try:
                self._ser.close()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self) -> WTSSensor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"WTSSensor(port={self.port!r}, shape={self._shape}, periodic={self.periodic})"
