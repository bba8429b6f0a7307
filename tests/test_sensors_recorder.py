"""Touch scripts, the recorder (journal, dataset append, faults, kill -9 + recover)."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from iclap_torch.data import Exploration, SensorSpec, append_exploration, load_dataset, segment_contacts
from iclap_torch.sensors import (
    ContactTracker,
    CsvPoses,
    Faults,
    FixedPose,
    JournalError,
    SimulatedPoses,
    TouchScript,
    WTSEmulator,
    WTSSensor,
    acquire,
    read_journal,
    readings_from_journal,
    record_exploration,
    recover_journal,
)

SPEC = SensorSpec("WTS 0614-34A", 14, 6, (3.4, 3.4), 4095)


def random_exploration(T=12, seed=0, orientations=True, object_id=1) -> Exploration:
    """Blob-shaped presses on a noisy idle baseline (independent of the simulator)."""
    rng = np.random.default_rng(seed)
    base = rng.integers(10, 30, (14, 6))
    yy, xx = np.mgrid[:14, :6]
    frames = []
    for _ in range(T):
        cy, cx, s = rng.uniform(2, 12), rng.uniform(1, 5), rng.uniform(1, 3)
        amp = rng.uniform(300, 3000)
        blob = amp * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * s * s))
        frames.append(np.clip(base + blob + rng.normal(0, 3, base.shape), 0, 4095))
    q = None
    if orientations:
        q = rng.normal(size=(T, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    return Exploration(object_id, 0, np.rint(frames), rng.uniform(-50, 50, (T, 3)), np.arange(T) * 0.2, q, base)


@pytest.mark.parametrize("noise", [0, 20])
def test_touch_script_readings_come_back_from_segment_contacts(noise):
    e = random_exploration(T=15, seed=noise)
    for ramp in [(0.35, 0.7), (0.1, 0.5, 0.9, 0.99)]:
        s = TouchScript(e, step_ms=10, ramp=ramp, noise_counts=noise)
        idx = segment_contacts(s.frames, e.baseline, threshold=50, mode="peak")
        np.testing.assert_array_equal(idx, s.reading_steps)
        np.testing.assert_array_equal(s.frames[idx], e.frames)
        p, q = s.poses_at(s.reading_times)
        np.testing.assert_array_equal(p, e.positions)
        np.testing.assert_array_equal(q, e.orientations)
    # every reading is one contact: mode="all" gives the contact frames, grouped per touch
    allidx = segment_contacts(s.frames, e.baseline, threshold=50, mode="all")
    assert set(s.reading_steps) <= set(allidx)
    assert s.duration_s == pytest.approx(s.num_steps * 0.01)
    assert np.array_equal(s.frame_at(s.duration_s + 1), s.baseline)


def test_touch_script_errors():
    e = random_exploration(T=2)
    for kw, msg in [
        ({"step_ms": 0}, "step_ms"),
        ({"ramp": (1.2,)}, "ramp"),
        ({"gap_steps": 0}, "gap_steps"),
        ({"noise_counts": -1}, "noise"),
    ]:
        with pytest.raises(ValueError, match=msg):
            TouchScript(e, **kw)
    with pytest.raises(ValueError, match="exploration"):
        TouchScript("x")


def test_acquire_returns_the_stored_readings_and_journal(tmp_path):
    e = random_exploration(T=10)
    script = TouchScript(e, step_ms=10)
    with WTSEmulator(script, SPEC) as emu, WTSSensor(emu.start_url()) as s:
        rec = acquire(
            s, SimulatedPoses(script), rate_hz=100, max_contacts=10, journal=tmp_path / "j.jsonl", progress=None
        )
    assert rec.end == "contacts" and rec.contacts == 10
    r = rec.readings
    np.testing.assert_array_equal(r.frames, e.frames)
    np.testing.assert_array_equal(r.positions, e.positions)
    np.testing.assert_array_equal(r.orientations, e.orientations)
    np.testing.assert_array_equal(r.baseline, e.baseline)
    np.testing.assert_allclose(r.timestamps, script.reading_times, atol=1e-9)
    # the journal replays to the same readings
    j = read_journal(rec.journal)
    assert j.end == "contacts" and not j.truncated and j.header["sensor"]["rows"] == 14
    again = readings_from_journal(j)
    np.testing.assert_array_equal(again.frames, r.frames)
    np.testing.assert_array_equal(again.positions, r.positions)
    np.testing.assert_allclose(again.timestamps, r.timestamps)


def test_acquire_all_mode_and_faults_never_corrupt_readings():
    e = random_exploration(T=12, seed=4)
    script = TouchScript(e, step_ms=10, gap_steps=2)
    emu = WTSEmulator(script, SPEC, faults=Faults(bit_flip=0.05, drop=0.03, garbage=0.05, frames_only=True), seed=5)
    with emu, WTSSensor(emu.start_url()) as s:
        rec = acquire(s, SimulatedPoses(script), rate_hz=100, duration_s=script.duration_s, progress=None)
        stats = rec.stats
    truth = {bytes(f.tobytes()) for f in e.frames}
    got = [bytes(f.tobytes()) for f in rec.readings.frames]
    # a peak lost on the line may make a ramp frame the peak; never a corrupted frame
    press = {bytes(f.tobytes()) for f in script.frames}
    assert set(got) <= press
    assert len(truth & set(got)) >= len(e) - (emu.injected["bit_flip"] + emu.injected["drop"])
    assert stats["crc_errors"] > 0 and stats["dropped"] > 0
    with WTSEmulator(script, SPEC) as emu, WTSSensor(emu.start_url()) as s:
        rec = acquire(s, FixedPose((1, 2, 3)), rate_hz=100, duration_s=script.duration_s, mode="all", progress=None)
    steps = segment_contacts(script.frames, e.baseline, mode="all")
    assert len(rec.readings.frames) == len(steps)
    np.testing.assert_array_equal(rec.readings.positions, [[1, 2, 3]] * len(steps))


def test_host_clock_csv_poses_and_gap_rejection(tmp_path):
    e = random_exploration(T=6, orientations=False)
    script = TouchScript(e, step_ms=20)
    now = time.time()
    t = now + np.arange(0, 30, 0.01)
    t = t[(t < now + 0.9) | (t > now + 1.4)]  # no poses between 0.9 s and 1.4 s from now
    f = tmp_path / "poses.csv"
    np.savetxt(
        f, np.c_[t, (t - now) * 10.0, np.zeros((len(t), 2))], delimiter=",", header="t,x,y,z", comments="", fmt="%.6f"
    )
    poses = CsvPoses(f, max_gap_s=0.05)
    with WTSEmulator(script, SPEC) as emu, WTSSensor(emu.start_url()) as s:
        rec = acquire(s, poses, rate_hz=50, duration_s=script.duration_s, progress=None)
    r = rec.readings
    assert rec.journal is None
    # x = 10 mm/s * (host time - now): monotonic in reading time, ~10 mm/s
    x = r.positions[:, 0]
    assert np.all(np.diff(x) > 0)
    np.testing.assert_allclose(np.diff(x), 10.0 * np.diff(r.timestamps), atol=0.3)
    assert r.rejected + len(r.frames) == len(e)
    assert r.rejected >= 1  # the touch(es) in the pose hole


def test_disconnect_saves_what_was_recorded(tmp_path):
    e = random_exploration(T=20, seed=7)
    script = TouchScript(e, step_ms=10)
    emu = WTSEmulator(script, SPEC, faults=Faults(disconnect_after=8 + 6 * 7 + 5), seed=1)
    with emu, WTSSensor(emu.start_url()) as s:
        rec, oid, index = record_exploration(
            s, SimulatedPoses(script), object_name="cup", out=tmp_path / "ds", rate_hz=100, progress=None
        )
    assert rec.end == "disconnected"
    assert 3 <= len(rec.readings.frames) < 20
    np.testing.assert_array_equal(rec.readings.frames, e.frames[: len(rec.readings.frames)])
    ds = load_dataset(tmp_path / "ds")
    assert (oid, index) == (1, 0) and ds.object_name(1) == "cup" and len(ds.explorations[0]) == len(rec.readings.frames)
    j = read_journal(rec.journal)
    assert j.end == "disconnected" and j.saved == {
        "dataset": str((tmp_path / "ds").resolve()),
        "object_id": 1,
        "index": 0,
    }
    with pytest.raises(JournalError, match="already saved"):
        recover_journal(rec.journal)


def test_append_exploration_ids_and_indices(tmp_path):
    out = tmp_path / "ds"
    a, b = random_exploration(T=3, seed=1), random_exploration(T=4, seed=2)
    assert append_exploration(out, a, "mug", SPEC) == (1, 0)
    assert append_exploration(out, b, "mug", SPEC) == (1, 1)
    assert append_exploration(out, b, "pen", SPEC) == (2, 0)
    ds = load_dataset(out)
    assert [o.name for o in ds.objects] == ["mug", "pen"]
    assert sorted((x.object_id, x.index, len(x)) for x in ds.explorations) == [(1, 0, 3), (1, 1, 4), (2, 0, 4)]
    np.testing.assert_array_equal(ds.by_object()[1][0].frames, a.frames)
    with pytest.raises(ValueError, match="sensor: .* says"):
        append_exploration(out, a, "mug", SensorSpec("x", 4, 4))
    with pytest.raises(ValueError, match="object_name"):
        append_exploration(out, a, "", SPEC)


def test_journal_truncation_and_corruption(tmp_path):
    e = random_exploration(T=5)
    script = TouchScript(e, step_ms=10)
    with WTSEmulator(script, SPEC) as emu, WTSSensor(emu.start_url()) as s:
        rec = acquire(
            s, SimulatedPoses(script), rate_hz=100, max_contacts=5, journal=tmp_path / "j.jsonl", progress=None
        )
    raw = rec.journal.read_bytes()
    lines = raw.split(b"\n")
    frame_lines = [i for i, ln in enumerate(lines) if ln.startswith(b'{"t":')]
    cut = tmp_path / "cut.jsonl"
    last = frame_lines[-1]
    cut.write_bytes(b"\n".join(lines[:last]) + b"\n" + lines[last][: len(lines[last]) // 2])  # killed mid-write
    j = read_journal(cut)
    assert j.truncated and j.end is None and len(j.frames) == len(frame_lines) - 1
    _, readings, saved = recover_journal(cut, tmp_path / "ds")
    assert saved == (1, 0)
    np.testing.assert_array_equal(readings.frames, e.frames)
    assert not read_journal(cut).truncated and read_journal(cut).saved["recovered"] is True
    bad = tmp_path / "bad.jsonl"
    bad.write_bytes(b"\n".join(lines[:3] + [b"{broken"] + lines[4:]))
    with pytest.raises(JournalError, match="line 4 is corrupt"):
        read_journal(bad)
    nobase = tmp_path / "nobase.jsonl"
    nobase.write_bytes(lines[0] + b"\n")
    with pytest.raises(JournalError, match="before the baseline"):
        recover_journal(nobase)
    with pytest.raises(JournalError, match="header"):
        (tmp_path / "x.jsonl").write_text('{"a": 1}\n')
        read_journal(tmp_path / "x.jsonl")


def test_acquire_bad_arguments():
    for kw, msg in [
        ({"rate_hz": 0}, "rate_hz"),
        ({"rate_hz": 0.01}, r"rate_hz: must be in \[0\.0153, 1000\]"),  # a 100 s interval: above the u16 of ms
        ({"duration_s": -1}, "duration_s"),
        ({"max_contacts": 0}, "max_contacts"),
        ({"baseline_frames": 0}, "baseline_frames"),
        ({"mode": "max"}, "mode"),
    ]:
        with pytest.raises(ValueError, match=msg):
            acquire(None, FixedPose(), **kw)
    with pytest.raises(ValueError, match="poses"):
        acquire(None, object())


def test_record_kill9_then_recover(tmp_path):
    """`iclap record` in a subprocess on a pty emulator, SIGKILLed mid-exploration, then `iclap recover`."""
    e = random_exploration(T=200, seed=9)
    script = TouchScript(e, step_ms=20)  # 50 frames/s, ~1.4 s per 10 touches
    pose_file = tmp_path / "poses.csv"
    script.write_pose_csv(pose_file)
    out, journal = tmp_path / "ds", tmp_path / "rec.wtsj.jsonl"
    with WTSEmulator(script, SPEC) as emu:
        dev = emu.start_pty()
        cmd = [
            sys.executable,
            "-m",
            "iclap_torch.sensors.cli",
            "record",
            "--sensor",
            dev,
            "--poses",
            f"sim:{pose_file}",
            "--object",
            "box",
            "--out",
            str(out),
            "--rate",
            "50",
            "--journal",
            str(journal),
            "--quiet",
        ]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            deadline = time.monotonic() + 120  # a guard against a hang, not a bound of the test
            seen = 0
            while seen < 150:  # kill once 150 frame records (3 s of recording) are in the journal
                assert proc.poll() is None, proc.communicate()
                assert time.monotonic() < deadline, f"recorder journaled only {seen} frames"
                time.sleep(0.05)
                whole = journal.read_bytes().rpartition(b"\n")[0] if journal.exists() else b""
                seen = sum(ln.startswith(b'{"t":') for ln in whole.split(b"\n"))
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "dataset.json").exists()
    j = read_journal(journal)
    assert j.end is None
    # counted, not timed: every frame record that had reached the file before the kill is still
    # there, and the journal holds exactly the frames the device sent after the 5 baseline frames,
    # in order, none skipped (a kill -9 loses nothing the recorder had written to the OS)
    assert len(j.frames) >= seen
    np.testing.assert_array_equal(j.timestamps_ms, emu.sent_timestamps[5 : 5 + len(j.frames)])
    np.testing.assert_array_equal(
        j.frames[:10], script.frames[[int(s) for s in script.step_index(np.arange(5, 15) * 0.02)]]
    )
    res = subprocess.run(
        [sys.executable, "-m", "iclap_torch.sensors.cli", "recover", str(journal)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert "saved as exploration 0" in res.stdout
    ds = load_dataset(out)
    got = ds.explorations[0]
    n = len(got)
    assert n >= 10
    # the recovered readings are the first touches of the exploration, exactly (the last one may be cut)
    np.testing.assert_array_equal(got.frames[: n - 1], e.frames[: n - 1])
    np.testing.assert_array_equal(got.positions[: n - 1], e.positions[: n - 1])
    np.testing.assert_array_equal(got.baseline, e.baseline)
    again = subprocess.run(
        [sys.executable, "-m", "iclap_torch.sensors.cli", "recover", str(journal)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert again.returncode == 2 and "already saved" in again.stderr


def test_emulate_wts_command_with_bare_sim_poses(tmp_path):
    """`iclap emulate-wts --dataset DIR --object NAME` on a pty; `iclap record --poses sim` finds its pose file."""
    from iclap_torch.data import ObjectInfo, TactileDataset, save_dataset
    from iclap_torch.sensors.cli import main
    from iclap_torch.sensors.poses import sim_pose_file

    e = random_exploration(T=8, seed=11, object_id=4)
    save_dataset(TactileDataset(SPEC, [ObjectInfo(4, "spoon")], [e]), tmp_path / "src")
    cmd = [
        sys.executable,
        "-m",
        "iclap_torch.sensors.cli",
        "emulate-wts",
        "--dataset",
        str(tmp_path / "src"),
        "--object",
        "spoon",
        "--step-ms",
        "10",
        "--faults",
        "garbage=0.05",
    ]
    # Ctrl-C as at a terminal: a process started in the background by a non-interactive shell (nohup, `&`)
    # inherits SIGINT ignored, and Python then leaves it ignored, so the child gets the default disposition
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        dev = proc.stdout.readline().split()[1]
        poses_line = proc.stdout.readline()
        assert poses_line.startswith("poses: ") and sim_pose_file(dev).is_file()
        rc = main(
            [
                "record",
                "--sensor",
                dev,
                "--poses",
                "sim",
                "--object",
                "spoon",
                "--out",
                str(tmp_path / "ds"),
                "--rate",
                "100",
                "--max-contacts",
                "8",
                "--quiet",
            ]
        )
        assert rc == 0
        proc.send_signal(signal.SIGINT)
        # communicate drains both pipes while waiting (an undrained stderr pipe that fills blocks the exit)
        _, err = proc.communicate(timeout=60)  # a bound, not a timing
        assert proc.returncode == 0, err[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not sim_pose_file(dev).exists()  # cleaned up on Ctrl-C
    got = load_dataset(tmp_path / "ds").explorations[0]
    np.testing.assert_array_equal(got.frames, e.frames)
    np.testing.assert_array_equal(got.positions, e.positions)
    # the CLI reports bad arguments as errors, not tracebacks
    assert main(["emulate-wts", "--dataset", str(tmp_path / "src"), "--object", "fork"]) == 2
    assert main(["emulate-wts", "--dataset", str(tmp_path / "src"), "--object", "spoon", "--faults", "flood=1"]) == 2
    assert (
        main(
            [
                "record",
                "--sensor",
                "/dev/nonexistent-wts",
                "--poses",
                "fixed:0,0,0",
                "--object",
                "x",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )


def test_faults_parse():
    f = Faults.parse("bit_flip=0.01, drop=0.02,stall_s=0.3,disconnect_after=100,frames_only")
    assert (f.bit_flip, f.drop, f.stall_s, f.disconnect_after, f.frames_only) == (0.01, 0.02, 0.3, 100, True)
    assert Faults.parse("") == Faults()
    with pytest.raises(ValueError, match="unknown fault"):
        Faults.parse("flood=1")
    with pytest.raises(ValueError, match="bit_flip"):
        Faults(bit_flip=2)


def test_record_without_contacts_appends_nothing(tmp_path):
    e = random_exploration(T=3)
    script = TouchScript(e, step_ms=10, lead_steps=40)
    with WTSEmulator(script, SPEC) as emu, WTSSensor(emu.start_url()) as s:
        rec, oid, index = record_exploration(
            s,
            SimulatedPoses(script),
            object_name="air",
            out=tmp_path / "ds",
            rate_hz=100,
            duration_s=0.2,
            progress=None,
        )
    assert (oid, index) == (None, None) and rec.frames >= 10 and rec.contacts == 0
    assert not (tmp_path / "ds" / "dataset.json").exists() and rec.journal.is_file()
    with pytest.raises(JournalError, match="no contact reading"):
        recover_journal(rec.journal)


def test_recording_across_the_u32_millisecond_wrap():
    e = random_exploration(T=6, seed=12)
    script = TouchScript(e, step_ms=10)
    emu = WTSEmulator(script, SPEC, clock_offset_ms=(1 << 32) - 150)  # wraps 150 ms after start
    with emu, WTSSensor(emu.start_url()) as s:
        rec = acquire(s, SimulatedPoses(script), rate_hz=100, max_contacts=6, progress=None)
        stats = rec.stats
    assert min(emu.sent_timestamps) < 1000 < (1 << 32) - 1000 < max(emu.sent_timestamps)  # it did wrap
    np.testing.assert_array_equal(rec.readings.frames, e.frames)
    np.testing.assert_allclose(rec.readings.timestamps, script.reading_times, atol=1e-9)
    assert stats["dropped"] == 0


def test_contact_tracker_agrees_with_segment_contacts():
    rng = np.random.default_rng(5)
    base = rng.integers(0, 20, (14, 6))
    for mode in ("peak", "all"):
        for _trial in range(5):
            T = 200
            touching = rng.random(T) < 0.4
            frames = base + rng.integers(0, 30, (T, 14, 6)) + touching[:, None, None] * rng.integers(0, 400, (T, 14, 6))
            tr = ContactTracker(base, threshold=60, min_taxels=3, mode=mode)
            live = [tr.update(f) for f in frames] + [tr.flush()]
            ref = segment_contacts(frames, base, threshold=60, min_taxels=3, mode=mode)
            np.testing.assert_array_equal(np.concatenate(live), ref)
            active = np.zeros(T, int)
            active[segment_contacts(frames, base, threshold=60, min_taxels=3, mode="all")] = 1
            assert tr.contacts == int(np.sum(np.diff(np.r_[0, active]) == 1))  # rising edges = touches


def _unsaved_journal(tmp_path, name="j.jsonl"):
    """A closed journal of 5 contacts with its 'saved' line removed (as after a crash before the append)."""
    e = random_exploration(T=5)
    script = TouchScript(e, step_ms=10)
    with WTSEmulator(script, SPEC) as emu, WTSSensor(emu.start_url()) as s:
        rec = acquire(s, SimulatedPoses(script), rate_hz=100, max_contacts=5, journal=tmp_path / name, progress=None)
    return e, rec.journal


def test_recover_of_a_journal_whose_last_line_lacks_its_newline(tmp_path):
    e, journal = _unsaved_journal(tmp_path)
    raw = journal.read_bytes()
    assert raw.endswith(b"\n")
    journal.write_bytes(raw[:-1])  # complete last record, newline never written
    before = read_journal(journal)
    assert not before.truncated and before.saved is None
    _, readings, saved = recover_journal(journal, tmp_path / "ds")
    assert saved == (1, 0)
    np.testing.assert_array_equal(readings.frames, e.frames)
    after = read_journal(journal)  # the 'saved' record is a line of its own: nothing lost, parseable
    assert not after.truncated and after.saved["recovered"] is True
    np.testing.assert_array_equal(after.frames, before.frames)
    assert after.end == before.end
    with pytest.raises(JournalError, match="already saved"):
        recover_journal(journal, tmp_path / "ds")
    assert len(load_dataset(tmp_path / "ds").explorations) == 1


def _recover_at_barrier(journal, out, barrier, queue):
    barrier.wait()
    try:
        queue.put(("saved", recover_journal(journal, out)[2]))
    except JournalError as exc:
        queue.put(("refused", str(exc)))


def test_two_recovers_of_one_journal_at_once_append_it_once(tmp_path):
    import multiprocessing as mp

    _, journal = _unsaved_journal(tmp_path)
    ctx = mp.get_context("fork")
    for round_ in range(3):  # the race is short; several rounds, each a fresh copy of the journal
        copy = tmp_path / f"j{round_}.jsonl"
        copy.write_bytes(journal.read_bytes())
        out = tmp_path / f"ds{round_}"
        barrier, queue = ctx.Barrier(2), ctx.Queue()
        procs = [ctx.Process(target=_recover_at_barrier, args=(copy, out, barrier, queue)) for _ in range(2)]
        for p in procs:
            p.start()
        outcomes = sorted(queue.get(timeout=60)[0] for _ in procs)
        for p in procs:
            p.join(timeout=60)
            assert p.exitcode == 0
        assert outcomes == ["refused", "saved"]
        assert [(x.object_id, x.index) for x in load_dataset(out).explorations] == [(1, 0)]
        assert read_journal(copy).saved is not None


def test_bad_settings_and_an_incompatible_dataset_are_refused_before_recording(tmp_path):
    """They used to be found after the journal was created (junk journals) or after the whole session."""
    e = random_exploration(T=5)
    script = TouchScript(e, step_ms=10)
    other = tmp_path / "ds16"
    append_exploration(other, Exploration(0, 0, np.zeros((1, 16, 16)), np.zeros((1, 3))), "x", SensorSpec("s", 16, 16))
    with WTSEmulator(script, SPEC) as emu, WTSSensor(emu.start_url()) as s:
        for kw, what in (({"min_taxels": 0}, "min_taxels"), ({"threshold": float("nan")}, "threshold")):
            with pytest.raises(ValueError, match=what):
                acquire(s, SimulatedPoses(script), journal=tmp_path / "j" / "a.jsonl", progress=None, **kw)
            assert not (tmp_path / "j" / "a.jsonl").exists()
        with pytest.raises(ValueError, match=r"out: .*ds16: the sensor .* has \(14, 6\) taxels, not \(16, 16\)"):
            record_exploration(s, SimulatedPoses(script), object_name="cup", out=other, rate_hz=100, progress=None)
    assert not (other / "journals").exists() and len(load_dataset(other).explorations) == 1


def test_recover_names_its_force_flag(tmp_path):
    _, journal = _unsaved_journal(tmp_path)
    recover_journal(journal, tmp_path / "ds")
    with pytest.raises(JournalError, match=r"pass force=True \(iclap recover --force\)"):
        recover_journal(journal, tmp_path / "ds")
