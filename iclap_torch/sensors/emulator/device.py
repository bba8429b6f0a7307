"""The emulated WTS device: its command state machine and periodic frame clock.

Transports:

* a pseudo terminal (``WTSEmulator.start_pty()`` returns ``/dev/pts/N``), usable
  by any program that opens a serial port (``iclap record --sensor /dev/pts/N``);
* TCP (``start_tcp()`` returns ``socket://127.0.0.1:PORT``, pyserial's own URL);
* an in-process pyserial URL ``wtsemu://NAME`` (``start_url()``): the first
  such start registers :mod:`.protocol_wtsemu` in ``serial.protocol_handler_packages``, so
  ``serial.serial_for_url("wtsemu://NAME")`` (and ``WTSSensor("wtsemu://NAME")``)
  open a thread-safe byte pipe to the emulator living in the same process.

Time: the device clock counts ms from ``start``. Frame sources are evaluated
at the *script time* ``t`` (s): the time since the last *start periodic*
command (since the emulator start before any). Periodic frame ``k`` carries
the device timestamp ``start + round(k * period_ms)`` and the source's frame
at ``t = k * period_ms / 1000``; the period is the requested interval, at
least ``1000 / max_fps`` ms (270 frames/s for the WTS 0614-34A).

Faults are injected on the device-to-host stream, per packet, with the
probabilities of :class:`~.faults.Faults` (:class:`~.faults.FaultInjector`).
The transports are in :mod:`.transports`, touch scripts in :mod:`.scripts`.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from ...data import WTS_0614_34A, SensorSpec
from ..protocol import CMD, STATUS, PacketParser, encode_frame_payload, encode_packet, encode_response
from .faults import FaultInjector, Faults
from .scripts import TouchScript
from .transports import PipeTransport, PtyTransport, SocketTransport, drop_link, new_link, register_url_handler

__all__ = ["WTSEmulator", "FrameSource"]


class FrameSource(Protocol):
    """What the emulator serves frames from: ``frame_at(t_s)`` -> (rows, cols) counts at script time ``t_s`` (s)."""

    def frame_at(self, t_s: float) -> np.ndarray: ...


class WTSEmulator:
    """Device side of the WTS protocol, serving frames from ``source``.

    Args:
        source: a :class:`TouchScript`, any object with ``frame_at(t_s)``, or a
            callable ``source(t_s) -> (rows, cols)`` counts, where ``t_s`` is the
            script time in s (see the module docstring).
        sensor: geometry reported by *get matrix info* (rows, cols, pitch, full scale).
        max_fps: fastest periodic rate, frames/s.
        faults: a :class:`Faults` (None: a clean line).
        seed: seed of the fault injection.
        sensor_type: string answered to *get sensor type*.
        serial_number: u32 answered in *get system info*.
        clock_offset_ms: device clock at start, ms (timestamps are u32 and wrap
            after 2**32 ms, about 49.7 days of uptime).

    Attributes:
        injected: counts of injected faults by name.
        frames_sent: periodic frames sent (including ones later corrupted).
        sent_timestamps: device timestamps (ms) of the periodic frames sent.
        commands: (id, payload) of every valid command received.
        error: the exception that stopped the device thread (a broken source), or None.
    """

    FIRMWARE = 0x1204  # "1.2.0.4"

    def __init__(
        self,
        source: FrameSource | Callable[[float], np.ndarray],
        sensor: SensorSpec = WTS_0614_34A,
        *,
        max_fps: float = 270.0,
        faults: Faults | None = None,
        seed: int = 0,
        sensor_type: str = "WTS0614-34A",
        serial_number: int = 0x0001E240,
        clock_offset_ms: int = 0,
    ) -> None:
        if hasattr(source, "frame_at"):
            self._source: Callable[[float], np.ndarray] = source.frame_at
        elif callable(source):
            self._source = source
        else:
            raise ValueError(
                f"source: expected a TouchScript, an object with frame_at(t) or a callable, got {type(source).__name__}"
            )
        if not isinstance(sensor, SensorSpec):
            raise ValueError(f"sensor: expected a SensorSpec, got {type(sensor).__name__}")
        if not (max_fps > 0):
            raise ValueError(f"max_fps: must be > 0 frames/s, got {max_fps}")
        self.script = source if isinstance(source, TouchScript) else None
        self.sensor = sensor
        self.max_fps = float(max_fps)
        self.faults = faults or Faults()
        self._injector = FaultInjector(self.faults, seed)
        self.sensor_type = sensor_type
        self.serial_number = int(serial_number) & 0xFFFFFFFF
        self._clock_offset_ms = float(int(clock_offset_ms))
        self.frames_sent = 0
        self.sent_timestamps: list[int] = []
        self.commands: list[tuple[int, bytes]] = []
        self.threshold = 0
        self.gain = 1
        self.tag = b"iclap-emulator"
        self._tare = np.zeros(sensor.shape, np.int64)
        self._transport: Any = None
        self._thread: threading.Thread | None = None
        self._running = False
        self._t0 = time.monotonic()
        self._script_origin_ms = 0.0
        self._periodic = False
        self._period_ms = 0.0
        self._k = 0
        self.path: str | None = None
        self.url: str | None = None
        self.error: BaseException | None = None
        self._link_name: str | None = None

    @property
    def injected(self) -> dict[str, int]:
        """Counts of injected faults by name."""
        return self._injector.injected

    # ---------------------------------------------------------------- lifecycle
    def start_pty(self) -> str:
        """Serve on a new pseudo terminal; returns its path (e.g. ``/dev/pts/4``)."""
        t = PtyTransport()
        self.path = t.path
        self._start(t)
        return t.path

    def start_tcp(self, host: str = "127.0.0.1", port: int = 0) -> str:
        """Serve on TCP; returns the pyserial URL ``socket://HOST:PORT`` (port 0: a free one)."""
        t = SocketTransport(host, port)
        self.url = f"socket://{t.address[0]}:{t.address[1]}"
        self._start(t)
        return self.url

    def start_url(self, name: str | None = None) -> str:
        """Serve on an in-process line; returns its pyserial URL ``wtsemu://NAME``."""
        register_url_handler()
        name, link = new_link(name)
        self._link_name = name
        self.url = f"wtsemu://{name}"
        self._start(PipeTransport(link))
        return self.url

    def _start(self, transport) -> None:
        if self._running:
            raise RuntimeError("emulator is already running")
        self._transport = transport
        self._running = True
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._serve, name="wts-emulator", daemon=True)
        self._thread.start()

    def disconnect(self) -> None:
        """Pull the cable: close the line now (the host sees a vanished port)."""
        self._running = False
        if self._transport is not None:
            self._transport.close()

    def stop(self) -> None:
        """Stop serving and close the line."""
        self.disconnect()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        if self._link_name is not None:
            drop_link(self._link_name)

    def wait(self) -> None:
        """Block until the emulator stops (Ctrl-C raises KeyboardInterrupt)."""
        while self._thread is not None and self._thread.is_alive():
            self._thread.join(0.2)

    @property
    def running(self) -> bool:
        return self._running

    def __enter__(self) -> WTSEmulator:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # ---------------------------------------------------------------- device
    def now_ms(self) -> float:
        """Device clock, ms since start (plus ``clock_offset_ms``; not wrapped)."""
        return self._clock_offset_ms + (time.monotonic() - self._t0) * 1000.0

    def _frame(self, t_s: float) -> np.ndarray:
        v = np.asarray(self._source(float(t_s)))
        if v.shape != self.sensor.shape:
            raise ValueError(f"source: returned shape {v.shape}, the sensor is {self.sensor.shape}")
        v = np.clip(v.astype(np.int64) - self._tare, 0, min(self.sensor.full_scale, 65535))
        return v.astype(np.uint16)

    def _serve(self) -> None:
        parser = PacketParser(max_payload=4096)
        try:
            while self._running:
                timeout = 0.05
                if self._periodic:
                    due = self._script_origin_ms + self._k * self._period_ms
                    timeout = max(0.0, min(timeout, (due - self.now_ms()) / 1000.0))
                data = self._transport.read(timeout)
                if data is None:
                    break
                if data:
                    for pkt in parser.feed(data):
                        self._handle(pkt.id, pkt.payload)
                        if not self._running:
                            return
                self._emit_due()
        except OSError:
            pass
        except Exception as exc:  # noqa: BLE001 - a broken frame source: the device "dies"
            self.error = exc
            self._transport.close()
        finally:
            self._running = False

    def _emit_due(self) -> None:
        while self._periodic and self._running:
            rel = self._k * self._period_ms
            if self._script_origin_ms + rel > self.now_ms():
                return
            ts = int(self._script_origin_ms + round(rel)) & 0xFFFFFFFF
            values = self._frame(rel / 1000.0)
            self._k += 1
            self.frames_sent += 1
            self.sent_timestamps.append(ts)
            self._send(encode_packet(CMD.PERIODIC_FRAME, encode_frame_payload(ts, values)), frame=True)

    def _send(self, packet: bytes, *, frame: bool = False) -> None:
        data = self._injector.apply(packet, frame=frame)
        if data is None:  # the injector pulled the cable
            self._running = False
            self._transport.close()
            return
        self._transport.write(data)

    def _reply(self, cmd: int, status: int = 0, params: bytes = b"") -> None:
        self._send(encode_response(cmd, status, params))

    def _script_time_s(self) -> float:
        return (self.now_ms() - self._script_origin_ms) / 1000.0

    def _handle(self, cmd: int, payload: bytes) -> None:
        self.commands.append((cmd, payload))
        S = STATUS
        n = len(payload)

        def expect(size: int) -> bool:
            if n == size:
                return True
            self._reply(
                cmd,
                S["NO_PARAM_EXPECTED"]
                if size == 0
                else (S["NOT_ENOUGH_PARAMS"] if n < size else S["CMD_FORMAT_ERROR"]),
            )
            return False

        spec = self.sensor
        if cmd == CMD.LOOP:
            self._reply(cmd, 0, payload)
        elif cmd == CMD.READ_FRAME:
            if not expect(1):
                return
            if payload[0] & 1:
                self._reply(cmd, S["FEATURE_NOT_SUPPORTED"])
                return
            ts = int(self.now_ms()) & 0xFFFFFFFF
            self._reply(cmd, 0, encode_frame_payload(ts, self._frame(self._script_time_s())))
        elif cmd == CMD.START_PERIODIC:
            if not expect(3):
                return
            flags, interval = struct.unpack("<BH", payload)
            if self._periodic:
                self._reply(cmd, S["ALREADY_RUNNING"])
                return
            if flags & 1:
                self._reply(cmd, S["FEATURE_NOT_SUPPORTED"])
                return
            self._reply(cmd, 0)
            self._period_ms = max(float(interval), 1000.0 / self.max_fps)
            self._script_origin_ms = float(int(self.now_ms()))
            self._k = 0
            self._periodic = True
        elif cmd == CMD.STOP_PERIODIC:
            if not expect(0):
                return
            self._periodic = False
            self._reply(cmd, 0)
        elif cmd == CMD.TARE:
            if n:
                self._reply(cmd, S["NO_PARAM_EXPECTED"])
                return
            self._tare = np.zeros(spec.shape, np.int64)
            self._tare = self._frame(self._script_time_s()).astype(np.int64)
            self._reply(cmd, 0)
        elif cmd == CMD.MATRIX_INFO:
            if not expect(0):
                return
            cw, ch = (int(round(p * 100)) for p in spec.pitch_mm)
            self._reply(cmd, 0, struct.pack("<5H", spec.cols, spec.rows, cw, ch, spec.full_scale))
        elif cmd == CMD.SET_THRESHOLD:
            if expect(2):
                self.threshold = struct.unpack("<H", payload)[0]
                self._reply(cmd, 0)
        elif cmd == CMD.GET_THRESHOLD:
            if expect(0):
                self._reply(cmd, 0, struct.pack("<H", self.threshold))
        elif cmd == CMD.SET_GAIN:
            if expect(1):
                self.gain = payload[0]
                self._reply(cmd, 0)
        elif cmd == CMD.GET_GAIN:
            if expect(0):
                self._reply(cmd, 0, bytes([self.gain]))
        elif cmd == CMD.SENSOR_TYPE:
            if expect(0):
                self._reply(cmd, 0, self.sensor_type.encode("ascii") + b"\0")
        elif cmd == CMD.TEMPERATURE:
            if expect(0):
                self._reply(cmd, 0, struct.pack("<h", 253))
        elif cmd == CMD.SYSTEM_INFO:
            if expect(0):
                self._reply(cmd, 0, struct.pack("<BBHI", 4, 2, self.FIRMWARE, self.serial_number))
        elif cmd == CMD.SET_TAG:
            self.tag = bytes(payload)
            self._reply(cmd, 0)
        elif cmd == CMD.GET_TAG:
            if expect(0):
                self._reply(cmd, 0, self.tag)
        else:
            self._reply(cmd, S["CMD_UNKNOWN"])
