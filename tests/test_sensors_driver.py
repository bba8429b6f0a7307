"""WTSSensor against the WTSEmulator, over the in-process URL and a real pty."""

import struct
import time

import numpy as np
import pytest
import serial

from iclap_torch.data import SensorSpec
from iclap_torch.sensors import (
    CMD,
    Faults,
    WTSDisconnected,
    WTSEmulator,
    WTSSensor,
    WTSStatusError,
    WTSTimeout,
)

SPEC = SensorSpec("WTS 0614-34A", 14, 6, (3.4, 3.4), 4095)
PERIOD_MS = 1000.0 / 270.0


def ramp_source(t_s: float) -> np.ndarray:
    """A frame that encodes its script time: k-th frame of a 270 fps stream."""
    k = int(round(t_s * 1000.0 / PERIOD_MS))
    return ((np.arange(84) + 7 * k) % 4096).astype(np.uint16).reshape(14, 6)


def expected_by_timestamp(emu: WTSEmulator) -> dict:
    """{device timestamp: frame} for every periodic frame the emulator sent."""
    origin = emu.sent_timestamps[0]
    out = {}
    for k, ts in enumerate(emu.sent_timestamps):
        out[ts] = ramp_source(k * emu._period_ms / 1000.0)
        assert ts == origin + round(k * emu._period_ms)
    return out


@pytest.fixture(params=["url", "pty"])
def transport(request):
    return request.param


def start(emu: WTSEmulator, transport: str) -> str:
    return {"url": emu.start_url, "pty": emu.start_pty, "socket": emu.start_tcp}[transport]()


@pytest.mark.parametrize("transport", ["url", "pty", "socket"])
def test_every_command(transport):
    with WTSEmulator(ramp_source, SPEC, serial_number=987654) as emu:
        with WTSSensor(start(emu, transport), timeout=1.0) as s:
            info = s.matrix_info()
            assert (info.rows, info.cols, info.cell_width_mm, info.cell_height_mm, info.full_scale) == (
                14,
                6,
                3.4,
                3.4,
                4095,
            )
            sysinfo = s.system_info()
            assert sysinfo.serial_number == 987654 and sysinfo.firmware == "1.2.0.4"
            assert s.sensor_type() == "WTS0614-34A"
            assert s.temperature() == pytest.approx(25.3)
            assert s.loop(b"\x00\xaa\xaa\xaa hello") == b"\x00\xaa\xaa\xaa hello"
            spec = s.sensor_spec()
            assert spec.shape == (14, 6) and spec.pitch_mm == (3.4, 3.4)
            f = s.read_frame()
            assert f.values.dtype == np.uint16 and f.values.shape == (14, 6)
            assert abs(f.timestamp_ms - emu.now_ms()) < 1000
            s.set_threshold(123)
            assert s.get_threshold() == 123
            s.tare()
            assert s.read_frame().values.max() <= 4095
            s.start_periodic(10)
            frames = [s.read_periodic() for _ in range(5)]
            assert np.all(np.diff([fr.timestamp_ms for fr in frames]) == 10)
            s.stop_periodic()
            # the request bytes on the line are exactly the protocol's test vectors
            cmds = dict(emu.commands)
            assert cmds[CMD.START_PERIODIC] == struct.pack("<BH", 0, 10)
            assert cmds[CMD.READ_FRAME] == b"\x00"


def test_status_errors_name_the_status():
    with WTSEmulator(ramp_source, SPEC) as emu, WTSSensor(emu.start_url()) as s:
        with pytest.raises(WTSStatusError, match="FEATURE_NOT_SUPPORTED") as ei:
            s.command(CMD.READ_FRAME, b"\x01")  # run-length compression: unconfirmed, not emulated
        assert ei.value.status == 5 and ei.value.status_name == "FEATURE_NOT_SUPPORTED"
        with pytest.raises(WTSStatusError, match="CMD_UNKNOWN"):
            s.command(0x77)
        with pytest.raises(WTSStatusError, match="NOT_ENOUGH_PARAMS"):
            s.command(CMD.START_PERIODIC, b"\x00")
        s.start_periodic(50)
        with pytest.raises(WTSStatusError, match="ALREADY_RUNNING"):
            s.start_periodic(50)
        s.stop_periodic()


def test_timeout_when_nobody_answers():
    # loop:// echoes our own request back: a packet with no status word is no answer
    with WTSSensor("loop://", timeout=0.2) as s:
        with pytest.raises(WTSTimeout, match="0x30"):
            s.matrix_info()
    with WTSSensor(serial.serial_for_url("loop://"), timeout=0.1, retries=2) as s:
        with pytest.raises(WTSTimeout, match="3 attempt"):
            s.sensor_type()


def test_bad_arguments():
    with pytest.raises(ValueError, match="timeout"):
        WTSSensor("loop://", timeout=0)
    with pytest.raises(ValueError, match="port"):
        WTSSensor(12345)
    with pytest.raises(WTSDisconnected, match="cannot open"):
        WTSSensor("/dev/does-not-exist-wts")
    with pytest.raises(ValueError, match="interval_ms"):
        WTSSensor("loop://").start_periodic(70000)


def test_periodic_270_fps_without_loss(transport):
    with WTSEmulator(ramp_source, SPEC, max_fps=270.0) as emu:
        with WTSSensor(start(emu, transport)) as s:
            s.start_periodic(0)  # as fast as the device goes: 270 frames/s
            got = []
            for f in s.frames(timeout=2.0):
                got.append(f)
                if len(got) == 540:
                    break
            s.stop_periodic()
            time.sleep(0.05)
            got += s.drain()
            stats = s.stats
        exp = expected_by_timestamp(emu)
        assert len(got) == emu.frames_sent - emu.injected["disconnect"]  # that packet was never sent == len(exp)
        assert [f.timestamp_ms for f in got] == emu.sent_timestamps
        assert all(np.array_equal(f.values, exp[f.timestamp_ms]) for f in got)
        gaps = np.diff(emu.sent_timestamps)
        assert set(gaps.tolist()) <= {3, 4} and abs(gaps.mean() - PERIOD_MS) < 0.05
        assert stats.crc_errors == 0 and stats.dropped == 0 and stats.frames == len(got)
        wall = got[-1].host_time - got[0].host_time
        print(f"{transport}: {len(got)} frames in {wall:.2f} s host time = {len(got) / max(wall, 1e-9):.0f} frames/s")


def stream_with_faults(faults: Faults, n: int = 400, transport: str = "url", seed: int = 1):
    emu = WTSEmulator(ramp_source, SPEC, faults=faults, seed=seed)
    try:
        with WTSSensor(start(emu, transport), timeout=1.0) as s:
            s.start_periodic(0)
            got = []
            end = time.monotonic() + 10
            while emu.frames_sent < n and time.monotonic() < end:
                try:
                    got.append(s.read_periodic(timeout=1.0))
                except WTSTimeout:
                    pass
            emu.faults = Faults()  # clean line for the stop command
            s.stop_periodic()
            time.sleep(0.05)
            got += s.drain()
            return emu, got, s.stats
    finally:
        emu.stop()


def assert_only_true_frames(emu, got):
    exp = expected_by_timestamp(emu)
    ts = [f.timestamp_ms for f in got]
    assert ts == sorted(set(ts))  # no duplicates, in order
    for f in got:
        assert f.timestamp_ms in exp and np.array_equal(f.values, exp[f.timestamp_ms])


def test_bit_flips_are_dropped_and_counted():
    emu, got, stats = stream_with_faults(Faults(bit_flip=0.1, frames_only=True))
    assert_only_true_frames(emu, got)
    flips = emu.injected["bit_flip"]
    assert flips > 10
    lost = emu.frames_sent - len(got)
    # a flip in the CRC-covered bytes -> CRC error; in a preamble byte -> lost without one
    assert stats.crc_errors <= flips and lost == pytest.approx(flips, abs=3)
    assert stats.crc_errors >= 0.8 * flips
    assert stats.dropped == pytest.approx(lost, abs=3)  # gaps in the timestamps


def test_dropped_bytes_resync():
    emu, got, stats = stream_with_faults(Faults(drop=0.1, frames_only=True))
    assert_only_true_frames(emu, got)
    assert emu.injected["drop"] > 10
    lost = emu.frames_sent - len(got)
    assert lost == pytest.approx(emu.injected["drop"], abs=3)
    assert stats.crc_errors + stats.resyncs > 0


def test_garbage_bursts_lose_nothing(transport):
    emu, got, stats = stream_with_faults(Faults(garbage=0.2, garbage_max=64), transport=transport)
    assert_only_true_frames(emu, got)
    assert emu.injected["garbage"] > 20 and stats.resyncs > 0
    assert len(got) >= emu.frames_sent - 2  # only a CRC-valid fluke in garbage could swallow a frame


def test_stalls_delay_but_lose_nothing():
    emu, got, stats = stream_with_faults(Faults(stall=0.01, stall_s=0.15, frames_only=True), n=300)
    assert_only_true_frames(emu, got)
    assert emu.injected["stall"] >= 1
    assert len(got) == emu.frames_sent and stats.dropped == 0


def test_stalled_answer_times_out_then_retry_succeeds():
    emu = WTSEmulator(ramp_source, SPEC, faults=Faults(stall=1.0, stall_s=0.3))
    with emu, WTSSensor(emu.start_url(), timeout=0.1) as s:
        with pytest.raises(WTSTimeout):
            s.sensor_type()
        emu.faults = Faults()
        assert s.command(CMD.SENSOR_TYPE, timeout=1.0, retries=1).startswith(b"WTS")


@pytest.mark.parametrize("transport", ["url", "pty", "socket"])
@pytest.mark.parametrize("how", ["random", "pulled"])
def test_disconnect_keeps_frames_already_read(transport, how):
    faults = Faults(disconnect=0.02, frames_only=True) if how == "random" else Faults()
    emu = WTSEmulator(ramp_source, SPEC, faults=faults, seed=2)  # seed 2: the line dies at frame 148
    s = WTSSensor(start(emu, transport))
    s.start_periodic(0)
    got = []
    with pytest.raises(WTSDisconnected, match="disconnected"):
        for f in s.frames(timeout=2.0):
            got.append(f)
            if how == "pulled" and len(got) == 50:
                emu.disconnect()
    assert len(got) >= 50
    assert_only_true_frames(emu, got)
    if transport == "url":  # bytes already on the in-process line are still delivered before the error
        assert len(got) == emu.frames_sent - emu.injected["disconnect"]  # that packet was never sent
    with pytest.raises(WTSDisconnected):
        s.matrix_info()
    s.close()
    emu.stop()
    if how == "random":
        assert emu.injected["disconnect"] == 1


def test_broken_source_looks_like_a_dead_device():
    emu = WTSEmulator(lambda t: np.zeros((3, 3)), SPEC)
    with emu, WTSSensor(emu.start_url(), timeout=0.5) as s:
        assert s.matrix_info().rows == 14
        with pytest.raises(WTSDisconnected):
            s.read_frame()
    assert isinstance(emu.error, ValueError) and "source" in str(emu.error)
    with pytest.raises(ValueError, match="source"):
        WTSEmulator(42)
    with pytest.raises(ValueError, match="max_fps"):
        WTSEmulator(ramp_source, SPEC, max_fps=0)


def test_start_periodic_takes_over_a_device_left_streaming():
    """A recorder killed mid-recording leaves the device streaming; the next session must be able to start."""
    with WTSEmulator(ramp_source, SPEC) as emu, WTSSensor(emu.start_url()) as s:
        s.command(CMD.START_PERIODIC, struct.pack("<BH", 0, 50))  # the crashed session's stream
        assert not s.periodic
        time.sleep(0.2)
        s.start_periodic(10)  # takes over: stop, drain, start at this session's interval
        assert s.periodic
        sent = [c for c, _ in emu.commands]
        assert sent[-3:] == [CMD.START_PERIODIC, CMD.STOP_PERIODIC, CMD.START_PERIODIC]
        assert dict(emu.commands)[CMD.START_PERIODIC] == struct.pack("<BH", 0, 10)
        frames = [s.read_periodic() for _ in range(5)]
        gaps = np.diff([f.timestamp_ms for f in frames])
        assert (gaps < 50).all()  # this session's 10 ms stream, not the old 50 ms one
        with pytest.raises(WTSStatusError, match="ALREADY_RUNNING"):  # started by this session: an error
            s.start_periodic(10)
        s.stop_periodic()


def test_a_rate_above_the_devices_counts_no_drops():
    """Frames at the device's own pace are not drops when the requested interval is shorter."""
    with WTSEmulator(ramp_source, SPEC) as emu, WTSSensor(emu.start_url()) as s:
        s.start_periodic(1)  # 1000 Hz asked; the emulator, like the device, streams slower
        t = time.time()
        while time.time() - t < 0.4:
            s.read_periodic()
        s.stop_periodic()
        s.drain()
        assert s.stats.frames == emu.frames_sent > 20
        assert s.stats.dropped == 0
