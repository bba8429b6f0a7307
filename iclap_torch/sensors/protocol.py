"""The Weiss WTS serial protocol, byte layer only (no I/O).

Packet framing, both directions (every multi-byte field little-endian)::

    AA AA AA | id (u8) | size (u16) | payload (size bytes) | crc (u16)

The CRC-16 runs over preamble + id + size + payload with initial value
0xFFFF and no final XOR; its table is the MSB-first table of polynomial
0x1021 but the update is the LSB-first form
``crc = table[(crc ^ byte) & 0xFF] ^ (crc >> 8)``. Running it over a whole
packet including its CRC gives 0.

:class:`PacketParser` finds packets in an arbitrary byte stream by scanning
for the preamble; it never raises on any input, drops packets whose CRC is
wrong (counting them) and re-synchronises after garbage or lost bytes: after
a bad CRC it rescans from the byte after the failed preamble, and while a
candidate packet is incomplete, a complete CRC-valid packet found later in
the buffer wins (so a corrupted size field cannot hide the packets behind
it). A packet whose payload itself contains a whole valid packet could be
cut that way; WTS frames and answers do not.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

__all__ = [
    "PREAMBLE",
    "CMD",
    "STATUS_NAMES",
    "crc16",
    "encode_packet",
    "encode_response",
    "encode_frame_payload",
    "decode_frame_payload",
    "Packet",
    "ParserStats",
    "PacketParser",
    "status_name",
]

PREAMBLE = b"\xaa\xaa\xaa"
HEADER_SIZE = 6  # preamble + id + size
OVERHEAD = 8  # header + crc


class CMD:
    """Command ids of the WTS protocol (see docs/recording.md)."""

    PERIODIC_FRAME = 0x00
    LOOP = 0x06
    READ_FRAME = 0x20
    START_PERIODIC = 0x21
    STOP_PERIODIC = 0x22
    TARE = 0x23
    MATRIX_INFO = 0x30
    SET_THRESHOLD = 0x34
    GET_THRESHOLD = 0x35
    SET_GAIN = 0x36
    GET_GAIN = 0x37
    SENSOR_TYPE = 0x38
    TEMPERATURE = 0x46
    SYSTEM_INFO = 0x50
    SET_TAG = 0x51
    GET_TAG = 0x52


STATUS_NAMES = (
    "SUCCESS", "NOT_AVAILABLE", "NO_SENSOR", "NOT_INITIALIZED", "ALREADY_RUNNING",
    "FEATURE_NOT_SUPPORTED", "INCONSISTENT_DATA", "TIMEOUT", "READ_ERROR", "WRITE_ERROR",
    "INSUFFICIENT_RESOURCES", "CHECKSUM_ERROR", "NO_PARAM_EXPECTED", "NOT_ENOUGH_PARAMS",
    "CMD_UNKNOWN", "CMD_FORMAT_ERROR", "ACCESS_DENIED", "ALREADY_OPEN", "CMD_FAILED",
    "CMD_ABORTED", "INVALID_HANDLE", "NOT_FOUND", "NOT_OPEN", "IO_ERROR", "INVALID_PARAMETER",
    "INDEX_OUT_OF_BOUNDS", "CMD_PENDING", "OVERRUN", "RANGE_ERROR", "AXIS_BLOCKED", "FILE_EXISTS",
)  # fmt: skip
STATUS = {name: code for code, name in enumerate(STATUS_NAMES)}


def status_name(code: int) -> str:
    """Name of a WTS status code, e.g. 5 -> ``"FEATURE_NOT_SUPPORTED"`` (``"UNKNOWN_STATUS_<n>"`` if unknown)."""
    return STATUS_NAMES[code] if 0 <= code < len(STATUS_NAMES) else f"UNKNOWN_STATUS_{code}"


def _make_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_TABLE = _make_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """WTS CRC-16 of ``data`` (see module docstring), continuing from ``crc``.

    Returns an int in 0..0xFFFF; ``crc16(b"123456789") == 0x6EB4``. ``crc``: the running value, 0..0xFFFF.
    """
    if isinstance(crc, bool) or not isinstance(crc, int) or not 0 <= crc <= 0xFFFF:
        raise ValueError(f"crc: expected an integer in 0..0xFFFF, got {crc!r}")
    table = _TABLE
    for b in bytes(data):
        crc = table[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc


def encode_packet(packet_id: int, payload: bytes = b"") -> bytes:
    """A whole packet: preamble, id, u16 size, payload, u16 CRC (little-endian).

    Args:
        packet_id: command / packet id, 0..255.
        payload: 0..65535 payload bytes.
    """
    if not 0 <= int(packet_id) <= 0xFF:
        raise ValueError(f"packet_id: must be 0..255, got {packet_id}")
    payload = bytes(payload)
    if len(payload) > 0xFFFF:
        raise ValueError(f"payload: at most 65535 bytes, got {len(payload)}")
    body = PREAMBLE + struct.pack("<BH", int(packet_id), len(payload)) + payload
    return body + struct.pack("<H", crc16(body))


def encode_response(packet_id: int, status: int = 0, params: bytes = b"") -> bytes:
    """A device response packet: id, payload = u16 status + ``params``."""
    return encode_packet(packet_id, struct.pack("<H", int(status)) + bytes(params))


def encode_frame_payload(timestamp_ms: int, values: np.ndarray, flags: int = 0) -> bytes:
    """Frame parameters: u32 timestamp (ms), u8 flags, rows*cols u16 values row-major.

    Args:
        timestamp_ms: device time in ms (taken modulo 2**32, as the device's counter wraps).
        values: (rows, cols) integer counts, 0..65535 (integral floats accepted; anything else raises
            ValueError rather than being wrapped or truncated).
        flags: 0..255.
    """
    v = np.asarray(values)
    if v.ndim != 2:
        raise ValueError(f"values: expected shape (rows, cols), got {v.shape}")
    if v.dtype.kind not in "iub" and not (v.dtype.kind == "f" and np.isfinite(v).all() and (v == np.round(v)).all()):
        raise ValueError(f"values: expected integer counts, got dtype {v.dtype} with non-integral or non-finite values")
    if v.size and (v.min() < 0 or v.max() > 0xFFFF):
        raise ValueError(f"values: counts must lie in 0..65535, got {v.min()}..{v.max()}")
    if isinstance(flags, bool) or not isinstance(flags, (int, np.integer)) or not 0 <= int(flags) <= 0xFF:
        raise ValueError(f"flags: expected an integer in 0..255, got {flags!r}")
    return struct.pack("<IB", int(timestamp_ms) & 0xFFFFFFFF, int(flags)) + v.astype("<u2").tobytes()


def decode_frame_payload(params: bytes, rows: int, cols: int) -> tuple[int, int, np.ndarray]:
    """Inverse of :func:`encode_frame_payload`.

    Returns:
        (timestamp_ms, flags, values (rows, cols) uint16). Raises ValueError if
        the length does not match rows*cols.
    """
    n = 5 + 2 * rows * cols
    if len(params) != n:
        raise ValueError(f"params: a {rows}x{cols} frame needs {n} bytes, got {len(params)}")
    ts, flags = struct.unpack_from("<IB", params, 0)
    values = np.frombuffer(params, dtype="<u2", offset=5, count=rows * cols).astype(np.uint16).reshape(rows, cols)
    return ts, flags, values


class Packet(NamedTuple):
    """One received packet: ``id`` (u8) and ``payload`` bytes (CRC already checked)."""

    id: int
    payload: bytes


@dataclass
class ParserStats:
    """Counters of a :class:`PacketParser`.

    Attributes:
        bytes: bytes fed.
        packets: packets with a valid CRC returned.
        crc_errors: candidate packets dropped for a bad CRC.
        resyncs: times the parser skipped bytes to find the next preamble
            (garbage, lost bytes, impossible size fields, expired fragments).
        discarded_bytes: bytes skipped while re-synchronising.
    """

    bytes: int = 0
    packets: int = 0
    crc_errors: int = 0
    resyncs: int = 0
    discarded_bytes: int = 0

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class PacketParser:
    """Incremental packet finder; ``feed(data) -> list[Packet]`` never raises.

    Args:
        max_payload: largest payload size accepted; a header announcing more is
            treated as garbage (so a corrupted size field cannot stall the
            stream for long).
    """

    def __init__(self, max_payload: int = 4096) -> None:
        if int(max_payload) < 0 or int(max_payload) > 0xFFFF:
            raise ValueError(f"max_payload: must be 0..65535, got {max_payload}")
        self.max_payload = int(max_payload)
        self.stats = ParserStats()
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a packet."""
        return len(self._buf)

    def _skip(self, n: int) -> None:
        del self._buf[:n]
        self.stats.resyncs += 1
        self.stats.discarded_bytes += n

    def feed(self, data: bytes | bytearray | memoryview = b"") -> list[Packet]:
        """Add received bytes; return the complete packets found, in order."""
        try:
            data = bytes(data)
        except Exception:  # noqa: BLE001 - never raise from the byte layer
            return []
        self.stats.bytes += len(data)
        buf = self._buf
        buf += data
        out: list[Packet] = []
        while buf:
            i = buf.find(PREAMBLE)
            if i < 0:
                # keep a possible preamble start (up to two trailing AA bytes)
                keep = 0
                while keep < 2 and keep < len(buf) and buf[len(buf) - 1 - keep] == 0xAA:
                    keep += 1
                if len(buf) > keep:
                    self._skip(len(buf) - keep)
                break
            if i > 0:
                self._skip(i)
            if len(buf) < HEADER_SIZE:
                break
            size = buf[4] | (buf[5] << 8)
            if size > self.max_payload:
                self._skip(1)
                continue
            total = OVERHEAD + size
            if len(buf) < total:
                # A false preamble (garbage, a corrupted size) could hold back real
                # packets behind it: a complete CRC-valid packet later in the buffer wins.
                j = self._valid_packet_after(1)
                if j is None:
                    break
                self._skip(j)
                continue
            if crc16(memoryview(buf)[:total]) != 0:
                self.stats.crc_errors += 1
                self._skip(1)  # rescan from the next byte: a real packet may start inside
                continue
            out.append(Packet(buf[3], bytes(buf[HEADER_SIZE : HEADER_SIZE + size])))
            self.stats.packets += 1
            del buf[:total]
        return out

    def _valid_packet_after(self, start: int) -> int | None:
        buf = self._buf
        j = buf.find(PREAMBLE, start)
        while j >= 0:
            if len(buf) - j < HEADER_SIZE:
                return None
            size = buf[j + 4] | (buf[j + 5] << 8)
            total = OVERHEAD + size
            if size <= self.max_payload and len(buf) - j >= total and crc16(memoryview(buf)[j : j + total]) == 0:
                return j
            j = buf.find(PREAMBLE, j + 1)
        return None

    def expire(self) -> list[Packet]:
        """The line went idle: the held-back fragment will never complete.

        Drops it one byte at a time, rescanning for packets that started inside
        it (a corrupted size field can hide real packets). Returns those.
        """
        out: list[Packet] = []
        while len(self._buf) >= len(PREAMBLE) and self._buf.startswith(PREAMBLE):
            self._skip(1)
            out += self.feed(b"")
        return out

    def reset(self) -> None:
        """Forget held-back bytes (counters are kept)."""
        self._buf.clear()
