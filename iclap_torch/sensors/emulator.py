"""A device-side WTS emulator: the same bytes as a real sensor, from any frame source.

Transports:

* a pseudo terminal (``WTSEmulator.start_pty()`` returns ``/dev/pts/N``), usable
  by any program that opens a serial port (``iclap record --sensor /dev/pts/N``);
* TCP (``start_tcp()`` returns ``socket://127.0.0.1:PORT``, pyserial's own URL);
* an in-process pyserial URL ``wtsemu://NAME`` (``start_url()``): this package
  registers itself in ``serial.protocol_handler_packages``, so
  ``serial.serial_for_url("wtsemu://NAME")`` (and ``WTSSensor("wtsemu://NAME")``)
  open a thread-safe byte pipe to the emulator living in the same process.

Time: the device clock counts ms from ``start``. Frame sources are evaluated
at the *script time* ``t`` (s): the time since the last *start periodic*
command (since the emulator start before any). Periodic frame ``k`` carries
the device timestamp ``start + round(k * period_ms)`` and the source's frame
at ``t = k * period_ms / 1000``; the period is the requested interval, at
least ``1000 / max_fps`` ms (270 frames/s for the WTS 0614-34A).

Faults are injected on the device-to-host stream, per packet, with the
probabilities of :class:`Faults`.
"""

from __future__ import annotations

import itertools
import os
import random
import select
import socket
import struct
import threading
import time
import tty
from dataclasses import dataclass, fields
from typing import Callable

import numpy as np

from ..data import WTS_0614_34A, Exploration, SensorSpec
from .protocol import CMD, STATUS, PacketParser, encode_frame_payload, encode_packet, encode_response

__all__ = ["Faults", "TouchScript", "WTSEmulator", "lookup_link"]


# --------------------------------------------------------------------------- faults
@dataclass
class Faults:
    """Fault injection on the device-to-host byte stream (probabilities per packet).

    Attributes:
        bit_flip: flip one random bit of the packet.
        drop: delete 1..3 random bytes of the packet.
        garbage: send a burst of 1..``garbage_max`` random bytes before the packet.
        stall: pause ``stall_s`` seconds before sending the packet.
        disconnect: pull the cable (close the line) instead of sending the packet.
        disconnect_after: pull the cable after this many packets (None: never).
        stall_s: length of a stall, s.
        garbage_max: longest garbage burst, bytes.
        frames_only: inject only into periodic frame packets (command answers clean).
    """

    bit_flip: float = 0.0
    drop: float = 0.0
    garbage: float = 0.0
    stall: float = 0.0
    disconnect: float = 0.0
    disconnect_after: int | None = None
    stall_s: float = 0.2
    garbage_max: int = 64
    frames_only: bool = False

    def __post_init__(self) -> None:
        for name in ("bit_flip", "drop", "garbage", "stall", "disconnect"):
            p = getattr(self, name)
            if not (0.0 <= float(p) <= 1.0):
                raise ValueError(f"faults.{name}: a probability in [0, 1] is expected, got {p!r}")
        if self.stall_s < 0:
            raise ValueError(f"faults.stall_s: must be >= 0 s, got {self.stall_s}")
        if self.garbage_max < 1:
            raise ValueError(f"faults.garbage_max: must be >= 1 byte, got {self.garbage_max}")

    @classmethod
    def parse(cls, spec: str | None) -> "Faults":
        """From ``"bit_flip=0.01,drop=0.01,stall=0.001,stall_s=0.3"`` (empty: no faults)."""
        kwargs = {}
        names = {f.name: f.type for f in fields(cls)}
        for item in filter(None, (s.strip() for s in (spec or "").split(","))):
            key, _, val = item.partition("=")
            key = key.strip()
            if key not in names:
                raise ValueError(f"faults: unknown fault {key!r}; known: {sorted(names)}")
            if key == "frames_only":
                kwargs[key] = val.strip().lower() in ("1", "true", "yes", "")
            elif key in ("disconnect_after", "garbage_max"):
                kwargs[key] = int(val)
            else:
                kwargs[key] = float(val)
        return cls(**kwargs)


# --------------------------------------------------------------------------- script
class TouchScript:
    """One exploration played as a live touch sequence (a frame source with poses).

    Timeline in steps of ``step_ms``: ``lead_steps`` idle (baseline) frames,
    then for every reading: ramp frames ``baseline + floor(f * (reading -
    baseline)^+)`` for ``f`` in ``ramp``, the reading itself, the ramp back,
    and ``gap_steps`` idle frames. Ramp frames carry strictly less load than
    the reading, so ``segment_contacts(frames, baseline, mode="peak")``
    returns exactly the stored readings (any threshold the readings pass),
    provided the stream is sampled at least once per step. The pad stays at
    the reading's position during a press and moves linearly between presses.

    Args:
        exploration: the readings (frames (T, rows, cols) counts, positions (T, 3) mm).
        step_ms: duration of one step, ms (200: the paper's 5 frames/s).
        lead_steps: idle steps before the first touch (>= the recorder's baseline frames + 1).
        ramp: fractions in (0, 1) of the ramp-up frames.
        gap_steps: idle steps after each touch (>= 1).
        noise_counts: idle frames get uniform integer noise in [0, noise_counts]
            (keep it below the contact threshold).
        seed: seed of that noise.
    """

    def __init__(
        self,
        exploration: Exploration,
        *,
        step_ms: int = 200,
        lead_steps: int = 8,
        ramp: tuple[float, ...] = (0.35, 0.7),
        gap_steps: int = 3,
        noise_counts: int = 0,
        seed: int = 0,
    ) -> None:
        if not isinstance(exploration, Exploration):
            raise ValueError(f"exploration: expected an Exploration, got {type(exploration).__name__}")
        if int(step_ms) < 1:
            raise ValueError(f"step_ms: must be >= 1 ms, got {step_ms}")
        if int(lead_steps) < 1 or int(gap_steps) < 1:
            raise ValueError(f"lead_steps and gap_steps: must be >= 1, got {lead_steps}, {gap_steps}")
        if any(not (0.0 < float(f) < 1.0) for f in ramp):
            raise ValueError(f"ramp: fractions must be in (0, 1), got {ramp!r}")
        if int(noise_counts) < 0:
            raise ValueError(f"noise_counts: must be >= 0, got {noise_counts}")
        self.exploration = exploration
        self.step_ms = int(step_ms)
        T, rows, cols = exploration.frames.shape
        base = np.zeros((rows, cols), np.int64) if exploration.baseline is None else exploration.baseline.astype(np.int64)
        self.baseline = base.astype(np.uint16)
        rng = np.random.default_rng(seed)
        frames, owner, steps = [], [], []

        def idle() -> np.ndarray:
            if noise_counts:
                return np.clip(base + rng.integers(0, int(noise_counts) + 1, base.shape), 0, 65535).astype(np.uint16)
            return base.astype(np.uint16)

        for _ in range(int(lead_steps)):
            frames.append(idle())
            owner.append(-1)
        ramp = sorted(float(f) for f in ramp)
        for i in range(T):
            r = exploration.frames[i].astype(np.int64)
            up = np.clip(r - base, 0, None)
            ramp_frames = [(base + np.floor(f * up).astype(np.int64)).astype(np.uint16) for f in ramp]
            for fr in ramp_frames:
                frames.append(fr)
                owner.append(i)
            steps.append(len(frames))
            frames.append(exploration.frames[i].copy())
            owner.append(i)
            for fr in reversed(ramp_frames):
                frames.append(fr)
                owner.append(i)
            for _ in range(int(gap_steps)):
                frames.append(idle())
                owner.append(-1)
        self.frames = np.stack(frames).astype(np.uint16)
        self.reading_steps = np.asarray(steps, dtype=np.int64)
        owner = np.asarray(owner)
        # poses per step: reading position during a press, linear between presses
        N = len(frames)
        pos = np.zeros((N, 3))
        quat = None if exploration.orientations is None else np.zeros((N, 4))
        press = np.flatnonzero(owner >= 0)
        if T:
            for k in range(N):
                if owner[k] >= 0:
                    j = owner[k]
                    pos[k] = exploration.positions[j]
                    if quat is not None:
                        quat[k] = exploration.orientations[j]
                    continue
                nxt = press[press > k]
                prv = press[press < k]
                if len(prv) == 0:
                    j = owner[nxt[0]]
                    pos[k] = exploration.positions[j]
                    if quat is not None:
                        quat[k] = exploration.orientations[j]
                elif len(nxt) == 0:
                    j = owner[prv[-1]]
                    pos[k] = exploration.positions[j]
                    if quat is not None:
                        quat[k] = exploration.orientations[j]
                else:
                    a, b = prv[-1], nxt[0]
                    w = (k - a) / (b - a)
                    pos[k] = (1 - w) * exploration.positions[owner[a]] + w * exploration.positions[owner[b]]
                    if quat is not None:
                        quat[k] = exploration.orientations[owner[a] if w < 0.5 else owner[b]]
        self.positions = pos
        self.orientations = quat

    @property
    def num_steps(self) -> int:
        return int(self.frames.shape[0])

    @property
    def duration_s(self) -> float:
        """Length of the scripted sequence, s (idle baseline frames afterwards)."""
        return self.num_steps * self.step_ms / 1000.0

    @property
    def reading_times(self) -> np.ndarray:
        """(T,) script time of each reading's peak frame, s."""
        return self.reading_steps * self.step_ms / 1000.0

    def step_index(self, t_s) -> np.ndarray:
        """Step index of script times ``t_s`` (any shape, s), clamped to the script."""
        t = np.asarray(t_s, dtype=np.float64)
        k = np.floor(t * 1000.0 / self.step_ms + 1e-6).astype(np.int64)
        return np.clip(k, 0, self.num_steps - 1)

    def frame_at(self, t_s: float) -> np.ndarray:
        """(rows, cols) uint16 frame at script time ``t_s`` (s); idle after the end."""
        if t_s * 1000.0 >= self.num_steps * self.step_ms:
            return self.baseline
        return self.frames[int(self.step_index(t_s))]

    __call__ = frame_at

    def poses_at(self, timestamps) -> tuple[np.ndarray, np.ndarray | None]:
        """Poses at script times: ((T, 3) mm, (T, 4) (w, x, y, z) or None)."""
        k = self.step_index(np.asarray(timestamps, dtype=np.float64).reshape(-1))
        return self.positions[k].copy(), None if self.orientations is None else self.orientations[k].copy()

    def write_pose_csv(self, path, sample_ms: int = 10) -> None:
        """Write the pose timeline as a plain ``t,x,y,z[,qw,qx,qy,qz]`` CSV (s since
        the start of acquisition, mm), sampled every ``sample_ms`` ms (piecewise constant)."""
        t = np.arange(0, self.num_steps * self.step_ms, max(1, int(sample_ms))) / 1000.0
        p, q = self.poses_at(t)
        header = "t,x,y,z" + (",qw,qx,qy,qz" if q is not None else "")
        cols = [t[:, None], p] + ([q] if q is not None else [])
        data = np.concatenate(cols, axis=1)
        tmp = f"{path}.tmp"
        np.savetxt(tmp, data, delimiter=",", header=header, comments="", fmt="%.17g")
        os.replace(tmp, path)


# --------------------------------------------------------------------------- transports
class _Pipe:
    """A one-directional thread-safe byte pipe."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.cond = threading.Condition()
        self.closed = False

    def write(self, data: bytes) -> None:
        with self.cond:
            if self.closed:
                raise OSError("pipe closed")
            self.buf += data
            self.cond.notify_all()

    def read(self, size: int, timeout: float | None, *, at_least: int = 1) -> bytes:
        """Up to ``size`` bytes; waits for ``at_least`` bytes, closing or the timeout."""
        end = None if timeout is None else time.monotonic() + timeout
        with self.cond:
            while len(self.buf) < at_least and not self.closed:
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    break
                self.cond.wait(left)
            out = bytes(self.buf[:size])
            del self.buf[:size]
            return out

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify_all()


class _Link:
    """Both directions of an in-process line: ``to_host`` and ``to_device``."""

    def __init__(self) -> None:
        self.to_host = _Pipe()
        self.to_device = _Pipe()

    @property
    def closed(self) -> bool:
        return self.to_host.closed

    def close(self) -> None:
        self.to_host.close()
        self.to_device.close()


_LINKS: dict[str, _Link] = {}
_LINKS_LOCK = threading.Lock()
_NAMES = itertools.count()


def lookup_link(name: str) -> _Link:
    """The in-process line of a running emulator (used by the ``wtsemu://`` URL handler)."""
    with _LINKS_LOCK:
        link = _LINKS.get(name)
    if link is None:
        raise KeyError(name)
    return link


class _PipeTransport:
    def __init__(self, link: _Link) -> None:
        self.link = link

    def read(self, timeout: float) -> bytes | None:
        if self.link.to_device.closed:
            return None
        return self.link.to_device.read(65536, timeout)

    def write(self, data: bytes) -> None:
        self.link.to_host.write(data)

    def close(self) -> None:
        self.link.close()


class _PtyTransport:
    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.closed = False
        self._lock = threading.Lock()

    def read(self, timeout: float) -> bytes | None:
        if self.closed:
            return None
        try:
            r, _, _ = select.select([self.master], [], [], max(0.0, timeout))
            if not r:
                return b""
            return os.read(self.master, 65536)
        except OSError:
            return None if self.closed else b""

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            if self.closed:
                raise OSError("pty closed")
            _, w, _ = select.select([], [self.master], [], 0.1)
            if not w:
                continue
            n = os.write(self.master, view)
            view = view[n:]

    def close(self) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
            for fd in (self.master, self.slave):
                try:
                    os.close(fd)
                except OSError:
                    pass


class _SocketTransport:
    """A TCP server for pyserial's ``socket://HOST:PORT`` (one host at a time, reconnects allowed)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind((host, int(port)))
        self.srv.listen(1)
        self.address = self.srv.getsockname()
        self.conn: socket.socket | None = None
        self.closed = False

    def read(self, timeout: float) -> bytes | None:
        if self.closed:
            return None
        try:
            if self.conn is None:
                r, _, _ = select.select([self.srv], [], [], max(0.0, timeout))
                if r:
                    self.conn, _ = self.srv.accept()
                    self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return b""
            r, _, _ = select.select([self.conn], [], [], max(0.0, timeout))
            if not r:
                return b""
            data = self.conn.recv(65536)
            if not data:  # the host closed its end; wait for the next one
                self.conn.close()
                self.conn = None
            return data
        except OSError:
            return None if self.closed else b""

    def write(self, data: bytes) -> None:
        if self.closed:
            raise OSError("socket closed")
        if self.conn is not None:
            self.conn.sendall(data)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for sock in (self.conn, self.srv):
            if sock is not None:
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                sock.close()


# --------------------------------------------------------------------------- emulator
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
        source,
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
            raise ValueError(f"source: expected a TouchScript, an object with frame_at(t) or a callable, got {type(source).__name__}")
        if not isinstance(sensor, SensorSpec):
            raise ValueError(f"sensor: expected a SensorSpec, got {type(sensor).__name__}")
        if not (max_fps > 0):
            raise ValueError(f"max_fps: must be > 0 frames/s, got {max_fps}")
        self.script = source if isinstance(source, TouchScript) else None
        self.sensor = sensor
        self.max_fps = float(max_fps)
        self.faults = faults or Faults()
        self._rng = random.Random(seed)
        self.sensor_type = sensor_type
        self.serial_number = int(serial_number) & 0xFFFFFFFF
        self._clock_offset_ms = float(int(clock_offset_ms))
        self.injected = {"bit_flip": 0, "drop": 0, "garbage": 0, "stall": 0, "disconnect": 0}
        self.frames_sent = 0
        self.sent_timestamps: list[int] = []
        self.commands: list[tuple[int, bytes]] = []
        self.threshold = 0
        self.gain = 1
        self.tag = b"iclap-emulator"
        self._tare = np.zeros(sensor.shape, np.int64)
        self._transport = None
        self._thread: threading.Thread | None = None
        self._running = False
        self._t0 = time.monotonic()
        self._script_origin_ms = 0.0
        self._periodic = False
        self._period_ms = 0.0
        self._k = 0
        self._packets_out = 0
        self.path: str | None = None
        self.url: str | None = None
        self.error: BaseException | None = None
        self._link_name: str | None = None

    # ---------------------------------------------------------------- lifecycle
    def start_pty(self) -> str:
        """Serve on a new pseudo terminal; returns its path (e.g. ``/dev/pts/4``)."""
        t = _PtyTransport()
        self.path = t.path
        self._start(t)
        return t.path

    def start_tcp(self, host: str = "127.0.0.1", port: int = 0) -> str:
        """Serve on TCP; returns the pyserial URL ``socket://HOST:PORT`` (port 0: a free one)."""
        t = _SocketTransport(host, port)
        self.url = f"socket://{t.address[0]}:{t.address[1]}"
        self._start(t)
        return self.url

    def start_url(self, name: str | None = None) -> str:
        """Serve on an in-process line; returns its pyserial URL ``wtsemu://NAME``."""
        from . import _register_url_handler

        _register_url_handler()
        name = name or f"emu{next(_NAMES)}"
        link = _Link()
        with _LINKS_LOCK:
            if name in _LINKS:
                raise ValueError(f"name: an emulator line {name!r} already exists")
            _LINKS[name] = link
        self._link_name = name
        self.url = f"wtsemu://{name}"
        self._start(_PipeTransport(link))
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
            with _LINKS_LOCK:
                _LINKS.pop(self._link_name, None)

    def wait(self) -> None:
        """Block until the emulator stops (Ctrl-C raises KeyboardInterrupt)."""
        while self._thread is not None and self._thread.is_alive():
            self._thread.join(0.2)

    @property
    def running(self) -> bool:
        return self._running

    def __enter__(self) -> "WTSEmulator":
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
        f = self.faults
        rng = self._rng
        data = bytearray(packet)
        self._packets_out += 1
        if frame or not f.frames_only:
            if (f.disconnect_after is not None and self._packets_out > f.disconnect_after) or (
                f.disconnect and rng.random() < f.disconnect
            ):
                self.injected["disconnect"] += 1
                self._running = False
                self._transport.close()
                return
            if f.stall and rng.random() < f.stall:
                self.injected["stall"] += 1
                time.sleep(f.stall_s)
            if f.bit_flip and rng.random() < f.bit_flip:
                self.injected["bit_flip"] += 1
                i = rng.randrange(len(data))
                data[i] ^= 1 << rng.randrange(8)
            if f.drop and rng.random() < f.drop:
                self.injected["drop"] += 1
                for _ in range(rng.randint(1, min(3, len(data) - 1))):
                    del data[rng.randrange(len(data))]
            if f.garbage and rng.random() < f.garbage:
                self.injected["garbage"] += 1
                burst = bytes(rng.randrange(256) for _ in range(rng.randint(1, f.garbage_max)))
                data = bytearray(burst) + data
        self._transport.write(bytes(data))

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
            self._reply(cmd, S["NO_PARAM_EXPECTED"] if size == 0 else (S["NOT_ENOUGH_PARAMS"] if n < size else S["CMD_FORMAT_ERROR"]))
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
