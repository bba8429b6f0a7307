"""Bad inputs to the WTS protocol helpers and the live read-out raise errors naming the argument instead of
wrapping or truncating values."""

from __future__ import annotations

import numpy as np
import pytest

from iclap_torch.sensors.live import top_k
from iclap_torch.sensors.protocol import crc16, decode_frame_payload, encode_frame_payload


@pytest.mark.parametrize(
    ("values", "flags", "match"),
    [
        (np.full((2, 3), -1), 0, r"values: counts must lie in 0\.\.65535"),
        (np.full((2, 3), 70000), 0, r"values: counts must lie in 0\.\.65535"),
        (np.full((2, 3), 1.7), 0, "values: expected integer counts"),
        (np.full((2, 3), np.nan), 0, "values: expected integer counts"),
        (np.zeros(6, np.uint16), 0, r"values: expected shape \(rows, cols\)"),
        (np.zeros((2, 3), np.uint16), 300, "flags"),
        (np.zeros((2, 3), np.uint16), -1, "flags"),
    ],
)
def test_encode_frame_payload_rejects(values, flags, match):
    with pytest.raises(ValueError, match=match):
        encode_frame_payload(5, values, flags)


def test_encode_frame_payload_round_trips_integral_values():
    values = np.array([[0, 1, 65535], [4095, 2.0, 7]])  # integral floats are counts too
    ts, flags, back = decode_frame_payload(encode_frame_payload(2**32 + 9, values, 3), 2, 3)
    assert (ts, flags) == (9, 3) and np.array_equal(back, values.astype(np.uint16))


@pytest.mark.parametrize("crc", [-1, 0x10000, 1.5, True])
def test_crc16_rejects_a_bad_running_value(crc):
    with pytest.raises(ValueError, match="crc"):
        crc16(b"a", crc=crc)
    assert crc16(b"123456789") == 0x6EB4


@pytest.mark.parametrize(
    ("proba", "k", "match"), [([0.5, 0.5], -1, "k"), ([0.5, 0.5], 0, "k"), ([[0.5, 0.5]], 1, "proba")]
)
def test_top_k_rejects(proba, k, match):
    with pytest.raises(ValueError, match=match):
        top_k(np.asarray(proba), np.array([3, 4]), k)
    assert top_k(np.array([0.2, 0.8]), np.array([3, 4]), 1) == [(4, 0.8)]
