"""WTS protocol byte layer: CRC, framing test vectors, the resynchronising parser (fuzzed)."""

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iclap_torch.sensors.protocol import (
    PREAMBLE,
    PacketParser,
    crc16,
    decode_frame_payload,
    encode_frame_payload,
    encode_packet,
    encode_response,
    status_name,
)

# whole packets from docs/WTS-PROTOCOL.md
VECTORS = [
    (0x20, b"\x00", "AA AA AA 20 01 00 00 8F 83"),
    (0x22, b"", "AA AA AA 22 00 00 0E 76"),
    (0x30, b"", "AA AA AA 30 00 00 CA CF"),
    (0x38, b"", "AA AA AA 38 00 00 EA CF"),
    (0x50, b"", "AA AA AA 50 00 00 DB 87"),
    (0x21, b"\x00\x00\x00", "AA AA AA 21 03 00 00 00 00 F5 5C"),
    (0x06, b"", "AA AA AA 06 00 00 97 26"),
]


def naive_crc(data: bytes) -> int:
    """Bit-by-bit reference: table entry of the MSB-first 0x1021 table computed on the fly."""
    crc = 0xFFFF
    for b in data:
        t = ((crc ^ b) & 0xFF) << 8
        for _ in range(8):
            t = ((t << 1) ^ 0x1021) & 0xFFFF if t & 0x8000 else (t << 1) & 0xFFFF
        crc = t ^ (crc >> 8)
    return crc


def test_crc_known_answers():
    assert crc16(PREAMBLE) == 0x50F5
    assert crc16(b"123456789") == 0x6EB4
    assert crc16(b"") == 0xFFFF


@given(st.binary(max_size=300))
@settings(max_examples=200, deadline=None)
def test_crc_matches_naive_and_packet_residue_is_zero(data):
    assert crc16(data) == naive_crc(data)
    assert crc16(encode_packet(0x42, data)) == 0


@pytest.mark.parametrize("pid,payload,hexstr", VECTORS)
def test_packet_vectors(pid, payload, hexstr):
    expected = bytes.fromhex(hexstr)
    assert encode_packet(pid, payload) == expected
    assert crc16(expected) == 0
    (pkt,) = PacketParser().feed(expected)
    assert pkt.id == pid and pkt.payload == payload


def test_frame_sizes_on_the_wire_and_little_endian_row_major():
    values = np.arange(84, dtype=np.uint16).reshape(14, 6) * 41
    periodic = encode_packet(0x00, encode_frame_payload(123456, values))
    single = encode_response(0x20, 0, encode_frame_payload(123456, values))
    assert len(periodic) == 181 and len(single) == 183
    # value k at row k // 6, column k % 6, little-endian u16 after ts (u32) and flags (u8)
    k = 6 * 3 + 4
    off = 6 + 4 + 1 + 2 * k
    assert struct.unpack_from("<H", periodic, off)[0] == values[3, 4]
    ts, flags, back = decode_frame_payload(periodic[6:-2], 14, 6)
    assert ts == 123456 and flags == 0 and np.array_equal(back, values)
    with pytest.raises(ValueError, match="params"):
        decode_frame_payload(periodic[6:-3], 14, 6)


def test_status_names():
    assert status_name(0) == "SUCCESS"
    assert status_name(5) == "FEATURE_NOT_SUPPORTED"
    assert status_name(30) == "FILE_EXISTS"
    assert status_name(99) == "UNKNOWN_STATUS_99"


def test_encode_bad_arguments():
    with pytest.raises(ValueError, match="packet_id"):
        encode_packet(256)
    with pytest.raises(ValueError, match="payload"):
        encode_packet(1, bytes(70000))
    with pytest.raises(ValueError, match="max_payload"):
        PacketParser(max_payload=-1)


def test_parser_bad_crc_dropped_and_counted_then_next_packet_found():
    good = encode_packet(0x30, b"\x00\x00hello")
    bad = bytearray(encode_packet(0x31, b"\x00\x00world"))
    bad[8] ^= 0x10
    p = PacketParser()
    out = p.feed(bytes(bad) + good)
    assert [(x.id, x.payload) for x in out] == [(0x30, b"\x00\x00hello")]
    assert p.stats.crc_errors == 1 and p.stats.packets == 1


def test_parser_resyncs_after_garbage_and_lost_bytes():
    a, b, c = (encode_packet(i, bytes([i]) * 10) for i in (1, 2, 3))
    broken = b[:5] + b[7:]  # two bytes lost inside packet 2
    p = PacketParser()
    out = p.feed(b"\x01\xaa\xaa\x55garbage" + a + broken + b"\xaa" + c)
    out += p.expire()
    assert [x.id for x in out] == [1, 3]
    assert p.stats.resyncs >= 1 and p.stats.discarded_bytes > 0


def test_parser_split_feeds_and_preamble_runs():
    pkts = [encode_packet(i, bytes(range(i))) for i in range(0, 40, 7)]
    stream = b"\xaa\xaa" + b"".join(pkts) + b"\xaa\xaa\xaa"
    p = PacketParser()
    out = []
    for i in range(len(stream)):
        out += p.feed(stream[i : i + 1])
    assert [x.payload for x in out] == [bytes(range(i)) for i in range(0, 40, 7)]


def test_parser_impossible_size_does_not_stall():
    p = PacketParser(max_payload=200)
    good = encode_packet(0x20, b"\x00\x00")
    out = p.feed(PREAMBLE + b"\x20\xff\xff" + good)  # announces 65535 bytes
    assert [x.id for x in out] == [0x20]


def test_parser_corrupted_size_does_not_hide_the_next_packet():
    good = encode_packet(0x20, b"\x00\x00abc")
    p = PacketParser(max_payload=4096)
    out = p.feed(PREAMBLE + b"\x00\x00\x08" + good)  # a fake header wanting 2048 bytes
    assert [x.payload for x in out] == [b"\x00\x00abc"]


def test_parser_expire_drops_a_cut_packet():
    a = encode_packet(0x21, b"\x00\x00" + bytes(40))
    b = encode_packet(0x22, b"\x00\x00")
    p = PacketParser()
    assert p.feed(a[:30]) == [] and p.pending == 30  # the rest never comes (pulled cable, lost bytes)
    assert p.expire() == [] and p.pending == 0
    assert [x.id for x in p.feed(b)] == [0x22]


packets_st = st.lists(st.tuples(st.integers(0, 255), st.binary(max_size=60)), min_size=1, max_size=5)


@given(st.binary(max_size=2000), st.integers(1, 64))
@settings(max_examples=300, deadline=None)
def test_fuzz_parser_never_raises(data, chunk):
    p = PacketParser(max_payload=512)
    for i in range(0, len(data), chunk):
        for pkt in p.feed(data[i : i + chunk]):
            assert 0 <= pkt.id <= 255
    p.expire()
    assert p.stats.bytes == len(data)


@given(packets_st, st.lists(st.binary(max_size=40), min_size=6, max_size=6), st.integers(1, 50))
@settings(max_examples=300, deadline=None)
def test_fuzz_valid_packets_embedded_in_garbage_are_found(packets, garbage, chunk):
    wire = [encode_packet(i, pl) for i, pl in packets]
    stream = garbage[0]
    for k, w in enumerate(wire):
        stream += w + garbage[k + 1]
    p = PacketParser(max_payload=512)
    out = []
    for i in range(0, len(stream), chunk):
        out += p.feed(stream[i : i + chunk])
    out += p.expire()
    found = [(x.id, x.payload) for x in out]
    # every embedded packet comes out, in order (garbage may add CRC-valid extras only by a 2^-16 fluke)
    it = iter(found)
    assert all(any(f == want for f in it) for want in packets), (packets, found)
